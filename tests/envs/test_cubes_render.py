"""3D Cubes rendering (spec gridworlds.md §4, golden checksums §6): the matplotlib reference and its fast replay."""

import hashlib

import matplotlib
import numpy as np
import pytest
from PIL import Image

from actionbind.envs import cubes_fast as cf
from actionbind.envs import cubes_recipe as recipe
from actionbind.envs import cubes_render as cr

MPL_OK = (3, 7) <= tuple(int(v) for v in matplotlib.__version__.split(".")[:2]) < (3, 9)
needs_mpl_37_38 = pytest.mark.skipif(not MPL_OK, reason="Cubes frames are pinned to matplotlib 3.7-3.8")

FRAME0 = np.array([[3, 4], [0, 1], [3, 0], [4, 4], [1, 2]])  # seed 1, episode 0 (legacy mode)
FRAME1 = np.array([[3, 4], [0, 2], [3, 0], [4, 4], [1, 2]])  # after action 5: object 1 moves right
GOLDEN = [(FRAME0, "bcd912955954b60a54e2fa8939713642", 1379214),
          (FRAME1, "b7ba5969fa8aa588e7220d7b81da1312", 1388258)]


def md5(frame):
    return hashlib.md5(np.ascontiguousarray(frame).tobytes()).hexdigest()


@pytest.fixture(scope="module")
def fast():
    return cf.fast_renderer()


def assert_same(positions, fast):
    ref, out = cr.render_cubes_reference(positions), fast.render(positions)
    diff = np.abs(ref.astype(int) - out.astype(int))
    where = np.asarray(positions).tolist()
    assert diff.max() == 0, f"{where}: {int((diff > 0).sum())} values differ, by up to {diff.max()}"
    return ref


@needs_mpl_37_38
@pytest.mark.parametrize("positions, digest, total", GOLDEN, ids=["frame0", "frame1"])
def test_reference_golden_checksums(positions, digest, total):
    frame = cr.render_cubes_reference(positions)
    assert (md5(frame), int(frame.sum())) == (digest, total)


@needs_mpl_37_38
@pytest.mark.parametrize("positions, digest, total", GOLDEN, ids=["frame0", "frame1"])
def test_fast_golden_checksums(positions, digest, total, fast):
    frame = cf.render_cubes_fast(positions)
    assert (md5(frame), int(frame.sum())) == (digest, total)


def test_dtype_shape_and_fresh_arrays(fast):
    a, b = fast.render(FRAME0), fast.render(FRAME1)
    ref = cr.render_cubes_reference(FRAME0)
    for frame in (a, b, ref):
        assert frame.dtype == np.uint8 and frame.shape == (50, 50, 3) and frame.flags.c_contiguous
    assert not np.shares_memory(a, b)
    assert np.array_equal(a, fast.render(FRAME0))  # no state leaks from one frame into the next


@needs_mpl_37_38
def test_reference_reused_figure_matches_a_fresh_one():
    positions = FRAME1
    cr.render_cubes_reference(FRAME0)
    reused = cr.render_cubes_reference(positions)
    fig, ax = recipe._new_scene()
    recipe._voxels(ax, positions)
    canvas = np.ascontiguousarray(recipe._draw(fig)[recipe.CROP][..., :3])
    fresh = np.asarray(Image.fromarray(canvas).resize((50, 50), Image.LANCZOS))
    assert np.array_equal(reused, fresh)


@needs_mpl_37_38
def test_fast_equals_reference_on_random_states(fast):
    # measured: bit-identical on all of 2000 random states, so the bound is exact equality
    stats = cr.compare_renderers(30, seed=123)
    assert stats["max_abs_pixel_diff"] == 0
    assert stats["mean_abs_pixel_diff"] == 0.0
    assert stats["frac_pixels_differing"] == 0.0
    assert stats["frac_frames_identical"] == 1.0
    assert stats["fast_ms_per_frame"] > 0 and stats["reference_ms_per_frame"] > 0


@needs_mpl_37_38
@pytest.mark.parametrize("pair", [
    [[2, 2], [3, 2]], [[3, 2], [2, 2]],  # neighbours along the plot's x axis (shared face), both colour orders
    [[2, 2], [2, 3]], [[2, 3], [2, 2]],  # neighbours along y
    [[2, 2], [3, 1]], [[1, 3], [2, 2]], [[0, 0], [1, 1]], [[4, 4], [3, 3]],  # diagonals, partly hidden
])
def test_occlusion_of_two_cubes(pair, fast):
    frame = assert_same(pair, fast)
    alone = [cr.render_cubes_reference([p]) for p in pair]
    assert not any(np.array_equal(frame, a) for a in alone)


@needs_mpl_37_38
@pytest.mark.parametrize("positions", [
    [[0, 0], [0, 1], [0, 2], [0, 3], [0, 4]],  # a row along y, at the back
    [[4, 4], [4, 3], [4, 2], [4, 1], [4, 0]],  # at the front, colours reversed
    [[0, 2], [1, 2], [2, 2], [3, 2], [4, 2]],  # a column along x
    [[2, 2], [1, 2], [3, 2], [2, 1], [2, 3]],  # a plus: the centre cube loses all four side faces
    [[0, 0], [0, 4], [4, 0], [4, 4], [2, 2]],  # corners, partly outside the crop
])
def test_lines_and_clusters(positions, fast):
    assert_same(positions, fast)


@needs_mpl_37_38
def test_fewer_objects(fast):
    assert_same([[1, 1]], fast)
    assert_same([[4, 0], [0, 4], [2, 2]], fast)


def test_invalid_positions_are_rejected(fast):
    for bad in ([[0, 0], [0, 0]], [[5, 0]], [[-1, 2]], np.zeros((6, 2), int), np.zeros((2, 3), int)):
        with pytest.raises(ValueError):
            fast.render(bad)
        with pytest.raises(ValueError):
            cr.render_cubes_reference(bad)


def test_lanczos_weights_reproduce_pillow(rng):
    kh, _ = recipe._lanczos_weights(recipe.CROP_W, 50)
    kv, _ = recipe._lanczos_weights(recipe.CROP_H, 50)
    for img in (rng.integers(0, 256, (240, 490, 3), dtype=np.uint8),
                (rng.random((240, 490, 3)) < 0.5).astype(np.uint8) * 255):  # hard edges: over- and undershoot
        scaled = img.transpose(0, 2, 1).astype(np.float64) @ (kh.T / 2 ** 22) + 0.5
        h = recipe._round(scaled)  # [240, 3, 50]
        out = recipe._round(np.einsum("py,ycj->pjc", kv / 2 ** 22, h) + 0.5).astype(np.uint8)
        assert np.array_equal(out, np.asarray(Image.fromarray(img).resize((50, 50), Image.LANCZOS)))


def test_random_states_are_valid():
    states = cr.random_states(50, seed=3)
    assert states.shape == (50, 5, 2) and states.min() >= 0 and states.max() <= 4
    assert all(len({tuple(p) for p in s}) == 5 for s in states.tolist())
    assert np.array_equal(states, cr.random_states(50, seed=3))
