"""Binding accuracy: does the action attention pick the slot of the object the action acts on?

Neither the paper nor C-SWM reports this; it makes the claim of action attention checkable directly. Three
steps, each a pure function on arrays:

1. :func:`slot_object_fit`: how well each slot's embedding explains each object's ground-truth position, as
   the R^2 of a linear least-squares fit (with intercept) from the slot's D dims to the object's 2-D position.
2. :func:`assign_slots`: a one-to-one slot -> object assignment that maximises the summed R^2 (exact for any number
   of slots: scipy's ``linear_sum_assignment``).
3. :func:`binding_accuracy`: over transitions, the fraction whose attention argmax (first index on ties, as
   the hard model's inference) is the slot assigned to the acted-on object, and the mean weight on that slot.

The assignment is one-to-one, so a slot that tracks nothing still goes to some object, and a move of that
object into that slot counts as bound. :func:`tracked_accuracy` is the stricter count from the same confusion
matrix: a move counts only when its slot also tracks the object (R^2 of the fit >= ``TRACKED_R2``).
"""

from __future__ import annotations

import numpy as np

TRACKED_R2 = 0.5
"""Fit quality above which a slot counts as tracking its assigned object in :func:`tracked_accuracy` (the slot
explains at least half the variance of the object's position; trained slots sit near 1, slots that track
nothing near 0)."""

_TIE = 1e-12
"""Assignments whose summed R^2 differ by at most this are tied (the sums of one set of values in two orders)."""


def slot_object_fit(z: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """R^2 of a linear fit of object j's position from slot k's embedding: z [M, K, D], positions [M, J, P] ->
    [K, J] in float64 (1: the slot is an affine function of the position; <= 0: no better than the mean).
    A frame where an object's position holds NaN (the object is off the screen) is left out of that object's
    fit. An object that never moves (zero position variance) gets NaN."""
    z = np.asarray(z, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    if z.ndim != 3 or pos.ndim != 3 or len(z) != len(pos):
        raise ValueError(f"expected z [M, K, D] and positions [M, J, P] with one M, got {z.shape} and {pos.shape}")
    M, K, _ = z.shape
    J = pos.shape[1]
    seen = np.isfinite(pos).all(2)                              # [M, J]
    if seen.all():
        return _fit_r2(z, pos)
    r2 = np.full((K, J), np.nan)
    for j in range(J):
        if seen[:, j].sum() > 1:
            r2[:, j] = _fit_r2(z[seen[:, j]], pos[seen[:, j], j:j + 1])[:, 0]
    return r2


def _fit_r2(z: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """:func:`slot_object_fit` over frames where every position is known: z [M, K, D], pos [M, J, P] -> [K, J]."""
    M, K, _ = z.shape
    J = pos.shape[1]
    y = pos - pos.mean(0, keepdims=True)                        # [M, J, P]
    ss_tot = (y ** 2).sum((0, 2))                               # [J]
    r2 = np.empty((K, J))
    for k in range(K):
        x = np.concatenate([z[:, k], np.ones((M, 1))], 1)       # [M, D+1]
        coef, *_ = np.linalg.lstsq(x, y.reshape(M, -1), rcond=None)  # [D+1, J*P]
        resid = y.reshape(M, -1) - x @ coef                     # [M, J*P]
        ss_res = (resid.reshape(M, J, -1) ** 2).sum((0, 2))     # [J]
        with np.errstate(invalid="ignore", divide="ignore"):
            r2[k] = np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0), np.nan)
    return r2


def assign_slots(r2: np.ndarray) -> np.ndarray:
    """One-to-one assignment of objects to slots maximising the summed R^2: r2 [K, J] (K >= J) -> int [J], the
    slot of each object. NaN counts as 0; among equal sums (to 1e-12) the lexicographically first assignment wins."""
    r2 = np.nan_to_num(np.asarray(r2, dtype=np.float64), nan=0.0)
    K, J = r2.shape
    if J > K:
        raise ValueError(f"{J} objects cannot be assigned one-to-one to {K} slots")
    # The exhaustive search this replaced kept the lexicographically first of tied optima (a static object, all
    # NaN, fits every slot equally), and recorded results name those slots. linear_sum_assignment returns any
    # of them, so the objects are fixed in order, each to the lowest slot that still allows an optimal sum.
    best = _best_sum(r2)
    slots, free, fixed = np.empty(J, dtype=np.int64), list(range(K)), 0.0
    for j in range(J):
        sums = [fixed + r2[k, j] + _best_sum(r2[np.ix_([f for f in free if f != k], range(j + 1, J))]) for k in free]
        # min(): rounding could put every candidate a hair under the global optimum
        k = free[next(i for i, v in enumerate(sums) if v >= min(best, max(sums)) - _TIE)]
        slots[j], fixed = k, fixed + r2[k, j]
        free.remove(k)
    return slots


def _best_sum(r2: np.ndarray) -> float:
    """The largest summed r2 [K, J] (K >= J) over one-to-one assignments of its columns to rows."""
    from scipy.optimize import linear_sum_assignment  # imported here: scipy.optimize is slow to import

    if r2.shape[1] == 0:
        return 0.0
    rows, cols = linear_sum_assignment(r2, maximize=True)
    return float(r2[rows, cols].sum())


def binding_accuracy(alpha: np.ndarray, acted_object: np.ndarray, slot_of_object: np.ndarray) -> dict:
    """alpha [N, K] attention weights, acted_object int [N], slot_of_object int [J] -> accuracy (fraction of
    transitions whose argmax slot is the acted-on object's slot), mean_weight (mean alpha on that slot) and
    confusion [J, K] (counts of argmax slot per acted-on object)."""
    alpha = np.asarray(alpha, dtype=np.float64)
    obj = np.asarray(acted_object, dtype=np.int64)
    slot_of_object = np.asarray(slot_of_object, dtype=np.int64)
    if alpha.ndim != 2 or obj.shape != (len(alpha),):
        raise ValueError(f"expected alpha [N, K] and acted_object [N], got {alpha.shape} and {obj.shape}")
    N, K = alpha.shape
    J = len(slot_of_object)
    if N == 0:
        raise ValueError("binding accuracy needs at least one transition")
    if obj.min() < 0 or obj.max() >= J:
        raise ValueError(f"acted_object must lie in 0..{J - 1}")
    target = slot_of_object[obj]                                 # [N]
    chosen = alpha.argmax(1)                                     # [N]; first index on ties
    confusion = np.zeros((J, K), dtype=np.int64)
    np.add.at(confusion, (obj, chosen), 1)
    return {"accuracy": float((chosen == target).mean()),
            "mean_weight": float(alpha[np.arange(N), target].mean()),
            "confusion": confusion.tolist()}


def tracked_accuracy(confusion, slot_of_object, r2_assigned, min_r2: float = TRACKED_R2) -> float:
    """Fraction of transitions bound to the acted-on object's slot *and* that slot tracks the object:
    confusion [J, K] (from :func:`binding_accuracy`), slot_of_object int [J], r2_assigned [J] (the fit of each
    object in its slot; NaN counts as untracked) -> the sum of confusion[j, slot_of_object[j]] over objects j
    with r2_assigned[j] >= min_r2, over all transitions. Works on the stored fields of a result record."""
    confusion = np.asarray(confusion, dtype=np.int64)
    slot_of_object = np.asarray(slot_of_object, dtype=np.int64)
    r2 = np.asarray(r2_assigned, dtype=np.float64)
    J = len(slot_of_object)
    if confusion.ndim != 2 or confusion.shape[0] != J or r2.shape != (J,):
        raise ValueError(f"expected confusion [J, K], slot_of_object [J] and r2_assigned [J], got "
                         f"{confusion.shape}, {slot_of_object.shape} and {r2.shape}")
    total = confusion.sum()
    if total == 0:
        raise ValueError("tracked accuracy needs at least one transition")
    hits = confusion[np.arange(J), slot_of_object]               # [J] moves that land in the object's slot
    tracked = np.nan_to_num(r2, nan=-np.inf) >= min_r2           # [J]
    return float(hits[tracked].sum() / total)
