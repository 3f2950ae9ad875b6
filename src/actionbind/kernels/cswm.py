"""Fast forms of the image models' encoder, action attention and transition step (:mod:`actionbind.models`),
chosen by :func:`actionbind.kernels.implementation`; each computes what the plain method it replaces computes.

The transition (:class:`~actionbind.models.gnn.TransitionGNN`) is the same maths as the plain GNN but

1. sums the K-1 messages *before* the edge MLP's last Linear (it is affine, so
   ``sum_j (W h_ij + b) = W sum_j h_ij + (K-1) b``), saving a third of the edge matmuls;
2. for large batches folds that last Linear into the aggregate columns of the node MLP's first Linear (two affine
   maps compose: one H x H product per call instead of an H x H matmul over every slot);
3. splits the node MLP's first Linear into its state, action and aggregate columns (:func:`node_pre`,
   :func:`action_term`), so a binding adds the action's contribution ``W_a a`` per slot without re-running the
   rest (:mod:`.bindings`): hard attention's exact expectation takes two node passes instead of K GNN passes.

The attention keys fold the key MLP's last Linear into the query, ``<W h_k + b, q> = <h_k, W^T q> + <b, q>``: one
[B, Dk] x [Dk, H] product per sample instead of an H x Dk matmul over every slot. The small encoder's first conv
(stride = kernel) runs as a patch matmul; the medium and large CNNs run channels-last on the CPU. With compiled
kernels, large CPU training batches go through :mod:`.edge`, :mod:`.mlp` and :mod:`.batchnorm`.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from actionbind import kernels
from actionbind.kernels import batchnorm, edge, mlp as kmlp
from actionbind.models.dispatch import fast_form, register
from actionbind.models.layers import full_precision
from actionbind.precision import compute_dtype


# -- the transition GNN -----------------------------------------------------------------------------------------
def edge_hidden_sum(gnn, z: torch.Tensor) -> torch.Tensor:
    """Edge MLP up to (not including) its last Linear, summed over senders: [B, K, D] -> [B, K, H]."""
    K = gnn.K
    if kernels.use_compiled(gnn.kernels, z, z.shape[0] * K * (K - 1), kernels.MIN_EDGES):
        return _edge_hidden_sum_fused(gnn, z)
    pairs = torch.cat([z[:, gnn.recv], z[:, gnn.send]], -1)   # [B, K(K-1), 2D] receiver-major, tiny
    h = torch.relu(gnn.edge.first(pairs))                     # [B, K(K-1), H]
    h = torch.relu(gnn.edge.norm(gnn.edge.second(h)))         # [B, K(K-1), H]
    return h.unflatten(1, (K, K - 1)).sum(2)                  # [B, K, H] sum over senders


def _edge_hidden_sum_fused(gnn, z: torch.Tensor) -> torch.Tensor:
    lin1, lin2, norm = gnn.edge.first, gnn.edge.second, gnn.edge.norm
    D = gnn.D
    with torch.autocast(z.device.type, enabled=False):       # the first Linear per slot, fp32 (tiny)
        zf = full_precision(z)
        P = F.linear(zf, lin1.weight[:, :D], lin1.bias)       # [B, K, H] receiver half
        Q = F.linear(zf, lin1.weight[:, D:])                   # [B, K, H] sender half
    return edge.EdgeHiddenSum.apply(P, Q, lin2.weight, lin2.bias, norm.weight, norm.bias, norm.eps,
                                    compute_dtype(z, torch.float32), edge.shift_layout(gnn.K, z.device))


def edge_aggregate(gnn, z: torch.Tensor) -> torch.Tensor | None:
    """Summed incoming messages per slot: [B, K, D] -> [B, K, H] (None when K = 1)."""
    if gnn.edge is None:
        return None
    lin3 = gnn.edge.last
    return F.linear(edge_hidden_sum(gnn, z), lin3.weight, lin3.bias * (gnn.K - 1))  # [B, K, H]


def node_pre(gnn, z: torch.Tensor) -> torch.Tensor:
    """First node Linear of ``[z, 0, agg]``, i.e. without the action columns: [B, K, D] -> [B, K, H]."""
    lin1 = gnn.node.first
    D, A = gnn.D, gnn.A
    w_state = lin1.weight[:, :D]                              # [H, D]
    if gnn.edge is None:
        return F.linear(z, w_state, lin1.bias)                # [B, K, H]
    w_agg = lin1.weight[:, D + A:]                            # [H, H]
    if z.shape[0] * gnn.K < gnn.H:                            # small batch: applying lin3 is cheaper
        return F.linear(z, w_state, lin1.bias) + F.linear(edge_aggregate(gnn, z), w_agg)
    lin3 = gnn.edge.last
    hidden = edge_hidden_sum(gnn, z)                          # [B, K, H]
    dtype = compute_dtype(z, hidden.dtype)
    with torch.autocast(z.device.type, enabled=False):        # compose in the compute dtype (AMX in bf16)
        w = w_agg.to(dtype) @ lin3.weight.to(dtype)           # [H, H] composed affine map
        b = lin1.bias + (gnn.K - 1) * (w_agg @ lin3.bias)    # [H] fp32: both biases, added once
        return F.linear(z.to(dtype), w_state.to(dtype), b.to(dtype)) + F.linear(hidden.to(dtype), w)  # [B, K, H]


def action_term(gnn, action: torch.Tensor) -> torch.Tensor:
    """Contribution of an action row to the first node Linear: [..., A] -> [..., H]."""
    return F.linear(action, gnn.node.first.weight[:, gnn.D:gnn.D + gnn.A])


def node_out(gnn, pre: torch.Tensor) -> torch.Tensor:
    """Rest of the node MLP from the first Linear's pre-activation: [..., H] -> [..., D] fp32."""
    return kmlp.mlp_tail(gnn.node, pre, gnn.kernels)          # [..., D] fp32


@register("cswm.step")
def step(model, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``WorldModel.plain_step``: z + dz from the node pre-activation with the binding's action term added."""
    binding = model.binding
    pre = fast_form("binding.node_input", binding)(binding, model, z, action, node_pre(model.gnn, z))  # [B, K, H]
    return z + node_out(model.gnn, pre)                       # [B, K, D]


# -- the encoder ------------------------------------------------------------------------------------------------
def patchifies(conv: nn.Module) -> bool:
    """Whether a conv's stride equals its kernel without padding: it is a matmul over disjoint patches."""
    return (isinstance(conv, nn.Conv2d) and conv.stride == conv.kernel_size and conv.padding == (0, 0)
            and conv.dilation == (1, 1) and conv.groups == 1)


@register("encoder.extract")
def extract(enc, obs: torch.Tensor) -> torch.Tensor:
    """``Encoder.plain_extract``. The small encoder's first conv runs as a patch matmul (same maths as the Conv2d,
    but its backward is a plain matmul rather than a slow strided-conv kernel); uint8 patches are gathered as
    bytes and the 1/255 goes into the weight. On the CPU the medium and large CNNs run channels-last (NHWC), the
    layout oneDNN's convolutions are fastest in: the frames are converted once, every Conv, BatchNorm and
    activation keeps the layout, and the maps are made contiguous again when the object MLP flattens them (Cubes
    encoder, forward and backward at batch 256, fp32, 2 cores: 1.3-1.6x)."""
    conv = enc.cnn.first
    if not patchifies(conv):
        nhwc = obs.device.type == "cpu"
        layout = torch.channels_last if nhwc else torch.contiguous_format
        if obs.dtype == torch.uint8:
            obs = obs.to(torch.float32, memory_format=layout).div_(255.0)   # [B, C, H, W], one copy
        elif nhwc:
            obs = obs.contiguous(memory_format=layout)
        B, _, H, W = obs.shape
        if enc.training and kernels.use_compiled(enc.kernels, obs, B * H * W, kernels.MIN_BN_ROWS):
            return fused_cnn(enc.cnn, obs)                    # [B, K, h, w]
        return enc.cnn(obs)                                   # [B, K, h, w]
    B, C, H, W = obs.shape
    k = conv.kernel_size[0]
    dtype = compute_dtype(obs, conv.weight.dtype)
    if kernels.use_compiled(enc.kernels, obs, B, kernels.MIN_PATCH_BATCH):
        patches = edge.patches(obs, k, dtype)                 # [B, h, w, C*k*k]
    else:
        patches = obs.reshape(B, C, H // k, k, W // k, k).permute(0, 2, 4, 1, 3, 5)   # [B, h, w, C, k, k]
        if torch.is_autocast_enabled(obs.device.type) or obs.dtype == torch.uint8:   # gather and cast in one copy
            patches = patches.to(dtype, memory_format=torch.contiguous_format)
        patches = patches.reshape(B, H // k, W // k, C * k * k)
    weight = conv.weight.flatten(1)                           # [32, C*k*k]
    if obs.dtype == torch.uint8:
        weight = weight / 255.0
    x = F.linear(patches, weight, conv.bias)                  # [B, h, w, 32]
    return enc.cnn.after_first(x.permute(0, 3, 1, 2))         # [B, K, h, w]


def fused_cnn(cnn: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """The CNN with each (BatchNorm, ReLU / LeakyReLU) pair as one fused training-mode pair."""
    layers = list(cnn)
    i = 0
    while i < len(layers):
        layer = layers[i]
        slope = batchnorm.fusable_slope(layer, layers[i + 1]) if i + 1 < len(layers) else None
        if slope is not None:
            x = batchnorm.batchnorm_act(x, layer, slope)      # [B, C, H, W] channels-last
            i += 2
        else:
            x = layer(x)
            i += 1
    return x


@register("encoder.embed")
def embed(enc, maps: torch.Tensor) -> torch.Tensor:
    """``Encoder.plain_embed``: the object MLP, through :func:`.mlp.mlp_tail` (fused for large CPU training
    batches with compiled kernels)."""
    return kmlp.mlp_tail(enc.mlp, enc.mlp.first(maps), enc.kernels)   # [B, K, D] fp32


# -- the action attention ---------------------------------------------------------------------------------------
@register("attention.weights")
def attention_weights(att, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``ActionAttention.plain_weights`` with the key MLP's last Linear folded into the query; the logits of large
    CPU training batches through :func:`.mlp.mlp_dot` with compiled kernels."""
    q = att.query(action)                                     # [B, Dk]
    last = att.key.last
    with torch.autocast(z.device.type, enabled=False):
        q_in = q @ last.weight.to(q.dtype)                    # [B, H]   W^T q, in the compute dtype
        q_bias = full_precision(q) @ last.bias                # [B]
    logits = kmlp.mlp_dot(att.key, att.key.first(z), full_precision(q_in), att.kernels)  # [B, K] fp32
    with torch.autocast(z.device.type, enabled=False):
        return torch.softmax((logits + q_bias[:, None].to(logits.dtype)) * att.scale, dim=-1)  # [B, K]
