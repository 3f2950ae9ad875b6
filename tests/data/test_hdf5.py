import h5py
import numpy as np
import pytest

from actionbind.data.collect import collect_gridworld
from actionbind.data.datasets import PathSet, TransitionSet, encode_actions
from actionbind.data.hdf5 import EpisodeWriter, content_digest, load_episodes
from actionbind.envs.gridworld import position_action, render_shapes
from actionbind.errors import ActionbindError


def write_tiny(path, n=3, steps=4):
    with EpisodeWriter(path, env_id="x", seed=0, steps=steps, frame_shape=(50, 50, 3),
                       extras={"positions": ((5, 2), np.int8)}, state_id="positions") as w:
        for e in range(n):
            w.append(np.full((steps + 1, 50, 50, 3), e, np.uint8), np.arange(steps) + e,
                     positions=np.zeros((steps + 1, 5, 2), np.int8))
    return path


def test_round_trip_and_attrs(tmp_path):
    p = write_tiny(tmp_path / "a.h5")
    ep = load_episodes(p)
    assert ep.frames.dtype == np.uint8 and ep.frames.shape == (3, 5, 50, 50, 3)
    assert ep.actions.tolist()[2] == [2, 3, 4, 5]
    assert ep.extras["positions"].shape == (3, 5, 5, 2) and ep.state_ids is ep.extras["positions"]
    attrs = ep.attrs
    assert attrs["episodes"] == 3 and attrs["env_id"] == "x" and "numpy" in attrs["versions"]
    assert not (tmp_path / "a.h5.partial").exists()


def test_content_digest_sees_data_not_attributes(tmp_path):
    a, b = write_tiny(tmp_path / "a.h5"), write_tiny(tmp_path / "b.h5")
    with h5py.File(b, "a") as f:                              # dates and timings differ between collections
        f.attrs["created"] = "another day"
    digest = content_digest(a)
    assert content_digest(b) == digest and len(digest) == 32
    assert content_digest(a, chunk_bytes=1) == digest         # the chunking leaves it alone
    with h5py.File(b, "a") as f:                              # one changed byte of one frame
        f["frames"][2, 4, 49, 49, 2] = 7
    assert content_digest(b) != digest
    assert content_digest(write_tiny(tmp_path / "c.h5", n=2)) != digest   # fewer episodes


def test_interrupted_write_leaves_no_file(tmp_path):
    p = tmp_path / "b.h5"
    with pytest.raises(RuntimeError):
        with EpisodeWriter(p, env_id="x", seed=0, steps=2, frame_shape=(50, 50, 3)) as w:
            w.append(np.zeros((3, 50, 50, 3), np.uint8), np.zeros(2))
            raise RuntimeError("killed")
    assert not p.exists() and not (tmp_path / "b.h5.partial").exists()


def test_bad_files_give_clear_errors(tmp_path):
    with pytest.raises(ActionbindError, match="dataset not found"):
        load_episodes(tmp_path / "missing.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(ActionbindError, match="not a readable HDF5"):
        load_episodes(junk)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(ActionbindError, match="not an actionbind dataset"):
        load_episodes(other)
    trunc = tmp_path / "trunc.h5"
    data = write_tiny(tmp_path / "full.h5").read_bytes()
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(ActionbindError):
        load_episodes(trunc)


def test_wrong_frame_shape_rejected(tmp_path):
    with EpisodeWriter(tmp_path / "c.h5", env_id="x", seed=0, steps=2, frame_shape=(50, 50, 3)) as w:
        with pytest.raises(ActionbindError, match="frames must be uint8"):
            w.append(np.zeros((3, 40, 50, 3), np.uint8), np.zeros(2))


def test_collect_stores_consistent_ground_truth(shapes_data):
    train, _ = shapes_data
    ep = load_episodes(train)
    assert ep.frames.shape == (6, 101, 50, 50, 3) and ep.actions.shape == (6, 100)
    pos = ep.extras["positions"]
    for e in (0, 5):
        for t in (0, 37, 100):
            np.testing.assert_array_equal(ep.frames[e, t], render_shapes(pos[e, t]))
    attrs = ep.attrs
    assert attrs["env_id"] == "actionbind/ShapesTrain-v0" and attrs["seed"] == 1 and attrs["num_actions"] == 20


def test_collect_is_worker_count_independent(tmp_path):
    a = collect_gridworld("actionbind/ShapesEval-v0", tmp_path / "w1.h5", 60, 5, workers=1, progress=False)
    b = collect_gridworld("actionbind/ShapesEval-v0", tmp_path / "w2.h5", 60, 5, workers=2, progress=False)
    ea, eb = load_episodes(a["path"]), load_episodes(b["path"])
    np.testing.assert_array_equal(ea.frames, eb.frames)
    np.testing.assert_array_equal(ea.actions, eb.actions)


def test_legacy_collection_reproduces_paper_episodes(tmp_path):
    out = collect_gridworld("actionbind/ShapesEval-v0", tmp_path / "l.h5", 2, 2, legacy=True, progress=False)
    ep = load_episodes(out["path"])
    assert ep.extras["positions"][0, 0].tolist() == [[0, 0], [3, 2], [3, 0], [2, 1], [4, 4]]
    assert ep.actions[1, :8].tolist() == [17, 11, 15, 5, 7, 3, 6, 4]


def test_unknown_env(tmp_path):
    with pytest.raises(ActionbindError, match="unknown env"):
        collect_gridworld("actionbind/Nope-v0", tmp_path / "x.h5", 1, 0, progress=False)


def test_transition_and_path_sets(shapes_data):
    train, ev = shapes_data
    ep = load_episodes(train)
    ts = TransitionSet(ep, "position")
    assert len(ts) == 600 and ts.action_dim == 14 and ts.channels == 3
    import torch
    idx = torch.tensor([0, 99, 100, 599])
    obs, act, nxt = ts.batch(idx)
    assert obs.shape == (4, 3, 50, 50) and obs.dtype == torch.uint8      # the encoders take uint8 frames
    # transition 100 is episode 1 step 0
    np.testing.assert_array_equal(obs[2].numpy(), ep.frames[1, 0].transpose(2, 0, 1))
    np.testing.assert_array_equal(nxt[1].numpy(), ep.frames[0, 100].transpose(2, 0, 1))
    np.testing.assert_array_equal(act[3].numpy(), position_action(ep.actions[5, 99], ep.extras["positions"][5, 99]))
    assert encode_actions(ep, "onehot").shape == (6, 100, 20)
    ps = PathSet(load_episodes(ev), "position")
    assert ps.actions.shape == (40, 10, 14) and ps.state_ids.shape == (40, 11, 5, 2)
