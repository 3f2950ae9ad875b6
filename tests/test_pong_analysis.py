"""``docs/analysis/pong_one_step.py``: its ceilings rank as the records do and tell a paddle whose move needs its
velocity from one whose move the action alone decides."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "analysis" / "pong_one_step.py"


@pytest.fixture(autouse=True)
def one_thread():
    """The probes' small MLPs run faster on one thread than on two that contend with each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _load():
    spec = importlib.util.spec_from_file_location("pong_one_step", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _episodes(momentum: float, n: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """RAM [n, 11, 128] and actions [n, 10]: ball and computer paddle shared by groups of 20 episodes, so that
    only the agent's paddle (byte 51) separates most targets; its move is 6 units per action plus ``momentum``
    times its last move."""
    rng = np.random.default_rng(seed)
    ram = np.zeros((n, 11, 128), np.uint8)
    actions = rng.integers(0, 3, (n, 10))
    ram[:, :, [49, 50, 54]] = (np.arange(n) // 20)[:, None, None] * 3 + np.arange(11)[None, :, None]
    y = rng.integers(80, 120, n).astype(float)
    v = rng.choice([-6.0, 0.0, 6.0], n)
    for t in range(11):
        ram[:, t, 51] = y
        if t < 10:
            v = momentum * v + 6.0 * (actions[:, t] - 1)
            y = y + v
    return ram, actions


@pytest.mark.parametrize("momentum", [0.0, 1.0])
def test_ceilings_separate_the_velocity_blind_from_the_velocity_aware_transition(tmp_path, momentum):
    mod = _load()
    ram, actions = _episodes(momentum)
    train = tmp_path / "train.h5"
    with h5py.File(train, "w") as f:
        f["ram"], f["actions"] = ram, actions
    got = mod.ceilings(ram, actions, str(train))
    blind = got[1, "position and action (no velocity)"]
    assert got[1, "the RAM itself"] == 1.0
    assert got[1, "position, velocity and action"] == 1.0
    if momentum:
        assert blind < 0.6                      # the same position and action lead to three places
    else:
        assert blind == 1.0                     # the action alone decides the move


def test_group_mean_reads_the_fitted_means_and_the_overall_mean_for_unseen_keys():
    mod = _load()
    keys = np.array([[0, 1], [0, 1], [2, 3]])
    got = mod.group_mean(keys, np.array([1.0, 3.0, 10.0]), np.array([[0, 1], [2, 3], [9, 9]]))
    np.testing.assert_allclose(got, [2.0, 10.0, 14.0 / 3])


def test_mlp_probe_finds_a_nonlinear_signal_and_not_an_absent_one():
    mod = _load()
    rng = np.random.default_rng(0)
    z = rng.normal(size=(2000, 4))
    fit = np.arange(2000) < 1000
    assert mod.mlp_probe_r2(z, np.abs(z[:, 0]) + z[:, 1] ** 2, fit, steps=300) > 0.8
    assert mod.mlp_probe_r2(z, rng.normal(size=2000), fit, steps=300) < 0.1


def test_frames_check_matches_the_frame_to_its_step_and_not_the_next():
    mod = _load()
    ram, _ = _episodes(momentum=1.0, n=40)
    ram[:, :, 51] = np.random.default_rng(1).integers(60, 180, (40, 11))
    frames = np.zeros((40, 12, 3, 50, 50), np.uint8)
    for lag, expect_high in ((0, True), (1, False)):
        frames[:] = 0
        for e in range(40):
            for t in range(11 - lag):
                row = int(ram[e, t + lag, 51]) // 4                # frame t + 1 drawn from step t + lag
                frames[e, t + 1, :, row:row + 4, 44] = np.array([92, 186, 92], np.uint8)[:, None]
        corr = mod.frames_show_the_paddle(frames, ram)
        assert (corr > 0.99) if expect_high else (corr < 0.5)


class _MapsRun:
    """A stand-in Run whose 'slot maps' are the paddle's column of the previous frame, the current one, or both."""

    def __init__(self, frames: str):
        self.model = self
        self.encoder = self
        self.frames = frames

    def extract(self, obs):
        prev, cur = obs[:, 1, :, 44].float(), obs[:, 4, :, 44].float()    # green channel of each frame
        return {"both": torch.stack([prev, cur], 1), "current": cur[:, None]}[self.frames]


def _paddle_frames(ram: np.ndarray) -> np.ndarray:
    frames = np.zeros((len(ram), 12, 3, 50, 50), np.uint8)
    for e in range(len(ram)):
        for t in range(11):
            row = int(ram[e, t, 51]) // 4
            frames[e, t + 1, :, row:row + 4, 44] = np.array([92, 186, 92], np.uint8)[:, None]
    return frames


def test_slot_maps_probe_finds_the_velocity_only_where_both_frames_reach_the_maps(tmp_path):
    mod = _load()
    ram, actions = _episodes(momentum=1.0, n=80)
    frames = _paddle_frames(ram)
    train = tmp_path / "train.h5"
    with h5py.File(train, "w") as f:
        f["ram"], f["actions"], f["frames"] = ram[:60], actions[:60], frames[:60]
    both = mod.slot_maps_probe(_MapsRun("both"), frames[60:], ram[60:], str(train), steps=150)
    current = mod.slot_maps_probe(_MapsRun("current"), frames[60:], ram[60:], str(train), steps=150)
    assert both["position"] > 0.8 and current["position"] > 0.8
    assert both["velocity"] > 0.5 > current["velocity"]


@pytest.mark.slow
def test_frozen_maps_script_trains_on_the_shipped_cnn_and_reports(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("pong_frozen_maps", SCRIPT.parent / "pong_frozen_maps.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ram, actions = _episodes(momentum=1.0, n=120)
    frames = _paddle_frames(ram)
    for name, rows in (("train.h5", slice(0, 110)), ("test.h5", slice(110, 120))):
        with h5py.File(tmp_path / name, "w") as f:
            f["ram"], f["actions"], f["frames"] = ram[rows], actions[rows], frames[rows]
    mod.main("bf16", "1", str(tmp_path / "train.h5"), str(tmp_path / "test.h5"))
    out = capsys.readouterr().out
    assert "maps (110, 11, 3, 100)" in out and "epoch 0 loss" in out and "bf16 1 epochs: one-step H@1" in out
