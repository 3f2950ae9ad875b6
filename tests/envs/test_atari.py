"""Atari envs (spec atari.md §1), preprocessing (§4) and warm-start policies (§3)."""

import importlib.util
import sys

import numpy as np
import pytest
from PIL import Image

from actionbind.envs.atari import (
    ACTION_MEANINGS, GAMES, EpsilonGreedy, PongTracker, SpaceInvadersSweeper, UniformRandom, make_atari_env,
    preprocess_frame, ram_positions, warmstart_policy,
)
from actionbind.errors import ActionbindError

needs_ale = pytest.mark.skipif(importlib.util.find_spec("ale_py") is None, reason="ale-py not installed")


def ram_with(**values):
    ram = np.zeros(128, np.uint8)
    for addr, v in values.items():
        ram[int(addr[1:])] = v
    return ram


# -- environment --------------------------------------------------------------------------------------------

def test_unknown_game_lists_known_ones():
    with pytest.raises(ActionbindError, match="pong, spaceinvaders"):
        make_atari_env("breakout")
    with pytest.raises(ActionbindError, match="unknown Atari game"):
        preprocess_frame(np.zeros((210, 160, 3), np.uint8), "Pong-v5")


def test_missing_ale_py_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ale_py", None)  # makes `import ale_py` raise ImportError
    with pytest.raises(ActionbindError, match=r"pip install 'actionbind\[atari\]'"):
        make_atari_env("pong")


@needs_ale
@pytest.mark.parametrize("game,frameskip", [("pong", 4), ("spaceinvaders", 3)])
def test_env_settings(game, frameskip):
    env = make_atari_env(game)
    try:
        kwargs = env.spec.kwargs
        assert env.spec.id == GAMES[game].env_id
        assert kwargs["frameskip"] == frameskip
        assert kwargs["repeat_action_probability"] == 0.0
        assert kwargs["full_action_space"] is False
        assert env.action_space.n == 6
        assert tuple(env.unwrapped.get_action_meanings()) == ACTION_MEANINGS
        obs, _ = env.reset(seed=0)
        assert obs.shape == (210, 160, 3) and obs.dtype == np.uint8
        assert env.unwrapped.ale.lives() == GAMES[game].start_lives
    finally:
        env.close()


@needs_ale
@pytest.mark.parametrize("game", ["pong", "spaceinvaders"])
def test_emulator_is_deterministic_and_seed_independent(game):
    env = make_atari_env(game)
    actions = np.random.default_rng(0).integers(6, size=120)

    def trajectory(seed):
        env.reset(seed=seed)
        return np.stack([(env.step(int(a)), env.unwrapped.ale.getRAM())[1] for a in actions])

    try:
        first = trajectory(1)
        assert np.array_equal(first, trajectory(12345))
        env.reset()  # a plain reset after play also returns to the same state
        again = np.stack([(env.step(int(a)), env.unwrapped.ale.getRAM())[1] for a in actions])
        assert np.array_equal(first, again)
    finally:
        env.close()


# -- preprocessing ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("game,rows", [("pong", (35, 190)), ("spaceinvaders", (30, 200))])
def test_preprocess_crops_rows_and_resizes(game, rows):
    rng = np.random.default_rng(0)
    frame = np.full((210, 160, 3), 255, np.uint8)             # outside the crop: white
    inside = rng.integers(0, 256, size=(rows[1] - rows[0], 160, 3), dtype=np.uint8)
    frame[rows[0]:rows[1]] = inside
    out = preprocess_frame(frame, game)
    assert out.shape == (3, 50, 50) and out.dtype == np.uint8 and out.flags.c_contiguous
    expected = np.asarray(Image.fromarray(inside).resize((50, 50), Image.Resampling.LANCZOS)).transpose(2, 0, 1)
    np.testing.assert_array_equal(out, expected)               # nothing outside the rows leaks in


def test_preprocess_rejects_wrong_shape():
    with pytest.raises(ActionbindError, match="210, 160, 3"):
        preprocess_frame(np.zeros((50, 50, 3), np.uint8), "pong")


# -- policies -----------------------------------------------------------------------------------------------

def test_pong_tracker_rule():
    p, rng = PongTracker(), np.random.default_rng(0)
    assert p.act(None, ram_with(r51=100, r54=0), rng) == 0                 # no ball in play
    assert p.act(None, ram_with(r51=120, r54=100), rng) == 2               # d = 27 > 4: paddle up
    assert p.act(None, ram_with(r51=80, r54=100), rng) == 3                # d = -13 < -4: paddle down
    assert p.act(None, ram_with(r51=95, r54=100), rng) == 0                # d = 2: stay
    assert p.act(None, ram_with(r51=97, r54=100), rng) == 0                # d = 4: stay (strict bound)
    assert p.act(None, ram_with(r51=98, r54=100), rng) == 2                # d = 5


def test_sweeper_rule_and_reset():
    p, rng = SpaceInvadersSweeper(), np.random.default_rng(0)
    p.reset(rng)
    assert p.act(None, ram_with(r28=35), rng) == 4                         # +1 at start: RIGHTFIRE
    assert p.act(None, ram_with(r28=80), rng) == 4
    assert p.act(None, ram_with(r28=115), rng) == 5                        # right wall: turn
    assert p.act(None, ram_with(r28=80), rng) == 5                         # keeps the direction
    assert p.act(None, ram_with(r28=40), rng) == 4                         # left wall: turn back
    p.act(None, ram_with(r28=117), rng)
    p.reset(rng)
    assert p.act(None, ram_with(r28=80), rng) == 4                         # direction reset per episode


def test_epsilon_greedy():
    rng = np.random.default_rng(0)
    ram = ram_with(r51=150, r54=100)                                       # tracker says 2
    assert {EpsilonGreedy(PongTracker(), 0.0).act(None, ram, rng) for _ in range(50)} == {2}
    uniform = [EpsilonGreedy(PongTracker(), 1.0).act(None, ram, rng) for _ in range(600)]
    assert set(uniform) == set(range(6))
    half = np.array([EpsilonGreedy(PongTracker(), 0.5).act(None, ram, rng) for _ in range(2000)])
    assert 0.52 < np.mean(half == 2) < 0.64                                # 0.5 + 0.5/6 ≈ 0.583
    with pytest.raises(ActionbindError, match="eps"):
        EpsilonGreedy(PongTracker(), 1.5)
    with pytest.raises(ActionbindError, match="no reset"):
        EpsilonGreedy(object())


def test_describe_is_recorded_metadata():
    d = EpsilonGreedy(PongTracker(), 0.5).describe()
    assert d == {"name": "epsilon_greedy", "kind": "scripted", "eps": 0.5,
                 "policy": {"name": "pong_tracker", "kind": "scripted", "deadzone": 4, "offset": 7,
                            "ram": {"paddle_y": 51, "ball_y": 54}}}
    assert EpsilonGreedy(UniformRandom()).describe()["kind"] == "uniform"
    assert SpaceInvadersSweeper().describe()["name"] == "spaceinvaders_sweeper"
    assert isinstance(warmstart_policy("pong"), PongTracker)
    assert isinstance(warmstart_policy("spaceinvaders", "uniform"), UniformRandom)
    with pytest.raises(ActionbindError, match="scripted, uniform"):
        warmstart_policy("pong", "a3c")


@needs_ale
def test_pong_tracker_concedes_no_point():
    """Spec §3 bound: at eps = 0 the tracker concedes no point in 3,000 steps (checked here over 1,500)."""
    env, policy, rng = make_atari_env("pong"), PongTracker(), np.random.default_rng(0)
    try:
        frame, _ = env.reset(seed=0)
        conceded, won = 0, 0
        for _ in range(1500):
            frame, reward, terminated, truncated, _ = env.step(policy.act(frame, env.unwrapped.ale.getRAM(), rng))
            conceded += reward < 0
            won += reward > 0
            assert not (terminated or truncated)
        assert conceded == 0 and won >= 3
    finally:
        env.close()


@needs_ale
def test_sweeper_scores_before_game_over():
    """Spec §3 bound: at eps = 0 the sweeper scores about 400 before game over (asserted loosely)."""
    env, policy, rng = make_atari_env("spaceinvaders"), SpaceInvadersSweeper(), np.random.default_rng(0)
    try:
        frame, _ = env.reset(seed=0)
        policy.reset(rng)
        score, done, steps = 0.0, False, 0
        while not done and steps < 5000:
            frame, reward, terminated, truncated, _ = env.step(policy.act(frame, env.unwrapped.ale.getRAM(), rng))
            score += reward
            done, steps = terminated or truncated, steps + 1
        assert done and 250 <= score <= 800
    finally:
        env.close()


# -- objects located by the RAM (binding analysis) ------------------------------------------------------------

def test_ram_positions_read_the_addresses():
    pos = ram_positions("pong", np.stack([ram_with(r51=120, r54=90, r49=70, r50=60), ram_with(r51=40)]))
    assert [o.name for o in GAMES["pong"].objects] == ["agent paddle", "ball", "computer paddle"]
    np.testing.assert_array_equal(pos[0], [[120, 0], [90, 70], [60, 0]])     # (row, column); untracked axis 0
    assert np.isnan(pos[1, 1]).all() and pos[1, 0, 0] == 40                  # no ball in play: off the screen
    si = ram_positions("spaceinvaders", ram_with(r28=77)[None])
    assert si.shape == (1, 1, 2) and si[0, 0].tolist() == [0, 77]
    with pytest.raises(ActionbindError, match="128"):
        ram_positions("pong", np.zeros((3, 64), np.uint8))


@needs_ale
def test_agent_position_follows_the_agents_actions():
    """The first object of each game is the one its actions move: RIGHT/LEFT change its RAM position."""
    for game, axis, moves in (("pong", 0, (2, 3)), ("spaceinvaders", 1, (2, 3))):
        env = make_atari_env(game)
        try:
            env.reset(seed=0)
            for _ in range(60):                               # past Space Invaders' frozen start
                env.step(0)
            seen = []
            for a in moves:
                for _ in range(8):
                    env.step(a)
                seen.append(ram_positions(game, env.unwrapped.ale.getRAM())[0, axis])
            assert seen[0] != seen[1], game
        finally:
            env.close()
