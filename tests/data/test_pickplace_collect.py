"""Pick-and-place collection (spec pickplace.md §5, §7): layout, replay, resume, workers, demos."""

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

import actionbind.data.pickplace.collect as pp  # noqa: E402
from actionbind.data.pickplace.collect import (  # noqa: E402
    STATE_FIELDS, collect_pickplace_demos, collect_pickplace_train, load_pickplace, open_pickplace,
)
from actionbind.envs.pickplace.env import PickPlaceEnv  # noqa: E402
from actionbind.errors import ActionbindError  # noqa: E402

TIMING = {"seconds", "seconds_per_action", "transitions_per_s", "resumed_chunks", "created", "workers", "stats"}


def same_data(a, b):
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def train_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("pp") / "train.h5"
    stats = collect_pickplace_train(path, transitions=24, seed=3, chunk_size=1, progress=False)
    return path, stats


def test_train_layout(train_file):
    path, stats = train_file
    d = load_pickplace(path)
    N, E = d.num_transitions, d.num_episodes
    assert N == 24 == stats["transitions"] and stats["path"] == str(path)
    assert d["crops"].dtype == np.uint8 and d["crops"].shape[1:] == (6, 2, 3, 18, 18)
    assert d["boxes"].shape[1:] == (6, 2, 4) and d["positions"].shape[1:] == (6, 3)
    S = len(d["crops"])
    assert all(len(d[k]) == S for k in STATE_FIELDS) and S == N + E
    # episodes are contiguous: transition i goes from state[i] to state[i] + 1 of the same episode
    for e in range(E):
        idx = d.episode_transitions(e)
        states = d.episode_states(e)
        assert len(idx) == d["episode_length"][e] and (d["step"][idx] == np.arange(len(idx))).all()
        np.testing.assert_array_equal(d["state"][idx], np.arange(states.start, states.stop - 1))
    # the action type follows the hand: pick when nothing is held in s_t, place otherwise
    held_before = d["held"][d["state"]].any(1)
    np.testing.assert_array_equal(d["action_type"], held_before.astype(np.uint8))
    picked = (d["action_type"] == 0) & (d["cube"] >= 0)
    assert d["held"][d["state"][picked] + 1, d["cube"][picked]].all()
    na = d.normalized_actions()
    assert na.shape == (N, 2) and (np.abs(na) <= 1 + 1e-6).all()
    x = d.factored(np.arange(3))
    assert x.shape == (3, 6, 14, 18, 18) and x.dtype == np.float32
    a = d.attrs
    assert a["format"] == "actionbind-pickplace" and a["kind"] == "train" and a["task"] == "tower"
    assert a["seed"] == 3 and a["config"]["colors"] == "distinct" and "pybullet" in a["versions"]
    assert stats["transitions_per_s"] > 0 and 0 < stats["seconds_per_action"] < 5
    assert not path.with_name(path.name + ".parts").exists()       # chunks removed after the merge
    # the last episode is cut to the exact size
    assert d["truncated"].sum() <= 1 and (d["truncated"][:-1] == 0).all()


def test_train_episode_replays_from_its_seed(train_file):
    d = load_pickplace(train_file[0])
    env = PickPlaceEnv()
    try:
        _, info = env.reset(seed=int(d["episode_seed"][0]))
        s0 = d.episode_states(0).start
        np.testing.assert_allclose(info["positions"], d["positions"][s0], atol=1e-6)
        np.testing.assert_array_equal(env.last_observation.crops, d["crops"][s0])
        for i in d.episode_transitions(0)[:3]:
            _, _, _, _, info = env.step(d["actions"][i])
            np.testing.assert_allclose(info["positions"], d["positions"][d["state"][i] + 1], atol=1e-5)
    finally:
        env.close()


def test_crashed_collection_resumes(tmp_path, train_file, monkeypatch):
    out = tmp_path / "train.h5"
    real = pp.train_episode

    def crash_at_second(env, policy, seed, attempt):
        if attempt >= 1:
            raise RuntimeError("simulated crash")
        return real(env, policy, seed, attempt)

    monkeypatch.setattr(pp, "train_episode", crash_at_second)
    with pytest.raises(RuntimeError, match="simulated crash"):
        collect_pickplace_train(out, transitions=24, seed=3, chunk_size=1, progress=False)
    parts = tmp_path / "train.h5.parts"
    assert not out.exists() and [p.name for p in parts.glob("chunk-*.h5")] == ["chunk-00000.h5"]
    with open_pickplace(parts / "chunk-00000.h5") as f:   # a finished chunk is a complete, usable file
        assert f["actions"].shape[0] >= 1
    monkeypatch.setattr(pp, "train_episode", real)
    with pytest.raises(ActionbindError, match="other settings"):
        collect_pickplace_train(out, transitions=24, seed=4, chunk_size=1, progress=False)
    stats = collect_pickplace_train(out, transitions=24, seed=3, chunk_size=1, progress=False)
    assert stats["resumed_chunks"] == 1 and stats["chunks"] >= 2
    same_data(load_pickplace(out), load_pickplace(train_file[0]))   # identical to the uninterrupted run


def test_tower_demos(tmp_path):
    out = tmp_path / "demos.h5"
    stats = collect_pickplace_demos("tower", out, episodes=1, seed=5, chunk_size=1, progress=False)
    d = load_pickplace(out)
    assert d.num_episodes == 1 and d["success"].all() and d["episode_length"][0] == 6
    assert d["expert"].all() and d.attrs["kind"] == "demos" and d.attrs["task"] == "tower"
    assert stats["success_fraction"] == 1.0 and stats["attempts"] >= 1
    last = d.episode_states(0).stop - 1
    from actionbind.envs.pickplace.tasks import goal_reached

    assert goal_reached("tower", d["positions"][last], d["held"][last].astype(bool))
    assert json.loads(json.dumps(d.attrs["stats"]))["episodes"] == 1


def test_bad_input(tmp_path):
    with pytest.raises(ActionbindError, match="unknown pick-and-place task 'tower5'"):
        collect_pickplace_demos("tower5", tmp_path / "x.h5", episodes=1)
    with pytest.raises(ActionbindError, match="transitions must be >= 1"):
        collect_pickplace_train(tmp_path / "x.h5", transitions=0)
    with pytest.raises(ActionbindError, match="workers must be >= 1"):
        collect_pickplace_train(tmp_path / "x.h5", transitions=1, workers=0, progress=False)
    (tmp_path / "y.h5.parts").mkdir()
    with pytest.raises(ActionbindError, match="rerun it to resume"):
        load_pickplace(tmp_path / "y.h5")


@pytest.mark.slow
def test_workers_do_not_change_the_data(tmp_path, train_file):
    """Two worker processes (spawned) write the same file as one."""
    out = tmp_path / "w2.h5"
    stats = collect_pickplace_train(out, transitions=24, seed=3, workers=2, chunk_size=1, progress=False)
    assert stats["workers"] == 2
    same_data(load_pickplace(out), load_pickplace(train_file[0]))
