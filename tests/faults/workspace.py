"""The survey's workspace: tiny Shapes data, one-epoch run folders, and broken copies of each.

Everything that needs tensor work runs in ``python -m actionbind`` subprocesses, so that the survey's own process
stays free of thread pools and can fork its cases.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[2]
TINY = ("--model.hidden", "32", "--model.cnn-hidden", "8", "--model.value-dim", "16", "--batch-size", "32",
        "--fit-check", "64", "--precision", "fp32", "--threads", "1")
"""Flags that make a Shapes training of one epoch on 6 episodes take seconds."""


def program_env() -> dict[str, str]:
    """The environment of the survey's programs: this checkout's package first on the path."""
    return {**os.environ, "PYTHONPATH": str(REPO / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}


def cli(ws: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    """``actionbind ARGS`` as a program in ``ws``."""
    done = subprocess.run([sys.executable, "-m", "actionbind", *args], cwd=ws, capture_output=True, text=True,
                          env=program_env(), timeout=900)
    if check and done.returncode:
        raise RuntimeError(f"actionbind {' '.join(args)} failed: {done.stderr[-2000:]}")
    return done


class Planted:
    """Unpickling this runs a shell command: the payload of a crafted trainer state."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def variant(src: Path, dst: Path, edit) -> None:
    """A copy of the data file ``src`` at ``dst``, changed in place by ``edit(h5py_file)``."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)


def set_action(value):
    """An edit that sets the fourth action of the first episode to ``value``."""
    def edit(f):
        a = f["actions"][()]
        a[0, 3] = value
        f["actions"][...] = a
    return edit


def nan_state_id(f):
    """Make one entry of the state ids (positions) NaN."""
    pos = f["positions"][()].astype(np.float32)
    pos[1, 2, 0, 0] = np.nan
    del f["positions"]
    f["positions"] = pos


def no_episodes(f):
    """Empty every dataset: a file of zero episodes."""
    for k in list(f):
        empty = f[k][:0]
        del f[k]
        f[k] = empty
    f.attrs["episodes"] = 0


def _data(ws: Path) -> None:
    d = ws / "data"
    d.mkdir(parents=True, exist_ok=True)
    cli(ws, "collect", "shapes-train-small", "--episodes", "6", "--out", "data/train.h5")
    cli(ws, "collect", "shapes-eval-small", "--episodes", "40", "--out", "data/eval.h5")
    tr, ev = d / "train.h5", d / "eval.h5"
    (d / "junk.h5").write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    (d / "zero-bytes.h5").write_bytes(b"")
    (d / "truncated.h5").write_bytes(tr.read_bytes()[: tr.stat().st_size // 2])
    (d / "a-folder.h5").mkdir(exist_ok=True)
    (d / "text.h5").write_text("episodes,frames\n1,2\n")
    variant(tr, d / "action25.h5", set_action(25))
    variant(ev, d / "action-1.h5", set_action(-1))
    variant(ev, d / "nan-ids.h5", nan_state_id)
    variant(tr, d / "no-episodes.h5", no_episodes)
    variant(tr, d / "v99.h5", lambda f: f.attrs.__setitem__("format_version", 99))
    variant(ev, d / "episodes7.h5", lambda f: f.attrs.__setitem__("episodes", 7))
    variant(ev, d / "no-actions.h5", lambda f: f.__delitem__("actions"))
    variant(ev, d / "other-format.h5", lambda f: f.attrs.__setitem__("format", "someone-else"))
    with h5py.File(d / "foreign.h5", "w") as f:              # a valid HDF5 file of no actionbind format
        f["x"] = np.zeros(3)


def _runs(ws: Path) -> None:
    r = ws / "runs"
    cli(ws, "train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "data/eval.h5", "--epochs", "1",
        "--out-dir", "runs", "--run-name", "tiny", *TINY)
    tiny = r / "tiny"
    for name in ("crafted", "crafted-legacy", "truncated", "no-config", "bad-config", "no-state", "bad-latest",
                 "no-weights", "swapped", "resumable", "ro"):
        shutil.copytree(tiny, r / name, symlinks=True)
    for name in ("crafted", "crafted-legacy", "truncated", "bad-latest", "no-state", "swapped", "resumable"):
        _unfinished(r / name)               # one of two epochs done: a resume loads the checkpoint
    epoch = sorted((r / "crafted" / "checkpoint").glob("epoch-*"))[-1].name
    (r / "crafted" / "checkpoint" / epoch / "trainer_state.pt").write_bytes(
        pickle.dumps(Planted(ws / "PWNED-1")))
    legacy = r / "crafted-legacy"
    shutil.rmtree(legacy / "checkpoint")
    (legacy / "trainer_state.pt").write_bytes(pickle.dumps(Planted(ws / "PWNED-2")))
    for name in ("model.safetensors", "last.safetensors"):
        p = r / "truncated" / name
        data = p.read_bytes()
        p.unlink()                                           # a hard link: break it before truncating
        p.write_bytes(data[: len(data) // 3])
    for p in (r / "truncated" / "checkpoint" / epoch).glob("*.safetensors"):
        data = p.read_bytes()
        p.unlink()
        p.write_bytes(data[: len(data) // 3])
    (r / "no-config" / "config.json").unlink()
    (r / "bad-config" / "config.json").write_text('{"epochs": "many", ')
    shutil.rmtree(r / "no-state" / "checkpoint")
    (r / "bad-latest" / "checkpoint" / "LATEST").write_text("epoch-999999\n")
    for p in (r / "no-weights").glob("*.safetensors"):
        p.unlink()
    shutil.rmtree(r / "no-weights" / "checkpoint")
    sw = r / "swapped" / "checkpoint" / epoch
    a, b = (sw / "model.safetensors").read_bytes(), (sw / "trainer_state.pt").read_bytes()
    (sw / "model.safetensors").unlink()
    (sw / "trainer_state.pt").unlink()
    (sw / "model.safetensors").write_bytes(b)
    (sw / "trainer_state.pt").write_bytes(a)


def _unfinished(run: Path) -> None:
    """Make a finished one-epoch run one of two epochs (its config asks for two)."""
    config = json.loads((run / "config.json").read_text())
    config["epochs"] = 2
    (run / "config.json").write_text(json.dumps(config, indent=2))


def _results(ws: Path) -> None:
    good = ws / "results"
    shutil.copytree(REPO / "results", good, ignore=shutil.ignore_patterns(".seed*.lock"))
    record = json.loads((good / "shapes-hard" / "seed0.json").read_text())

    def bad(name: str, row: str, file: str, rec) -> None:
        d = ws / f"results-{name}" / row
        d.mkdir(parents=True, exist_ok=True)
        (d / file).write_text(rec if isinstance(rec, str) else json.dumps(rec))

    bad("no-eval", "shapes-hard", "seed0.json", {k: v for k, v in record.items() if k != "eval"})
    bad("no-seed", "shapes-hard", "seed0.json", {k: v for k, v in record.items() if k != "seed"})
    bad("string-metric", "shapes-hard", "seed0.json", _edit_metric(record, "a lot"))
    bad("nan-metric", "shapes-hard", "seed0.json", _edit_metric(record, float("nan")))
    bad("wrong-seed", "shapes-hard", "seed3.json", record)
    bad("wrong-row", "shapes-soft", "seed0.json", record)
    bad("not-json", "shapes-hard", "seed0.json", "{ this is not json")
    bad("empty-file", "shapes-hard", "seed0.json", "")
    bad("a-list", "shapes-hard", "seed0.json", [1, 2, 3])
    bad("bad-name", "shapes-hard", "best.json", record)
    two = ws / "results-mixed-protocol" / "shapes-hard"
    two.mkdir(parents=True)
    (two / "seed0.json").write_text(json.dumps(record))
    other = json.loads(json.dumps(record))
    other["seed"] = 1
    other["config"]["lr"] = 0.1
    (two / "seed1.json").write_text(json.dumps(other))
    (ws / "results-empty").mkdir()
    (ws / "README-nomarkers.md").write_text("# A README without the results markers\n")


def _edit_metric(record: dict, value) -> dict:
    rec = json.loads(json.dumps(record))
    rec["eval"]["horizons"]["1"]["hits@1"] = value
    return rec


def prepare(ws: Path) -> Path:
    """Fill ``ws`` with the survey's data, run folders, result stores and empty folders to make read-only."""
    ws.mkdir(parents=True, exist_ok=True)
    for name in ("ro", "out"):
        (ws / name).mkdir(exist_ok=True)
    _data(ws)
    _runs(ws)
    _results(ws)
    return ws
