"""Pick-and-place env (spec pickplace.md): scene, primitives, observations, tasks and experts."""

import importlib.metadata
import importlib.util
import sys

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image

import actionbind.envs  # noqa: F401  (registers the ids)
from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.env import validate_action
from actionbind.envs.pickplace.experts import NoisyDataPolicy, PlanExpert, tower_expert_action
from actionbind.envs.pickplace.observe import (
    COORDS, coord_channels, crop_box, factored_state, resize_matrix, resize_rgb,
)
from actionbind.envs.pickplace.tasks import OPTIMAL_ACTIONS, TASKS, columns, goal_reached, plan, zero_shot_goals
from actionbind.errors import ActionbindError

needs_pybullet = pytest.mark.skipif(importlib.util.find_spec("pybullet") is None, reason="pybullet not installed")
S = C.CUBE_SIZE


@pytest.fixture(scope="module")
def env():
    pytest.importorskip("pybullet")
    from actionbind.envs.pickplace.env import PickPlaceEnv

    e = PickPlaceEnv()
    yield e
    e.close()


def far_from(pos, k, xy):
    """Whether (x, y) is clear of every cube but k by at least 6 cm."""
    return all(np.linalg.norm(pos[j, :2] - xy) > 0.06 for j in range(len(pos)) if j != k)


def free_spot(pos, k):
    for x in np.linspace(0.38, 0.62, 9):
        for y in np.linspace(-0.12, 0.12, 9):
            if far_from(pos, k, np.array([x, y])) and np.linalg.norm(pos[k, :2] - (x, y)) > 0.06:
                return np.array([x, y])
    raise AssertionError("no free spot")


def stack_xy(*cubes_xyz):
    return np.array(cubes_xyz, dtype=float)


# -- pure parts (no simulator) ------------------------------------------------------------------------------

def test_unknown_task_lists_known_ones():
    with pytest.raises(ActionbindError, match="unknown pick-and-place task 'pyramid'.*tower, wall, stairs"):
        goal_reached("pyramid", np.zeros((6, 3)))
    from actionbind.envs.pickplace.env import PickPlaceEnv

    with pytest.raises(ActionbindError, match="known: tower"):
        PickPlaceEnv(task="pyramid")   # checked before any simulator is needed


def test_invalid_actions_raise():
    assert validate_action([0.5, 0.0]).shape == (2,)
    for bad, msg in [([np.nan, 0.0], "finite"), ([0.5, np.inf], "finite"), ([0.5, 0.0, 0.1], "shape"),
                     (0.5, "shape"), ("left", "metres")]:
        with pytest.raises(ActionbindError, match=msg):
            validate_action(bad)


def test_missing_robot_extra_names_the_install(monkeypatch):
    from actionbind.envs.pickplace import scene

    monkeypatch.setitem(sys.modules, "pybullet", None)   # makes `import pybullet` raise ImportError
    with pytest.raises(ActionbindError, match=r"pip install 'actionbind\[robot\]'"):
        scene.import_pybullet()
    monkeypatch.undo()

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    with pytest.raises(ActionbindError, match=r"example-robot-data.*pip install 'actionbind\[robot\]'"):
        scene.robot_share_dir()


def test_resize_matches_pil_and_torch_semantics():
    rng = np.random.default_rng(0)
    for h, w in [(18, 18), (25, 40), (90, 90), (19, 77)]:
        a = (rng.random((h, w)) * 255).astype(np.float32)
        pil = np.asarray(Image.fromarray(a, mode="F").resize((18, 18), Image.BILINEAR))
        ours = resize_matrix(h, 18, True) @ a @ resize_matrix(w, 18, True).T
        np.testing.assert_allclose(ours, pil, atol=1e-3)
    # plain bilinear (align_corners=False) reproduces a linear ramp away from the clamped borders
    w = resize_matrix(36, 18, False)
    np.testing.assert_allclose(w @ np.arange(36.0), np.arange(18) * 2 + 0.5)
    assert np.allclose(resize_matrix(40, 18, True).sum(1), 1) and np.allclose(w.sum(1), 1)
    img = np.full((30, 50, 3), 200, np.uint8)
    assert resize_rgb(img).shape == (3, 18, 18) and (resize_rgb(img) == 200).all()


def test_crop_boxes_pad_grow_and_shift():
    assert crop_box((40, 49), (40, 44)) == (36, 34, 54, 52)       # 10 x 5 px -> padded 18 x 13 -> grown 18 x 18
    assert crop_box((40, 60), (40, 44))[2] - crop_box((40, 60), (40, 44))[0] == 29  # 21 + 8 px, not grown
    assert crop_box((0, 3), (86, 89)) == (0, 72, 18, 90)          # shifted inside at the corner
    assert crop_box((0, 89), (0, 89)) == (0, 0, 90, 90)            # larger than the image: clipped


def test_coordinate_channels():
    box = np.array([10, 20, 46, 56])                               # 36 x 36 px
    ch = coord_channels(box)
    assert ch.shape == (4, 18, 18) and ch.dtype == np.float32
    lin = resize_matrix(36, 18, False) @ COORDS[20:56]
    np.testing.assert_allclose(ch[0], np.broadcast_to(lin, (18, 18)), rtol=1e-6)       # X along columns
    ylin = resize_matrix(36, 18, False) @ COORDS[10:46]
    np.testing.assert_allclose(ch[1], np.broadcast_to(ylin[:, None], (18, 18)), rtol=1e-6)  # Y along rows
    np.testing.assert_allclose(ch[2], -ch[0])
    np.testing.assert_allclose(ch[3], -ch[1])
    assert np.all(np.diff(ch[0], axis=1) > 0) and np.all(np.diff(ch[1], axis=0) > 0)
    assert (coord_channels(box, held=True) == 0).all()
    crops = np.full((6, 2, 3, 18, 18), 255, np.uint8)
    boxes = np.tile(box, (6, 2, 1)).astype(np.int16)
    held = np.array([0, 1, 0, 0, 0, 0], np.uint8)
    x = factored_state(crops, boxes, held)
    assert x.shape == (6, 14, 18, 18) and x.dtype == np.float32
    assert (x[:, [0, 1, 2, 7, 8, 9]] == 1).all()                 # RGB of views A and B
    assert (x[1, [3, 4, 5, 6, 10, 11, 12, 13]] == 0).all()       # held: coordinates zeroed
    np.testing.assert_allclose(x[0, 3], ch[0])


def test_goal_checks():
    floor = lambda x, y: (x, y, S / 2)  # noqa: E731
    far = [floor(0.40, -0.12), floor(0.60, 0.12), floor(0.40, 0.12), floor(0.60, -0.12), floor(0.5, 0.12),
           floor(0.5, -0.12)]
    tower = stack_xy(*[(0.5, 0.0, S / 2 + i * S) for i in range(4)], far[0], far[1])
    assert goal_reached("tower", tower) and not zero_shot_goals(tower)
    held = np.array([0, 0, 0, 1, 0, 0], bool)                    # the top cube in the hand: only 3 left
    assert not goal_reached("tower", tower, held)
    gap = tower.copy()
    gap[2, 2] += S                                               # levels 0, 1, 3: not a valid column
    assert not goal_reached("tower", gap)
    d = 0.032
    wall = stack_xy(*[(0.5, i * d, S / 2 + lv * S) for i in range(3) for lv in range(2)])
    assert goal_reached("wall", wall) and not goal_reached("three-towers", wall)
    stairs = stack_xy((0.5, 0, S / 2), (0.5, 0, 1.5 * S), (0.5, 0, 2.5 * S), (0.5, d, S / 2), (0.5, d, 1.5 * S),
                      (0.5, 2 * d, S / 2))
    assert goal_reached("stairs", stairs) and not goal_reached("wall", stairs)
    bent = stairs.copy()
    bent[5, :2] = (0.5 + d, d)                                   # third column beside, not in a row
    assert not goal_reached("stairs", bent)
    two = stack_xy(*[(0.45, 0, S / 2 + i * S) for i in range(3)], *[(0.55, 0, S / 2 + i * S) for i in range(3)])
    assert goal_reached("two-towers", two) and "two-towers" in zero_shot_goals(two)
    three = stack_xy(*[(x, 0, S / 2 + lv * S) for x in (0.40, 0.50, 0.60) for lv in range(2)])
    assert goal_reached("three-towers", three) and not goal_reached("wall", three)
    assert [c.height for c in columns(three)] == [2, 2, 2]


def test_plans_have_the_optimal_length():
    rng = np.random.default_rng(0)
    counts = {t: 0 for t in TASKS}
    for _ in range(30):
        xy = rng.uniform(0.395, 0.605, (6, 2)) - [0, 0.5]
        pos = np.c_[xy, np.full(6, S / 2)]
        for task in TASKS:
            moves = plan(task, pos)
            if moves is not None:
                counts[task] += 1
                assert 2 * len(moves) == OPTIMAL_ACTIONS[task]
                assert len({m.cube for m in moves}) == len(moves)
    assert all(v > 0 for v in counts.values())


def test_data_expert_builds_on_the_tallest_column():
    pos = stack_xy((0.5, 0, S / 2), (0.5, 0, 1.5 * S), (0.4, 0.1, S / 2), (0.6, 0.1, S / 2), (0.4, -0.1, S / 2),
                   (0.6, -0.1, S / 2))
    rng = np.random.default_rng(0)
    empty, held = np.zeros(6, bool), np.array([0, 0, 1, 0, 0, 0], bool)
    picks = {tuple(tower_expert_action(pos, empty, rng)) for _ in range(50)}
    assert (0.5, 0.0) not in picks and len(picks) == 4           # never from the tallest column
    for _ in range(10):
        np.testing.assert_allclose(tower_expert_action(pos, held, rng), (0.5, 0.0))   # onto its top
    policy = NoisyDataPolicy()
    acts = np.array([policy.act(pos, held, rng)[0] for _ in range(300)])
    off = np.linalg.norm(acts - (0.5, 0.0), axis=1)
    assert 0.5 < np.mean(off <= 0.01 + 1e-9) < 0.9                 # ~70 % expert, noise within 1 cm
    with pytest.raises(ActionbindError, match="p_expert"):
        NoisyDataPolicy(p_expert=1.5)


# -- the simulator ----------------------------------------------------------------------------------------------

@needs_pybullet
def test_deterministic_reset(env):
    obs1, info1 = env.reset(seed=7)
    env.step(info1["positions"][0, :2])                         # disturb the client in between
    obs2, info2 = env.reset(seed=7)
    np.testing.assert_array_equal(info1["positions"], info2["positions"])
    for k in obs1:
        np.testing.assert_array_equal(obs1[k], obs2[k])
    _, info3 = env.reset(seed=8)
    assert not np.allclose(info1["positions"], info3["positions"])
    xy = info1["positions"][:, :2]
    assert np.all(info1["positions"][:, 2] == pytest.approx(S / 2, abs=1e-3))
    dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(6, 1)]
    assert dist.min() >= C.SPAWN_MIN_DIST - 1e-3
    # a replay from the stored spawn gives the same start, and the same step outcome
    a = info1["positions"][2, :2]
    env.reset(seed=7)
    _, _, _, _, step1 = env.step(a)
    env.reset(options={"spawn": info1["spawn"], "yaw": info1["yaw"]})
    _, _, _, _, step2 = env.step(a)
    np.testing.assert_array_equal(step1["positions"], step2["positions"])


@needs_pybullet
def test_pick_then_place_moves_only_that_cube(env):
    _, info = env.reset(seed=1)
    before = info["positions"]
    k = 3
    obs, _, term, _, info = env.step(before[k, :2])
    assert info["action_type"] == "pick" and info["cube"] == k and not term
    assert info["held"].tolist() == [j == k for j in range(6)] and obs["held"][k] == 1
    others = [j for j in range(6) if j != k]
    np.testing.assert_allclose(info["positions"][others], before[others], atol=2e-3)
    target = free_spot(before, k)
    _, _, _, _, info = env.step(target)
    assert info["action_type"] == "place" and info["cube"] == k and not info["held"].any()
    after = info["positions"]
    np.testing.assert_allclose(after[k, :2], target, atol=5e-3)
    assert after[k, 2] == pytest.approx(S / 2, abs=2e-3)
    np.testing.assert_allclose(after[others], before[others], atol=2e-3)


@needs_pybullet
def test_stacked_cube_rests_on_the_one_below(env):
    _, info = env.reset(seed=2)
    pos = info["positions"]
    env.step(pos[0, :2])
    _, _, _, _, info = env.step(pos[1, :2])
    after = info["positions"]
    np.testing.assert_allclose(after[0, :2], after[1, :2], atol=5e-3)
    assert after[0, 2] == pytest.approx(1.5 * S, abs=2e-3) and after[1, 2] == pytest.approx(S / 2, abs=2e-3)
    np.testing.assert_allclose(after[1], pos[1], atol=2e-3)
    col = [c for c in columns(after) if 1 in c.cubes][0]
    assert col.cubes == (1, 0) and col.valid
    # the heightmap sees the stack: the next pick there takes the top cube
    _, _, _, _, info = env.step(after[1, :2])
    assert info["cube"] == 0


@needs_pybullet
def test_failed_grasp_and_clipping(env):
    _, info = env.reset(seed=3)
    spot = free_spot(info["positions"], 0)
    _, _, _, _, info = env.step(spot)
    assert info["action_type"] == "pick" and info["cube"] == -1 and not info["held"].any()
    _, _, _, _, info = env.step(np.array([0.9, -0.4]))          # outside: clipped to the corner
    assert info["clipped"] and info["action_type"] == "pick"
    np.testing.assert_allclose(info["action"], (0.65, -0.15))
    with pytest.raises(ActionbindError, match="finite"):
        env.step([np.nan, 0.0])


@needs_pybullet
def test_observation_crops(env):
    obs, info = env.reset(seed=4)
    assert env.observation_space.contains(obs)
    crops, boxes = obs["crops"], obs["boxes"]
    assert crops.shape == (6, 2, 3, 18, 18) and crops.dtype == np.uint8
    h, w = boxes[..., 2] - boxes[..., 0], boxes[..., 3] - boxes[..., 1]
    assert (h >= 18).all() and (w >= 18).all() and (boxes >= 0).all() and (boxes <= 90).all()
    seen = env.last_observation
    for k, body in enumerate(env.scene.cubes):
        for v in range(2):
            rows, cols = np.nonzero(seen.segs[v] == body)
            r0, c0, r1, c1 = boxes[k, v]
            assert r0 <= rows.min() - 4 or r0 == 0
            assert rows.max() + 4 < r1 or r1 == 90
            assert c0 <= cols.min() - 4 or c0 == 0
            # the crop centre shows the cube: its colour dominates the resized crop
            rgb = np.array(C.COLORS["distinct"][k][:3])
            centre = crops[k, v, :, 7:11, 7:11].reshape(3, -1).mean(1) / 255
            assert np.argmax(centre) == np.argmax(rgb) or k == 5
    x = factored_state(obs["crops"], obs["boxes"], obs["held"])
    # coordinate channels follow the boxes: the X channel's mean is the box's horizontal centre
    r0, c0, r1, c1 = boxes[0, 0]
    assert x[0, 3].mean() == pytest.approx(COORDS[c0:c1].mean(), abs=0.02)
    assert info["fallbacks"] == 0 and not seen.fallback.any()


@needs_pybullet
def test_held_cube_uses_the_in_hand_views(env):
    _, info = env.reset(seed=5)
    obs, _, _, _, info = env.step(info["positions"][0, :2])   # red cube
    assert info["cube"] == 0
    assert (obs["boxes"][0] == (0, 0, 90, 90)).all() and obs["held"].tolist() == [1, 0, 0, 0, 0, 0]
    x = factored_state(obs["crops"], obs["boxes"], obs["held"])
    assert (x[0, [3, 4, 5, 6, 10, 11, 12, 13]] == 0).all() and (x[1, 3:7] != 0).any()
    inhand = env.last_observation.inhand
    assert inhand.shape == (2, 90, 90, 3)
    for v in range(2):                                           # both views show red pixels
        px = inhand[v].reshape(-1, 3).astype(int)
        assert np.sum((px[:, 0] > 120) & (px[:, 1] < 60) & (px[:, 2] < 60)) > 50
    # the held cube is at the hand, far above the workspace; the goal checks ignore it
    assert info["positions"][0, 2] > 0.4


@needs_pybullet
def test_the_captured_state_redraws_the_observation(env):
    """Observations are drawn from env.last_state (float32, in a render-only scene), so a stored state redraws
    them bit for bit: here one with a held cube, whose in-hand views follow the arm and fingers."""
    from actionbind.envs.pickplace.simstate import ORN_GRID, SimState, StateRenderer

    _, info = env.reset(seed=5)
    _, _, _, _, info = env.step(info["positions"][0, :2])
    state, seen = env.last_state, env.last_observation
    assert state.held_cube == 0 and state.cube_pos.dtype == np.float32 and state.arm.dtype == np.float32
    np.testing.assert_array_equal(state.cube_pos, info["positions"].astype(np.float32))   # the stored positions
    assert np.all(state.cube_orn / np.float32(ORN_GRID) == np.round(state.cube_orn / np.float32(ORN_GRID)))
    stored = SimState.from_arrays({k: v[None] for k, v in state.arrays().items()}, 0)    # one row of a shard
    renderer = StateRenderer(env.config)
    try:
        again = renderer.observe(stored)
    finally:
        renderer.close()
    for k in ("crops", "boxes", "held", "fallback", "views", "segs", "inhand"):
        np.testing.assert_array_equal(getattr(again, k), getattr(seen, k), err_msg=k)


@needs_pybullet
def test_cube_outside_the_workspace_ends_the_episode(env):
    xy = np.array([[0.40, -0.10], [0.50, -0.10], [0.60, -0.10], [0.40, 0.10], [0.50, 0.10], [0.72, 0.10]])
    _, info = env.reset(options={"spawn": xy})
    assert info["invalid"]
    _, _, terminated, truncated, info = env.step(xy[0])
    assert terminated and not truncated and info["invalid"]


@needs_pybullet
def test_tower_expert_builds_the_tower(env, tmp_path):
    _, info = env.reset(seed=0)
    expert = PlanExpert("tower")
    assert expert.reset(info["positions"])
    steps = 0
    while not expert.done:
        _, reward, terminated, truncated, info = env.step(expert.act(info["positions"], info["held"]))
        steps += 1
    assert steps == 6 and info["success"] and terminated and reward == 1.0
    png = env.save_png(tmp_path / "tower.png")
    assert Image.open(png).size[0] > 500
    assert env.render() is None                                   # made without a render mode
    env.render_mode = "rgb_array"
    assert env.render().shape == (90, 180, 3)


@needs_pybullet
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_gym_make_and_check_env():
    from gymnasium.utils.env_checker import check_env

    e = gym.make("actionbind/PickPlace-v0", task="two-towers", colors="red", render_mode="rgb_array")
    assert e.unwrapped.task == "two-towers" and e.unwrapped.config.colors == "red"
    check_env(e.unwrapped, skip_render_check=True)
    e.close()
    with pytest.raises(ActionbindError, match="config fields"):
        gym.make("actionbind/PickPlace-v0", colour="red")


@pytest.mark.slow
@needs_pybullet
@pytest.mark.parametrize("task", TASKS)
def test_plan_experts_reach_their_goal(task):
    from actionbind.envs.pickplace.env import PickPlaceEnv

    e = PickPlaceEnv(task=task)
    ok = tried = 0
    for seed in range(6):
        _, info = e.reset(seed=seed)
        expert = PlanExpert(task)
        if not expert.reset(info["positions"]):
            continue
        tried += 1
        while not expert.done:
            _, _, terminated, truncated, info = e.step(expert.act(info["positions"], info["held"]))
            if terminated or truncated:
                break
        ok += info["success"]
    e.close()
    assert tried >= 3 and ok >= tried - (1 if task == "wall" else 0)
