"""The negatives of the action-sequence ranking (FWM §IV-A; ``docs/protocol.md``): perturbed copies of each
expert demo's actions, replayed in the simulator and resampled while they still reach the goal.

Every action of a demo is moved by r (cos th, sin th), r ~ U[0, eps], th ~ U[0, 2 pi), then clipped to the
workspace; a copy whose replay still solves the task is resampled, up to ``max_tries`` times (the demo is
dropped at the cap). The copies do not depend on the model: each demo's generator is seeded by (seed, eps,
task, demo), so every run is ranked against the same negatives whatever the number of worker processes, and
the simulated ones are cached beside the demo file.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Callable

import numpy as np

from actionbind.atomic import atomic_save_npz
from actionbind.data.pool import ordered_chunks
from actionbind.data.pickplace.store import PickPlaceData
from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.tasks import TASKS

CM = 100.0


def perturb_actions(actions: np.ndarray, eps: float, rng: np.random.Generator) -> np.ndarray:
    """Move every (x, y) [T, 2] (metres) by r (cos th, sin th), r ~ U[0, eps], th ~ U[0, 2 pi), then clip to
    the workspace as the env does (clipping never moves a point further from its in-workspace original)."""
    T = len(actions)
    r = rng.uniform(0.0, eps, T)
    th = rng.uniform(0.0, 2 * np.pi, T)
    moved = np.asarray(actions, np.float64) + np.stack([r * np.cos(th), r * np.sin(th)], 1)
    return np.clip(moved, C.WORKSPACE_LOW, C.WORKSPACE_HIGH)


def sample_negatives(actions: np.ndarray, eps: float, copies: int, rng: np.random.Generator,
                     reaches_goal: Callable[[np.ndarray], bool] | None = None,
                     max_tries: int = 50) -> tuple[np.ndarray | None, int]:
    """``copies`` perturbed sequences [copies, T, 2], each resampled while ``reaches_goal`` says it still
    solves the task. Returns (negatives or None when a copy hit ``max_tries`` resamples, resample count)."""
    out, resampled = [], 0
    for _ in range(copies):
        tries = 0
        seq = perturb_actions(actions, eps, rng)
        while reaches_goal is not None and reaches_goal(seq):
            resampled += 1
            tries += 1
            if tries >= max_tries:
                return None, resampled
            seq = perturb_actions(actions, eps, rng)
        out.append(seq)
    return np.stack(out), resampled


def simulator_goal_check(env, episode_seed: int) -> Callable[[np.ndarray], bool]:
    """Replay an action sequence from a demo's start (``env.reset(seed=episode_seed)``) in ``env`` (a
    PickPlaceEnv of the demo's task); True when the goal is reached at any step."""
    def reaches(actions: np.ndarray) -> bool:
        env.reset(seed=int(episode_seed))
        for a in actions:
            _, _, terminated, truncated, info = env.step(a)
            if info["success"]:
                return True
            if terminated or truncated:
                return False
        return False
    return reaches


def demo_arrays(data: PickPlaceData, e: int) -> dict[str, np.ndarray]:
    """States, actions (metres), types and cubes of demo ``e``."""
    st = data.episode_states(e)
    tr = data.episode_transitions(e)
    return {"states": np.arange(st.start, st.stop), "actions": data["actions"][tr].astype(np.float64),
            "action_type": data["action_type"][tr], "cube": data["cube"][tr]}


_SIM_ENVS: dict[str, object] = {}   # one simulator per process and task, reused across demos


def _simulated_negatives(job: tuple) -> tuple[np.ndarray | None, int]:
    """``sample_negatives`` of one demo against the simulator (a picklable job for worker processes)."""
    task, episode_seed, actions, eps, copies, max_tries, rng_key = job
    if task not in _SIM_ENVS:
        from actionbind.envs.pickplace.env import PickPlaceEnv

        _SIM_ENVS[task] = PickPlaceEnv(task=task)
    check = simulator_goal_check(_SIM_ENVS[task], episode_seed)
    return sample_negatives(actions, eps, copies, np.random.default_rng(rng_key), check, max_tries)


def _simulated_job(jobs: list[tuple], i: int) -> tuple[np.ndarray | None, int]:
    return _simulated_negatives(jobs[i])


def demo_negatives(d: PickPlaceData, task: str, demos: list[dict], eps_cm: float, copies: int, max_tries: int,
                   seed: int, simulate: bool = True, goal_check_factory=None, cache: str = "auto",
                   workers: int = 1) -> dict:
    """The perturbed copies of every demo of a file at one eps: ``negatives`` [E, copies, Tmax, 2] metres
    (NaN beyond a demo's end), ``ok`` [E] (False: dropped at the resample cap), ``resampled`` [E].

    They do not depend on the model: each demo's generator is seeded by (seed, eps, task, demo), so every run
    is ranked against the same negatives whatever the number of ``workers`` (processes, one simulator
    each), and with the simulator they are cached (``cache`` "auto": in ``<demos>.negatives/`` beside the
    demo file; "": off; else a folder), since the replays dominate the cost.
    """
    simulated = goal_check_factory is not None or simulate
    path = None
    if cache and simulated and goal_check_factory is None:
        folder = Path(str(d.path) + ".negatives") if cache == "auto" else Path(cache)
        path = folder / f"{task}-eps{eps_cm:g}cm-copies{copies}-tries{max_tries}-seed{seed}.npz"
        if path.exists():
            with np.load(path) as f:
                if np.array_equal(f["episode_seed"], d["episode_seed"]):
                    return {"negatives": f["negatives"], "ok": f["ok"], "resampled": f["resampled"],
                            "simulated": True, "cache": str(path)}
    E, Tmax = len(demos), max(len(x["actions"]) for x in demos)
    out = {"negatives": np.full((E, copies, Tmax, 2), np.nan), "ok": np.zeros(E, bool),
           "resampled": np.zeros(E, np.int64)}
    key = (int(seed), int(round(eps_cm * 1000)), TASKS.index(task) if task in TASKS else 99)
    jobs = [(task, int(d["episode_seed"][e]), demo["actions"], eps_cm / CM, copies, max_tries, (*key, e))
            for e, demo in enumerate(demos)]
    if goal_check_factory is not None or not simulate:
        results = [sample_negatives(j[2], j[3], j[4], np.random.default_rng(j[6]),
                                    goal_check_factory(d, e) if goal_check_factory else None, j[5])
                   for e, j in enumerate(jobs)]
    else:   # one simulator per worker process, the replays in parallel
        results = list(ordered_chunks(functools.partial(_simulated_job, jobs), workers, count=len(jobs),
                                      what="simulated-negatives"))
    for e, (negs, resampled) in enumerate(results):
        out["resampled"][e] = resampled
        if negs is not None:
            out["ok"][e] = True
            out["negatives"][e, :, :negs.shape[1]] = negs
    if path is not None:
        atomic_save_npz(path, {**out, "episode_seed": d["episode_seed"]})
    return {**out, "simulated": simulated, "cache": str(path) if path else ""}
