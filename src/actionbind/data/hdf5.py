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
collection never leaves a file that looks finished.
"""

from __future__ import annotations

import errno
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
from actionbind.errors import ActionbindError
from actionbind.provenance import library_versions

FORMAT = "actionbind-episodes"
FORMAT_VERSION = 1
REQUIRED = ("frames", "actions")


class _WriteSink:
    """The file a :class:`PartialFile` is written through (h5py's ``fileobj`` driver).

    HDF5 does not survive a failed write: after a full disk (ENOSPC) or a file-size limit (EFBIG) fails a flush,
    its caches are left half torn down, closing the file fails again, and the interpreter crashes at exit
    (SIGSEGV in ``H5_term_library``). So a failed write is never reported to HDF5: the first error is kept in
    :attr:`error`, every later write is dropped, and the writer raises it itself, after HDF5 has closed the
    (doomed) file cleanly.
    """

    def __init__(self, path: Path):
        self._raw = open(path, "w+b", buffering=0)
        self.error: OSError | None = None

    def seek(self, pos: int, whence: int = 0) -> int:
        return self._raw.seek(pos, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def read(self, size: int = -1) -> bytes:
        return self._raw.read(size)

    def readinto(self, buf) -> int:
        # h5py ignores the count, so a short read would leave stale bytes in HDF5's buffer: read what the file
        # holds and zero the rest, as HDF5's own sec2 driver does past the end of a file (or of dropped writes)
        view = memoryview(buf).cast("B")
        done = 0
        while done < len(view) and (n := self._raw.readinto(view[done:])):
            done += n
        view[done:] = bytes(len(view) - done)
        return len(view)

    def write(self, buf) -> int:
        view = memoryview(buf).cast("B")
        if self.error is None:
            try:
                done = 0
                while done < len(view):         # a raw write may be partial; h5py ignores the count
                    done += self._raw.write(view[done:])
            except OSError as e:
                self.error = e
        return len(view)

    def truncate(self, size: int | None = None) -> int:
        if self.error is None:
            try:
                return self._raw.truncate(size)
            except OSError as e:
                self.error = e
        return size or 0

    def flush(self) -> None:
        pass                                    # unbuffered: every write has reached the OS

    def close(self) -> None:
        try:
            self._raw.close()
        except OSError as e:                    # a network file system may report a failed write only here
            self.error = self.error or e


class PartialFile:
    """An HDF5 file written as ``<path>.partial`` and renamed into place by :meth:`close`, the base of every
    dataset writer. Used as a context manager: on an exception the partial file is removed and ``path`` is
    untouched. A write that fails (a full disk, a file-size limit) is an :class:`ActionbindError` naming the
    file, and leaves no partial file either."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        self._closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._sink = _WriteSink(self.tmp)
        except OSError as e:
            raise ActionbindError(f"cannot write {self.path} ({e.strerror})") from None
        try:
            self._file = h5py.File(self._sink, "w")
        except BaseException:
            self._sink.close()
            self.tmp.unlink(missing_ok=True)
            raise

    def _check(self) -> None:
        """Raise the kept write error, if any, as a one-line error (the caller's ``with`` removes the file)."""
        e = self._sink.error
        if e is None:
            return
        hint = {errno.ENOSPC: "free space on its disk", errno.EDQUOT: "free space within your disk quota",
                errno.EFBIG: "raise the file-size limit (ulimit -f)"}.get(e.errno, "check its disk")
        raise ActionbindError(f"cannot write {self.path} ({e.strerror or e}): no file was written; {hint} and "
                              "rerun")

    def set_attrs(self, **attrs: Any) -> None:
        """File attributes; dicts, lists and tuples are stored as JSON (read back by :func:`decode_attr`)."""
        for k, v in attrs.items():
            self._file.attrs[k] = json.dumps(v) if isinstance(v, (dict, list, tuple)) else v

    def read(self, name: str) -> np.ndarray:
        """What has been written of dataset ``name`` so far."""
        return self._file[name][()]

    def _grow(self, name: str, start: int, arr: np.ndarray) -> None:
        ds = self._file[name]
        ds.resize(start + len(arr), axis=0)
        ds[start:] = arr
        self._check()                           # stop at the first failed write, not after the whole collection

    def close(self, **final_attrs: Any) -> Path:
        """Finish the file (with ``final_attrs``) and move it into place."""
        try:
            self.set_attrs(**final_attrs)
            self._file.close()                  # the chunk caches and metadata reach the disk here
            self._sink.close()
            self._check()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        try:
            os.replace(self.tmp, self.path)
        except OSError as e:
            self.tmp.unlink(missing_ok=True)
            raise ActionbindError(f"cannot write {self.path} ({e.strerror})") from None
        return self.path

    def abort(self) -> None:
        """Close and remove the partial file (again: a no-op)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._file.close()
        except Exception:  # noqa: BLE001 -- the file is thrown away; the error that led here is the one to see
            pass
        finally:
            self._sink.close()
            self.tmp.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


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
