"""``benchmarks/train_step_probe.py``: it times every variant of a preset's step on that preset's own data."""

from __future__ import annotations

import importlib.util
import re
import sys
from dataclasses import replace
from pathlib import Path

from actionbind import presets
from actionbind.cli import main as cli

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "train_step_probe.py"


def test_probe_times_each_variant_on_the_presets_data(tmp_path, monkeypatch, capsys):
    data = tmp_path / "train.h5"
    assert cli(["collect", "shapes-train", "--episodes", "2", "--out", str(data)]) == 0
    desc, cfg = presets.TRAIN["shapes-cswm"]
    monkeypatch.setitem(presets.TRAIN, "shapes-cswm",
                        (desc, replace(cfg, train_data=str(data), batch_size=16, kernels="eager")))
    spec = importlib.util.spec_from_file_location("train_step_probe", SCRIPT)
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    monkeypatch.setattr(sys, "argv", ["train_step_probe.py", "shapes-cswm", "--reps", "2", "--precision", "fp32"])
    capsys.readouterr()
    probe.main()
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "shapes-cswm: train_step at batch 16, fp32, " + out[0].split(", ")[2] + ", median of 2"
    names = [re.match(r"  (.+?)\s{2,}[\d.]+ ms", line).group(1) for line in out[1:]]
    assert names == ["per_slot (preset)", "slot_mean", "random frames", "denormals flushed"]
