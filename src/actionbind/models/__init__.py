"""World models: encoders, transition GNNs, action bindings, attention, the contrastive loss, and the CPU
kernels of their fast paths.

:func:`build_model` makes a fresh model from its config through :data:`MODELS`, the registry of model kinds
(the config's ``kind``); the bindings have their own registry, :data:`actionbind.models.bindings.BINDINGS`.
"""

from __future__ import annotations

from typing import Any

from torch import nn

from actionbind.errors import ActionbindError


def _world_model(cfg):
    from actionbind.models.world_model import WorldModel

    return WorldModel(cfg)


def _factored(cfg):
    from actionbind.models.fwm import FactoredWorldModel

    return FactoredWorldModel(cfg)


MODELS = {"cswm": _world_model, "fwm": _factored}
"""Model kinds: ``cswm`` (image world model of the grid worlds and Atari, :class:`~.world_model.WorldModel`)
and ``fwm`` (factored pick-and-place model, :class:`~.fwm.FactoredWorldModel`)."""


def build_model(cfg: Any) -> nn.Module:
    """A fresh world model for a model config (``ModelConfig`` or ``FWMConfig``) or a ``TrainConfig``."""
    model_cfg = getattr(cfg, "model", cfg)
    kind = getattr(model_cfg, "kind", None)
    if kind not in MODELS:
        raise ActionbindError(f"unknown model kind {kind!r}; known: {', '.join(MODELS)}")
    return MODELS[kind](model_cfg)
