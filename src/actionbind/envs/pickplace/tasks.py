"""Tasks: goal checks on true cube positions and the optimal pick/place plans (protocol §P6).

| task | goal check | optimal plan | actions |
|---|---|---|---|
| ``tower`` (training) | a valid column of height >= 4 | base = cube nearest the workspace centre; stack 3 others | 6 |
| ``wall`` | 3 valid columns of height 2 in a row | the bottom row, then one cube on each | 10 |
| ``stairs`` | 3 valid columns in a row, heights 3, 2, 1 in order | bottom row, level 2 on the first two, the top | 10 |
| ``two-towers`` | 2 valid columns of height 3, bases >= 2 sizes apart | 2 bases, 2 cubes on each | 8 |
| ``three-towers`` | 3 valid columns of height 2, pairwise >= 2 sizes apart | 3 bases, 1 cube on each | 6 |

Columns: cubes (not in the hand) whose xy distance is below half a size are grouped (transitively); a
cube's level is ``round((z - size/2) / size)``; a column is valid when its levels are exactly 0..n-1.
Columns are adjacent when their bases are closer than 1.6 sizes; three form a row when both neighbouring
pairs are adjacent and the outer pair is more than 1.8 sizes apart. Pure numpy: no simulator needed.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from actionbind.envs.pickplace import config as C
from actionbind.errors import ActionbindError

TRAIN_TASK = "tower"
ZERO_SHOT_TASKS = ("wall", "stairs", "two-towers", "three-towers")
TASKS = (TRAIN_TASK, *ZERO_SHOT_TASKS)
OPTIMAL_ACTIONS = {"tower": 6, "wall": 10, "stairs": 10, "two-towers": 8, "three-towers": 6}

S = C.CUBE_SIZE
ROW_SPACING = 0.032          # centre spacing of row cells (1.07 sizes), along y
ROW_CLEARANCE = 1.5 * S      # no other cube may start this close to a row cell


def check_task(task: str) -> str:
    """``task`` if known, else an ActionbindError listing the known tasks."""
    if task not in TASKS:
        raise ActionbindError(f"unknown pick-and-place task {task!r}; known: {', '.join(TASKS)}")
    return task


@dataclass(frozen=True)
class Column:
    """Cubes grouped by xy, bottom to top."""

    cubes: tuple[int, ...]
    levels: tuple[int, ...]
    base: tuple[float, float]     # xy of the bottom cube

    @property
    def height(self) -> int:
        return len(self.cubes)

    @property
    def valid(self) -> bool:
        return self.levels == tuple(range(len(self.cubes)))

    @property
    def top(self) -> int:
        return self.cubes[-1]


def columns(positions: np.ndarray, held: np.ndarray | None = None) -> list[Column]:
    """The columns of the cubes not in the hand; ``positions`` [6, 3] in metres, ``held`` bool [6]."""
    pos = np.asarray(positions, dtype=float)
    free = [k for k in range(len(pos)) if held is None or not held[k]]
    parent = {k: k for k in free}

    def root(k: int) -> int:
        while parent[k] != k:
            k = parent[k]
        return k

    for a, b in itertools.combinations(free, 2):
        if np.linalg.norm(pos[a, :2] - pos[b, :2]) < 0.5 * S:
            parent[root(a)] = root(b)
    groups: dict[int, list[int]] = {}
    for k in free:
        groups.setdefault(root(k), []).append(k)
    out = []
    for members in groups.values():
        members.sort(key=lambda k: pos[k, 2])
        levels = tuple(int(np.round((pos[k, 2] - S / 2) / S)) for k in members)
        out.append(Column(tuple(members), levels, (float(pos[members[0], 0]), float(pos[members[0], 1]))))
    out.sort(key=lambda c: c.cubes[0])
    return out


def _dist(a: Column, b: Column) -> float:
    return float(np.hypot(a.base[0] - b.base[0], a.base[1] - b.base[1]))


def _is_row(a: Column, b: Column, c: Column) -> bool:
    """a-b-c in a row with b in the middle."""
    return _dist(a, b) < 1.6 * S and _dist(b, c) < 1.6 * S and _dist(a, c) > 1.8 * S


def goal_reached(task: str, positions: np.ndarray, held: np.ndarray | None = None) -> bool:
    """Whether the cubes (not counting a held one) satisfy ``task``'s goal."""
    check_task(task)
    cols = [c for c in columns(positions, held) if c.valid]
    if task == "tower":
        return any(c.height >= 4 for c in cols)
    if task == "wall":
        twos = [c for c in cols if c.height == 2]
        return any(_is_row(*p) for p in itertools.permutations(twos, 3))
    if task == "stairs":
        return any(_is_row(*p) and [c.height for c in p] == [3, 2, 1] for p in itertools.permutations(cols, 3))
    if task == "two-towers":
        threes = [c for c in cols if c.height == 3]
        return any(_dist(a, b) >= 2 * S for a, b in itertools.combinations(threes, 2))
    twos = [c for c in cols if c.height == 2]  # three-towers
    return any(all(_dist(a, b) >= 2 * S for a, b in itertools.combinations(t, 2))
               for t in itertools.combinations(twos, 3))


def zero_shot_goals(positions: np.ndarray, held: np.ndarray | None = None) -> list[str]:
    """The zero-shot tasks whose goal holds (training-data hygiene, protocol §P7)."""
    return [t for t in ZERO_SHOT_TASKS if goal_reached(t, positions, held)]


# -- plans -----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Move:
    """Pick ``cube``, then place it on cube ``onto`` (its true centre at that time) or at ``cell`` (x, y)."""

    cube: int
    onto: int | None = None
    cell: tuple[float, float] | None = None


def _nearest_center(pos: np.ndarray, among) -> list[int]:
    c = np.array(C.WORKSPACE_CENTER)
    return sorted(among, key=lambda k: (np.linalg.norm(pos[k, :2] - c), k))


def _row_cells(pos: np.ndarray, anchor: int) -> list[tuple[float, float]] | None:
    """Cells 1 and 2 of a row from ``anchor`` along y, towards y = 0 first; None if both directions blocked."""
    ax, ay = pos[anchor, :2]
    first = -1.0 if ay > 0 else 1.0
    others = [k for k in range(len(pos)) if k != anchor]
    (y0, y1) = C.WORKSPACE[1]
    for d in (first, -first):
        cells = [(float(ax), float(ay + d * i * ROW_SPACING)) for i in (1, 2)]
        inside = all(y0 + S / 2 <= cy <= y1 - S / 2 for _, cy in cells)
        clear = all(np.linalg.norm(pos[k, :2] - np.array(cell)) >= ROW_CLEARANCE for k in others for cell in cells)
        if inside and clear:
            return cells
    return None


def plan(task: str, positions: np.ndarray) -> list[Move] | None:
    """The optimal plan of ``task`` from a start state with all cubes on the floor, or None when the row
    tasks find no free direction (the caller resamples the start state)."""
    check_task(task)
    pos = np.asarray(positions, dtype=float)
    order = _nearest_center(pos, range(len(pos)))
    planned = pos[:, :2].copy()      # where each cube will be when its move is executed
    unused = set(order)

    def take(target_xy) -> int:
        k = min(unused, key=lambda j: (np.linalg.norm(planned[j] - np.asarray(target_xy)), j))
        unused.discard(k)
        return k

    def stack(onto: int) -> Move:
        k = take(planned[onto])
        planned[k] = planned[onto]
        return Move(k, onto=onto)

    def to_cell(cell) -> Move:
        k = take(cell)
        planned[k] = cell
        return Move(k, cell=cell)

    if task in ("tower", "two-towers", "three-towers"):
        n_bases, per_base = {"tower": (1, 3), "two-towers": (2, 2), "three-towers": (3, 1)}[task]
        bases = order[:n_bases]
        unused.difference_update(bases)
        moves = []
        for b in bases:
            top = b
            for _ in range(per_base):
                moves.append(stack(top))
                top = moves[-1].cube
        return moves
    anchor = order[0]
    cells = _row_cells(pos, anchor)
    if cells is None:
        return None
    unused.discard(anchor)
    m1, m2 = to_cell(cells[0]), to_cell(cells[1])
    if task == "wall":
        return [m1, m2, stack(anchor), stack(m1.cube), stack(m2.cube)]
    m3 = stack(anchor)  # stairs: heights 3-2-1 from the anchor
    return [m1, m2, m3, stack(m1.cube), stack(m3.cube)]
