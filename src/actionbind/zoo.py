"""The model zoo: the trained weights behind the results records, kept in the repository and loaded by row name.

::

    zoo/
        <row>/seed<k>.safetensors     one trained model per (row, seed)

An entry is one safetensors file that holds everything needed to use it: the model's parameters in float16
(float32 where a value does not fit float16) and its buffers (BatchNorm statistics) in float32, and in the
file's metadata the resolved training config, the row, preset and seed, and the SHA-256 of the float32 weights
it was made from. Its record (``results/<row>/seed<k>.json``) names the file and its SHA-256 under
``weights``, with the evaluation of the shipped (rounded) weights beside the record's own, so that
``actionbind eval --pretrained ROW`` has an exact number to reproduce.

The zoo folder is ``$ACTIONBIND_ZOO`` when set, else ``zoo/`` of the source checkout this package runs from.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from actionbind.atomic import atomic_write
from actionbind.checkpoint import file_sha256
from actionbind.config import to_dict
from actionbind.errors import ActionbindError, suggest
from actionbind.runs.load import ENTRY_FORMAT, ENTRY_FORMAT_VERSION, load_config, read_weights

FP16_MAX = 65504.0


def zoo_dir() -> Path:
    """``$ACTIONBIND_ZOO``, else the ``zoo/`` folder beside ``src/`` of this checkout."""
    env = os.environ.get("ACTIONBIND_ZOO")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "zoo"


def entry_path(zoo: str | os.PathLike, row: str, seed: int) -> Path:
    return Path(zoo) / row / f"seed{seed}.safetensors"


sha256 = file_sha256


def shipped_state(state: dict[str, torch.Tensor], buffers: set[str]) -> dict[str, torch.Tensor]:
    """The tensors as stored: floating parameters in float16 where every value fits (finite, |x| <= 65504),
    else float32; buffers and integer tensors unchanged."""
    out = {}
    for k, v in state.items():
        fits = v.is_floating_point() and k not in buffers and bool(torch.isfinite(v).all()) \
            and (v.numel() == 0 or float(v.abs().max()) <= FP16_MAX)
        out[k] = v.to(torch.float16).contiguous() if fits else v.contiguous()
    return out


def export(run_dir: str | os.PathLike, path: str | os.PathLike, *, row: str, seed: int, preset: str,
           weights: str = "model.safetensors") -> dict[str, Any]:
    """Write the zoo entry of a run folder's selected weights to ``path`` (atomically) and return what its
    record holds under ``weights``: ``file`` (as given), ``sha256``, ``bytes``, ``dtype`` and ``source_sha256``."""
    from actionbind.models import build_model

    cfg, _ = load_config(run_dir)
    src = Path(run_dir) / weights
    if not src.exists():
        raise ActionbindError(f"{src} not found: nothing to put in the zoo")
    buffers = {name for name, _ in build_model(cfg).named_buffers()}
    state = shipped_state(read_weights(src), buffers)
    meta = {"format": ENTRY_FORMAT, "format_version": str(ENTRY_FORMAT_VERSION), "row": row, "preset": preset,
            "seed": str(seed), "config": json.dumps(to_dict(cfg)), "source_sha256": sha256(src)}
    path = Path(path)
    atomic_write(path, lambda tmp: save_file(state, tmp, metadata=meta))
    return {"file": str(path), "sha256": sha256(path), "bytes": path.stat().st_size,
            "dtype": "float16 parameters, float32 buffers", "source_sha256": meta["source_sha256"]}


def ship(run_dir: str | os.PathLike, zoo: str | os.PathLike, *, row: str, seed: int, preset: str) -> dict[str, Any]:
    """Export a finished run's selected weights to ``<zoo>/<row>/seed<k>.safetensors`` and evaluate the shipped
    file on the run's eval data: what a record holds under ``weights`` (the shipped evaluation as ``eval``,
    without the embedding sample that the record's own evaluation carries)."""
    from actionbind.evaluate import evaluate_run

    info = export(run_dir, entry_path(zoo, row, seed), row=row, seed=seed, preset=preset)
    shipped = evaluate_run(info["file"], save=False)
    if shipped is not None:
        info["eval"] = {k: v for k, v in shipped.items() if k != "sample"}
    return info


def rows(zoo: str | os.PathLike | None = None) -> dict[str, list[int]]:
    """The zoo's rows and the seeds each ships."""
    root = Path(zoo) if zoo is not None else zoo_dir()
    out: dict[str, list[int]] = {}
    for p in sorted(root.glob("*/seed*.safetensors")):
        stem = p.stem.removeprefix("seed")
        if stem.isdigit():
            out.setdefault(p.parent.name, []).append(int(stem))
    return {r: sorted(s) for r, s in out.items()}


def find(row: str, seed: int | None = None, zoo: str | os.PathLike | None = None) -> Path:
    """The zoo file of ``row`` (its lowest seed unless ``seed`` is given); an error lists what the zoo has."""
    root = Path(zoo) if zoo is not None else zoo_dir()
    have = rows(root)
    if row not in have:
        if not root.is_dir():     # an installed wheel: the zoo lives in the repository, not in the package
            raise ActionbindError(f"no zoo folder at {root}: set ACTIONBIND_ZOO to the zoo/ folder of an "
                                  "actionbind checkout (or install from one with `pip install -e .`)")
        raise ActionbindError(f"no trained model of row {row!r} in {root}{suggest(row, have)} (the zoo has: "
                              f"{', '.join(have) or 'nothing'})")
    if seed is None:
        seed = have[row][0]
    if seed not in have[row]:
        raise ActionbindError(f"the zoo has {row} seeds {have[row]}, not seed {seed}")
    return entry_path(root, row, seed)


def load_pretrained(row: str, seed: int | None = None, device: str = "cpu", zoo: str | os.PathLike | None = None):
    """The shipped model of a results row (e.g. ``"shapes-hard"``) as an :class:`actionbind.api.Run`, in eval
    mode, its parameters in float32 (rounded once to float16 when shipped)."""
    from actionbind.api import load_run

    return load_run(find(row, seed, zoo), device=device)
