"""Slot correlation (Biza et al., 2022, §4): how much slots move together over the evaluation states.

For every embedding dim d and slot pair i < j, Pearson's r between ``Z[:, i, d]`` and ``Z[:, j, d]`` across all
M states; the score is the mean |r| over the D * K(K-1)/2 values (``docs/protocol.md`` §C12). 1 means the
slots are copies of one another (no factorisation); near 0 means independent slots. A constant slot dimension
gives NaN, which is reported as such.
"""

from __future__ import annotations

import numpy as np


def pairwise_slot_correlations(z: np.ndarray) -> np.ndarray:
    """Pearson r per (dim, pair): z [M, K, D] -> [D, K(K-1)/2] in float64 (pairs in (0,1), (0,2), ... order)."""
    z = np.asarray(z, dtype=np.float64)
    M, K, D = z.shape
    centred = z - z.mean(0, keepdims=True)                     # [M, K, D]
    cov = np.einsum("mid,mjd->dij", centred, centred) / M     # [D, K, K]
    std = np.sqrt(np.einsum("dii->di", cov))                  # [D, K]
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / (std[:, :, None] * std[:, None, :])      # [D, K, K]
    iu = np.triu_indices(K, 1)
    return corr[:, iu[0], iu[1]]                              # [D, P]


def slot_correlation(z: np.ndarray) -> float:
    """Mean |r| over embedding dims and slot pairs; NaN if any slot dimension is constant."""
    if np.asarray(z).shape[1] < 2:
        return float("nan")
    return float(np.mean(np.abs(pairwise_slot_correlations(z))))
