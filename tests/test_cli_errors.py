"""Bad input to every verb: a clear one-line error, a non-zero exit, and no output created or changed.

The cases run the CLI in this process (``actionbind.cli.main``), each in a copy-free snapshot of a small work
folder (data files, a finished run, a results store) that must be byte-for-byte the same afterwards.
"""

import json
import os
import shutil
from dataclasses import replace

import pytest

from actionbind import presets, results
from actionbind.cli import main
from actionbind.data.collect import collect_gridworld
from actionbind.train import train

RUN = "runs/hard"


@pytest.fixture(scope="module")
def base(shapes_data, tmp_path_factory):
    d = tmp_path_factory.mktemp("errors")
    (d / "data").mkdir()
    shutil.copy(shapes_data[0], d / "data/train.h5")
    shutil.copy(shapes_data[1], d / "data/eval.h5")
    collect_gridworld("actionbind/CubesEval-v0", d / "data/cubes.h5", 2, 2, progress=False)
    (d / "data/notes.txt").write_text("not a dataset")
    cfg = replace(presets.get(presets.TRAIN, "shapes-hard", "train"), train_data="data/train.h5",
                  eval_data="data/eval.h5", epochs=1, batch_size=300, precision="fp32", out_dir="runs",
                  run_name="hard", model=replace(presets.get(presets.TRAIN, "shapes-hard", "train").model, hidden=32))
    cwd = os.getcwd()
    os.chdir(d)
    try:
        train(cfg, preset="shapes-hard", progress=False)
    finally:
        os.chdir(cwd)
    (d / "empty").mkdir()
    return d


def snapshot(root):
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = os.path.join(dirpath, name)
            st = os.stat(p)
            out[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns) if os.path.isfile(p) else "dir"
    return out


CASES = [
    # collect
    (["collect", "nope"], 2, "unknown collect preset 'nope'"),
    (["collect"], 2, "needs a preset name first"),
    (["collect", "shapes-train", "--episodes", "0", "--out", "x.h5"], 1, "--episodes must be a positive number"),
    (["collect", "shapes-train", "--episodes", "-3", "--out", "x.h5"], 1, "--episodes must be a positive number"),
    (["collect", "shapes-train", "--workers", "0", "--out", "x.h5"], 1, "--workers must be a positive number"),
    (["collect", "shapes-train", "--seed", "-1", "--out", "x.h5"], 1, "--seed must be a number >= 0"),
    (["collect", "shapes-train", "--env-id", "actionbind/Nope-v0", "--out", "x.h5"], 1, "unknown env"),
    (["collect", "shapes-train", "--out", "data"], 1, "is a folder"),
    (["collect", "shapes-train", "--legacy", "--workers", "2", "--out", "x.h5"], 1, "--legacy"),
    (["collect", "shapes-train", "--renderer", "fancy", "--out", "x.h5"], 2, "renderer"),
    (["collect", "pong", "--eps", "1.5", "--out-dir", "atari"], 1, "--eps must lie in [0, 1]"),
    (["collect", "pong", "--game", "chess", "--out-dir", "atari"], 1, "--game must be one of"),
    (["collect", "pong", "--train", "-1", "--out-dir", "atari"], 1, "--train must be a number >= 0"),
    (["collect", "pickplace-train", "--transitions", "0", "--out", "p.h5"], 1, "--transitions must be a positive"),
    (["collect", "pickplace-demos-wall", "--task", "castle", "--out", "p.h5"], 1, "--task must be one of"),
    # train
    (["train", "nope"], 2, "unknown train preset 'nope'"),
    (["train"], 2, "needs a preset name first"),
    (["train", "shapes-hard", "--train-data", "missing.h5"], 1, "train data missing.h5: no such file"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "missing.h5"], 1,
     "eval data missing.h5: no such file"),
    (["train", "shapes-hard", "--train-data", "data/train.h5"], 1,
     "eval data data/shapes-eval.h5: no such file (`actionbind collect shapes-eval` writes it)"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--epochs", "0"], 1, "--epochs must be a positive"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--batch-size", "0"], 1, "--batch-size must be"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--lr", "0"], 1, "--lr must be a positive number"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--lr", "nan"], 1, "--lr must be a positive number"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--sigma", "0"], 1, "--sigma must be a positive"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--hinge", "-1"], 1, "--hinge must be a number >= 0"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--max-train-episodes", "-1"], 1,
     "--max-train-episodes must be a number >= 0"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--model.num-slots", "0"], 1,
     "--model.num-slots must be a positive number"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--model.image-size", "55"], 1, "multiple of 10"),
    (["train", "shapes-indexed", "--train-data", "data/train.h5", "--model.action-dim", "14"], 1, "action_dim"),
    (["train", "shapes-hard", "--train-data", "data/cubes.h5", "--eval-data", ""], 1,
     "comes from 'actionbind/CubesEval-v0' but the config trains a shapes model"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "data/cubes.h5"], 1,
     "eval data data/cubes.h5 comes from 'actionbind/CubesEval-v0'"),
    (["train", "pong-cswm", "--train-data", "data/train.h5", "--eval-data", ""], 1,
     "comes from 'actionbind/ShapesTrain-v0' but the config trains a pong model"),
    (["train", "shapes-hard", "--train-data", "data/notes.txt"], 1, "data/notes.txt"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--run-name", "a/b"], 1, "--run-name must be a folder"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--device", "tpu"], 1, "--device must be"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "data/eval.h5",
      "--out-dir", "data/train.h5"], 1,
     "cannot create run folder"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "data/eval.h5",
      "--action-encoding", "onehot"], 1,
     "20 discrete actions but --model.action-dim is 14"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "data/eval.h5",
      "--run-name", "hard", "--out-dir", "runs"], 1,
     "already holds a run"),
    (["train", "--resume", "runs/nowhere"], 1, "not a run folder"),
    (["train", "--resume"], 2, "usage: actionbind train --resume RUN_DIR"),
    (["train", "--resume", RUN, "--epochs", "2"], 2, "'--epochs 2' cannot change it"),
    (["train", "shapes-herd"], 2, "did you mean 'shapes-hard'?"),
    (["trian", "shapes-hard"], 2, "did you mean 'train'?"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "data/eval.h5", "--track"], 1, "[track]"),
    # eval
    (["eval", "runs/nowhere"], 1, "not a run folder"),
    (["eval"], 2, "usage: actionbind eval RUN_DIR"),
    (["eval", "--pretrained"], 2, "--pretrained needs a row name"),
    (["eval", "--pretrained", "shapes-herd"], 1, "no trained model of row 'shapes-herd'"),
    (["eval", f"{RUN}/model.safetensors"], 1, "not an actionbind model file"),
    (["eval", RUN, "--horizons", "0"], 1, "--horizons must be integers >= 1"),
    (["eval", RUN, "--ks", "0"], 1, "--ks must be integers >= 1"),
    (["eval", RUN, "--negatives", "-1"], 1, "--negatives must be a number >= 0"),
    (["eval", RUN, "--batch", "0"], 1, "--batch must be a positive number"),
    (["eval", RUN, "--data", "missing.h5"], 1, "eval data missing.h5: no such file"),
    (["eval", RUN, "--data", "data/cubes.h5"], 1, "comes from 'actionbind/CubesEval-v0'"),
    (["eval", RUN, "--dedup", "bogus"], 2, "dedup"),
    (["eval", RUN, "--embeddings", "data"], 1, "is a folder"),
    (["eval", RUN, "--weights", "nope.safetensors"], 1, "not found"),
    (["eval", RUN, "--horizons", "20"], 1, "episodes have 10 steps, the evaluation rolls out 20"),
    # sweep
    (["sweep"], 2, "needs training presets first"),
    (["sweep", "nope"], 2, "unknown train preset 'nope'"),
    (["sweep", "shapes-hard", "--seeds", "x"], 1, "--seeds: cannot read 'x'"),
    (["sweep", "shapes-hard", "--seed", "3"], 1, "--seed is set by the sweep itself"),
    (["sweep", "shapes-hard", "--jobs", "99", "--train-data", "data/train.h5", "--eval-data", "data/eval.h5"], 1,
     "--jobs must be 1.."),
    (["sweep", "shapes-hard", "--max-hours", "-1"], 1, "--max-hours must be >= 0"),
    (["sweep", "shapes-hard", "--backend", "ray", "--address", "not-a-host:xx"], 1, "is not a Ray address"),
    (["sweep", "shapes-hard", "--backend", "ray", "--address", "head:70000"], 1, "port in 1..65535"),
    (["sweep", "shapes-hard", "--backend", "ray", "--connect-timeout", "0"], 1, "--connect-timeout must be > 0"),
    (["sweep", "shapes-hard"], 1, "missing datasets"),
    (["sweep", "shapes-hard", "--epochs", "0", "--train-data", "data/train.h5"], 1, "--epochs must be a positive"),
    (["sweep", "shapes-hard", "--no-such-flag", "1"], 2, "Unrecognized options: --no-such-flag"),
    (["sweep", "shapes-hard", "--lrr", "0.1"], 2, "did you mean --lr?"),
    (["sweep", "shapes-hard", "--lr", "abc"], 2, "Error parsing --lr: could not convert string to float: 'abc'"),
    # overlap
    (["overlap", "data/train.h5"], 2, "usage: actionbind overlap TRAIN.h5 DATA.h5"),
    (["overlap", "data/train.h5", "missing.h5"], 1, "dataset not found: missing.h5"),
    (["overlap", "data/train.h5", "data/notes.txt"], 1, "not a readable HDF5 file"),
    (["overlap", "data/train.h5", "data/cubes.h5"], 1, "not splits of one environment"),
    (["overlap", "data/train.h5", "data/eval.h5", "--horizons", "0"], 1, "--horizons must be integers >= 1"),
    # report
    (["report", "nowhere"], 1, "no such results file or folder"),
    (["report", "empty"], 1, "no result records found"),
    (["bench", "--device", "cuda:7", "--eval-episodes", "0", "--cubes-frames", "0"], 1, "CUDA is not available"),
]


@pytest.mark.parametrize("args,code,message", CASES, ids=[" ".join(c[0])[:60] for c in CASES])
def test_bad_input(base, tmp_path, monkeypatch, capsys, args, code, message):
    import sys

    monkeypatch.setitem(sys.modules, "wandb", None)  # as without the [track] extra, installed or not
    work = tmp_path / "w"
    shutil.copytree(base, work, symlinks=True)
    monkeypatch.chdir(work)
    before = snapshot(work)
    try:
        rc = main(args)
    except SystemExit as e:                    # tyro's own parse errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == code, err
    assert message in err, err
    assert "Traceback" not in err
    if code == 1 or err.startswith("actionbind"):   # ours, not tyro's usage screen
        assert len([line for line in err.splitlines() if line.strip()]) == 1, err    # one line
    assert snapshot(work) == before            # nothing created, nothing changed


def test_case_table_is_large_enough():
    assert len(CASES) >= 40


def test_a_live_owner_blocks_a_second_writer_and_a_stale_lock_is_taken_over(base, tmp_path, monkeypatch, capsys):
    import socket
    import subprocess

    work = tmp_path / "w"
    shutil.copytree(base, work)
    monkeypatch.chdir(work)
    lock = work / RUN / ".lock"
    owner = subprocess.Popen(["sleep", "60"])
    try:
        lock.write_text(json.dumps({"pid": owner.pid, "host": socket.gethostname(), "started": "now"}))
        before = snapshot(work)
        assert main(["eval", RUN]) == 1
        err = capsys.readouterr().err
        assert f"is in use by process {owner.pid}" in err and "--no-save" in err
        assert snapshot(work) == before
        assert main(["eval", RUN, "--no-save", "--negatives", "5"]) == 0   # reads a live run, writes nothing
        assert "1-step H@1" in capsys.readouterr().out
        assert snapshot(work) == before
        assert main(["train", "--resume", RUN]) == 1                   # a second writer fails at once
        assert f"is in use by process {owner.pid}" in capsys.readouterr().err
    finally:
        owner.kill()
        owner.wait()
    dead = subprocess.Popen(["true"])
    dead.wait()
    lock.write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": "then"}))
    assert main(["eval", RUN, "--negatives", "5"]) == 0           # stale: taken over, and released after
    assert not lock.exists()


def test_failed_training_leaves_no_folder(base, tmp_path, monkeypatch, capsys):
    work = tmp_path / "w"
    shutil.copytree(base, work)
    monkeypatch.chdir(work)
    # the checks pass, the loss explodes in the first epoch: the run folder must not stay behind
    rc = main(["train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "", "--run-name", "bad",
               "--model.hidden", "8", "--epochs", "1", "--batch-size", "10", "--max-train-episodes", "1",
               "--lr", "1e30", "--precision", "fp32"])
    err = capsys.readouterr().err
    assert rc == 1 and "non-finite loss" in err, err
    assert not (work / "runs/bad").exists()


def test_record_store_is_untouched_by_a_bad_sweep(base, tmp_path, monkeypatch, capsys):
    work = tmp_path / "w"
    shutil.copytree(base, work)
    monkeypatch.chdir(work)
    results.write_record(work / "results", {"format": results.FORMAT, "format_version": 1, "row": "x", "seed": 0,
                                            "config": {}})
    before = snapshot(work)
    assert main(["sweep", "shapes-hard", "--seeds", "0-1", "--jobs", "0"]) == 1
    assert snapshot(work) == before


@pytest.mark.parametrize("framed", [True, False])
def test_tyro_error_box_becomes_one_line_in_both_drawings(framed):
    from actionbind.errors import _box_line

    rule = "─" * 20 if framed else "-" * 20
    body = ["Unrecognized options: --lrr, 0.1", rule, "Perhaps you meant:", "    --lr FLOAT", "        Adam.", rule,
            "For full helptext, run p --help"]
    if framed:
        box = "\n".join(["╭─ Unrecognized options ─╮", *(f"│ {line} │" for line in body), "╰──────────╯"])
    else:
        box = "\n".join([" Unrecognized options ", f" {rule} ", *(f"  {line}  " for line in body)])
    assert _box_line(box, "p") == "Unrecognized options: --lrr, 0.1; did you mean --lr? (see `p --help`)"
