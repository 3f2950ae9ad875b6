"""Every registered env id: Gymnasium's checker, render conventions, its spec, and seeded determinism."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import registry
from gymnasium.utils.env_checker import check_env

import actionbind.envs  # noqa: F401  (registers the ids)

IDS = sorted(k for k in registry if k.startswith("actionbind/"))
SLOW = {"actionbind/PickPlace-v0"}


def needs(env_id):
    if env_id in SLOW:
        pytest.importorskip("pybullet")


def test_the_five_envs_are_registered():
    assert IDS == ["actionbind/CubesEval-v0", "actionbind/CubesTrain-v0", "actionbind/PickPlace-v0",
                   "actionbind/ShapesEval-v0", "actionbind/ShapesTrain-v0"]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes")
def test_check_env_and_render_modes(env_id):
    needs(env_id)
    assert registry[env_id].max_episode_steps, env_id
    env = gym.make(env_id, render_mode="rgb_array")
    try:
        check_env(env.unwrapped)
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[-1] == 3
    finally:
        env.close()
    plain = gym.make(env_id)
    try:
        assert plain.unwrapped.render_mode is None
        plain.reset(seed=0)
        assert plain.render() is None
    finally:
        plain.close()
    with pytest.raises(Exception, match="render_mode"):
        gym.make(env_id, render_mode="ascii")


def _rollout(env_id, seed, steps=3):
    env = gym.make(env_id)
    try:
        env.action_space.seed(seed)
        obs, info = env.reset(seed=seed)
        out = [obs]
        for _ in range(steps):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            out.append((obs, reward, terminated, truncated))
            if terminated or truncated:
                break
        return out
    finally:
        env.close()


def _equal(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_rollout(env_id):
    needs(env_id)
    a, b, c = _rollout(env_id, 3), _rollout(env_id, 3), _rollout(env_id, 4)
    assert all(_equal(x, y) for x, y in zip(a, b)) and len(a) == len(b)
    assert not _equal(a[0], c[0])                                  # another seed, another start
