"""Failures of the machine and bad files: each is one line on stderr, a non-zero exit, no traceback and no
partial file (issue 58): a full disk or a file-size limit while collecting, a read-only folder, a lock file of
another format, truncated weights, data files whose contents break their format, out-of-range options.

The CLI runs in this process (``actionbind.cli.main``) except where the failure needs its own process (a
file-size limit, a closed pipe, a crash at exit).
"""

import errno
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from actionbind import cli, presets, runs, zoo
from actionbind.cli import main
from actionbind.data import hdf5
from actionbind.data.checks import warn_held_out_split
from actionbind.data.collect import collect_gridworld
from actionbind.errors import ActionbindError, ActionbindWarning
from actionbind.models import build_model

PROGRESS = re.compile(r"^[\w/ .-]+: \d+(/\d+)? [\w ]+( \(\d+%\))?, \d+ s, ")
"""A plain progress line (``collect ...: 5/5 episodes (100%), 0 s, ...``), which may precede an error."""


def one_line(err: str) -> str:
    """The single error line of ``err`` (progress lines aside); fails on a traceback or more lines."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip() and not PROGRESS.match(line)]
    assert len(lines) == 1, err
    return lines[0]


def run_cli(args, cwd, limit_bytes=None, timeout=120):
    """``actionbind ARGS`` in a fresh interpreter, under a file-size limit when given (SIGXFSZ ignored, so
    a write past it fails with EFBIG as on a full disk)."""
    limit = ("    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
             f"    resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes}))\n") if limit_bytes else ""
    code = ("import resource, signal, sys\n"
            "if __name__ == '__main__':\n"
            f"{limit}"
            "    from actionbind.cli import main\n"
            "    sys.exit(main(sys.argv[1:]))\n")
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture(scope="module")
def eval_size(tmp_path_factory):
    """The size of the file `collect shapes-eval --episodes 5` writes."""
    path = tmp_path_factory.mktemp("size") / "x.h5"
    collect_gridworld("actionbind/ShapesEval-v0", path, 5, 2, progress=False)
    return path.stat().st_size


def test_a_file_size_limit_in_collect_is_one_line_and_no_partial(eval_size, tmp_path):
    # the frames fit but the chunk caches and metadata, flushed when the file closes, do not: HDF5 used to
    # crash the interpreter at exit then (SIGSEGV) and leave x.h5.partial behind (a write failing earlier is
    # the full-disk test's, in this process)
    r = run_cli(["collect", "shapes-eval", "--episodes", "5", "--out", "out/x.h5"], tmp_path, eval_size - 500)
    assert r.returncode == 1, r.stderr
    assert one_line(r.stderr) == ("actionbind collect: error: cannot write out/x.h5 (File too large): no file was "
                                  "written; raise the file-size limit (ulimit -f) and rerun")
    assert leftovers(tmp_path / "out") == []


def test_a_full_disk_in_collect_is_one_line_and_no_partial(tmp_path, monkeypatch, capsys):
    class FullDisk:
        """A file on a disk that fills after 64 KiB."""

        def __init__(self, raw):
            self.raw, self.room = raw, 64 << 10

        def write(self, buf):
            if len(buf) > self.room:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.room -= len(buf)
            return self.raw.write(buf)

        def __getattr__(self, name):
            return getattr(self.raw, name)

    init = hdf5._WriteSink.__init__

    def full_disk_init(self, path):
        init(self, path)
        self._raw = FullDisk(self._raw)

    monkeypatch.setattr(hdf5._WriteSink, "__init__", full_disk_init)
    monkeypatch.chdir(tmp_path)
    assert main(["collect", "shapes-eval", "--episodes", "30", "--out", "out/x.h5"]) == 1
    assert one_line(capsys.readouterr().err) == (
        "actionbind collect: error: cannot write out/x.h5 (No space left on device): no file was written; free "
        "space on its disk and rerun")
    assert leftovers(tmp_path / "out") == []
