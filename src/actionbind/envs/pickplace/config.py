"""Settings of the pick-and-place benchmark: its fixed constants and the undocumented choices as options.

``docs/protocol.md`` (pick and place) describes the setting. Every default that neither paper gives (marked
[D]) is a field of :class:`PickPlaceConfig`; the constants here are the values the papers state [S] or take
from the authors' lab environment [L].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from actionbind.errors import ActionbindError

# -- scene (protocol §P1, §P3) -----------------------------------------------------------------------------------
TIME_STEP = 1.0 / 240.0
GRAVITY = -10.0
WORKSPACE = ((0.35, 0.65), (-0.15, 0.15))     # x range, y range in metres; robot base at the origin
WORKSPACE_CENTER = (0.5, 0.0)
WORKSPACE_LOW = np.array([WORKSPACE[0][0], WORKSPACE[1][0]])    # (x, y) corners, metres
WORKSPACE_HIGH = np.array([WORKSPACE[0][1], WORKSPACE[1][1]])
INVALID_MARGIN = 0.02                         # a free cube beyond the workspace + 2 cm ends the episode
NUM_CUBES = 6
CUBE_SIZE = 0.03
CUBE_MASS = 0.1
CUBE_FRICTION = 1.0
SPAWN_SHRINK = 1.5 * CUBE_SIZE                # spawn area = workspace shrunk by 4.5 cm per side
SPAWN_MIN_DIST = 2.4 * CUBE_SIZE              # minimum pairwise spawn distance, 7.2 cm
SPAWN_DROP_Z = 0.05                           # cube centres start 5 cm up ...
SPAWN_SETTLE_STEPS = 50                       # ... and fall for 50 steps
MAX_ACTIONS = 20

COLORS = {  # slot k = cube k (protocol §P3); rgba
    "distinct": ((0.85, 0.10, 0.10, 1), (0.10, 0.30, 0.80, 1), (0.10, 0.60, 0.10, 1),
                 (0.90, 0.50, 0.05, 1), (0.90, 0.80, 0.10, 1), (0.50, 0.15, 0.50, 1)),
    "red": ((0.85, 0.10, 0.10, 1),) * NUM_CUBES,
}
COLOR_NAMES = ("red", "blue", "green", "orange", "yellow", "purple")
FLOOR_RGBA = (0.8, 0.8, 0.8, 1.0)

# -- robot (protocol §P2) -----------------------------------------------------------------------------------------
HOME_JOINTS = (0.0, -2.137, 1.432, -0.915, -1.591, 0.071)
ARM_FORCES = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
FINGER_CLOSED = 0.036                         # prismatic joint value; 0 is open
FINGER_FORCE = 30.0
FINGER_GAIN = 0.02
GRASP_FORCE = 50.0                            # max force of the fixed constraint that holds a grasped cube
TOP_DOWN_EULER = (0.0, math.pi, 0.0)          # TCP orientation for every primitive: z down, fingers close along x

# -- primitives (protocol §P4) ------------------------------------------------------------------------------------
HEIGHTMAP_SIZE = 90                           # px over the workspace, 1/3 cm per px
HEIGHT_WINDOW = 0.5 * CUBE_SIZE               # h = max height within +-1.5 cm of the action
PRE_HEIGHT = 0.10                             # pre-pose and lift/retract distance
PICK_OFFSET = 0.025                           # pick fingertip z = max(h - 2.5 cm, 0.5 cm)
PICK_MIN_Z = 0.005
PLACE_CLEARANCE = 0.005                       # held cube's bottom ends 0.5 cm above h
LINE_WAYPOINTS = 40                           # simulated straight-line motions: 40 IK waypoints x 4 steps
LINE_STEPS = 4
CLOSE_STEPS = 100
OPEN_STEPS = 30
SETTLE_STEPS = 100
GRASP_FAIL_TOL = 0.001                        # both fingers within 1 mm of closed: nothing grasped

# -- observation (protocol §P5) -----------------------------------------------------------------------------------
IMAGE_SIZE = 90
CROP_SIZE = 18
CROP_PAD = 4
CROP_MIN = 18
MIN_VISIBLE_PX = 4
CHANNELS_PER_VIEW = 7                         # R, G, B, X, Y, -X, -Y
CHANNELS = 2 * CHANNELS_PER_VIEW              # view A then view B: 14


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera looking from ``eye`` at ``target``; vertical field of view in degrees."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov: float = 40.0
    near: float = 0.05
    far: float = 3.0


CAMERA_A = CameraSpec(eye=(0.95, 0.00, 0.30), target=(0.50, 0.00, 0.04))   # front
CAMERA_B = CameraSpec(eye=(0.50, -0.45, 0.30), target=(0.50, 0.00, 0.04))  # side


@dataclass(frozen=True)
class PickPlaceConfig:
    """The benchmark's [D] choices (protocol §P11); the defaults are those of §P11."""

    colors: str = "distinct"
    """Cube colours by slot: "distinct" (red, blue, green, orange, yellow, purple) or "red" (FWM's all-red)."""
    random_yaw: bool = False
    """Spawn cubes with a uniformly random yaw instead of axis-aligned."""
    show_arm: bool = False
    """Render the UR5's arm links. At home the arm shows only at the top edge of view A (§P5 means it to be
    out of view); its meshes make TinyRenderer about 10x slower. The gripper is always drawn."""
    max_actions: int = MAX_ACTIONS
    """Episode limit in primitives (truncation)."""
    cameras: tuple[CameraSpec, CameraSpec] = field(default=(CAMERA_A, CAMERA_B))
    """The two side views, A then B."""
    occlusion: str = "corners"
    """Box of an object with < 4 visible px: "corners" (projected 3D box) or "zeros" (crop set to zero)."""
    inhand_distance: float = 0.15
    """In-hand cameras: distance of the eye from the held cube's centre (m)."""
    inhand_fov: float = 30.0
    """In-hand cameras: vertical field of view (degrees)."""

    def __post_init__(self):
        if self.colors not in COLORS:
            raise ActionbindError(f"PickPlaceConfig.colors must be one of {sorted(COLORS)}, got {self.colors!r}")
        if self.occlusion not in ("corners", "zeros"):
            raise ActionbindError(f"PickPlaceConfig.occlusion must be 'corners' or 'zeros', got {self.occlusion!r}")
        if int(self.max_actions) < 1:
            raise ActionbindError(f"PickPlaceConfig.max_actions must be >= 1, got {self.max_actions}")
        if len(self.cameras) != 2 or not all(isinstance(c, CameraSpec) for c in self.cameras):
            raise ActionbindError("PickPlaceConfig.cameras must be two CameraSpec (view A, view B)")
        if not (0 < self.inhand_fov < 180) or self.inhand_distance <= 0:
            raise ActionbindError("PickPlaceConfig.inhand_fov must be in (0, 180) and inhand_distance > 0")

    def describe(self) -> dict:
        """JSON-ready settings, recorded in dataset attributes."""
        return {
            "colors": self.colors, "random_yaw": self.random_yaw, "show_arm": self.show_arm,
            "max_actions": int(self.max_actions),
            "cameras": [vars(c) for c in self.cameras], "occlusion": self.occlusion,
            "inhand_distance": self.inhand_distance, "inhand_fov": self.inhand_fov,
        }


def normalize_xy(xy) -> np.ndarray:
    """Action positions in metres [..., 2] -> float32 [-1, 1] over the workspace (the factored model's input)."""
    return ((np.asarray(xy) - WORKSPACE_LOW) / (WORKSPACE_HIGH - WORKSPACE_LOW) * 2 - 1).astype(np.float32)
