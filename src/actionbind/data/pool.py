"""The seeded, chunked worker pool of every collector: chunk results in index order 0, 1, 2, ...

A collection is split into chunks whose randomness depends only on (seed, chunk index), so the data do not
depend on the number of workers. :func:`ordered_chunks` runs the chunks in ``workers`` spawned processes with a
bounded window in flight (enough to keep every worker busy, little wasted when the consumer stops early) and
yields their results in index order; with one worker it runs them in this process, lazily.

Stopping early (a signal, an error, the consumer leaving) must not wait for running chunks (a pick-and-place chunk
takes minutes) and must not kill a worker while it sends a result: the executor's reader would then wait forever
for the rest of the message. So the parent sends its workers SIGTERM, which ends the chunk a worker is running at
its next Python bytecode and is held back while it is outside a chunk (sending, waiting for work); a worker that
does not end within :data:`STOP_GRACE` seconds (stuck in C code, so not sending) is killed.
"""

from __future__ import annotations

import functools
import itertools
import multiprocessing as mp
import signal
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from actionbind import interrupt
from actionbind.errors import ActionbindError


STOP_GRACE = 20.0
"""Seconds a worker has to end its chunk after the parent's SIGTERM before it is killed."""

_stopping = False                                   # worker state: SIGTERM arrived
_in_chunk = False                                   # worker state: inside ``run`` (safe to unwind)


def _on_sigterm(signum, frame):
    """Raise at most once, and only inside ``run``: an exception in the executor's own code could leave half a
    result in its pipe."""
    global _stopping, _in_chunk
    raise_now = _in_chunk and not _stopping
    _stopping, _in_chunk = True, False
    if raise_now:
        raise interrupt.Interrupted(signum)


def _worker_init(initializer: Callable | None, initargs: tuple) -> None:
    """Workers leave Ctrl-C to the parent, which stops handing out chunks and shuts the pool down; take its
    SIGTERM as "end the running chunk"; and die with it when it is killed with -9 (nobody reads their results
    then, so SIGKILL: a graceful end could block on a full pipe)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    interrupt.end_with_parent(signal.SIGKILL)
    if initializer is not None:
        initializer(*initargs)


def _guarded(run: Callable[[int], Any], c: int) -> Any:
    """``run(c)`` in a worker, interruptible by SIGTERM only while it runs (see the module docstring)."""
    global _in_chunk
    try:
        _in_chunk = True
        if _stopping:                                 # asked to stop before this chunk began
            raise interrupt.Interrupted(signal.SIGTERM)
        return run(c)
    finally:
        _in_chunk = False


def ordered_chunks(run: Callable[[int], Any], workers: int, *, count: int | None = None,
                   local: Callable[[int], Any] | None = None, initializer: Callable | None = None,
                   initargs: tuple = (), what: str = "collection") -> Iterator[Any]:
    """``run(c)`` for c = 0, 1, ... (``count`` chunks, or until the consumer stops), in order.

    Args:
        run: a picklable function of the chunk index, run in the worker processes.
        workers: processes (spawned: no fork of a parent holding open files or simulators); 1 runs in-process.
        count: number of chunks (None: unbounded).
        local: what runs a chunk in-process when ``workers == 1`` (default ``run``).
        initializer, initargs: run once in every worker process.
        what: the name of the collection in the error raised when a worker fails.
    """
    indices = itertools.count() if count is None else iter(range(count))
    if workers == 1:
        if initializer is not None and local is None:
            initializer(*initargs)
        for c in indices:
            interrupt.check()
            yield (local or run)(c)
        return
    guarded = functools.partial(_guarded, run)
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                             initargs=(initializer, initargs)) as pool:
        window = deque(pool.submit(guarded, c) for c in itertools.islice(indices, 2 * workers))
        try:
            while window:
                fut = window.popleft()
                try:
                    while True:                           # a signal is handled within a second
                        interrupt.check()
                        try:
                            result = fut.result(timeout=0.5)
                            break
                        except TimeoutError:
                            continue
                except ActionbindError:
                    raise
                except Exception as e:
                    raise ActionbindError(f"a {what} worker failed ({type(e).__name__}: {e}); with workers > 1 the "
                                          "calling script needs an `if __name__ == '__main__':` guard") from e
                for c in itertools.islice(indices, 1):
                    window.append(pool.submit(guarded, c))
                yield result
        except BaseException:                            # a signal, an error, or the consumer stopping early
            _stop_workers(pool)
            raise
        finally:
            for fut in window:
                fut.cancel()


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """End the pool's processes now instead of letting their running chunks finish (the collectors write each
    finished chunk atomically, so an ended one leaves no partial file): SIGTERM, then SIGKILL for what has not
    ended after :data:`STOP_GRACE` seconds. Returns once the executor's manager thread, which reaps every worker,
    has ended."""
    procs = list((getattr(pool, "_processes", None) or {}).values())         # the executor has no public API
    manager = getattr(pool, "_executor_manager_thread", None)
    for proc in procs:
        proc.terminate()                             # a no-op for a process already reaped
    pool.shutdown(wait=False, cancel_futures=True)
    if manager is not None:
        manager.join(STOP_GRACE)
    if manager is None or manager.is_alive():
        for proc in procs:
            proc.kill()
        if manager is not None:
            manager.join(STOP_GRACE)
