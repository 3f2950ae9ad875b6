"""Episode datasets on disk: one HDF5 file per dataset, uint8 observations, ground truth beside them.

Layout (format ``actionbind-episodes``, version 1). ``E`` episodes of ``T`` recorded steps each::

    /frames     uint8  [E, F, *frame_shape]   F = T + frame_stack; frame_layout "HWC" or "CHW"
    /actions    int64  [E, T]                 raw env actions (grid worlds: 0..19; Atari: 0..5)
    /positions  int8   [E, T + 1, K, 2]       grid worlds: [row, col] of every object in obs t
    /ram        uint8  [E, T + 1, 128]        Atari: RAM when obs t is current (the state id)

Observation ``t`` of an episode is the channel-wise concatenation of ``frames[t : t + frame_stack]``
(``frame_stack`` is 1 for the grid worlds and 2 for Atari, order [previous, current]). Optional datasets
(``positions``, ``ram``, or any other array with a leading ``[E, T+1]``) are ground truth; the attribute
``state_id`` names the one used as the state id for ranking dedup.

File attributes: ``format``, ``format_version``, ``env_id``, ``seed``, ``episodes``, ``steps``,
``frame_stack``, ``frame_layout``, ``state_id``, ``actionbind_version``, ``versions`` (JSON of library
versions), ``created`` and any extra attributes of the collector (``render_type``, ``warmstart``, ...).

Writes go to ``<path>.partial`` and are renamed into place only when complete, so an interrupted
collection never leaves a file that looks finished (:mod:`actionbind.data.partial_file`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from actionbind import __version__
from actionbind.data.partial_file import PartialFile
from actionbind.errors import ActionbindError
from actionbind.provenance import library_versions

FORMAT = "actionbind-episodes"
FORMAT_VERSION = 1
REQUIRED = ("frames", "actions")


class EpisodeWriter(PartialFile):
    """Append episodes of fixed length to a dataset file (the format above).

    Args:
        path: the final file; it appears only when the writer closes without an error.
        env_id, seed, steps: the collection's env id, seed and steps per episode (stored as attributes).
        frame_shape: shape of one stored frame; frame_layout: ``HWC`` or ``CHW``.
        frame_stack: frames per observation (episodes store ``steps + frame_stack`` frames).
        extras: per-observation arrays beside the frames, ``name -> (shape, dtype)`` (stored [E, T+1, *shape]).
        state_id: which extra identifies the state (for dedup), or "".
        attrs: further file attributes; expected_episodes: a hint for the chunk size.
    """

    def __init__(self, path: str | os.PathLike, *, env_id: str, seed: int, steps: int,
                 frame_shape: tuple[int, ...], frame_layout: str = "HWC", frame_stack: int = 1,
                 extras: dict[str, tuple[tuple[int, ...], Any]] | None = None,
                 state_id: str = "", attrs: dict[str, Any] | None = None, expected_episodes: int = 0):
        if frame_layout not in ("HWC", "CHW"):
            raise ActionbindError(f"frame_layout must be 'HWC' or 'CHW', got {frame_layout!r}")
        super().__init__(path)
        self.steps = steps
        self.count = 0
        f = self._file
        chunk = max(1, min(16, expected_episodes or 16))
        nframes = steps + frame_stack
        f.create_dataset("frames", shape=(0, nframes, *frame_shape), maxshape=(None, nframes, *frame_shape),
                         dtype=np.uint8, chunks=(chunk, nframes, *frame_shape))
        f.create_dataset("actions", shape=(0, steps), maxshape=(None, steps), dtype=np.int64,
                         chunks=(max(chunk, 256), steps))
        self._extras = dict(extras or {})
        for name, (shape, dtype) in self._extras.items():
            f.create_dataset(name, shape=(0, steps + 1, *shape), maxshape=(None, steps + 1, *shape),
                             dtype=dtype, chunks=(max(chunk, 64), steps + 1, *shape))
        meta = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "env_id": env_id, "seed": int(seed),
            "steps": int(steps), "frame_stack": int(frame_stack), "frame_layout": frame_layout,
            "state_id": state_id, "actionbind_version": __version__,
            "versions": library_versions(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        self.set_attrs(**meta, **(attrs or {}))

    def append(self, frames: np.ndarray, actions: np.ndarray, **extras: np.ndarray) -> None:
        """Append a block of ``n`` episodes (leading axis ``n``) or a single episode (no leading axis)."""
        f = self._file
        frames = np.asarray(frames)
        if frames.ndim == f["frames"].ndim - 1:
            frames, actions = frames[None], np.asarray(actions)[None]
            extras = {k: np.asarray(v)[None] for k, v in extras.items()}
        n = frames.shape[0]
        if frames.dtype != np.uint8 or frames.shape[1:] != f["frames"].shape[1:]:
            raise ActionbindError(f"frames must be uint8 {f['frames'].shape[1:]}, "
                                  f"got {frames.dtype} {frames.shape[1:]}")
        if set(extras) != set(self._extras):
            raise ActionbindError(f"episode extras {sorted(extras)} do not match the declared {sorted(self._extras)}")
        for name, arr in [("frames", frames), ("actions", actions), *extras.items()]:
            self._grow(name, self.count, arr)
        self.count += n

    def close(self, **final_attrs: Any) -> Path:
        return super().close(episodes=self.count, **final_attrs)


@dataclass
class Episodes:
    """A dataset held in memory: uint8 frames plus ground truth, exactly as stored."""

    path: Path
    frames: np.ndarray          # uint8 [E, F, *frame_shape]
    actions: np.ndarray         # int64 [E, T]
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # e.g. positions [E, T+1, K, 2]
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def num_episodes(self) -> int:
        return self.frames.shape[0]

    @property
    def steps(self) -> int:
        return self.actions.shape[1]

    @property
    def frame_stack(self) -> int:
        return int(self.attrs.get("frame_stack", 1))

    @property
    def channels(self) -> int:
        """Channels of one model observation (frame channels x frame stack)."""
        c = self.frames.shape[-1] if self.attrs.get("frame_layout", "HWC") == "HWC" else self.frames.shape[2]
        return c * self.frame_stack

    @property
    def state_ids(self) -> np.ndarray | None:
        """[E, T+1, ...] ground-truth state ids (positions or RAM), or None."""
        key = self.attrs.get("state_id", "")
        return self.extras.get(key) if key else None


def decode_attr(v: Any) -> Any:
    """An HDF5 attribute as a Python value (bytes -> str, JSON strings -> objects, numpy scalars -> Python)."""
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    if isinstance(v, np.generic):
        return v.item()
    return v


def content_digest(path: str | os.PathLike, chunk_bytes: int = 64 << 20) -> str:
    """A 128-bit BLAKE2b hex digest of every dataset in an HDF5 file: its name, dtype, shape and bytes.

    Attributes are left out (they hold dates and timings), so two collections of the same episodes, on any
    machine, give the same digest. Reads ``chunk_bytes`` at a time; a resumed run compares it with the one its
    first start recorded (``train.py``).
    """
    h = hashlib.blake2b(digest_size=16)
    with h5py.File(path, "r") as f:
        names: list[str] = []
        f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
        for name in sorted(names):
            d = f[name]
            h.update(f"{name}|{d.dtype.str}|{d.shape}|".encode())
            if d.ndim == 0:
                h.update(np.ascontiguousarray(d[()]).tobytes())
                continue
            rows = max(1, chunk_bytes // max(1, d.dtype.itemsize * math.prod(d.shape[1:])))
            for i in range(0, d.shape[0], rows):
                h.update(np.ascontiguousarray(d[i:i + rows]).tobytes())
    return h.hexdigest()


def open_dataset(path: str | os.PathLike, fmt: str = FORMAT, required: tuple[str, ...] | None = None,
                 what: str = "an actionbind dataset", version: int = FORMAT_VERSION) -> h5py.File:
    """Open a dataset file read-only after checking that it exists, is HDF5, has format ``fmt`` at ``version``
    and holds the ``required`` datasets (an episodes file: at least one episode, the same number in every array
    and in its ``episodes`` attribute); every failure is an :class:`ActionbindError` naming the file."""
    p = Path(path)
    if not p.exists():
        partial, parts = p.with_name(p.name + ".partial"), p.with_name(p.name + ".parts")
        hint = (f" (an unfinished collection left {parts.name}/; rerun it to resume)" if parts.exists() else
                f" (an unfinished collection left {partial.name})" if partial.exists() else "")
        raise ActionbindError(f"dataset not found: {p}{hint}")
    if p.is_dir():
        raise ActionbindError(f"{p} is a folder, not a dataset file")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        why = " ".join(str(e).split())                      # HDF5's messages span lines
        raise ActionbindError(f"{p} is not a readable HDF5 file ({e.__class__.__name__}: {why})") from None
    try:
        if decode_attr(f.attrs.get("format")) != fmt:
            raise ActionbindError(f"{p} is not {what} (attribute format != {fmt!r})")
        found = decode_attr(f.attrs.get("format_version", version))
        if found != version:     # a later layout may mean other things by the same names: never guess
            raise ActionbindError(f"{p}: attribute format_version is {found!r}, but this actionbind reads {fmt} "
                                  f"files of format_version {version} only")
        missing = [k for k in (REQUIRED if required is None else required) if k not in f]
        if missing:
            raise ActionbindError(f"{p} is missing dataset(s) {missing}")
        if fmt == FORMAT:
            _check_episode_counts(p, f)
    except BaseException:
        f.close()
        raise
    return f


def _check_episode_counts(p: Path, f: h5py.File) -> None:
    """Every array of an episodes file leads with the same episode count, the ``episodes`` attribute's (a file
    edited or merged by hand can disagree, and the loaders would then pair frames with another episode's
    actions), and that count is not 0 (nothing to train on or rank)."""
    n = f["frames"].shape[0]
    other = {k: f[k].shape[0] for k in f if isinstance(f[k], h5py.Dataset) and f[k].ndim and f[k].shape[0] != n}
    if other:
        name, m = next(iter(other.items()))
        raise ActionbindError(f"{p}: dataset {name} holds {m} episodes but frames holds {n}; collect the file again")
    if "episodes" in f.attrs and decode_attr(f.attrs["episodes"]) != n:
        raise ActionbindError(f"{p}: attribute episodes is {decode_attr(f.attrs['episodes'])!r} but its arrays hold "
                              f"{n} episodes (frames {tuple(f['frames'].shape)}); collect the file again")
    if n == 0:
        raise ActionbindError(f"{p} holds no episodes (frames {tuple(f['frames'].shape)}): collect it with "
                              "--episodes 1 or more")


def check_state_ids(path: str | os.PathLike, key: str, ids: np.ndarray) -> None:
    """State ids [E, T+1, ...] must be finite: the ranking's dedup compares them for equality, and a NaN
    equals nothing, so its duplicates would silently count as negatives."""
    if ids.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(ids).reshape(ids.shape[0], ids.shape[1], -1).all(-1)            # [E, T+1]
    if bad.any():
        e, t = np.argwhere(bad)[0]
        raise ActionbindError(f"{path}: dataset {key} (the state ids) holds NaN or inf at episode {e}, step {t} "
                              f"({int(bad.sum())} of {bad.size} states); expected finite values")


def load_episodes(path: str | os.PathLike, max_episodes: int | None = None) -> Episodes:
    """Load a whole dataset into memory, frames staying uint8."""
    with open_dataset(path) as f:
        n = f["frames"].shape[0] if max_episodes is None else min(max_episodes, f["frames"].shape[0])
        try:
            frames = f["frames"][:n]
            actions = f["actions"][:n].astype(np.int64)
            extras = {k: f[k][:n] for k in f.keys() if k not in REQUIRED}
        except OSError as e:
            raise ActionbindError(f"{path}: corrupt dataset ({e})") from None
        attrs = {k: decode_attr(v) for k, v in f.attrs.items()}
    if frames.dtype != np.uint8:
        raise ActionbindError(f"{path}: frames must be uint8, found {frames.dtype}")
    T = actions.shape[1]
    if frames.shape[1] != T + int(attrs.get("frame_stack", 1)):
        raise ActionbindError(f"{path}: frames hold {frames.shape[1]} per episode, expected steps+frame_stack")
    key = attrs.get("state_id", "")
    if key in extras:
        check_state_ids(path, key, extras[key])
    return Episodes(Path(path), frames, actions, extras, attrs)
