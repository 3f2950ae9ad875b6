"""Checks of config values where the configs are built (``__post_init__``): each failure is a one-line
:class:`~actionbind.errors.ActionbindError` that names the command-line flag and the value it got."""

from __future__ import annotations

import math
from typing import Any

from actionbind.errors import ActionbindError


def _flag(prefix: str, name: str) -> str:
    return f"--{prefix}{name.replace('_', '-')}"


def positive(cfg: Any, *names: str, prefix: str = "") -> None:
    """Each named field is a finite number > 0 (an error naming the flag otherwise)."""
    for n in names:
        v = getattr(cfg, n)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ActionbindError(f"{_flag(prefix, n)} must be a positive number, got {v!r}")


def non_negative(cfg: Any, *names: str, prefix: str = "") -> None:
    """Each named field is a finite number >= 0."""
    for n in names:
        v = getattr(cfg, n)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ActionbindError(f"{_flag(prefix, n)} must be a number >= 0, got {v!r}")


def choice(cfg: Any, name: str, choices: tuple, prefix: str = "") -> None:
    """The named field is one of ``choices``."""
    v = getattr(cfg, name)
    if v not in choices:
        raise ActionbindError(f"{_flag(prefix, name)} must be one of {', '.join(map(str, choices))}, got {v!r}")


def device_name(cfg: Any, name: str = "device") -> None:
    v = getattr(cfg, name)
    if not (v in ("auto", "cpu", "cuda") or (v.startswith("cuda:") and v[5:].isdigit())):
        raise ActionbindError(f"--{name} must be auto, cpu, cuda or cuda:N, got {v!r}")


def file_name(cfg: Any, name: str, what: str = "file", required: bool = True) -> None:
    """The named field is a usable path string (not empty when required, no NUL byte)."""
    v = getattr(cfg, name)
    if (required and not v) or "\0" in v:
        raise ActionbindError(f"{_flag('', name)} must name a {what}, got {v!r}")
