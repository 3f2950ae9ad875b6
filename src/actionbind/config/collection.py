"""The settings of ``actionbind collect``: the grid worlds, Atari and pick and place."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from actionbind.errors import ActionbindError
from actionbind.validation import choice, file_name, non_negative, positive


@dataclass(frozen=True)
class CollectConfig:
    env_id: str = "actionbind/ShapesTrain-v0"
    """Gymnasium id of a grid world (actionbind/ShapesTrain-v0, ...Eval-v0, CubesTrain-v0, CubesEval-v0)."""
    episodes: int = 1000
    """Number of episodes (episode length comes from the env id)."""
    seed: int = 1
    """Collection seed (the paper: 1 for train sets, 2 for eval sets)."""
    out: str = "data/shapes-train.h5"
    """Output HDF5 file (written to <out>.partial, renamed when complete)."""
    legacy: bool = False
    """Reproduce the paper's exact episodes (original RNG scheme; single process)."""
    renderer: Literal["fast", "reference"] = "fast"
    """Cubes renderer: fast sprite compositor or the matplotlib reference."""
    workers: int = 1
    """Worker processes (default mode only; results do not depend on it)."""

    def __post_init__(self):
        positive(self, "episodes", "workers")
        non_negative(self, "seed")
        choice(self, "renderer", ("fast", "reference"))
        file_name(self, "out", "dataset file")
        if self.legacy and self.workers > 1:
            raise ActionbindError("--legacy reproduces the paper's episodes in one process: use --workers 1")


@dataclass(frozen=True)
class AtariCollectConfig:
    game: str = "pong"
    """pong or spaceinvaders."""
    out_dir: str = "data"
    """Folder for <game>-train.h5, <game>-valid.h5 and <game>-test.h5."""
    train: int = 10000
    """Training episodes (10 recorded steps each)."""
    valid: int = 1000
    """Validation episodes."""
    test: int = 1000
    """Test episodes."""
    seeds: tuple[int, int, int] = (1, 2, 3)
    """Seeds of the train, valid and test splits."""
    eps: float = 0.5
    """Epsilon of the epsilon-greedy warm-start policy."""
    policy: Literal["scripted", "uniform"] = "scripted"
    """Warm-start policy: the game's scripted RAM controller, or uniform random."""
    workers: int = 1
    """Worker processes (results do not depend on it)."""

    def __post_init__(self):
        choice(self, "game", ("pong", "spaceinvaders"))
        choice(self, "policy", ("scripted", "uniform"))
        non_negative(self, "train", "valid", "test")
        positive(self, "workers")
        if not 0.0 <= self.eps <= 1.0:
            raise ActionbindError(f"--eps must lie in [0, 1], got {self.eps!r}")
        if len(self.seeds) != 3 or min(self.seeds) < 0:
            raise ActionbindError(f"--seeds must be three non-negative seeds (train, valid, test), got {self.seeds}")
        file_name(self, "out_dir", "folder")


@dataclass(frozen=True)
class PickPlaceCollectConfig:
    kind: Literal["train", "demos"] = "train"
    """train: noisy-expert tower-of-4 transitions; demos: successful noiseless expert demonstrations."""
    task: str = "tower"
    """Task of the demos: tower, wall, stairs, two-towers, three-towers (train data is always tower)."""
    transitions: int = 200_000
    """Training transitions (the paper: 200k)."""
    episodes: int = 100
    """Successful demos per task."""
    seed: int = 0
    """Collection seed (demos draw from their own seed stream, disjoint from training)."""
    out: str = "data/pickplace-train.h5"
    """Output HDF5 file; finished chunks live in <out>.parts/ until the merge, so a rerun resumes."""
    workers: int = 1
    """Worker processes, each with its own PyBullet client (results do not depend on it)."""
    states: str = ""
    """Folder of the state shards (empty: <out>.states/): the simulator state of every stored state, one shard
    per chunk, kept after the merge; a chunk whose shard is there is drawn from it, not simulated."""
    from_states: bool = False
    """Rebuild out from the shards in --states without simulating (rendering only: minutes for 200k
    transitions); a missing or damaged shard is an error. The datasets equal the collection's."""

    def __post_init__(self):
        choice(self, "kind", ("train", "demos"))
        choice(self, "task", ("tower", "wall", "stairs", "two-towers", "three-towers"))
        positive(self, "transitions", "episodes", "workers")
        non_negative(self, "seed")
        file_name(self, "out", "dataset file")
        file_name(self, "states", "folder", required=False)
