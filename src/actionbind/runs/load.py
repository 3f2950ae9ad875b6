"""Reading a run back: its config and its model with its weights, from a run folder or from a self-contained
weights file of the model zoo (a safetensors file whose metadata hold the resolved config)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from actionbind.atomic import atomic_write
from actionbind.config import TrainConfig, train_config_from_dict
from actionbind.errors import ActionbindError

ENTRY_FORMAT, ENTRY_FORMAT_VERSION = "actionbind-zoo", 1
"""A self-contained weights file (the model zoo's entries, :mod:`actionbind.zoo`): a safetensors file whose
metadata hold the resolved config; loaded wherever a run folder is, for use and evaluation."""


def is_entry(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a self-contained weights file rather than a run folder."""
    return Path(path).suffix == ".safetensors" and Path(path).is_file()


def entry_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The metadata of a self-contained weights file, checked for its format."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), "pt") as f:
            meta = f.metadata() or {}
    except Exception as e:  # noqa: BLE001 -- safetensors raises several kinds for a bad file
        raise ActionbindError(f"{path}: not a readable safetensors file ({e})") from None
    if meta.get("format") != ENTRY_FORMAT:
        raise ActionbindError(f"{path}: not an actionbind model file (metadata format {ENTRY_FORMAT!r} expected)")
    if not str(meta.get("format_version", "")).isdigit() or int(meta["format_version"]) > ENTRY_FORMAT_VERSION:
        raise ActionbindError(f"{path}: model file format_version {meta.get('format_version')!r}; this actionbind "
                              f"reads up to {ENTRY_FORMAT_VERSION}")
    return meta


def load_config(run_dir: str | os.PathLike) -> tuple[TrainConfig, str]:
    """The resolved config and preset of a run folder (its ``config.json``) or of a self-contained weights file."""
    if is_entry(run_dir):
        meta = entry_metadata(run_dir)
        try:
            return train_config_from_dict(json.loads(meta["config"])), meta.get("preset", "")
        except (KeyError, json.JSONDecodeError) as e:
            raise ActionbindError(f"{run_dir}: the config in its metadata is unreadable ({e})") from None
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise ActionbindError(f"{run_dir} is not a run folder (no config.json)")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ActionbindError(f"{path} is not valid JSON ({e})") from None
    preset = d.pop("preset", "")
    return train_config_from_dict(d), preset


def save_weights(state: dict[str, torch.Tensor], path: str | os.PathLike) -> None:
    """Write a state dict as a safetensors file, atomically (the tensors are copied to the CPU first)."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    atomic_write(path, lambda tmp: save_file(tensors, tmp))


def read_weights(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file; a missing, truncated or foreign file is a one-line error naming it
    (safetensors raises its own error types, some without a message or a file name)."""
    if Path(path).is_dir():
        raise ActionbindError(f"{path} is a folder, not a weights file")
    try:
        return load_file(str(path))
    except Exception as e:  # noqa: BLE001 -- SafetensorError, OSError, FileNotFoundError without a filename
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise ActionbindError(f"{path}: not a readable safetensors file ({first})") from None


def load_model(run_dir: str | os.PathLike, weights: str = "model.safetensors", device: str = "cpu"):
    """The world model of a run folder with its selected weights (or of a self-contained weights file, whose
    float16 parameters load into float32), in eval mode."""
    cfg, _ = load_config(run_dir)
    path = Path(run_dir) if is_entry(run_dir) else Path(run_dir) / weights
    if not path.exists():
        why = "the run has not finished an epoch yet" if weights == "model.safetensors" else f"--weights {weights}"
        raise ActionbindError(f"{path} not found: {why}")
    from actionbind.models import build_model

    model = build_model(cfg)
    state = read_weights(path)
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as e:  # shape mismatch
        first = str(e).splitlines()[1].strip() if len(str(e).splitlines()) > 1 else str(e)
        raise ActionbindError(f"{path} does not fit the model in config.json ({first})") from None
    if missing or unexpected:
        raise ActionbindError(f"{path} does not fit the model in config.json "
                              f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    return model.to(device).eval(), cfg
