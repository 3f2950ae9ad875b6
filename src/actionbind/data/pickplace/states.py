"""State shards: what a pick-and-place collection cannot recompute cheaply, and the rebuild of its pixels from them.

Rendering is about 4 % of a collection; stepping the physics and solving the inverse kinematics are the rest. So
every chunk of a collection (:mod:`.collect`) also writes a *state shard* ``<states>/chunk-NNNNN.npz``: the
simulator state of each stored state (:class:`~actionbind.envs.pickplace.simstate.SimState`) and every array of
the layout that is not drawn from it. A rebuild (``actionbind collect ... --from-states``) draws the crops, boxes,
held flags and fallback flags of every state from its shard and writes the chunk files a collection would have
written, without simulating; the merge is the collection's, so the rebuilt file holds the same datasets byte for
byte (attributes hold dates and timings). Drawing is bit-identical by construction: the env draws its
observations from the same float32 states (see :mod:`actionbind.envs.pickplace.simstate`).

Shard layout (an ``.npz``, zip-deflated; ``S`` states, ``N`` transitions, ``E`` episodes of the chunk, local
indices as in the chunk file)::

    sim_cube_pos  float32 [S, 6, 3]   cube base positions (m); the layout's positions
    sim_cube_orn  float32 [S, 6, 4]   cube base quaternions (x, y, z, w)
    sim_arm       float32 [S, 6]      arm joints (rad)
    sim_fingers   float32 [S, 2]      finger joints (m)
    sim_held_cube int8    [S]         cube in the hand, -1 none
    actions, action_type, cube, expert, state, episode, step           [N]   as in the layout (store.py)
    episode_start, episode_length, episode_seed, spawn, yaw, attempt, success, invalid, truncated   [E]
    meta          str     []          JSON: format, format_version, settings (the collection's, checked on read),
                                      summary (the chunk's: attempts, kept lengths, drops, seconds), versions

The zip's CRC-32 per array catches a damaged shard; a missing, damaged or foreign one is a one-line error naming
the file. ``docs/protocol.md`` §P7 gives the sizes and where the presets keep their shards.
"""

from __future__ import annotations

import json
import os
import time
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from actionbind import __version__
from actionbind.data.pickplace.store import EPISODE_FIELDS, STATE_FIELDS, TRANSITION_FIELDS
from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.simstate import SIM_FIELDS, SimState
from actionbind.errors import ActionbindError
from actionbind.provenance import library_versions

FORMAT = "actionbind-pickplace-states"
FORMAT_VERSION = 1
SHARD_FIELDS = {**{f"sim_{k}": v for k, v in SIM_FIELDS.items()}, **TRANSITION_FIELDS, **EPISODE_FIELDS}
"""Arrays of a shard: name -> (shape of one row, dtype); sim_* have one row per state."""


def shard_path(states: str | os.PathLike, j: int) -> Path:
    """The shard of chunk ``j`` in the folder ``states``."""
    return Path(states) / f"chunk-{j:05d}.npz"


def write_shard(path: Path, arrays: dict[str, np.ndarray], settings: dict, summary: dict) -> Path:
    """Write the shard of a chunk's ``arrays`` (the collector's, sim_* included) atomically: a crash leaves
    ``<path>.<pid>.partial`` at most, never a shard that looks finished."""
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "settings": settings, "summary": summary,
            "actionbind_version": __version__, "versions": library_versions(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    out = {k: np.asarray(arrays[k], dtype=dtype) for k, (_, dtype) in SHARD_FIELDS.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.partial")   # two collections may share a states folder
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, meta=np.array(json.dumps(meta)), **out)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def states_folder(out_path, states: str | os.PathLike | None, from_states: bool) -> tuple[str, bool]:
    """(states folder, rebuild) of a collection from the collectors' arguments (``None``: ``<out>.states``)."""
    folder = str(Path(str(out_path) + ".states")) if states is None else str(states)
    if from_states and not (folder and Path(folder).is_dir()):
        raise ActionbindError(f"from_states: the states folder {folder!r} does not exist (it is the states= of "
                              f"the collection that wrote the shards)")
    return folder, bool(from_states)


def _first_difference(expected: Any, found: Any, where: str = "") -> str:
    """``key: expected X, found Y`` for the first setting that differs (nested dicts by dotted key)."""
    if isinstance(expected, dict) and isinstance(found, dict):
        for k in sorted(set(expected) | set(found)):
            if expected.get(k) != found.get(k):
                return _first_difference(expected.get(k), found.get(k), f"{where}{k}.")
    return f"{where.rstrip('.')}: expected {json.dumps(expected)}, found {json.dumps(found)}"


def read_shard(path: Path, settings: dict) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and summary of a shard written with ``settings`` (JSON-normalised); a missing, unreadable,
    foreign or inconsistent shard raises a one-line :class:`ActionbindError` naming the file."""
    if not path.is_file():
        raise ActionbindError(f"state shard not found: {path} (collect without --from-states to simulate it)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT:
                raise ActionbindError(f"{path} is not a pick-and-place state shard (format != {FORMAT!r})")
            missing = [k for k in SHARD_FIELDS if k not in z.files]
            if missing:
                raise ActionbindError(f"{path}: corrupt state shard (missing array(s) {missing})")
            arrays = {k: z[k] for k in SHARD_FIELDS}
    except ActionbindError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        msg = " ".join(str(e).split()) or e.__class__.__name__
        raise ActionbindError(f"{path}: corrupt state shard ({msg})") from None
    if meta.get("format_version") != FORMAT_VERSION:
        raise ActionbindError(f"{path}: state shard format_version {meta.get('format_version')}, this version "
                              f"reads {FORMAT_VERSION}")
    if meta.get("settings") != settings:
        raise ActionbindError(f"{path}: state shard of other collection settings "
                              f"({_first_difference(settings, meta.get('settings'))})")
    _check(path, arrays)
    return arrays, meta["summary"]


def _check(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Shapes, dtypes and counts consistent with the episodes (S = N + E)."""
    n_ep = len(arrays["episode_length"])
    n_tr = int(arrays["episode_length"].astype(np.int64).sum())
    rows = {"sim": n_tr + n_ep, "tr": n_tr, "ep": n_ep}
    for k, (shape, dtype) in SHARD_FIELDS.items():
        group = "sim" if k.startswith("sim_") else "tr" if k in TRANSITION_FIELDS else "ep"
        a = arrays[k]
        if a.dtype != dtype or a.shape != (rows[group], *shape):
            raise ActionbindError(f"{path}: corrupt state shard ({k} is {a.dtype} {list(a.shape)}, expected "
                                  f"{np.dtype(dtype)} {[rows[group], *shape]})")


def draw_states(renderer, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The layout's per-state arrays (crops, boxes, held, positions, fallback) [S, ...] of the shard's states,
    drawn by ``renderer`` (a :class:`~actionbind.envs.pickplace.simstate.StateRenderer`)."""
    from actionbind import interrupt

    sim = {k: arrays[f"sim_{k}"] for k in SIM_FIELDS}
    n = len(sim["held_cube"])
    out = {k: np.zeros((n, *shape), dtype=dtype) for k, (shape, dtype) in STATE_FIELDS.items()}
    for i in range(n):
        interrupt.check()                              # in-process runs stop between states
        obs = renderer.observe(SimState.from_arrays(sim, i))
        out["crops"][i], out["boxes"][i], out["held"][i], out["fallback"][i] = (obs.crops, obs.boxes, obs.held,
                                                                                obs.fallback)
    out["positions"][:] = sim["cube_pos"]          # float32 already: the collector stored these very values
    return out


def rebuild_arrays(renderer, path: Path, settings: dict, events=None) -> tuple[dict[str, np.ndarray], dict]:
    """A chunk's arrays in the layout, drawn from its shard at ``path``, and the shard's summary; ``events``
    (a queue) receives each episode's length as it is drawn, as a collection's chunk reports it."""
    arrays, summary = read_shard(path, settings)
    drawn = draw_states(renderer, arrays)
    if events is not None:
        for length in arrays["episode_length"]:
            events.put(int(length))
    return {**{k: v for k, v in arrays.items() if not k.startswith("sim_")}, **drawn}, summary


_RENDERERS: dict[Any, Any] = {}   # one render scene per process and config, reused across shards


def renderer_for(config: C.PickPlaceConfig):
    from actionbind.envs.pickplace.simstate import StateRenderer

    if config not in _RENDERERS:
        _RENDERERS[config] = StateRenderer(config)
    return _RENDERERS[config]
