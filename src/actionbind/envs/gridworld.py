"""2D Shapes and 3D Cubes: the block-pushing grid worlds of C-SWM (Kipf et al., 2020) used in Table 1 of
Biza et al. (2022). Behaviour follows ``docs/protocol.md`` §G1-G9.

## Description
Five objects live on distinct cells of a 5 x 5 grid. An action pushes one object one cell up, right, down or
left; a move into a wall or onto another object is a silent no-op (about a third of random actions). Nothing
pushes anything else. Reward is always 0 and the env never terminates on its own: episode length comes from
the ``TimeLimit`` of the registered ids (100 steps for ``*Train``, 10 for ``*Eval``).

## Action Space
``Discrete(20)``: ``obj = a // 4`` and ``dir = a % 4`` with offsets up (-1, 0), right (0, +1), down (+1, 0),
left (0, -1). Models see either the one-hot of ``a`` (20 dims; viewed as [K, 4] it is C-SWM's object-indexed
action) or :func:`position_action` (the paper's 14-dim vector built from the moved object's pre-move cell).

## Observation Space
``Box(0, 255, (50, 50, 3), uint8)``, HWC. Shapes: numpy stencils reproducing scikit-image >= 0.18
rasterisation (circle, triangle, square by ``i % 3``; squares and triangle bases spill one pixel into the
next cell, painted in object order). Cubes: matplotlib 3D voxels (the reference) or a numpy replay
that gives the same bytes (:mod:`actionbind.envs.cubes_render`).

## Starting State
Objects are placed in index order; each draws ``row`` then ``col`` uniformly from 0..4 until its cell is
free. ``legacy=True`` reproduces the original episodes exactly: positions come from a
``RandomState(seed)`` that carries over from episode to episode (seeded at the first ``reset(seed=...)``).

## Info
``positions``: int array [K, 2] of ``[row, col]`` for the state shown by the returned observation;
``moved`` (step only): whether the action changed the state.

## Version History
- v0: first release; pixel-identical to the paper's (action_attention_iclr_22) frames.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

GRID = 5
NUM_OBJECTS = 5
CELL = 10
IMAGE = GRID * CELL
OFFSETS = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)  # up, right, down, left

# Set1(i / 9) for i = 0..4, exact on the 0-255 scale (protocol §G3).
SHAPES_RGB = np.array([[228, 26, 28], [55, 126, 184], [77, 175, 74], [152, 78, 163], [255, 127, 0]],
                      dtype=np.uint8)


def _stencils() -> list[np.ndarray]:
    """Boolean 11 x 11 footprints of circle, triangle (apex up) and square, anchored at the cell corner."""
    y, x = np.mgrid[0:11, 0:11]
    circle = (y - 5) ** 2 + (x - 5) ** 2 < 25
    triangle = np.abs(x - 5) <= y / 2
    square = np.ones((11, 11), dtype=bool)
    return [circle, triangle, square]


STENCILS = _stencils()


def render_shapes(positions: np.ndarray) -> np.ndarray:
    """uint8 [50, 50, 3] Shapes frame for ``positions`` [K, 2]; later objects overwrite earlier ones."""
    img = np.zeros((IMAGE, IMAGE, 3), dtype=np.uint8)
    for i, (r, c) in enumerate(np.asarray(positions)):
        if r < 0 or c < 0:
            continue
        R, C = int(r) * CELL, int(c) * CELL
        st = STENCILS[i % 3][: IMAGE - R, : IMAGE - C]  # clip the 1-px spill at the image border
        img[R:R + st.shape[0], C:C + st.shape[1]][st] = SHAPES_RGB[i]
    return img


def position_action(action: int | np.ndarray, positions: np.ndarray) -> np.ndarray:
    """The paper's 14-dim action: ``[one_hot(row) | one_hot(col) | one_hot(dir)]`` of the moved object.

    ``positions`` [..., K, 2] is the state *before* the move (the one shown by frame t); ``action`` has the
    matching leading shape. Returns float32 [..., 14].
    """
    a = np.asarray(action, dtype=np.int64)
    pos = np.asarray(positions)
    rc = np.take_along_axis(pos, (a // 4)[..., None, None].repeat(2, -1), axis=-2)[..., 0, :]  # [..., 2]
    out = np.zeros(a.shape + (2 * GRID + 4,), dtype=np.float32)
    np.put_along_axis(out, rc[..., :1].astype(np.int64), 1.0, axis=-1)
    np.put_along_axis(out, GRID + rc[..., 1:].astype(np.int64), 1.0, axis=-1)
    np.put_along_axis(out, 2 * GRID + (a % 4)[..., None], 1.0, axis=-1)
    return out


class GridWorld(gym.Env):
    """Shapes / Cubes block pushing (see the module docstring for the full description).

    Args:
        render_type: ``shapes`` (2D Shapes) or ``cubes`` (3D Cubes).
        renderer: Cubes frames from the ``fast`` replay or the matplotlib ``reference`` (identical bytes).
        legacy: draw positions as the paper's code does (one RNG carried across episodes), for its exact data.
        render_mode: None (default) or ``rgb_array`` (``render()`` returns the frame).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, render_type: str = "shapes", renderer: str = "fast", legacy: bool = False,
                 render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if render_type not in ("shapes", "cubes"):
            raise ValueError(f"render_type must be 'shapes' or 'cubes', got {render_type!r}")
        if renderer not in ("fast", "reference"):
            raise ValueError(f"renderer must be 'fast' or 'reference', got {renderer!r}")
        self.render_type, self.renderer, self.legacy = render_type, renderer, legacy
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, (IMAGE, IMAGE, 3), dtype=np.uint8)
        self.action_space = spaces.Discrete(4 * NUM_OBJECTS)
        self._legacy_rng: np.random.RandomState | None = None
        self.positions = np.full((NUM_OBJECTS, 2), -1, dtype=np.int64)

    # -- state ---------------------------------------------------------------------------------------
    def _draw_cell(self) -> tuple[int, int]:
        if self.legacy:
            return int(self._legacy_rng.randint(0, GRID)), int(self._legacy_rng.randint(0, GRID))
        return int(self.np_random.integers(0, GRID)), int(self.np_random.integers(0, GRID))

    def _valid(self, i: int, cell: np.ndarray) -> bool:
        if not (0 <= cell[0] < GRID and 0 <= cell[1] < GRID):
            return False
        others = np.delete(self.positions, i, axis=0)
        return not np.any(np.all(others == cell, axis=1))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.legacy and (seed is not None or self._legacy_rng is None):
            self._legacy_rng = np.random.RandomState(seed)
        self.positions = np.full((NUM_OBJECTS, 2), -1, dtype=np.int64)
        for i in range(NUM_OBJECTS):
            while not self._valid(i, self.positions[i]):
                self.positions[i] = self._draw_cell()
        return self._obs(), {"positions": self.positions.copy()}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in 0..{4 * NUM_OBJECTS - 1}, got {action!r}")
        obj, direction = int(action) // 4, int(action) % 4
        target = self.positions[obj] + OFFSETS[direction]
        moved = self._valid(obj, target)
        if moved:
            self.positions[obj] = target
        return self._obs(), 0.0, False, False, {"positions": self.positions.copy(), "moved": moved}

    # -- rendering -----------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        return render_state(self.positions, self.render_type, self.renderer)

    def render(self):
        """The current frame [50, 50, 3] uint8 with ``render_mode="rgb_array"``; None without a render mode."""
        return self._obs() if self.render_mode == "rgb_array" else None


def render_state(positions: np.ndarray, render_type: str = "shapes", renderer: str = "fast") -> np.ndarray:
    """The uint8 [50, 50, 3] frame of a state, without an env (used by parallel collection)."""
    if render_type == "shapes":
        return render_shapes(positions)
    if renderer == "reference":
        from actionbind.envs.cubes_recipe import render_cubes_reference

        return render_cubes_reference(positions)
    from actionbind.envs.cubes_fast import render_cubes_fast

    return render_cubes_fast(positions)
