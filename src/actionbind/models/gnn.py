"""Transition GNN T of C-SWM (Kipf et al., 2020, §2.2), as used by Biza et al. (2022, §3).

One round of message passing on the complete graph over K slots without self-edges::

    agg_i = sum_{j != i} edge([z_i, z_j])          # receiver first
    dz_i  = node([z_i, a_i, agg_i])                # a_i: the action row slot i receives
    z'_i  = z_i + dz_i

Two implementations share one set of parameters:

* :meth:`TransitionGNN.reference` follows the original code: an explicit edge list, concatenated inputs,
  full MLPs and a scatter-add over receivers.
* The fast path (:meth:`node_pre`, :meth:`action_term`, :meth:`node_out`) is mathematically the same but
  (1) sums the K-1 messages *before* the edge MLP's last Linear (it is affine, so
  ``sum_j (W h_ij + b) = W sum_j h_ij + (K-1) b``), saving a third of the edge matmuls; (2) for large batches
  folds that last Linear into the aggregate columns of the node MLP's first Linear (two affine maps compose:
  one H x H product per call instead of an H x H matmul over every slot); and (3) splits the node MLP's first
  Linear into its state, action and aggregate columns, so callers can add the action's contribution
  ``W_a a`` per slot without re-running the rest: the key to exact hard attention in two node passes
  instead of K GNN passes.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from actionbind import kernels
from actionbind.kernels import edge, mlp as kmlp
from actionbind.models.layers import full_precision, mlp
from actionbind.precision import compute_dtype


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
        # Edge list of the reference path, ordered by receiver (K-1 senders each).
        self.register_buffer("recv", torch.tensor([p[0] for p in pairs], dtype=torch.long), persistent=False)
        self.register_buffer("send", torch.tensor([p[1] for p in pairs], dtype=torch.long), persistent=False)
        self.register_buffer("shift_send", edge.shift_senders(num_slots), persistent=False)
        self.kernels = "eager"
        """``compiled``: CPU training steps with at least ``kernels.MIN_EDGES`` edges run the edge MLP through
        :mod:`.kernels.edge`, large node batches :func:`.kernels.mlp.mlp_tail` (see :func:`.kernels.set_kernels`;
        the reference path is :meth:`reference`, which the callers choose)."""

    # -- fast path -----------------------------------------------------------------------------------
    def edge_hidden_sum(self, z: torch.Tensor) -> torch.Tensor:
        """Edge MLP up to (not including) its last Linear, summed over senders: [B, K, D] -> [B, K, H]."""
        K = self.K
        if kernels.use_compiled(self.kernels, z, z.shape[0] * K * (K - 1), kernels.MIN_EDGES):
            return self._edge_hidden_sum_fused(z)
        pairs = torch.cat([z[:, self.recv], z[:, self.send]], -1)  # [B, K(K-1), 2D] receiver-major, tiny
        h = torch.relu(self.edge[0](pairs))                      # [B, K(K-1), H]
        h = torch.relu(self.edge[3](self.edge[2](h)))            # [B, K(K-1), H]
        return h.unflatten(1, (K, K - 1)).sum(2)                # [B, K, H] sum over senders

    def _edge_hidden_sum_fused(self, z: torch.Tensor) -> torch.Tensor:
        lin1, _, lin2, norm, _, _ = self.edge
        D = self.D
        with torch.autocast(z.device.type, enabled=False):     # the first Linear per slot, fp32 (tiny)
            zf = full_precision(z)
            P = F.linear(zf, lin1.weight[:, :D], lin1.bias)     # [B, K, H] receiver half
            Q = F.linear(zf, lin1.weight[:, D:])                 # [B, K, H] sender half
        return edge.EdgeHiddenSum.apply(P, Q, lin2.weight, lin2.bias, norm.weight, norm.bias, norm.eps,
                                         compute_dtype(z, torch.float32), self.shift_send)  # [B, K, H]

    def edge_aggregate(self, z: torch.Tensor) -> torch.Tensor | None:
        """Summed incoming messages per slot: [B, K, D] -> [B, K, H] (None when K = 1)."""
        if self.edge is None:
            return None
        lin3 = self.edge[5]
        return F.linear(self.edge_hidden_sum(z), lin3.weight, lin3.bias * (self.K - 1))  # [B, K, H]

    def node_pre(self, z: torch.Tensor) -> torch.Tensor:
        """First node Linear of ``[z, 0, agg]``, i.e. without the action columns: [B, K, D] -> [B, K, H]."""
        lin1 = self.node[0]
        D, A = self.D, self.A
        w_state = lin1.weight[:, :D]                            # [H, D]
        if self.edge is None:
            return F.linear(z, w_state, lin1.bias)              # [B, K, H]
        w_agg = lin1.weight[:, D + A:]                          # [H, H]
        if z.shape[0] * self.K < self.H:                        # small batch: applying lin3 is cheaper
            return F.linear(z, w_state, lin1.bias) + F.linear(self.edge_aggregate(z), w_agg)
        lin3 = self.edge[5]
        hidden = self.edge_hidden_sum(z)                        # [B, K, H]
        dtype = compute_dtype(z, hidden.dtype)
        with torch.autocast(z.device.type, enabled=False):      # compose in the compute dtype (AMX in bf16)
            w = w_agg.to(dtype) @ lin3.weight.to(dtype)         # [H, H] composed affine map
            b = lin1.bias + (self.K - 1) * (w_agg @ lin3.bias)  # [H] fp32: both biases, added once
            return F.linear(z.to(dtype), w_state.to(dtype), b.to(dtype)) + F.linear(hidden.to(dtype), w)  # [B, K, H]

    def action_term(self, action: torch.Tensor) -> torch.Tensor:
        """Contribution of an action row to the first node Linear: [..., A] -> [..., H]."""
        return F.linear(action, self.node[0].weight[:, self.D:self.D + self.A])

    def node_out(self, pre: torch.Tensor) -> torch.Tensor:
        """Rest of the node MLP from the first Linear's pre-activation: [..., H] -> [..., D] fp32."""
        return kmlp.mlp_tail(self.node, pre, self.kernels)     # [..., D] fp32

    # -- reference path (the original code's structure) ---------------------------------------------
    def reference(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """dz for per-slot actions [B, K, A], computed as the original implementation does."""
        B, K, D = z.shape
        flat = z.reshape(B * K, D)                              # [B*K, D]
        a = action.reshape(B * K, -1)                           # [B*K, A]
        if self.edge is None:
            return self.node(torch.cat([flat, a], -1)).view(B, K, D)
        offs = (torch.arange(B, device=z.device) * K)[:, None]
        row = (offs + self.recv[None]).reshape(-1)              # [B*K(K-1)] receivers
        col = (offs + self.send[None]).reshape(-1)              # [B*K(K-1)] senders
        msg = self.edge(torch.cat([flat[row], flat[col]], -1))  # [B*K(K-1), H]
        agg = torch.zeros(B * K, self.H, dtype=msg.dtype, device=z.device).index_add_(0, row, msg)  # [B*K, H]
        return self.node(torch.cat([flat, a, agg.to(flat.dtype)], -1)).view(B, K, D)  # [B, K, D]
