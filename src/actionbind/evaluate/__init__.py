"""Evaluation of trained runs: :mod:`.gridworld` (grid worlds and Atari: ranking, slot correlation, slot fit,
binding accuracy) and :mod:`.pickplace` (the factored model: position probe, action ranking, attention).

A run's model kind picks its evaluation through its spec (:func:`actionbind.kinds.spec_for`: ``evaluate_run``,
``eval_config``, ``evaluate``); :func:`evaluate_run` is the end-of-training evaluation that ``train`` and ``sweep``
run, :func:`evaluate_config` the evaluation of ``actionbind eval``.
"""

from __future__ import annotations

from pathlib import Path

from actionbind.errors import ActionbindError
from actionbind.kinds import spec_for
from actionbind.runs.load import load_config
from actionbind.runs.tracking import log_evaluation


def evaluate_run(run_dir: str | Path, save: bool = True) -> dict | None:
    """The end-of-training evaluation of a run folder on its config's ``eval_data`` with the defaults of the
    paper (None when the config names none). ``save=False`` leaves the folder as it is (and evaluates a
    self-contained weights file)."""
    cfg, _ = load_config(run_dir)
    if not cfg.eval_data:
        return None
    for path in cfg.eval_data:
        if not Path(path).exists():
            raise ActionbindError(f"eval data {path} of run {run_dir} not found")
    result = spec_for(cfg.model.kind).load("evaluate_run")(run_dir, cfg, save=save)
    if save:
        log_evaluation(run_dir, result)
    return result


def eval_config_class(kind: str) -> type:
    """The options class of ``actionbind eval`` for a run of model ``kind`` (``EvalConfig``, ``FWMEvalConfig``)."""
    return spec_for(kind).load("eval_config")


def evaluate_config(cfg) -> dict:
    """``actionbind eval``: evaluate ``cfg.run`` with the given options (the data default to the run's
    ``eval_data``); returns the results, also saved in the run folder unless ``cfg.save`` is off. ``cfg`` is
    the options class of the run's model kind (:func:`eval_config_class`)."""
    train_cfg, _ = load_config(cfg.run)
    spec = spec_for(train_cfg.model.kind)
    cls = spec.load("eval_config")
    if not isinstance(cfg, cls):
        raise ActionbindError(f"{cfg.run} is a {spec.name} run: its evaluation options are a {cls.__name__}, "
                              f"got a {type(cfg).__name__}")
    return spec.load("evaluate")(cfg, train_cfg)
