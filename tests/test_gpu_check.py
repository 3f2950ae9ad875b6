"""``benchmarks/gpu_check.sh rows`` on this CPU: a time-boxed sweep whose unfinished run comes back as split state,
which a second call, on a "fresh machine" (no data, no sweep folder), restores and trains further.

Slow (two boxes of about a minute each); the box is long enough that at least one epoch always ends inside it, and
500 epochs never do, so the outcome does not depend on the machine's speed.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _rows(root: Path, out: Path, minutes: float) -> str:
    cmd = ["bash", str(root / "benchmarks" / "gpu_check.sh"), "rows", str(out), str(minutes), "sweeps/t",
           "shapes-hard-quick", "--epochs", "500"]
    subprocess.run(cmd, cwd=root, check=True, capture_output=True, text=True, timeout=900)
    return (out / "log").read_text()


def _metrics(out: Path) -> str:
    with tarfile.open(out / "rows.tgz") as t:
        f = t.extractfile("sweeps/t/runs/shapes-hard-quick__seed0/metrics.jsonl")
        assert f is not None
        return f.read().decode()


def _epochs(log: str) -> int:
    m = re.search(r"shapes-hard-quick__seed0\s+partial \((\d+)/500 epochs", log)
    assert m, log[-2000:]
    return int(m.group(1))


@pytest.mark.slow
def test_rows_box_returns_state_that_the_next_call_resumes(tmp_path: Path) -> None:
    root = tmp_path / "repo"                                  # a copy: the boxes write data/, sweeps/, results/
    (root / "benchmarks").mkdir(parents=True)
    shutil.copy(REPO / "benchmarks" / "gpu_check.sh", root / "benchmarks")
    (root / "src").symlink_to(REPO / "src")

    first = _rows(root, tmp_path / "out1", 1.0)
    done = _epochs(first)
    assert done >= 1
    parts = sorted((tmp_path / "out1").glob("state.tgz.part-*"))
    assert parts
    with tarfile.open(tmp_path / "out1" / "rows.tgz") as t:
        names = t.getnames()
    assert "sweeps/t/runs/shapes-hard-quick__seed0/metrics.jsonl" in names
    assert not [n for n in names if n.endswith((".safetensors", "trainer_state.pt"))]

    # A fresh machine: nothing but the working tree and the carried state.
    shutil.rmtree(root / "sweeps")
    shutil.rmtree(root / "data")
    (root / ".gpu-state").mkdir()
    for p in parts:
        shutil.copy(p, root / ".gpu-state")
    second = _rows(root, tmp_path / "out2", 1.0)
    assert "restored from .gpu-state/: sweeps/t/runs/shapes-hard-quick__seed0/" in second
    assert _epochs(second) > done
    assert _metrics(tmp_path / "out2").startswith(_metrics(tmp_path / "out1"))   # resumed, not restarted
    assert sorted((tmp_path / "out2").glob("state.tgz.part-*"))
