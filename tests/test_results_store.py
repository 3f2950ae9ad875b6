"""The results store: one writer per record, records checked when read, and one protocol per row."""

import json
import socket
import subprocess
import time

import pytest

from actionbind import results, runs, sweep
from actionbind.errors import ActionbindError


def record(row="shapes-hard", seed=0, **change):
    rec = {"format": results.FORMAT, "format_version": 1, "row": row, "preset": row.split("+")[0], "seed": seed,
           "tag": "", "overrides": [], "config": {"lr": 5e-4, "epochs": 100}, "epochs": [],
           "eval": {"horizons": {"1": {"hits@1": 0.99, "mrr": 0.995}}, "slot_correlation": 0.9}}
    rec.update(change)
    return rec


def test_a_record_is_never_replaced(tmp_path):
    path = results.write_record(tmp_path, record())
    before = path.read_text()
    with pytest.raises(ActionbindError, match="already exists .* not replaced"):
        results.write_record(tmp_path, record(eval={}))
    assert path.read_text() == before


@pytest.mark.parametrize("change,message", [
    ({"eval": None}, "'eval' is None; expected a dict"),
    ({"seed": "0"}, "'seed' is '0'; expected a non-negative int"),
    ({"seed": True}, "'seed' is True"),
    ({"format_version": 99}, "format_version 99 is not one this actionbind reads"),
    ({"eval": {"horizons": {"1": {"hits@1": "0.99"}}}}, r"eval.horizons.1.hits@1 is not a finite number"),
    ({"eval": {"horizons": {"1": {"mrr": float("nan")}}}}, r"eval.horizons.1.mrr is not a finite number"),
    ({"eval": {"slot_correlation": "high"}}, "eval.slot_correlation is not a finite number"),
])
def test_a_malformed_record_is_one_line_naming_file_and_field(tmp_path, change, message):
    path = tmp_path / "shapes-hard" / "seed0.json"
    path.parent.mkdir()
    path.write_text(json.dumps(record(**change)))
    with pytest.raises(ActionbindError, match=message) as e:
        results.load_records([tmp_path])
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_missing_key_is_named(tmp_path):
    rec = record()
    del rec["eval"]
    path = tmp_path / "shapes-hard" / "seed0.json"
    path.parent.mkdir()
    path.write_text(json.dumps(rec))
    with pytest.raises(ActionbindError, match="has no 'eval'"):
        results.read_record(path)


@pytest.mark.parametrize("where", ["shapes-soft/seed0.json", "shapes-hard/seed1.json"])
def test_a_record_must_sit_at_its_row_and_seed(tmp_path, where):
    path = tmp_path / where
    path.parent.mkdir()
    path.write_text(json.dumps(record()))
    with pytest.raises(ActionbindError, match="belongs at shapes-hard/seed0.json"):
        results.load_records([tmp_path])


def test_seeds_of_one_row_must_share_the_protocol(tmp_path):
    results.write_record(tmp_path, record(seed=0))
    results.write_record(tmp_path, record(seed=1, config={"lr": 5e-4, "epochs": 100, "threads": 8, "device": "cuda"}))
    assert [r["seed"] for r in results.load_records([tmp_path])] == [0, 1]   # threads, device: same protocol
    results.write_record(tmp_path, record(seed=2, config={"lr": 0.1, "epochs": 1}))
    with pytest.raises(ActionbindError, match=r"seed2.json: trained with other settings .*epochs: 100 -> 1"):
        results.load_records([tmp_path])


def test_files_that_are_not_seed_records_are_not_read(tmp_path):
    results.write_record(tmp_path, record())
    (tmp_path / "shapes-hard" / "seed0.json.bak").write_text("junk")
    (tmp_path / "shapes-hard" / "seeds.json").write_text("junk")
    assert len(results.load_records([tmp_path])) == 1


def test_a_record_held_by_a_live_sweep_is_skipped(tmp_path):
    job = {"name": "shapes-hard__seed0", "row": "shapes-hard", "seed": 0}
    other = {"name": "shapes-hard__seed1", "row": "shapes-hard", "seed": 1}
    lock = results.record_lock(tmp_path, "shapes-hard", 0).path
    lock.parent.mkdir(parents=True)
    owner = subprocess.Popen(["sleep", "60"])
    try:
        lock.write_text(json.dumps({"pid": owner.pid, "host": socket.gethostname(), "started": "now"}))
        states = {}
        import contextlib

        with contextlib.ExitStack() as held:
            mine = sweep.claim_records([job, other], str(tmp_path), held, states)
            assert mine == [other] and states == {job["name"]: "busy"}
            assert results.record_lock(tmp_path, "shapes-hard", 1).path.exists()    # held while the sweep runs
        assert not results.record_lock(tmp_path, "shapes-hard", 1).path.exists()
    finally:
        owner.kill()
        owner.wait()


def test_a_record_that_appeared_meanwhile_counts_as_done(tmp_path):
    import contextlib

    results.write_record(tmp_path, record())
    states = {}
    with contextlib.ExitStack() as held:
        job = {"name": "shapes-hard__seed0", "row": "shapes-hard", "seed": 0}
        assert sweep.claim_records([job], str(tmp_path), held, states) == [] and states[job["name"]] == "done"


def test_an_address_where_nothing_answers_fails_fast_in_one_line():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                          # nothing listens there now
    with pytest.raises(ActionbindError, match=f"^cannot join the Ray cluster at 127.0.0.1:{port}: "):
        sweep.reach_ray(f"127.0.0.1:{port}", 5.0)
    sweep.reach_ray("auto", 0.1)                        # left to Ray


def test_a_peer_that_is_no_ray_head_times_out_in_one_line():
    """A port that accepts connections but never speaks Ray: Ray alone would retry for minutes."""
    class FakeRay:
        def init(self, **kw):
            time.sleep(30)

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    address = f"127.0.0.1:{server.getsockname()[1]}"
    try:
        sweep.reach_ray(address, 2.0)                      # it answers TCP
        t = time.monotonic()
        with pytest.raises(ActionbindError, match=f"^cannot join the Ray cluster at {address}: no Ray answer "
                                                  r"within 0.5 s \(--connect-timeout\)$"):
            sweep.join_ray(FakeRay(), address, 0.5)
        assert time.monotonic() - t < 5
    finally:
        server.close()
