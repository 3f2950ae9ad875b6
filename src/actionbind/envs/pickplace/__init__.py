"""Robotic pick and place with six cubes (``docs/protocol.md``, §P1-P11); the simulator needs the
``[robot]`` extra (pybullet, example-robot-data), imported only when an env or scene is made.

| module | holds |
|---|---|
| ``config`` | the benchmark's constants and :class:`PickPlaceConfig` (the [D] choices) |
| ``scene`` | the PyBullet client: floor, UR5 + box gripper URDF, cubes, spawning |
| ``primitives`` | IK, heightmap, pick and place |
| ``observe`` | side and in-hand cameras, segmentation crops, coordinate channels, :func:`factored_state` |
| ``tasks`` | goal checks and optimal plans of the five tasks |
| ``experts`` | the plan expert (demos) and the noisy 70/30 training-data policy |
| ``env`` | :class:`PickPlaceEnv`, registered as ``actionbind/PickPlace-v0`` (kwarg ``task``) |
| ``viz`` | :func:`render_png` of one observation |
"""

from actionbind.envs.pickplace.config import PickPlaceConfig
from actionbind.envs.pickplace.env import PickPlaceEnv
from actionbind.envs.pickplace.experts import NoisyDataPolicy, PlanExpert, tower_expert_action
from actionbind.envs.pickplace.observe import coord_channels, factored_state
from actionbind.envs.pickplace.tasks import TASKS, TRAIN_TASK, ZERO_SHOT_TASKS, goal_reached, plan

__all__ = ["PickPlaceConfig", "PickPlaceEnv", "NoisyDataPolicy", "PlanExpert", "tower_expert_action",
           "coord_channels", "factored_state", "TASKS", "TRAIN_TASK", "ZERO_SHOT_TASKS", "goal_reached", "plan"]
