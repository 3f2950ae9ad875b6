"""Transition GNN T of C-SWM (Kipf et al., 2020, §2.2), as used by Biza et al. (2022, §3).

One round of message passing on the complete graph over K slots without self-edges::

    agg_i = sum_{j != i} edge([z_i, z_j])          # receiver first
    dz_i  = node([z_i, a_i, agg_i])                # a_i: the action row slot i receives
    z'_i  = z_i + dz_i

:meth:`TransitionGNN.forward` computes it as the original code does: an explicit edge list, concatenated
inputs, full MLPs and a scatter-add over receivers. The fast form of the whole step (:mod:`actionbind.kernels.cswm`)
has the same maths and parameters but sums the messages before the edge MLP's last Linear, folds affine maps
together and splits the node MLP's first Linear by input, so that the action's contribution can be added per
slot: the key to exact hard attention in two node passes instead of K GNN passes.
"""

from __future__ import annotations

import torch
from torch import nn

from actionbind.models.layers import mlp


class TransitionGNN(nn.Module):
    """C-SWM's transition GNN over K slots.

    Args:
        embed_dim: D, the size of a slot embedding.
        action_dim: size of the action row each slot's node MLP receives (the binding decides its content).
        num_slots: K; with K = 1 there are no edges and no edge MLP.
        hidden: width of the edge and node MLPs (the edge MLP's output too).
    """

    def __init__(self, embed_dim: int, action_dim: int, num_slots: int, hidden: int = 512):
        super().__init__()
        self.D, self.A, self.K, self.H = embed_dim, action_dim, num_slots, hidden
        self.edge = mlp(2 * embed_dim, hidden, hidden) if num_slots > 1 else None
        node_in = embed_dim + action_dim + (hidden if num_slots > 1 else 0)
        self.node = mlp(node_in, hidden, embed_dim)
        pairs = [(i, j) for i in range(num_slots) for j in range(num_slots) if i != j]
        # The edge list, ordered by receiver (K-1 senders each).
        self.register_buffer("recv", torch.tensor([p[0] for p in pairs], dtype=torch.long), persistent=False)
        self.register_buffer("send", torch.tensor([p[1] for p in pairs], dtype=torch.long), persistent=False)
        self.kernels = "eager"
        """The kernels mode (:func:`actionbind.kernels.set_kernels`); the fast step reads it."""

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """dz [B, K, D] for slots z [B, K, D] and per-slot action rows [B, K, A]."""
        B, K, D = z.shape
        flat = z.reshape(B * K, D)                              # [B*K, D]
        a = action.reshape(B * K, -1)                           # [B*K, A]
        if self.edge is None:
            return self.node(torch.cat([flat, a], -1)).view(B, K, D)
        offs = (torch.arange(B, device=z.device) * K)[:, None]
        row = (offs + self.recv[None]).reshape(-1)              # [B*K(K-1)] receivers
        col = (offs + self.send[None]).reshape(-1)              # [B*K(K-1)] senders
        msg = self.edge(torch.cat([flat[row], flat[col]], -1))  # [B*K(K-1), H] edge([z_i, z_j])
        agg = torch.zeros(B * K, self.H, dtype=msg.dtype, device=z.device).index_add_(0, row, msg)  # [B*K, H]
        return self.node(torch.cat([flat, a, agg.to(flat.dtype)], -1)).view(B, K, D)  # [B, K, D]
