"""Experts: the noiseless plan follower (evaluation demos, protocol §P6) and the noisy data policy (protocol §P7).

Experts act on the ground truth the env returns in ``info`` (``positions`` [6, 3], ``held`` bool [6]) and
return an (x, y) action in metres. Randomness comes only from the generator passed to ``act``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.tasks import Move, check_task, columns, plan
from actionbind.errors import ActionbindError

DATA_EXPERTS = ("tallest", "random_target")
NOISE_KINDS = ("uniform", "gaussian")


def _held_index(held: np.ndarray) -> int | None:
    idx = np.flatnonzero(np.asarray(held, bool))
    return int(idx[0]) if len(idx) else None


class PlanExpert:
    """Follows the optimal plan of ``task`` (:func:`~actionbind.envs.pickplace.tasks.plan`) closed loop.

    Pick targets are the true centres of the cubes; place targets the true centre of the target column's
    top cube, or the row cell. A failed grasp is retried; a place moves on to the next move.

    Usage: ``expert.reset(info["positions"])`` (False: no plan from this start, resample it), then
    ``expert.act(info["positions"], info["held"])`` each step until ``expert.done``.
    """

    def __init__(self, task: str):
        self.task = check_task(task)
        self.moves: list[Move] = []
        self.index = 0

    def reset(self, positions: np.ndarray) -> bool:
        moves = plan(self.task, positions)
        self.moves, self.index = moves or [], 0
        return moves is not None

    @property
    def done(self) -> bool:
        return self.index >= len(self.moves)

    def act(self, positions: np.ndarray, held: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        if self.done:
            raise ActionbindError(f"the {self.task} plan is finished ({len(self.moves)} moves); reset the expert")
        pos = np.asarray(positions, dtype=float)
        move = self.moves[self.index]
        if _held_index(held) is None:
            return pos[move.cube, :2].copy()
        self.index += 1
        return pos[move.onto, :2].copy() if move.onto is not None else np.array(move.cell, dtype=float)


def tower_expert_action(positions: np.ndarray, held: np.ndarray, rng: np.random.Generator,
                        target: str = "tallest") -> np.ndarray:
    """One action of the training-data expert (protocol §P7) that builds a single tower.

    Empty hand: a uniformly random uncovered cube outside the tallest column(s) (any top cube when every
    column has the same height). Holding: the top of the tallest column (``target="tallest"``, ties at
    random) or of a uniformly random column (``"random_target"``).
    """
    if target not in DATA_EXPERTS:
        raise ActionbindError(f"expert must be one of {DATA_EXPERTS}, got {target!r}")
    pos = np.asarray(positions, dtype=float)
    cols = columns(pos, held)
    heights = np.array([c.height for c in cols])
    if _held_index(held) is None:
        cands = [c.top for c in cols if c.height < heights.max()] or [c.top for c in cols]
        return pos[cands[int(rng.integers(len(cands)))], :2].copy()
    if target == "tallest":
        cands = [c.top for c in cols if c.height == heights.max()]
    else:
        cands = [c.top for c in cols]
    return pos[cands[int(rng.integers(len(cands)))], :2].copy()


@dataclass(frozen=True)
class NoisyDataPolicy:
    """The training-data policy (protocol §P7): expert with probability ``p_expert``, else a uniformly random
    (x, y) in the workspace; every action then gets ``noise`` (metres) of 2-D noise."""

    p_expert: float = 0.7
    """Probability of the expert action (else uniform random)."""
    noise: float = 0.01
    """Noise scale: "uniform" r ~ U[0, noise] in a random direction; "gaussian" sigma = noise per axis."""
    noise_kind: str = "uniform"
    """"uniform" (the default, docs/protocol.md §P7) or "gaussian"."""
    expert: str = "tallest"
    """Place target of the expert: "tallest" column (default) or "random_target"."""

    def __post_init__(self):
        if not 0.0 <= self.p_expert <= 1.0:
            raise ActionbindError(f"NoisyDataPolicy.p_expert must be in [0, 1], got {self.p_expert}")
        if self.noise < 0:
            raise ActionbindError(f"NoisyDataPolicy.noise must be >= 0, got {self.noise}")
        if self.noise_kind not in NOISE_KINDS:
            raise ActionbindError(f"NoisyDataPolicy.noise_kind must be one of {NOISE_KINDS}, got {self.noise_kind!r}")
        if self.expert not in DATA_EXPERTS:
            raise ActionbindError(f"NoisyDataPolicy.expert must be one of {DATA_EXPERTS}, got {self.expert!r}")

    def act(self, positions: np.ndarray, held: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
        """(action (x, y) before the env's clipping, whether it came from the expert)."""
        from_expert = bool(rng.random() < self.p_expert)
        if from_expert:
            a = tower_expert_action(positions, held, rng, self.expert)
        else:
            (x0, x1), (y0, y1) = C.WORKSPACE
            a = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if self.noise_kind == "uniform":
            r, theta = rng.uniform(0, self.noise), rng.uniform(0, 2 * np.pi)
            a = a + r * np.array([np.cos(theta), np.sin(theta)])
        else:
            a = a + rng.normal(0, self.noise, 2)
        return a, from_expert

    def describe(self) -> dict:
        return {"p_expert": self.p_expert, "noise": self.noise, "noise_kind": self.noise_kind, "expert": self.expert}
