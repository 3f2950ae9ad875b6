"""Fast forms of the factored world model (:mod:`actionbind.models.fwm`), chosen by
:func:`actionbind.kernels.implementation`; each computes what the plain method it replaces computes.

* ``fwm.cnn``: the object encoder's convs channels-last with the input cast once to the autocast dtype, and the
  last conv as a Linear: on its 3 x 3 input with padding 1 the 5 x 5 kernel's outer ring only ever meets zeros,
  so the conv is a matmul with the kernel's central 3 x 3 (measured on one core, bf16: encoder forward+backward
  101 -> 70 ms for 1536 crops).
* ``fwm.layer``: the GNN layer with both edge Linears moved off the K(K-1) edges (:func:`aggregate`) and, under
  soft attention's per-slot weights, the value projected once per sample through the node MLP's first Linear,
  ``W (alpha_k v) = alpha_k (W v)``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from actionbind import kernels
from actionbind.kernels import edge, factored
from actionbind.models.dispatch import register
from actionbind.models.layers import full_precision
from actionbind.precision import compute_dtype


@register("fwm.cnn")
def cnn(enc, x: torch.Tensor) -> torch.Tensor:
    """``ObjectEncoder.plain_cnn``: [B*K, C, 18, 18] -> [B*K, 64, 1, 1]."""
    last = enc.cnn.last
    # cast, then channels-last: a no-op for training's channels-last input, where a cast with
    # memory_format= took 4 ms instead of 0.6 at batch 256 (and 13 ms instead of 5 from NCHW)
    x = x.to(compute_dtype(x)).contiguous(memory_format=torch.channels_last)
    h = enc.cnn.before_last(x)                                # [B*K, 64, 3, 3]
    k, pad = last.kernel_size[0], last.padding[0]
    if h.shape[-2:] == (k - 2 * pad, k - 2 * pad):           # one output pixel
        w = last.weight[:, :, pad:k - pad, pad:k - pad]      # [64, 64, 3, 3] the taps that see data
        return nn.functional.linear(h.flatten(1), w.flatten(1), last.bias)[:, :, None, None]  # [B*K, 64, 1, 1]
    return last(h)


@register("fwm.layer")
def layer(gnn, y: torch.Tensor, node_action: torch.Tensor, edge_action: torch.Tensor | None = None,
          alpha: torch.Tensor | None = None) -> torch.Tensor:
    """``GNNLayer.plain_forward`` with :func:`aggregate`; with ``alpha``, the row projected once per sample."""
    if alpha is None:
        parts = [y, node_action]
        if gnn.edge is not None:
            parts.append(aggregate(gnn, y, edge_action))                      # [B, K, E]
        return gnn.node(torch.cat(parts, -1))                                 # [B, K, Dz]
    first, norm, act, last = gnn.node.first, gnn.node.norm, gnn.node.act, gnn.node.last
    w, Dz, An = first.weight, y.shape[-1], node_action.shape[-1]              # w [H, Dz + An (+ E)]
    term = F.linear(node_action, w[:, Dz:Dz + An])                            # [B, H] W_a v, once per sample
    pre = F.linear(y, w[:, :Dz], first.bias) + alpha[:, :, None].to(term.dtype) * term[:, None]  # [B, K, H]
    if gnn.edge is not None:
        pre = pre + F.linear(aggregate(gnn, y, edge_action), w[:, Dz + An:])  # [B, K, H]
    return last(act(norm(pre)))                                               # [B, K, Dz]


def aggregate(gnn, y: torch.Tensor, edge_action: torch.Tensor | None = None) -> torch.Tensor:
    """``GNNLayer.aggregate`` with both Linears moved off the K(K-1) edges, since both are affine: the first as
    ``W_r y_i + W_s y_j (+ W_a a) + b`` from per-slot products (one [B, K] matmul per half), the last after the
    sum, ``sum_j (W h_ij + b) = W sum_j h_ij + (K - 1) b``. What stays per edge is the broadcast add, LayerNorm and
    ReLU (in fp32 under autocast, receiver-major as the layer's ``recv``). At K = 6 the edge MLP's matmuls, most
    of the GNN's FLOPs (4 GFLOP a forward pass per layer at batch 256), shrink 5-fold. With compiled kernels,
    training batches run that per-edge work as :class:`.factored.EdgeNormSum`, which writes no edge-sized tensor
    forward."""
    B, K, Dz = y.shape
    first, norm, act, last = gnn.edge.first, gnn.edge.norm, gnn.edge.act, gnn.edge.last
    w = first.weight                                                          # [H, 2Dz (+ Ae)]
    recv = F.linear(y, w[:, :Dz], first.bias)                                 # [B, K, H] receiver half + bias
    if edge_action is not None:
        recv = recv + F.linear(edge_action, w[:, 2 * Dz:])[:, None]           # [B, K, H] + the action's part
    send = F.linear(y, w[:, Dz:2 * Dz])                                       # [B, K, H] sender half
    if kernels.use_compiled(gnn.kernels, y, B * K * (K - 1), kernels.MIN_FWM_EDGES):
        hidden = factored.edge_norm_sum(recv, send, norm, edge.shift_layout(K, y.device))  # [B, K, H] fp32
    else:
        pre = full_precision(recv)[:, :, None] + full_precision(send)[:, gnn.send.view(K, K - 1)]  # [B, K, K-1, H]
        hidden = act(norm(pre)).sum(2)                                        # [B, K, H] sum over senders
    return F.linear(hidden, last.weight, last.bias * (K - 1))                 # [B, K, E]
