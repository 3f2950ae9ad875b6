"""The Ray backend of a sweep: each job a Ray task with its CPU/GPU request, on a local Ray instance or a
cluster, with a malformed or silent ``--address`` refused in one line before Ray's own minutes of retries."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from actionbind import interrupt
from actionbind.errors import ActionbindError
from actionbind.sweep.jobs import finish_job, log_event, run_job
from actionbind.sweep.plan import SweepConfig


_RAY_ADDRESS = re.compile(r"^(?:ray://)?(?P<host>[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\])"
                          r":(?P<port>[0-9]{1,5})$")


def check_ray_address(address: str) -> None:
    """Refuse a malformed ``--address`` before Ray starts: empty, ``auto``, or ``[ray://]HOST:PORT`` with a port
    in 1..65535."""
    if address in ("", "auto"):
        return
    m = _RAY_ADDRESS.match(address)
    if not m or not 1 <= int(m.group("port")) <= 65535:
        raise ActionbindError(f"--address {address!r} is not a Ray address (expected auto, HOST:PORT or "
                              "ray://HOST:PORT with a port in 1..65535)")


def reach_ray(address: str, timeout: float) -> None:
    """Fail fast, in one line, when nothing answers at a Ray ``[ray://]HOST:PORT`` (Ray itself retries for
    minutes): a TCP connection to it must open within ``timeout`` seconds. ``auto`` and empty are left to Ray."""
    import socket

    m = _RAY_ADDRESS.match(address)
    if not m:
        return
    host = m.group("host").strip("[]")
    try:
        socket.create_connection((host, int(m.group("port"))), timeout=timeout).close()
    except socket.gaierror as e:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: unknown host {host!r} "
                              f"({e.strerror})") from None
    except TimeoutError:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: no answer within {timeout:g} s "
                              "(--connect-timeout)") from None
    except OSError as e:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: {e.strerror or e}") from None


def join_ray(ray, address: str, timeout: float) -> None:
    """``ray.init`` for ``address``; joining an existing cluster gives up after ``timeout`` seconds (Ray itself
    keeps retrying a peer that accepts connections but is no Ray head). It runs in a helper thread so the wait
    is bounded; Ray then leaves signals to this process's own handlers."""
    if not address:
        ray.init(log_to_driver=False)                       # a local instance: nothing to wait for
        return
    import threading

    outcome: dict[str, BaseException | None] = {}

    def connect() -> None:
        try:
            ray.init(address=address, log_to_driver=False)
            outcome["error"] = None
        except BaseException as e:  # noqa: BLE001 -- handed to the caller's thread
            outcome["error"] = e

    thread = threading.Thread(target=connect, name="ray-connect", daemon=True)
    thread.start()
    thread.join(timeout)
    if "error" not in outcome:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: no Ray answer within {timeout:g} s "
                              "(--connect-timeout)")
    if outcome["error"] is not None:
        raise outcome["error"]


def run_ray(todo: list[dict[str, Any]], cfg: SweepConfig, sweep_dir: Path, deadline: float | None,
             bar) -> dict[str, str]:
    try:
        import ray
    except ImportError:
        raise ActionbindError("the ray backend needs Ray: pip install -e \".[ray]\"") from None
    if not ray.is_initialized():
        reach_ray(cfg.address, cfg.connect_timeout)
        try:
            join_ray(ray, cfg.address, cfg.connect_timeout)
        except ConnectionError as e:  # no cluster at the address, or its token authentication refused us
            where = f"the Ray cluster at {cfg.address}" if cfg.address else "a local Ray instance"
            raise ActionbindError(f"cannot join {where}: {str(e).strip().splitlines()[0]}") from None
    task = ray.remote(num_cpus=cfg.cpus_per_job, num_gpus=cfg.gpus_per_job, max_retries=0)(run_job)
    futures = {}
    for job in todo:
        spec = {"job": job, "cwd": os.getcwd(), "threads": cfg.cpus_per_job, "deadline": deadline,
                "progress": False, "zoo": cfg.zoo}
        futures[task.remote(spec)] = job
        log_event(sweep_dir, job=job["name"], event="start", backend="ray", cpus=cfg.cpus_per_job, gpus=cfg.gpus_per_job)
    states = {}
    try:
        while futures:
            interrupt.check()
            ready, _ = ray.wait(list(futures), num_returns=1, timeout=1.0)
            if not ready:
                continue
            job = futures.pop(ready[0])
            try:
                outcome = ray.get(ready[0])
            except Exception as e:  # noqa: BLE001 -- a task's error, reported like a local one
                outcome = {"status": "failed", "error": f"{type(e).__name__}: {str(e).splitlines()[0]}"}
            states[job["name"]] = finish_job(job, outcome, sweep_dir, cfg.results, bar)
    except KeyboardInterrupt:
        for f in futures:
            ray.cancel(f, force=True)
        raise
    return states
