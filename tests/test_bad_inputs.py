"""Failures of the machine and bad files: each is one line on stderr, a non-zero exit, no traceback and no
partial file (issue 58): a full disk or a file-size limit while collecting, a read-only folder, a lock file of
another format, truncated weights, data files whose contents break their format, out-of-range options.

The CLI runs in this process (``actionbind.cli.main``) except where the failure needs its own process (a
file-size limit, a closed pipe, a crash at exit).
"""

import errno
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from actionbind import cli, presets, runs, zoo
from actionbind.cli import main
from actionbind.data import partial_file
from actionbind.data.checks import warn_held_out_split, warn_training_split
from actionbind.data.collect import collect_gridworld
from actionbind.errors import ActionbindError, ActionbindWarning
from actionbind.models import build_model
from tests.faults.workspace import nan_state_id, no_episodes, set_action, variant

PROGRESS = re.compile(r"^[\w/ .-]+: \d+(/\d+)? [\w ]+( \(\d+%\))?, \d+ s, ")
"""A plain progress line (``collect ...: 5/5 episodes (100%), 0 s, ...``), which may precede an error."""


def one_line(err: str) -> str:
    """The single error line of ``err`` (progress lines aside); fails on a traceback or more lines."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip() and not PROGRESS.match(line)]
    assert len(lines) == 1, err
    return lines[0]


def run_cli(args, cwd, limit_bytes=None, timeout=900):
    """``actionbind ARGS`` in a fresh interpreter, under a file-size limit when given (SIGXFSZ ignored, so
    a write past it fails with EFBIG as on a full disk)."""
    limit = ("    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
             f"    resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes}))\n") if limit_bytes else ""
    code = ("import resource, signal, sys\n"
            "if __name__ == '__main__':\n"
            f"{limit}"
            "    from actionbind.cli import main\n"
            "    sys.exit(main(sys.argv[1:]))\n")
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture(scope="module")
def eval_size(tmp_path_factory):
    """The size of the file `collect shapes-eval --episodes 5` writes."""
    path = tmp_path_factory.mktemp("size") / "x.h5"
    collect_gridworld("actionbind/ShapesEval-v0", path, 5, 2, progress=False)
    return path.stat().st_size


def test_a_file_size_limit_in_collect_is_one_line_and_no_partial(eval_size, tmp_path):
    # the frames fit but the chunk caches and metadata, flushed when the file closes, do not: HDF5 used to
    # crash the interpreter at exit then (SIGSEGV) and leave x.h5.partial behind (a write failing earlier is
    # the full-disk test's, in this process)
    r = run_cli(["collect", "shapes-eval", "--episodes", "5", "--out", "out/x.h5"], tmp_path, eval_size - 500)
    assert r.returncode == 1, r.stderr
    assert one_line(r.stderr) == ("actionbind collect: error: cannot write out/x.h5 (File too large): no file was "
                                  "written; raise the file-size limit (ulimit -f) and rerun")
    assert leftovers(tmp_path / "out") == []


def test_a_full_disk_in_collect_is_one_line_and_no_partial(tmp_path, monkeypatch, capsys):
    class FullDisk:
        """A file on a disk that fills after 64 KiB."""

        def __init__(self, raw):
            self.raw, self.room = raw, 64 << 10

        def write(self, buf):
            if len(buf) > self.room:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.room -= len(buf)
            return self.raw.write(buf)

        def __getattr__(self, name):
            return getattr(self.raw, name)

    init = partial_file._WriteSink.__init__

    def full_disk_init(self, path):
        init(self, path)
        self._raw = FullDisk(self._raw)

    monkeypatch.setattr(partial_file._WriteSink, "__init__", full_disk_init)
    monkeypatch.chdir(tmp_path)
    assert main(["collect", "shapes-eval", "--episodes", "30", "--out", "out/x.h5"]) == 1
    assert one_line(capsys.readouterr().err) == (
        "actionbind collect: error: cannot write out/x.h5 (No space left on device): no file was written; free "
        "space on its disk and rerun")
    assert leftovers(tmp_path / "out") == []


# -- a work folder: small data files, their broken variants, and a run folder of untrained weights ------------

@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    ev, tr = d / "data/eval.h5", d / "data/train.h5"
    collect_gridworld("actionbind/ShapesEval-v0", ev, 12, 2, progress=False)
    collect_gridworld("actionbind/ShapesTrain-v0", tr, 2, 1, progress=False)
    variant(tr, d / "data/action25.h5", set_action(25))
    variant(ev, d / "data/action-1.h5", set_action(-1))
    variant(ev, d / "data/nan-ids.h5", nan_state_id)
    variant(tr, d / "data/empty.h5", no_episodes)
    variant(tr, d / "data/v99.h5", lambda f: f.attrs.__setitem__("format_version", 99))
    variant(ev, d / "data/episodes7.h5", lambda f: f.attrs.__setitem__("episodes", 7))
    base = presets.get(presets.TRAIN, "shapes-hard", "train")
    cfg = replace(base, train_data="data/train.h5", eval_data=("data/eval.h5",), epochs=1, batch_size=300,
                  precision="fp32", model=replace(base.model, hidden=8))
    run = d / "runs/r"                         # evaluations need weights, not trained ones
    run.mkdir(parents=True)
    runs.save_config(run, cfg, "shapes-hard")
    runs.save_weights(build_model(cfg).state_dict(), run / "model.safetensors")
    return d


@pytest.fixture
def here(work, tmp_path, monkeypatch):
    """A copy of the work folder, the current folder for the test."""
    w = Path(shutil.copytree(work, tmp_path / "w"))
    monkeypatch.chdir(w)
    return w


def snapshot(root: Path) -> dict[str, tuple[int, int] | str]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


TRAIN = ["train", "shapes-hard", "--eval-data", "", "--model.hidden", "8", "--epochs", "1", "--precision", "fp32",
         "--kernels", "eager"]

CASES = [
    (TRAIN + ["--train-data", "data/action25.h5"], "train data data/action25.h5: dataset actions holds 25 at "
     "episode 0, step 3 (1 of 200 actions); expected 0..19 (num_actions 20)"),
    (["eval", "runs/r", "--no-save", "--data", "data/action-1.h5"], "eval data data/action-1.h5: dataset actions "
     "holds -1 at episode 0, step 3 (1 of 120 actions); expected 0..19 (num_actions 20)"),
    (["eval", "runs/r", "--no-save", "--data", "data/nan-ids.h5"], "data/nan-ids.h5: dataset positions (the state "
     "ids) holds NaN or inf at episode 1, step 2 (1 of 132 states); expected finite values"),
    (["ceiling", "data/nan-ids.h5", "--keep", "0"], "data/nan-ids.h5: dataset positions (the state ids) holds NaN "
     "or inf at episode 1, step 2 (1 of 132 states); expected finite values"),
    (TRAIN + ["--train-data", "data/empty.h5"], "data/empty.h5 holds no episodes (frames (0, 101, 50, 50, 3)): "
     "collect it with --episodes 1 or more"),
    (TRAIN + ["--train-data", "data/v99.h5"], "data/v99.h5: attribute format_version is 99, but this actionbind "
     "reads actionbind-episodes files of format_version 1 only"),
    (["eval", "runs/r", "--no-save", "--data", "data/episodes7.h5"], "data/episodes7.h5: attribute episodes is 7 "
     "but its arrays hold 12 episodes (frames (12, 11, 50, 50, 3)); collect the file again"),
    (TRAIN + ["--train-data", "data/train.h5", "--run-name", "x" * 300], "--run-name must be at most 255 bytes "
     "long (the longest file name of most file systems), got 300"),
    (["eval", "runs/r", "--negatives", "100000"], "--negatives 100000: data/eval.h5 holds 12 episodes, so a target "
     "has at most 11 negatives (0: all of them)"),
    (["eval", "runs/r", "--negatives", "12"], "--negatives 12: data/eval.h5 holds 12 episodes, so a target has at "
     "most 11 negatives (0: all of them)"),
]


@pytest.mark.parametrize("args,message", CASES, ids=[" ".join(c[0])[-40:] for c in CASES])
def test_a_bad_file_or_option_is_one_line_and_changes_nothing(here, capsys, args, message):
    before = snapshot(here)
    assert main(args) == 1
    assert one_line(capsys.readouterr().err) == f"actionbind {args[0]}: error: {message}"
    assert snapshot(here) == before            # no run folder, no lock, no results


def test_an_evaluation_split_as_train_data_is_a_warning_and_training_goes_on(here, capsys):
    args = TRAIN + ["--train-data", "data/eval.h5", "--max-train-episodes", "1", "--run-name", "r2", "--fit-check", "0",
                    "--batch-size", "8"]
    assert main(args) == 0
    assert one_line(capsys.readouterr().err) == (
        "actionbind train: warning: train data data/eval.h5 is an evaluation split (attribute env_id = "
        "'actionbind/ShapesEval-v0'); training goes on, but evaluating the model on these episodes will score "
        "episodes it has seen")
    assert (here / "runs/r2/model.safetensors").exists()


@pytest.mark.parametrize("attrs,mark", [({"split": "test", "env_id": "ALE/Pong-v5"}, "split = 'test'"),
                                        ({"kind": "demos", "env_id": "actionbind/PickPlace-v0"}, "kind = 'demos'")])
def test_the_other_evaluation_splits_are_recognised(attrs, mark):
    """Atari's and pick and place's held-out splits are marked by attributes, not env ids."""
    with pytest.warns(ActionbindWarning, match=f"is an evaluation split \\(attribute {mark}\\)"):
        warn_held_out_split("d.h5", attrs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_held_out_split("d.h5", {**attrs, "split": "train", "kind": "train"})


@pytest.mark.parametrize("attrs,mark", [({"split": "train", "env_id": "ALE/Pong-v5"}, "split = 'train'"),
                                        ({"kind": "train", "env_id": "actionbind/PickPlace-v0"}, "kind = 'train'"),
                                        ({"env_id": "actionbind/ShapesTrain-v0"}, "env_id = 'actionbind/ShapesTrain")])
def test_a_training_split_given_as_eval_data_is_a_warning(attrs, mark):
    with pytest.warns(ActionbindWarning, match=f"is a training split \\(attribute {mark}"):
        warn_training_split("d.h5", attrs)


def test_a_batch_larger_than_the_training_set_is_a_warning(here, capsys):
    args = TRAIN + ["--train-data", "data/train.h5", "--run-name", "r3", "--fit-check", "0", "--batch-size", "100000"]
    assert main(args) == 0
    line = one_line(capsys.readouterr().err)
    assert line.startswith("actionbind train: warning: --batch-size 100000 is larger than the ") and \
        line.endswith("training transitions of data/train.h5: every epoch is one step over all of them")


# -- locks ----------------------------------------------------------------------------------------------------

def test_a_lock_on_a_read_only_disk_is_one_line(here, monkeypatch, capsys):
    real_open = os.open

    def read_only(path, flags, *args):
        if str(path).endswith(".lock") and flags & os.O_CREAT:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", read_only)
    before = snapshot(here)
    assert main(["eval", "runs/r", "--negatives", "5"]) == 1
    assert one_line(capsys.readouterr().err) == (
        "actionbind eval: error: run folder runs/r (`actionbind eval --no-save` reads it without writing): cannot "
        "create its lock file runs/r/.lock (Read-only file system)")
    assert snapshot(here) == before


def test_an_output_folder_on_a_read_only_disk_is_refused_before_the_work(here, monkeypatch, capsys):
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == Path("ro") else real_access(p, mode))
    (here / "ro").mkdir()
    before = snapshot(here)
    for args in (["collect", "shapes-eval", "--episodes", "2", "--out", "ro/x.h5"],
                 ["eval", "runs/r", "--no-save", "--embeddings", "ro/e.npz"]):
        assert main(args) == 1
        assert one_line(capsys.readouterr().err).endswith(f"error: cannot write output {args[-1]}: its folder ro is "
                                                          "not writable (permission denied)")
    assert snapshot(here) == before


def test_a_full_disk_when_the_embeddings_are_written_leaves_no_partial_file(here, monkeypatch, capsys):
    def half_then_full(file, **arrays):
        file.write(b"PK" * 1000)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez_compressed", half_then_full)
    assert main(["eval", "runs/r", "--no-save", "--negatives", "5", "--no-correlation", "--horizons", "1",
                 "--embeddings", "out/e.npz"]) == 1
    err = one_line(capsys.readouterr().err)
    assert err == "actionbind eval: error: cannot write out/e.npz (No space left on device)"
    assert leftovers(here / "out") == []


@pytest.mark.parametrize("content", ["123", "[1, 2]", "\"x\"", "\xff\xfe"])
def test_a_lock_file_of_another_format_is_taken_over_as_stale(tmp_path, content):
    lock = tmp_path / ".lock"
    dead = subprocess.Popen(["true"])
    dead.wait()
    lock.write_text(content.replace("123", str(dead.pid)), encoding="latin-1")   # a bare pid, JSON of no owner
    with runs.Lock(lock, "run folder x"):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert not lock.exists()


def test_a_lock_file_holding_a_live_pid_blocks(here, capsys):
    owner = subprocess.Popen(["sleep", "60"])
    try:
        (here / "runs/r/.lock").write_text(str(owner.pid))
        before = snapshot(here)
        assert main(["eval", "runs/r"]) == 1
        assert one_line(capsys.readouterr().err) == (
            f"actionbind eval: error: run folder runs/r (`actionbind eval --no-save` reads it without writing) is in "
            f"use by process {owner.pid} on {socket.gethostname()} (since an unknown time; the lock file holds only "
            "its pid); wait for it or stop it")
        assert snapshot(here) == before
    finally:
        owner.kill()
        owner.wait()


# -- weights ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("damage,message", [
    ("truncate", "runs/r/model.safetensors: not a readable safetensors file (Error while deserializing header: "
                 "incomplete metadata, file not fully covered)"),
    ("empty", "runs/r/model.safetensors: not a readable safetensors file (Error while deserializing header: header "
              "too small)"),
    ("remove", "runs/r/model.safetensors not found: the run has not finished an epoch yet"),
    ("folder", "runs/r/model.safetensors is a folder, not a weights file"),
])
def test_damaged_weights_are_one_line_naming_the_file(here, capsys, damage, message):
    path = here / "runs/r/model.safetensors"
    data = path.read_bytes()
    path.unlink()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "folder":
        path.mkdir()
    assert main(["eval", "runs/r", "--no-save"]) == 1
    assert one_line(capsys.readouterr().err) == f"actionbind eval: error: {message}"
    with pytest.raises(ActionbindError, match="model.safetensors"):           # the zoo's export reads it too
        zoo.export(here / "runs/r", here / "zoo/r/seed0.safetensors", row="r", seed=0, preset="shapes-hard")
    assert not (here / "zoo").exists()


def test_an_os_error_without_a_file_name_is_shown_as_its_message(monkeypatch, capsys):
    # safetensors raises FileNotFoundError("No such file or directory: PATH"), whose strerror and filename are None
    def missing(args):
        raise FileNotFoundError("No such file or directory: zoo/x/seed0.safetensors")

    monkeypatch.setitem(cli.VERBS, "presets", missing)
    assert main(["presets"]) == 1
    assert one_line(capsys.readouterr().err) == ("actionbind presets: error: No such file or directory: "
                                                 "zoo/x/seed0.safetensors")


# -- the command line -------------------------------------------------------------------------------------------

def test_a_closed_pipe_is_a_quiet_exit(tmp_path):
    read, write = os.pipe()
    os.close(read)                             # `actionbind --help | head -1`, once head has gone
    try:
        r = subprocess.run([sys.executable, "-m", "actionbind", "--help"], stdout=write, stderr=subprocess.PIPE,
                           text=True, timeout=600)
    finally:
        os.close(write)
    assert r.returncode == 1 and r.stderr == ""


def test_a_dry_run_names_the_missing_data_of_a_job(here, capsys):
    assert main(["sweep", "shapes-hard", "--seeds", "0", "--dry-run", "--out", "sw", "--eval-data",
                 "data/nowhere.h5"]) == 0
    out = capsys.readouterr().out
    assert ("new (data missing: data/shapes-train.h5, data/nowhere.h5; run `actionbind collect shapes-train`, or "
            "sweep with --collect; no collect preset writes data/nowhere.h5)") in out, out
    assert not (here / "sw").exists()
