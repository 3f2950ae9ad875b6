"""Ctrl-C (SIGINT) and kill (SIGTERM) during collect, train and eval: exit 130 / 143, no final file written
half, a line saying how to go on. Deterministic: each signal is sent only once the process has provably
started the work it interrupts, and the process stops at its next check point whatever it was doing."""

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest

from actionbind import presets
from actionbind.train import train


def start(args, cwd):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    p = subprocess.Popen([sys.executable, "-m", "actionbind.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    err: list[str] = []
    # os.read returns what has been written so far (a progress line is shorter than a fixed-size read)
    fd = p.stderr.fileno()
    chunks = iter(lambda: os.read(fd, 4096), b"")
    threading.Thread(target=lambda: err.extend(b.decode(errors="replace") for b in chunks), daemon=True).start()
    return p, err


def wait_for(cond, what, timeout=300):
    deadline = time.time() + timeout
    while not cond():
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def finish(p, err, timeout=300):
    p.wait(timeout=timeout)
    time.sleep(0.2)                                      # let the reader thread take the last bytes
    return "".join(err)


@pytest.mark.parametrize("sig,code,workers", [(signal.SIGINT, 130, "1"), (signal.SIGTERM, 143, "2")])
def test_interrupted_collection_writes_no_file(tmp_path, sig, code, workers):
    p, err = start(["collect", "shapes-train", "--episodes", "20000", "--workers", workers, "--out", "data/big.h5"],
                   tmp_path)
    partial = tmp_path / "data/big.h5.partial"
    wait_for(lambda: partial.exists() and partial.stat().st_size > 1_000_000 or p.poll() is not None,
             "episodes in the partial file")
    assert p.poll() is None, "".join(err)
    p.send_signal(sig)
    out = finish(p, err)
    assert p.returncode == code, out
    assert f"interrupted by {signal.Signals(sig).name}" in out and "rerun the same command" in out
    assert not (tmp_path / "data/big.h5").exists() and not partial.exists()
    assert not (tmp_path / "data/big.h5.lock").exists()


def test_interrupted_parallel_collection_stops_its_running_chunks(tmp_path):
    """A pick-and-place chunk takes a minute or more: a signal ends the workers' running chunks at once instead
    of waiting for them, and the finished-chunk folder holds no partial file."""
    pytest.importorskip("pybullet")
    p, err = start(["collect", "pickplace-train-small", "--transitions", "100000", "--workers", "2",
                    "--out", "data/pp.h5"], tmp_path)
    wait_for(lambda: "".join(err).count("pybullet build time") >= 2 or p.poll() is not None,
             "both workers importing the simulator")
    time.sleep(2)                                        # into their first chunks (32 attempts each)
    assert p.poll() is None, "".join(err)
    t0 = time.time()
    p.send_signal(signal.SIGTERM)
    out = finish(p, err)
    assert p.returncode == 143, out
    assert time.time() - t0 < 30, "waited for the running chunks"
    assert "rerun the same command" in out and not (tmp_path / "data/pp.h5").exists()
    parts = tmp_path / "data/pp.h5.parts"
    assert not list(parts.glob("chunk-*.h5")) and not (tmp_path / "data/pp.h5.lock").exists()


@pytest.fixture
def tiny_run_args(shapes_data):
    return ["train", "shapes-hard", "--train-data", shapes_data[0], "--eval-data", "", "--epochs", "50",
            "--batch-size", "20", "--model.hidden", "32", "--precision", "fp32", "--run-name", "r"]


def test_interrupted_training_is_resumable(tmp_path, tiny_run_args):
    p, err = start(tiny_run_args, tmp_path)
    metrics = tmp_path / "runs/r/metrics.jsonl"
    wait_for(lambda: metrics.exists() and metrics.read_text().count("\n") >= 1 or p.poll() is not None,
             "a finished epoch")
    assert p.poll() is None, "".join(err)
    p.send_signal(signal.SIGTERM)
    out = finish(p, err)
    assert p.returncode == 143, out
    assert "actionbind train --resume runs/r" in out
    assert (tmp_path / "runs/r/checkpoint/LATEST").exists() and not (tmp_path / "runs/r/.lock").exists()


def test_interrupted_training_before_its_first_epoch_leaves_no_folder(tmp_path, tiny_run_args):
    args = tiny_run_args[:]
    args[args.index("--batch-size") + 1] = "2"          # 300 steps in the first epoch
    p, err = start(args, tmp_path)
    wait_for(lambda: "step" in "".join(err) or p.poll() is not None, "the first training steps")
    assert p.poll() is None, "".join(err)
    p.send_signal(signal.SIGINT)
    out = finish(p, err)
    assert p.returncode == 130 and "no epoch had finished" in out, out
    assert not (tmp_path / "runs/r").exists()


def test_interrupted_evaluation_changes_nothing(tmp_path, shapes_data):
    from actionbind.data.collect import collect_gridworld

    ev = collect_gridworld("actionbind/ShapesEval-v0", tmp_path / "eval.h5", 3000, 5, progress=False)["path"]
    cfg = replace(presets.get(presets.TRAIN, "shapes-hard", "train"), train_data=shapes_data[0], eval_data="",
                  epochs=1, batch_size=300, precision="fp32", out_dir=str(tmp_path / "runs"), run_name="r")
    run = train(cfg, progress=False)
    before = (run / "metrics.jsonl").read_text()
    p, err = start(["eval", str(run), "--data", str(ev)], tmp_path)
    wait_for(lambda: "encode" in "".join(err) or p.poll() is not None, "the evaluation's progress bar")
    assert p.poll() is None, "".join(err)
    p.send_signal(signal.SIGINT)
    out = finish(p, err)
    assert p.returncode == 130 and "interrupted by SIGINT" in out, out
    assert not (run / "eval.json").exists() and (run / "metrics.jsonl").read_text() == before


def _spawned_children(pid):
    """Processes whose parent is ``pid`` and that multiprocessing spawned (not its resource tracker)."""
    out = []
    for p in os.listdir("/proc"):
        try:
            if (p.isdigit() and open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[1] == str(pid)
                    and b"spawn_main" in open(f"/proc/{p}/cmdline", "rb").read()):
                out.append(int(p))
        except OSError:
            pass
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("workers", ["1", "2"])
def test_collector_killed_with_9_leaves_no_helper_process(tmp_path, workers):
    """The progress queue's server process and the workers of a pick-and-place collection end with the
    collector, even under kill -9 (the queue server used to be orphaned for good)."""
    pytest.importorskip("pybullet")
    p, err = start(["collect", "pickplace-train-small", "--transitions", "100000", "--workers", workers,
                    "--out", "data/pp.h5"], tmp_path)
    wait_for(lambda: "pybullet build time" in "".join(err) or p.poll() is not None, "the first chunk")
    helpers = _spawned_children(p.pid)                   # the queue server (up before the chunks) and workers
    assert len(helpers) == 1 + (workers == "2") * 2, helpers
    assert p.poll() is None and helpers, "".join(err)
    p.kill()
    p.wait(timeout=60)
    wait_for(lambda: not any(os.path.exists(f"/proc/{h}") and open(f"/proc/{h}/stat").read().split()[2] != "Z"
                             for h in helpers), "the helper processes to end", timeout=60)
