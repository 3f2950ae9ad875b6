"""The Python API over a trained run: load it, encode observations, predict, read the attention.

    run = actionbind.load_run("runs/shapes-hard__seed0__20261216-171500")
    z = run.encode(obs)                       # an env observation (HWC uint8), a batch of them, or CHW tensors
    z1 = run.step(z, run.action(a, info["positions"]))
    alpha = run.attention_weights(z, run.action(a, info["positions"]))

Everything runs without gradients, with the model in eval mode (BatchNorm's running statistics), on the device
the run was loaded to. Slots come back as float32 tensors [B, K, D] ([K, D] for a single observation).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from actionbind.config import TrainConfig
from actionbind.errors import ActionbindError
from actionbind.kinds import spec_for


@dataclass
class Run:
    """A trained run folder, loaded: ``model`` (eval mode, parameters frozen), its ``config`` and ``preset``."""

    path: Path
    model: torch.nn.Module
    config: TrainConfig
    preset: str

    def __fspath__(self) -> str:
        """The run's path, so that a loaded run goes wherever a run folder does (``evaluate(run, data)``)."""
        return os.fspath(self.path)

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def _obs_tensor(self, obs: Any) -> tuple[torch.Tensor, bool]:
        """Model input [B, ...] from env observations, and whether a single one was given (the model kind's
        ``api_input``: :func:`image_input`, :func:`factored_input`)."""
        m = self.config.model
        return spec_for(m.kind).load("api_input")(obs, m, self.device)

    @torch.no_grad()
    def encode(self, obs: Any) -> torch.Tensor:
        """Slots of observations: one [H, W, C] uint8 frame as the envs return it (or CHW, uint8 or float in
        [0, 1]) -> [K, D]; a batch [B, ...] -> [B, K, D]."""
        x, single = self._obs_tensor(obs)
        z = self.model.encode(x).float()                              # [B, K, D]
        return z[0] if single else z

    def action(self, action: Any, positions: Any = None) -> torch.Tensor:
        """The model's action vector of raw env actions (an int or [B] ints): the 14-dim position vector
        (needs the env's ``info["positions"]`` before the move) or a one-hot, as the run was trained."""
        from actionbind.envs.gridworld import position_action

        a = np.asarray(action, dtype=np.int64)
        if self.config.action_encoding == "position":
            if positions is None:
                raise ActionbindError("this run uses position-based actions: pass the env's info['positions']")
            vec = position_action(a, np.asarray(positions))
        else:
            vec = np.eye(self.config.model.action_dim, dtype=np.float32)[a]
        return torch.from_numpy(vec).to(self.device)

    @staticmethod
    def _batch(z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, bool]:
        single = z.dim() == 2
        return (z[None], a.reshape(1, -1), True) if single else (z, a, False)

    @torch.no_grad()
    def step(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One predicted step: slots [B, K, D] (or [K, D]) and model actions [B, A] (or [A]) -> next slots.
        Hard attention acts on the argmax slot."""
        zb, ab, single = self._batch(z.to(self.device), action.to(self.device))
        out = self.model.step(zb, ab).float()
        return out[0] if single else out

    @torch.no_grad()
    def rollout(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Slots after applying model actions [B, T, A] (or [T, A]) one step at a time; hard attention
        re-selects its slot at every step."""
        single = z.dim() == 2
        zb = (z[None] if single else z).to(self.device)
        ab = (actions[None] if single else actions).to(self.device)
        out = self.model.rollout(zb, ab).float()
        return out[0] if single else out

    @torch.no_grad()
    def attention_weights(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Attention over the slots [B, K] (or [K]) of soft and hard attention models."""
        if getattr(self.model, "attention", None) is None:
            raise ActionbindError(f"binding {self.config.model.binding!r} has no attention")
        zb, ab, single = self._batch(z.to(self.device), action.to(self.device))
        out = self.model.attention_weights(zb, ab)
        return out[0] if single else out


def image_input(obs: Any, m: Any, device: torch.device) -> tuple[torch.Tensor, bool]:
    """Image model input [B, C, H, W] (uint8 or float, on ``device``) from one observation or a batch, HWC as the
    envs return them or CHW, checked against the model config ``m``; and whether a single one was given."""
    x = torch.as_tensor(obs) if torch.is_tensor(obs) else torch.from_numpy(np.ascontiguousarray(obs))
    C, S = m.in_channels, m.image_size
    if x.dim() not in (3, 4):
        raise ActionbindError(f"observations must be [H, W, C] / [C, H, W] or a batch of them, got {tuple(x.shape)}")
    single = x.dim() == 3
    x = x[None] if single else x
    if x.shape[1:] == (S, S, C) and x.shape[1:] != (C, S, S):
        x = x.permute(0, 3, 1, 2)                                    # HWC (as the envs return) -> CHW
    if x.shape[1:] != (C, S, S):
        raise ActionbindError(f"observations of shape {tuple(x.shape[1:])} do not fit the model "
                              f"({C} channels, {S} x {S} px; HWC or CHW)")
    if x.dtype != torch.uint8 and not x.is_floating_point():
        raise ActionbindError(f"observations must be uint8 in [0, 255] or float in [0, 1], got {x.dtype}")
    return x.contiguous().to(device), single


def factored_input(obs: Any, m: Any, device: torch.device) -> tuple[torch.Tensor, bool]:
    """Factored model input [B, K, C, n, n] from one factored state [K, C, n, n] or a batch of them; and whether
    a single one was given."""
    x = torch.as_tensor(np.asarray(obs) if not torch.is_tensor(obs) else obs)
    single = x.dim() == 4                                            # [K, C, n, n]
    return (x[None] if single else x).to(device), single


def load_run(path: str | os.PathLike, weights: str = "model.safetensors", device: str = "cpu") -> Run:
    """A run folder with its selected weights (``weights``: ``model.safetensors``, or ``last.safetensors``
    for the last epoch), in eval mode and without gradients."""
    from actionbind.runs.load import load_config, load_model

    model, cfg = load_model(path, weights, device=device)
    for p in model.parameters():
        p.requires_grad_(False)
    return Run(Path(path), model.eval(), cfg, load_config(path)[1])
