"""Crash-safe HDF5 writing: a file written as ``<path>.partial`` and renamed into place only when whole.

Every dataset writer (:class:`actionbind.data.hdf5.EpisodeWriter`, the pick-and-place store) derives from
:class:`PartialFile`. A failed write (a full disk, a file-size limit) never reaches HDF5, which does not survive
one: it becomes a one-line error naming the file, and no partial file is left behind.
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from actionbind.errors import ActionbindError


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
