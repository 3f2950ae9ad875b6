"""Deterministic handling of Ctrl-C (SIGINT) and ``kill`` (SIGTERM).

The command line installs :func:`install`: a signal is only noted, and the work stops at its next check point
(:func:`check`, called between chunks, steps, batches and jobs), where :class:`Interrupted` unwinds it: writers
remove their partial files, run folders keep their last finished epoch, and the process exits 128 + signal.
A signal is never raised inside library or C code (where an exception can be swallowed, as in a destructor). A
second signal raises at once. Without :func:`install` (library use), :func:`check` never raises.
"""

from __future__ import annotations

import signal
import sys
import threading

_pending: int | None = None


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    def __reduce__(self):                            # picklable: a worker process sends it to its parent
        return type(self), (self.signum,)


def _note(signum, frame):
    global _pending
    if _pending is not None:          # the second signal: stop now
        raise Interrupted(signum)
    _pending = signum


def install():
    """Note SIGINT and SIGTERM from now on (whatever disposition the parent process left them in: a
    background job of a non-interactive shell starts with SIGINT ignored); returns a function that restores
    the previous handlers. A no-op outside the main thread."""
    global _pending
    _pending = None
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = signal.signal(signal.SIGINT, _note), signal.signal(signal.SIGTERM, _note)

    def restore():
        global _pending
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
        _pending = None
    return restore


def pending() -> int | None:
    """The signal waiting to be handled, or None."""
    return _pending


def check() -> None:
    """Raise :class:`Interrupted` when a signal arrived since :func:`install`."""
    if _pending is not None:
        raise Interrupted(_pending)


def end_with_parent(signum: int = signal.SIGTERM) -> None:
    """Have the kernel send this process ``signum`` when the thread that started it ends, also when the parent
    is killed with -9 (Linux ``PR_SET_PDEATHSIG``; elsewhere nothing): helper processes never outlive their
    command."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, int(signum))        # 1 = PR_SET_PDEATHSIG
