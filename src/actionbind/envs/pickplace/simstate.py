"""The simulator state an observation is drawn from, and the render-only scene that draws it (protocol §P5).

An observation (:func:`~actionbind.envs.pickplace.observe.observe`) reads nothing of a scene but the poses of
what it draws: the six cubes' base poses (side views, segmentation, the projected-corner fallback), the arm and
finger joints (the gripper is drawn; the in-hand cameras follow the fingertip frame) and which cube is held. The
floor, the cameras and the colours are fixed by the config. :class:`SimState` holds exactly those poses, so the
pixels of a stored state can be redrawn without simulating (:mod:`actionbind.data.pickplace.states`).

The env never renders its physics scene: it captures the state, rounded to float32 (quaternions to a 2^-23
grid), and draws it in a second, render-only scene (:class:`StateRenderer`) reset to it. An observation is then
a pure function of the stored state, and a redraw is bit-identical by construction. Two reasons. PyBullet does
not read a base orientation back exactly (it returns the quaternion of a rotation matrix, off by up to 2e-16
from the one it keeps), so not even a float64 capture resets a scene bit for bit. And float32 less than halves
the record: the rounding moves a cube by at most 3e-8 m, 1e-5 of a pixel, while the physics keeps its float64
state (``info["positions"]`` stays float64). Cube positions rounded to float32 are the datasets' ``positions``
as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.observe import Observation, observe
from actionbind.envs.pickplace.scene import Scene

K = C.NUM_CUBES
SIM_FIELDS = {"cube_pos": ((K, 3), np.float32), "cube_orn": ((K, 4), np.float32), "arm": ((6,), np.float32),
              "fingers": ((2,), np.float32), "held_cube": ((), np.int8)}
"""The arrays of a batch of states: name -> (shape of one state, dtype); the names are :class:`SimState`'s."""


@dataclass(frozen=True)
class SimState:
    """The poses one observation is drawn from (see the module docstring), PyBullet's values rounded to float32."""

    cube_pos: np.ndarray
    """float32 [6, 3]: base positions of cubes 0..5 (world frame, metres); the dataset's ``positions``."""
    cube_orn: np.ndarray
    """float32 [6, 4]: base orientations of cubes 0..5, quaternions (x, y, z, w) on the :data:`ORN_GRID`."""
    arm: np.ndarray
    """float32 [6]: the UR5's joint angles (rad), shoulder pan to wrist 3 (near home, sagging under a held cube)."""
    fingers: np.ndarray
    """float32 [2]: the finger joints, left then right (m; 0 open, 0.036 closed)."""
    held_cube: int
    """The cube in the hand, -1 for none (selects the in-hand views)."""

    def arrays(self) -> dict[str, np.ndarray]:
        """The state as one row of :data:`SIM_FIELDS`."""
        return {name: np.asarray(getattr(self, name), dtype=dtype) for name, (_, dtype) in SIM_FIELDS.items()}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], i: int) -> SimState:
        """Row ``i`` of a batch of states (arrays named and shaped as :data:`SIM_FIELDS`, leading axis [S])."""
        floats = (np.asarray(arrays[name][i], dtype=SIM_FIELDS[name][1]) for name in ("cube_pos", "cube_orn", "arm",
                                                                                      "fingers"))
        return cls(*floats, held_cube=int(arrays["held_cube"][i]))


ORN_GRID = 2.0 ** -23
"""Quaternion components are rounded to multiples of this (exact in float32 for |q| <= 1, a rotation error under
1e-7 rad): a resting cube's near-zero components would otherwise carry float32 mantissa noise at 1e-12 that no
compressor removes (66 -> 44 bytes per state in a state shard)."""


def capture(scene: Scene) -> SimState:
    """The state of ``scene`` that its observation depends on, rounded to float32 (quaternions to :data:`ORN_GRID`)."""
    poses = [scene.bc.getBasePositionAndOrientation(body) for body in scene.cubes]
    f32 = np.float32
    orn = np.round(np.array([q for _, q in poses]) / ORN_GRID) * ORN_GRID               # float64 [6, 4]
    return SimState(np.array([p for p, _ in poses], dtype=f32), orn.astype(f32), scene.arm_joints().astype(f32),
                    scene.finger_joints().astype(f32), -1 if scene.held is None else int(scene.held))


def restore(scene: Scene, state: SimState) -> None:
    """Reset ``scene``'s bodies to ``state`` kinematically. For a render-only scene: it moves no held cube with the
    hand and sets no constraint, so a scene that is simulated afterwards would drop its held cube."""
    bc = scene.bc
    for joint, q in zip(scene.arm + scene.fingers, np.concatenate([state.arm, state.fingers])):
        bc.resetJointState(scene.robot, joint, float(q))            # float32 -> float64 is exact
    for body, pos, orn in zip(scene.cubes, state.cube_pos, state.cube_orn):
        bc.resetBasePositionAndOrientation(body, pos.tolist(), orn.tolist())
    scene.held = None if state.held_cube < 0 else int(state.held_cube)


class StateRenderer:
    """A render-only scene: :meth:`observe` draws the observation of a :class:`SimState`.

    Args:
        config: the benchmark settings (colours, cameras, arm drawn or not, occlusion rule, in-hand cameras).
    """

    def __init__(self, config: C.PickPlaceConfig):
        self.config = config
        self.scene = Scene(config)

    def observe(self, state: SimState) -> Observation:
        restore(self.scene, state)
        return observe(self.scene, self.config)

    def close(self) -> None:
        if self.scene is not None:
            self.scene.close()
            self.scene = None
