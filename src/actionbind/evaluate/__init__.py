"""Evaluation of trained runs: :mod:`.gridworld` (grid worlds and Atari: ranking, slot correlation, slot fit,
binding accuracy) and :mod:`.pickplace` (the factored model: position probe, action ranking, attention).

:data:`EVALUATORS` maps a run's model kind to its evaluation; :func:`evaluate_run` is the end-of-training
evaluation that ``train`` and ``sweep`` run.
"""

from __future__ import annotations

from pathlib import Path

from actionbind.config import EvalConfig, FWMEvalConfig
from actionbind.errors import ActionbindError
from actionbind import runs


def _gridworld(run_dir, cfg, save=True):
    from actionbind.evaluate.gridworld import evaluate

    if len(cfg.eval_data) != 1:
        raise ActionbindError(f"run {run_dir}: a {cfg.env or 'grid-world'} evaluation takes one eval dataset, "
                              f"the config names {len(cfg.eval_data)}")
    return evaluate(run_dir, cfg.eval_data[0], dedup=cfg.eval_dedup, device=cfg.device,
                    unseen_in=cfg.train_data if cfg.eval_unseen else None, save=save, progress=save)


def _pickplace(run_dir, cfg, save=True):
    import torch

    from actionbind.evaluate.pickplace import evaluate_fwm

    # the simulator replays of the ranking's negatives run in one process per core this job was given
    return evaluate_fwm(run_dir, cfg.eval_data, device=cfg.device, workers=max(1, torch.get_num_threads()),
                        save=save, progress=save)


EVALUATORS = {"cswm": _gridworld, "fwm": _pickplace}
"""Model kind -> the evaluation of a run folder (or a self-contained weights file, with ``save=False``) on its
config's eval data, with the defaults of the paper."""


def evaluate_run(run_dir: str | Path, save: bool = True) -> dict | None:
    """The end-of-training evaluation of a run folder on its config's ``eval_data`` (None when the config
    names none). ``save=False`` leaves the folder as it is (and evaluates a self-contained weights file)."""
    cfg, _ = runs.load_config(run_dir)
    if not cfg.eval_data:
        return None
    for path in cfg.eval_data:
        if not Path(path).exists():
            raise ActionbindError(f"eval data {path} of run {run_dir} not found")
    result = EVALUATORS[cfg.model.kind](run_dir, cfg, save=save)
    if save:
        runs.log_evaluation(run_dir, result)
    return result


EVAL_CONFIGS = {"cswm": EvalConfig, "fwm": FWMEvalConfig}
"""Model kind -> the options of ``actionbind eval`` for such a run."""


def evaluate_config(cfg: EvalConfig | FWMEvalConfig) -> dict:
    """``actionbind eval``: evaluate ``cfg.run`` with the given options (the data default to the run's
    ``eval_data``); returns the results, also saved in the run folder unless ``cfg.save`` is off."""
    train_cfg, _ = runs.load_config(cfg.run)
    if isinstance(cfg, FWMEvalConfig):
        from actionbind.evaluate.pickplace import evaluate_fwm

        data = cfg.data or train_cfg.eval_data
        if not data:
            raise ActionbindError(f"no demo files: pass --data DEMOS.h5 [...] (the run {cfg.run} names none)")
        return evaluate_fwm(cfg.run, data, probe_data=cfg.probe_data, probe_states=cfg.probe_states,
                            probe_epochs=cfg.probe_epochs, probe_lr=cfg.probe_lr, probe_batch=cfg.probe_batch,
                            probe_hidden=cfg.probe_hidden, ranking=cfg.ranking, eps_cm=cfg.eps_cm, copies=cfg.copies,
                            max_tries=cfg.max_tries, simulate=cfg.simulate, attention_demos=cfg.attention_demos,
                            seed=cfg.seed, weights=cfg.weights, batch=cfg.batch, device=cfg.device,
                            negatives_cache=cfg.negatives_cache, workers=cfg.workers, save=cfg.save)
    from actionbind.evaluate.gridworld import evaluate

    if not cfg.data and len(train_cfg.eval_data) > 1:
        raise ActionbindError(f"the run {cfg.run} names {len(train_cfg.eval_data)} eval datasets: pass one with --data")
    data = cfg.data or (train_cfg.eval_data[0] if train_cfg.eval_data else "")
    if not data:
        raise ActionbindError(f"no eval dataset: pass --data (the run {cfg.run} names none)")
    dedup = train_cfg.eval_dedup if cfg.dedup == "run" else cfg.dedup
    return evaluate(cfg.run, data, horizons=cfg.horizons, ks=cfg.ks, dedup=dedup, ties=cfg.ties,
                    negatives=cfg.negatives, correlation=cfg.correlation, batch=cfg.batch, device=cfg.device,
                    precision=cfg.precision, embeddings=cfg.embeddings or None, unseen_in=cfg.unseen_in or None,
                    weights=cfg.weights, save=cfg.save)
