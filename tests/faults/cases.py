"""The survey's cases, by verb: what each command is and what it should give (see ``survey.py``)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from survey import Case
from workspace import TINY, program_env

E, W, OK = "error", "warning", "ok"
TRAIN = ("train", "shapes-hard", "--train-data", "data/train.h5", "--eval-data", "data/eval.h5", "--epochs", "1",
         "--out-dir", "out", *TINY)
EVAL = ("eval", "runs/tiny", "--no-save", "--data", "data/eval.h5", "--negatives", "20")


# -- checks of the workspace after a case ---------------------------------------------------------------------

class nothing_left:
    """No new entry appeared in ``folder`` during the case (a ``.partial``, a half-written output or run) but
    the ``expected`` ones."""

    def __init__(self, folder: str, expected: tuple[str, ...] = ()):
        self.folder = folder
        self.seen: set[str] = set(expected)
        self.expected = set(expected)

    def _names(self, ws: Path) -> set[str]:
        d = ws / self.folder
        return {p.name for p in d.iterdir()} if d.exists() else set()

    def before(self, ws: Path) -> None:
        self.seen = self._names(ws) | self.expected

    def __call__(self, ws: Path) -> str | None:
        new = sorted(self._names(ws) - self.seen)
        return f"left in {self.folder}: {new}" if new else None


def not_run(marker: str):
    """The crafted pickle's command did not run."""
    def check(ws: Path) -> str | None:
        return f"the crafted file ran its code ({marker} exists)" if (ws / marker).exists() else None
    return check


def resumes_whole(run: str, epochs: int):
    """``metrics.jsonl`` of ``run`` holds one row per epoch 0..epochs-1, each once."""
    def check(ws: Path) -> str | None:
        path = ws / run / "metrics.jsonl"
        if not path.exists():
            return f"{run} has no metrics.jsonl"
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        seen = [r["epoch"] for r in rows if "epoch" in r and "eval" not in r and "loss" in r]
        return None if seen == list(range(epochs)) else f"{run}: epochs logged {seen}, expected 0..{epochs - 1}"
    return check


# -- whole programs -------------------------------------------------------------------------------------------

def _program(ws: Path, args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "actionbind", *args], cwd=ws, env=program_env(), text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _wait_for(path: Path, proc: subprocess.Popen, seconds: float = 300) -> None:
    end = time.monotonic() + seconds
    while not path.exists() and proc.poll() is None and time.monotonic() < end:
        time.sleep(0.05)


def _finish(proc: subprocess.Popen, start: float, timeout: float = 600) -> tuple[int | None, str, float]:
    try:
        _, err = proc.communicate(timeout=timeout)
        return proc.returncode, err, time.monotonic() - start
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return None, err, time.monotonic() - start


def kill_then_resume(run: str, epochs: int, sig: int):
    """Train ``run`` for ``epochs``, send ``sig`` once its first epoch is committed, then ``train --resume``."""
    def program(ws: Path):
        start = time.monotonic()
        first = _program(ws, (*TRAIN[:6], "--epochs", str(epochs), "--out-dir", "runs", "--run-name", run, *TINY))
        _wait_for(ws / "runs" / run / "checkpoint" / "LATEST", first)
        first.send_signal(sig)
        code, err, _ = _finish(first, start)
        if code is None:
            return None, err, time.monotonic() - start
        if sig != signal.SIGKILL and "Traceback" in err:
            return code, err, time.monotonic() - start
        return _finish(_program(ws, ("train", "--resume", f"runs/{run}")), start)
    return program


def kill_collect_then_rerun(ws_out: str):
    """``kill -9`` a collection mid-way, then collect again to the same file."""
    def program(ws: Path):
        start = time.monotonic()
        args = ("collect", "shapes-eval", "--episodes", "3000", "--out", ws_out)
        first = _program(ws, args)
        time.sleep(6)
        first.kill()
        first.communicate()
        return _finish(_program(ws, ("collect", "shapes-eval", "--episodes", "40", "--out", ws_out)), start)
    return program


def while_locked(lock_path: str, what: str, args):
    """Run ``args`` while another process holds the lock at ``lock_path`` (taken through the library)."""
    def program(ws: Path):
        start = time.monotonic()
        hold = subprocess.Popen(
            [sys.executable, "-c", "import sys, time\nfrom actionbind import runs\n"
             f"with runs.Lock({str(ws / lock_path)!r}, {what!r}):\n    print('held', flush=True)\n"
             "    time.sleep(120)\n"], cwd=ws, text=True, stdout=subprocess.PIPE,
            env=program_env())
        hold.stdout.readline()
        try:
            return _finish(_program(ws, args), start)
        finally:
            hold.kill()
            hold.wait()
    return program


def collect_twice(out: str):
    """Collect to ``out``, then again to the same file (which replaces it, with a warning)."""
    def program(ws: Path):
        start = time.monotonic()
        args = ("collect", "shapes-eval", "--episodes", "2", "--out", out)
        code, err, _ = _finish(_program(ws, args), start)
        return (code, err, 0.0) if code else _finish(_program(ws, args), start)
    return program


def closed_pipe(args):
    """``actionbind ARGS | head -1``."""
    def program(ws: Path):
        start = time.monotonic()
        done = subprocess.run(f"{sys.executable} -m actionbind {' '.join(args)} | head -1", shell=True, cwd=ws,
                              env=program_env(), capture_output=True, text=True, timeout=300)
        return (0 if "Traceback" not in done.stderr else 1), done.stderr, time.monotonic() - start
    return program


# -- the cases ------------------------------------------------------------------------------------------------

def top_level() -> list[Case]:
    return [
        Case("cli/no-args", (), OK), Case("cli/help", ("--help",), OK), Case("cli/version", ("--version",), OK),
        Case("cli/verb-typo", ("trian",), E), Case("cli/unknown-verb", ("frobnicate", "x"), E),
        Case("cli/presets", ("presets",), OK),
        Case("cli/debug-only", ("--debug",), E),
        Case("cli/help-into-closed-pipe", ("--help",), OK, program=closed_pipe(("--help",))),
        Case("cli/presets-into-closed-pipe", ("presets",), OK, program=closed_pipe(("presets",))),
    ]


def collect() -> list[Case]:
    c = ("collect", "shapes-eval", "--out")
    return [
        Case("collect/no-preset", ("collect",), E),
        Case("collect/unknown-preset", ("collect", "shapes-evl", "--out", "out/x.h5"), E),
        Case("collect/train-preset", ("collect", "shapes-hard", "--out", "out/x.h5"), E),
        Case("collect/episodes-0", (*c, "out/x.h5", "--episodes", "0"), E, check=nothing_left("out")),
        Case("collect/episodes-negative", (*c, "out/x.h5", "--episodes", "-3"), E, check=nothing_left("out")),
        Case("collect/episodes-text", (*c, "out/x.h5", "--episodes", "many"), E),
        Case("collect/episodes-float", (*c, "out/x.h5", "--episodes", "2.5"), E),
        Case("collect/workers-0", (*c, "out/x.h5", "--episodes", "2", "--workers", "0"), E),
        Case("collect/workers-negative", (*c, "out/x.h5", "--episodes", "2", "--workers", "-1"), E),
        Case("collect/seed-negative", (*c, "out/x.h5", "--episodes", "2", "--seed", "-1"), E,
             check=nothing_left("out")),
        Case("collect/renderer-bogus", (*c, "out/x.h5", "--episodes", "2", "--renderer", "magic"), E),
        Case("collect/unknown-flag", (*c, "out/x.h5", "--episode", "2"), E),
        Case("collect/env-id-bogus", (*c, "out/x.h5", "--episodes", "2", "--env-id", "NoSuch-v9"), E,
             check=nothing_left("out")),
        Case("collect/out-is-folder", (*c, "data", "--episodes", "2"), E),
        Case("collect/out-empty", (*c, "", "--episodes", "2"), E),
        Case("collect/out-read-only", (*c, "ro/x.h5", "--episodes", "2"), E, read_only=("ro",),
             check=nothing_left("ro")),
        Case("collect/out-exists", (*c, "out/replaced.h5", "--episodes", "2"), W,
             program=collect_twice("out/replaced.h5")),
        Case("collect/out-no-suffix", (*c, "out/x", "--episodes", "2"), OK),
        Case("collect/disk-full", (*c, "out/full.h5", "--episodes", "40"), E, limit_bytes=200_000,
             check=nothing_left("out")),
        Case("collect/disk-full-at-once", (*c, "out/full0.h5", "--episodes", "40"), E, limit_bytes=1,
             check=nothing_left("out")),
        Case("collect/good", (*c, "out/good.h5", "--episodes", "3"), OK),
        Case("collect/kill-9-then-rerun", ("collect", "...", "kill -9", "rerun"), OK,
             program=kill_collect_then_rerun("out/killed.h5"), check=nothing_left("out", ("killed.h5",))),
        Case("collect/while-output-locked", ("collect", "shapes-eval", "--out", "out/locked.h5"), E,
             program=while_locked("out/locked.h5.lock", "output out/locked.h5",
                                  ("collect", "shapes-eval", "--episodes", "2", "--out", "out/locked.h5"))),
    ]


def train() -> list[Case]:
    t = TRAIN
    return [
        Case("train/no-preset", ("train",), E),
        Case("train/unknown-preset", ("train", "shapes-hrad"), E),
        Case("train/collect-preset", ("train", "shapes-eval"), E),
        Case("train/epochs-0", (*t, "--epochs", "0"), E, check=nothing_left("out")),
        Case("train/epochs-negative", (*t, "--epochs", "-2"), E),
        Case("train/batch-0", (*t, "--batch-size", "0"), E),
        Case("train/batch-larger-than-data", (*t, "--batch-size", "100000", "--run-name", "big-batch"), W),
        Case("train/lr-negative", (*t, "--lr", "-0.1"), E),
        Case("train/lr-nan", (*t, "--lr", "nan"), E),
        Case("train/lr-text", (*t, "--lr", "fast"), E),
        Case("train/hinge-negative", (*t, "--hinge", "-1"), E),
        Case("train/sigma-0", (*t, "--sigma", "0"), E),
        Case("train/threads-0-is-torch-default", (*t, "--threads", "0", "--run-name", "threads0"), OK),
        Case("train/threads-negative", (*t, "--threads", "-4"), E),
        Case("train/slots-0", (*t, "--model.num-slots", "0"), E),
        Case("train/embed-0", (*t, "--model.embed-dim", "0"), E),
        Case("train/hidden-negative", (*t, "--model.hidden", "-8"), E),
        Case("train/binding-bogus", (*t, "--model.binding", "telepathy"), E),
        Case("train/binding-indexed-wrong-actions", (*t, "--model.binding", "indexed"), E),
        Case("train/image-size-wrong", (*t, "--model.image-size", "64"), E, check=nothing_left("out")),
        Case("train/channels-wrong", (*t, "--model.in-channels", "1"), E, check=nothing_left("out")),
        Case("train/action-dim-wrong", (*t, "--model.action-dim", "3"), E, check=nothing_left("out")),
        Case("train/device-cuda-absent", (*t, "--device", "cuda"), E),
        Case("train/device-bogus", (*t, "--device", "abacus"), E),
        Case("train/precision-bogus", (*t, "--precision", "fp8"), E),
        Case("train/kernels-bogus", (*t, "--kernels", "turbo"), E),
        Case("train/eval-dedup-bogus", (*t, "--eval-dedup", "some"), E),
        Case("train/max-episodes-0-is-all", (*t, "--max-train-episodes", "0", "--run-name", "all-eps"), OK),
        Case("train/fit-check-negative", (*t, "--fit-check", "-1"), E),
        Case("train/log-every-0", (*t, "--log-every", "0"), E),
        Case("train/run-name-slash", (*t, "--run-name", "a/../../b"), E, check=nothing_left("out")),
        Case("train/run-name-300-chars", (*t, "--run-name", "r" * 300), E, check=nothing_left("out")),
        Case("train/run-name-empty-is-generated", (*t, "--run-name", ""), OK),
        Case("train/out-dir-read-only", (*t, "--out-dir", "ro"), E, read_only=("ro",), check=nothing_left("ro")),
        Case("train/out-dir-is-file", (*t, "--out-dir", "data/eval.h5"), E),
        Case("train/data-missing", (*t, "--train-data", "data/nope.h5"), E, check=nothing_left("out")),
        Case("train/data-junk", (*t, "--train-data", "data/junk.h5"), E, check=nothing_left("out")),
        Case("train/data-zero-bytes", (*t, "--train-data", "data/zero-bytes.h5"), E, check=nothing_left("out")),
        Case("train/data-truncated", (*t, "--train-data", "data/truncated.h5"), E, check=nothing_left("out")),
        Case("train/data-folder", (*t, "--train-data", "data/a-folder.h5"), E, check=nothing_left("out")),
        Case("train/data-text", (*t, "--train-data", "data/text.h5"), E, check=nothing_left("out")),
        Case("train/data-foreign-hdf5", (*t, "--train-data", "data/foreign.h5"), E, check=nothing_left("out")),
        Case("train/data-other-format", (*t, "--train-data", "data/other-format.h5"), E, check=nothing_left("out")),
        Case("train/data-format-99", (*t, "--train-data", "data/v99.h5"), E, check=nothing_left("out")),
        Case("train/data-no-episodes", (*t, "--train-data", "data/no-episodes.h5"), E, check=nothing_left("out")),
        Case("train/data-action-25", (*t, "--train-data", "data/action25.h5"), E, check=nothing_left("out")),
        Case("train/data-no-actions", (*t, "--train-data", "data/no-actions.h5"), E, check=nothing_left("out")),
        Case("train/eval-data-missing", (*t, "--eval-data", "data/nope.h5"), E, check=nothing_left("out")),
        Case("train/eval-split-as-train", (*t, "--train-data", "data/eval.h5", "--run-name", "on-eval",
                                            "--fit-check", "0"), W),
        Case("train/disk-full", (*t, "--run-name", "full"), E, limit_bytes=60_000),
        Case("train/good", (*t, "--run-name", "good"), OK),
        Case("train/same-name-again", (*t, "--run-name", "good"), E),
        Case("train/resume-missing", ("train", "--resume", "runs/nope"), E),
        Case("train/resume-a-file", ("train", "--resume", "data/eval.h5"), E),
        Case("train/resume-crafted-pickle", ("train", "--resume", "runs/crafted"), E,
             check=not_run("PWNED-1")),
        Case("train/resume-crafted-legacy", ("train", "--resume", "runs/crafted-legacy"), E,
             check=not_run("PWNED-2")),
        Case("train/resume-truncated-weights", ("train", "--resume", "runs/truncated"), E),
        Case("train/resume-no-config", ("train", "--resume", "runs/no-config"), E),
        Case("train/resume-bad-config", ("train", "--resume", "runs/bad-config"), E),
        Case("train/resume-no-state", ("train", "--resume", "runs/no-state"), E),
        Case("train/resume-bad-latest", ("train", "--resume", "runs/bad-latest"), E),
        Case("train/resume-swapped-files", ("train", "--resume", "runs/swapped"), E),
        Case("train/resume-with-preset-flag", ("train", "--resume", "runs/tiny", "--lr", "0.1"), E),
        Case("train/resume-finished", ("train", "--resume", "runs/tiny"), OK),
        Case("train/resume-unfinished", ("train", "--resume", "runs/resumable"), OK,
             check=resumes_whole("runs/resumable", 2)),
        Case("train/resume-with-epochs-flag", ("train", "--resume", "runs/tiny", "--epochs", "2"), E),
        Case("train/kill-9-then-resume", ("train", "...", "kill -9", "--resume"), OK,
             program=kill_then_resume("killed", 3, signal.SIGKILL), check=resumes_whole("runs/killed", 3)),
        Case("train/sigterm-then-resume", ("train", "...", "kill -TERM", "--resume"), OK,
             program=kill_then_resume("termed", 3, signal.SIGTERM), check=resumes_whole("runs/termed", 3)),
        Case("train/while-run-locked", ("train", "--resume", "runs/resumable"), E,
             program=while_locked("runs/resumable/.lock", "run folder runs/resumable",
                                  ("train", "--resume", "runs/resumable"))),
    ]


def evaluate() -> list[Case]:
    e = EVAL
    return [
        Case("eval/no-run", ("eval",), E),
        Case("eval/run-missing", ("eval", "runs/nope", "--data", "data/eval.h5"), E),
        Case("eval/run-is-data", ("eval", "data/eval.h5", "--data", "data/eval.h5"), E),
        Case("eval/run-no-weights", ("eval", "runs/no-weights", "--no-save", "--data", "data/eval.h5"), E),
        Case("eval/run-truncated", ("eval", "runs/truncated", "--no-save", "--data", "data/eval.h5"), E),
        Case("eval/run-bad-config", ("eval", "runs/bad-config", "--no-save", "--data", "data/eval.h5"), E),
        Case("eval/data-missing", (*e[:3], "--data", "data/nope.h5"), E),
        Case("eval/data-junk", (*e[:3], "--data", "data/junk.h5"), E),
        Case("eval/data-folder", (*e[:3], "--data", "data/a-folder.h5"), E),
        Case("eval/data-format-99", (*e[:3], "--data", "data/v99.h5"), E),
        Case("eval/data-episodes-attr-wrong", (*e[:3], "--data", "data/episodes7.h5"), E),
        Case("eval/data-nan-ids", (*e[:3], "--data", "data/nan-ids.h5"), E),
        Case("eval/data-action-negative", (*e[:3], "--data", "data/action-1.h5"), E),
        Case("eval/data-train-split", (*e[:3], "--data", "data/train.h5"), W),
        Case("eval/negatives-0-is-all", (*e, "--negatives", "0"), OK),
        Case("eval/negatives-negative", (*e, "--negatives", "-5"), E),
        Case("eval/negatives-100000", (*e, "--negatives", "100000"), E),
        Case("eval/batch-0", (*e, "--batch", "0"), E),
        Case("eval/dedup-bogus", (*e, "--dedup", "often"), E),
        Case("eval/ties-bogus", (*e, "--ties", "random"), E),
        Case("eval/device-bogus", (*e, "--device", "abacus"), E),
        Case("eval/device-cuda-absent", (*e, "--device", "cuda"), E),
        Case("eval/precision-bogus", (*e, "--precision", "fp4"), E),
        Case("eval/weights-missing", (*e, "--weights", "runs/tiny/nope.safetensors"), E),
        Case("eval/weights-truncated", (*e, "--weights", "runs/truncated/model.safetensors"), E),
        Case("eval/weights-not-safetensors", (*e, "--weights", "data/eval.h5"), E),
        Case("eval/embeddings-read-only", (*e, "--embeddings", "ro/emb.npz"), E, read_only=("ro",),
             check=nothing_left("ro")),
        Case("eval/json-read-only", (*e, "--json", "ro/r.json"), E, read_only=("ro",), check=nothing_left("ro")),
        Case("eval/json-disk-full", (*e, "--json", "out/eval-full.json"), E, limit_bytes=2_000,
             check=nothing_left("out")),
        Case("eval/unseen-in-missing", (*e, "--unseen-in", "data/nope.h5"), E),
        Case("eval/pretrained-unknown", ("eval", "--pretrained", "shapes-hrad", "--data", "data/eval.h5"), E),
        Case("eval/pretrained-not-shipped", ("eval", "--pretrained", "cubes-soft", "--data", "data/eval.h5"), E),
        Case("eval/pretrained-wrong-data", ("eval", "--pretrained", "pong-cswm", "--data", "data/eval.h5",
                                             "--no-save"), E),
        Case("eval/save-read-only-run", ("eval", "runs/ro", "--data", "data/eval.h5", "--negatives", "20"), E,
             read_only=("runs/ro",)),
        Case("eval/good", e, OK),
        Case("eval/good-json", (*e, "--json", "out/eval.json"), OK),
    ]


def sweep() -> list[Case]:
    s = ("sweep", "shapes-hard", "--out", "out/sweep", "--results", "out/results", "--dry-run")
    return [
        Case("sweep/no-preset", ("sweep",), E),
        Case("sweep/unknown-preset", ("sweep", "shapes-hrad", "--dry-run"), E),
        Case("sweep/collect-preset", ("sweep", "shapes-eval", "--dry-run"), E),
        Case("sweep/seeds-text", (*s, "--seeds", "a-b"), E),
        Case("sweep/seeds-backwards", (*s, "--seeds", "3-1"), E),
        Case("sweep/seeds-empty", (*s, "--seeds", ""), E),
        Case("sweep/seeds-negative", (*s, "--seeds", "-1"), E),
        Case("sweep/max-hours-0-is-none", (*s, "--max-hours", "0"), OK),
        Case("sweep/max-hours-negative", (*s, "--max-hours", "-2"), E),
        Case("sweep/jobs-0", (*s, "--jobs", "0"), E),
        Case("sweep/cpus-per-job-0", (*s, "--cpus-per-job", "0"), E),
        Case("sweep/backend-bogus", (*s, "--backend", "slurm"), E),
        Case("sweep/tag-slash", (*s, "--tag", "a/b"), E),
        Case("sweep/tag-plus", (*s, "--tag", "a+b"), E),
        Case("sweep/connect-timeout-0", (*s[:-1], "--backend", "ray", "--address", "127.0.0.1:6379",
                                         "--connect-timeout", "0"), E),
        Case("sweep/ray-address-malformed", (*s[:-1], "--backend", "ray", "--address", "not-a-host:xx"), E),
        Case("sweep/ray-address-no-port", (*s[:-1], "--backend", "ray", "--address", "10.0.0.1:"), E),
        Case("sweep/ray-address-refused", (*s[:-1], "--backend", "ray", "--address", "127.0.0.1:1",
                                           "--connect-timeout", "3"), E, timeout=120),
        Case("sweep/results-read-only", ("sweep", "shapes-hard", "--out", "out/sweep", "--results", "ro/results",
                                         "--seeds", "0", "--max-hours", "0.001"), E, read_only=("ro",)),
        Case("sweep/dry-run-data-missing", s, OK),
        Case("sweep/while-sweep-locked", ("sweep", "shapes-hard", "--out", "out/sweep-busy"), E,
             program=while_locked("out/sweep-busy/.lock", "sweep folder out/sweep-busy",
                                  ("sweep", "shapes-hard", "--out", "out/sweep-busy", "--results", "out/res-b",
                                   "--seeds", "0", "--max-hours", "0.01", "--train-data", "data/train.h5",
                                   "--eval-data", "data/eval.h5", *TINY[:-2]))),
    ]


def report() -> list[Case]:
    def r(store, *more):
        return ("report", store, "--out", "out/report.md", *more)
    return [
        Case("report/good", r("results"), OK),
        Case("report/store-missing", r("no-such-results"), E),
        Case("report/store-empty", r("results-empty"), E),
        Case("report/store-is-file", r("data/eval.h5"), E),
        Case("report/record-no-eval", r("results-no-eval"), E),
        Case("report/record-no-seed", r("results-no-seed"), E),
        Case("report/record-string-metric", r("results-string-metric"), E),
        Case("report/record-nan-metric", r("results-nan-metric"), E),
        Case("report/record-seed-not-file-name", r("results-wrong-seed"), E),
        Case("report/record-row-not-folder", r("results-wrong-row"), E),
        Case("report/record-not-json", r("results-not-json"), E),
        Case("report/record-empty", r("results-empty-file"), E),
        Case("report/record-a-list", r("results-a-list"), E),
        Case("report/record-bad-name", r("results-bad-name"), E),
        Case("report/records-differ-in-protocol", r("results-mixed-protocol"), E),
        Case("report/out-without-suffix", ("report", "results", "--out", "out/report"), E),
        Case("report/out-read-only", ("report", "results", "--out", "ro/report.md"), E, read_only=("ro",),
             check=nothing_left("ro")),
        Case("report/readme-missing", r("results", "--readme", "NOPE.md"), E),
        Case("report/readme-without-markers", r("results", "--readme", "README-nomarkers.md"), E),
    ]


def tools() -> list[Case]:
    b = ("bench", "--steps", "1")
    return [
        Case("bench/steps-0", ("bench", "--steps", "0"), E),
        Case("bench/batch-0", (*b, "--batch", "0"), E),
        Case("bench/kernels-bogus", (*b, "--kernels", "turbo"), E),
        Case("bench/precision-bogus", (*b, "--precision", "fp3"), E),
        Case("bench/device-bogus", (*b, "--device", "abacus"), E),
        Case("bench/threads-negative", (*b, "--threads", "-1"), E),
        Case("bench/large-batch-0", (*b, "--large-batch", "0"), E),
        Case("bench/eval-episodes-negative", (*b, "--eval-episodes", "-1"), E),
        Case("bench/encoder-bogus", (*b, "--encoders", "huge"), E),
        Case("bench/model-bogus", (*b, "--models", "telepathy"), E),
        Case("bench/unknown-flag", (*b, "--fast"), E),
        Case("ceiling/no-keep", ("ceiling", "data/eval.h5"), E),
        Case("ceiling/keep-out-of-range", ("ceiling", "data/eval.h5", "--keep", "99"), E),
        Case("ceiling/keep-negative", ("ceiling", "data/eval.h5", "--keep", "-1"), E),
        Case("ceiling/data-missing", ("ceiling", "data/nope.h5", "--keep", "0"), E),
        Case("ceiling/data-junk", ("ceiling", "data/junk.h5", "--keep", "0"), E),
        Case("ceiling/data-nan-ids", ("ceiling", "data/nan-ids.h5", "--keep", "0"), E),
        Case("ceiling/good", ("ceiling", "data/eval.h5", "--keep", "0", "1"), OK),
        Case("overlap/no-args", ("overlap",), E),
        Case("overlap/one-file", ("overlap", "data/train.h5"), E),
        Case("overlap/missing", ("overlap", "data/train.h5", "data/nope.h5"), E),
        Case("overlap/junk", ("overlap", "data/train.h5", "data/junk.h5"), E),
        Case("overlap/horizon-0", ("overlap", "data/train.h5", "data/eval.h5", "--horizons", "0"), E),
        Case("overlap/good", ("overlap", "data/train.h5", "data/eval.h5"), OK),
        Case("demo/epochs-negative", ("demo", "--epochs", "-1"), E),
        Case("demo/workers-0", ("demo", "--workers", "0"), E),
        Case("demo/precision-bogus", ("demo", "--precision", "fp16"), E),
        Case("demo/unknown-flag", ("demo", "--turbo"), E),
    ]


def all_cases(ws: Path) -> list[Case]:
    """Every case, in the order they run (later cases may use what earlier ones wrote, e.g. ``runs/good``)."""
    return [*top_level(), *collect(), *train(), *evaluate(), *sweep(), *report(), *tools()]
