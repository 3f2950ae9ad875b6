"""Nothing runs from a run folder's files, and a resume refuses a checkpoint whose parts do not belong together."""

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from actionbind import runs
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


def _more_epochs(run_dir, epochs=2):
    path = run_dir / "config.json"
    cfg = json.loads(path.read_text())
    cfg["epochs"] = epochs
    path.write_text(json.dumps(cfg))


def test_a_crafted_trainer_state_is_refused_and_runs_nothing(finished, tmp_path):
    marker = tmp_path / "pwned"
    state = torch.load(finished / "trainer_state.pt", weights_only=True)
    torch.save({**state, "epoch": Planted(marker)}, finished / "trainer_state.pt")
    for read in (lambda: runs.epochs_done(finished),                       # what `sweep --dry-run` reads
                 lambda: train_mod.train(None, resume=finished, progress=False)):
        with pytest.raises(ActionbindError, match="refused"):
            read()
    assert not marker.exists()


def test_a_truncated_trainer_state_is_a_one_line_error(finished):
    data = (finished / "trainer_state.pt").read_bytes()
    (finished / "trainer_state.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ActionbindError, match="not a readable trainer state"):
        runs.epochs_done(finished)


def test_weights_replaced_without_their_state_are_refused(finished):
    """A full disk after the weights but before the trainer state leaves a mismatched pair: no silent resume."""
    _more_epochs(finished)
    w = load_file(str(finished / "last.safetensors"))
    save_file({k: v + 1 if v.is_floating_point() else v for k, v in w.items()}, str(finished / "last.safetensors"))
    with pytest.raises(ActionbindError, match="not the weights .* was saved with"):
        train_mod.train(None, resume=finished, progress=False)


def test_a_missing_trainer_state_is_not_a_restart_at_epoch_0(finished):
    _more_epochs(finished)
    (finished / "trainer_state.pt").unlink()
    lines = (finished / "metrics.jsonl").read_text()
    with pytest.raises(ActionbindError, match="logs 1 finished epochs: refusing to start the run again"):
        train_mod.train(None, resume=finished, progress=False)
    assert (finished / "metrics.jsonl").read_text() == lines                # no duplicated rows


def test_an_intact_checkpoint_resumes(finished):
    _more_epochs(finished)
    train_mod.train(None, resume=finished, progress=False)
    assert runs.epochs_done(finished) == 2
