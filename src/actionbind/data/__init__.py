"""Datasets: collection loops, the HDF5 format, in-memory transitions and evaluation paths.

:func:`collect_dataset` runs the collection a collect config describes (grid worlds, Atari, pick and place), and
:func:`outputs` names the files it writes; the heavy simulators are imported only when used.
:func:`training_set` loads the training transitions a training config names, for its model kind.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from actionbind.presets import outputs  # what a collect config writes is configuration knowledge


def check_output(path: str | Path) -> Path:
    """A file about to be written: not a folder, its folder creatable and writable; raises a one-line error
    otherwise."""
    from actionbind.errors import ActionbindError

    path = Path(path)
    if path.is_dir():
        raise ActionbindError(f"output {path} is a folder; name a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ActionbindError(f"cannot create the folder of output {path} ({e.strerror})") from None
    if not os.access(path.parent, os.W_OK):   # refused before the work, not when its result is written
        readonly = hasattr(os, "statvfs") and bool(os.statvfs(path.parent).f_flag & os.ST_RDONLY)
        raise ActionbindError(f"cannot write output {path}: its folder {path.parent} is "
                              f"{'on a read-only file system' if readonly else 'not writable (permission denied)'}")
    if path.exists():
        import warnings

        from actionbind.errors import ActionbindWarning

        warnings.warn(ActionbindWarning(f"{path} exists; it is replaced when this collection finishes (stop it "
                                        "before then to keep the old file)"), stacklevel=2)
    return path


def collect_dataset(cfg: Any) -> dict:
    """Run the collection ``cfg`` describes, one process per output at a time; returns its statistics."""
    from contextlib import ExitStack

    from actionbind.lock import Lock

    with ExitStack() as locks:
        for out in outputs(cfg):
            check_output(out)
            locks.enter_context(Lock(out.with_name(out.name + ".lock"), f"output {out}"))
        return _collect(cfg)


def _collect(cfg: Any) -> dict:
    from actionbind.config import AtariCollectConfig, PickPlaceCollectConfig

    if isinstance(cfg, AtariCollectConfig):
        from actionbind.data.atari import collect_atari
        from actionbind.envs.atari import warmstart_policy

        return collect_atari(cfg.game, cfg.out_dir, train=cfg.train, valid=cfg.valid, test=cfg.test,
                             seeds=tuple(cfg.seeds), eps=cfg.eps, policy=warmstart_policy(cfg.game, cfg.policy),
                             workers=cfg.workers)
    if isinstance(cfg, PickPlaceCollectConfig):
        from actionbind.data.pickplace.collect import collect_pickplace_demos, collect_pickplace_train

        states = {"states": cfg.states or None, "from_states": cfg.from_states}
        if cfg.kind == "train":
            return collect_pickplace_train(cfg.out, cfg.transitions, cfg.seed, workers=cfg.workers, **states)
        return collect_pickplace_demos(cfg.task, cfg.out, cfg.episodes, cfg.seed, workers=cfg.workers, **states)
    from actionbind.data.collect import collect_gridworld

    return collect_gridworld(cfg.env_id, cfg.out, cfg.episodes, cfg.seed, legacy=cfg.legacy,
                             renderer=cfg.renderer, workers=cfg.workers)


def training_set(cfg: Any, device: Any = "cpu"):
    """The training transitions of a TrainConfig for its model kind (the spec's ``training_set``, imported when
    used: pick and place needs its extra), checked against the model config: ``len(data)`` samples and
    ``data.batch(idx) -> (obs, action, next_obs)``."""
    from actionbind.kinds import spec_for

    return spec_for(cfg.model.kind).load("training_set").for_training(cfg, device)
