"""The collectors' worker pool: results in index order whatever the worker count, and the stop protocol that
never kills a worker while it sends a result (a worker killed mid-send left half a message in the executor's pipe
and the collector hung at exit: a SIGTERM to a two-worker collection did, about one time in seven)."""

import functools
import os
import pickle
import signal
import time
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from actionbind import interrupt
from actionbind.data import pool
from actionbind.data.pool import ordered_chunks


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_in_index_order(workers):
    out = list(ordered_chunks(functools.partial(np.full, 3), workers, count=9))
    assert [int(a[0]) for a in out] == list(range(9))


def test_a_consumer_stopping_early_leaves_no_worker():
    gen = ordered_chunks(functools.partial(np.full, 1 << 16), 2)             # unbounded
    assert int(next(gen)[0]) == 0
    gen.close()
    assert not mp.active_children()


def test_interrupted_survives_pickling():
    e = pickle.loads(pickle.dumps(interrupt.Interrupted(signal.SIGTERM)))
    assert isinstance(e, interrupt.Interrupted) and e.signum == signal.SIGTERM


@pytest.fixture
def worker_state(monkeypatch):
    """This process as a pool worker: its SIGTERM handler and stop flags, restored afterwards."""
    monkeypatch.setattr(pool, "_stopping", False)
    monkeypatch.setattr(pool, "_in_chunk", False)
    previous = signal.signal(signal.SIGTERM, pool._on_sigterm)
    yield
    signal.signal(signal.SIGTERM, previous)


def _signal_self_then_sleep(c):
    os.kill(os.getpid(), signal.SIGTERM)
    for _ in range(300):                             # the handler raises at the next bytecode
        time.sleep(0.1)
    return c


def test_sigterm_ends_the_running_chunk_once(worker_state):
    t0 = time.monotonic()
    with pytest.raises(interrupt.Interrupted):
        pool._guarded(_signal_self_then_sleep, 0)
    assert time.monotonic() - t0 < 10
    assert pool._stopping and not pool._in_chunk
    with pytest.raises(interrupt.Interrupted):       # and every later chunk is refused before it starts
        pool._guarded(lambda c: c, 1)


def test_sigterm_outside_a_chunk_is_only_noted(worker_state):
    os.kill(os.getpid(), signal.SIGTERM)             # as if sending a result: nothing may raise there
    time.sleep(0.1)
    assert pool._stopping
    with pytest.raises(interrupt.Interrupted):
        pool._guarded(lambda c: c, 0)
    os.kill(os.getpid(), signal.SIGTERM)             # a second one does not raise either


def test_an_idle_worker_outlives_sigterm_and_refuses_new_chunks():
    """A real worker: SIGTERM while it waits for work (the state it is in while sending, too) does not end it;
    the next chunk it is given fails at once, and the pool shuts down cleanly."""
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=pool._worker_init,
                             initargs=(None, ())) as ex:
        chunk = functools.partial(pool._guarded, int)
        assert ex.submit(chunk, 3).result(timeout=120) == 3
        (pid, proc), = ex._processes.items()
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + 60
        while True:                                  # until the worker has run its handler (no sleep race)
            try:
                assert ex.submit(chunk, 7).result(timeout=120) == 7
            except interrupt.Interrupted:
                break
            assert time.monotonic() < deadline, "the worker never took the signal"
            time.sleep(0.05)
        assert proc.is_alive() and list(ex._processes) == [pid]
