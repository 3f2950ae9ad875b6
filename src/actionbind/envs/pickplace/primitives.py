"""Top-down pick and place primitives on a :class:`~actionbind.envs.pickplace.scene.Scene` (protocol §P4).

Both primitives start and end with the arm at its home pose. Transit moves are kinematic (IK, then joint
resets, a held cube teleported with the hand); the approach, the grasp, the release and the lift are
simulated. Heights come from the heightmap of the scene without the held cube (rays cast straight down at
the heightmap's pixel centres, so :func:`height_at` is exactly the max of :func:`heightmap` over its window).

Heightmap layout: ``[i, j]`` is the pixel centred at ``x = 0.35 + (i + 0.5) / 300``,
``y = -0.15 + (j + 0.5) / 300`` (rows along x, columns along y), value = surface height in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.scene import Scene

_PIXEL = (C.WORKSPACE[0][1] - C.WORKSPACE[0][0]) / C.HEIGHTMAP_SIZE
PIXEL_X = C.WORKSPACE[0][0] + (np.arange(C.HEIGHTMAP_SIZE) + 0.5) * _PIXEL   # [90] pixel centres along x
PIXEL_Y = C.WORKSPACE[1][0] + (np.arange(C.HEIGHTMAP_SIZE) + 0.5) * _PIXEL   # [90] along y
RAY_TOP = 0.30        # rays start above anything stackable and below the arm's home pose


@dataclass
class PrimitiveResult:
    """What one primitive did."""

    kind: str                 # "pick" or "place"
    target: tuple[float, float, float]   # commanded fingertip (x, y, z)
    height: float             # h, the heightmap max around (x, y)
    cube: int | None          # pick: the grasped cube or None (failed grasp); place: the released cube


# -- inverse kinematics ------------------------------------------------------------------------------------

def solve_ik(scene: Scene, pos, seed: np.ndarray | None = None, refine: int = 3) -> np.ndarray:
    """Arm joints [6] that put the TCP at ``pos`` pointing straight down.

    Solved from ``seed`` (default: the current joints), then re-solved ``refine`` times from the previous
    solution; this equals the reset-and-resolve refinement of §P4 without touching the simulation.
    """
    bc = scene.bc
    orn = bc.getQuaternionFromEuler(C.TOP_DOWN_EULER)
    q = scene.arm_joints() if seed is None else np.asarray(seed, dtype=float)
    fingers = list(scene.finger_joints())
    for _ in range(1 + refine):
        sol = bc.calculateInverseKinematics(scene.robot, scene.tcp, list(map(float, pos)), orn,
                                            currentPositions=list(q) + fingers, maxNumIterations=100,
                                            residualThreshold=1e-7)
        q = np.array(sol[:6])
    return q


def transit(scene: Scene, pos) -> None:
    """Kinematic move of the TCP to ``pos`` (a held cube comes along)."""
    scene.set_arm(solve_ik(scene, pos))


def move_line(scene: Scene, start, end, waypoints: int = C.LINE_WAYPOINTS, steps: int = C.LINE_STEPS) -> None:
    """Simulated straight-line TCP motion: ``waypoints`` IK targets, ``steps`` simulation steps each."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    q = scene.arm_joints()
    for i in range(1, waypoints + 1):
        q = solve_ik(scene, start + (end - start) * i / waypoints, seed=q, refine=0)
        scene.bc.setJointMotorControlArray(scene.robot, scene.arm, scene.pb.POSITION_CONTROL,
                                           targetPositions=list(q), forces=C.ARM_FORCES)
        scene.step(steps)


# -- heights -----------------------------------------------------------------------------------------------

def _cast_down(scene: Scene, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Surface heights [len(xs), len(ys)] under a grid of points, ignoring the robot and the held cube."""
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    frm = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, RAY_TOP)], 1)
    to = frm.copy()
    to[:, 2] = -0.01
    ignore = {scene.robot}
    if scene.held is not None:
        ignore.add(scene.cubes[scene.held])
    out = np.zeros(gx.size)
    for lo in range(0, len(frm), 8192):  # rayTestBatch takes at most 16k rays per call
        hits = scene.bc.rayTestBatch(frm[lo:lo + 8192].tolist(), to[lo:lo + 8192].tolist())
        for k, hit in enumerate(hits):
            if hit[0] >= 0 and hit[0] not in ignore:
                out[lo + k] = max(hit[3][2], 0.0)
    return out.reshape(gx.shape)


def heightmap(scene: Scene) -> np.ndarray:
    """float64 [90, 90] top-down heightmap of the workspace (see the module docstring for the layout)."""
    return _cast_down(scene, PIXEL_X, PIXEL_Y)


def height_at(scene: Scene, x: float, y: float) -> float:
    """h: the maximum heightmap value within +-1.5 cm of (x, y)."""
    xs = PIXEL_X[np.abs(PIXEL_X - x) <= C.HEIGHT_WINDOW + 1e-9]
    ys = PIXEL_Y[np.abs(PIXEL_Y - y) <= C.HEIGHT_WINDOW + 1e-9]
    if len(xs) == 0 or len(ys) == 0:
        return 0.0
    return float(_cast_down(scene, xs, ys).max())


# -- grasping ------------------------------------------------------------------------------------------------

def grasped_cube(scene: Scene) -> int | None:
    """The cube between the closed fingers, or None when the grasp failed (protocol §P4)."""
    if np.all(np.abs(scene.finger_joints() - C.FINGER_CLOSED) < C.GRASP_FAIL_TOL):
        return None
    bc = scene.bc
    touching = [k for k, body in enumerate(scene.cubes)
                if all(bc.getContactPoints(bodyA=scene.robot, bodyB=body, linkIndexA=f) for f in scene.fingers)]
    if touching:
        return touching[0]
    # The lab env's rule: the nearest cube within 5 cm in xy and 2.5 cm in z of the end effector.
    tcp = np.array(scene.tcp_pose()[0])
    pos = scene.cube_positions()
    dxy = np.linalg.norm(pos[:, :2] - tcp[:2], axis=1)
    ok = (dxy < 0.05) & (np.abs(pos[:, 2] - tcp[2]) < 0.025)
    return int(np.argmin(np.where(ok, dxy, np.inf))) if ok.any() else None


def attach(scene: Scene, cube: int) -> None:
    """Hold ``cube`` rigidly at its current pose relative to the TCP (fixed constraint, max force 50 N)."""
    bc = scene.bc
    tpos, torn = scene.tcp_pose()
    cpos, corn = bc.getBasePositionAndOrientation(scene.cubes[cube])
    ipos, iorn = bc.invertTransform(tpos, torn)
    scene.grasp_offset = bc.multiplyTransforms(ipos, iorn, cpos, corn)
    scene.constraint = bc.createConstraint(scene.robot, scene.tcp, scene.cubes[cube], -1, scene.pb.JOINT_FIXED,
                                           (0, 0, 0), scene.grasp_offset[0], (0, 0, 0),
                                           parentFrameOrientation=scene.grasp_offset[1])
    bc.changeConstraint(scene.constraint, maxForce=C.GRASP_FORCE)
    scene.held = cube


def detach(scene: Scene) -> int | None:
    cube = scene.held
    if scene.constraint is not None:
        scene.bc.removeConstraint(scene.constraint)
    scene.held, scene.constraint, scene.grasp_offset = None, None, None
    return cube


# -- the primitives ------------------------------------------------------------------------------------------

def pick(scene: Scene, x: float, y: float) -> PrimitiveResult:
    """Top-down grasp at (x, y); the hand must be empty. Ends at home, settled."""
    h = height_at(scene, x, y)
    z = max(h - C.PICK_OFFSET, C.PICK_MIN_Z)
    scene.set_fingers(0.0)
    transit(scene, (x, y, z + C.PRE_HEIGHT))
    move_line(scene, (x, y, z + C.PRE_HEIGHT), (x, y, z))
    scene.drive_fingers(C.FINGER_CLOSED)
    scene.step(C.CLOSE_STEPS)
    cube = grasped_cube(scene)
    if cube is not None:
        attach(scene, cube)
    move_line(scene, (x, y, z), (x, y, z + C.PRE_HEIGHT))
    scene.set_home()
    scene.step(C.SETTLE_STEPS)
    return PrimitiveResult("pick", (x, y, z), h, cube)


def place(scene: Scene, x: float, y: float) -> PrimitiveResult:
    """Lower the held cube onto (x, y) so its bottom ends 0.5 cm above h, release, retract, go home."""
    if scene.held is None:
        raise RuntimeError("place() needs a held cube")
    bc = scene.bc
    h = height_at(scene, x, y)
    tcp_z = scene.tcp_pose()[0][2]
    cpos, corn = bc.getBasePositionAndOrientation(scene.cubes[scene.held])
    rot = np.array(bc.getMatrixFromQuaternion(corn)).reshape(3, 3)
    bottom = cpos[2] - C.CUBE_SIZE / 2 * np.abs(rot[2]).sum()   # lowest corner of the held cube
    z = h + (tcp_z - bottom) + C.PLACE_CLEARANCE
    transit(scene, (x, y, z + C.PRE_HEIGHT))
    move_line(scene, (x, y, z + C.PRE_HEIGHT), (x, y, z))
    cube = detach(scene)
    scene.drive_fingers(0.0)
    scene.step(C.OPEN_STEPS)
    move_line(scene, (x, y, z), (x, y, z + C.PRE_HEIGHT))
    scene.set_home()
    scene.step(C.SETTLE_STEPS)
    return PrimitiveResult("place", (x, y, z), h, cube)
