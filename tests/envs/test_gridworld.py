import hashlib

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import actionbind.envs  # noqa: F401
from actionbind.envs import GRIDWORLD_IDS
from actionbind.envs.gridworld import GridWorld, STENCILS, position_action, render_shapes

# Golden vectors of the legacy mode (docs/protocol.md §G6: the original code's RNG streams).
GOLDEN = [
    (1, 0, [[3, 4], [0, 1], [3, 0], [4, 4], [1, 2]], [5, 11, 12, 8, 9, 11, 5, 15],
     [[3, 4], [0, 3], [2, 0], [4, 3], [1, 2]]),
    (1, 1, [[4, 2], [4, 3], [4, 1], [1, 0], [1, 1]], [16, 18, 0, 13, 10, 17, 7, 10],
     [[3, 2], [4, 2], [4, 1], [1, 0], [1, 2]]),
    (2, 0, [[0, 0], [3, 2], [3, 0], [2, 1], [4, 4]], [8, 15, 13, 8, 11, 18, 11, 8],
     [[0, 0], [3, 2], [1, 0], [2, 2], [4, 4]]),
    (2, 1, [[4, 3], [4, 2], [3, 3], [2, 1], [2, 4]], [17, 11, 15, 5, 7, 3, 6, 4],
     [[4, 2], [3, 1], [3, 2], [2, 0], [2, 4]]),
]


def legacy_episodes(seed, n):
    # Seed 1 made the 100-step train sets, seed 2 the 10-step eval sets; the action RNG carries over.
    steps = 100 if seed == 1 else 10
    env = gym.make("actionbind/ShapesTrain-v0", legacy=True)
    actions = np.random.RandomState(seed)
    out = []
    for e in range(n):
        _, info = env.reset(seed=seed if e == 0 else None)
        start, acts = info["positions"].tolist(), []
        for t in range(steps):
            a = int(actions.randint(20))
            acts.append(a)
            _, _, _, _, info = env.step(a)
            if t == 7:
                after = info["positions"].tolist()
        out.append((start, acts[:8], after))
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_legacy_golden_vectors(seed):
    got = legacy_episodes(seed, 2)
    for (s, e, start, acts, after) in [g for g in GOLDEN if g[0] == seed]:
        assert got[e] == (start, acts, after)


def test_shapes_frame_checksums():
    env = gym.make("actionbind/ShapesTrain-v0", legacy=True)
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.uint8 and obs.shape == (50, 50, 3)
    assert hashlib.md5(obs.tobytes()).hexdigest() == "b2fe1242f11408ff64c9226b8989e749"
    assert int(obs.astype(np.int64).sum()) == 131588
    obs, *_ = env.step(5)
    assert hashlib.md5(obs.tobytes()).hexdigest() == "a3f26164ab4f7de49eb6750df3c506bb"
    assert int(obs.astype(np.int64).sum()) == 131223


def test_stencil_footprints():
    assert [int(s.sum()) for s in STENCILS] == [69, 61, 121]
    assert STENCILS[0].sum(1).tolist() == [0, 5, 7, 9, 9, 9, 9, 9, 7, 5, 0]
    assert STENCILS[1].sum(1).tolist() == [1, 1, 3, 3, 5, 5, 7, 7, 9, 9, 11]


def test_spill_is_clipped_and_overwritten_in_order():
    # A square (object 2) at the bottom-right corner is clipped to 10 x 10.
    pos = np.array([[-1, -1], [-1, -1], [4, 4], [-1, -1], [-1, -1]])
    img = render_shapes(pos)
    assert (img.any(-1)).sum() == 100
    # The triangle (object 4) below a square (object 2) paints its apex over the square's spill.
    pos = np.array([[-1, -1], [-1, -1], [0, 0], [-1, -1], [1, 0]])
    img = render_shapes(pos)
    assert tuple(img[10, 5]) == (255, 127, 0)      # apex of the later object wins
    assert tuple(img[10, 0]) == (77, 175, 74)      # square spill elsewhere on that row


@pytest.mark.parametrize("env_id", [k for k in GRIDWORLD_IDS if "Shapes" in k])
def test_check_env(env_id):
    env = gym.make(env_id).unwrapped
    check_env(env, skip_render_check=False)


def test_cubes_check_env():
    pytest.importorskip("actionbind.envs.cubes_render")
    check_env(gym.make("actionbind/CubesEval-v0").unwrapped)


@pytest.mark.parametrize("legacy", [False, True])
def test_same_seed_same_episode(legacy):
    def run():
        env = gym.make("actionbind/ShapesEval-v0", legacy=legacy)
        obs, info = env.reset(seed=123)
        env.action_space.seed(7)
        frames, positions = [obs], [info["positions"]]
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            frames.append(obs)
            positions.append(info["positions"])
            assert r == 0.0 and not term
            done = trunc
        return np.stack(frames), np.stack(positions)

    (f1, p1), (f2, p2) = run(), run()
    assert len(f1) == 11  # 10-step eval episodes
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(p1, p2)


def test_reset_distribution_uses_only_env_rng():
    env = GridWorld()
    np.random.seed(0)
    a = env.reset(seed=5)[1]["positions"]
    np.random.seed(1)  # the global RNG must not matter
    b = env.reset(seed=5)[1]["positions"]
    np.testing.assert_array_equal(a, b)
    assert len({tuple(p) for p in a.tolist()}) == 5


def test_noop_rate_and_no_pushing():
    env = GridWorld()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    moved = []
    for _ in range(3000):
        before = env.positions.copy()
        a = int(rng.integers(20))
        _, _, _, _, info = env.step(a)
        changed = np.any(before != info["positions"], axis=1)
        assert changed.sum() <= 1 and (not changed.any() or changed[a // 4])
        moved.append(info["moved"])
    assert 0.28 < 1 - np.mean(moved) < 0.38  # about a third of random actions are no-ops


def test_position_action_uses_pre_move_position():
    env = gym.make("actionbind/ShapesTrain-v0", legacy=True)
    _, info = env.reset(seed=1)
    v = position_action(5, info["positions"])  # object 1 at (0, 1) moving right
    assert v.dtype == np.float32 and v.shape == (14,)
    assert np.flatnonzero(v).tolist() == [0, 6, 11]
    _, _, _, _, after = env.step(5)
    assert np.flatnonzero(position_action(5, after["positions"])).tolist() == [0, 7, 11]  # (0, 2) after
    # Batched form agrees with the scalar form.
    acts = np.array([[5, 3], [19, 0]])
    pos = np.stack([np.stack([info["positions"]] * 2)] * 2)
    batched = position_action(acts, pos)
    for i in range(2):
        for j in range(2):
            np.testing.assert_array_equal(batched[i, j], position_action(acts[i, j], info["positions"]))


def test_invalid_action_rejected():
    env = GridWorld()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(20)
