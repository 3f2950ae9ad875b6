"""Warm-started Atari datasets (Pong, Space Invaders): collection loop, discard rules, split de-overlap.

Protocol: ``docs/protocol.md`` §A2 (episode generation), §A4 (frame bookkeeping and storage) and §A8.

One episode (protocol §A2):
    1. ``reset()``; burn-in length ``b = rng.integers(lo, hi)``: Pong 58..99, Space Invaders 50..299.
    2. ``b`` burn-in steps with the epsilon-greedy warm-start policy (eps = 0.5). Only the last two
       screens are kept.
    3. 10 recorded steps of uniformly random actions.
    4. Discard rules, see :func:`discard_reason`, after every burn-in step and the first nine recorded
       steps. The tenth recorded step is kept whatever its outcome (a Space Invaders life lost on it keeps
       the episode), as in the collector that made the paper's data. A discarded episode is not stored;
       collection goes on until the split is full.

Stored per episode (one :class:`~actionbind.data.hdf5.EpisodeWriter` file, ``frame_layout="CHW"``,
``frame_stack=2``, ``frame_order="prev,cur"``)::

    frames  uint8 [12, 3, 50, 50]   f[0]: screen after burn-in step b-1, f[1]: after step b,
                                    f[t+2]: after recorded step t; obs_t = concat(f[t], f[t+1])
    actions int64 [10]              the recorded uniformly random actions a_0..a_9
    ram     uint8 [11, 128]         ram[t]: the RAM when obs_t is current (the state id)
    burnin  int32 [11]              the burn-in length b, repeated over the 11 states (EpisodeWriter
                                    extras are per state; every entry of a row is equal)

Randomness and parallelism: the attempts of a split are cut into fixed chunks of ``chunk_size``
attempts. Chunk ``j`` draws everything from ``np.random.default_rng(SeedSequence(seed, spawn_key=(j,)))``
(the ``j``-th child of ``SeedSequence(seed)``), and chunks are consumed in index order. The file is
the first ``episodes`` accepted, non-overlapping attempts in (chunk, attempt) order, so it does not
depend on the number of worker processes. Workers are started with the "spawn" method, so a script
that calls the collector with ``workers > 1`` must guard its entry point with
``if __name__ == "__main__":``; policies must then be picklable.
"""

from __future__ import annotations

import functools
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from actionbind import interrupt
from actionbind.data.hdf5 import EpisodeWriter
from actionbind.data.pool import ordered_chunks
from actionbind.envs.atari import (
    NUM_ACTIONS, EpsilonGreedy, WarmStartPolicy, get_game, make_atari_env, preprocess_frame, warmstart_policy,
)
from actionbind.errors import ActionbindError

STEPS = 10                    # recorded steps per episode (protocol §A2)
FRAME_STACK = 2               # obs = [previous, current] RGB frames (protocol §A4)
FRAME_ORDER = "prev,cur"
CHUNK_SIZE = 16               # attempts per rng chunk; part of the dataset's identity, recorded in attrs
RNG_SCHEME = "chunk j: default_rng(SeedSequence(seed, spawn_key=(j,))), chunks in index order"


@dataclass
class AtariEpisode:
    """One accepted episode, as stored."""

    frames: np.ndarray    # uint8 [12, 3, 50, 50]
    actions: np.ndarray   # int64 [10]
    ram: np.ndarray       # uint8 [11, 128]
    burnin: int


def discard_reason(game: str, phase: str, reward: float, lives: int, terminated: bool, truncated: bool) -> str | None:
    """Why an episode must be dropped after one step, or None to go on (protocol §A2, step 4).

    Args:
        game: "pong" or "spaceinvaders".
        phase: "burnin" or "recording".
        reward, lives, terminated, truncated: the outcome of the step (``lives`` from ``ale.lives()``).

    Returns:
        ``"<phase>_done"`` if the episode ended; Pong: ``"burnin_reward"`` for a point won or lost during
        burn-in (rewards are ignored while recording); Space Invaders: ``"<phase>_life_lost"`` when
        ``lives != 3``; otherwise None.
    """
    spec = get_game(game)
    if phase not in ("burnin", "recording"):
        raise ActionbindError(f"phase must be 'burnin' or 'recording', got {phase!r}")
    if terminated or truncated:
        return f"{phase}_done"
    if game == "pong" and phase == "burnin" and reward != 0:
        return "burnin_reward"
    if game == "spaceinvaders" and lives != spec.start_lives:
        return f"{phase}_life_lost"
    return None


def collect_episode(env, game: str, policy: WarmStartPolicy, rng: np.random.Generator) -> AtariEpisode | str:
    """Play one warm-started episode (protocol §A2) and return it, or the discard reason.

    Args:
        env: an env from :func:`~actionbind.envs.atari.make_atari_env` (wrappers allowed).
        game: its game name.
        policy: the burn-in policy, used as is (wrap it in ``EpsilonGreedy`` for the protocol's eps = 0.5, §A2).
        rng: the generator for every random choice (burn-in length, policy, recorded actions).
    """
    spec = get_game(game)
    ale = env.unwrapped.ale
    screen, _ = env.reset()
    policy.reset(rng)
    b = int(rng.integers(*spec.burnin))
    ram = ale.getRAM()
    prev = screen
    for _ in range(b):
        action = policy.act(screen, ram, rng)
        prev = screen
        screen, reward, terminated, truncated, _ = env.step(action)
        ram = ale.getRAM()  # a fresh array each call
        reason = discard_reason(game, "burnin", reward, ale.lives(), terminated, truncated)
        if reason:
            return reason
    screens = [prev, screen]          # f[0], f[1]: after burn-in steps b-1 and b
    rams = [ram]                      # ram[0]: the RAM of obs_0
    actions = rng.integers(NUM_ACTIONS, size=STEPS)  # int64 [10], uniformly random
    for t, a in enumerate(actions):
        screen, reward, terminated, truncated, _ = env.step(int(a))
        # The last recorded step is stored whatever its outcome: the original collector appends a step before
        # it looks at the step's end or lost life, so an episode that is complete at that point is kept.
        reason = discard_reason(game, "recording", reward, ale.lives(), terminated, truncated)
        if reason and t < STEPS - 1:
            return reason
        screens.append(screen)
        rams.append(ale.getRAM())
    frames = np.stack([preprocess_frame(s, game) for s in screens])   # [12, 3, 50, 50]
    return AtariEpisode(frames, actions.astype(np.int64), np.stack(rams).astype(np.uint8), b)


def chunk_rng(seed: int, chunk: int) -> np.random.Generator:
    """The generator of attempt chunk ``chunk`` of a split with seed ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(chunk),)))


def iter_chunk(env, game: str, policy: WarmStartPolicy, seed: int, chunk: int,
               chunk_size: int = CHUNK_SIZE) -> Iterator[AtariEpisode | str]:
    """The ``chunk_size`` attempts of chunk ``chunk``, lazily: an episode or a discard reason each."""
    rng = chunk_rng(seed, chunk)
    for _ in range(chunk_size):
        yield collect_episode(env, game, policy, rng)


# -- worker processes: one env and one policy copy per process ---------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(game: str, seed: int, policy: WarmStartPolicy) -> None:
    env = make_atari_env(game)
    env.reset(seed=int(seed))  # emulator is seed-independent; the seed is passed for form (protocol §A1)
    _WORKER.update(env=env, game=game, policy=policy)


def _worker_chunk(seed: int, chunk: int, chunk_size: int) -> list[AtariEpisode | str]:
    return list(iter_chunk(_WORKER["env"], _WORKER["game"], _WORKER["policy"], seed, chunk, chunk_size))


def _iter_chunks(game: str, policy: WarmStartPolicy, seed: int, chunk_size: int,
                 workers: int) -> Iterator[Iterable[AtariEpisode | str]]:
    """Chunk results in index order 0, 1, 2, ... until the consumer stops (:func:`ordered_chunks`).

    In-process (``workers == 1``) a chunk is a lazy iterator over one env, so no attempt past the last one
    needed is played; with workers, whole chunks come back as lists.
    """
    if workers == 1:
        env = make_atari_env(game)
        env.reset(seed=int(seed))
        try:
            yield from ordered_chunks(None, 1, local=lambda c: iter_chunk(env, game, policy, seed, c, chunk_size))
        finally:
            env.close()
        return
    yield from ordered_chunks(functools.partial(_worker_chunk, seed, chunk_size=chunk_size), workers,
                              initializer=_init_worker, initargs=(game, seed, policy), what="Atari collection")


def _ram_keys(rams: Iterable | np.ndarray | None) -> set[bytes]:
    """128-byte keys of start RAMs given as uint8 [N, 128], a list of [128] arrays, or 128-byte ``bytes``."""
    if rams is None:
        return set()
    keys = set()
    for r in rams:
        key = bytes(r) if isinstance(r, (bytes, bytearray)) else np.asarray(r, dtype=np.uint8).tobytes()
        if len(key) != 128:
            raise ActionbindError(f"exclude_start_rams entries must be 128 RAM bytes, got {len(key)}")
        keys.add(key)
    return keys


def read_start_rams(path: str | Path) -> np.ndarray:
    """uint8 [E, 128]: the RAM of ``obs_0`` of every episode of an Atari dataset (without loading frames)."""
    from actionbind.data.hdf5 import open_dataset  # validates the file and names it in errors

    with open_dataset(path) as f:
        if "ram" not in f:
            raise ActionbindError(f"{path} has no 'ram' dataset; is it an Atari dataset?")
        return f["ram"][:, 0]


def collect_atari_split(game: str, split: str, out_path: str | Path, episodes: int, seed: int,
                        policy: WarmStartPolicy | None = None, eps: float = 0.5,
                        exclude_start_rams: Iterable | np.ndarray | None = None, workers: int = 1,
                        progress: bool = True, *, chunk_size: int = CHUNK_SIZE,
                        max_attempts: int | None = None) -> dict[str, Any]:
    """Collect one warm-started split of ``game`` into ``out_path`` (protocol §A2, §A4).

    Args:
        game: "pong" or "spaceinvaders".
        split: a label recorded in the metadata ("train", "valid", "test").
        out_path: the HDF5 file; written to ``<out_path>.partial`` and renamed when complete.
        episodes: accepted episodes to store.
        seed: the split's seed (the protocol: train 1, valid 2, test 3).
        policy: the burn-in policy before epsilon-greedy wrapping; default the game's scripted policy
            (:class:`~actionbind.envs.atari.PongTracker` or :class:`~actionbind.envs.atari.SpaceInvadersSweeper`).
        eps: probability of a uniformly random burn-in action (the protocol: 0.5; 0 uses ``policy`` alone).
        exclude_start_rams: start RAMs (uint8 [N, 128] or 128-byte ``bytes``) of earlier splits; an
            episode whose ``ram[0]`` is among them is skipped and counted in ``skipped_overlap``.
        workers: processes; the file does not depend on it.
        progress: report progress (a bar on a terminal).
        chunk_size: attempts per rng chunk; changing it changes the data.
        max_attempts: give up with ActionbindError after this many attempts (default 50 per episode + 1000).

    Returns:
        The statistics also written as file attributes: ``attempted``, ``accepted``, ``discarded``
        (by reason), ``skipped_overlap``, ``accept_ratio``, ``distinct_start_ram_fraction``, plus the
        timing ``seconds`` and ``episodes_per_s`` and the ``path``.
    """
    spec = get_game(game)
    if int(episodes) < 1:
        raise ActionbindError(f"episodes must be >= 1, got {episodes}")
    if int(workers) < 1:
        raise ActionbindError(f"workers must be >= 1, got {workers}")
    if int(chunk_size) < 1:
        raise ActionbindError(f"chunk_size must be >= 1, got {chunk_size}")
    episodes, workers, chunk_size = int(episodes), int(workers), int(chunk_size)
    max_attempts = int(max_attempts) if max_attempts is not None else 50 * episodes + 1000
    base = policy if policy is not None else warmstart_policy(game)
    burnin_policy = EpsilonGreedy(base, eps)
    description = burnin_policy.describe()
    exclude = _ram_keys(exclude_start_rams)

    attrs = {
        "game": game, "split": split, "frame_order": FRAME_ORDER, "frameskip": spec.frameskip,
        "repeat_action_probability": 0.0, "full_action_space": False, "crop_rows": list(spec.crop_rows),
        "resize": "PIL LANCZOS 50x50", "warmstart": description["kind"], "warmstart_policy": description,
        "eps": float(eps), "burnin_range": list(spec.burnin), "burnin_storage": "burnin[e, :] = b, repeated",
        "recorded_policy": "uniform_random", "chunk_size": chunk_size, "rng": RNG_SCHEME,
        "deoverlap_start_rams": len(exclude), "protocol": "docs/protocol.md §A2-A4",
    }
    from actionbind.progress import progress_bar

    attempted, accepted, skipped = 0, 0, 0
    discarded: Counter[str] = Counter()
    start_keys: set[bytes] = set()
    t0 = time.perf_counter()
    bar = progress_bar(total=episodes, desc=f"{game}-{split}", unit=" episodes", disable=not progress, leave=False)
    try:
        with EpisodeWriter(out_path, env_id=spec.env_id, seed=seed, steps=STEPS,
                           frame_shape=(3, 50, 50), frame_layout="CHW", frame_stack=FRAME_STACK,
                           extras={"ram": ((128,), np.uint8), "burnin": ((), np.int32)}, state_id="ram",
                           attrs=attrs, expected_episodes=episodes) as writer:
            chunks = _iter_chunks(game, burnin_policy, seed, chunk_size, workers)
            try:
                for results in chunks:
                    block: list[AtariEpisode] = []
                    for ep in results:
                        interrupt.check()                 # in-process chunks are played lazily
                        attempted += 1
                        if isinstance(ep, str):
                            discarded[ep] += 1
                        elif ep.ram[0].tobytes() in exclude:
                            skipped += 1
                        else:
                            block.append(ep)
                            start_keys.add(ep.ram[0].tobytes())
                            if accepted + len(block) == episodes:
                                break
                    if block:
                        writer.append(np.stack([e.frames for e in block]), np.stack([e.actions for e in block]),
                                      ram=np.stack([e.ram for e in block]),
                                      burnin=np.repeat(np.array([[e.burnin] for e in block], np.int32),
                                                       STEPS + 1, axis=1))
                        accepted += len(block)
                        bar.update(len(block))
                    bar.set_postfix(attempts=attempted)
                    if accepted == episodes:
                        break
                    if attempted >= max_attempts:
                        raise ActionbindError(
                            f"{game}-{split}: only {accepted} of {episodes} episodes accepted after {attempted} "
                            f"attempts (discarded {dict(discarded)}, skipped_overlap {skipped}); check the policy")
            finally:
                chunks.close()
            seconds = time.perf_counter() - t0
            stats = {
                "attempted": attempted, "accepted": accepted, "discarded": dict(sorted(discarded.items())),
                "skipped_overlap": skipped, "accept_ratio": accepted / attempted,
                "distinct_start_ram_fraction": len(start_keys) / accepted,
            }
            writer.set_attrs(**stats, seconds=round(seconds, 3), episodes_per_s=round(accepted / seconds, 3),
                             workers=workers)
    finally:
        bar.close()
    return {**stats, "seconds": seconds, "episodes_per_s": accepted / seconds, "workers": workers,
            "path": str(out_path)}


def collect_atari(game: str, out_dir: str | Path, train: int = 10000, valid: int = 1000, test: int = 1000,
                  seeds: tuple[int, int, int] = (1, 2, 3), workers: int = 1, policy: WarmStartPolicy | None = None,
                  eps: float = 0.5, progress: bool = True, *, chunk_size: int = CHUNK_SIZE) -> dict[str, dict]:
    """Collect ``<out_dir>/<game>-{train,valid,test}.h5`` (protocol §A2 splits and de-overlap).

    Valid skips episodes whose start RAM equals a train start RAM; test skips those of train and valid.
    A split of size 0 is not written. Returns the stats of each split by name.
    """
    get_game(game)
    if len(seeds) != 3:
        raise ActionbindError(f"seeds must give one seed per split (train, valid, test), got {seeds!r}")
    out_dir = Path(out_dir)
    earlier: list[np.ndarray] = []
    stats: dict[str, dict] = {}
    for split, n, seed in zip(("train", "valid", "test"), (train, valid, test), seeds):
        if n == 0:
            continue
        path = out_dir / f"{game}-{split}.h5"
        exclude = np.concatenate(earlier) if earlier else None
        stats[split] = collect_atari_split(game, split, path, n, seed, policy=policy, eps=eps,
                                           exclude_start_rams=exclude, workers=workers, progress=progress,
                                           chunk_size=chunk_size)
        earlier.append(read_start_rams(path))
    return stats
