"""End-to-end smoke tests: the real `actionbind` command in a subprocess, on tiny data."""

import json
import os
import subprocess
import sys

import pytest


def run(*args, cwd, ok=True, env=None):
    env = dict(env if env is not None else os.environ, PYTHONWARNINGS="ignore")
    p = subprocess.run([sys.executable, "-m", "actionbind.cli", *args], cwd=cwd, capture_output=True, text=True,
                       env=env, timeout=600)
    if ok:
        assert p.returncode == 0, p.stderr[-3000:]
    return p


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    run("collect", "shapes-train", "--episodes", "4", "--out", "data/train.h5", cwd=d)
    run("collect", "shapes-eval", "--episodes", "30", "--out", "data/eval.h5", cwd=d)
    return d


@pytest.mark.parametrize("preset", ["shapes-cswm", "shapes-soft", "shapes-hard"])
def test_collect_train_eval(data_dir, preset):
    d = data_dir
    p = run("train", preset, "--train-data", "data/train.h5", "--eval-data", "data/eval.h5", "--epochs", "1",
            "--batch-size", "100", "--run-name", preset, cwd=d)
    assert "run folder: runs/" + preset in p.stdout
    assert "1-step H@1" in p.stdout and "paper: " + preset in p.stdout
    p = run("eval", f"runs/{preset}", "--negatives", "10", "--ks", "1", "2", "--embeddings", f"{preset}.npz",
            "--json", f"{preset}.json", cwd=d)
    assert len(p.stdout.splitlines()) < 12 and "1-step H@1" in p.stdout   # the table, not the JSON
    assert f"results: runs/{preset}/eval.json and {preset}.json" in p.stdout
    res = json.loads((d / f"{preset}.json").read_text())
    assert res == json.loads((d / f"runs/{preset}/eval.json").read_text())
    assert {"hits@1", "hits@2", "mrr", "duplicate_pairs"} == set(res["horizons"]["5"]) and res["negatives"] == 10
    assert (d / f"{preset}.npz").exists()


def test_resume_cli(data_dir):
    d = data_dir
    run("train", "shapes-cswm", "--train-data", "data/train.h5", "--eval-data", "", "--epochs", "1",
        "--batch-size", "200", "--run-name", "resumable", cwd=d)
    cfg_path = d / "runs/resumable/config.json"   # as if the run had been stopped after 1 of 2 epochs
    cfg_path.write_text(cfg_path.read_text().replace('"epochs": 1,', '"epochs": 2,'))
    p = run("train", "--resume", "runs/resumable", cwd=d)
    assert "run folder: runs/resumable" in p.stdout
    epochs = [json.loads(l)["epoch"] for l in (d / "runs/resumable/metrics.jsonl").read_text().splitlines()]
    assert epochs == [0, 1]


@pytest.mark.parametrize("args,code,msg", [
    (["train", "no-such-preset"], 2, "unknown train preset 'no-such-preset'"),       # usage errors: exit 2
    (["collect", "nope"], 2, "unknown collect preset"),
    (["train", "shapes-hard", "--train-data", "missing.h5"], 1, "train data missing.h5: no such file"),
    (["train", "shapes-hard", "--train-data", "data/train.h5", "--model.num-slots", "0"], 1,
     "--model.num-slots must be a positive number"),
    (["train", "shapes-indexed", "--train-data", "data/train.h5", "--model.action-dim", "14"], 1, "action_dim"),
    (["eval", "runs/does-not-exist"], 1, "not a run folder"),
    (["collect", "shapes-train", "--env-id", "actionbind/Nope-v0", "--out", "x.h5"], 1, "unknown env"),
])
def test_bad_input_one_line_error(data_dir, args, code, msg):
    p = run(*args, cwd=data_dir, ok=False)
    assert p.returncode == code
    lines = [x for x in p.stderr.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and msg in lines[0], p.stderr


def test_the_command_line_tunes_the_allocator_before_the_work(data_dir):
    # the library leaves the process-wide allocator alone, so the command tunes it first, before any check
    bad = dict(os.environ, ACTIONBIND_MALLOC="jemalloc")
    p = run("train", "shapes-cswm", "--train-data", "missing.h5", "--device", "cpu", cwd=data_dir, ok=False, env=bad)
    assert p.returncode == 1 and "ACTIONBIND_MALLOC must be one of" in p.stderr, p.stderr


def test_pong_collect_train_eval(tmp_path):
    pytest.importorskip("ale_py")
    run("collect", "pong", "--train", "12", "--valid", "3", "--test", "6", "--out-dir", "data", cwd=tmp_path)
    p = run("train", "pong-cswm", "--epochs", "1", "--batch-size", "60", "--run-name", "pong", cwd=tmp_path)
    assert "paper: pong-cswm" in p.stdout
    res = json.loads((tmp_path / "runs/pong/eval.json").read_text())
    assert res["dedup"] == "mask" and res["episodes"] == 6 and "duplicate_pairs" in res["horizons"]["1"]
    # the authors' rank-1 correction beside the mask: a mask hit is always a rank-1 hit, not the other way round
    for h in ("1", "5", "10"):
        assert res["horizons"][h]["dedup_rank1"]["hits@1"] >= res["horizons"][h]["hits@1"]
    assert res["unseen_in"] == "data/pong-train.h5" and res["horizons"]["1"]["unseen"]["queries"] <= 6  # eval_unseen
    # `eval` takes the run's own dedup (mask), not the grid worlds' none, and can score the unseen queries apart
    p = run("eval", "runs/pong", "--unseen-in", "data/pong-train.h5", "--horizons", "1", "5", cwd=tmp_path)
    res = json.loads((tmp_path / "runs/pong/eval.json").read_text())
    assert res["dedup"] == "mask" and res["unseen_in"] == "data/pong-train.h5"
    assert 0 < res["horizons"]["5"]["unseen"]["queries"] <= 6 and "queries unseen in train" in p.stdout
    # Shapes data under an Atari preset: another environment, and 3 channels where the Atari models expect 6.
    run("collect", "shapes-eval", "--episodes", "5", "--out", "data/s.h5", cwd=tmp_path)
    p = run("train", "pong-hard", "--train-data", "data/s.h5", "--epochs", "1", cwd=tmp_path, ok=False)
    assert p.returncode == 1 and "comes from 'actionbind/ShapesEval-v0' but the config trains a pong model" in p.stderr
    p = run("train", "pong-hard", "--train-data", "data/s.h5", "--env", "", "--epochs", "1", cwd=tmp_path, ok=False)
    assert p.returncode == 1 and "3 channels but --model.in-channels is 6" in p.stderr


def test_demo_smoke(tmp_path):
    p = run("demo", "--workdir", "d", "--train-episodes", "3", "--eval-episodes", "20", "--epochs", "1", cwd=tmp_path,
            env={**os.environ, "ACTIONBIND_ZOO": str(tmp_path / "no-zoo")})
    assert "shapes-hard-demo (demo)" in p.stdout and "shapes-hard (paper, 20 seeds)" in p.stdout and "98.7" in p.stdout
    # the header gives the settings used, not the presets' (here --epochs 1), and names the rows not shipped
    assert "shapes-hard-demo hidden 128, lr 0.001, 1 epoch (paper" in p.stdout and "10 epochs" not in p.stdout
    assert "shapes-hard: no shipped model in" in p.stdout
    assert "into a slot that tracks that object" in p.stdout
    assert "moved object's slot" in p.stdout                       # binding accuracy of the hard model


def test_bench_smoke(tmp_path):
    # batch 256: the patch gather's kernel engages (the smallest batch where compiled rows appear)
    p = run("bench", "--models", "hard", "soft", "--encoders", "small", "fwm", "--batch", "256", "--large-batch", "4",
            "--steps", "1", "--reference-steps", "1", "--eval-episodes", "20", "--cubes-frames", "0", "--out", "b.json",
            cwd=tmp_path)
    res = json.loads((tmp_path / "b.json").read_text())
    assert {r["path"] for r in res["training"]} == {"fast", "reference"}
    # hard attention is not a factored-model binding: fwm rows are soft only
    pairs = {(r["encoder"], r["model"]) for r in res["training"]}
    assert pairs == {("small", "hard"), ("small", "soft"), ("fwm", "soft")}
    # one ratio per fast row; compiled kernels add an eager-kernel row (and its ratio) per C-SWM model and
    # precision; the factored model stays eager
    fast = [r for r in res["training"] if r["path"] == "fast"]
    assert len(res["speedups"]) == len(fast)
    compiled = [s for s in res["speedups"] if s["kernels"] == "compiled"]
    # the eager-kernel twin runs at the reduced precision only (on a bf16 host the fp32 compiled row has none)
    twins = {(r["model"], r["encoder"], r["precision"]) for r in fast if r["kernels"] == "eager"}
    paired = [s for s in compiled if (s["model"], s["encoder"], s["precision"]) in twins]
    assert all("speedup_over_eager_kernels" in s for s in paired) and bool(paired) == bool(compiled)
    assert not any("speedup_over_eager_kernels" in s for s in compiled if s not in paired)
    assert bool(compiled) == (res["kernels"] == "compiled")
    assert all(r["kernels"] == ("reference" if r["path"] == "reference" else "eager")
               for r in res["training"] if r["encoder"] == "fwm")
    assert res["eval"]["episodes"] == 20 and "speed-up" in p.stdout
    assert res["machine"]["allocator"]


def test_pickplace_collect_cli(tmp_path):
    pytest.importorskip("pybullet")
    p = run("collect", "pickplace-demos-three-towers", "--episodes", "1", "--out", "data/d.h5", cwd=tmp_path)
    stats = json.loads(p.stdout[p.stdout.index("{"):])
    assert stats["path"] == "data/d.h5" and (tmp_path / "data/d.h5").exists()
    from actionbind.data.pickplace.collect import load_pickplace
    data = load_pickplace(tmp_path / "data/d.h5")
    assert data.num_episodes == 1 and data["success"].all() and data.num_transitions == 6
    # the preset keeps its state shards; --from-states redraws the same datasets from them without simulating
    from actionbind.data.hdf5 import content_digest

    assert (tmp_path / "states/pickplace-demos-three-towers/chunk-00000.npz").is_file()
    digest = content_digest(tmp_path / "data/d.h5")
    (tmp_path / "data/d.h5").unlink()
    p = run("collect", "pickplace-demos-three-towers", "--episodes", "1", "--out", "data/d.h5", "--from-states",
            cwd=tmp_path)
    stats = json.loads(p.stdout[p.stdout.index("{"):])
    assert stats["rebuilt_chunks"] == stats["chunks"] == 1 and content_digest(tmp_path / "data/d.h5") == digest
    p = run("collect", "pickplace-demos-three-towers", "--out", "data/e.h5", "--states", "nope", "--from-states",
            cwd=tmp_path, ok=False)
    assert p.returncode == 1 and "states folder 'nope' does not exist" in p.stderr


def test_python_dash_m_runs_the_cli():
    from actionbind import __version__

    p = subprocess.run([sys.executable, "-m", "actionbind", "--version"], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == f"actionbind {__version__}"
