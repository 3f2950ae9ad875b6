"""Action attention (Biza et al., 2022, §3, Eq. 3-5): which slot does the action act on?

Keys come from each slot, the query from the action; the weights are a softmax over the K slots of the
scaled dot products, ``alpha = softmax_k(<key(z_k), query(a)> / sqrt(512))``. Soft attention also uses a
value MLP on the action (slot k receives ``alpha_k * value(a)``); hard attention does not.

:meth:`ActionAttention.plain_weights` computes the keys as written; the fast form
(:func:`actionbind.kernels.cswm.attention_weights`) folds the key MLP's last Linear into the query.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from actionbind.models import dispatch
from actionbind.models.layers import full_precision, mlp


class ActionAttention(nn.Module):
    """Keys from slots, a query (and optionally a value) from the action.

    Args:
        embed_dim: D, the size of a slot embedding (the key MLP's input).
        action_dim: size of the action vector (the query and value MLPs' input).
        hidden: hidden width of the three MLPs.
        key_dim: size of keys and queries (the logits are scaled by 1 / sqrt(key_dim)).
        value_dim: output size of the value MLP; None builds no value MLP (hard attention).
    """

    def __init__(self, embed_dim: int, action_dim: int, hidden: int = 512, key_dim: int = 512,
                 value_dim: int | None = 512):
        super().__init__()
        self.key = mlp(embed_dim, hidden, key_dim)
        self.query = mlp(action_dim, hidden, key_dim)
        self.value = mlp(action_dim, hidden, value_dim) if value_dim else None
        self.scale = 1.0 / math.sqrt(key_dim)
        self.kernels = "eager"
        """The kernels mode (:func:`actionbind.kernels.set_kernels`): ``reference`` runs :meth:`plain_weights`."""

    def weights(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Attention over slots: z [B, K, D], action [B, A] -> alpha [B, K] fp32, rows sum to one."""
        return dispatch.implementation(self, "attention.weights", self.plain_weights)(z, action)

    def plain_weights(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """:meth:`weights` as written: ``softmax_k(<key(z_k), query(a)> * scale)``, logits in fp32."""
        q = self.query(action)                                  # [B, Dk]
        k = self.key(z)                                         # [B, K, Dk]
        with torch.autocast(z.device.type, enabled=False):      # logits and weights in fp32
            logits = torch.einsum("bkd,bd->bk", full_precision(k), full_precision(q)) * self.scale  # [B, K]
            return torch.softmax(logits, dim=-1)                # [B, K]
