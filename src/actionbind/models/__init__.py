"""World models: encoders, transition GNNs, action bindings, attention and the contrastive loss, each as its
plain computation (the fast implementations are in :mod:`actionbind.kernels`).

:func:`build_model` makes a fresh model from its config through the spec of its model kind (the config's
``kind``, :func:`actionbind.kinds.spec_for`); the bindings are registered in :data:`actionbind.kinds.BINDINGS`.
"""

from __future__ import annotations

from typing import Any

from torch import nn

from actionbind.kinds import spec_for


def build_model(cfg: Any) -> nn.Module:
    """A fresh world model for a model config (``ModelConfig`` or ``FWMConfig``) or a ``TrainConfig``."""
    model_cfg = getattr(cfg, "model", cfg)
    return spec_for(getattr(model_cfg, "kind", None)).load("model")(model_cfg)
