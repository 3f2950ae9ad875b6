"""Ranking metrics of C-SWM evaluation: Hits@k and MRR (Kipf et al., 2020, §4; Biza et al., 2022, §4).

Rows are targets, columns predictions: for target i the candidates are all N predictions, and
``d[i, j] = sum_c (tgt_i[c] - pred_j[c])**2`` is computed from direct differences in float32, so that exact
ties are those of the original code. The 0-based rank of the positive is the number of candidates strictly
closer than it (``optimistic`` ties: the positive wins every tie, as the original stable sort does);
``pessimistic`` counts every other candidate at distance <= d[i, i].

Dedup by state id (the ground-truth state of each target):
``mask`` drops every candidate j != i whose id equals id_i before ranking (the paper's wording);
``rank1`` ranks without masking but counts a row as a hit when its top-1 candidate is such a duplicate
(the negative-sampling code); ``none`` ignores ids.

Everything is chunked over rows: memory is O(chunk * N * C), never N x N x C.
"""

from __future__ import annotations

from typing import Literal, Sequence

import numpy as np
import torch

Dedup = Literal["none", "mask", "rank1"]


def state_index(ids: np.ndarray | torch.Tensor) -> np.ndarray:
    """One int64 per row such that rows are equal iff their state ids are equal ([N, ...] -> [N])."""
    flat = np.ascontiguousarray(np.asarray(ids).reshape(len(ids), -1))
    return np.unique(flat, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)


def positive_ranks(targets: np.ndarray | torch.Tensor, preds: np.ndarray | torch.Tensor, *,
                   ids: np.ndarray | torch.Tensor | None = None, dedup: Dedup = "none",
                   ties: Literal["optimistic", "pessimistic"] = "optimistic",
                   negatives: int = 0, seed: int = 0, chunk: int = 256) -> np.ndarray:
    """0-based rank of each target's own prediction among the candidates. Returns int64 [N].

    ``negatives`` > 0 ranks against a random subset of that many other predictions per target (drawn with
    ``seed``) instead of all N - 1.
    """
    tgt = torch.as_tensor(np.asarray(targets), dtype=torch.float32).flatten(1)   # [N, C]
    pred = torch.as_tensor(np.asarray(preds), dtype=torch.float32).flatten(1)    # [N, C]
    if tgt.shape != pred.shape:
        raise ValueError(f"targets {tuple(tgt.shape)} and predictions {tuple(pred.shape)} differ in shape")
    N = tgt.shape[0]
    if dedup not in ("none", "mask", "rank1"):
        raise ValueError(f"dedup must be none, mask or rank1, got {dedup!r}")
    uid = None
    if dedup != "none":
        if ids is None:
            raise ValueError("dedup needs state ids")
        uid = torch.as_tensor(state_index(ids))                                   # [N] one int per state
    gen = np.random.default_rng(seed)
    ranks = np.empty(N, dtype=np.int64)
    for start in range(0, N, chunk):
        rows = torch.arange(start, min(N, start + chunk))
        r = len(rows)
        if negatives:
            if negatives >= N:
                raise ValueError(f"negatives={negatives} must be below the number of targets {N}")
            # Sample j != i by drawing from N-1 and shifting past i.
            draws = torch.as_tensor(np.stack([gen.choice(N - 1, negatives, replace=False) for _ in range(r)]))
            cand = draws + (draws >= rows[:, None]).long()                        # [r, n]
            cand = torch.cat([rows[:, None], cand], 1)                            # [r, 1+n], positive first
        else:
            cand = torch.arange(N).expand(r, N)                                   # [r, N]
        d = (tgt[rows][:, None, :] - pred[cand]).pow(2).sum(-1)                   # [r, n_cand]
        # The positive's distance is read from the same tensor, so it is bit-identical to its column.
        d_pos = (d[:, :1] if negatives else d.gather(1, rows[:, None]))            # [r, 1]
        other = cand != rows[:, None]                                             # [r, n_cand]
        if dedup == "mask":
            other &= uid[cand] != uid[rows][:, None]
        closer = (d < d_pos) if ties == "optimistic" else (d <= d_pos)
        rank = (closer & other).sum(1)                                            # [r]
        if dedup == "rank1":
            top = cand.gather(1, d.argmin(1, keepdim=True))[:, 0]                 # [r] first index on ties
            dup_hit = (rank > 0) & (uid[top] == uid[rows])
            rank = torch.where(dup_hit, torch.zeros_like(rank), rank)
        ranks[start:start + r] = rank.numpy()
    return ranks


def hits_at(ranks: np.ndarray, k: int) -> float:
    """Fraction of targets whose positive is among the top k."""
    return float(np.mean(np.asarray(ranks) < k))


def mrr(ranks: np.ndarray) -> float:
    """Mean reciprocal rank (ranks 0-based)."""
    return float(np.mean(1.0 / (np.asarray(ranks, dtype=np.float64) + 1.0)))


def ranking_metrics(ranks: np.ndarray, ks: Sequence[int] = (1, 5, 10)) -> dict[str, float]:
    out = {f"hits@{k}": hits_at(ranks, k) for k in ks}
    out["mrr"] = mrr(ranks)
    return out


def duplicate_pairs(ids: np.ndarray) -> int:
    """Number of unordered pairs i < j of targets that share a state id."""
    _, counts = np.unique(state_index(ids), return_counts=True)
    return int((counts * (counts - 1) // 2).sum())


def candidate_distances(target: np.ndarray | torch.Tensor, candidates: np.ndarray | torch.Tensor) -> np.ndarray:
    """Squared L2 distances [N, M] of each row's candidates ``candidates`` [N, M, ...] to its ``target``
    [N, ...], over all trailing values, in float32."""
    tgt = torch.as_tensor(np.asarray(target), dtype=torch.float32).flatten(1)         # [N, C]
    cand = torch.as_tensor(np.asarray(candidates), dtype=torch.float32).flatten(2)    # [N, M, C]
    if cand.shape[0] != tgt.shape[0] or cand.shape[2] != tgt.shape[1]:
        raise ValueError(f"target {tuple(tgt.shape)} does not fit candidates {tuple(cand.shape)}")
    return (cand - tgt[:, None]).pow(2).sum(-1).numpy()                               # [N, M]


def ranks_from_distances(d: np.ndarray, ties: Literal["optimistic", "pessimistic"] = "optimistic") -> np.ndarray:
    """0-based rank of column 0 (the positive) in each row of distances [N, M]. Returns int64 [N]."""
    d = np.asarray(d)
    closer = d[:, 1:] < d[:, :1] if ties == "optimistic" else d[:, 1:] <= d[:, :1]
    return closer.sum(1).astype(np.int64)


def candidate_ranks(target: np.ndarray | torch.Tensor, candidates: np.ndarray | torch.Tensor,
                    ties: Literal["optimistic", "pessimistic"] = "optimistic") -> np.ndarray:
    """0-based rank of candidate 0 (the positive) among each row's own candidates. Returns int64 [N].

    ``target`` [N, ...] and ``candidates`` [N, M, ...] (M = 1 + negatives); distances are squared L2 over all
    trailing values. Optimistic ties count for the positive (the action-sequence ranking of FWM §IV-A).
    """
    return ranks_from_distances(candidate_distances(target, candidates), ties)


def rank_diagnostics(d: np.ndarray) -> dict:
    """Where the positive stands among its candidates, from distances [N, M] (column 0 the positive).

    ``rank_counts``: how many rows put the positive at each 0-based rank (optimistic ties); ``last``: the
    fraction of rows where every negative is strictly closer; ``negatives_closer``: the mean fraction of a
    row's negatives strictly closer than the positive (above 0.5 the positive is systematically farther). Hits@1
    can be far below the chance 1 / M at 0.5 too: when the negatives are small perturbations around the positive
    and the model's distance is smooth in them, each is closer with probability about 1/2 and the rank counts
    follow Binomial(M - 1, 1/2) (rank 0 with probability 2^-(M-1); the pick-and-place diagnosis in
    docs/reproduction.md);
    ``tied_rows``: the fraction
    of rows with a negative at exactly the positive's distance; and the mean positive and negative distances.
    """
    d = np.asarray(d, np.float64)
    N, M = d.shape
    if N == 0 or M < 2:
        return {"rows": int(N)}
    ranks = ranks_from_distances(d)
    return {"rows": int(N), "candidates": int(M), "chance_hits@1": 1.0 / M,
            "rank_counts": np.bincount(ranks, minlength=M).tolist(), "last": float(np.mean(ranks == M - 1)),
            "negatives_closer": float(np.mean(ranks / (M - 1))),
            "tied_rows": float(np.mean((d[:, 1:] == d[:, :1]).any(1))),
            "positive_distance_mean": float(d[:, 0].mean()), "negative_distance_mean": float(d[:, 1:].mean())}


def distance_parts(start: np.ndarray | torch.Tensor, target: np.ndarray | torch.Tensor,
                   candidates: np.ndarray | torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Split each candidate's squared distance to its target into the predicted motion and its alignment.

    With m = candidate - start and g = target - start (``start``, ``target`` [N, ...], ``candidates``
    [N, M, ...]; all trailing values), ``||candidate - target||^2 = ||g||^2 + motion - 2 toward`` exactly,
    where ``motion`` = ||m||^2 and ``toward`` = m . g, both float64 [N, M]. A candidate that moves far but not
    towards the target (motion large, toward small) ranks behind one that barely moves.
    """
    s = torch.as_tensor(np.asarray(start), dtype=torch.float64).flatten(1)           # [N, C]
    g = torch.as_tensor(np.asarray(target), dtype=torch.float64).flatten(1) - s      # [N, C]
    m = torch.as_tensor(np.asarray(candidates), dtype=torch.float64).flatten(2) - s[:, None]  # [N, M, C]
    return m.pow(2).sum(-1).numpy(), (m * g[:, None]).sum(-1).numpy()                 # [N, M] each


def motion_diagnostics(motion: np.ndarray, toward: np.ndarray) -> dict:
    """Why the positive (column 0) ranks where it does, from :func:`distance_parts` [N, M]: the mean predicted
    motion and mean alignment with the true change (``toward``) of the positive and of the negatives, and the
    fractions of rows where the positive moves the most (``positive_moves_most``), where it moves the most
    towards the target (``positive_toward_most``; ties count for the positive in both), and where its rollout
    ends farther from the target than its start does (``positive_worse_than_start``: motion > 2 toward, so
    predicting no change would have been closer)."""
    motion, toward = np.asarray(motion, np.float64), np.asarray(toward, np.float64)
    if motion.shape != toward.shape or motion.ndim != 2:
        raise ValueError(f"motion {motion.shape} and toward {toward.shape} must be one [N, M] shape")
    N, M = motion.shape
    if N == 0 or M < 2:
        return {"rows": int(N)}
    return {"rows": int(N), "positive_motion": float(motion[:, 0].mean()),
            "negative_motion": float(motion[:, 1:].mean()),
            "positive_toward": float(toward[:, 0].mean()), "negative_toward": float(toward[:, 1:].mean()),
            "positive_moves_most": float(np.mean((motion[:, :1] >= motion[:, 1:]).all(1))),
            "positive_toward_most": float(np.mean((toward[:, :1] >= toward[:, 1:]).all(1))),
            "positive_worse_than_start": float(np.mean(motion[:, 0] > 2 * toward[:, 0]))}
