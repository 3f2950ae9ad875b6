"""Training checkpoints: one commit per epoch, whole or not there.

::

    runs/<name>/checkpoint/
        LATEST                 the name of the newest committed folder (written last, atomically)
        epoch-000073/
            last.safetensors   weights at the end of that epoch
            model.safetensors  the selected weights so far
            trainer_state.pt   optimiser and RNG states, epoch, best score, step (tensors and numbers only)
            manifest.json      the epoch, its metrics row and the SHA-256 and size of each file above

A commit writes a new folder under a temporary name, fsyncs it, renames it into place and only then moves
``LATEST``: a crash, ``kill -9`` or a full disk at any byte leaves the previous commit whole, and the older
folder is removed only after the new pointer is on disk. The run folder's ``model.safetensors`` and
``last.safetensors`` are hard links to (or copies of) the committed files, for users and evaluation; a resume
reads the checkpoint folder alone and refuses one whose files do not match their manifest.

Run folders written before this layout (``trainer_state.pt`` and ``last.safetensors`` at the top, the state
naming its weights' SHA-256) are still read and resumed; their next commit moves them to this layout.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save as save_bytes

from actionbind.atomic import umask
from actionbind.errors import ActionbindError

FOLDER, POINTER, MANIFEST = "checkpoint", "LATEST", "manifest.json"
FILES = ("last.safetensors", "model.safetensors", "trainer_state.pt")
"""The files of one commit, in the order they are written."""
PUBLISHED = ("model.safetensors", "last.safetensors")
"""The committed files the run folder shows at its top level."""
STATE_KEYS = ("optimizer", "shuffle_rng", "negatives_rng", "torch_rng", "epoch", "best_score", "step")
LEGACY_STATE = "trainer_state.pt"


@dataclass(frozen=True)
class Checkpoint:
    """One committed epoch of a run, read and verified."""

    folder: Path
    """Where its files are (the run folder itself for a run saved in the older layout)."""
    state: dict[str, Any]
    """Optimiser and RNG states, ``epoch``, ``best_score``, ``step``."""
    last: dict[str, torch.Tensor]
    """Weights at the end of the epoch."""
    best: dict[str, torch.Tensor]
    """The selected weights so far (lowest training loss, or the last epoch's without selection)."""
    record: dict[str, Any] | None
    """The epoch's ``metrics.jsonl`` row (None for the older layout, which did not keep it)."""

    @property
    def epoch(self) -> int:
        return int(self.state["epoch"])


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_file(path: Path, data: bytes) -> None:
    """Write one file of a commit and flush it to disk. Serialised in memory first, so a full disk is an
    ``OSError`` from a plain write whatever made the bytes (the fault tests fail here)."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _torch_bytes(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, in hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _cpu(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in state.items()}


def _name(epoch: int) -> str:
    return f"epoch-{epoch:06d}"


def save(run_dir: str | os.PathLike, *, last: dict[str, torch.Tensor], best: dict[str, torch.Tensor],
         state: dict[str, Any], record: dict[str, Any] | None = None) -> Path:
    """Commit one epoch: ``last`` and ``best`` weights, the trainer ``state`` (with its ``epoch``) and the
    epoch's metrics ``record``; returns the committed folder. On any error (a full disk included) the previous
    commit stays the latest and no temporary file is left behind."""
    run_dir = Path(run_dir)
    root = run_dir / FOLDER
    root.mkdir(parents=True, exist_ok=True)
    epoch = int(state["epoch"])
    final = root / _name(epoch)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=root))
    try:
        files = {}
        for name, data in zip(FILES, (save_bytes(_cpu(last)), save_bytes(_cpu(best)), _torch_bytes(state))):
            _write_file(tmp / name, data)
            files[name] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}  # no read-back
        manifest = {"epoch": epoch, "files": files, "record": record}
        _write_file(tmp / MANIFEST, json.dumps(manifest, indent=2).encode())
        os.chmod(tmp, 0o777 & ~umask())
        _fsync_dir(tmp)
        if final.exists():                       # an uncommitted folder of an earlier try at this epoch
            shutil.rmtree(final)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    pointer_tmp = root / f".{POINTER}.{os.getpid()}"
    try:
        _write_file(pointer_tmp, (final.name + "\n").encode())
        os.replace(pointer_tmp, root / POINTER)  # the commit
        _fsync_dir(root)
    except BaseException:
        pointer_tmp.unlink(missing_ok=True)
        raise
    _publish(run_dir, final)
    for old in root.iterdir():                   # older commits and leftovers of interrupted ones
        if old.name not in (final.name, POINTER):
            shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink(missing_ok=True)
    (run_dir / LEGACY_STATE).unlink(missing_ok=True)
    return final


def _publish(run_dir: Path, folder: Path) -> None:
    """Show a commit's weights at the run folder's top level: a hard link where the file system allows it (no
    second copy on disk), else a copy; each replaces the old file atomically."""
    for name in PUBLISHED:
        tmp = run_dir / f".{name}.{os.getpid()}"
        tmp.unlink(missing_ok=True)
        try:
            try:
                os.link(folder / name, tmp)
            except OSError:
                shutil.copyfile(folder / name, tmp)
            os.replace(tmp, run_dir / name)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def latest(run_dir: str | os.PathLike) -> Path | None:
    """The newest committed folder of a run (None when it has no commit in this layout)."""
    root = Path(run_dir) / FOLDER
    pointer = root / POINTER
    if not pointer.exists():
        if root.is_dir() and any(p.name.startswith("epoch-") for p in root.iterdir()):
            raise ActionbindError(f"{pointer} is missing, though {root} holds checkpoint folders: the checkpoint "
                                  "was changed by hand; restore LATEST or start a new run")
        return None
    name = pointer.read_text().strip()
    folder = root / name
    if not name.startswith("epoch-") or "/" in name or not folder.is_dir():
        raise ActionbindError(f"{pointer} names {name!r}, which is not a checkpoint folder in {root}: the checkpoint "
                              "is incomplete; refusing to resume")
    return folder


def _manifest(folder: Path) -> dict[str, Any]:
    path = folder / MANIFEST
    try:
        manifest = json.loads(path.read_text())
        files, epoch = manifest["files"], int(manifest["epoch"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ActionbindError(f"{path}: not a readable checkpoint manifest ({type(e).__name__}); refusing to "
                              "resume from this checkpoint") from None
    for name in FILES:
        f = folder / name
        if name not in files:
            raise ActionbindError(f"{path}: lists no {name}; refusing to resume from this checkpoint")
        if not f.exists() or f.stat().st_size != files[name]["bytes"] or file_sha256(f) != files[name]["sha256"]:
            raise ActionbindError(f"{f} is missing or is not the file its manifest names (SHA-256 "
                                  f"{files[name]['sha256'][:12]}...): the checkpoint is damaged; refusing to resume")
    manifest["epoch"] = epoch
    return manifest


def load_trainer_state(path: str | os.PathLike) -> dict[str, Any]:
    """A ``trainer_state.pt``, read without executing anything: only tensors, numbers, strings and containers of
    them are accepted (``torch.load(weights_only=True)``), so a crafted file is refused."""
    import pickle
    import warnings

    try:
        with warnings.catch_warnings():     # torch's note on the pickle protocol of a file it then refuses
            warnings.simplefilter("ignore", UserWarning)
            st = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        # torch's message: a paragraph of advice, then "WeightsUnpickler error:", then what it refused
        text = str(e).split("WeightsUnpickler error:", 1)
        lines = [line.strip() for line in text[-1].splitlines() if line.strip()] or [type(e).__name__]
        first = lines[0]
        raise ActionbindError(f"{path}: refused, it holds more than tensors, numbers and strings (a file made to run "
                              f"code when loaded?): {first[:160]}") from None
    except (RuntimeError, EOFError, OSError, ValueError) as e:
        raise ActionbindError(f"{path}: not a readable trainer state ({type(e).__name__}: "
                              f"{str(e).strip().splitlines()[0][:160] if str(e).strip() else 'empty'})") from None
    if not isinstance(st, dict) or any(k not in st for k in STATE_KEYS):
        raise ActionbindError(f"{path}: not a trainer state (expected the keys {', '.join(STATE_KEYS)})")
    return st


def _weights(path: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(path))
    except (SafetensorError, OSError) as e:
        raise ActionbindError(f"{path}: not a readable weights file ({e}); refusing to resume") from None


def load(run_dir: str | os.PathLike) -> Checkpoint | None:
    """The run's latest commit, verified against its manifest (None when the run has none); an older-layout run
    folder is read from its top-level files, its state checked against its weights' SHA-256."""
    run_dir = Path(run_dir)
    folder = latest(run_dir)
    if folder is not None:
        manifest = _manifest(folder)
        state = load_trainer_state(folder / FILES[2])
        if int(state["epoch"]) != manifest["epoch"]:
            raise ActionbindError(f"{folder / FILES[2]} is for epoch {state['epoch']}, its manifest for "
                                  f"{manifest['epoch']}: the checkpoint is damaged; refusing to resume")
        return Checkpoint(folder, state, _weights(folder / FILES[0]), _weights(folder / FILES[1]),
                          manifest.get("record"))
    legacy = run_dir / LEGACY_STATE
    if not legacy.exists():
        return None
    state = load_trainer_state(legacy)
    last = run_dir / "last.safetensors"
    if not last.exists():
        raise ActionbindError(f"{last} is missing: the run folder's checkpoint is incomplete")
    if "last_sha256" in state and file_sha256(last) != state["last_sha256"]:
        raise ActionbindError(f"{last} is not the weights {legacy} was saved with (a checkpoint cut short, e.g. by a "
                              "full disk): refusing to resume on a mismatched pair")
    return Checkpoint(run_dir, state, _weights(last), _weights(run_dir / "model.safetensors"), None)


def exists(run_dir: str | os.PathLike) -> bool:
    """Whether a run folder holds a checkpoint (of either layout), i.e. whether ``--resume`` applies to it."""
    run_dir = Path(run_dir)
    return (run_dir / FOLDER / POINTER).exists() or (run_dir / LEGACY_STATE).exists()


def epochs_done(run_dir: str | os.PathLike) -> int:
    """Number of finished epochs of a run folder (0 when none has finished); reads the manifest, not the
    tensors, so listing a sweep stays cheap."""
    run_dir = Path(run_dir)
    folder = latest(run_dir)
    if folder is not None:
        path = folder / MANIFEST
        try:
            return int(json.loads(path.read_text())["epoch"]) + 1
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ActionbindError(f"{path}: not a readable checkpoint manifest ({type(e).__name__})") from None
    legacy = run_dir / LEGACY_STATE
    return int(load_trainer_state(legacy)["epoch"]) + 1 if legacy.exists() else 0
