"""What made a file: the versions of the libraries that shape data and models, and the source's git revision.

Recorded in every data file (:mod:`actionbind.data.hdf5`, the pick-and-place stores) and in every run's
``metadata.json`` (:func:`actionbind.runs.run_metadata`).
"""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path


def library_versions() -> dict[str, str]:
    """Versions of the libraries that shape the data (recorded in every file and run)."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("numpy", "gymnasium", "matplotlib", "pillow", "h5py", "torch", "ale-py", "pybullet"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def git_revision() -> str:
    """The git commit of the source this package runs from, ``-dirty`` when tracked files differ from it;
    ``unknown`` outside a checkout (an installed wheel) or without git."""
    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
        if rev.returncode != 0:
            return "unknown"
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
