"""3D Cubes frames: the matplotlib recipe of the paper's data, and a fast numpy replay that gives the same bytes.

The Cubes frames of Biza et al. (2022), "Binding Actions to Objects in World Models" (the 3D block-pushing world
of C-SWM), are matplotlib ``voxels`` renders squeezed to 50 x 50 by Pillow. The recipe, its golden checksums and
its version caveats are in ``docs/protocol.md`` (§G4, §G9).

:func:`render_cubes_reference` (in :mod:`actionbind.envs.cubes_recipe`, with the recipe's constants and scene)
follows the recipe literally, one matplotlib 3D render per frame (about 11 ms with the figure reused, about 22 ms
with a new figure per frame). Matplotlib 3.7 and 3.8 reproduce the paper's
matplotlib 3.5.1 frames bit for bit. From 3.9 on, ``voxels`` autoscales z to the filled layer only, so the cubes
become tall pillars, and the pane and axis-line geometry moves too; a warning is issued there, and the ``cubes``
extra (``pip install -e ".[cubes]"``) pins ``matplotlib>=3.7,<3.9``.

:class:`~actionbind.envs.cubes_fast.FastCubesRenderer` (in :mod:`actionbind.envs.cubes_fast`) replays that
render with numpy, in under 1 ms per frame. ``voxels`` autoscales to
the full 5 x 5 x 5 grid whatever is filled, so the projection never depends on the state, and every drawing
operation can be recorded once with matplotlib:

* the background (panes and axis lines, no cubes) is rendered once;
* for each cell and face direction, the anti-aliasing coverage of the face fill and of its black outline is read
  from renders on a transparent canvas (there, the alpha that Agg writes is the coverage itself);
* Agg paints an opaque colour ``c`` with partial coverage ``a`` over an opaque pixel ``d`` as
  ``(256*c*a + 255*d*(256-a)) // (65280+a)`` and copies it under full coverage; the replay uses that integer
  rule, in matplotlib's order: cubes by the key Axes3D sorts the per-voxel collections with (their minimum
  projected depth, far first), faces by their mean projected depth, fill then outline. The side faces that two
  adjacent cubes share are left out, as ``voxels`` does; this changes the pixels along the seam, so the ops are
  compiled per (cell, faces left out), 256 cases;
* a pixel that some op covers fully ends with a colour that does not depend on what lies below (a palette entry
  per cube colour); the few hundred anti-aliased pixels of a cube keep their short chain of blends, each a
  look-up in a (colour channel, coverage, canvas value) table;
* Pillow's LANCZOS is reproduced with Pillow's own fixed-point weights (22 fractional bits; horizontal pass
  first, rounding and clipping after each pass) as float64 matrix products, which are exact on these integers.
  Before rounding a pass is linear, so a frame only corrects the background's accumulators around its cubes.

There is no residual error: on matplotlib 3.7/3.8 the replay is bit-identical to the reference (all 2000 random
states of ``compare_renderers(2000)``, and the golden checksums). Its assumptions (draw order, Agg's blend,
Pillow's weights) are checked after each build against one reference render (``verify=True``). Compositing
pre-rendered RGBA cube sprites instead would not be exact: Agg truncates to 8 bits after each of the up to 12
fill and outline blends of a cube, and the faces that neighbours share would wrongly stay.

This module hands on the reference renderer and the recipe's constants and compares the two renderers
(:func:`compare_renderers`). It never imports torch.
"""
from __future__ import annotations

import time

import numpy as np

# the recipe and the fast replay live below this module, so the arrows point one way: render -> fast -> recipe;
# the recipe's public names are handed on here, where callers have always found them
from actionbind.envs.cubes_fast import fast_renderer
from actionbind.envs.cubes_recipe import (CROP, CROP_H, CROP_W, CUBE_COLOURS, GRID, OUT,  # noqa: F401
                                          render_cubes_reference)


# -- agreement and speed ---------------------------------------------------------------------------------------------
def random_states(num_states: int, seed: int = 0, num_objects: int = 5) -> np.ndarray:
    """[N, K, 2] valid states (K objects on distinct cells), drawn with ``np.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    cells = np.stack([rng.choice(GRID * GRID, size=num_objects, replace=False) for _ in range(num_states)])
    return np.stack(np.divmod(cells, GRID), axis=-1).reshape(num_states, num_objects, 2)


def time_renderers(states, chunk: int = 50) -> dict:
    """Render ``states`` with both renderers, alternating chunks so both see the same machine load.

    Returns both frame stacks, ms per frame of each, and the shared fast renderer's build time (its build is
    outside the clock).
    """
    fast = fast_renderer()
    render_cubes_reference(states[0])  # the reference figure is made outside the clock too
    frames = {"fast": [], "reference": []}
    seconds = {"fast": 0.0, "reference": 0.0}
    for start in range(0, len(states), chunk):
        for name, fn in (("fast", fast.render), ("reference", render_cubes_reference)):
            t0 = time.perf_counter()
            frames[name].extend(fn(s) for s in states[start:start + chunk])
            seconds[name] += time.perf_counter() - t0
    return {"fast": np.stack(frames["fast"]), "reference": np.stack(frames["reference"]),
            "fast_ms_per_frame": 1e3 * seconds["fast"] / len(states),
            "reference_ms_per_frame": 1e3 * seconds["reference"] / len(states),
            "fast_build_s": fast.build_seconds}


def compare_renderers(num_states: int, seed: int = 0) -> dict:
    """Agreement (0-255 scale, all pixels and channels) and speed of fast vs reference on random states."""
    run = time_renderers(random_states(num_states, seed))
    diff = np.abs(run["fast"].astype(np.int16) - run["reference"].astype(np.int16))
    return {
        "num_states": int(num_states),
        "seed": int(seed),
        "max_abs_pixel_diff": int(diff.max()),
        "mean_abs_pixel_diff": float(diff.mean()),
        "frac_pixels_differing": float((diff.max(axis=-1) > 0).mean()),
        "frac_frames_identical": float((diff.reshape(len(diff), -1).max(axis=1) == 0).mean()),
        "reference_ms_per_frame": run["reference_ms_per_frame"],
        "fast_ms_per_frame": run["fast_ms_per_frame"],
        "speedup": run["reference_ms_per_frame"] / run["fast_ms_per_frame"],
        "fast_build_s": run["fast_build_s"],
    }
