"""How ``actionbind bench`` builds, feeds and trains the models of each model kind (the ``bench`` entry point of
its :class:`~actionbind.kinds.ModelSpec`): the image models, one per encoder, and the factored model, one per GNN
depth, each with the batches training feeds it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from actionbind.config import FWMConfig, ModelConfig

BenchConfig = Any
"""What the functions here receive as ``cfg``: an :class:`actionbind.bench.BenchConfig` (named, not imported, as
``bench`` imports this module)."""


def cswm_batch(cfg: ModelConfig, B: int):
    """uint8 frames, as the training loop feeds the C-SWM encoders; one-hot actions of 6 (Atari) or the
    grid worlds' three one-hot groups (5 + 5 + 4)."""
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (B, cfg.in_channels, 50, 50), generator=g, dtype=torch.uint8)
    nxt = torch.randint(0, 256, (B, cfg.in_channels, 50, 50), generator=g, dtype=torch.uint8)
    a = torch.zeros(B, cfg.action_dim)
    r = torch.arange(B)
    if cfg.action_dim == 6:
        a[r, torch.randint(0, 6, (B,), generator=g)] = 1
    else:
        a[r, torch.randint(0, 5, (B,), generator=g)] = 1
        a[r, 5 + torch.randint(0, 5, (B,), generator=g)] = 1
        a[r, 10 + torch.randint(0, 4, (B,), generator=g)] = 1
    return obs, a, nxt, torch.randperm(B, generator=g)


def fwm_batch(cfg: FWMConfig, B: int):
    """Random factored states in the layout training feeds the model: channels-last views [B, K, C, n, n] of
    [B, K, n, n, C], as :func:`actionbind.data.pickplace.datasets.factored_batch` builds them (an NCHW input
    would add a transposing copy, about 10 ms a pass at batch 256, that training never makes)."""
    g = torch.Generator().manual_seed(0)
    shape = (B, cfg.num_slots, cfg.crop_size, cfg.crop_size, cfg.in_channels)
    obs, nxt = (torch.rand(shape, generator=g).permute(0, 1, 4, 2, 3) for _ in range(2))
    return obs, torch.rand(B, cfg.action_dim, generator=g) * 2 - 1, nxt, torch.randperm(B, generator=g)


@dataclass(frozen=True)
class KindBench:
    """How ``actionbind bench`` builds, feeds and trains the models of one model kind (its spec's ``bench``)."""

    cases: Callable[[BenchConfig, str], list[tuple[int, int | None]]]
    """(bench config, encoder) -> (slots, GNN layers or None) of every model timed; rows carry ``layers`` when
    it is not None."""
    model: Callable[[str, str, int, int | None], ModelConfig | FWMConfig]
    """(encoder, binding, slots, layers) -> the model config."""
    batch: Callable[[ModelConfig | FWMConfig, int], tuple[torch.Tensor, ...]]
    """(model config, B) -> (obs, action, next_obs, negatives' permutation) as training feeds the model."""
    batch_size: Callable[[BenchConfig, str], int]
    """(bench config, encoder) -> the batch size of its steps."""
    hinge: str
    """The hinge mode of the training step (``TrainConfig.hinge_mode``)."""


def _cswm_cases(cfg: BenchConfig, encoder: str) -> list[tuple[int, int | None]]:
    return [(k, None) for k in (cfg.atari_slots if encoder == "medium" else (5,))]   # K per Atari game


def _cswm_model(encoder: str, binding: str, slots: int, layers: int | None) -> ModelConfig:
    if encoder == "medium":
        return ModelConfig(binding=binding, encoder="medium", in_channels=6, num_slots=slots, embed_dim=4,
                           action_dim=6)
    return ModelConfig(binding=binding, encoder=encoder)


def _cswm_batch_size(cfg: BenchConfig, encoder: str) -> int:
    return cfg.large_batch if encoder == "large" else cfg.batch


def _fwm_cases(cfg: BenchConfig, encoder: str) -> list[tuple[int, int | None]]:
    return [(5, n) for n in cfg.fwm_layers]                 # K = 6 objects whatever ``slots`` says


def _fwm_model(encoder: str, binding: str, slots: int, layers: int | None) -> FWMConfig:
    return FWMConfig(binding=binding, layers=layers or 1)


CSWM_BENCH = KindBench(cases=_cswm_cases, model=_cswm_model, batch=cswm_batch, batch_size=_cswm_batch_size,
                       hinge="per_slot")
"""The image models: one per encoder, the medium (Atari) one per slot count of ``atari_slots``."""

FWM_BENCH = KindBench(cases=_fwm_cases, model=_fwm_model, batch=fwm_batch,
                      batch_size=lambda cfg, encoder: cfg.large_batch, hinge="slot_mean")
"""The factored model: one per GNN depth of ``fwm_layers``, at the large batch."""
