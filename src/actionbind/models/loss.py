"""The contrastive hinge loss of C-SWM (Kipf et al., 2020, Eq. 5) in the form of the paper's code.

``L = mean_b H_pos[b] + L_neg``; the negative of sample b is another sample's *current* slots ``z[perm[b]]``,
compared with ``z[b]`` (``docs/protocol.md``, training). ``per_slot`` (default, Table 1) hinges every slot's
distance; ``slot_mean`` hinges the slot-mean distance as C-SWM does (and FWM Eq. 5, the factored model's loss).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from actionbind.models.world_model import WorldModel

if TYPE_CHECKING:
    from actionbind.models.fwm import FactoredWorldModel


def energy_norm(sigma: float) -> float:
    return 0.5 / sigma ** 2


def negative_hinge(z: torch.Tensor, z_neg: torch.Tensor, norm: float, hinge: float, mode: str) -> torch.Tensor:
    dist = norm * (z - z_neg).pow(2).sum(-1)                   # [B, K]
    if mode == "per_slot":
        return torch.relu(hinge - dist).mean()
    if mode == "slot_mean":
        return torch.relu(hinge - dist.mean(-1)).mean()
    raise ValueError(f"unknown hinge mode {mode!r}")


def contrastive_loss(model: WorldModel | FactoredWorldModel, obs: torch.Tensor, action: torch.Tensor,
                     next_obs: torch.Tensor, perm: torch.Tensor, *, sigma: float = 0.5, hinge: float = 1.0,
                     mode: str = "per_slot", joint: bool = False) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Loss and its parts for one batch. o_t and o_t+1 are encoded in two passes, each with its own BatchNorm
    batch statistics, or with ``joint`` in one pass over both. The model's kernels (reference, eager, compiled:
    :func:`actionbind.kernels.set_kernels`) decide which computation runs."""
    norm = energy_norm(sigma)
    if joint:
        z, z_next = model.encode(torch.cat([obs, next_obs])).split(len(obs))  # [B, K, D] each
    else:
        z = model.encode(obs)                                   # [B, K, D]
        z_next = model.encode(next_obs)                         # [B, K, D]
    pos = model.positive_energy(z, action, z_next, norm).mean()
    neg = negative_hinge(z, z[perm], norm, hinge, mode)
    loss = pos + neg
    return loss, {"loss": loss.detach(), "pos": pos.detach(), "neg": neg.detach()}
