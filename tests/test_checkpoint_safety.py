"""Nothing runs from a run folder's files, and a checkpoint is one commit: a failure while writing any of its
files leaves the previous one whole, and a resume refuses parts that do not belong together."""

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from actionbind import checkpoint, runs
from actionbind import train as train_mod
from actionbind.errors import ActionbindError
from test_train import tiny_cfg


class Planted:
    """Unpickling this runs a shell command: what a crafted trainer_state.pt would carry."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.fixture(scope="module")
def one_epoch(shapes_data, tmp_path_factory):
    cfg = tiny_cfg(shapes_data[0], tmp_path_factory.mktemp("ckpt"), epochs=1, run_name="r")
    return train_mod.train(cfg, preset="shapes-hard", progress=False)


@pytest.fixture
def finished(one_epoch, tmp_path):
    """A copy of a finished one-epoch run folder, this test's to change."""
    return Path(shutil.copytree(one_epoch, tmp_path / "r"))


@pytest.fixture(scope="module")
def two_epochs(one_epoch, tmp_path_factory):
    """The one-epoch run resumed to two epochs without a fault: what every recovered run must equal."""
    run = Path(shutil.copytree(one_epoch, tmp_path_factory.mktemp("ref") / "r"))
    _more_epochs(run)
    train_mod.train(None, resume=run, progress=False)
    return run


def _more_epochs(run_dir, epochs=2):
    path = run_dir / "config.json"
    cfg = json.loads(path.read_text())
    cfg["epochs"] = epochs
    path.write_text(json.dumps(cfg))


def _commit(run_dir):
    return checkpoint.latest(run_dir)


def _rewrite_manifest(folder):
    """Make the manifest agree with the files again, as someone crafting a checkpoint would."""
    path = folder / checkpoint.MANIFEST
    m = json.loads(path.read_text())
    for name in checkpoint.FILES:
        m["files"][name] = {"sha256": runs.file_sha256(folder / name), "bytes": (folder / name).stat().st_size}
    path.write_text(json.dumps(m))


def _same_weights(a, b):
    for name in ("last.safetensors", "model.safetensors"):
        wa, wb = load_file(str(a / name)), load_file(str(b / name))
        assert wa.keys() == wb.keys()
        assert all(torch.equal(wa[k], wb[k]) for k in wa), name


def _epochs_logged(run_dir):
    return [r["epoch"] for r in runs.read_jsonl(run_dir / "metrics.jsonl") if "epoch" in r]


def test_a_crafted_trainer_state_is_refused_and_runs_nothing(finished, tmp_path):
    marker = tmp_path / "pwned"
    folder = _commit(finished)
    state = torch.load(folder / "trainer_state.pt", weights_only=True)
    torch.save({**state, "epoch": Planted(marker)}, folder / "trainer_state.pt")
    _rewrite_manifest(folder)
    assert checkpoint.epochs_done(finished) == 1                             # what `sweep --dry-run` reads
    _more_epochs(finished)
    with pytest.raises(ActionbindError, match="refused"):
        train_mod.train(None, resume=finished, progress=False)
    assert not marker.exists()


def test_a_crafted_state_in_an_older_run_folder_is_refused(finished, tmp_path):
    """Run folders saved before the checkpoint folder kept trainer_state.pt at the top."""
    marker = tmp_path / "pwned"
    state = torch.load(_commit(finished) / "trainer_state.pt", weights_only=True)
    shutil.rmtree(finished / "checkpoint")
    torch.save({**state, "epoch": Planted(marker)}, finished / "trainer_state.pt")
    with pytest.raises(ActionbindError, match="refused"):
        checkpoint.epochs_done(finished)
    assert not marker.exists()


def test_an_older_run_folder_resumes_and_moves_to_the_checkpoint_layout(finished, two_epochs):
    folder = _commit(finished)
    state = torch.load(folder / "trainer_state.pt", weights_only=True)
    state["last_sha256"] = runs.file_sha256(folder / "last.safetensors")
    shutil.rmtree(finished / "checkpoint")
    torch.save(state, finished / "trainer_state.pt")
    assert checkpoint.epochs_done(finished) == 1
    _more_epochs(finished)
    train_mod.train(None, resume=finished, progress=False)
    assert checkpoint.epochs_done(finished) == 2 and not (finished / "trainer_state.pt").exists()
    _same_weights(finished, two_epochs)


def test_a_truncated_file_of_the_checkpoint_is_refused(finished):
    path = _commit(finished) / "trainer_state.pt"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    _more_epochs(finished)
    with pytest.raises(ActionbindError, match="damaged; refusing to resume"):
        train_mod.train(None, resume=finished, progress=False)


def test_weights_swapped_inside_a_checkpoint_are_refused(finished):
    path = _commit(finished) / "last.safetensors"
    w = load_file(str(path))
    save_file({k: v + 1 if v.is_floating_point() else v for k, v in w.items()}, str(path))
    _more_epochs(finished)
    with pytest.raises(ActionbindError, match="is not the file its manifest names"):
        train_mod.train(None, resume=finished, progress=False)


def test_a_pointer_to_a_missing_folder_is_refused(finished):
    (finished / "checkpoint/LATEST").write_text("epoch-000007\n")
    with pytest.raises(ActionbindError, match="not a checkpoint folder"):
        checkpoint.epochs_done(finished)


def test_a_missing_checkpoint_is_not_a_restart_at_epoch_0(finished):
    _more_epochs(finished)
    shutil.rmtree(finished / "checkpoint")
    lines = (finished / "metrics.jsonl").read_text()
    with pytest.raises(ActionbindError, match="logs 1 finished epochs: refusing to start the run again"):
        train_mod.train(None, resume=finished, progress=False)
    assert (finished / "metrics.jsonl").read_text() == lines                # no duplicated rows


def _writes_per_commit(run_dir, monkeypatch):
    """How many files one commit writes (counted on a throwaway copy)."""
    calls = []
    real = checkpoint._write_file
    monkeypatch.setattr(checkpoint, "_write_file", lambda path, data: (calls.append(path), real(path, data)))
    _more_epochs(run_dir)
    train_mod.train(None, resume=run_dir, progress=False)
    monkeypatch.setattr(checkpoint, "_write_file", real)
    return len(calls)


def test_a_writer_failing_at_each_file_leaves_the_previous_checkpoint_whole(finished, two_epochs, tmp_path,
                                                                            monkeypatch):
    n = _writes_per_commit(Path(shutil.copytree(finished, tmp_path / "count")), monkeypatch)
    assert n == len(checkpoint.FILES) + 2                                    # + manifest and pointer
    real = checkpoint._write_file
    for k in range(n):
        run = Path(shutil.copytree(finished, tmp_path / f"fail{k}"))
        _more_epochs(run)
        before = (run / "model.safetensors").read_bytes()
        calls = []

        def failing(path, data):
            calls.append(path)
            if len(calls) == k + 1:
                Path(path).write_bytes(data[:7])                             # a few bytes, then the disk is full
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            real(path, data)

        monkeypatch.setattr(checkpoint, "_write_file", failing)
        with pytest.raises(ActionbindError, match="cannot save the checkpoint of epoch 1 .*No space left.*epoch 0"):
            train_mod.train(None, resume=run, progress=False)
        monkeypatch.setattr(checkpoint, "_write_file", real)
        assert checkpoint.epochs_done(run) == 1, k
        assert not [p for p in (run / "checkpoint").iterdir() if p.name.startswith(".")], k  # no temporaries
        assert (run / "model.safetensors").read_bytes() == before and _epochs_logged(run) == [0], k
        train_mod.train(None, resume=run, progress=False)
        assert checkpoint.epochs_done(run) == 2 and _epochs_logged(run) == [0, 1], k
        _same_weights(run, two_epochs)


def test_a_stop_between_commit_and_log_line_is_repaired_on_resume(finished, monkeypatch):
    """Killed after the pointer moved but before metrics.jsonl got its row: the row comes from the manifest."""
    _more_epochs(finished, 3)
    monkeypatch.setattr(checkpoint, "_publish", lambda *a: (_ for _ in ()).throw(OSError(errno.EIO, "I/O error")))
    with pytest.raises(ActionbindError, match="cannot save the checkpoint of epoch 1"):
        train_mod.train(None, resume=finished, progress=False)
    monkeypatch.undo()
    assert checkpoint.epochs_done(finished) == 2 and _epochs_logged(finished) == [0]
    train_mod.train(None, resume=finished, progress=False)
    assert _epochs_logged(finished) == [0, 1, 2]


def test_rows_logged_past_the_checkpoint_are_dropped_on_resume(finished, two_epochs):
    _more_epochs(finished)
    runs.append_jsonl(finished / "metrics.jsonl", {"epoch": 1, "loss": 9.0})   # a row whose commit never landed
    train_mod.train(None, resume=finished, progress=False)
    rows = [r for r in runs.read_jsonl(finished / "metrics.jsonl") if "epoch" in r]
    assert [r["epoch"] for r in rows] == [0, 1] and rows[1]["loss"] != 9.0
    _same_weights(finished, two_epochs)


def test_a_full_disk_during_training_is_one_line_and_resumable(finished, two_epochs):
    """A real write limit (RLIMIT_FSIZE, as a full disk) on the process that saves the next checkpoint."""
    _more_epochs(finished)
    limit = (finished / "last.safetensors").stat().st_size // 2
    code = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); "
            "from actionbind.cli import main; sys.exit(main(['train', '--resume', sys.argv[1]]))")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    p = subprocess.run([sys.executable, "-c", code, str(finished)], capture_output=True, text=True, env=env,
                       timeout=900)
    assert p.returncode == 1, p.stderr
    lines = [x for x in p.stderr.splitlines() if "error" in x]              # the rest: progress lines
    assert "Traceback" not in p.stderr and len(lines) == 1 and "cannot save the checkpoint of epoch 1" in lines[0]
    assert checkpoint.epochs_done(finished) == 1
    assert not [q for q in (finished / "checkpoint").iterdir() if q.name.startswith(".")]
    train_mod.train(None, resume=finished, progress=False)
    _same_weights(finished, two_epochs)
