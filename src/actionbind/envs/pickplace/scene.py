"""The PyBullet scene: one DIRECT client with a floor, a UR5 with a box gripper, and six cubes (protocol §P1-P3).

The UR5 comes from the ``example-robot-data`` wheel; its URDF is rewritten with absolute mesh paths and
the gripper links of protocol §P2 are appended under ``tool0``, so the arm and gripper load as one body:

| link | geometry (tool0 frame: x = closing axis, z = out of the flange) | joint |
|---|---|---|
| ``palm`` | box 8.5 x 2.5 x 0.5 cm at z = 0.25 cm | fixed to tool0 |
| ``finger_left``, ``finger_right`` | 0.5 x 2.5 x 6 cm at x = -/+4, z = 3.5 cm | prismatic, +/-x, 0 open, 0.036 shut |
| ``tcp`` | the fingertip midpoint, z = 6.5 cm | fixed |

Nothing is downloaded at run time; missing packages raise :class:`ActionbindError` naming the extra.
"""

from __future__ import annotations

import importlib.metadata
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from actionbind.envs.pickplace import config as C
from actionbind.errors import ActionbindError

INSTALL_HINT = "pip install 'actionbind[robot]'"
UR5_URDF = "example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
              "wrist_3_joint")
FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")


def import_pybullet():
    """The ``pybullet`` module, or an ActionbindError naming the ``[robot]`` extra."""
    try:
        import pybullet
        import pybullet_data  # noqa: F401
        from pybullet_utils import bullet_client  # noqa: F401
    except ImportError:
        raise ActionbindError(f"the pick-and-place env needs pybullet: {INSTALL_HINT}") from None
    return pybullet


def robot_share_dir() -> Path:
    """``.../site-packages/cmeel.prefix/share`` of ``example-robot-data`` (the root of its ``package://`` paths)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ActionbindError(f"the pick-and-place env needs the UR5 model of example-robot-data: {INSTALL_HINT}") \
            from None
    share = Path(str(dist.locate_file("cmeel.prefix/share")))
    if not (share / UR5_URDF).is_file():
        raise ActionbindError(f"example-robot-data is installed but {share / UR5_URDF} is missing; reinstall it "
                              f"with {INSTALL_HINT}")
    return share


def _box_link(name: str, size: tuple[float, float, float], xyz: tuple[float, float, float],
              rgba: str = "0.25 0.25 0.25 1") -> str:
    s, o = " ".join(f"{v:g}" for v in size), " ".join(f"{v:g}" for v in xyz)
    # An explicit tiny inertial: without one PyBullet gives the link 1 kg.
    return (f'<link name="{name}"><visual><origin xyz="{o}"/><geometry><box size="{s}"/></geometry>'
            f'<material name="{name}_mat"><color rgba="{rgba}"/></material></visual>'
            f'<collision><origin xyz="{o}"/><geometry><box size="{s}"/></geometry></collision>'
            f'<inertial><origin xyz="{o}"/><mass value="0.01"/>'
            f'<inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>')


def gripper_urdf() -> str:
    """URDF elements of the two-finger box gripper (protocol §P2), to be inserted into the UR5's ``<robot>``."""
    lim = f'<limit lower="0" upper="{C.FINGER_CLOSED}" effort="{C.FINGER_FORCE}" velocity="1"/>'
    return "".join([
        _box_link("palm", (0.085, 0.025, 0.005), (0, 0, 0.0025)),
        '<joint name="palm_joint" type="fixed"><parent link="tool0"/><child link="palm"/></joint>',
        _box_link("finger_left", (0.005, 0.025, 0.06), (-0.04, 0, 0.035)),
        '<joint name="finger_left_joint" type="prismatic"><parent link="palm"/><child link="finger_left"/>'
        f'<axis xyz="1 0 0"/>{lim}</joint>',
        _box_link("finger_right", (0.005, 0.025, 0.06), (0.04, 0, 0.035)),
        '<joint name="finger_right_joint" type="prismatic"><parent link="palm"/><child link="finger_right"/>'
        f'<axis xyz="-1 0 0"/>{lim}</joint>',
        '<link name="tcp"><inertial><mass value="0.001"/>'
        '<inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial></link>',
        '<joint name="tcp_joint" type="fixed"><parent link="palm"/><child link="tcp"/>'
        '<origin xyz="0 0 0.065"/></joint>',
    ])


def robot_urdf(share: Path | None = None) -> str:
    """The UR5 URDF text with absolute mesh paths and the box gripper appended."""
    share = share or robot_share_dir()
    text = (share / UR5_URDF).read_text()
    text = text.replace("package://", str(share) + os.sep)
    return text.replace("</robot>", gripper_urdf() + "</robot>")


class Scene:
    """One PyBullet DIRECT client holding the floor, the robot and the cubes.

    Args:
        config: the benchmark settings (colours, yaw).

    Attributes:
        bc: the ``BulletClient`` (every pybullet call bound to this scene's client).
        robot: body id of the arm + gripper; ``arm`` and ``fingers`` its joint indices, ``tcp`` the link index.
        cubes: body ids of cubes 0..5 (slot k = cube k).
        held: the index of the cube in the hand, or None; ``constraint`` its fixed constraint id.
    """

    def __init__(self, config: C.PickPlaceConfig | None = None):
        pb = import_pybullet()
        import pybullet_data
        from pybullet_utils import bullet_client

        self.config = config or C.PickPlaceConfig()
        self.pb = pb
        self.bc = bullet_client.BulletClient(connection_mode=pb.DIRECT)
        bc = self.bc
        bc.setGravity(0, 0, C.GRAVITY)
        bc.setTimeStep(C.TIME_STEP)
        bc.setPhysicsEngineParameter(deterministicOverlappingPairs=1)

        bc.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.floor = bc.loadURDF("plane.urdf")
        bc.changeVisualShape(self.floor, -1, textureUniqueId=-1, rgbaColor=C.FLOOR_RGBA)

        with tempfile.TemporaryDirectory(prefix="actionbind-ur5-") as tmp:
            path = Path(tmp) / "ur5_box_gripper.urdf"
            path.write_text(robot_urdf())
            self.robot = bc.loadURDF(str(path), basePosition=(0, 0, 0), useFixedBase=True)
        joints = {bc.getJointInfo(self.robot, j)[1].decode(): j for j in range(bc.getNumJoints(self.robot))}
        links = {bc.getJointInfo(self.robot, j)[12].decode(): j for j in range(bc.getNumJoints(self.robot))}
        self.arm = [joints[n] for n in ARM_JOINTS]
        self.fingers = [joints[n] for n in FINGER_JOINTS]
        self.tcp = links["tcp"]
        for f in self.fingers:
            bc.changeDynamics(self.robot, f, lateralFriction=1.0)
        if not self.config.show_arm:  # alpha 0: TinyRenderer skips the arm's meshes; the gripper stays
            gripper = {links["palm"], *self.fingers}
            for shape in bc.getVisualShapeData(self.robot):
                if shape[1] not in gripper:
                    bc.changeVisualShape(self.robot, shape[1], rgbaColor=(1, 1, 1, 0))

        half = [C.CUBE_SIZE / 2] * 3
        col = bc.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        self.cubes = []
        for k, rgba in enumerate(C.COLORS[self.config.colors]):
            vis = bc.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
            body = bc.createMultiBody(C.CUBE_MASS, col, vis, basePosition=(0.2 + 0.05 * k, -0.5, C.CUBE_SIZE / 2))
            bc.changeDynamics(body, -1, lateralFriction=C.CUBE_FRICTION)
            self.cubes.append(body)
        self.held: int | None = None
        self.constraint: int | None = None
        self.grasp_offset: tuple[Any, Any] | None = None  # cube pose in the tcp frame while held
        self.set_home()
        self._snapshot = bc.saveState()  # restored at every spawn so an episode never depends on earlier ones

    # -- robot state ---------------------------------------------------------------------------------------
    def set_arm(self, q) -> None:
        """Set the arm joints kinematically and hold them there; a held cube is teleported with the hand."""
        bc = self.bc
        for j, v in zip(self.arm, q):
            bc.resetJointState(self.robot, j, float(v))
        bc.setJointMotorControlArray(self.robot, self.arm, self.pb.POSITION_CONTROL, targetPositions=list(q),
                                     forces=C.ARM_FORCES)
        if self.held is not None:
            pos, orn = self.tcp_pose()
            cpos, corn = bc.multiplyTransforms(pos, orn, *self.grasp_offset)
            bc.resetBasePositionAndOrientation(self.cubes[self.held], cpos, corn)
            bc.resetBaseVelocity(self.cubes[self.held], (0, 0, 0), (0, 0, 0))

    def set_fingers(self, value: float) -> None:
        """Set both fingers kinematically (0 open, 0.036 closed) and hold them there."""
        for f in self.fingers:
            self.bc.resetJointState(self.robot, f, value)
        self.drive_fingers(value)

    def drive_fingers(self, value: float) -> None:
        """Command both fingers towards ``value`` (30 N, position gain 0.02); the simulation moves them."""
        self.bc.setJointMotorControlArray(self.robot, self.fingers, self.pb.POSITION_CONTROL,
                                          targetPositions=[value, value], forces=[C.FINGER_FORCE] * 2,
                                          positionGains=[C.FINGER_GAIN] * 2)

    def set_home(self) -> None:
        self.set_arm(C.HOME_JOINTS)

    def arm_joints(self) -> np.ndarray:
        return np.array([s[0] for s in self.bc.getJointStates(self.robot, self.arm)])

    def finger_joints(self) -> np.ndarray:
        return np.array([s[0] for s in self.bc.getJointStates(self.robot, self.fingers)])

    def tcp_pose(self) -> tuple[tuple, tuple]:
        """World (position, quaternion) of the fingertip frame."""
        s = self.bc.getLinkState(self.robot, self.tcp, computeForwardKinematics=True)
        return s[4], s[5]

    # -- cubes ---------------------------------------------------------------------------------------------
    def cube_positions(self) -> np.ndarray:
        """float64 [6, 3]: true cube centres in metres (a held cube at its in-hand position)."""
        return np.array([self.bc.getBasePositionAndOrientation(b)[0] for b in self.cubes])

    def held_mask(self) -> np.ndarray:
        """bool [6]: True for the cube in the hand."""
        mask = np.zeros(C.NUM_CUBES, dtype=bool)
        if self.held is not None:
            mask[self.held] = True
        return mask

    def step(self, n: int) -> None:
        for _ in range(n):
            self.bc.stepSimulation()

    def sample_spawn(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Random non-overlapping start (protocol §P3): xy [6, 2] and yaw [6], drawn from ``rng`` only."""
        (x0, x1), (y0, y1) = C.WORKSPACE
        s = C.SPAWN_SHRINK
        while True:  # rejection sampling; a dead end (rare) restarts the whole draw
            xy: list[np.ndarray] = []
            for _ in range(1000):
                cand = np.array([rng.uniform(x0 + s, x1 - s), rng.uniform(y0 + s, y1 - s)])
                if all(np.linalg.norm(cand - q) >= C.SPAWN_MIN_DIST for q in xy):
                    xy.append(cand)
                    if len(xy) == C.NUM_CUBES:
                        break
            if len(xy) == C.NUM_CUBES:
                break
        yaw = rng.uniform(0, np.pi / 2, C.NUM_CUBES) if self.config.random_yaw else np.zeros(C.NUM_CUBES)
        return np.array(xy), yaw

    def spawn(self, xy: np.ndarray, yaw: np.ndarray | None = None) -> None:
        """Restore the empty start state, drop the cubes at ``xy`` [6, 2] from 5 cm, and let them settle."""
        if self.constraint is not None:
            self.bc.removeConstraint(self.constraint)
        self.held, self.constraint, self.grasp_offset = None, None, None
        self.bc.restoreState(self._snapshot)
        yaw = np.zeros(C.NUM_CUBES) if yaw is None else yaw
        for body, (x, y), a in zip(self.cubes, np.asarray(xy, dtype=float), yaw):
            orn = self.bc.getQuaternionFromEuler((0, 0, float(a)))
            self.bc.resetBasePositionAndOrientation(body, (x, y, C.SPAWN_DROP_Z), orn)
            self.bc.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))
        self.set_home()
        self.set_fingers(0.0)
        self.step(C.SPAWN_SETTLE_STEPS)

    def free_cubes_outside(self, margin: float = C.INVALID_MARGIN) -> list[int]:
        """Indices of cubes not in the hand whose centre lies beyond the workspace + ``margin``."""
        pos = self.cube_positions()
        (x0, x1), (y0, y1) = C.WORKSPACE
        out = ((pos[:, 0] < x0 - margin) | (pos[:, 0] > x1 + margin) | (pos[:, 1] < y0 - margin)
               | (pos[:, 1] > y1 + margin))
        return [k for k in np.flatnonzero(out) if k != self.held]

    def close(self) -> None:
        if self.bc._client >= 0:
            self.bc.disconnect()
