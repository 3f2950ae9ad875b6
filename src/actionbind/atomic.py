"""Files that a killed process never leaves torn: written to a temporary name beside them and renamed, and
JSON-lines logs whose torn last line a reader skips.

The one place the process's umask is read (:func:`umask`): the atomic writes here and the checkpoint commits
(:mod:`actionbind.checkpoint`) give their files and folders the permissions a plain ``open`` would.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

from actionbind.errors import ActionbindError

# Reading the umask means setting it for a moment, which would race with threads that create files meanwhile:
# so it is read once, when this module is imported.
_UMASK = os.umask(0)
os.umask(_UMASK)


def umask() -> int:
    """The process's file-creation mask (as read when :mod:`actionbind.atomic` was imported)."""
    return _UMASK


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Write ``path`` through ``write(tmp)`` on a temporary file beside it, then rename: a reader sees the old
    file or the new one, never a torn one. The file gets the usual permissions (0666 less the umask). An
    ``OSError`` (a read-only folder, a full disk) is an :class:`ActionbindError` naming ``path``."""
    path = Path(path)
    tmp = ""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        os.close(fd)
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException as e:
        if tmp:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError):             # a read-only folder, a full disk: name the file meant, not tmp's
            raise ActionbindError(f"cannot write {path} ({e.strerror or e})") from None
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` at ``path``, atomically (:func:`atomic_write`)."""
    def w(tmp: str) -> None:
        Path(tmp).write_text(text)
    atomic_write(path, w)


def atomic_save_npz(path: str | os.PathLike, arrays: dict[str, Any]) -> None:
    """Write arrays as a compressed ``.npz`` at exactly ``path``, atomically."""
    import numpy as np

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    atomic_write(path, write)


def append_jsonl(path: Path, record: dict[str, Any]) -> None:
    """Add one record as a line of a JSON-lines file (created if missing)."""
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a JSON-lines file (a torn last line, from a killed writer, is skipped)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
