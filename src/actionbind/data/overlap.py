"""How much of an evaluation split its training split already holds, verbatim.

The collection protocols keep splits apart only loosely: the grid worlds draw train and eval episodes from
different seeds, and the Atari collector skips a valid or test episode only when its *start* RAM equals a train
episode's start RAM (``docs/protocol.md`` §A2-A3). Later states, and start states that a train episode passes
through mid-way, may still coincide. :func:`split_overlap` measures what that leaves: the fraction of the eval
split's observations, state ids and ranking queries that occur exactly in the train split.

A ranking query of horizon h is what the evaluation scores (Table 1): obs_0 of an eval episode, the actions
a_0..a_{h-1}, and obs_h. It counts as seen when some train episode holds the same observation at a step t, the
same h actions from t on, and the same observation at t + h. Observations compare by a 128-bit BLAKE2b digest
of their bytes (the ``frame_stack`` frames that make one observation), so memory stays at 16 bytes a frame.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from actionbind.data.checks import env_family
from actionbind.data.hdf5 import Episodes, load_episodes
from actionbind.errors import ActionbindError


def observation_digests(ep: Episodes) -> list[list[bytes]]:
    """[E][T+1] digests of every observation (the ``frame_stack`` frames from step t on, as stored)."""
    s = ep.frame_stack
    return [[hashlib.blake2b(frames[t:t + s].tobytes(), digest_size=16).digest() for t in range(ep.steps + 1)]
            for frames in ep.frames]


def _segment(obs: list[bytes], actions: np.ndarray, t: int, h: int) -> bytes:
    """Key of (obs_t, a_t..a_{t+h-1}, obs_{t+h}) of one episode."""
    return obs[t] + actions[t:t + h].astype(np.int64).tobytes() + obs[t + h]


def _check_horizons(horizons: Sequence[int]) -> None:
    if not horizons or any(int(h) < 1 for h in horizons):
        raise ActionbindError(f"--horizons must be integers >= 1, got {list(horizons)}")


def _check_splits(train: Episodes, other: Episodes, horizons: Sequence[int]) -> None:
    _check_horizons(horizons)
    fam_train, fam_other = (env_family(e.attrs.get("env_id", "")) for e in (train, other))
    if fam_train != fam_other:
        raise ActionbindError(f"{other.path} comes from {other.attrs.get('env_id')!r} but {train.path} from "
                              f"{train.attrs.get('env_id')!r}: not splits of one environment")
    if train.frames.shape[2:] != other.frames.shape[2:] or train.frame_stack != other.frame_stack:
        raise ActionbindError(f"{other.path} holds frames {other.frames.shape[2:]} stacked {other.frame_stack}, "
                              f"but {train.path} holds {train.frames.shape[2:]} stacked {train.frame_stack}: "
                              "not splits of one dataset")


def _seen(d_train: list[list[bytes]], train: Episodes, d_other: list[list[bytes]], other: Episodes,
          horizons: Sequence[int]) -> dict[int, np.ndarray]:
    out = {}
    for h in horizons:
        if h > min(train.steps, other.steps):
            continue
        segments = {_segment(obs, acts, t, h) for obs, acts in zip(d_train, train.actions)
                    for t in range(train.steps - h + 1)}
        out[int(h)] = np.array([_segment(obs, acts, 0, h) in segments for obs, acts in zip(d_other, other.actions)],
                               dtype=bool)
    return out


def seen_queries(train: Episodes, other: Episodes, horizons: Sequence[int] = (1, 5, 10)) -> dict[int, np.ndarray]:
    """Horizon -> bool [E]: whether episode i of ``other``'s h-step ranking query occurs verbatim in ``train``
    (horizons longer than either split's episodes are left out)."""
    _check_splits(train, other, horizons)
    return _seen(observation_digests(train), train, observation_digests(other), other, horizons)


def overlap(train: Episodes, other: Episodes, horizons: Sequence[int] = (1, 5, 10)) -> dict[str, Any]:
    """Fractions of ``other``'s observations, state ids and ranking queries that occur in ``train``.

    Returns ``observations`` (over every step of every episode), ``start_observations`` (obs_0 only),
    ``state_ids`` (None unless both files name the same state id) and ``queries`` (horizon -> fraction of
    episodes whose h-step query is in train; horizons longer than either split's episodes are left out).
    """
    _check_splits(train, other, horizons)
    d_train, d_other = observation_digests(train), observation_digests(other)
    seen = {d for ep in d_train for d in ep}
    in_train = np.array([[d in seen for d in ep] for ep in d_other], dtype=bool)      # [E, T+1]
    out: dict[str, Any] = {"train": str(train.path), "data": str(other.path), "episodes": other.num_episodes,
                           "observations": float(in_train.mean()), "start_observations": float(in_train[:, 0].mean()),
                           "state_ids": None, "queries": {}}
    key = train.attrs.get("state_id", "")
    if key and key == other.attrs.get("state_id", "") and key in train.extras and key in other.extras:
        ids = {row.tobytes() for ep in train.extras[key] for row in ep}
        out["state_ids"] = float(np.mean([[row.tobytes() in ids for row in ep] for ep in other.extras[key]]))
    out["queries"] = {str(h): float(hit.mean()) for h, hit in _seen(d_train, train, d_other, other, horizons).items()}
    return out


def split_overlap(train: str | Path, data: str | Path, horizons: Sequence[int] = (1, 5, 10)) -> dict[str, Any]:
    """:func:`overlap` of two dataset files (both are loaded into memory)."""
    _check_horizons(horizons)
    return overlap(load_episodes(train), load_episodes(data), horizons)


def format_overlap(result: dict[str, Any]) -> str:
    """One line: ``DATA in TRAIN: observations .. (obs_0 ..), state ids .., queries at 1 / 5 / 10 steps ..``."""
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}%"                       # noqa: E731
    q = result["queries"]
    return (f"{Path(result['data']).name} in {Path(result['train']).name}: observations "
            f"{pct(result['observations'])} (obs_0 {pct(result['start_observations'])}), state ids "
            f"{pct(result['state_ids'])}, queries at {' / '.join(q) or '-'} steps "
            f"{' / '.join(pct(v) for v in q.values()) or '-'}")
