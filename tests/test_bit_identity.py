"""Same-seed tiny trainings of every model kind and binding give the weights and metrics of a golden file.

Each case trains a tiny model for two epochs through :func:`actionbind.train.train` and evaluates it through
:func:`actionbind.evaluate.evaluate_config`, then records the sha256 of the final and the selected weights,
every training step's loss, per-tensor sums and the evaluation's numbers. On the host that wrote
``tests/golden/bit_identity.json`` (same torch and numpy, CPU capability, CPU model and thread count: the
fingerprint) the record must equal the golden one exactly, so a refactor that changes one bit of a
trajectory fails here. On another host floating point differs, and the float summaries are compared with
``rtol = 1e-4`` instead.

Regenerate the golden file (only when numbers are meant to change, which invalidates the campaign's records):
``PYTHONPATH=src python tests/test_bit_identity.py --regen``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from actionbind import train as train_mod
from actionbind.config import EvalConfig, FWMConfig, FWMEvalConfig, ModelConfig, TrainConfig
from actionbind.evaluate import evaluate_config

GOLDEN = Path(__file__).parent / "golden" / "bit_identity.json"
REGEN = os.environ.get("ACTIONBIND_REGEN_GOLDEN") == "1"
THREADS = 1
"""torch threads of every case: a reduction's order, and so its last bits, may depend on the thread count."""
SKIP = {"seconds", "cpu_seconds", "encode_seconds", "transitions_per_s"}
"""Result fields that are timings, not numbers of the model."""

_CSWM = dict(hidden=32, cnn_hidden=8, value_dim=16)
_FWM = dict(layers=2, hidden=32, edge_dim=16, value_dim=16)


def _cswm(binding: str, kernels: str = "auto"):
    def make(data, out):
        train, ev = data["shapes"]
        indexed = binding == "indexed"
        model = ModelConfig(binding=binding, action_dim=20 if indexed else 14, **_CSWM)
        cfg = TrainConfig(train_data=train, eval_data=(ev,), env="shapes", model=model, epochs=2, batch_size=32,
                          max_train_episodes=1, fit_check=64, precision="fp32", kernels=kernels, device="cpu",
                          action_encoding="onehot" if indexed else "position", out_dir=out)
        return cfg, lambda run: EvalConfig(run=str(run), save=False, device="cpu")
    return make


def _fwm(binding: str, kernels: str = "auto", **model):
    def make(data, out):
        train, demos = data["pickplace"]
        cfg = TrainConfig(train_data=train, eval_data=(demos,), env="pickplace",
                          model=FWMConfig(binding=binding, **{**_FWM, **model}), epochs=2, batch_size=8, lr=5e-4,
                          hinge_mode="slot_mean", select_best=False, fit_check=16, precision="fp32",
                          kernels=kernels, device="cpu", out_dir=out,
                          encode_passes="joint" if model.get("attention_per_layer") else "separate")
        return cfg, lambda run: FWMEvalConfig(run=str(run), probe_epochs=2, probe_hidden=16, probe_batch=32,
                                              copies=2, simulate=False, negatives_cache="", attention_demos=0,
                                              save=False, device="cpu")
    return make


CASES = {
    **{f"cswm-{b}": _cswm(b) for b in ("copy", "indexed", "soft", "hard")},
    **{f"cswm-{b}-reference": _cswm(b, "reference") for b in ("copy", "indexed", "soft", "hard")},
    **{f"fwm-{b}": _fwm(b) for b in ("copy", "soft")},
    **{f"fwm-{b}-reference": _fwm(b, "reference") for b in ("copy", "soft")},
    # soft attention's other paths: alpha per layer, the action on the edges, the pick/place bit, Xavier init
    "fwm-soft-per-layer": _fwm("soft", attention_per_layer=True, edge_actions=True, action_type_bit=True,
                               xavier_init=True),
    "fwm-soft-per-layer-reference": _fwm("soft", "reference", attention_per_layer=True, edge_actions=True,
                                         action_type_bit=True, xavier_init=True),
}
"""Case name -> (data, out folder) -> (the training config, run folder -> the evaluation config)."""


# -- tiny data ------------------------------------------------------------------------------------------------

def write_pickplace(path: Path, episodes: int, steps: int, kind: str, task: str, seed: int) -> str:
    """A synthetic pick-and-place file of the stored layout (random crops, boxes, positions and actions): the
    same bytes on every host, unlike a simulator's, and no simulator needed."""
    from actionbind.data.pickplace.store import PickPlaceWriter
    from actionbind.envs.pickplace import config as C

    rng = np.random.default_rng(seed)
    E, T, K = episodes, steps, 6
    S, N = E * (T + 1), E * T
    corner = rng.integers(0, 60, (S, K, 2, 2))                          # (row0, col0) of every crop box
    size = rng.integers(6, 30, (S, K, 2, 2))                            # box height, width (end <= 90)
    t = np.tile(np.arange(T), E)
    e = np.repeat(np.arange(E), T)
    arrays = {
        "crops": rng.integers(0, 256, (S, K, 2, 3, 18, 18), dtype=np.uint8),
        "boxes": np.concatenate([corner, corner + size], -1).astype(np.int16),
        "held": (rng.random((S, K)) < 0.1).astype(np.uint8),
        "positions": rng.uniform(-0.2, 0.2, (S, K, 3)).astype(np.float32),
        "fallback": np.zeros((S, K, 2), np.uint8),
        "actions": rng.uniform(C.WORKSPACE_LOW, C.WORKSPACE_HIGH, (N, 2)).astype(np.float32),
        "action_type": (t % 2).astype(np.uint8), "cube": rng.integers(0, K, N).astype(np.int8),
        "expert": np.ones(N, np.uint8), "state": (e * (T + 1) + t).astype(np.int64),
        "episode": e.astype(np.int32), "step": t.astype(np.int16),
        "episode_start": (np.arange(E) * (T + 1)).astype(np.int64), "episode_length": np.full(E, T, np.int16),
        "episode_seed": np.arange(E, dtype=np.uint64), "spawn": np.zeros((E, K, 2)), "yaw": np.zeros((E, K)),
        "attempt": np.arange(E, dtype=np.int64), "success": np.ones(E, np.uint8), "invalid": np.zeros(E, np.uint8),
        "truncated": np.zeros(E, np.uint8)}
    w = PickPlaceWriter(path, {"kind": kind, "task": task, "seed": seed})
    w.append(arrays)
    return str(w.close())


@pytest.fixture(scope="module")
def data(shapes_data, tmp_path_factory):
    d = tmp_path_factory.mktemp("bit-identity")
    return {"shapes": shapes_data,
            "pickplace": (write_pickplace(d / "train.h5", 3, 8, "train", "tower", 11),
                          write_pickplace(d / "demos.h5", 2, 6, "demos", "three-towers", 12))}


# -- records --------------------------------------------------------------------------------------------------

def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def fingerprint() -> dict:
    """What the last bits of a CPU training depend on besides the code."""
    return {"torch": torch.__version__, "numpy": np.__version__,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "cpu": cpu_model(), "threads": THREADS}


def weights_sha256(path: Path) -> str:
    """sha256 over every tensor of a weights file in key order: name, dtype, shape, bytes."""
    h = hashlib.sha256()
    state = load_file(str(path))
    for k in sorted(state):
        v = state[k].contiguous()
        h.update(f"{k}|{v.dtype}|{tuple(v.shape)}|".encode())
        h.update(v.numpy().tobytes())
    return h.hexdigest()


def numbers(x, prefix: str = "", long: int = 0) -> dict:
    """The numeric leaves of a result (timings left out) as ``{"a/b/0": value}``; non-finite floats as strings
    so that exact comparison of the JSON holds. With ``long``, a list of more leaves (the evaluation's sample
    of embeddings) is summarised as its count, sum and sum of absolute values (``a/b/#n``, ``#sum``,
    ``#abs``)."""
    out: dict = {}
    if isinstance(x, dict):
        for k, v in x.items():
            if k not in SKIP:
                out.update(numbers(v, f"{prefix}{k}/", long))
    elif isinstance(x, (list, tuple)):
        leaves = numbers(x, prefix) if long else {}
        if long and len(leaves) > long:
            vals = np.array([float(v) for v in leaves.values()])
            return {f"{prefix}#n": float(len(vals)), f"{prefix}#sum": float(vals.sum()),
                    f"{prefix}#abs": float(np.abs(vals).sum())}
        for i, v in enumerate(x):
            out.update(numbers(v, f"{prefix}{i}/", long))
    elif isinstance(x, (bool, int, float, np.integer, np.floating)):
        v = x if isinstance(x, bool) else float(x)
        out[prefix.rstrip("/")] = v if isinstance(v, bool) or math.isfinite(v) else str(v)
    return out


def run_case(name: str, data: dict, out: Path, monkeypatch) -> dict:
    cfg, eval_cfg = CASES[name](data, str(out))
    losses: list[float] = []
    step = train_mod.train_step

    def recording_step(*args, **kwargs):
        parts = step(*args, **kwargs)
        losses.append(parts["loss"].item())
        return parts

    monkeypatch.setattr(train_mod, "train_step", recording_step)
    run = train_mod.train(replace(cfg, run_name=name), progress=False)
    meta = json.loads((run / "metadata.json").read_text())
    epochs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    result = evaluate_config(eval_cfg(run))
    last = load_file(str(run / "last.safetensors"))
    every = json.dumps(numbers(result), sort_keys=True).encode()       # every number of the evaluation
    return {"weights_sha256": {"last": weights_sha256(run / "last.safetensors"),
                               "selected": weights_sha256(run / "model.safetensors")},
            "metrics_sha256": hashlib.sha256(every).hexdigest(), "kernels": meta["kernels"],
            "summary": {"step_losses": losses, "epochs": numbers(epochs),
                        "tensor_sums": {k: last[k].double().sum().item() for k in sorted(last)},
                        "metrics": numbers(result, long=64)}}


def assert_close(got: dict, want: dict, where: str) -> None:
    assert got.keys() == want.keys(), where
    for k, w in want.items():
        g = got[k]
        if isinstance(w, dict):
            assert_close(g, w, f"{where}/{k}")
        elif isinstance(w, list):
            np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-6, err_msg=f"{where}/{k}")
        elif isinstance(w, (int, float)) and not isinstance(w, bool):
            assert g == pytest.approx(w, rel=1e-4, abs=1e-6), f"{where}/{k}"
        else:
            assert g == w, f"{where}/{k}"


@pytest.fixture(scope="module")
def golden():
    """The golden records; in regen mode a fresh set, written when the module's cases are done."""
    if REGEN:
        records: dict = {}
        yield {"fingerprint": fingerprint(), "cases": records}
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps({"fingerprint": fingerprint(), "cases": records}, indent=1, sort_keys=True) + "\n")
        return
    if not GOLDEN.exists():
        pytest.fail(f"{GOLDEN} is missing: regenerate it with `python {Path(__file__).name} --regen`")
    yield json.loads(GOLDEN.read_text())


@pytest.fixture
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(THREADS)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("name", list(CASES))
def test_same_seed_same_numbers(name, data, golden, tmp_path, monkeypatch, one_thread):
    record = run_case(name, data, tmp_path, monkeypatch)
    assert record["kernels"] == ("reference" if name.endswith("reference") else "eager")
    if REGEN:
        golden["cases"][name] = record
        return
    assert name in golden["cases"], f"no golden record of {name}: regenerate {GOLDEN.name}"
    want = golden["cases"][name]
    if golden["fingerprint"] == fingerprint():
        # JSON keeps floats exactly (repr round-trips), so equality here is bit identity of every number
        assert json.loads(json.dumps(record)) == want
    else:
        assert_close(record["summary"], want["summary"], name)


def test_cases_cover_every_binding_of_every_kind():
    """A binding or model kind added to the registries needs its golden record here."""
    from actionbind.kinds import KINDS, binding_names

    assert {name.split("-")[0] for name in CASES} == set(KINDS)
    for kind in KINDS:
        assert {n.split("-")[1] for n in CASES if n.startswith(f"{kind}-")} == set(binding_names(kind)), kind


if __name__ == "__main__":
    if "--regen" in sys.argv[1:]:
        os.environ["ACTIONBIND_REGEN_GOLDEN"] = "1"
    sys.exit(pytest.main(["-q", __file__, *[a for a in sys.argv[1:] if a != "--regen"]]))
