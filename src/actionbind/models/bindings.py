"""Action bindings: how an action reaches the slots of a world model (Biza et al., 2022, §3-4).

A binding is one class implementing :class:`Binding` (at least :meth:`~Binding.route`), registered by name in
:data:`actionbind.kinds.BINDINGS` with the model kinds it works with (``register_binding(MyBinding())``):

* ``copy``: every slot receives the same action vector (the paper's "C-SWM" baseline, §4; FWM's baseline);
* ``indexed``: slot ``a // 4`` receives ``one_hot(a % 4)`` (the original C-SWM setting; image models only);
* ``soft``: slot k receives ``alpha_k * value(a)`` (Eq. 4);
* ``hard``: the action goes to one slot m. Training takes the exact expectation of the energy over
  ``m ~ alpha`` (Eq. 5); inference uses ``m = argmax alpha``, recomputed at every rollout step (image models only).

Bindings hold no parameters: the model owns the attention module (``model.attention``) that
:meth:`Binding.attention` builds, so checkpoints keep one layout whatever the binding code does.

Each binding answers :meth:`~Binding.route` (per-slot action rows as the original code builds them),
:meth:`~Binding.factored_route` (what each layer of the factored model's GNN stack takes,
:class:`~actionbind.models.fwm.GNNLayer`) and :meth:`~Binding.positive_energy` (the training energy), each in its
plain form. Their fast forms (the action's contribution added to the node MLP's pre-activation, hard attention's
expectation in two node passes, soft attention's value projected once per sample) are registered per binding in
:mod:`actionbind.kernels.bindings`; a binding with only a :meth:`~Binding.route` gets a generic fast form built
from it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch.nn import functional as F

from actionbind.models.attention import ActionAttention


class Binding(ABC):
    """The interface every binding implements: :meth:`route`, and where the generic forms of the other methods
    do not fit (attention, another training energy), those."""

    name: str = ""
    """The value of ``model.binding`` that selects the binding (:func:`actionbind.kinds.register_binding`)."""
    kinds: tuple[str, ...] = ("cswm", "fwm")
    """The model kinds it works with (``cswm`` image models, ``fwm`` factored models)."""

    def gnn_action_dim(self, cfg) -> int:
        """Size of the action row of each slot's node input."""
        return cfg.action_dim

    def attention(self, cfg) -> ActionAttention | None:
        """The attention module the model owns for this binding (None when it needs none)."""
        return None

    @abstractmethod
    def route(self, model, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Per-slot action rows [B, K, A'] for slots z [B, K, D] and actions [B, A] (inference semantics)."""

    def factored_route(self, model, z: torch.Tensor, action: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What each GNN layer of the factored model takes as the action for state z [B, K, Dz]: the per-slot
        rows ``(rows [B, K, An], None)``, or ``(row [B, An], weights [B, K])`` where slot k's row is
        ``weights_k * row`` (a fast form may answer the latter; the layer forms the rows implicitly)."""
        return self.route(model, z, action), None

    def positive_energy(self, model, z: torch.Tensor, action: torch.Tensor, z_next: torch.Tensor,
                        norm: float) -> torch.Tensor:
        """H_pos [B] = norm * mean_k ||z_k + dz_k - z'_k||^2 (image models)."""
        pred = model.step(z, action)                                             # [B, K, D]
        return norm * (pred - z_next).pow(2).sum(-1).mean(-1)                    # [B]


class BoundModel:
    """What a world model answers through its binding, the same for every model kind: the attention over its
    slots and the per-slot action rows. The model sets ``cfg``, ``binding`` (a :class:`Binding`) and
    ``attention`` (what :meth:`Binding.attention` built, or None)."""

    def attention_weights(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """alpha [B, K] (fp32, rows sum to one) of actions [B, A] over slots z [B, K, D]; attention bindings only."""
        if self.attention is None:
            raise ValueError(f"binding {self.cfg.binding!r} has no attention")
        return self.attention.weights(z, action)

    def route(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Per-slot action rows [B, K, A'] for slots z [B, K, D] and actions [B, A], as the original code builds
        them (inference semantics: hard attention's argmax slot)."""
        return self.binding.route(self, z, action)


class Copy(Binding):
    """Every slot receives the same action vector (C-SWM's and FWM's baseline)."""

    name = "copy"

    def route(self, model, z, action):
        B, K = z.shape[:2]
        return action[:, None].expand(B, K, action.shape[-1])                  # [B, K, A]


class Indexed(Binding):
    """Slot a // 4 receives one_hot(a % 4): the action vector is K rows of 4 (the original C-SWM setting)."""

    name = "indexed"
    kinds = ("cswm",)

    def gnn_action_dim(self, cfg) -> int:
        return 4

    def route(self, model, z, action):
        return action.view(*z.shape[:2], 4)                                      # [B, K, 4]


class Soft(Binding):
    """Slot k receives alpha_k * value(a) (soft action attention, Eq. 4)."""

    name = "soft"

    def gnn_action_dim(self, cfg) -> int:
        return cfg.value_dim

    def attention(self, cfg) -> ActionAttention:
        return ActionAttention(cfg.embed_dim, cfg.action_dim, cfg.hidden, value_dim=cfg.value_dim)

    def route(self, model, z, action):
        alpha = model.attention_weights(z, action)                               # [B, K]
        value = model.attention.value(action)                                    # [B, V]
        return alpha[:, :, None].to(value.dtype) * value[:, None]               # [B, K, V]


class Hard(Binding):
    """The action goes to one slot: argmax alpha at inference, the exact expectation over alpha in training."""

    name = "hard"
    kinds = ("cswm",)                # the factored model's config has no keep_unused_value; its energy is its own

    def attention(self, cfg) -> ActionAttention:
        return ActionAttention(cfg.embed_dim, cfg.action_dim, cfg.hidden,
                               value_dim=cfg.value_dim if cfg.keep_unused_value else None)

    def route(self, model, z, action):
        alpha = model.attention_weights(z, action)                               # [B, K]
        onehot = F.one_hot(alpha.argmax(-1), z.shape[1]).to(action.dtype)        # [B, K]; first index on ties
        return onehot[:, :, None] * action[:, None]                              # [B, K, A]

    def positive_energy(self, model, z, action, z_next, norm):
        """The exact expectation over ``m ~ alpha`` of the energy with the action on slot m only: one full GNN
        pass per choice of m, ``E[H_pos] = norm * sum_m alpha_m mean_k ||z_k + dz_k^(m) - z'_k||^2``."""
        alpha = model.attention_weights(z, action)                               # [B, K]
        a = action.detach()
        B, K = alpha.shape
        energies = []
        for m in range(K):
            rows = torch.zeros(B, K, a.shape[-1], dtype=a.dtype, device=a.device)
            rows[:, m] = a                                                       # [B, K, A] action to slot m only
            pred = z + model.gnn(z, rows)                                        # [B, K, D]
            energies.append((pred - z_next).pow(2).sum(-1).mean(-1))             # [B]
        energy = torch.stack(energies, 1)                                        # [B, M=K]
        return norm * (alpha * energy).sum(-1)                                   # [B]
