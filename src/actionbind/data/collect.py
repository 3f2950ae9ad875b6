"""Dataset collection for the grid worlds: uniformly random actions, one HDF5 file per dataset.

Default mode gives each episode its own seed derived from ``(seed, episode)``, so results do not depend
on the number of worker processes. ``legacy=True`` reproduces the paper's episodes exactly (one position RNG
carried across episodes, one action RNG), which forces a single process.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from actionbind.progress import progress_bar

from actionbind.envs import GRIDWORLD_IDS  # importing registers the env ids
from actionbind.data.hdf5 import EpisodeWriter
from actionbind import interrupt
from actionbind.data.pool import ordered_chunks
from actionbind.envs.gridworld import NUM_OBJECTS
from actionbind.errors import ActionbindError

CHUNK = 25  # episodes per worker task


def _make(env_id: str, **kwargs) -> gym.Env:
    if env_id not in GRIDWORLD_IDS:
        raise ActionbindError(f"unknown env {env_id!r} for grid-world collection; known: {', '.join(GRIDWORLD_IDS)}")
    return gym.make(env_id, **kwargs)


def _episode(env: gym.Env, steps: int, action_rng, legacy: bool, seed: int | None):
    obs, info = env.reset(seed=seed)
    frames = [obs]
    positions = [info["positions"]]
    actions = np.empty(steps, dtype=np.int64)
    for t in range(steps):
        a = int(action_rng.randint(20)) if legacy else int(action_rng.integers(env.action_space.n))
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or (truncated and t < steps - 1):
            raise RuntimeError("grid-world episode ended early")
        actions[t] = a
        frames.append(obs)
        positions.append(info["positions"])
    return np.stack(frames), actions, np.stack(positions).astype(np.int8)


def _chunk(env_id: str, kwargs: dict, steps: int, seed: int, episodes: int, c: int):
    """Worker: episodes [c * CHUNK, (c + 1) * CHUNK) of a default-mode collection."""
    start, stop = c * CHUNK, min(episodes, (c + 1) * CHUNK)
    env = _make(env_id, **kwargs)
    out = []
    for e in range(start, stop):
        env_seed = int(np.random.SeedSequence([seed, e, 0]).generate_state(1)[0])
        rng = np.random.default_rng(np.random.SeedSequence([seed, e, 1]))
        out.append(_episode(env, steps, rng, False, env_seed))
    env.close()
    return [np.stack(x) for x in zip(*out)]


def collect_gridworld(env_id: str, out: str | Path, episodes: int, seed: int, *, legacy: bool = False,
                      renderer: str = "fast", workers: int = 1, progress: bool = True) -> dict:
    """Collect ``episodes`` random-action episodes of ``env_id`` into the HDF5 file ``out``."""
    env = _make(env_id)
    steps = env.spec.max_episode_steps
    render_type = env.unwrapped.render_type
    env.close()
    if episodes < 1:
        raise ActionbindError(f"episodes must be positive, got {episodes}")
    kwargs = {"renderer": renderer}
    attrs = {"render_type": render_type, "renderer": renderer, "legacy": legacy, "num_actions": 4 * NUM_OBJECTS,
             "num_objects": NUM_OBJECTS, "policy": "uniform random"}
    t0 = time.perf_counter()
    bar = progress_bar(total=episodes, desc=f"collect {env_id}", unit=" episodes", disable=not progress)
    with EpisodeWriter(out, env_id=env_id, seed=seed, steps=steps, frame_shape=(50, 50, 3),
                       extras={"positions": ((NUM_OBJECTS, 2), np.int8)}, state_id="positions",
                       attrs=attrs, expected_episodes=episodes) as writer:
        if legacy:
            env = _make(env_id, legacy=True, **kwargs)
            action_rng = np.random.RandomState(seed)
            for e in range(episodes):
                interrupt.check()
                f, a, p = _episode(env, steps, action_rng, True, seed if e == 0 else None)
                writer.append(f, a, positions=p)
                bar.update(1)
        else:
            run = functools.partial(_chunk, env_id, kwargs, steps, seed, episodes)
            for f, a, p in ordered_chunks(run, workers, count=-(-episodes // CHUNK), what="grid-world collection"):
                writer.append(f, a, positions=p)
                bar.update(len(a))
    bar.close()
    dt = time.perf_counter() - t0
    return {"path": str(out), "env_id": env_id, "episodes": episodes, "steps": steps, "seed": seed,
            "seconds": dt, "episodes_per_s": episodes / dt, "frames_per_s": episodes * (steps + 1) / dt}
