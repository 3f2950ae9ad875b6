"""Warm-started Atari collection (spec atari.md §2 and §4): discard rules, bookkeeping, splits, workers."""

import importlib.util

import gymnasium as gym
import h5py
import numpy as np
import pytest

from actionbind.data.atari import (
    AtariEpisode, collect_atari, collect_atari_split, collect_episode, discard_reason, read_start_rams,
)
from actionbind.data.hdf5 import load_episodes
from actionbind.envs.atari import EpsilonGreedy, PongTracker, SpaceInvadersSweeper, make_atari_env, preprocess_frame
from actionbind.errors import ActionbindError

needs_ale = pytest.mark.skipif(importlib.util.find_spec("ale_py") is None, reason="ale-py not installed")

TIMING_ATTRS = {"created", "seconds", "episodes_per_s", "workers"}


class StepLog(gym.Wrapper):
    """Keeps every screen and RAM the collector sees, to check its bookkeeping against."""

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.screens, self.rams = [obs], [self.env.unwrapped.ale.getRAM()]
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        self.screens.append(out[0])
        self.rams.append(self.env.unwrapped.ale.getRAM())
        return out


# -- discard rules ------------------------------------------------------------------------------------------

def test_discard_rules():
    # Pong: a point during burn-in discards; rewards while recording are ignored; lives are irrelevant.
    assert discard_reason("pong", "burnin", -1.0, 0, False, False) == "burnin_reward"
    assert discard_reason("pong", "burnin", 1.0, 0, False, False) == "burnin_reward"
    assert discard_reason("pong", "burnin", 0.0, 0, False, False) is None
    assert discard_reason("pong", "recording", -1.0, 0, False, False) is None
    # Space Invaders: a lost life discards in both phases; rewards do not.
    assert discard_reason("spaceinvaders", "burnin", 30.0, 3, False, False) is None
    assert discard_reason("spaceinvaders", "burnin", 0.0, 2, False, False) == "burnin_life_lost"
    assert discard_reason("spaceinvaders", "recording", 0.0, 2, False, False) == "recording_life_lost"
    # Both: the end of the episode discards.
    for game in ("pong", "spaceinvaders"):
        assert discard_reason(game, "burnin", 0.0, 3, True, False) == "burnin_done"
        assert discard_reason(game, "recording", 0.0, 3, False, True) == "recording_done"
    with pytest.raises(ActionbindError, match="phase"):
        discard_reason("pong", "warmup", 0.0, 0, False, False)


@needs_ale
def test_collector_discards_a_lost_life():
    """A sweeper that never turns walks under the invaders' fire; every episode of a long burn-in dies."""
    env = make_atari_env("spaceinvaders")
    try:
        reasons = set()
        rng = np.random.default_rng(0)
        for _ in range(4):
            policy = SpaceInvadersSweeper(left=-1, right=1000)  # always RIGHTFIRE: stuck at the right wall
            out = collect_episode(env, "spaceinvaders", policy, rng)
            reasons.add(out if isinstance(out, str) else "kept")
        assert "burnin_life_lost" in reasons
    finally:
        env.close()


@needs_ale
@pytest.mark.parametrize("lost_at,kept", [(9, True), (8, False), (0, False)])
def test_life_lost_on_the_last_recorded_step_keeps_the_episode(monkeypatch, lost_at, kept):
    """The original collector appends a recorded step before it checks the step's lost life, so a life lost on
    the 10th recorded step (t = 9) keeps the episode; one lost on an earlier step discards it."""
    import actionbind.data.atari as atari

    real, calls = atari.discard_reason, []

    def lose_a_life_at(game, phase, reward, lives, terminated, truncated):
        if phase == "recording":
            calls.append(len(calls))
            if calls[-1] == lost_at:
                lives = 2
        return real(game, phase, reward, lives, terminated, truncated)

    monkeypatch.setattr(atari, "discard_reason", lose_a_life_at)
    env = make_atari_env("spaceinvaders")
    try:
        out = collect_episode(env, "spaceinvaders", SpaceInvadersSweeper(), np.random.default_rng(0))
    finally:
        env.close()
    assert isinstance(out, AtariEpisode) is kept
    if not kept:
        assert out == "recording_life_lost" and len(calls) == lost_at + 1


# -- one episode: frame and RAM bookkeeping ------------------------------------------------------------------

@needs_ale
@pytest.mark.parametrize("game", ["pong", "spaceinvaders"])
def test_episode_bookkeeping(game):
    env = StepLog(make_atari_env(game))
    rng = np.random.default_rng(3)
    try:
        ep = next(e for e in (collect_episode(env, game, EpsilonGreedy(PongTracker() if game == "pong"
                                                                       else SpaceInvadersSweeper()), rng)
                              for _ in range(20)) if isinstance(e, AtariEpisode))
    finally:
        env.close()
    b = ep.burnin
    lo, hi = {"pong": (58, 100), "spaceinvaders": (50, 300)}[game]
    assert lo <= b < hi
    assert ep.frames.shape == (12, 3, 50, 50) and ep.frames.dtype == np.uint8
    assert ep.actions.shape == (10,) and ep.actions.dtype == np.int64
    assert ep.actions.min() >= 0 and ep.actions.max() <= 5
    assert ep.ram.shape == (11, 128) and ep.ram.dtype == np.uint8
    assert len(env.screens) == 1 + b + 10            # reset, b burn-in steps, 10 recorded steps
    # f[0]: after burn-in step b-1, f[1]: after step b, f[t+2]: after recorded step t (screens[i] = after step i).
    for i, screen in enumerate(env.screens[b - 1:]):
        np.testing.assert_array_equal(ep.frames[i], preprocess_frame(screen, game))
    # ram[t] is the RAM when obs_t is current, i.e. when frame f[t+1] is on screen.
    np.testing.assert_array_equal(ep.ram, np.stack(env.rams[b:]))


@needs_ale
def test_stored_observation_is_prev_then_cur(tmp_path):
    path = tmp_path / "pong.h5"
    collect_atari_split("pong", "train", path, 3, seed=1, progress=False)
    data = load_episodes(path)
    assert data.attrs["frame_order"] == "prev,cur" and data.attrs["frame_layout"] == "CHW"
    assert data.frame_stack == 2 and data.channels == 6 and data.attrs["state_id"] == "ram"
    assert data.frames.shape == (3, 12, 3, 50, 50) and data.actions.shape == (3, 10)
    assert data.extras["ram"].shape == (3, 11, 128) and data.extras["burnin"].shape == (3, 11)
    frames = data.frames[0]
    obs = [np.concatenate([frames[t], frames[t + 1]], axis=0) for t in range(11)]  # obs_t: [6, 50, 50]
    for t in range(10):  # next_obs_t = obs_{t+1}: its previous frame is obs_t's current one
        np.testing.assert_array_equal(obs[t + 1][:3], obs[t][3:])
    # the ball moves: consecutive frames differ, so the order is observable
    assert any(not np.array_equal(frames[t], frames[t + 1]) for t in range(11))
    b = data.extras["burnin"]
    assert (b == b[:, :1]).all() and ((58 <= b) & (b < 100)).all()
    assert data.attrs["warmstart"] == "scripted" and data.attrs["warmstart_policy"]["policy"]["name"] == "pong_tracker"
    assert data.attrs["eps"] == 0.5 and data.attrs["burnin_range"] == [58, 100] and data.attrs["split"] == "train"


# -- the warm start reaches later game states ----------------------------------------------------------------

@needs_ale
@pytest.mark.parametrize("game", ["pong", "spaceinvaders"])
def test_warm_start_leaves_the_reset_state(game, tmp_path):
    env = make_atari_env(game)
    try:
        reset_screen, _ = env.reset(seed=0)
        reset_ram = env.unwrapped.ale.getRAM()
    finally:
        env.close()
    stats = collect_atari_split(game, "train", tmp_path / "d.h5", 6, seed=1, progress=False)
    data = load_episodes(tmp_path / "d.h5")
    start = data.extras["ram"][:, 0]                                           # [6, 128]
    assert not (start == reset_ram).all(axis=1).any()
    assert not (data.frames[:, 1] == preprocess_frame(reset_screen, game)).all(axis=(1, 2, 3)).any()
    assert len({r.tobytes() for r in start}) == 6                            # distinct across episodes
    assert stats["distinct_start_ram_fraction"] == 1.0
    if game == "spaceinvaders":
        assert (start[:, 17] <= 36).all() and (start[:, 73] == 3).all()       # invaders left, lives
    assert stats["accepted"] == 6 and stats["attempted"] == 6 + sum(stats["discarded"].values())


# -- splits --------------------------------------------------------------------------------------------------

@needs_ale
def test_split_deoverlap_skips_train_start_states(tmp_path):
    """Same seed as train: its first attempts replay train's episodes exactly, so they must be skipped."""
    train = tmp_path / "train.h5"
    collect_atari_split("pong", "train", train, 4, seed=1, progress=False, chunk_size=4)
    train_rams = read_start_rams(train)
    stats = collect_atari_split("pong", "valid", tmp_path / "valid.h5", 4, seed=1, progress=False, chunk_size=4,
                                exclude_start_rams=train_rams)
    assert stats["skipped_overlap"] >= 4
    valid_rams = read_start_rams(tmp_path / "valid.h5")
    assert not ({r.tobytes() for r in valid_rams} & {r.tobytes() for r in train_rams})
    # bytes keys are accepted too
    collect_atari_split("pong", "valid", tmp_path / "v2.h5", 1, seed=1, progress=False, chunk_size=4,
                        exclude_start_rams={r.tobytes() for r in train_rams})
    with pytest.raises(ActionbindError, match="128"):
        collect_atari_split("pong", "valid", tmp_path / "v3.h5", 1, seed=1, progress=False,
                            exclude_start_rams=[b"short"])


@needs_ale
def test_collect_atari_writes_three_disjoint_splits(tmp_path):
    stats = collect_atari("pong", tmp_path, train=4, valid=2, test=2, progress=False)
    assert set(stats) == {"train", "valid", "test"}
    keys = {}
    for split, seed in (("train", 1), ("valid", 2), ("test", 3)):
        data = load_episodes(tmp_path / f"pong-{split}.h5")
        assert data.attrs["seed"] == seed and data.attrs["split"] == split and data.attrs["env_id"] == "ALE/Pong-v5"
        keys[split] = {r.tobytes() for r in data.extras["ram"][:, 0]}
    assert data.attrs["deoverlap_start_rams"] == 6                           # test checked against train + valid
    assert not keys["train"] & keys["valid"] and not keys["test"] & (keys["train"] | keys["valid"])


# -- workers and interruption -------------------------------------------------------------------------------

@needs_ale
def test_worker_count_does_not_change_the_file(tmp_path):
    common = dict(game="spaceinvaders", split="train", episodes=7, seed=5, progress=False, chunk_size=3)
    s1 = collect_atari_split(out_path=tmp_path / "w1.h5", workers=1, **common)
    s2 = collect_atari_split(out_path=tmp_path / "w2.h5", workers=2, **common)
    for k in ("attempted", "accepted", "discarded", "skipped_overlap"):
        assert s1[k] == s2[k]
    with h5py.File(tmp_path / "w1.h5") as a, h5py.File(tmp_path / "w2.h5") as b:
        assert set(a) == set(b) == {"frames", "actions", "ram", "burnin"}
        for name in a:
            np.testing.assert_array_equal(a[name][()], b[name][()])
        attrs_a = {k: v for k, v in a.attrs.items() if k not in TIMING_ATTRS}
        attrs_b = {k: v for k, v in b.attrs.items() if k not in TIMING_ATTRS}
        assert attrs_a.keys() == attrs_b.keys()
        assert all(np.array_equal(attrs_a[k], attrs_b[k]) for k in attrs_a)


class Crashes(PongTracker):
    def __init__(self, after):
        super().__init__()
        self.calls, self.after = 0, after

    def act(self, frame, ram, rng):
        self.calls += 1
        if self.calls > self.after:
            raise KeyboardInterrupt
        return super().act(frame, ram, rng)


@needs_ale
def test_interrupted_collection_leaves_no_file(tmp_path):
    path = tmp_path / "pong-train.h5"
    with pytest.raises(KeyboardInterrupt):
        collect_atari_split("pong", "train", path, 50, seed=1, policy=Crashes(after=400), progress=False,
                            chunk_size=2)
    assert list(tmp_path.iterdir()) == []


@needs_ale
def test_gives_up_after_max_attempts(tmp_path):
    with pytest.raises(ActionbindError, match="only .* of 20 episodes accepted after 4 attempts"):
        collect_atari_split("pong", "train", tmp_path / "x.h5", 20, seed=1, progress=False, chunk_size=2,
                            max_attempts=4)
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments(tmp_path):
    with pytest.raises(ActionbindError, match="unknown Atari game"):
        collect_atari_split("breakout", "train", tmp_path / "x.h5", 1, seed=1)
    with pytest.raises(ActionbindError, match="episodes"):
        collect_atari_split("pong", "train", tmp_path / "x.h5", 0, seed=1)
    with pytest.raises(ActionbindError, match="one seed per split"):
        collect_atari("pong", tmp_path, seeds=(1, 2))
    assert list(tmp_path.iterdir()) == []
