"""3D Cubes frames: the matplotlib recipe of the paper's data, and a fast numpy replay that gives the same bytes.

The Cubes frames of Biza et al. (2022), "Binding Actions to Objects in World Models" (the 3D block-pushing world
of C-SWM), are matplotlib ``voxels`` renders squeezed to 50 x 50 by Pillow. The recipe, its golden checksums and
its version caveats are in ``docs/protocol.md`` (§G4, §G9).

:func:`render_cubes_reference` follows the recipe literally, one matplotlib 3D render per frame (about 11 ms
with the figure reused, about 22 ms with a new figure per frame). Matplotlib 3.7 and 3.8 reproduce the paper's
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
fill and outline blends of a cube, and the faces that neighbours share would wrongly stay. This module never
imports torch.
"""
from __future__ import annotations

import math
import time
import warnings

import numpy as np

GRID = 5
CUBE_COLOURS = ("purple", "green", "orange", "blue", "brown")  # face colour by object index (docs/protocol.md §G4)
CROP = (slice(215, 455), slice(80, 570))  # rows and cols of the 640 x 480 canvas
CROP_H, CROP_W = 240, 490
OUT = 50
_PREC = 22  # fractional bits of Pillow's 8-bit resampling weights
# side faces as (axis, high side) -> offset of the neighbour cell that would share them; bit b = b-th entry
_SIDES = {(0, 0): (-1, 0), (0, 1): (1, 0), (1, 0): (0, -1), (1, 1): (0, 1)}
_GOLDEN_STATE = ((3, 4), (0, 1), (3, 0), (4, 4), (1, 2))  # seed 1, episode 0, frame 0 (docs/protocol.md §G6)


def _check_positions(positions) -> np.ndarray:
    pos = np.asarray(positions)
    if pos.ndim != 2 or pos.shape[1] != 2 or not 1 <= len(pos) <= len(CUBE_COLOURS):
        raise ValueError(f"positions must be an int array [K, 2] with 1 <= K <= 5, got shape {pos.shape}")
    pos = pos.astype(np.int64)
    if pos.min() < 0 or pos.max() >= GRID or len({tuple(p) for p in pos.tolist()}) != len(pos):
        raise ValueError(f"positions must be distinct cells of the {GRID}x{GRID} grid, got {pos.tolist()}")
    return pos


# -- the matplotlib scene --------------------------------------------------------------------------------------------
def _new_scene(transparent: bool = False):
    """Figure and 3D axes of the recipe; ``transparent`` hides figure, axes patch, panes and axis lines."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not (3, 7) <= tuple(int(v) for v in matplotlib.__version__.split(".")[:2]) < (3, 9):
        warnings.warn(f"matplotlib {matplotlib.__version__}: the paper's Cubes frames are reproduced only by "
                      "matplotlib 3.7-3.8 (docs/protocol.md §G4)", RuntimeWarning, stacklevel=3)
    fig = Figure()  # default 6.4 x 4.8 in at 100 dpi: 640 x 480
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0, 1, 1], projection="3d")
    if transparent:
        fig.patch.set_alpha(0.0)
        ax.patch.set_alpha(0.0)
        ax.set_axis_off()
    else:
        ax.xaxis.set_pane_color((1.0, 1.0, 1.0, 1.0))
        ax.yaxis.set_pane_color((1.0, 1.0, 1.0, 1.0))
        ax.zaxis.set_pane_color((0.5, 0.5, 0.5, 1.0))
        ax.zaxis.line.set_linewidth(0)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
    return fig, ax


def _draw(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())


def _voxels(ax, positions, colours=CUBE_COLOURS):
    """``voxels`` with object i at [row_i, col_i, 0] coloured ``colours[i]``; returns {(r, c, 0): collection}."""
    filled = np.zeros((GRID, GRID, GRID), dtype=bool)
    facecolors = np.empty(filled.shape, dtype=object)
    for i, (r, c) in enumerate(positions):
        filled[r, c, 0] = True
        facecolors[r, c, 0] = colours[i % len(colours)]
    return ax.voxels(filled, facecolors=facecolors, edgecolor="k")


class _Reference:
    """One figure for all frames; removing the previous voxel collections leaves it as good as new."""

    def __init__(self):
        import matplotlib.style

        with matplotlib.style.context("default"):  # the recipe assumes default rcParams
            self.fig, self.ax = _new_scene()
        self.polys = {}

    def canvas(self, positions) -> np.ndarray:
        import matplotlib.style

        with matplotlib.style.context("default"):
            for poly in self.polys.values():
                poly.remove()
            self.polys = _voxels(self.ax, positions)
            return _draw(self.fig)[..., :3]


_REFERENCE: _Reference | None = None


def render_cubes_reference(positions) -> np.ndarray:
    """A Cubes frame by the matplotlib recipe of docs/protocol.md §G4 (Agg, 640 x 480, crop, Pillow LANCZOS).

    ``positions``: int array [K, 2] of [row, col]; row is the plot's x axis, col its y axis, layer z = 0, and
    object i is coloured ``CUBE_COLOURS[i]``. Returns uint8 (50, 50, 3), HWC: the LANCZOS output itself, i.e.
    the recipe's float frame times 255.
    """
    from PIL import Image

    global _REFERENCE
    pos = _check_positions(positions)
    if _REFERENCE is None:
        _REFERENCE = _Reference()
    crop = np.ascontiguousarray(_REFERENCE.canvas(pos)[CROP])
    lanczos = getattr(Image, "Resampling", Image).LANCZOS
    return np.asarray(Image.fromarray(crop).resize((OUT, OUT), lanczos), dtype=np.uint8)


# -- Pillow's LANCZOS and Agg's blend, in numpy ----------------------------------------------------------------------
def _lanczos_weights(in_size: int, out_size: int):
    """Pillow's integer LANCZOS weights as an [out, in] float64 matrix, and each output's input window."""
    def sinc(x):
        return 1.0 if x == 0.0 else math.sin(x * math.pi) / (x * math.pi)

    scale = in_size / out_size
    filterscale = max(scale, 1.0)
    support = 3.0 * filterscale
    ss = 1.0 / filterscale
    weights, windows = np.zeros((out_size, in_size)), []
    for o in range(out_size):
        centre = (o + 0.5) * scale
        lo, hi = max(int(centre - support + 0.5), 0), min(int(centre + support + 0.5), in_size)
        w = []
        for x in range(lo, hi):
            t = (x - centre + 0.5) * ss
            w.append(sinc(t) * sinc(t / 3.0) if -3.0 <= t < 3.0 else 0.0)
        total = 0.0
        for v in w:  # summed left to right, as Pillow does
            total += v
        for x, v in zip(range(lo, hi), w):
            k = v / total if total != 0.0 else v
            weights[o, x] = int(k * (1 << _PREC) + (0.5 if k >= 0 else -0.5))
        windows.append((lo, hi))
    return weights, windows


def _round(acc: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Pillow's rounding and clipping after a pass, for an accumulator scaled by 2**-22 and offset by 0.5."""
    out = np.floor(acc, out=acc if out is None else out)
    np.maximum(out, 0.0, out=out)
    return np.minimum(out, 255.0, out=out)


def _blend(dst: np.ndarray, colour: np.ndarray, cover: np.ndarray) -> np.ndarray:
    """Agg's plain blend of an opaque colour with coverage ``cover`` (0..255) over an opaque canvas value."""
    out = (256 * colour * cover + 255 * dst * (256 - cover)) // (65280 + cover)
    return np.where(cover == 255, colour, out)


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
    from actionbind.envs.cubes_fast import fast_renderer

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
