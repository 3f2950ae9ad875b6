"""Block-position RMSE (FWM §IV-A; ``docs/protocol.md`` §P9): probed positions against true ones.

``per_coordinate`` (the headline) is ``sqrt(mean of squared errors over every coordinate)``; ``euclidean`` is
``sqrt(mean over objects of ||error||^2)``, sqrt(3) times larger for isotropic errors. A mask selects objects
(e.g. to exclude held cubes).
"""

from __future__ import annotations

import numpy as np


def position_rmse(pred: np.ndarray, true: np.ndarray, mask: np.ndarray | None = None,
                  kind: str = "per_coordinate") -> float:
    """RMSE of positions pred, true [..., 3] (any unit) over the objects where ``mask`` [...] is True."""
    pred, true = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    if pred.shape != true.shape or pred.shape[-1:] != (3,):
        raise ValueError(f"pred {pred.shape} and true {true.shape} must both be [..., 3]")
    sq = ((pred - true) ** 2).sum(-1)                          # [...] squared Euclidean error per object
    if mask is not None:
        sq = sq[np.broadcast_to(np.asarray(mask, bool), sq.shape)]
    if sq.size == 0:
        return float("nan")
    if kind == "per_coordinate":
        return float(np.sqrt(sq.mean() / 3.0))
    if kind == "euclidean":
        return float(np.sqrt(sq.mean()))
    raise ValueError(f"kind must be per_coordinate or euclidean, got {kind!r}")
