"""State shards (issue 60): a collection keeps its simulator states; a rebuild from them redraws the same datasets."""

import shutil
import time

import numpy as np
import pytest

pytest.importorskip("pybullet")

import actionbind.data.pickplace.collect as pp  # noqa: E402
import actionbind.data.pickplace.states as st  # noqa: E402
from actionbind.data.hdf5 import content_digest  # noqa: E402
from actionbind.data.pickplace.collect import (  # noqa: E402
    collect_pickplace_demos, collect_pickplace_train, load_pickplace,
)
from actionbind.errors import ActionbindError  # noqa: E402

TRAIN = {"transitions": 40, "seed": 3, "chunk_size": 1, "progress": False}     # the pickplace_tiny fixture's
DEMOS = {"task": "three-towers", "episodes": 2, "seed": 5, "chunk_size": 1, "progress": False}


def no_simulation(*args, **kwargs):
    raise AssertionError("a chunk with a state shard was simulated")


@pytest.fixture
def states(pickplace_tiny, tmp_path):
    """Copies of the fixture's state folders (the fixture is shared: tests must not touch its own)."""
    data = pickplace_tiny / "data"
    out = {}
    for name in ("train", "demos"):
        out[name] = tmp_path / f"{name}.states"
        shutil.copytree(data / f"{name}.h5.states", out[name])
    return out


def test_rebuild_equals_direct_collection(pickplace_tiny, states, tmp_path, monkeypatch):
    data = pickplace_tiny / "data"
    monkeypatch.setattr(pp, "train_episode", no_simulation)
    monkeypatch.setattr(pp, "demo_episode", no_simulation)
    t0 = time.perf_counter()
    train = collect_pickplace_train(tmp_path / "train.h5", states=states["train"], from_states=True, **TRAIN)
    # a plain collection draws every chunk whose shard it finds too (no from_states needed)
    demos = collect_pickplace_demos(out_path=tmp_path / "demos.h5", states=states["demos"], **DEMOS)
    rebuild_s = time.perf_counter() - t0
    for name, stats in (("train", train), ("demos", demos)):
        assert stats["rebuilt_chunks"] == stats["chunks"] > 0, name
        assert content_digest(tmp_path / f"{name}.h5") == content_digest(data / f"{name}.h5"), name
        a, b = load_pickplace(tmp_path / f"{name}.h5"), load_pickplace(data / f"{name}.h5")
        np.testing.assert_array_equal(a["crops"], b["crops"])
        assert a.attrs["states_folder"] == str(states[name])
    direct_s = sum(load_pickplace(data / f"{n}.h5").attrs["seconds"] for n in ("train", "demos"))
    print(f"\nrebuild {rebuild_s:.1f} s, direct collection {direct_s:.1f} s: ratio {rebuild_s / direct_s:.3f}")
    assert rebuild_s < direct_s


def test_interrupted_rebuild_resumes(pickplace_tiny, states, tmp_path, monkeypatch):
    real, calls = st.draw_states, []

    def crash_at_second(renderer, arrays):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("simulated crash")
        return real(renderer, arrays)

    out = tmp_path / "train.h5"
    monkeypatch.setattr(st, "draw_states", crash_at_second)
    with pytest.raises(RuntimeError, match="simulated crash"):
        collect_pickplace_train(out, states=states["train"], from_states=True, **TRAIN)
    parts = tmp_path / "train.h5.parts"
    assert not out.exists() and [p.name for p in parts.glob("chunk-*.h5")] == ["chunk-00000.h5"]
    monkeypatch.setattr(st, "draw_states", real)
    stats = collect_pickplace_train(out, states=states["train"], from_states=True, **TRAIN)
    assert stats["resumed_chunks"] == 1 and stats["rebuilt_chunks"] == stats["chunks"] - 1
    assert content_digest(out) == content_digest(pickplace_tiny / "data/train.h5")


def one_line_error(match, **kwargs):
    with pytest.raises(ActionbindError, match=match) as e:
        collect_pickplace_train(**kwargs, **TRAIN)
    assert "\n" not in str(e.value)
    return str(e.value)


def test_missing_damaged_or_foreign_shards(states, tmp_path):
    folder = states["train"]
    kw = {"out_path": tmp_path / "t.h5", "states": folder, "from_states": True}
    one_line_error("states folder .*nope.* does not exist", **{**kw, "states": tmp_path / "nope"})
    shard = folder / "chunk-00001.npz"
    good = shard.read_bytes()
    shard.unlink()
    one_line_error(f"state shard not found: {shard}", **kw)
    shard.write_bytes(good[:len(good) // 2])                                      # cut short
    one_line_error(f"{shard}: corrupt state shard", **kw)
    damaged = bytearray(good)
    damaged[len(good) // 2:len(good) // 2 + 64] = bytes(64)                       # zeroed bytes inside an array
    shard.write_bytes(bytes(damaged))
    one_line_error(f"{shard}: corrupt state shard", **kw)
    shard.write_bytes(good)
    with pytest.raises(ActionbindError, match=r"chunk-00000.npz: state shard of other collection settings "
                                              r"\(seed: expected 4, found 3\)"):
        collect_pickplace_train(tmp_path / "t4.h5", states=folder, from_states=True, **{**TRAIN, "seed": 4})
    # what made it past the errors is a correct file
    stats = collect_pickplace_train(**kw, **TRAIN)
    assert stats["transitions"] == 40
