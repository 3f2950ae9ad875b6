"""The Cubes recipe of docs/protocol.md §G4: its constants, its matplotlib scene, the reference renderer, and
Pillow's LANCZOS and Agg's blend in numpy.

Both renderers stand on this module: :func:`render_cubes_reference` (here) follows the recipe literally, and
:class:`~actionbind.envs.cubes_fast.FastCubesRenderer` replays it with these pieces. :mod:`actionbind.envs.cubes_render`
describes the method and compares the two. This module never imports torch.
"""
from __future__ import annotations

import math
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
