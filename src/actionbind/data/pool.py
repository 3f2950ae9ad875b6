"""The seeded, chunked worker pool of every collector: chunk results in index order 0, 1, 2, ...

A collection is split into chunks whose randomness depends only on (seed, chunk index), so the data do not
depend on the number of workers. :func:`ordered_chunks` runs the chunks in ``workers`` spawned processes with a
bounded window in flight (enough to keep every worker busy, little wasted when the consumer stops early) and
yields their results in index order; with one worker it runs them in this process, lazily.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import signal
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from actionbind import interrupt
from actionbind.errors import ActionbindError


def _worker_init(initializer: Callable | None, initargs: tuple) -> None:
    """Workers leave Ctrl-C to the parent, which stops handing out chunks and shuts the pool down, and end
    with it when it is killed with -9."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    interrupt.end_with_parent()
    if initializer is not None:
        initializer(*initargs)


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
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                             initargs=(initializer, initargs)) as pool:
        window = deque(pool.submit(run, c) for c in itertools.islice(indices, 2 * workers))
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
                    window.append(pool.submit(run, c))
                yield result
        except BaseException:                            # a signal, an error, or the consumer stopping early
            _stop_workers(pool)
            raise
        finally:
            for fut in window:
                fut.cancel()


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """End the pool's processes now instead of letting their running chunks finish (a chunk can take minutes;
    the collectors write each finished chunk atomically, so a killed one leaves no partial file)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):   # the executor has no public terminate
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
