"""The block-position probe of the factored model's evaluation (FWM §IV-A; ``docs/protocol.md``): an MLP
Dz -> 256 -> 256 -> 3, shared by the slots, fitted to the true cube centres from frozen latents, and the RMSE
variants reported from its predictions."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from actionbind.metrics.position import position_rmse


def make_probe(embed_dim: int, hidden: int = 256) -> nn.Sequential:
    """Per-slot position probe: Linear(Dz -> h) -> ReLU -> Linear(h -> h) -> ReLU -> Linear(h -> 3)."""
    return nn.Sequential(nn.Linear(embed_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, 3))


def train_probe(z: torch.Tensor, target_cm: torch.Tensor, *, epochs: int = 5, lr: float = 1e-3, batch: int = 256,
                hidden: int = 256, seed: int = 0, device="cpu") -> tuple[nn.Sequential, list[float]]:
    """Fit the probe on latents z [M, K, Dz] -> positions [M, K, 3] (cm), MSE, Adam; returns it and the mean
    training loss of every epoch. Objects are samples: the probe sees one slot at a time."""
    torch.manual_seed(seed)
    x = z.reshape(-1, z.shape[-1]).to(device)                  # [M*K, Dz]
    y = target_cm.reshape(-1, 3).float().to(device)            # [M*K, 3]
    probe = make_probe(z.shape[-1], hidden).to(device)
    with torch.no_grad():   # start at the mean position: the cm targets sit ~50 cm from the origin
        probe[-1].bias.copy_(y.mean(0))
    opt = torch.optim.Adam(probe.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    losses = []
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=gen).to(device)
        total = 0.0
        for s in range(0, len(x), batch):
            i = order[s:s + batch]
            loss = (probe(x[i]) - y[i]).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(i)
        losses.append(total / len(x))
    return probe.eval(), losses


@torch.no_grad()
def probe_positions(probe: nn.Module, z: torch.Tensor) -> np.ndarray:
    """Probed positions (cm) [..., K, 3] of latents [..., K, Dz]."""
    dev = next(probe.parameters()).device
    return probe(z.to(dev)).cpu().numpy()


def position_summary(pred: np.ndarray, true: np.ndarray, held: np.ndarray, step: np.ndarray,
                     pred_enc: np.ndarray) -> dict:
    """RMSE variants from flat arrays over (demo, t) rows: pred/true/pred_enc [R, K, 3] cm, held [R, K],
    step [R] (t of each row; pred is the rollout, pred_enc the probe of the encoded state)."""
    later = step > 0
    out = {"rmse": position_rmse(pred, true), "rmse_euclidean": position_rmse(pred, true, kind="euclidean"),
           "rmse_encoded": position_rmse(pred_enc, true),
           "rmse_encoded_euclidean": position_rmse(pred_enc, true, kind="euclidean"),
           "rmse_t0": position_rmse(pred[~later], true[~later]),
           "rmse_rollout": position_rmse(pred[later], true[later]),
           "rmse_rollout_euclidean": position_rmse(pred[later], true[later], kind="euclidean"),
           "rmse_no_held": position_rmse(pred, true, mask=~held),
           "rmse_encoded_no_held": position_rmse(pred_enc, true, mask=~held),
           "rmse_by_step": [position_rmse(pred[step == t], true[step == t]) for t in range(int(step.max()) + 1)],
           "states": int(len(step))}
    return out
