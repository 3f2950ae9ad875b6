"""End to end on tiny pick-and-place data: `actionbind train pickplace-*` and `actionbind eval` (spec §8-9)."""

import json

import numpy as np
import pytest

from test_cli import run

pytest.importorskip("pybullet")


@pytest.fixture(scope="module")
def pp_dir(pickplace_tiny):
    return pickplace_tiny


def test_train_resume_eval_soft(pp_dir):
    d = pp_dir
    p = run("train", "pickplace-soft-l2", "--train-data", "data/train.h5", "--eval-data", "", "--epochs", "1",
            "--batch-size", "16", "--run-name", "soft", "--device", "cpu", cwd=d)
    assert "run folder: runs/soft" in p.stdout
    cfg = json.loads((d / "runs/soft/config.json").read_text())
    assert cfg["model"]["kind"] == "fwm" and cfg["model"]["layers"] == 2 and cfg["lr"] == 5e-5
    run("train", "--resume", "runs/soft", cwd=d)                       # finished: resumes to a no-op
    p = run("eval", "runs/soft", "--data", "data/demos.h5", "--copies", "2", "--eps-cm", "2", "3",
            "--attention-demos", "2", "--device", "cpu", cwd=d)
    for part in ("three-towers", "zero-shot (pooled)", "paper (Fig. 1", " closer "):
        assert part in p.stdout
    res = json.loads((d / "runs/soft/eval.json").read_text())
    task = res["tasks"]["three-towers"]
    pos = task["position"]
    assert pos["states"] == 14 and len(pos["rmse_by_step"]) == 7 and np.isfinite(pos["rmse"])
    assert pos["rmse_euclidean"] >= pos["rmse"]
    rk = task["ranking"]["3cm"]
    assert rk["simulated"] and rk["demos"] + rk["dropped"] == 2 and 0 <= rk["hits@1"] <= 1
    diag = rk["diagnostics"]
    assert sum(diag["rank_counts"]) == diag["rows"] == rk["demos"] and diag["candidates"] == 3
    assert diag["rank_counts"][0] / rk["demos"] == pytest.approx(rk["hits@1"]) and 0 <= diag["negatives_closer"] <= 1
    # one zero-shot task
    assert res["zero_shot"]["ranking"]["3cm"]["diagnostics"]["rank_counts"] == diag["rank_counts"]
    att = json.loads((d / "runs/soft/attention-three-towers.json").read_text())
    assert att["demos"] == 2 and 0 <= att["encoded_pick_weight_on_cube"] <= 1
    z = np.load(d / "runs/soft/attention-three-towers.npz")
    assert z["alpha_encoded"].shape == (2, 6, 6)
    np.testing.assert_allclose(z["alpha_encoded"].sum(-1), 1, rtol=1e-5)
    assert (d / "runs/soft/attention-three-towers.png").stat().st_size > 1000
    assert (d / "runs/soft/probe.safetensors").exists()


def test_train_eval_baseline_without_simulator(pp_dir):
    d = pp_dir
    run("train", "pickplace-fwm-l1", "--train-data", "data/train.h5", "--eval-data", "", "--epochs", "1",
        "--batch-size", "32", "--run-name", "fwm", "--encode-passes", "joint", "--device", "cpu", cwd=d)
    assert json.loads((d / "runs/fwm/config.json").read_text())["encode_passes"] == "joint"
    p = run("eval", "runs/fwm", "--data", "data/demos.h5", "--copies", "3", "--no-simulate", "--probe-epochs", "1",
            "--device", "cpu", cwd=d)
    assert "one-step fit on" in p.stdout
    res = json.loads((d / "runs/fwm/eval.json").read_text())
    chk = res["one_step_train"]
    assert chk["transitions"] > 0 and chk["no_change_sq_error"] > 0 and np.isfinite(chk["model_sq_error"])
    task = res["tasks"]["three-towers"]
    assert not task["ranking"]["3cm"]["simulated"] and task["ranking"]["3cm"]["demos"] == 2
    assert "attention" not in task and not (d / "runs/fwm/attention-three-towers.png").exists()
    mo = task["ranking"]["3cm"]["motion"]
    assert mo["rows"] == 2 and mo["positive_motion"] >= 0 and mo["negative_motion"] >= 0
    assert all(0 <= mo[k] <= 1 for k in ("positive_moves_most", "positive_toward_most", "positive_worse_than_start"))
    assert res["zero_shot"]["ranking"]["3cm"]["motion"] == mo                       # one zero-shot task
    epoch = json.loads((d / "runs/fwm/metrics.jsonl").read_text().splitlines()[0])
    assert epoch["fit_train"] > 0 and epoch["fit_eval"]["no_change"] > 0 and np.isfinite(epoch["fit_eval"]["model"])
    files = {f.name: f.stat().st_mtime_ns for f in (d / "runs/fwm").iterdir()}
    p = run("eval", "runs/fwm", "--data", "data/demos.h5", "--no-ranking", "--probe-epochs", "1", "--no-save",
            "--device", "cpu", "--json", "fwm-eval.json", cwd=d)
    assert "RMSE" in p.stdout and "probe" in json.loads((d / "fwm-eval.json").read_text())
    assert {f.name: f.stat().st_mtime_ns for f in (d / "runs/fwm").iterdir()} == files   # nothing written
    p = run("eval", "runs/fwm", "--data", "data/train.h5", "--no-ranking", "--copies", "0", cwd=d, ok=False)
    assert p.returncode == 1 and "copies" in p.stderr


def test_simulator_replay_of_demo_reaches_goal(pp_dir):
    from actionbind.data.pickplace.collect import load_pickplace
    from actionbind.envs.pickplace.env import PickPlaceEnv
    from actionbind.data.pickplace.negatives import demo_arrays, simulator_goal_check

    d = load_pickplace(pp_dir / "data/demos.h5")
    env = PickPlaceEnv(task="three-towers")
    try:
        reaches = simulator_goal_check(env, int(d["episode_seed"][0]))
        acts = demo_arrays(d, 0)["actions"]
        assert reaches(acts)                                           # the demo itself replays to the goal
        assert not reaches(np.full_like(acts, [0.36, 0.14]))          # picking thin air everywhere does not
    finally:
        env.close()


def test_simulated_negatives_are_cached(pp_dir, tmp_path, monkeypatch):
    import actionbind.data.pickplace.negatives as ev
    from actionbind.data.pickplace.collect import load_pickplace
    from actionbind.data.pickplace.negatives import demo_arrays, demo_negatives

    d = load_pickplace(pp_dir / "data/demos.h5")
    demos = [demo_arrays(d, e) for e in range(d.num_episodes)]
    first = demo_negatives(d, "three-towers", demos, 3.0, 1, 50, 0, cache=str(tmp_path), workers=2)
    assert first["simulated"] and first["cache"] and first["ok"].all()
    assert np.nanmax(np.linalg.norm(first["negatives"][0, 0] - demos[0]["actions"], axis=-1)) <= 0.03 + 1e-12
    serial = demo_negatives(d, "three-towers", demos, 3.0, 1, 50, 0, cache="", workers=1)
    np.testing.assert_array_equal(serial["negatives"], first["negatives"])   # independent of the workers
    np.testing.assert_array_equal(serial["resampled"], first["resampled"])
    monkeypatch.setattr(ev, "simulator_goal_check", lambda *a: pytest.fail("replayed although cached"))
    again = demo_negatives(d, "three-towers", demos, 3.0, 1, 50, 0, cache=str(tmp_path))
    np.testing.assert_array_equal(again["negatives"], first["negatives"])
