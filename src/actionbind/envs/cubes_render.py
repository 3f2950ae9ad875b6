"""3D Cubes frames: the matplotlib reference recipe and a fast, bit-exact re-implementation of it.

The paper's Cubes data (Biza et al. 2022, "Binding Actions to Objects in World Models"; the recipe is the one of
the C-SWM block-pushing world) are matplotlib ``voxels`` renders squeezed to 50 x 50 by Pillow. The exact recipe,
its golden checksums and its version caveats are in ``shared/spec/gridworlds.md`` sections 4 and 6.

:func:`render_cubes_reference` follows that recipe literally (one 3D render per frame, about 20-25 ms).
Matplotlib 3.7 and 3.8 reproduce the paper's matplotlib 3.5.1 frames bit for bit. From 3.9 on ``voxels``
autoscales z to the filled layer only (cubes become tall pillars) and the pane/axis-line geometry moves, so
the frames differ; a warning is issued there and the package pins ``matplotlib>=3.7,<3.9``.

:class:`FastCubesRenderer` produces the same bytes about 30-50x faster. Because ``voxels`` always autoscales to
the full 5 x 5 x 5 grid, the projection never depends on the state, so every drawing operation of a frame can
be recorded once with matplotlib and replayed with numpy:

* the background (panes and axis lines, no cubes) is rendered once;
* for every cell and every face direction, the anti-aliasing coverage of the face fill and of its black
  outline is captured from renders on a transparent canvas (the alpha channel of Agg's output is the coverage);
* Agg paints opaque colours with a known integer "plain" blend,
  ``out = (256*c*a + 255*d*(256-a)) // (65280+a)`` for a partial cover ``a`` and a plain copy for full cover;
  the fast renderer applies the same integer formula in the same order as matplotlib: cubes by the depth key
  Axes3D uses to sort the per-voxel collections (min projected z), faces by their mean projected z, fill then
  outline, and faces shared by two adjacent cubes left out as ``voxels`` does;
* per (cell, missing-face set) the operations are folded: pixels that some op covers fully get a constant
  colour, the few hundred anti-aliased pixels per cube keep a short chain of integer blends;
* Pillow's LANCZOS resize is reproduced with its own fixed-point weights (22 fractional bits, rounding and
  clipping after each pass, horizontal pass first) as exact float64 matrix products, recomputed only around
  the cubes on top of the resized background.

So the fast output is expected to be bit-identical to the reference; :func:`compare_renderers` measures it.
The only assumptions are matplotlib's drawing order and Agg's blend, both checked at build time against one
reference render (``verify=True``). Nothing here imports torch.
"""
from __future__ import annotations

import math
import time
import warnings

import numpy as np

GRID = 5
CUBE_COLOURS = ("purple", "green", "orange", "blue", "brown")  # by object index (spec section 4)
CROP = (slice(215, 455), slice(80, 570))  # rows, cols of the 640 x 480 canvas
CROP_H, CROP_W = 240, 490
OUT = 50
_PREC = 22  # Pillow's fixed-point precision for 8-bit resampling: 32 - 8 - 2 bits
_SIDES = {(0, 0): (-1, 0), (0, 1): (1, 0), (1, 0): (0, -1), (1, 1): (0, 1)}  # (axis, high side) -> neighbour


def _check_positions(positions) -> np.ndarray:
    pos = np.asarray(positions)
    if pos.ndim != 2 or pos.shape[1] != 2 or not 1 <= len(pos) <= len(CUBE_COLOURS):
        raise ValueError(f"positions must be an int array [K, 2] with 1 <= K <= 5, got shape {pos.shape}")
    pos = pos.astype(np.int64)
    if pos.min() < 0 or pos.max() >= GRID or len({tuple(p) for p in pos.tolist()}) != len(pos):
        raise ValueError(f"positions must be distinct cells of the {GRID}x{GRID} grid, got {pos.tolist()}")
    return pos


# --------------------------------------------------------------------------------------------------------------
# the matplotlib scene
# --------------------------------------------------------------------------------------------------------------
def _new_scene(transparent: bool = False):
    """Figure + 3D axes of the recipe; ``transparent`` hides figure, axes patch, panes and axis lines."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not (3, 7) <= tuple(int(v) for v in matplotlib.__version__.split(".")[:2]) < (3, 9):
        warnings.warn(f"matplotlib {matplotlib.__version__}: the paper's Cubes frames are reproduced only with "
                      "matplotlib 3.7-3.8 (see spec gridworlds.md section 4)", RuntimeWarning, stacklevel=3)
    fig = Figure()  # default 6.4 x 4.8 in at 100 dpi -> 640 x 480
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
    filled = np.zeros((GRID, GRID, GRID), dtype=bool)
    facecolors = np.empty(filled.shape, dtype=object)
    for i, (r, c) in enumerate(positions):
        filled[r, c, 0] = True
        facecolors[r, c, 0] = colours[i % len(colours)]
    return ax.voxels(filled, facecolors=facecolors, edgecolor="k")


class _Reference:
    """One reusable figure; the voxel collections are removed between frames (bit-identical to a new figure)."""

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
    """Render a Cubes frame with the matplotlib recipe of spec section 4.

    ``positions`` is an int array [K, 2] of [row, col] (row -> plot x, col -> plot y, layer z = 0; object i is
    coloured ``CUBE_COLOURS[i]``). Returns uint8 (50, 50, 3), HWC: the Pillow LANCZOS output itself, which is
    the spec's float frame times 255.
    """
    from PIL import Image

    global _REFERENCE
    pos = _check_positions(positions)
    if _REFERENCE is None:
        _REFERENCE = _Reference()
    crop = np.ascontiguousarray(_REFERENCE.canvas(pos)[CROP])
    resample = getattr(Image, "Resampling", Image).LANCZOS
    return np.asarray(Image.fromarray(crop).resize((OUT, OUT), resample), dtype=np.uint8)


# --------------------------------------------------------------------------------------------------------------
# Pillow LANCZOS, reproduced exactly
# --------------------------------------------------------------------------------------------------------------
def _lanczos_weights(in_size: int, out_size: int):
    """Pillow's integer LANCZOS weights as an [out, in] float64 matrix, plus each output's input window."""
    def sinc(x):
        return 1.0 if x == 0.0 else math.sin(x * math.pi) / (x * math.pi)

    scale = in_size / out_size
    filterscale = max(scale, 1.0)
    support = 3.0 * filterscale
    weights = np.zeros((out_size, in_size))
    windows = []
    for o in range(out_size):
        centre = (o + 0.5) * scale
        lo = max(int(centre - support + 0.5), 0)
        hi = min(int(centre + support + 0.5), in_size)
        w = []
        for x in range(lo, hi):
            t = (x - centre + 0.5) / filterscale
            w.append(sinc(t) * sinc(t / 3.0) if -3.0 <= t < 3.0 else 0.0)
        total = 0.0
        for v in w:  # summed in order, like the C code
            total += v
        for x, v in zip(range(lo, hi), w):
            k = v / total if total != 0.0 else v
            weights[o, x] = int(k * (1 << _PREC) + (0.5 if k >= 0 else -0.5))
        windows.append((lo, hi))
    return weights, windows


def _to_uint8(acc: np.ndarray) -> np.ndarray:
    """Round and clip (in place) a fixed-point accumulator the way Pillow does between and after passes."""
    acc += 1 << (_PREC - 1)
    acc *= 1.0 / (1 << _PREC)  # a power of two: exact
    np.floor(acc, out=acc)
    return np.clip(acc, 0, 255, out=acc)


# --------------------------------------------------------------------------------------------------------------
# the fast renderer
# --------------------------------------------------------------------------------------------------------------
def _blend(dst: np.ndarray, colour: np.ndarray, cover: np.ndarray) -> np.ndarray:
    """Agg's plain blend of an opaque colour with coverage ``cover`` over an opaque canvas (int arrays)."""
    out = (256 * colour * cover + 255 * dst * (256 - cover)) // (65280 + cover)
    return np.where(cover == 255, colour, out)


class FastCubesRenderer:
    """Replays the matplotlib Cubes render with numpy (see the module docstring); same output, ~20x+ faster.

    Built in well under a second from about a hundred small matplotlib renders. Per (cell, set of faces removed
    by neighbours) a program is compiled on first use and cached (at most 256 of them, ~0.1 MB each);
    ``precompile=True`` compiles all of them up front (about a second more).
    """

    def __init__(self, verify: bool = True, precompile: bool = False):
        import matplotlib.style

        t0 = time.perf_counter()
        with matplotlib.style.context("default"):
            self._capture()
        self._init_blend_table()
        self._init_resize()
        self._programs = {}
        if precompile:
            for cell in self._cells:
                nbs = [(axis, side) for (axis, side) in _SIDES if self._neighbour(cell, (axis, side)) is not None]
                for m in range(1 << len(nbs)):
                    self._program(cell, frozenset(d for b, d in enumerate(nbs) if m >> b & 1))
        self.build_seconds = time.perf_counter() - t0
        if verify:
            self.verify()

    # -- capture with matplotlib ---------------------------------------------------------------------------
    def _capture(self):
        fig, ax = _new_scene()
        _voxels(ax, [])  # empty grid: same autoscaled limits, no cubes
        self._bg = np.ascontiguousarray(_draw(fig)[CROP][..., :3])
        fig, ax = _new_scene(transparent=True)
        # lone cubes, each voxels call on cells three apart, so every cell gets all six faces
        polys = {}
        for a in range(3):
            for b in range(3):
                cells = [(r, c) for r in range(a, GRID, 3) for c in range(b, GRID, 3)]
                for (r, c, _), poly in _voxels(ax, cells, ("purple",)).items():
                    polys[(r, c)] = poly
        _draw(fig)
        self._cells = sorted(polys)
        self._bbox, self._dirs, self._face_order, depth = {}, {}, {}, {}
        from mpl_toolkits.mplot3d import proj3d

        for cell, poly in polys.items():
            depth[cell] = poly.do_3d_projection()  # Axes3D sorts collections by this, far first
            v = np.concatenate([poly.get_transform().transform(p.vertices) for p in poly.get_paths()])
            rows, cols = fig.bbox.height - v[:, 1] - CROP[0].start, v[:, 0] - CROP[1].start
            self._bbox[cell] = (max(int(rows.min()) - 3, 0), min(int(rows.max()) + 5, CROP_H),
                                max(int(cols.min()) - 3, 0), min(int(cols.max()) + 5, CROP_W))
            dirs, mean_z = [], []
            for sl in poly._segslices:  # faces in construction order (private, stable in 3.5-3.8)
                face = poly._vec[:3, sl].T
                axis = next(k for k in range(3) if np.all(face[:, k] == face[0, k]))
                dirs.append((axis, int(face[0, axis] > (cell[0], cell[1], 0)[axis])))
                mean_z.append(np.average(proj3d.proj_transform(*face.T, ax.M)[2]))
            self._dirs[cell] = dirs
            # faces sorted far first (stable, as in Poly3DCollection); removing faces keeps the relative order
            self._face_order[cell] = [dirs[j] for j in sorted(range(len(dirs)), key=lambda j: mean_z[j],
                                                              reverse=True)]
        self._draw_order = sorted(self._cells, key=lambda cell: depth[cell], reverse=True)
        self._rank = {cell: i for i, cell in enumerate(self._draw_order)}
        # shaded face colours (Agg rounds them to uint8 as floor(255 x + 0.5)) and the outline colour
        self._colours = {}
        for ci, name in enumerate(CUBE_COLOURS):
            poly = _voxels(ax, [(2, 2)], (name,))[(2, 2, 0)]
            for d, rgba in zip(self._dirs[(2, 2)], poly._facecolor3d):
                self._colours[(ci, d)] = np.floor(np.asarray(rgba[:3]) * 255 + 0.5).astype(np.int32)
            edge = poly._edgecolor3d[0]
            poly.remove()
        self._edge = np.floor(np.asarray(edge[:3]) * 255 + 0.5).astype(np.int32)
        # coverage of each face's fill and outline: render groups of cells whose boxes do not overlap
        groups = []
        for cell in self._cells:
            for g in groups:
                if not any(self._overlap(cell, o) for o in g):
                    g.append(cell)
                    break
            else:
                groups.append([cell])
        self._cover = {}
        for group in groups:
            for cell, poly in polys.items():
                poly.set_visible(cell in group)
            for j in range(6):
                for kind in (0, 1):
                    for cell in group:
                        colours = np.zeros((6, 4))
                        colours[j] = (0.5, 0.5, 0.5, 1.0) if kind == 0 else (0.0, 0.0, 0.0, 1.0)
                        zero = np.zeros((6, 4))
                        polys[cell].set_facecolor(colours if kind == 0 else zero)
                        polys[cell].set_edgecolor(zero if kind == 0 else colours)
                    alpha = _draw(fig)[CROP][..., 3].copy()
                    for cell in group:
                        y0, y1, x0, x1 = self._bbox[cell]
                        self._cover[(cell, self._dirs[cell][j], kind)] = alpha[y0:y1, x0:x1].astype(np.int32)
                        alpha[y0:y1, x0:x1] = 0
                    if alpha.any():
                        raise RuntimeError("cube coverage leaks outside its bounding box")

    def _overlap(self, a, b) -> bool:
        (a0, a1, a2, a3), (b0, b1, b2, b3) = self._bbox[a], self._bbox[b]
        return a0 < b1 and b0 < a1 and a2 < b3 and b2 < a3

    def _neighbour(self, cell, d):
        if d[0] == 2:
            return None
        dr, dc = _SIDES[d]
        r, c = cell[0] + dr, cell[1] + dc
        return (r, c) if 0 <= r < GRID and 0 <= c < GRID else None

    # -- per-cell programs ---------------------------------------------------------------------------------
    def _program(self, cell, missing: frozenset):
        """Compile the fill/outline ops of a cube at ``cell`` without the faces in ``missing``, all colours."""
        key = (cell, missing)
        prog = self._programs.get(key)
        if prog is not None:
            return prog
        y0, y1, x0, x1 = self._bbox[cell]
        ops = [(d, kind) for d in self._face_order[cell] if d not in missing for kind in (0, 1)]
        cover = np.stack([self._cover[(cell, d, kind)] for d, kind in ops]).reshape(len(ops), -1)
        colours = np.stack([np.stack([self._colours[(ci, d)] if kind == 0 else self._edge
                                      for ci in range(len(CUBE_COLOURS))]) for d, kind in ops])  # [op, 5, 3]
        rows, cols = np.divmod(np.arange(cover.shape[1]), x1 - x0)
        flat = (rows + y0) * CROP_W + cols + x0
        touched, full = (cover > 0).any(0), (cover == 255).any(0)
        # pixels fully covered by some op do not depend on what lies below: their value is fixed by the ops from
        # the last full cover on; pixels sharing that op sequence share a palette entry
        const = np.flatnonzero(touched & full)
        seq = cover[:, const]
        last_full = len(ops) - 1 - np.argmax(seq[::-1] == 255, axis=0)
        seq = np.where(np.arange(len(ops))[:, None] >= last_full, seq, 0)
        uniq, codes = np.unique(seq.T, axis=0, return_inverse=True)
        val = np.zeros((len(uniq), len(CUBE_COLOURS), 3), np.int64)
        for i in range(len(ops)):
            hit = np.flatnonzero(uniq[:, i])
            val[hit] = _blend(val[hit], colours[i][None], uniq[hit, i, None, None])
        palette = (val.astype(np.uint32) << np.array([0, 8, 16], np.uint32)).sum(-1, dtype=np.uint32)  # RGBA, A=0
        # the other pixels: a chain of partial blends, packed so that slot j holds each pixel's j-th op and
        # the pixels with the longest chains come first; each op is a look-up in the blend table
        dep = np.flatnonzero(touched & ~full)
        nz = cover[:, dep] > 0
        count = nz.sum(0)
        by_count = np.argsort(-count, kind="stable")
        dep, nz, count = dep[by_count], nz[:, by_count], count[by_count]
        slot_op = np.argsort(~nz, axis=0, kind="stable")  # op indices with nonzero cover first, in order
        slots = []
        for j in range(int(count.max(initial=0))):
            n = int((count > j).sum())
            op = slot_op[j, :n]
            a = cover[op, dep[:n]]
            base = (self._code[colours[op]] * 256 + a[:, None, None]) * 256  # [n, 5, 3]
            slots.append((n, np.ascontiguousarray(base.transpose(1, 0, 2), dtype=np.int32)))
        prog = (flat[const].astype(np.intp), codes.reshape(-1).astype(np.intp), palette.T.copy(),
                flat[dep].astype(np.intp), slots)
        self._programs[key] = prog
        return prog

    def _init_blend_table(self):
        """Agg's blend of every (channel value used by a face or outline, cover, canvas value) -> uint8."""
        values = sorted({int(v) for c in [*self._colours.values(), self._edge] for v in c})
        self._code = np.zeros(256, np.int64)
        self._code[values] = np.arange(len(values))
        c = np.array(values, np.int64)[:, None, None]
        cover, dst = np.arange(256)[None, :, None], np.arange(256)[None, None, :]
        self._table = _blend(dst, c, cover).astype(np.uint8).ravel()

    # -- resize -------------------------------------------------------------------------------------------
    def _init_resize(self):
        """Pillow's weights and both pass accumulators of the background, which a frame corrects locally.

        Before rounding, a pass is linear in its input, so a frame's accumulator is the background's plus the
        weights applied to (frame - background), which is zero outside the boxes of the cubes.
        """
        kh, win_h = _lanczos_weights(CROP_W, OUT)
        kv, win_v = _lanczos_weights(CROP_H, OUT)
        self._bg32 = np.concatenate([self._bg, np.zeros((CROP_H, CROP_W, 1), np.uint8)], -1).view(np.uint32).ravel()
        bg_t = self._bg.transpose(0, 2, 1).astype(np.float64)  # [240, 3, 490]
        self._acc_h_bg = bg_t @ kh.T  # horizontal pass first, as Pillow: [240, 3, 50]
        self._h_bg = _to_uint8(self._acc_h_bg.copy())
        self._acc_v_bg = (kv @ self._h_bg.reshape(CROP_H, -1)).reshape(OUT, 3, OUT)
        self._boxes = {}
        for cell, (y0, y1, x0, x1) in self._bbox.items():
            j = [j for j, (lo, hi) in enumerate(win_h) if lo < x1 and x0 < hi]
            p = [p for p, (lo, hi) in enumerate(win_v) if lo < y1 and y0 < hi]
            j0, j1, p0, p1 = j[0], j[-1] + 1, p[0], p[-1] + 1
            k_h, k_v = np.ascontiguousarray(kh[j0:j1, x0:x1].T), np.ascontiguousarray(kv[p0:p1, y0:y1])
            # what the background inside the box contributes, removed again from the frame's box product
            bg_h = (bg_t[y0:y1, :, x0:x1].reshape(-1, x1 - x0) @ k_h).reshape(y1 - y0, 3, j1 - j0)
            bg_v = (k_v @ self._h_bg[y0:y1, :, j0:j1].reshape(y1 - y0, -1)).reshape(p1 - p0, 3, j1 - j0)
            self._boxes[cell] = (y0, y1, x0, x1, j0, j1, p0, p1, k_h, k_v, bg_h, bg_v)
        self._canvas = self._bg32.copy()
        self._canvas_rgb = self._canvas.view(np.uint8).reshape(CROP_H, CROP_W, 4)[..., :3]
        self._acc_h, self._h, self._acc_v = self._acc_h_bg.copy(), self._h_bg.copy(), self._acc_v_bg.copy()
        self._buf = np.empty(max((b[1] - b[0]) * 3 * (b[3] - b[2]) for b in self._boxes.values()))
        self._clean = True

    def _resize(self, cells) -> np.ndarray:
        """Pillow LANCZOS of the canvas (``cells``: the occupied cells); restores the canvas to the background."""
        boxes = [self._boxes[cell] for cell in cells]
        canvas, bg = self._canvas.reshape(CROP_H, CROP_W), self._bg32.reshape(CROP_H, CROP_W)
        acc_h, h, acc_v = self._acc_h, self._h, self._acc_v
        np.copyto(acc_h, self._acc_h_bg)
        np.copyto(acc_v, self._acc_v_bg)
        for y0, y1, x0, x1, j0, j1, _, _, k_h, _, bg_h, _ in boxes:
            x = self._buf[:(y1 - y0) * 3 * (x1 - x0)].reshape(y1 - y0, 3, x1 - x0)
            np.copyto(x, self._canvas_rgb[y0:y1, x0:x1].transpose(0, 2, 1))
            canvas[y0:y1, x0:x1] = bg[y0:y1, x0:x1]  # overlapping boxes then see each changed pixel once
            acc_h[y0:y1, :, j0:j1] += (x.reshape(-1, x1 - x0) @ k_h).reshape(y1 - y0, 3, j1 - j0) - bg_h
        for y0, y1, _, _, j0, j1, *_ in boxes:
            h[y0:y1, :, j0:j1] = _to_uint8(acc_h[y0:y1, :, j0:j1].copy())
        for y0, y1, _, _, j0, j1, p0, p1, _, k_v, _, bg_v in boxes:
            x = h[y0:y1, :, j0:j1].reshape(y1 - y0, -1)  # a copy
            h[y0:y1, :, j0:j1] = self._h_bg[y0:y1, :, j0:j1]
            acc_v[p0:p1, :, j0:j1] += (k_v @ x).reshape(p1 - p0, 3, j1 - j0) - bg_v
        return _to_uint8(acc_v).transpose(0, 2, 1).astype(np.uint8)

    # -- rendering ------------------------------------------------------------------------------------------
    def render(self, positions) -> np.ndarray:
        """Same contract and (expected) same bytes as :func:`render_cubes_reference`. Not thread-safe."""
        pos = _check_positions(positions)
        occupied = {(r, c): i for i, (r, c) in enumerate(pos.tolist())}
        if not self._clean:  # an earlier call was interrupted
            np.copyto(self._canvas, self._bg32)
            np.copyto(self._h, self._h_bg)
        self._clean = False
        canvas, table = self._canvas, self._table  # canvas: RGBA packed in uint32, so a pixel is one element
        cells = sorted(occupied, key=self._rank.__getitem__)
        for cell in cells:
            ci = occupied[cell] % len(CUBE_COLOURS)
            missing = frozenset(d for d in _SIDES if self._neighbour(cell, d) in occupied)
            const_idx, codes, palette, dep_idx, slots = self._program(cell, missing)
            canvas[const_idx] = palette[ci].take(codes)
            if slots:
                px = canvas[dep_idx].view(np.uint8).reshape(-1, 4)
                d = px[:, :3].copy()
                idx = np.empty(d.shape, np.intp)
                for n, base in slots:
                    np.add(base[ci], d[:n], out=idx[:n])
                    table.take(idx[:n], out=d[:n])
                px[:, :3] = d
                canvas[dep_idx] = px.view(np.uint32).ravel()
        out = self._resize(cells)
        self._clean = True
        return out

    def verify(self, positions=((3, 4), (0, 1), (3, 0), (4, 4), (1, 2))) -> None:
        """Raise if the replay differs from a matplotlib reference render of ``positions``."""
        if not np.array_equal(self.render(positions), render_cubes_reference(positions)):
            raise RuntimeError("FastCubesRenderer does not reproduce the matplotlib reference on this install; "
                               "use render_cubes_reference (matplotlib 3.7-3.8 expected)")


_FAST: FastCubesRenderer | None = None


def fast_renderer() -> FastCubesRenderer:
    """The shared, lazily built :class:`FastCubesRenderer`."""
    global _FAST
    if _FAST is None:
        _FAST = FastCubesRenderer()
    return _FAST


def render_cubes_fast(positions) -> np.ndarray:
    """Fast Cubes frame, uint8 (50, 50, 3); bit-identical to :func:`render_cubes_reference` (see module doc)."""
    return fast_renderer().render(positions)


# --------------------------------------------------------------------------------------------------------------
# comparison and timing
# --------------------------------------------------------------------------------------------------------------
def random_states(num_states: int, seed: int = 0, num_objects: int = 5) -> np.ndarray:
    """[N, K, 2] random valid states: K objects on distinct cells, from ``np.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    cells = np.stack([rng.choice(GRID * GRID, size=num_objects, replace=False) for _ in range(num_states)])
    return np.stack(np.divmod(cells, GRID), axis=-1).reshape(num_states, num_objects, 2)


def time_renderers(states) -> dict:
    """Render ``states`` with both renderers; return both frame stacks and ms per frame of each."""
    fast = fast_renderer()  # built (and verified) before the clock starts
    t0 = time.perf_counter()
    fast_frames = np.stack([fast.render(s) for s in states])
    t1 = time.perf_counter()
    ref_frames = np.stack([render_cubes_reference(s) for s in states])
    t2 = time.perf_counter()
    return {"fast": fast_frames, "reference": ref_frames, "fast_ms_per_frame": 1e3 * (t1 - t0) / len(states),
            "reference_ms_per_frame": 1e3 * (t2 - t1) / len(states), "fast_build_s": fast.build_seconds}


def compare_renderers(num_states: int, seed: int = 0) -> dict:
    """Agreement and speed of the fast renderer against the reference on random states (0-255 scale)."""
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
