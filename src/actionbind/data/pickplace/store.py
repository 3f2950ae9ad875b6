"""Pick-and-place dataset files: the HDF5 layout, its atomic writer and its reader (protocol §P5, §P7).

Layout (format ``actionbind-pickplace``, version 1): one HDF5 file per dataset, episodes stored back to back
(ragged, no padding). ``S`` states, ``N`` transitions, ``E`` episodes; episode ``e`` owns states
``episode_start[e] .. episode_start[e] + episode_length[e]`` (``length + 1`` states) and its transitions
are contiguous too. Transition ``i`` goes from state ``state[i]`` to state ``state[i] + 1``::

    states      crops        uint8   [S, 6, 2, 3, 18, 18]  RGB crops, slot k = cube k, view A then B
                boxes        int16   [S, 6, 2, 4]          (row0, col0, row1, col1), end-exclusive, 90x90 px
                held         uint8   [S, 6]                1 = in the hand (crops = in-hand views, box 0,0,90,90)
                positions    float32 [S, 6, 3]             true cube centres, metres
                fallback     uint8   [S, 6, 2]             1 = box from the projected 3D corners (occluded)
    transitions actions      float32 [N, 2]                executed (x, y) in metres (after noise and clipping)
                action_type  uint8   [N]                   0 pick, 1 place (the hand before the action)
                cube         int8    [N]                   cube grasped (pick) or released (place); -1 failed grasp
                expert       uint8   [N]                   1 expert action, 0 uniformly random
                state        int64   [N]                   index of s_t; s_{t+1} is state + 1
                episode      int32   [N], step int16 [N]
    episodes    episode_start int64 [E], episode_length int16 [E]   (actions per episode)
                episode_seed  uint64 [E]   env.reset(seed=...) replays the start state exactly
                spawn float64 [E, 6, 2], yaw float64 [E, 6]     or env.reset(options={"spawn": ..., "yaw": ...})
                attempt int64 [E], success uint8 [E], invalid uint8 [E], truncated uint8 [E]

The model input of a state is :func:`~actionbind.envs.pickplace.observe.factored_state` (float32
[6, 14, 18, 18]; coordinate channels regenerated from the boxes). Positions and held flags before and after
transition ``i`` are those of states ``state[i]`` and ``state[i] + 1``.

Attributes: ``format``, ``format_version``, ``kind`` ("train" or "demos"), ``task``, ``seed``, ``env_id``,
``config`` (JSON of the env settings), ``policy``, ``chunk_size``, ``rng``, ``actionbind_version``,
``versions``, ``created`` and the collection statistics.

Written by :mod:`actionbind.data.pickplace.collect` (the collectors); read with :func:`load_pickplace`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from actionbind import __version__
from actionbind.data.hdf5 import decode_attr, open_dataset
from actionbind.data.partial_file import PartialFile
from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.observe import factored_state
from actionbind.errors import ActionbindError
from actionbind.provenance import library_versions

FORMAT = "actionbind-pickplace"
FORMAT_VERSION = 1
ENV_ID = "actionbind/PickPlace-v0"
RNG_SCHEME = "attempt e: SeedSequence(seed, spawn_key=(domain, e)).spawn(2) -> (reset seed, policy rng)"
K, CS = C.NUM_CUBES, C.CROP_SIZE
STATE_FIELDS = {"crops": ((K, 2, 3, CS, CS), np.uint8), "boxes": ((K, 2, 4), np.int16), "held": ((K,), np.uint8),
                "positions": ((K, 3), np.float32), "fallback": ((K, 2), np.uint8)}
TRANSITION_FIELDS = {"actions": ((2,), np.float32), "action_type": ((), np.uint8), "cube": ((), np.int8),
                     "expert": ((), np.uint8), "state": ((), np.int64), "episode": ((), np.int32),
                     "step": ((), np.int16)}
EPISODE_FIELDS = {"episode_start": ((), np.int64), "episode_length": ((), np.int16),
                  "episode_seed": ((), np.uint64), "spawn": ((K, 2), np.float64), "yaw": ((K,), np.float64),
                  "attempt": ((), np.int64), "success": ((), np.uint8), "invalid": ((), np.uint8),
                  "truncated": ((), np.uint8)}
ALL_FIELDS = {**STATE_FIELDS, **TRANSITION_FIELDS, **EPISODE_FIELDS}


class PickPlaceWriter(PartialFile):
    """Append blocks of the layout to ``<path>.partial``; ``close()`` renames it into place.

    Args:
        path: the final file.
        attrs: file attributes beside the format's own.
    """

    def __init__(self, path: str | os.PathLike, attrs: dict[str, Any]):
        super().__init__(path)
        for name, (shape, dtype) in ALL_FIELDS.items():
            rows = 256 if name in STATE_FIELDS else 4096
            self._file.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                                      chunks=(rows, *shape))
        self.counts = {"states": 0, "transitions": 0, "episodes": 0}
        meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "env_id": ENV_ID,
                "actionbind_version": __version__, "versions": library_versions(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **attrs}
        self.set_attrs(**meta)

    def append(self, arrays: dict[str, np.ndarray]) -> None:
        """Append arrays whose ``state``/``episode``/``episode_start`` are already global indices."""
        groups = ((STATE_FIELDS, "states"), (TRANSITION_FIELDS, "transitions"), (EPISODE_FIELDS, "episodes"))
        for fields, count in groups:
            n = len(arrays[next(iter(fields))])
            for name in fields:
                self._grow(name, self.counts[count], arrays[name])
            self.counts[count] += n

    def close(self, **final_attrs: Any) -> Path:
        return super().close(**self.counts, **final_attrs)


def open_pickplace(path: str | os.PathLike) -> h5py.File:
    """Open a pick-and-place dataset read-only after checking that it is one."""
    return open_dataset(path, FORMAT, tuple(ALL_FIELDS), "a pick-and-place dataset", FORMAT_VERSION)


@dataclass
class PickPlaceData:
    """A pick-and-place dataset in memory, exactly as stored (crops stay uint8)."""

    path: Path
    arrays: dict[str, np.ndarray]
    attrs: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    @property
    def num_transitions(self) -> int:
        return len(self.arrays["actions"])

    @property
    def num_episodes(self) -> int:
        return len(self.arrays["episode_start"])

    def normalized_actions(self) -> np.ndarray:
        """float32 [N, 2]: actions mapped to [-1, 1] over the workspace (the model's Da = 2 input, protocol §P8)."""
        return C.normalize_xy(self.arrays["actions"])

    def factored(self, states: np.ndarray | slice) -> np.ndarray:
        """float32 [n, 6, 14, 18, 18] model inputs of the given state indices."""
        a = self.arrays
        return factored_state(a["crops"][states], a["boxes"][states], a["held"][states])

    def episode_states(self, e: int) -> slice:
        start = int(self.arrays["episode_start"][e])
        return slice(start, start + int(self.arrays["episode_length"][e]) + 1)

    def episode_transitions(self, e: int) -> np.ndarray:
        return np.flatnonzero(self.arrays["episode"] == e)


def load_pickplace(path: str | os.PathLike) -> PickPlaceData:
    """Load a whole pick-and-place dataset into memory."""
    with open_pickplace(path) as f:
        try:
            arrays = {k: f[k][()] for k in ALL_FIELDS}
        except OSError as e:
            raise ActionbindError(f"{path}: corrupt dataset ({e})") from None
        attrs = {k: decode_attr(v) for k, v in f.attrs.items()}
    return PickPlaceData(Path(path), arrays, attrs)
