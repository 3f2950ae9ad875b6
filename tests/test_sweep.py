"""`actionbind sweep`: jobs, resume, time box, data checks, the results store, and the Ray backend."""

import json
import os
import time

import pytest
from safetensors.torch import load_file

from actionbind import results, sweep, zoo
from actionbind.config import train_config_from_dict
from actionbind.errors import ActionbindError, UsageError
from actionbind.train import train
from test_cli import run

TINY = ["--epochs", "2", "--batch-size", "200", "--precision", "fp32"]


@pytest.fixture
def work(shapes_data, tmp_path):
    (tmp_path / "data").mkdir()
    for src, name in zip(shapes_data, ("train.h5", "eval.h5")):
        os.symlink(src, tmp_path / "data" / name)
    return tmp_path


def data_args():
    return ["--train-data", "data/train.h5", "--eval-data", "data/eval.h5"]


@pytest.mark.parametrize("text,seeds", [("0", [0]), ("0-4", [0, 1, 2, 3, 4]), ("3,0-1,3", [3, 0, 1]),
                                        (" 2 , 5-6", [2, 5, 6])])
def test_parse_seeds(text, seeds):
    assert sweep.parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["", "a", "4-2", "-1", "1-x"])
def test_parse_seeds_rejects(text):
    with pytest.raises(ActionbindError, match="seeds"):
        sweep.parse_seeds(text)


def test_plan_applies_overrides_to_every_job(tmp_path):
    cfg = sweep.SweepConfig(seeds="0-1")
    jobs = sweep.plan(["shapes-hard", "shapes-cswm"], cfg, ["--lr", "1e-4", "--model.num-slots", "3"], tmp_path)
    assert [j["name"] for j in jobs] == ["shapes-hard__seed0", "shapes-cswm__seed0", "shapes-hard__seed1",
                                         "shapes-cswm__seed1"]
    assert all(j["config"]["lr"] == 1e-4 and j["config"]["model"]["num_slots"] == 3 for j in jobs)
    assert {j["row"] for j in jobs} == {f"shapes-hard+{jobs[0]['tag']}", f"shapes-cswm+{jobs[0]['tag']}"}
    assert jobs[0]["tag"].startswith("custom-")
    plain = sweep.plan(["shapes-hard"], cfg, [], tmp_path)
    assert plain[0]["row"] == "shapes-hard" and plain[0]["config"]["lr"] == 5e-4


@pytest.mark.parametrize("flag", ["--seed", "--out-dir=x", "--run-name", "--threads"])
def test_plan_rejects_flags_the_sweep_sets(tmp_path, flag):
    with pytest.raises(ActionbindError, match="set by the sweep"):
        sweep.plan(["shapes-hard"], sweep.SweepConfig(), [flag, "1"], tmp_path)


def test_plan_rejects_bad_overrides(tmp_path):
    with pytest.raises(UsageError, match="Unrecognized options: --no-such-field.*actionbind train shapes-hard --help"):
        sweep.plan(["shapes-hard"], sweep.SweepConfig(), ["--no-such-field", "1"], tmp_path)


def test_sweep_runs_records_and_skips(work):
    p = run("sweep", "shapes-hard", "shapes-cswm", "--seeds", "0", "--results", "res", "--out", "sw", *TINY,
            *data_args(), cwd=work)
    assert "2 jobs (2 new)" in p.stdout
    tag = json.loads((work / "sw/manifest.json").read_text())["jobs"][0]["tag"]
    for preset in ("shapes-hard", "shapes-cswm"):
        rec = results.read_record(work / "res" / f"{preset}+{tag}" / "seed0.json")
        assert rec["preset"] == preset and rec["seed"] == 0 and len(rec["epochs"]) == 2
        assert rec["config"]["epochs"] == 2 and rec["metadata"]["git_revision"]
        assert set(rec["eval"]["horizons"]) == {"1", "5", "10"}
        assert ("binding" in rec["eval"]) == (preset == "shapes-hard")
        assert rec["train_cpu_seconds"] == pytest.approx(sum(e["cpu_seconds"] for e in rec["epochs"]))
        assert rec["train_cpu_seconds"] > 0 and rec["eval_cpu_seconds"] > 0
        # the weights outlive the run folder: shipped to the zoo, named by hash, with their own evaluation
        w = rec["weights"]
        assert w["file"] == f"zoo/{preset}+{tag}/seed0.safetensors" and zoo.sha256(work / w["file"]) == w["sha256"]
        assert set(w["eval"]["horizons"]) == {"1", "5", "10"} and "sample" not in w["eval"]
    events = [json.loads(l)["event"] for l in (work / "sw/sweep.jsonl").read_text().splitlines()]
    assert events == ["start", "done", "start", "done"]
    # the same command again: nothing to do, nothing started
    p = run("sweep", "shapes-hard", "shapes-cswm", "--seeds", "0", "--results", "res", "--out", "sw", *TINY,
            *data_args(), cwd=work)
    assert "2 jobs (2 done)" in p.stdout
    assert len((work / "sw/sweep.jsonl").read_text().splitlines()) == 4
    # other settings in the same folder: refused, naming the field
    p = run("sweep", "shapes-hard", "--seeds", "0", "--results", "res", "--out", "sw", "--tag", tag,
            "--epochs", "3", "--batch-size", "200", "--precision", "fp32", *data_args(), cwd=work, ok=False)
    assert p.returncode == 1 and "epochs: 2 -> 3" in p.stderr


def test_sweep_resumes_an_interrupted_job_bit_identically(work, monkeypatch):
    monkeypatch.chdir(work)
    # an uninterrupted sweep
    run("sweep", "shapes-hard", "--seeds", "0", "--results", "res", "--out", "a", "--tag", "t", *TINY, *data_args(),
        cwd=work)
    # the same job stopped by a time box after its first epoch (the deadline check after each epoch) ...
    job = sweep.plan(["shapes-hard"], sweep.SweepConfig(seeds="0", tag="t"), TINY + data_args(), work / "b")[0]
    cfg = train_config_from_dict(job["config"])
    train(cfg, preset="shapes-hard", progress=False, deadline=time.time())
    assert sweep.status(job, "res-b") == ("partial", 1)  # one of two epochs finished
    p = run("sweep", "shapes-hard", "--seeds", "0", "--results", "res-b", "--out", "b", "--tag", "t", *TINY,
            *data_args(), "--dry-run", cwd=work)
    assert "partial (1/2 epochs, median " in p.stdout and "shapes-hard+t/seed0.json" in p.stdout
    seconds = json.loads((work / "b/runs/shapes-hard__seed0/metrics.jsonl").read_text())["seconds"]
    assert f"median {seconds:.0f} s an epoch: ~{seconds / 3600:.1f} h to go)" in p.stdout   # one epoch to go
    # ... and continued by rerunning the sweep
    p = run("sweep", "shapes-hard", "--seeds", "0", "--results", "res-b", "--out", "b", "--tag", "t", *TINY,
            *data_args(), cwd=work)
    assert "1 partial" in p.stdout
    a = load_file(str(work / "a/runs/shapes-hard__seed0/model.safetensors"))
    b = load_file(str(work / "b/runs/shapes-hard__seed0/model.safetensors"))
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
    ra, rb = (results.read_record(work / d / "shapes-hard+t/seed0.json") for d in ("res", "res-b"))
    assert ra["eval"]["horizons"] == rb["eval"]["horizons"]


def test_pace_is_the_median_epoch_times_the_epochs_left(tmp_path):
    job = {"name": "r", "config": {"out_dir": str(tmp_path), "epochs": 10}}
    assert sweep.pace(job, 0) == ""                                   # no folder yet
    (tmp_path / "r").mkdir()
    lines = [{"epoch": 0, "seconds": 100.0}, {"epoch": 1, "seconds": 900.0}, {"epoch": 2, "seconds": 110.0},
             {"eval": {"horizons": {}}}]                              # a slow epoch and a non-epoch record
    (tmp_path / "r" / "metrics.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    assert sweep.pace(job, 3) == ", median 110 s an epoch: ~0.2 h to go"   # 7 x 110 s = 0.21 h


def test_sweep_time_box_starts_nothing_after_the_deadline(work):
    p = run("sweep", "shapes-hard", "--seeds", "0-1", "--results", "res", "--out", "sw", "--max-hours", "1e-9",
            *TINY, *data_args(), cwd=work)
    assert "0 of 2 jobs done" in p.stdout and "rerun the same command" in p.stdout
    assert not (work / "sw/runs").exists() or not any((work / "sw/runs").iterdir())


def test_sweep_stops_at_once_on_missing_data(work):
    p = run("sweep", "shapes-hard", "--seeds", "0", "--out", "sw", "--train-data", "data/shapes-train-small.h5",
            "--eval-data", "data/nowhere.h5", cwd=work, ok=False)
    assert p.returncode == 1
    assert "`actionbind collect shapes-train-small`" in p.stderr and "no collect preset writes it" in p.stderr
    assert not (work / "sw").exists()


def test_sweep_collects_missing_data_once(work):
    p = run("sweep", "shapes-cswm", "--seeds", "0", "--results", "res", "--out", "sw", "--collect",
            "--train-data", "data/shapes-train-small.h5", "--eval-data", "data/eval.h5", "--max-train-episodes", "3",
            *TINY, cwd=work)
    assert "collecting shapes-train-small" in p.stdout
    assert (work / "data/shapes-train-small.h5").exists()
    assert len(list((work / "res").rglob("seed0.json"))) == 1


def test_record_of_another_config_is_not_overwritten(work, tmp_path):
    job = sweep.plan(["shapes-hard"], sweep.SweepConfig(tag="t"), TINY, tmp_path)[0]
    other = dict(job["config"], lr=1.0)
    store = tmp_path / "res"
    results.write_record(store, {"format": results.FORMAT, "format_version": 1, "row": job["row"], "seed": 0,
                                 "preset": "shapes-hard", "tag": "t", "overrides": TINY, "config": other,
                                 "epochs": [], "eval": {}})
    with pytest.raises(ActionbindError, match="recorded with other settings"):
        sweep.status(job, str(store))


def test_ray_backend_runs_and_skips(work, monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.chdir(work)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        cfg = sweep.SweepConfig(seeds="0", backend="ray", cpus_per_job=1, results="res", out="sw")
        states = sweep.run_sweep(["shapes-hard", "shapes-cswm"], cfg, TINY + data_args())
        assert states == {"shapes-hard__seed0": "done", "shapes-cswm__seed0": "done"}
        assert len(list((work / "res").rglob("seed0.json"))) == 2
        again = sweep.run_sweep(["shapes-hard", "shapes-cswm"], cfg, TINY + data_args())
        assert set(again.values()) == {"done"}
        events = [json.loads(l)["event"] for l in (work / "sw/sweep.jsonl").read_text().splitlines()]
        assert events.count("start") == 2       # the rerun started nothing
    finally:
        ray.shutdown()


def test_ray_backend_names_an_unreachable_cluster(work, monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.chdir(work)

    def refuse(**kwargs):
        raise ray.exceptions.AuthenticationError("Token authentication is enabled but no token was found.\nmore")

    monkeypatch.setattr(ray, "init", refuse)
    monkeypatch.setattr(sweep.ray_backend, "reach_ray", lambda address, timeout: None)   # a cluster answers, then refuses
    cfg = sweep.SweepConfig(seeds="0", backend="ray", address="10.0.0.9:6379", results="res", out="sw")
    with pytest.raises(ActionbindError, match=r"^cannot join the Ray cluster at 10.0.0.9:6379: Token auth.*found\.$"):
        sweep.run_sweep(["shapes-cswm"], cfg, TINY + data_args())
    assert not (work / "res").exists()
