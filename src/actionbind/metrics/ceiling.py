"""The ranking score an embedding can reach when it resolves only part of the ground-truth state.

Hits@k and MRR (Table 1; ``metrics/ranking.py``) rank each target among all N candidates of the evaluation
set. Suppose an encoder resolves some state variables exactly and ignores the rest: in Pong, the ball and the
computer's paddle but not the agent's paddle. Targets that agree on the resolved part then receive
embeddings that differ only by numerical noise, so among such a group of g candidates the positive lands at a
uniformly random place: Hits@k = min(k, g) / g and the reciprocal rank is (1 + 1/2 + ... + 1/g) / g in
expectation. Candidates that agree on the resolved part are the positive's only rivals; everything else is
strictly farther.

:func:`partial_state_ceiling` computes those expectations exactly from the state ids alone, with the
evaluation's dedup rule (``mask`` drops candidates whose full state equals the target's before ranking). Where a
trained model scores near the ceiling of some part, that part is what its embedding tells apart; where the
ceiling of the part that the actions leave untouched is low, the evaluation set is decided by the object the
actions move.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from actionbind.metrics.ranking import state_index


def _tied_counts(ids: np.ndarray, keep: Sequence[int], dedup: str) -> np.ndarray:
    """Number of candidates tied with each target, the positive included ([N, ...] -> int64 [N])."""
    flat = np.ascontiguousarray(np.asarray(ids).reshape(len(ids), -1))
    keep = np.asarray(keep, dtype=np.int64)
    if keep.size == 0 or keep.min() < 0 or keep.max() >= flat.shape[1]:
        raise ValueError(f"keep must name indices in [0, {flat.shape[1]}) of the flattened state id, "
                         f"got {keep.tolist()}")
    if dedup not in ("none", "mask"):
        raise ValueError(f"dedup must be none or mask, got {dedup!r}")
    part = state_index(flat[:, keep])                                              # [N]
    tied = np.bincount(part)[part]                                                 # [N] same part, self included
    if dedup == "mask":
        full = state_index(flat)                                                   # [N]
        tied = tied - (np.bincount(full)[full] - 1)        # same full state => same part: masked, not tied
    return tied.astype(np.int64)


def partial_state_ceiling(ids: np.ndarray, keep: Sequence[int], *, ks: Sequence[int] = (1, 5, 10),
                          dedup: str = "mask") -> dict[str, float]:
    """Expected Hits@k and MRR of an embedding that is a one-to-one function of ``ids[:, keep]`` alone.

    ``ids`` [N, ...] holds the targets' ground-truth states (RAM, positions), ``keep`` indices into each
    flattened state: the part the embedding resolves. Ties among equal parts are broken uniformly at random
    (the float noise of a learned encoder), not in the positive's favour. ``dedup`` is the evaluation's rule:
    ``mask`` (candidates with the target's full state do not count) or ``none``. Also returns ``tied``, the
    mean number of rivals tied with the positive, and ``ambiguous``, the fraction of targets with at least one.
    """
    g = _tied_counts(ids, keep, dedup)                                             # [N] >= 1
    harmonic = np.concatenate([[0.0], np.cumsum(1.0 / np.arange(1, g.max() + 1))])  # harmonic[n] = 1 + ... + 1/n
    out = {f"hits@{k}": float(np.mean(np.minimum(k, g) / g)) for k in ks}
    out["mrr"] = float(np.mean(harmonic[g] / g))
    out["tied"] = float(np.mean(g - 1))
    out["ambiguous"] = float(np.mean(g > 1))
    return out
