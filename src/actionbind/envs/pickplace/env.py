"""Robotic pick-and-place with six cubes: a UR5 with a box gripper in PyBullet (``docs/protocol.md`` §P1-P11), the
robot benchmark of Biza et al. (2022) §4.1 after FWM (Biza et al., 2022b).

## Description
Six 3 cm cubes (slot k = cube k, fixed colours red, blue, green, orange, yellow, purple) lie in a 30 x 30 cm
workspace in front of a UR5. Each action is one top-down primitive at (x, y): a pick when the hand is
empty, a place when it holds a cube. The fingertip height comes from a heightmap of the scene (protocol §P4).
The arm is at its home pose, out of the way, whenever an observation is taken. ``task`` selects the goal
check that ends an episode with reward 1: ``"tower"`` (training: a tower of 4), or the zero-shot
``"wall"``, ``"stairs"``, ``"two-towers"``, ``"three-towers"`` (see :mod:`.tasks`).

## Action Space
``Box([0.35, -0.15], [0.65, 0.15], (2,), float32)``: (x, y) of the primitive in metres, robot base at the
origin. A finite action outside the workspace is clipped to it (protocol §P4) and ``info["clipped"]`` is True;
an action that is not two finite numbers raises :class:`~actionbind.errors.ActionbindError`.

## Observation Space
``Dict(crops=Box(0, 255, (6, 2, 3, 18, 18), uint8), boxes=Box(0, 90, (6, 2, 4), int16),
held=Box(0, 1, (6,), uint8))``: per object and side view (A front, B side) the RGB crop of its box in the
90 x 90 image and the box (row0, col0, row1, col1; end-exclusive); a held cube's crops are the two in-hand
views and its boxes the whole image. :func:`~actionbind.envs.pickplace.observe.factored_state` turns
this into the model input float32 [6, 14, 18, 18] (RGB + 4 coordinate channels per view).

## Rewards
1.0 on the step that reaches the task's goal, else 0.0.

## Starting State
Cube centres (x, y) uniform in the workspace shrunk by 4.5 cm per side, pairwise >= 7.2 cm apart, drawn
from ``self.np_random``; dropped from 5 cm and settled for 50 steps. ``reset(options={"spawn": xy})`` with
xy [6, 2] (and optionally ``"yaw"`` [6]) replays a given start; equal seeds give equal episodes.

## Episode End
Terminated when the goal holds or the episode became invalid (a cube outside the hand left the workspace by
more than 2 cm; ``info["invalid"]``); truncated after ``config.max_actions`` (20) actions.

## Info
``positions`` float64 [6, 3] true cube centres (a held cube at its in-hand position), ``held`` bool [6],
``success``, ``invalid``, ``fallbacks`` (boxes from the occlusion fallback in this state), ``spawn`` and
``yaw`` (reset only); after a step also ``action`` (the executed, clipped (x, y)), ``clipped``,
``action_type`` ("pick" or "place"), ``cube`` (the cube grasped or released, -1 for a failed grasp) and
``step`` (actions so far).

``env.last_state`` is the :class:`~actionbind.envs.pickplace.simstate.SimState` (cube poses, arm and finger
joints, held cube) the last observation was drawn from, ``env.last_observation`` that observation with its full
images; the state redraws the observation bit for bit (:class:`~actionbind.envs.pickplace.simstate.StateRenderer`).

## Version History
- v0: first release.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace import primitives
from actionbind.envs.pickplace.observe import Observation
from actionbind.envs.pickplace.scene import Scene
from actionbind.envs.pickplace.simstate import SimState, StateRenderer, capture
from actionbind.envs.pickplace.tasks import check_task, goal_reached
from actionbind.errors import ActionbindError

ACTION_LOW, ACTION_HIGH = C.WORKSPACE_LOW, C.WORKSPACE_HIGH


def validate_action(action: Any) -> np.ndarray:
    """float64 (x, y) from ``action``, or an ActionbindError for anything but two finite numbers."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ActionbindError(f"a pick-and-place action must be (x, y) in metres, got {action!r}") from None
    if a.shape != (2,):
        raise ActionbindError(f"a pick-and-place action must be (x, y) in metres with shape (2,), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ActionbindError(f"a pick-and-place action must be finite, got {a.tolist()}")
    return a


class PickPlaceEnv(gym.Env):
    """Six-cube pick and place (see the module docstring for the full description).

    Args:
        task: goal check that ends an episode: "tower", "wall", "stairs", "two-towers", "three-towers".
        config: the benchmark's settings; keyword overrides (``colors="red"``, ``max_actions=...``, ...)
            replace its fields.
        render_mode: "rgb_array" (both side views side by side) or None.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, task: str = "tower", config: C.PickPlaceConfig | None = None,
                 render_mode: str | None = None, **overrides: Any):
        self.task = check_task(task)
        base = config or C.PickPlaceConfig()
        try:
            self.config = dataclasses.replace(base, **overrides) if overrides else base
        except TypeError as e:
            fields = ", ".join(f.name for f in dataclasses.fields(C.PickPlaceConfig))
            raise ActionbindError(f"PickPlaceEnv: {e}; the config fields are {fields}") from None
        if render_mode not in (None, "rgb_array"):
            raise ActionbindError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.render_mode = render_mode
        K, n = C.NUM_CUBES, C.CROP_SIZE
        self.observation_space = spaces.Dict({
            "crops": spaces.Box(0, 255, (K, 2, 3, n, n), dtype=np.uint8),
            "boxes": spaces.Box(0, C.IMAGE_SIZE, (K, 2, 4), dtype=np.int16),
            "held": spaces.Box(0, 1, (K,), dtype=np.uint8),
        })
        self.action_space = spaces.Box(ACTION_LOW.astype(np.float32), ACTION_HIGH.astype(np.float32),
                                       dtype=np.float32)
        self.scene = Scene(self.config)
        # Observations are drawn from the captured state in a second, render-only scene, never from the physics
        # scene: so a stored state redraws the same pixels (simstate.py says why).
        self.renderer = StateRenderer(self.config)
        self.steps = 0
        self.actions_taken = 0           # primitives over the env's lifetime (collection statistics)
        self.last_observation: Observation | None = None
        self.last_state: SimState | None = None

    def _observe(self) -> tuple[dict, dict]:
        state = capture(self.scene)
        obs = self.renderer.observe(state)
        self.last_state, self.last_observation = state, obs
        fallbacks = int(obs.fallback.sum())
        positions, held = self.scene.cube_positions(), self.scene.held_mask()
        info = {"positions": positions, "held": held, "success": goal_reached(self.task, positions, held),
                "invalid": bool(self.scene.free_cubes_outside()), "fallbacks": fallbacks}
        return obs.as_dict(), info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        if "spawn" in options:
            xy = np.asarray(options["spawn"], dtype=float)
            yaw = np.asarray(options.get("yaw", np.zeros(C.NUM_CUBES)), dtype=float)
            if xy.shape != (C.NUM_CUBES, 2) or yaw.shape != (C.NUM_CUBES,):
                raise ActionbindError(f"reset options: spawn must be [6, 2] and yaw [6], got {xy.shape}, {yaw.shape}")
        else:
            xy, yaw = self.scene.sample_spawn(self.np_random)
        self.scene.spawn(xy, yaw)
        self.steps = 0
        obs, info = self._observe()
        info.update(spawn=xy, yaw=yaw)
        return obs, info

    def step(self, action):
        raw = validate_action(action)
        a = np.clip(raw, ACTION_LOW, ACTION_HIGH)
        if self.scene.held is None:
            result = primitives.pick(self.scene, float(a[0]), float(a[1]))
        else:
            result = primitives.place(self.scene, float(a[0]), float(a[1]))
        self.steps += 1
        self.actions_taken += 1
        obs, info = self._observe()
        terminated = info["success"] or info["invalid"]
        truncated = not terminated and self.steps >= self.config.max_actions
        info.update(action=a, clipped=bool(np.any(a != raw)), action_type=result.kind,
                    cube=-1 if result.cube is None else int(result.cube), step=self.steps)
        return obs, float(info["success"]), terminated, truncated, info

    def render(self):
        """Both side views side by side [90, 180, 3] uint8 with ``render_mode="rgb_array"``; None without one."""
        if self.render_mode is None:
            return None
        if self.last_observation is None:
            raise ActionbindError("render() before reset()")
        return np.concatenate(list(self.last_observation.views), axis=1)   # [90, 180, 3]

    def save_png(self, path, scale: int = 3):
        """Write the last observation (side views with boxes, crops, in-hand views, heightmap) to a PNG."""
        from actionbind.envs.pickplace.viz import render_png

        if self.last_observation is None:
            raise ActionbindError("save_png() before reset()")
        return render_png(self.last_observation, path, heightmap=primitives.heightmap(self.scene), scale=scale,
                          title=f"{self.task}  step {self.steps}")

    def close(self):
        if getattr(self, "scene", None) is not None:
            self.scene.close()
            self.scene = None
        if getattr(self, "renderer", None) is not None:
            self.renderer.close()
            self.renderer = None
