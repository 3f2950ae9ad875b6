"""One process at a time: an exclusive lock on a folder or file (a run folder, a sweep, a results record, a data
file being collected).

The mutual exclusion is the operating system's (:class:`filelock.FileLock`: ``flock`` on the lock file, freed by
the kernel when its process dies, ``kill -9`` included). The lock file also names its owner, as JSON (pid, host,
start), and that record is honoured on top: an error for a busy lock names the process to wait for, and a lock
file that another program or an older actionbind wrote by hand (a bare pid, JSON naming a live process) still
keeps us out. A record whose process no longer runs on this host is stale and taken over; one of another host
is respected, since its process cannot be probed from here.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from actionbind.errors import ActionbindError

_TRIES, _PAUSE = 40, 0.025
"""A lock held by a process whose record is not written yet (it has just taken the lock) is asked again, for up
to a second, so that the error can name its owner."""


def _me() -> dict[str, Any]:
    return {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


class Lock:
    """An exclusive lock on a folder or file for one process, as a file naming its owner (pid, host, start).

    Taken on entry (``with Lock(path):``), released on exit. A lock whose process no longer runs on this host
    (killed with -9, a crashed machine) is stale and taken over; a live owner is an error naming it.
    """

    def __init__(self, path: str | os.PathLike, what: str = ""):
        self.path = Path(path)
        self.what = what or str(self.path.parent)
        self.held = False
        self._file: FileLock | None = None
        self._inode: tuple[int, int] | None = None

    def _owner(self) -> dict[str, Any] | None:
        """The owner the lock file names, or None for a file that names none (missing, torn, empty, foreign)."""
        try:
            owner = json.loads(self.path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        if isinstance(owner, int) and not isinstance(owner, bool) and owner > 0:
            # a bare pid, as a pid file or a hand-written lock holds: this host's process, start unknown
            return {"pid": owner, "host": socket.gethostname(), "started": "an unknown time; the lock file holds "
                                                                            "only its pid"}
        return owner if isinstance(owner, dict) else None

    @staticmethod
    def _alive(owner: dict[str, Any]) -> bool:
        if owner.get("host") != socket.gethostname():
            return True                       # another machine's process: cannot tell, so respect it
        try:
            os.kill(int(owner["pid"]), 0)
        except ProcessLookupError:
            return False
        except (PermissionError, KeyError, ValueError, TypeError):
            return True
        return True

    @staticmethod
    def _mine(owner: dict[str, Any]) -> bool:
        return owner.get("pid") == os.getpid() and owner.get("host") == socket.gethostname()

    def _busy(self, owner: dict[str, Any]) -> ActionbindError:
        if self._mine(owner):
            return ActionbindError(f"{self.what} is already in use by this process")
        return ActionbindError(f"{self.what} is in use by process {owner.get('pid')} on {owner.get('host')} "
                               f"(since {owner.get('started')}); wait for it or stop it")

    def _live_other(self) -> dict[str, Any] | None:
        """The owner the lock file names when that is another process that still runs (or may: another host)."""
        owner = self._owner()
        return owner if owner is not None and not self._mine(owner) and self._alive(owner) else None

    def acquire(self) -> "Lock":
        """Take the lock (returns ``self``), or raise a one-line :class:`ActionbindError`: the folder is busy
        (naming its owner), or the lock file cannot be made (a read-only or full disk)."""
        if self.held:
            raise ActionbindError(f"{self.what} is already in use by this process")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ActionbindError(f"{self.what}: cannot create the folder of its lock file {self.path} "
                                  f"({e.strerror})") from None
        for _ in range(_TRIES):
            if (owner := self._live_other()) is not None:     # checked first: a refusal leaves the file as it is
                raise self._busy(owner)
            lock = FileLock(self.path, timeout=0, thread_local=False)
            try:
                lock.acquire()
            except Timeout:                    # held by a live process of ours: name it once its record is there
                owner = self._owner()
                if owner is not None and (self._mine(owner) or self._alive(owner)):
                    raise self._busy(owner) from None
                time.sleep(_PAUSE)
                continue
            except OSError as e:               # a read-only disk or folder, a full disk, a file system without locks
                why = "lock" if e.errno in (errno.ENOSYS, errno.EOPNOTSUPP) else "create"
                raise ActionbindError(f"{self.what}: cannot {why} its lock file {self.path} ({e.strerror})") from None
            try:
                self._claim()
            except BaseException:
                lock.release()
                raise
            self._file, self.held = lock, True
            return self
        raise ActionbindError(f"{self.what} is in use by another process (its lock file {self.path} names no owner); "
                              "wait for it or stop it")

    def _claim(self) -> None:
        """With the file locked: refuse a live owner that its record still names (one that holds no OS lock: a
        hand-written lock file), else write this process's record over whatever stale one is there."""
        if (owner := self._live_other()) is not None:
            raise self._busy(owner)
        try:
            with open(self.path, "r+") as f:             # the locked file itself: no new inode
                f.truncate(0)
                f.write(json.dumps(_me()))
                f.flush()
                st = os.fstat(f.fileno())
        except OSError as e:                   # an empty lock file would only say that its owner is unknown
            self._unlink_own(None)
            raise ActionbindError(f"{self.what}: cannot write its lock file {self.path} ({e.strerror})") from None
        self._inode = (st.st_dev, st.st_ino)

    def _unlink_own(self, inode: tuple[int, int] | None) -> None:
        """Remove the lock file while it is still the one this lock holds (``inode``; None: whatever is there)."""
        try:
            st = os.lstat(self.path)
            if inode is None or (st.st_dev, st.st_ino) == inode:
                self.path.unlink()
        except FileNotFoundError:
            pass

    def release(self) -> None:
        """Remove the lock file and let the lock go (nothing when it is not held)."""
        if not self.held:
            return
        try:
            self._unlink_own(self._inode)      # removed while still locked, so no other process holds it then
        finally:
            self.held = False
            if self._file is not None:
                self._file.release()
            self._file = self._inode = None

    def __enter__(self) -> "Lock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
