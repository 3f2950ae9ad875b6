"""Environments, registered with Gymnasium under the ``actionbind/`` namespace on import.

| id | env | episode length |
|---|---|---|
| ``actionbind/ShapesTrain-v0`` / ``actionbind/ShapesEval-v0`` | 2D Shapes | 100 / 10 steps |
| ``actionbind/CubesTrain-v0`` / ``actionbind/CubesEval-v0`` | 3D Cubes | 100 / 10 steps |
| ``actionbind/PickPlace-v0`` (kwarg ``task``) | UR5 pick and place, six cubes | at most 20 actions |

Every env renders only when made with ``render_mode="rgb_array"`` (Gymnasium's convention; observations are
images either way).
"""

from gymnasium.envs.registration import register, registry

GRIDWORLD_IDS = {
    "actionbind/ShapesTrain-v0": ("shapes", 100),
    "actionbind/ShapesEval-v0": ("shapes", 10),
    "actionbind/CubesTrain-v0": ("cubes", 100),
    "actionbind/CubesEval-v0": ("cubes", 10),
}

for _id, (_render, _steps) in GRIDWORLD_IDS.items():
    if _id not in registry:
        register(id=_id, entry_point="actionbind.envs.gridworld:GridWorld", max_episode_steps=_steps,
                 kwargs={"render_type": _render})

# Robotic pick and place (needs the [robot] extra only when an env is made): ``task`` picks the goal check,
# one of "tower" (training), "wall", "stairs", "two-towers", "three-towers".
if "actionbind/PickPlace-v0" not in registry:
    register(id="actionbind/PickPlace-v0", entry_point="actionbind.envs.pickplace.env:PickPlaceEnv",
             kwargs={"task": "tower"}, max_episode_steps=20)    # the env's own default of max_actions
