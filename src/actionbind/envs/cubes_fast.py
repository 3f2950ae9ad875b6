"""The fast Cubes renderer: a numpy replay of the matplotlib recipe of :mod:`actionbind.envs.cubes_recipe`
that gives the same bytes, in under 1 ms per frame (the method is described in the docstring of
:mod:`actionbind.envs.cubes_render`). This module never imports torch.
"""

from __future__ import annotations

import math
import time

import numpy as np

from actionbind.envs.cubes_recipe import (CROP, CROP_H, CROP_W, CUBE_COLOURS, GRID, OUT, _GOLDEN_STATE, _PREC,
                                          _SIDES, _blend, _check_positions, _draw, _lanczos_weights, _new_scene,
                                          _round, _voxels, render_cubes_reference)


# -- the fast renderer -----------------------------------------------------------------------------------------------
class FastCubesRenderer:
    """Bit-exact numpy replay of :func:`render_cubes_reference` (see the module docstring). Not thread-safe.

    The build renders about a hundred small matplotlib scenes (~0.4 s). A cube's ops are compiled per (cell,
    side faces left out for neighbours), 256 cases: on first use (a few ms each), or all during the build with
    ``precompile=True`` (~0.4 s more; ~30 MB in all). ``verify`` then checks one frame against the reference.
    ``build_seconds`` is the build time without that check.
    """

    def __init__(self, verify: bool = True, precompile: bool = False):
        import matplotlib.style

        t0 = time.perf_counter()
        with matplotlib.style.context("default"):
            self._capture()
        self._init_tables()
        self._init_resize()
        self._programs = {}
        if precompile:
            for cell, nbs in self._neighbours.items():
                for m in range(1 << len(nbs)):
                    self._program(cell, sum(bit for b, (bit, _) in enumerate(nbs) if m >> b & 1))
        self.build_seconds = time.perf_counter() - t0
        if verify:
            self.verify()

    # -- what matplotlib draws --------------------------------------------------------------------------------
    def _capture(self):
        from mpl_toolkits.mplot3d import proj3d

        fig, ax = _new_scene()
        _voxels(ax, [])  # an empty grid autoscales the same way and draws no cube
        self._bg = np.ascontiguousarray(_draw(fig)[CROP][..., :3])
        fig, ax = _new_scene(transparent=True)
        polys = {}  # one lone cube per cell: each voxels call fills cells three apart, so all six faces exist
        for a in range(3):
            for b in range(3):
                cells = [(r, c) for r in range(a, GRID, 3) for c in range(b, GRID, 3)]
                polys.update({(int(r), int(c)): p for (r, c, _), p in _voxels(ax, cells, ("purple",)).items()})
        _draw(fig)
        self._neighbours = {(r, c): [(1 << b, (r + dr, c + dc)) for b, (dr, dc) in enumerate(_SIDES.values())
                                     if 0 <= r + dr < GRID and 0 <= c + dc < GRID] for r, c in polys}
        self._bbox, self._dirs, self._face_order, depth = {}, {}, {}, {}
        for cell, poly in polys.items():
            depth[cell] = poly.do_3d_projection()  # the key Axes3D sorts collections by, far first
            v = np.concatenate([poly.get_transform().transform(p.vertices) for p in poly.get_paths()])
            rows, cols = fig.bbox.height - v[:, 1] - CROP[0].start, v[:, 0] - CROP[1].start
            self._bbox[cell] = (max(int(rows.min()) - 3, 0), min(int(rows.max()) + 5, CROP_H),
                                max(int(cols.min()) - 3, 0), min(int(cols.max()) + 5, CROP_W))
            dirs, mean_z = [], []
            for sl in poly._segslices:  # faces in construction order (private attributes, stable in 3.5-3.8)
                face = poly._vec[:3, sl].T
                axis = next(k for k in range(3) if np.all(face[:, k] == face[0, k]))
                dirs.append((axis, int(face[0, axis] > (cell[0], cell[1], 0)[axis])))
                mean_z.append(np.average(proj3d.proj_transform(*face.T, ax.M)[2]))
            self._dirs[cell] = dirs
            # Poly3DCollection sorts its faces far first (stably); leaving faces out keeps the others' order
            self._face_order[cell] = [dirs[j] for j in sorted(range(6), key=mean_z.__getitem__, reverse=True)]
        # ties keep voxels' insertion order, which is row-major
        self._rank = {c: i for i, c in enumerate(sorted(sorted(polys), key=depth.__getitem__, reverse=True))}
        # shaded face colours and the outline colour, as Agg rounds them to 8 bits: floor(255 x + 0.5)
        self._colours = {}
        for ci, name in enumerate(CUBE_COLOURS):
            poly = _voxels(ax, [(2, 2)], (name,))[(2, 2, 0)]
            for d, rgba in zip(self._dirs[(2, 2)], poly._facecolor3d):
                self._colours[(ci, d)] = np.floor(np.asarray(rgba[:3]) * 255 + 0.5).astype(np.int64)
            self._edge = np.floor(np.asarray(poly._edgecolor3d[0][:3]) * 255 + 0.5).astype(np.int64)
            poly.remove()
        # coverage of each face's fill and outline, rendering together cells whose boxes do not overlap
        groups = []
        for cell in polys:
            group = next((g for g in groups if not any(self._overlap(cell, o) for o in g)), None)
            if group is None:
                groups.append([cell])
            else:
                group.append(cell)
        self._cover = {}
        none = np.zeros((6, 4))
        for group in groups:
            for cell, poly in polys.items():
                poly.set_visible(cell in group)
            for j in range(6):
                for kind in (0, 1):  # 0: fill, 1: outline
                    one = none.copy()
                    one[j] = (0.5, 0.5, 0.5, 1.0)
                    for cell in group:
                        polys[cell].set_facecolor(none if kind else one)
                        polys[cell].set_edgecolor(one if kind else none)
                    alpha = _draw(fig)[CROP][..., 3].copy()
                    for cell in group:
                        y0, y1, x0, x1 = self._bbox[cell]
                        self._cover[(cell, self._dirs[cell][j], kind)] = alpha[y0:y1, x0:x1].copy()
                        alpha[y0:y1, x0:x1] = 0
                    if alpha.any():
                        raise RuntimeError("a cube's coverage leaks out of its bounding box")

    def _overlap(self, a, b) -> bool:
        (a0, a1, a2, a3), (b0, b1, b2, b3) = self._bbox[a], self._bbox[b]
        return a0 < b1 and b0 < a1 and a2 < b3 and b2 < a3

    def _init_tables(self):
        """Per cube colour, Agg's blend of each op colour channel x coverage x canvas value, flattened (uint8).

        An op colour channel has code 3 * face + channel for a fill (faces in construction order) and
        18 + channel for the outline; the look-up index is (code * 256 + coverage) * 256 + canvas value.
        """
        cover, dst = np.arange(256)[None, :, None], np.arange(256)[None, None, :]
        self._tables = []
        for ci in range(len(CUBE_COLOURS)):
            chans = np.concatenate([*(self._colours[(ci, d)] for d in self._dirs[(2, 2)]), self._edge])
            self._tables.append(_blend(dst, chans[:, None, None], cover).astype(np.uint8).ravel())
        self._op_code = {d: 3 * f for f, d in enumerate(self._dirs[(2, 2)])}

    # -- a cube's ops, compiled ---------------------------------------------------------------------------------
    def _program(self, cell, missing: int):
        """The ops of a cube at ``cell`` (all colours) without the side faces in the bit set ``missing``."""
        prog = self._programs.get((cell, missing))
        if prog is not None:
            return prog
        y0, y1, x0, x1 = self._bbox[cell]
        gone = {d for b, d in enumerate(_SIDES) if missing >> b & 1}
        ops = [(d, kind) for d in self._face_order[cell] if d not in gone for kind in (0, 1)]
        cover = np.stack([self._cover[(cell, d, kind)].ravel() for d, kind in ops]).astype(np.int64)
        colours = np.stack([np.stack([self._edge if kind else self._colours[(ci, d)]
                                      for ci in range(len(CUBE_COLOURS))]) for d, kind in ops])  # [op, 5, 3]
        rows, cols = np.divmod(np.arange(cover.shape[1]), x1 - x0)
        flat = (rows + y0) * CROP_W + cols + x0
        touched, full = (cover > 0).any(0), (cover == 255).any(0)
        # covered fully somewhere: the value no longer depends on what lies below, only on the ops from the
        # last full cover on; pixels with the same such ops share a palette entry
        const = np.flatnonzero(touched & full)
        seq = cover[:, const]
        last_full = len(ops) - 1 - np.argmax(seq[::-1] == 255, axis=0)
        seq = np.where(np.arange(len(ops))[:, None] >= last_full, seq, 0)
        order = np.lexsort(seq)
        first = np.ones(len(const), bool)
        first[1:] = (seq[:, order[1:]] != seq[:, order[:-1]]).any(0)
        codes = np.empty(len(const), np.intp)
        codes[order] = np.cumsum(first) - 1
        uniq = seq[:, order[first]]
        val = np.zeros((uniq.shape[1], len(CUBE_COLOURS), 3), np.int64)
        for i in range(len(ops)):
            hit = np.flatnonzero(uniq[i])
            val[hit] = _blend(val[hit], colours[i][None], uniq[i, hit, None, None])
        palette = (val.astype(np.uint32) << np.array([0, 8, 16], np.uint32)).sum(-1, dtype=np.uint32)  # RGBA
        # the rest: chains of partial blends; slot j holds each pixel's j-th op, longest chains first
        dep = np.flatnonzero(touched & ~full)
        nz = cover[:, dep] > 0
        by_count = np.argsort(-nz.sum(0), kind="stable")
        dep, nz = dep[by_count], nz[:, by_count]
        count = nz.sum(0)
        slot_op = np.argsort(~nz, axis=0, kind="stable")  # per pixel, its ops with nonzero cover first, in order
        op_code = np.array([[18 if kind else self._op_code[d]] for d, kind in ops]) + np.arange(3)  # [op, 3]
        slots = []
        for j in range(int(count.max(initial=0))):
            n = int((count > j).sum())
            op = slot_op[j, :n]
            base = (op_code[op] * 256 + cover[op, dep[:n]][:, None]) * 256
            slots.append((n, base.astype(np.int32)))
        prog = (flat[const].astype(np.intp), codes, palette.T.copy(), flat[dep].astype(np.intp), slots)
        self._programs[(cell, missing)] = prog
        return prog

    # -- Pillow's resize, corrected around the cubes ------------------------------------------------------------
    def _init_resize(self):
        """Accumulators are kept as [output col j, channel, row] so that a box's rows are contiguous."""
        kh, win_h = _lanczos_weights(CROP_W, OUT)
        kv, win_v = _lanczos_weights(CROP_H, OUT)
        kh, kv = kh / (1 << _PREC), kv / (1 << _PREC)  # exact; the rounding offset 0.5 sits in the background
        bg_t = self._bg.transpose(0, 2, 1).astype(np.float64)  # [row, channel, col]
        self._acc_h_bg = (bg_t @ kh.T).transpose(2, 1, 0) + 0.5  # horizontal pass first, as Pillow: [j, c, y]
        self._h_bg = _round(self._acc_h_bg.copy())
        self._acc_v_bg = self._h_bg @ kv.T + 0.5  # [j, c, p]
        self._bg32 = np.concatenate([self._bg, np.zeros((CROP_H, CROP_W, 1), np.uint8)], -1).view(np.uint32).ravel()
        self._canvas = self._bg32.copy()  # RGBA packed in uint32: a pixel is one element, so scatters are cheap
        self._acc_h, self._h, self._acc_v = self._acc_h_bg.copy(), self._h_bg.copy(), self._acc_v_bg.copy()
        canvas, bg = self._canvas.reshape(CROP_H, CROP_W), self._bg32.reshape(CROP_H, CROP_W)
        rgb = self._canvas.view(np.uint8).reshape(CROP_H, CROP_W, 4)[..., :3]
        bufs = [np.empty(n) for n in (32768, 8192, 8192)]  # scratch, shared by the boxes

        def scratch(i, *shape):
            return bufs[i][:math.prod(shape)].reshape(shape)

        self._boxes = {}  # per cell: views on the persistent buffers and the box's weights
        for cell, (y0, y1, x0, x1) in self._bbox.items():
            j = [j for j, (lo, hi) in enumerate(win_h) if lo < x1 and x0 < hi]  # outputs the box reaches
            p = [p for p, (lo, hi) in enumerate(win_v) if lo < y1 and y0 < hi]
            j0, j1, p0, p1 = j[0], j[-1] + 1, p[0], p[-1] + 1
            hh, ww, nj, npp = y1 - y0, x1 - x0, j1 - j0, p1 - p0
            k_h, k_v = np.ascontiguousarray(kh[j0:j1, x0:x1]), np.ascontiguousarray(kv[p0:p1, y0:y1].T)
            # the background's share of the box products, taken out again per frame
            bg_h = (k_h @ bg_t[y0:y1, :, x0:x1].reshape(-1, ww).T).reshape(nj, hh, 3).transpose(0, 2, 1)
            h_box = self._h[j0:j1, :, y0:y1]
            bg_v = (self._h_bg[j0:j1, :, y0:y1].reshape(-1, hh) @ k_v).reshape(nj, 3, npp)
            x, t, tv = scratch(0, hh, 3, ww), scratch(1, nj, hh, 3), scratch(2, nj * 3, npp)
            self._boxes[cell] = (
                (rgb[y0:y1, x0:x1].transpose(0, 2, 1), x, canvas[y0:y1, x0:x1], bg[y0:y1, x0:x1], k_h,
                 x.reshape(-1, ww).T, t.reshape(nj, -1), self._acc_h[j0:j1, :, y0:y1], t.transpose(0, 2, 1),
                 bg_h.copy()),
                (h_box, h_box.reshape(-1, hh), k_v, tv, self._h_bg[j0:j1, :, y0:y1], self._acc_v[j0:j1, :, p0:p1],
                 tv.reshape(nj, 3, npp), bg_v))
        self._clean = True

    def _resize(self, cells) -> np.ndarray:
        """LANCZOS of the canvas, whose changes lie in the boxes of ``cells``; puts the background back."""
        boxes = [self._boxes[cell] for cell in cells]
        np.copyto(self._acc_h, self._acc_h_bg)
        np.copyto(self._acc_v, self._acc_v_bg)
        for (src, x, canvas, bg, k_h, x2, t, acc, t3, bg_h), _ in boxes:
            np.copyto(x, src)
            np.copyto(canvas, bg)  # a later overlapping box then sees no change there
            np.matmul(k_h, x2, out=t)
            np.add(acc, t3, out=acc)
            np.subtract(acc, bg_h, out=acc)
        for (*_, acc, _, _), (h, *_) in boxes:
            _round(acc, out=h)
        for _, (h, h2, k_v, tv, h_bg, acc, tv3, bg_v) in boxes:
            np.matmul(h2, k_v, out=tv)
            np.copyto(h, h_bg)  # as for the canvas
            np.add(acc, tv3, out=acc)
            np.subtract(acc, bg_v, out=acc)
        return _round(self._acc_v).transpose(2, 0, 1).astype(np.uint8, order="C")

    # -- frames -------------------------------------------------------------------------------------------------
    def render(self, positions) -> np.ndarray:
        """Same contract and same bytes as :func:`render_cubes_reference`: uint8 (50, 50, 3)."""
        pos = _check_positions(positions)
        occupied = {(r, c): i for i, (r, c) in enumerate(pos.tolist())}
        if not self._clean:  # an earlier call was interrupted half-way
            np.copyto(self._canvas, self._bg32)
            np.copyto(self._h, self._h_bg)
        self._clean = False
        canvas = self._canvas
        cells = sorted(occupied, key=self._rank.__getitem__)
        for cell in cells:
            ci = occupied[cell] % len(CUBE_COLOURS)
            missing = 0
            for bit, nb in self._neighbours[cell]:
                if nb in occupied:
                    missing |= bit
            const_idx, codes, palette, dep_idx, slots = self._programs.get((cell, missing)) or \
                self._program(cell, missing)
            canvas[const_idx] = palette[ci].take(codes)
            if slots:
                px = canvas[dep_idx].view(np.uint8).reshape(-1, 4)
                d = px[:, :3].copy()
                idx = np.empty(d.shape, np.intp)
                table = self._tables[ci]
                for n, base in slots:
                    np.add(base, d[:n], out=idx[:n])
                    table.take(idx[:n], out=d[:n])
                px[:, :3] = d
                canvas[dep_idx] = px.view(np.uint32).ravel()
        frame = self._resize(cells)
        self._clean = True
        return frame

    def verify(self, positions=_GOLDEN_STATE) -> None:
        """Raise RuntimeError if the replay of ``positions`` differs from the matplotlib reference."""
        if not np.array_equal(self.render(positions), render_cubes_reference(positions)):
            raise RuntimeError("FastCubesRenderer does not match the matplotlib reference on this install "
                               "(matplotlib 3.7-3.8 expected); use render_cubes_reference")


_FAST: FastCubesRenderer | None = None


def fast_renderer() -> FastCubesRenderer:
    """The shared :class:`FastCubesRenderer`, built (precompiled and verified) on first use."""
    global _FAST
    if _FAST is None:
        _FAST = FastCubesRenderer(verify=True, precompile=True)
    return _FAST


def render_cubes_fast(positions) -> np.ndarray:
    """A Cubes frame from the shared fast renderer: uint8 (50, 50, 3), identical to the reference's."""
    return fast_renderer().render(positions)


