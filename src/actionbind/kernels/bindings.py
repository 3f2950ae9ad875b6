"""Fast forms of the action bindings (:mod:`actionbind.models.bindings`), one set per binding class, chosen by
:func:`actionbind.kernels.implementation` from the model's kernels mode.

* ``binding.node_input`` (the image model's step, :func:`.cswm.step`): the node MLP's first-Linear
  pre-activation with the action's contribution added, from ``pre`` [B, K, H] without it. The generic form runs
  the binding's ``route`` and projects every row; copy, soft and hard project one row per sample.
* ``binding.positive_energy``: hard attention's exact expectation over ``m ~ alpha`` in one edge pass and two node
  passes instead of K GNN passes. The messages do not depend on the action: under "action to slot m" slot m's
  node input carries the action and every other slot's carries zeros. With e0_k / e1_k the squared error of
  slot k predicted without / with the action, ``E_m = (sum_k e0_k - e0_m + e1_m) / K``.
* ``binding.factored_route`` (the factored model): soft attention's one value per sample and its weights, which
  the GNN layer projects once, ``W (alpha_k v) = alpha_k (W v)`` (:func:`.fwm.layer`).

A binding without a form of its own for an operation takes the generic one (``node_input``) or its plain method.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from actionbind.kernels.cswm import action_term, node_out, node_pre
from actionbind.models.dispatch import register
from actionbind.models.bindings import Copy, Hard, Soft


@register("binding.node_input")
def node_input(binding, model, z: torch.Tensor, action: torch.Tensor, pre: torch.Tensor) -> torch.Tensor:
    """Any binding: ``pre`` [B, K, H] plus the projection of each of its routed rows."""
    return pre + action_term(model.gnn, binding.route(model, z, action))       # [B, K, H]


@register("binding.node_input", Copy)
def copy_node_input(binding, model, z, action, pre):
    """Copy: the same projected row for every slot."""
    return pre + action_term(model.gnn, action)[:, None]                       # [B, K, H]


@register("binding.node_input", Soft)
def soft_node_input(binding, model, z, action, pre):
    """Soft: ``W_a (alpha_k v) = alpha_k (W_a v)``, one value projection per sample, not per slot."""
    alpha = model.attention_weights(z, action)                                 # [B, K]
    term = action_term(model.gnn, model.attention.value(action))               # [B, H]
    return pre + alpha[:, :, None].to(term.dtype) * term[:, None]             # [B, K, H]


@register("binding.node_input", Hard)
def hard_node_input(binding, model, z, action, pre):
    """Hard: the projected action on the argmax slot only."""
    alpha = model.attention_weights(z, action)                                 # [B, K]
    onehot = F.one_hot(alpha.argmax(-1), z.shape[1])                           # [B, K]
    return pre + onehot[:, :, None].to(pre.dtype) * action_term(model.gnn, action)[:, None]


@register("binding.positive_energy", Hard)
def hard_positive_energy(binding, model, z: torch.Tensor, action: torch.Tensor, z_next: torch.Tensor,
                         norm: float) -> torch.Tensor:
    """``Hard.positive_energy`` from two node passes: without and with the action on every slot."""
    alpha = model.attention_weights(z, action)                                 # [B, K]
    a = action.detach()
    B, K = alpha.shape
    gnn = model.gnn
    pre = node_pre(gnn, z)                                                     # [B, K, H]
    both = torch.cat([pre, pre + action_term(gnn, a)[:, None]])               # [2B, K, H] without / with action
    dz0, dz1 = node_out(gnn, both).split(B)                                    # [B, K, D] each
    e0 = (z + dz0 - z_next).pow(2).sum(-1)                                     # [B, K] slot k, action elsewhere
    e1 = (z + dz1 - z_next).pow(2).sum(-1)                                     # [B, K] slot k, action on k
    energy = (e0.sum(-1, keepdim=True) - e0 + e1) / K                          # [B, M=K]
    return norm * (alpha * energy).sum(-1)                                     # [B]


@register("binding.factored_route", Soft)
def soft_factored_route(binding, model, z, action):
    """Soft: ``(value [B, V], alpha [B, K])``; the layer forms slot k's row ``alpha_k * value`` implicitly."""
    return model.attention.value(action), model.attention_weights(z, action)  # [B, V], [B, K]
