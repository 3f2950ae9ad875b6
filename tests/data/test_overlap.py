import json
from pathlib import Path

import numpy as np
import pytest

from actionbind.cli import main
from actionbind.data.hdf5 import Episodes
from actionbind.data.overlap import format_overlap, overlap, split_overlap
from actionbind.errors import ActionbindError


def episodes(rng, n, steps, stack, values=2, name="x.h5", env_id="ALE/Pong-v5"):
    """Tiny episodes drawn from few frame values and actions, so that many observations and queries repeat."""
    frames = rng.integers(0, values, size=(n, steps + stack, 1, 1, 2), dtype=np.uint8)     # [E, F, 1, 1, 2]
    ram = rng.integers(0, 6, size=(n, steps + 1, 2), dtype=np.uint8)
    return Episodes(Path(name), frames, rng.integers(0, 2, size=(n, steps)), {"ram": ram},
                    {"frame_stack": stack, "state_id": "ram", "env_id": env_id})


def brute(train, other, horizons):
    """Reference: compare arrays directly, no hashing."""
    s = train.frame_stack
    obs = lambda ep, e, t: ep.frames[e, t:t + s]                                   # noqa: E731
    E, T = train.num_episodes, train.steps
    found = np.array([[any(np.array_equal(obs(other, i, t), obs(train, e, u)) for e in range(E) for u in range(T + 1))
                       for t in range(other.steps + 1)] for i in range(other.num_episodes)])
    ids = np.array([[any(np.array_equal(other.extras["ram"][i, t], train.extras["ram"][e, u])
                         for e in range(E) for u in range(T + 1))
                     for t in range(other.steps + 1)] for i in range(other.num_episodes)])
    queries = {}
    for h in horizons:
        if h > min(T, other.steps):
            continue
        queries[str(h)] = float(np.mean([any(
            np.array_equal(obs(other, i, 0), obs(train, e, u))
            and np.array_equal(obs(other, i, h), obs(train, e, u + h))
            and np.array_equal(other.actions[i, :h], train.actions[e, u:u + h])
            for e in range(E) for u in range(T - h + 1)) for i in range(other.num_episodes)]))
    return found.mean(), found[:, 0].mean(), ids.mean(), queries


@pytest.mark.parametrize("stack", [1, 2])
@pytest.mark.parametrize("values", [2, 4])
def test_matches_brute_force(stack, values):
    rng = np.random.default_rng(stack * 10 + values)
    train, other = episodes(rng, 12, 6, stack, values), episodes(rng, 15, 4, stack, values)
    for i in range(0, 15, 2):                                # every other episode: a train segment, some altered
        e, u = rng.integers(12), rng.integers(3)
        other.frames[i], other.actions[i] = train.frames[e, u:u + 4 + stack], train.actions[e, u:u + 4]
        other.extras["ram"][i] = train.extras["ram"][e, u:u + 5]
        if i % 4 == 0:
            other.frames[i, 0] = 7                                   # a frame value that train never shows
        if i % 6 == 0:
            other.actions[i, rng.integers(4)] = 2                        # an action that train never takes
    got = overlap(train, other, horizons=(1, 2, 4, 5, 9))
    o, o0, ids, q = brute(train, other, (1, 2, 4, 5, 9))
    assert got["observations"] == pytest.approx(o) and got["start_observations"] == pytest.approx(o0)
    assert got["state_ids"] == pytest.approx(ids)
    assert got["queries"].keys() == q.keys() == {"1", "2", "4"}                    # 5 and 9 exceed 4 steps
    assert got["queries"] == pytest.approx(q)
    assert all(0 < v < 1 for v in [o, o0, ids, *q.values()])                   # hits and misses at every level


def test_planted_queries_are_found_and_a_changed_action_is_not():
    rng = np.random.default_rng(0)
    train = episodes(rng, 4, 8, 2, values=255)
    other = episodes(rng, 3, 3, 2, values=255)
    other.frames[0] = train.frames[2, 3:3 + 5]                # episode 0 = train episode 2 from step 3 on
    other.actions[0] = train.actions[2, 3:6]
    other.frames[1] = train.frames[1, 0:5]                    # episode 1: same frames, another action at step 2
    other.actions[1] = train.actions[1, 0:3]
    other.actions[1, 2] = 1 - other.actions[1, 2]
    got = overlap(train, other, horizons=(1, 3))
    assert got["queries"] == {"1": pytest.approx(2 / 3), "3": pytest.approx(1 / 3)}
    assert got["start_observations"] == pytest.approx(2 / 3)
    assert got["observations"] == pytest.approx(8 / 12)
    line = format_overlap(got)
    assert line.startswith("x.h5 in x.h5: observations 66.7% (obs_0 66.7%)") and "1 / 3 steps 66.7% / 33.3%" in line


def test_no_state_ids_and_mismatched_splits():
    rng = np.random.default_rng(1)
    train, other = episodes(rng, 3, 4, 2), episodes(rng, 3, 4, 2)
    other.attrs["state_id"] = ""
    assert overlap(train, other)["state_ids"] is None
    with pytest.raises(ActionbindError, match="stacked 1"):
        overlap(train, episodes(rng, 3, 4, 1))
    with pytest.raises(ActionbindError, match="not splits of one environment"):
        overlap(train, episodes(rng, 3, 4, 2, env_id="ALE/SpaceInvaders-v5"))
    with pytest.raises(ActionbindError, match="--horizons must be integers >= 1"):
        overlap(train, other, horizons=(0,))


def test_files_and_cli(shapes_data, capsys):
    train, ev = shapes_data
    same = split_overlap(ev, ev)                             # a split against itself holds everything
    assert same["observations"] == same["state_ids"] == 1.0 and same["queries"] == {"1": 1.0, "5": 1.0, "10": 1.0}
    assert main(["overlap", str(train), str(ev), str(ev), "--horizons", "1", "5", "--json"]) == 0
    out = capsys.readouterr().out.splitlines()
    first, second = json.loads(out[0]), json.loads(out[2])
    assert first == split_overlap(train, ev, (1, 5)) and second["observations"] == first["observations"]
    assert out[1] == format_overlap(first) and out[1].startswith(f"{Path(ev).name} in {Path(train).name}: ")
