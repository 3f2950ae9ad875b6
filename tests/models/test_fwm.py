"""Factored world model (spec pickplace.md §8): shapes, residual stack, attention, loss, batch inputs."""

import numpy as np
import pytest
import torch

from actionbind.config import FWMConfig, TrainConfig, to_dict, train_config_from_dict
from actionbind.data.pickplace.datasets import factored_batch
from actionbind.envs.pickplace.observe import coord_table, factored_state
from actionbind.errors import ActionbindError
from actionbind.models.fwm import FactoredWorldModel
from actionbind.kernels import set_kernels
from actionbind.models.loss import contrastive_loss, energy_norm


def make(binding="copy", layers=1, **kw):
    torch.manual_seed(0)
    return FactoredWorldModel(FWMConfig(binding=binding, layers=layers, hidden=32, edge_dim=16, value_dim=24, **kw))


def inputs(B=5, seed=0, Da=2):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, 6, 14, 18, 18, generator=g), torch.rand(B, Da, generator=g) * 2 - 1


@pytest.mark.parametrize("binding", ["copy", "soft"])
@pytest.mark.parametrize("layers", [1, 2, 3, 4])
def test_shapes(binding, layers):
    m = make(binding, layers).eval()
    obs, a = inputs()
    z = m.encode(obs)
    assert z.shape == (5, 6, 8)
    assert m.step(z, a).shape == (5, 6, 8)
    zs = m.rollout(z, a[:, None].expand(5, 3, 2), every=True)
    assert zs.shape == (5, 4, 6, 8) and torch.equal(zs[:, 0], z)
    assert len(m.layers) == layers


def test_edge_actions_and_type_bit_shapes():
    m = make("soft", 2, edge_actions=True, action_type_bit=True).eval()
    obs, a = inputs(Da=3)
    assert m.step(m.encode(obs), a).shape == (5, 6, 8)
    assert m.layers[0].edge[0].in_features == 2 * 8 + 3


@pytest.mark.parametrize("binding", ["copy", "soft"])
def test_residual_stack_composes(binding):
    m = make(binding, 3).eval()
    obs, a = inputs()
    z = m.encode(obs)
    rows = m.route(z, a)                                  # alpha once from z, the same rows in every layer
    y = z
    for layer in m.layers:
        y = y + layer(y, rows)
    torch.testing.assert_close(m.step(z, a), y)


def test_zero_gnn_output_is_identity():
    m = make("soft", 4).eval()
    with torch.no_grad():
        for layer in m.layers:
            layer.node[-1].weight.zero_()
            layer.node[-1].bias.zero_()
    obs, a = inputs()
    z = m.encode(obs)
    assert torch.equal(m.step(z, a), z)


@pytest.mark.parametrize("per_layer,calls", [(False, 1), (True, 3)])
def test_attention_once_per_transition(per_layer, calls, monkeypatch):
    m = make("soft", 3, attention_per_layer=per_layer).eval()
    obs, a = inputs()
    z = m.encode(obs)
    n = {"calls": 0}
    orig = m.attention.weights

    def counting(*args):
        n["calls"] += 1
        return orig(*args)
    monkeypatch.setattr(m.attention, "weights", counting)
    m.step(z, a)
    assert n["calls"] == calls
    m.rollout(z, a[:, None].expand(5, 2, 2))
    assert n["calls"] == 3 * calls                        # recomputed at every rollout step


def test_attention_sums_to_one():
    m = make("soft", 1).eval()
    obs, a = inputs(B=7)
    alpha = m.attention_weights(m.encode(obs), a)
    assert alpha.shape == (7, 6) and (alpha >= 0).all()
    torch.testing.assert_close(alpha.sum(-1), torch.ones(7))
    with pytest.raises(ValueError):
        make("copy").attention_weights(m.encode(obs), a)


def test_slot_mean_loss_matches_eq5():
    m = make("soft", 2).train()
    obs, a = inputs(B=6)
    nxt, _ = inputs(B=6, seed=1)
    perm = torch.tensor([3, 4, 5, 0, 1, 2])
    loss, parts = contrastive_loss(m, obs, a, nxt, perm, sigma=0.5, hinge=1.0, mode="slot_mean")
    torch.manual_seed(0)
    z, zn = m.encode(obs), m.encode(nxt)
    norm = energy_norm(0.5)
    pos = (norm * (m.step(z, a) - zn).pow(2).sum(-1).mean(-1)).mean()
    neg = torch.relu(1.0 - norm * (z - z[perm]).pow(2).sum(-1).mean(-1)).mean()
    torch.testing.assert_close(loss, pos + neg)
    loss.backward()
    assert all(p.grad is not None for p in m.layers.parameters())


def test_factored_batch_matches_numpy():
    rng = np.random.default_rng(0)
    B = 4
    crops = rng.integers(0, 256, (B, 6, 2, 3, 18, 18), dtype=np.uint8)
    r0 = rng.integers(0, 70, (B, 6, 2)); c0 = rng.integers(0, 70, (B, 6, 2))
    boxes = np.stack([r0, c0, r0 + rng.integers(18, 21, r0.shape), c0 + rng.integers(18, 21, c0.shape)], -1)
    boxes[0, 0, 1] = (5, 5, 5, 5)                         # an empty box gives zero coordinates
    held = np.zeros((B, 6), np.uint8); held[1, 2] = 1
    boxes[1, 2] = (0, 0, 90, 90)
    ref = factored_state(crops, boxes.astype(np.int16), held)
    out = factored_batch(torch.from_numpy(crops), torch.from_numpy(boxes), torch.from_numpy(held.astype(bool)),
                         torch.from_numpy(np.array(coord_table())))
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-6)


def test_config_roundtrip_and_validation():
    cfg = TrainConfig(model=FWMConfig(binding="soft", layers=3))
    assert train_config_from_dict(to_dict(cfg)) == cfg
    # config.json of runs written before the model kind became a tag of `model` still loads
    old = {k: v for k, v in to_dict(TrainConfig()).items()}
    old["model"] = {k: v for k, v in old["model"].items() if k != "kind"}
    assert train_config_from_dict(dict(old, model_kind="cswm", fwm=to_dict(FWMConfig()))) == TrainConfig()
    fwm_old = dict(old, model_kind="fwm", fwm={k: v for k, v in to_dict(cfg.model).items() if k != "kind"})
    assert train_config_from_dict(fwm_old) == cfg
    assert train_config_from_dict(old) == TrainConfig()
    with pytest.raises(ActionbindError, match="--model.layers"):
        FWMConfig(layers=0)
    with pytest.raises(ActionbindError, match="--model.binding"):
        FWMConfig(binding="hard")
    with pytest.raises(ActionbindError, match="unknown model kind"):
        train_config_from_dict(dict(old, model={"kind": "x"}))


def test_fast_encoder_equals_plain_conv_stack(tol=1e-4):
    """Channels-last convs and the last conv as a Linear give the Conv2d stack's latents and gradients (fp32)."""
    m = make("soft", 2)
    obs, a = inputs(B=4)
    nxt = obs.flip(0)
    out = []
    for ref in (False, True):
        m.zero_grad()
        set_kernels(m, "reference" if ref else "eager")
        loss, _ = contrastive_loss(m, obs, a, nxt, torch.tensor([1, 2, 3, 0]), mode="slot_mean")
        loss.backward()
        out.append((m.encode(obs).detach(), loss.detach(),
                    {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}))
    (z0, l0, g0), (z1, l1, g1) = out
    torch.testing.assert_close(z0, z1, rtol=tol, atol=tol)
    torch.testing.assert_close(l0, l1, rtol=tol, atol=tol)
    assert g0.keys() == g1.keys() and "encoder.cnn.6.weight" in g0
    for n in g0:
        torch.testing.assert_close(g0[n], g1[n], rtol=tol, atol=tol * g1[n].abs().max().item() + tol, msg=n)
    # The outer ring of the last kernel never meets data: it gets no gradient on either path.
    w = g0["encoder.cnn.6.weight"]
    assert w[:, :, 0].abs().max() == 0 and w[:, :, :, -1].abs().max() == 0


@pytest.mark.parametrize("autocast", [False, True])
def test_fast_encoder_takes_the_training_layout_and_nchw_alike(autocast):
    """The channels-last view training builds (:func:`factored_batch`) and the same values in NCHW give the same
    latents, under autocast too."""
    m = make("copy").train()
    obs, _ = inputs(B=3)
    view = obs.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)    # [B, K, C, n, n] over [B, K, n, n, C]
    assert torch.equal(view, obs) and not view.is_contiguous()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        z_nchw, z_view = m.encode(obs), m.encode(view)
    torch.testing.assert_close(z_view, z_nchw, rtol=1e-5, atol=1e-5)


def _gnn_outputs(layer, y, a, edge_action, alpha, kernels):
    set_kernels(layer, kernels)
    layer.zero_grad()
    leaves = {"y": y, "a": a, "edge_action": edge_action, "alpha": alpha}
    leaves = {k: v.clone().requires_grad_() for k, v in leaves.items() if v is not None}
    out = layer(leaves["y"], leaves["a"], leaves.get("edge_action"), leaves.get("alpha"))
    (out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype).view_as(out)).sum().backward()
    grads = {n: p.grad.clone() for n, p in layer.named_parameters()}
    grads.update({k: v.grad for k, v in leaves.items()})
    return out.detach(), grads


@pytest.mark.parametrize("K", [2, 3, 6])
@pytest.mark.parametrize("edge_actions", [False, True])
@pytest.mark.parametrize("soft", [False, True])
def test_factored_gnn_layer_equals_pairwise_reference_fp64(K, edge_actions, soft):
    """The fast GNN layer (both edge Linears off the K(K-1) edges; under soft attention the value projected once
    per sample) is the per-pair, per-slot reference: output and every gradient (parameters, slots, node and edge
    actions, attention weights) agree to rounding in fp64."""
    from actionbind.models.fwm import GNNLayer
    torch.manual_seed(K)
    layer = GNNLayer(4, 3, 2 if edge_actions else 0, K, hidden=16, edge_dim=12).double()
    for p in layer.parameters():            # non-trivial LayerNorm affine and biases
        torch.nn.init.normal_(p, std=0.5)
    g = torch.Generator().manual_seed(1)
    y = torch.randn(7, K, 4, generator=g, dtype=torch.float64)
    a = torch.randn(*((7, 3) if soft else (7, K, 3)), generator=g, dtype=torch.float64)
    alpha = torch.softmax(torch.randn(7, K, generator=g, dtype=torch.float64), -1) if soft else None
    e = torch.randn(7, 2, generator=g, dtype=torch.float64) if edge_actions else None
    o_fast, g_fast = _gnn_outputs(layer, y, a, e, alpha, "eager")
    o_ref, g_ref = _gnn_outputs(layer, y, a, e, alpha, "reference")
    assert (o_ref - o_fast).abs().max() < 1e-12
    expected = {"edge.0.weight", "edge.1.weight", "edge.3.bias", "node.0.weight", "y", "a"}
    expected |= {"alpha"} if soft else set()
    assert g_fast.keys() == g_ref.keys() and expected <= g_ref.keys()
    for n in g_ref:
        assert (g_ref[n] - g_fast[n]).abs().max() < 1e-11 * (1 + g_ref[n].abs().max()), n


@pytest.mark.parametrize("binding", ["copy", "soft"])
@pytest.mark.parametrize("per_layer", [False, True])
def test_fast_transition_equals_reference_fp64(binding, per_layer):
    """The transition model's positive energy (L = 2 GNN layers with edge actions, attention once or per layer)
    and the gradients of every parameter and of z: fast path against reference in fp64 (the encoder, whose
    latents are fp32 by design, is covered by the fp32 test above)."""
    torch.manual_seed(0)
    m = FactoredWorldModel(FWMConfig(binding=binding, layers=2, hidden=32, edge_dim=16, value_dim=24,
                                     edge_actions=True, attention_per_layer=per_layer)).double()
    g = torch.Generator().manual_seed(3)
    z, z_next = (torch.randn(5, 6, 8, generator=g, dtype=torch.float64) for _ in range(2))
    a = torch.rand(5, 2, generator=g, dtype=torch.float64) * 2 - 1
    out = []
    for kernels in ("eager", "reference"):
        set_kernels(m, kernels)
        m.zero_grad()
        zz = z.clone().requires_grad_()
        energy = m.positive_energy(zz, a, z_next, 0.5).sum()
        energy.backward()
        grads = {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}
        out.append((energy.detach(), dict(grads, z=zz.grad)))
    (e0, g0), (e1, g1) = out
    assert abs(e0 - e1) < 1e-12 * (1 + abs(e1))
    assert g0.keys() == g1.keys() and "layers.1.edge.0.weight" in g0
    assert ("attention.value.0.weight" in g0) == (binding == "soft")
    for n in g1:
        assert (g0[n] - g1[n]).abs().max() < 1e-10 * (1 + g1[n].abs().max()), n


def test_factored_edge_mlp_bf16_autocast_close_to_reference():
    """Under bf16 autocast the fast path's sum and LayerNorm run in fp32: its output stays within bf16 rounding
    of the pairwise reference's (2% of the output's scale)."""
    from actionbind.models.fwm import GNNLayer
    torch.manual_seed(0)
    layer = GNNLayer(8, 2, 0, 6, hidden=64, edge_dim=64)
    g = torch.Generator().manual_seed(2)
    y, a = torch.randn(32, 6, 8, generator=g), torch.randn(32, 6, 2, generator=g)
    outs = []
    for kernels in ("eager", "reference"):
        set_kernels(layer, kernels)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            outs.append(layer(y, a).float())
    set_kernels(layer, "reference")
    ref32 = layer(y, a)
    scale = ref32.abs().max().item()
    for o in outs:
        assert (o - ref32).abs().max().item() < 0.02 * scale
