"""Atari Pong and Space Invaders: deterministic ALE envs, frame preprocessing and warm-start policies.

Protocol: ``docs/protocol.md`` §A1 (environment), §A3 (warm-start policy) and §A4 (preprocessing).

Description
    The paper's Atari data (Biza et al. 2021, NS §4.3) come from gym 0.12 ``PongDeterministic-v4`` and
    ``SpaceInvadersDeterministic-v4``. ale-py 0.12 no longer registers those ids, so
    :func:`make_atari_env` rebuilds them from ``ALE/<Game>-v5`` with explicit keyword arguments: a fixed
    frameskip (4 for Pong, 3 for Space Invaders), no sticky actions and the minimal 6-action set. With
    these settings the emulator is deterministic: every reset gives the same first frame and RAM, and the
    same actions give the same RAM trajectory. All diversity in a dataset comes from the burn-in actions.

Action Space
    ``Discrete(6)``: NOOP, FIRE, RIGHT, LEFT, RIGHTFIRE, LEFTFIRE (both games). In Pong, RIGHT (2)
    moves the paddle up and LEFT (3) down.

Observation Space
    ``Box(0, 255, (210, 160, 3), uint8)`` RGB screens. :func:`preprocess_frame` turns one screen into
    the stored ``uint8 [3, 50, 50]`` frame (row crop, Lanczos resize, channels first).

Starting State
    The ROM's power-on state; identical for every seed.

Warm-start policies
    Objects with ``reset(rng)``, ``act(frame, ram, rng) -> int`` and ``describe() -> dict`` (protocol §A3).
    The original A3C agent's weights were never published, so the defaults are scripted RAM policies
    (:class:`PongTracker`, :class:`SpaceInvadersSweeper`), used epsilon-greedily through
    :class:`EpsilonGreedy`. A trained agent can be plugged in with the same three methods.

Version History
    * v0: ``ALE/*-v5`` with frameskip 4/3 and ``repeat_action_probability=0``; scripted warm start.

This module never imports torch; ale-py is imported only inside :func:`make_atari_env`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from actionbind.errors import ActionbindError

NUM_ACTIONS = 6
ACTION_MEANINGS = ("NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE")
FRAME_SIZE = 50          # stored frames are FRAME_SIZE x FRAME_SIZE (protocol §A4)
SCREEN_SHAPE = (210, 160, 3)


@dataclass(frozen=True)
class RamObject:
    """An object whose screen position the RAM holds (protocol §A3's addresses), for the binding analysis."""

    name: str
    row: int | None                   # RAM address of its vertical position (None: not tracked)
    col: int | None                   # RAM address of its horizontal position (None: not tracked)
    absent_if_zero: int | None = None  # RAM address that reads 0 while the object is off the screen


@dataclass(frozen=True)
class AtariGame:
    """The fixed settings of one game (protocol §A1, §A2 and §A4)."""

    name: str
    env_id: str
    frameskip: int
    crop_rows: tuple[int, int]        # frame[crop_rows[0]:crop_rows[1]], all 160 columns kept
    burnin: tuple[int, int]           # burn-in length b = rng.integers(lo, hi), hi exclusive
    start_lives: int                  # ale.lives() at reset (Pong reports 0 throughout)
    objects: tuple[RamObject, ...] = ()  # objects the RAM locates; the first is the agent every action moves


GAMES: dict[str, AtariGame] = {
    "pong": AtariGame("pong", "ALE/Pong-v5", frameskip=4, crop_rows=(35, 190), burnin=(58, 100), start_lives=0,
                      objects=(RamObject("agent paddle", row=51, col=None), RamObject("ball", row=54, col=49,
                               absent_if_zero=54), RamObject("computer paddle", row=50, col=None))),
    "spaceinvaders": AtariGame("spaceinvaders", "ALE/SpaceInvaders-v5", frameskip=3, crop_rows=(30, 200),
                               burnin=(50, 300), start_lives=3, objects=(RamObject("agent cannon", row=None, col=28),)),
}


def ram_positions(game: str, ram: np.ndarray) -> np.ndarray:
    """Positions of the game's RAM objects: ram uint8 [..., 128] -> float64 [..., J, 2] (row, column) in RAM
    units. An axis the RAM does not track is 0 (a constant, so it adds nothing to a fit); an object off the
    screen (the ball between points) is NaN."""
    ram = np.asarray(ram)
    if ram.shape[-1:] != (128,):
        raise ActionbindError(f"ram_positions expects [..., 128] RAM bytes, got shape {ram.shape}")
    objects = get_game(game).objects
    out = np.zeros((*ram.shape[:-1], len(objects), 2))
    for j, obj in enumerate(objects):
        for c, addr in enumerate((obj.row, obj.col)):
            if addr is not None:
                out[..., j, c] = ram[..., addr]
        if obj.absent_if_zero is not None:
            out[ram[..., obj.absent_if_zero] == 0, j] = np.nan
    return out


def get_game(game: str) -> AtariGame:
    """The settings of ``game`` ("pong" or "spaceinvaders"); an unknown name raises ActionbindError."""
    try:
        return GAMES[game]
    except (KeyError, TypeError):
        raise ActionbindError(f"unknown Atari game {game!r}; known games: {', '.join(sorted(GAMES))}") from None


def make_atari_env(game: str, render_mode: str | None = None):
    """Build the deterministic Gymnasium env of ``game`` (protocol §A1).

    Args:
        game: "pong" or "spaceinvaders".
        render_mode: passed to ``gym.make`` (None or "rgb_array").

    Returns:
        ``gym.make("ALE/<Game>-v5", frameskip=4 or 3, repeat_action_probability=0.0,
        full_action_space=False)``. RAM is ``env.unwrapped.ale.getRAM()`` and lives ``env.unwrapped.ale.lives()``.

    Raises:
        ActionbindError: for an unknown game, or when ale-py is not installed.
    """
    spec = get_game(game)
    try:
        import ale_py
    except ImportError:
        raise ActionbindError("the Atari environments need ale-py: pip install 'actionbind[atari]'") from None
    import gymnasium as gym

    gym.register_envs(ale_py)  # importing ale_py registers the ids already; this makes it explicit
    return gym.make(spec.env_id, frameskip=spec.frameskip, repeat_action_probability=0.0,
                    full_action_space=False, render_mode=render_mode)


def preprocess_frame(frame: np.ndarray, game: str) -> np.ndarray:
    """Crop rows, resize to 50x50 with Pillow's Lanczos filter, move channels first (protocol §A4).

    Args:
        frame: one RGB screen, uint8 [210, 160, 3].
        game: "pong" (rows 35:190) or "spaceinvaders" (rows 30:200).

    Returns:
        uint8 [3, 50, 50].
    """
    from PIL import Image

    r0, r1 = get_game(game).crop_rows
    frame = np.asarray(frame)
    if frame.shape != SCREEN_SHAPE or frame.dtype != np.uint8:
        raise ActionbindError(f"preprocess_frame expects a uint8 {SCREEN_SHAPE} screen, "
                              f"got {frame.dtype} {frame.shape}")
    img = Image.fromarray(frame[r0:r1]).resize((FRAME_SIZE, FRAME_SIZE), Image.Resampling.LANCZOS)
    return np.ascontiguousarray(np.asarray(img, dtype=np.uint8).transpose(2, 0, 1))  # [3, 50, 50]


# ---------------------------------------------------------------------------------------------------------
# Warm-start policies (protocol §A3)
# ---------------------------------------------------------------------------------------------------------

@runtime_checkable
class WarmStartPolicy(Protocol):
    """What the collector needs from a burn-in policy.

    ``reset(rng)`` is called at the start of every episode and must clear all per-episode state (the
    collector relies on it for results that do not depend on the worker count). ``act`` gets the raw
    screen (uint8 [210, 160, 3]), the RAM (uint8 [128]) and the episode's generator, and returns an
    action in 0..5. ``describe()`` returns a JSON-able dict (``name``, ``kind``, parameters) recorded in
    the dataset metadata. Policies used with ``workers > 1`` must be picklable.
    """

    def reset(self, rng: np.random.Generator) -> None: ...

    def act(self, frame: np.ndarray, ram: np.ndarray, rng: np.random.Generator) -> int: ...

    def describe(self) -> dict[str, Any]: ...


class UniformRandom:
    """A uniformly random action from the 6, every step."""

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def act(self, frame: np.ndarray, ram: np.ndarray, rng: np.random.Generator) -> int:
        return int(rng.integers(NUM_ACTIONS))

    def describe(self) -> dict[str, Any]:
        return {"name": "uniform_random", "kind": "uniform"}


class PongTracker:
    """Move the right (green) paddle towards the ball's height, read from the RAM (protocol §A3).

    ``d = RAM[51] - RAM[54] + offset`` is the paddle centre minus the ball centre in pixels. The policy
    plays RIGHT (up) if ``d > deadzone``, LEFT (down) if ``d < -deadzone``, NOOP otherwise, and NOOP while
    no ball is in play (``RAM[54] == 0``). At eps = 0 it concedes no point over thousands of steps.
    """

    PADDLE_Y, BALL_Y = 51, 54

    def __init__(self, deadzone: int = 4, offset: int = 7):
        self.deadzone = int(deadzone)
        self.offset = int(offset)

    def reset(self, rng: np.random.Generator) -> None:
        pass  # memoryless

    def act(self, frame: np.ndarray, ram: np.ndarray, rng: np.random.Generator) -> int:
        ball = int(ram[self.BALL_Y])
        if ball == 0:
            return 0
        d = int(ram[self.PADDLE_Y]) - ball + self.offset
        if d > self.deadzone:
            return 2  # RIGHT: paddle up
        if d < -self.deadzone:
            return 3  # LEFT: paddle down
        return 0

    def describe(self) -> dict[str, Any]:
        return {"name": "pong_tracker", "kind": "scripted", "deadzone": self.deadzone, "offset": self.offset,
                "ram": {"paddle_y": self.PADDLE_Y, "ball_y": self.BALL_Y}}


class SpaceInvadersSweeper:
    """Sweep the cannon between two walls while firing (protocol §A3).

    The direction starts at +1 each episode, flips to -1 when ``RAM[28] >= right`` and back to +1 when
    ``RAM[28] <= left``; the action is RIGHTFIRE (4) for +1 and LEFTFIRE (5) for -1. At eps = 0 it
    scores about 400 before game over.
    """

    CANNON_X = 28

    def __init__(self, left: int = 40, right: int = 115):
        self.left = int(left)
        self.right = int(right)
        self.direction = 1

    def reset(self, rng: np.random.Generator) -> None:
        self.direction = 1

    def act(self, frame: np.ndarray, ram: np.ndarray, rng: np.random.Generator) -> int:
        x = int(ram[self.CANNON_X])
        if x >= self.right:
            self.direction = -1
        elif x <= self.left:
            self.direction = 1
        return 4 if self.direction > 0 else 5

    def describe(self) -> dict[str, Any]:
        return {"name": "spaceinvaders_sweeper", "kind": "scripted", "left": self.left, "right": self.right,
                "ram": {"cannon_x": self.CANNON_X}}


class EpsilonGreedy:
    """With probability ``eps`` a uniformly random action, otherwise the wrapped policy's (protocol §A2, step 2).

    The wrapped policy is queried on every step, also when its action is replaced, so that a stateful
    policy (e.g. a recurrent agent) sees every frame. Random draws per step: the policy's own, then one
    ``rng.random()``, then ``rng.integers(6)`` only when the random action is taken.
    """

    def __init__(self, policy: WarmStartPolicy, eps: float = 0.5):
        if not 0.0 <= float(eps) <= 1.0:
            raise ActionbindError(f"eps must be in [0, 1], got {eps}")
        for method in ("reset", "act", "describe"):
            if not callable(getattr(policy, method, None)):
                raise ActionbindError(f"warm-start policy {policy!r} has no {method}() method (see WarmStartPolicy)")
        self.policy = policy
        self.eps = float(eps)

    def reset(self, rng: np.random.Generator) -> None:
        self.policy.reset(rng)

    def act(self, frame: np.ndarray, ram: np.ndarray, rng: np.random.Generator) -> int:
        action = int(self.policy.act(frame, ram, rng))
        if not 0 <= action < NUM_ACTIONS:
            raise ActionbindError(f"warm-start policy {self.policy.describe().get('name')!r} returned action "
                                  f"{action}, expected 0..{NUM_ACTIONS - 1}")
        if rng.random() < self.eps:
            action = int(rng.integers(NUM_ACTIONS))
        return action

    def describe(self) -> dict[str, Any]:
        inner = self.policy.describe()
        return {"name": "epsilon_greedy", "kind": inner.get("kind", "custom"), "eps": self.eps, "policy": inner}


SCRIPTED_POLICIES = {"pong": PongTracker, "spaceinvaders": SpaceInvadersSweeper}


def warmstart_policy(game: str, kind: str = "scripted") -> WarmStartPolicy:
    """The shipped warm-start policy of ``game``: ``kind`` "scripted" (the default) or "uniform"."""
    get_game(game)
    if kind == "scripted":
        return SCRIPTED_POLICIES[game]()
    if kind == "uniform":
        return UniformRandom()
    raise ActionbindError(f"unknown warm-start policy kind {kind!r}; known: scripted, uniform")
