"""A survey of the CLI under bad input and a failing machine (issue 58): about 150 cases, each run and judged.

Every case is one ``actionbind ...`` command in a prepared workspace (tiny Shapes data, a one-epoch run, crafted
files) with what a careful user should get: ``error`` (a non-zero exit and one line on stderr naming the
problem), ``warning`` (exit 0 with an ``actionbind VERB: warning:`` line) or ``ok`` (exit 0). A case fails as

* ``traceback``: a Python traceback, or death by a signal (a segfault);
* ``hang``: no exit within the case's time limit;
* ``silent``: exit 0 (or no warning) where an error (a warning) was due;
* ``noisy``: an error of more than one line;
* ``corrupted``: the case's own check of the workspace afterwards failed (a ``.partial`` left behind, a run
  folder that no longer resumes, a crafted file that ran).

Each command runs in a process forked from this one (which imports the package but runs no tensor work, so the
children start in milliseconds); the cases that need a whole program (``kill -9``, two commands at once, a
closed pipe) start ``python -m actionbind``. Run it with ``python tests/faults/survey.py [--out FILE]
[--only PATTERN]``; ``tests/test_fault_survey.py`` (slow suite) asserts that every case passes.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parent))
from workspace import REPO, prepare  # noqa: E402  (the survey's fixtures, beside this file)

PROGRESS = re.compile(r"^[\w/ .+-]+: \d+(/\d+)? [\w ]+( \(\d+%\))?, \d+ s(, |$)")
"""A plain progress line, which may precede an error."""


@dataclass(frozen=True)
class Case:
    """One command and what it should give."""

    name: str
    """Unique id, ``group/what``."""
    argv: tuple[str, ...]
    """The arguments after ``actionbind``; ``{ws}`` stands for the workspace folder."""
    expect: str
    """``error``, ``warning`` or ``ok``."""
    limit_bytes: int | None = None
    """A file-size limit for the command (a write past it fails as on a full disk)."""
    read_only: tuple[str, ...] = ()
    """Workspace folders made read-only (mode 0o555) while the case runs."""
    check: Callable[[Path], str | None] | None = None
    """Called with the workspace afterwards: None if all is well, else what is wrong."""
    env: dict = field(default_factory=dict)
    """Extra environment variables."""
    timeout: float = 300.0
    """Seconds before the case counts as a hang."""
    program: Callable[[Path], tuple[int | None, str, float]] | None = None
    """Runs the case itself (a whole program: kill -9, two commands at once); (exit code, stderr, seconds)."""


@dataclass
class Outcome:
    case: Case
    code: int | None
    stderr: str
    seconds: float
    verdict: str = ""
    """``pass`` or the failure's kind (see the module docstring)."""
    detail: str = ""


# -- running one case -----------------------------------------------------------------------------------------

def _child(case: Case, ws: Path, err_fd: int) -> None:
    """In the forked child: redirect output, apply the limits, run the CLI, exit with its code."""
    import resource
    import traceback

    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    os.dup2(err_fd, 2)                            # a pipe: a file-size limit does not cut the error short
    os.chdir(ws)
    os.environ.update(case.env)
    if case.limit_bytes:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (case.limit_bytes, case.limit_bytes))
    code = 70
    try:
        from actionbind.cli import main

        code = main([a.replace("{ws}", str(ws)) for a in case.argv])
    except SystemExit as e:                      # argparse / tyro exit
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException:                        # noqa: BLE001 - an escaping exception is what we look for
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except Exception:                        # noqa: BLE001
            pass
        os._exit(code)


def read_only(folder: Path, on: bool) -> None:
    """Make ``folder`` read-only (mode 0o555) or writable again; as root, whom mode bits do not stop, also
    immutable (``chattr +i``, which stops root too)."""
    if not on and os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(folder)], check=True, capture_output=True)
    folder.chmod(0o555 if on else 0o755)
    if on and os.geteuid() == 0:
        subprocess.run(["chattr", "+i", str(folder)], check=True, capture_output=True)


def run_forked(case: Case, ws: Path) -> tuple[int | None, str, float]:
    """Run ``case`` in a forked child: (exit code, or -signal, or None on a hang; stderr; seconds)."""
    for rel in case.read_only:
        read_only(ws / rel, True)
    read, write = os.pipe()
    start = time.monotonic()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        _child(case, ws, write)
    os.close(write)
    chunks: list[bytes] = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: os.read(read, 65536), b"")), daemon=True)
    reader.start()
    code = None
    while time.monotonic() - start < case.timeout:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            code = os.waitstatus_to_exitcode(status)
            break
        time.sleep(0.02)
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    seconds = time.monotonic() - start
    reader.join(10)
    os.close(read)
    for rel in case.read_only:
        read_only(ws / rel, False)
    return code, b"".join(chunks).decode(errors="replace"), seconds


def judge(case: Case, code: int | None, err: str, ws: Path) -> tuple[str, str]:
    """(verdict, detail) of one run."""
    lines = [line for line in err.splitlines() if line.strip() and not PROGRESS.match(line)]
    if code is None:
        return "hang", f"no exit in {case.timeout:.0f} s"
    if "Traceback" in err or code < 0 or code == 70:
        tail = lines[-1] if lines else f"exit {code}"
        return "traceback", tail[:200]
    problem = case.check(ws) if case.check else None
    if problem:
        return "corrupted", problem
    warned = [line for line in lines if ": warning:" in line]
    if case.expect == "error":
        if code == 0:
            return "silent", "exit 0"
        errors = [line for line in lines if line not in warned]
        if len(errors) != 1:
            return "noisy", f"{len(errors)} lines: " + " | ".join(errors[:3])[:200]
        return "pass", errors[0][:200]
    if code != 0:
        return "unexpected-error", (lines[-1] if lines else f"exit {code}")[:200]
    if case.expect == "warning" and not warned:
        return "silent", "no warning"
    return "pass", (warned[0] if warned else "exit 0")[:200]


def run_case(case: Case, ws: Path) -> Outcome:
    if hasattr(case.check, "before"):
        case.check.before(ws)
    if case.program:
        code, err, seconds = case.program(ws)
    else:
        code, err, seconds = run_forked(case, ws)
    verdict, detail = judge(case, code, err, ws)
    return Outcome(case, code, err, seconds, verdict, detail)


# -- the report -----------------------------------------------------------------------------------------------

def table(outcomes: list[Outcome]) -> str:
    """A Markdown summary and one row per case."""
    kinds: dict[str, int] = {}
    for o in outcomes:
        kinds[o.verdict] = kinds.get(o.verdict, 0) + 1
    expected = {k: sum(o.case.expect == k for o in outcomes) for k in ("error", "warning", "ok")}
    lines = [f"{len(outcomes)} cases ({expected['error']} bad inputs that must fail with one line, "
             f"{expected['warning']} suspicious inputs that must warn, {expected['ok']} that must work): "
             + ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())) + ".", "",
             "| case | command | expected | exit | verdict | what it said |", "|---|---|---|---|---|---|"]
    for o in outcomes:
        cmd = " ".join(o.case.argv).replace("{ws}/", "").replace("|", "\\|")
        said = o.detail.replace(str(REPO), "<repository>").replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {o.case.name} | `actionbind {cmd[:90]}` | {o.case.expect} | {o.code} | {o.verdict} | "
                     f"{said[:160]} |")
    return "\n".join(lines) + "\n"


def survey(only: str = "*", keep: Path | None = None) -> list[Outcome]:
    """Prepare a workspace, run every case whose name matches ``only``, return the outcomes."""
    from cases import all_cases

    import actionbind.cli  # noqa: F401 - imported (not run) here, so that each forked case starts at once
    import actionbind.evaluate  # noqa: F401
    import actionbind.train  # noqa: F401

    with tempfile.TemporaryDirectory(prefix="actionbind-survey-") as tmp:
        ws = keep or Path(tmp)
        ws.mkdir(parents=True, exist_ok=True)
        ws.chmod(0o755)                           # the read-only cases may run as another user
        if not (ws / ".prepared").exists():       # a kept workspace is prepared once
            prepare(ws)
            (ws / ".prepared").touch()
        outcomes = []
        for case in all_cases(ws):
            if fnmatch.fnmatch(case.name, only):
                o = run_case(case, ws)
                outcomes.append(o)
                print(f"{o.verdict:>10}  {o.case.name}  ({o.seconds:.1f} s)  {o.detail[:100]}", flush=True)
        return outcomes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="write the Markdown table here")
    parser.add_argument("--only", default="*", help="run only the cases whose name matches this glob")
    parser.add_argument("--keep", help="use (and keep) this folder as the workspace")
    args = parser.parse_args()
    outcomes = survey(args.only, Path(args.keep) if args.keep else None)
    text = table(outcomes)
    print(text.splitlines()[0])
    if args.out:
        Path(args.out).write_text(text)
    return 0 if all(o.verdict == "pass" for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
