"""Factored world model (FWM; Biza et al., 2022b, §III and App. C) with an action binding such as soft action
attention (Biza et al., 2022, §3), for the pick-and-place benchmark (``docs/protocol.md``, pick and place).

The state is already factored: one 14 x 18 x 18 crop per object (slot k = cube k). Per object:

* encoder E: three 5x5 stride-2 convs (18 -> 8 -> 3 -> 1 px), global average pool, three FC layers -> z_k (Dz);
* transition: a residual stack of L GNN layers with separate weights (FWM Eq. 2, read as ``z' = y_L``)::

      y_0 = z,   y_l = y_{l-1} + GNN_l(y_{l-1}, a),   z' = y_L
      GNN_l:  agg_i = sum_{j != i} h_e([y_i, y_j] (+ a))      # receiver first, as actionbind.models.gnn
              out_i = h_n([y_i, a_i, agg_i])

  with one-hidden-layer MLPs (Linear -> LayerNorm -> ReLU -> Linear).
* action routing ``a_i`` by the bindings of the image models (:mod:`actionbind.models.bindings`, through
  :meth:`~actionbind.models.bindings.Binding.factored_route`): ``copy`` gives every slot the normalised (x, y);
  ``soft`` gives slot k ``alpha_k * value(a)``. The routing (alpha) is computed once per transition from the input
  state z and reused in every layer (``attention_per_layer`` recomputes it from y_{l-1}); a rollout recomputes it
  at every step.

This file holds the plain computation; the fast forms (channels-last convs, the edge MLP's Linears off the K(K-1)
edges, soft attention's value projected once per sample) are in :mod:`actionbind.kernels.fwm`.

The loss is C-SWM's slot-mean hinge (FWM Eq. 5): :func:`actionbind.models.loss.contrastive_loss` with
``mode="slot_mean"`` works on this model as it is, through :meth:`FactoredWorldModel.encode` and
:meth:`FactoredWorldModel.positive_energy`.
"""

from __future__ import annotations

import torch
from torch import nn

from actionbind.models import dispatch
from actionbind.config import FWMConfig
from actionbind.kinds import get_binding
from actionbind.models.bindings import BoundModel
from actionbind.models.layers import Stack, init_conv_xavier, mlp1


class ObjectEncoder(nn.Module):
    """Per-object CNN + FC head: crops [B, K, C, 18, 18] -> latents [B, K, Dz].

    Args:
        in_channels: channels of one object's crop (14: RGB + 4 coordinate channels, two views).
        embed_dim: Dz, the size of an object latent.
        hidden: width of the FC head.
    """

    def __init__(self, in_channels: int, embed_dim: int, hidden: int = 512):
        super().__init__()
        self.cnn = Stack(
            nn.Conv2d(in_channels, 32, 5, stride=2, padding=1), nn.BatchNorm2d(32), nn.ReLU(),   # 18 -> 8
            nn.Conv2d(32, 64, 5, stride=2, padding=1), nn.BatchNorm2d(64), nn.ReLU(),            # 8 -> 3
            nn.Conv2d(64, 64, 5, stride=2, padding=1))                                           # 3 -> 1
        self.head = nn.Sequential(nn.Linear(64, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.LayerNorm(hidden),
                                  nn.ReLU(), nn.Linear(hidden, embed_dim))
        self.kernels = "eager"
        """The kernels mode (:func:`actionbind.kernels.set_kernels`): ``reference`` runs :meth:`plain_cnn`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Crops [B, K, C, 18, 18] -> latents [B, K, Dz]: CNN, global average pool, FC head."""
        B, K = x.shape[:2]
        h = dispatch.implementation(self, "fwm.cnn", self.plain_cnn)(x.flatten(0, 1))   # [B*K, 64, 1, 1]
        h = h.mean((-2, -1))                                    # [B*K, 64] global average pool
        return self.head(h).view(B, K, -1)                      # [B, K, Dz]

    def plain_cnn(self, x: torch.Tensor) -> torch.Tensor:
        """The Conv2d stack: [B*K, C, 18, 18] -> [B*K, 64, 1, 1]."""
        return self.cnn(x)


class GNNLayer(nn.Module):
    """One message-passing round on the complete graph without self-edges; returns the update [B, K, Dz].

    Args:
        embed_dim: Dz.
        node_action_dim: size of the action row each node MLP receives (the binding's, e.g. Da or soft's value).
        edge_action_dim: size of the raw action the edge MLP also receives (0: none).
        num_slots: K.
        hidden: hidden width of the edge and node MLPs.
        edge_dim: output size of the edge MLP.
    """

    def __init__(self, embed_dim: int, node_action_dim: int, edge_action_dim: int, num_slots: int,
                 hidden: int = 512, edge_dim: int = 512):
        super().__init__()
        self.K = num_slots
        self.edge = mlp1(2 * embed_dim + edge_action_dim, hidden, edge_dim) if num_slots > 1 else None
        self.node = mlp1(embed_dim + node_action_dim + (edge_dim if num_slots > 1 else 0), hidden, embed_dim)
        pairs = [(i, j) for i in range(num_slots) for j in range(num_slots) if i != j]   # receiver-major
        self.register_buffer("recv", torch.tensor([p[0] for p in pairs], dtype=torch.long), persistent=False)
        self.register_buffer("send", torch.tensor([p[1] for p in pairs], dtype=torch.long), persistent=False)
        self.kernels = "eager"
        """The kernels mode (:func:`actionbind.kernels.set_kernels`): ``reference`` runs :meth:`plain_forward`."""

    def forward(self, y: torch.Tensor, node_action: torch.Tensor, edge_action: torch.Tensor | None = None,
                alpha: torch.Tensor | None = None) -> torch.Tensor:
        """y [B, K, Dz], node_action [B, K, An], edge_action [B, Ae] or None -> GNN_l(y, a) [B, K, Dz].

        With per-slot weights ``alpha`` [B, K] (from the binding's ``factored_route``, e.g. soft attention's),
        ``node_action`` is one row per sample [B, An] and slot k's action row is ``alpha_k * row``.
        """
        return dispatch.implementation(self, "fwm.layer", self.plain_forward)(y, node_action, edge_action, alpha)

    def plain_forward(self, y: torch.Tensor, node_action: torch.Tensor, edge_action: torch.Tensor | None = None,
                      alpha: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`forward` as written: ``h_n([y_i, a_i, agg_i])`` with every action row formed."""
        if alpha is not None:
            node_action = alpha[:, :, None].to(node_action.dtype) * node_action[:, None]  # [B, K, An]
        parts = [y, node_action]
        if self.edge is not None:
            parts.append(self.aggregate(y, edge_action))                      # [B, K, E]
        return self.node(torch.cat(parts, -1))                                # [B, K, Dz]

    def aggregate(self, y: torch.Tensor, edge_action: torch.Tensor | None = None) -> torch.Tensor:
        """agg [B, K, E]: the edge MLP on every concatenated pair ``[y_i, y_j (, a)]``, summed over senders."""
        K = y.shape[1]
        e_in = torch.cat([y[:, self.recv], y[:, self.send]], -1)              # [B, K(K-1), 2Dz]
        if edge_action is not None:
            e_in = torch.cat([e_in, edge_action[:, None].expand(-1, e_in.shape[1], -1)], -1)
        msg = self.edge(e_in)                                                 # [B, K(K-1), E]
        return msg.unflatten(1, (K, K - 1)).sum(2)                            # [B, K, E] sum over senders


class FactoredWorldModel(BoundModel, nn.Module):
    """Encoder + residual GNN stack (+ the binding's attention); the interface of :class:`WorldModel` for training.

    Args:
        cfg: the factored model's settings (L, Dz, K, widths, binding).
    """

    def __init__(self, cfg: FWMConfig):
        super().__init__()
        self.cfg = cfg
        Dz, Da, K = cfg.embed_dim, cfg.action_dim, cfg.num_slots
        self.binding = get_binding(cfg.binding, cfg.kind)
        self.encoder = ObjectEncoder(cfg.in_channels, Dz, cfg.hidden)
        self.attention = self.binding.attention(cfg)
        node_action = self.binding.gnn_action_dim(cfg)
        self.layers = nn.ModuleList(
            GNNLayer(Dz, node_action, Da if cfg.edge_actions else 0, K, cfg.hidden, cfg.edge_dim)
            for _ in range(cfg.layers))
        if cfg.xavier_init:
            init_conv_xavier(self)
        self.kernels = "eager"
        """The kernels mode (:func:`actionbind.kernels.set_kernels`): ``reference`` routes the action plainly."""

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Factored states float [B, K, 14, 18, 18] -> latents [B, K, Dz] fp32 (also under autocast)."""
        return self.encoder(obs).float()

    def node_action(self, z: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What :class:`GNNLayer` takes as the action, as the binding routes it: per-slot rows ``(rows [B, K, An],
        None)``, or ``(row [B, An], weights [B, K])`` whose rows the layer forms implicitly (the fast form of soft
        attention: value and alpha)."""
        route = dispatch.implementation(self, "binding.factored_route", self.binding.factored_route)
        return route(self, z, action)

    def step(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One predicted transition: z [B, K, Dz], action [B, Da] -> z' = y_L [B, K, Dz]."""
        edge_action = action if self.cfg.edge_actions else None
        a, alpha = self.node_action(z, action)                                # once from z
        y = z
        for i, layer in enumerate(self.layers):
            if i and self.cfg.attention_per_layer:
                a, alpha = self.node_action(y, action)                        # routed from y_{l-1}
            y = y + layer(y, a, edge_action, alpha).float()                   # [B, K, Dz] fp32 residual
        return y

    def rollout(self, z: torch.Tensor, actions: torch.Tensor, every: bool = False) -> torch.Tensor:
        """Apply actions [B, T, Da] step by step (alpha recomputed from each predicted state).

        Returns the final latents [B, K, Dz], or with ``every`` all of them [B, T + 1, K, Dz] (index 0 = z).
        """
        out = [z]
        for t in range(actions.shape[1]):
            z = self.step(z, actions[:, t])
            out.append(z)
        return torch.stack(out, 1) if every else z

    def positive_energy(self, z: torch.Tensor, action: torch.Tensor, z_next: torch.Tensor, norm: float
                        ) -> torch.Tensor:
        """H_pos [B] = norm * mean_k ||z'_k - z_next_k||^2."""
        pred = self.step(z, action)                                           # [B, K, Dz]
        return norm * (pred.float() - z_next.float()).pow(2).sum(-1).mean(-1)
