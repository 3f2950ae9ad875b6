"""The ``actionbind`` command: a thin mapping of verbs to library functions.

    actionbind presets                      list the named settings
    actionbind collect PRESET [--field v]   write a dataset (HDF5)
    actionbind train PRESET [--field v]     train a world model into a run folder
    actionbind train --resume RUN           continue an interrupted run
    actionbind eval RUN [--data PATH ...]   Hits@k / MRR at 1, 5, 10 steps and slot correlation; for a
                                            pick-and-place run: position probe, action ranking, attention
    actionbind bench [--field v]            throughput, FLOP/s, speed-ups over the reference paths
    actionbind sweep PRESET... --seeds 0-4  every preset at every seed, resumable (local or Ray), records in
                                            results/
    actionbind report [RESULTS...]          Table 1 (ours beside the paper), Fig. 1 and figures from records
    actionbind demo                         the quick Shapes reproduction (collect, train, eval, table)

Every preset field can be overridden (``actionbind train shapes-hard --help`` lists them).
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

from actionbind.errors import ActionbindError


def _tyro(cls, default, args, prog, description=""):
    import tyro

    return tyro.cli(cls, default=default, args=args, prog=prog, description=description)


def _split_preset(verb: str, args: list[str], table: dict) -> tuple[str, list[str]]:
    if not args or args[0].startswith("-"):
        names = ", ".join(table)
        raise ActionbindError(f"`actionbind {verb}` needs a preset name first; known: {names}")
    return args[0], args[1:]


def cmd_presets(args: list[str]) -> int:
    from actionbind import presets

    for title, table in (("collect", presets.COLLECT), ("train", presets.TRAIN)):
        print(f"{title} presets:")
        for name, (desc, _) in table.items():
            print(f"  {name:24s} {desc}")
    return 0


def cmd_collect(args: list[str]) -> int:
    from actionbind import presets
    from actionbind.data import collect

    name, rest = _split_preset("collect", args, presets.COLLECT)
    default = presets.get(presets.COLLECT, name, "collect")
    cfg = _tyro(type(default), default, rest, f"actionbind collect {name}", presets.COLLECT[name][0])
    print(json.dumps(collect(cfg), indent=2, default=str))
    return 0


def _print_eval(name: str, result: dict, preset: str = "") -> None:
    from actionbind import presets
    from actionbind.evaluate import format_table

    rows = {name: result}
    paper = presets.paper_row(preset) if preset else None
    if paper:
        rows[f"paper: {preset.removesuffix('-quick')}"] = paper
    print(format_table(rows, [int(h) for h in result["horizons"]]))


def cmd_train(args: list[str]) -> int:
    from actionbind import presets
    from actionbind.config import TrainConfig
    from actionbind.train import train

    if args[:1] == ["--resume"]:
        if len(args) != 2:
            raise ActionbindError("usage: actionbind train --resume RUN_DIR")
        run_dir = train(None, resume=args[1])  # type: ignore[arg-type]
    else:
        name, rest = _split_preset("train", args, presets.TRAIN)
        default = presets.get(presets.TRAIN, name, "train")
        cfg = _tyro(TrainConfig, default, rest, f"actionbind train {name}", presets.TRAIN[name][0])
        if not Path(cfg.train_data).exists():
            raise ActionbindError(f"dataset not found: {cfg.train_data}")
        if cfg.eval_data and not Path(cfg.eval_data).exists():
            raise ActionbindError(f"eval dataset not found: {cfg.eval_data} (collect it, or pass --eval-data \"\" "
                                  "to train without the end-of-training evaluation)")
        run_dir = train(cfg, preset=name)
    print(f"run folder: {run_dir}")
    from actionbind.evaluate import evaluate_run
    from actionbind.runs import load_config

    cfg, preset = load_config(run_dir)
    result = evaluate_run(run_dir)
    if result is not None and cfg.model_kind == "fwm":
        print(format_fwm(Path(run_dir).name, result, preset))
    elif result is not None:
        _print_eval(Path(run_dir).name, result, preset)
    return 0


def cmd_eval(args: list[str]) -> int:
    from actionbind.config import EvalConfig
    from actionbind.evaluate import evaluate
    from actionbind.runs import load_config

    run = ""
    if args and not args[0].startswith("-"):
        run, args = args[0], args[1:]
        if load_config(run)[0].model_kind == "fwm":
            return cmd_eval_fwm(run, args)
    cfg = _tyro(EvalConfig, EvalConfig(run=run), args, "actionbind eval")
    if not cfg.run:
        raise ActionbindError("usage: actionbind eval RUN_DIR [--data EVAL.h5]")
    train_cfg, preset = load_config(cfg.run)
    data = cfg.data or train_cfg.eval_data
    if not data:
        raise ActionbindError(f"no eval dataset: pass --data (the run {cfg.run} names none)")
    result = evaluate(cfg.run, data, horizons=cfg.horizons, ks=cfg.ks, dedup=cfg.dedup, ties=cfg.ties,
                      negatives=cfg.negatives, correlation=cfg.correlation, batch=cfg.batch, device=cfg.device,
                      precision=cfg.precision, embeddings=cfg.embeddings or None, weights=cfg.weights)
    print(json.dumps(result, indent=2))
    _print_eval(Path(cfg.run).name, result, preset)
    return 0


def format_fwm(name: str, result: dict, preset: str = "") -> str:
    """Per task: position RMSE (cm; headline, encoded states) and Hits@1 / MRR (%) per eps; the paper's Fig. 1."""
    from actionbind.presets import PAPER_FIG1

    lines = [f"{name}  (RMSE cm: rollout t = 0..T / encoded states; ranking: Hits@1, MRR in %)",
             f"  {'task':26s} {'RMSE':>8s} {'encoded':>8s}  ranking"]
    rows = dict(result["tasks"])
    if "zero_shot" in result:
        rows["zero-shot (pooled)"] = result["zero_shot"]
    for task, r in rows.items():
        p = r["position"]
        rk = "  ".join(f"{k}: H@1 {100 * v['hits@1']:.1f} MRR {100 * v['mrr']:.1f}"
                       for k, v in r.get("ranking", {}).items() if "hits@1" in v)
        lines.append(f"  {task:26s} {p['rmse']:8.2f} {p['rmse_encoded']:8.2f}  {rk}")
    chk = result.get("one_step_train") or {}
    if chk:
        lines.append(f"  one-step fit on {chk['transitions']} training transitions (eval mode): squared latent error "
                     f"{chk['model_sq_error']:.4f} vs {chk['no_change_sq_error']:.4f} for no change")
    if preset in PAPER_FIG1:
        rmse, hits = PAPER_FIG1[preset]
        lines.append(f"  {'paper (Fig. 1, zero-shot)':26s} {rmse:8.2f} {'-':>8s}  H@1 {hits:.1f}")
    return "\n".join(lines)


def cmd_eval_fwm(run: str, args: list[str]) -> int:
    from actionbind.config import FWMEvalConfig
    from actionbind.evaluate_fwm import evaluate_fwm
    from actionbind.runs import load_config

    cfg = _tyro(FWMEvalConfig, FWMEvalConfig(run=run), args, "actionbind eval (factored run)")
    train_cfg, preset = load_config(cfg.run)
    data = cfg.data or ((train_cfg.eval_data,) if train_cfg.eval_data else ())
    if not data:
        raise ActionbindError(f"no demo files: pass --data DEMOS.h5 [...] (the run {cfg.run} names none)")
    result = evaluate_fwm(cfg.run, data, probe_data=cfg.probe_data, probe_states=cfg.probe_states,
                          probe_epochs=cfg.probe_epochs, probe_lr=cfg.probe_lr, probe_batch=cfg.probe_batch,
                          probe_hidden=cfg.probe_hidden, ranking=cfg.ranking, eps_cm=cfg.eps_cm, copies=cfg.copies,
                          max_tries=cfg.max_tries, simulate=cfg.simulate, attention_demos=cfg.attention_demos,
                          seed=cfg.seed, weights=cfg.weights, batch=cfg.batch, device=cfg.device,
                          negatives_cache=cfg.negatives_cache, workers=cfg.workers)
    print(json.dumps(result, indent=2))
    print(format_fwm(Path(cfg.run).name, result, preset))
    return 0


def cmd_bench(args: list[str]) -> int:
    from actionbind.bench import BenchConfig, run_bench

    cfg = _tyro(BenchConfig, BenchConfig(), args, "actionbind bench")
    run_bench(cfg)
    return 0


def cmd_sweep(args: list[str]) -> int:
    import tyro

    from actionbind.sweep import SweepConfig, run_sweep

    names = []
    while args and not args[0].startswith("-"):
        names.append(args.pop(0))
    cfg, overrides = tyro.cli(SweepConfig, args=args, return_unknown_args=True, prog="actionbind sweep PRESET...",
                              description="Train every PRESET at every seed (other flags: `train` overrides "
                                          "applied to every job).")
    states = run_sweep(names, cfg, overrides)
    return 1 if "failed" in states.values() else 0


def cmd_report(args: list[str]) -> int:
    from dataclasses import dataclass

    from actionbind.report import write_report

    @dataclass(frozen=True)
    class ReportConfig:
        out: str = "docs/results.md"
        """Markdown report to write; its figures go to the folder of the same stem (docs/results/)."""
        readme: str = ""
        """Also fill this README's results section (between its results markers)."""

    sources = []
    while args and not args[0].startswith("-"):
        sources.append(args.pop(0))
    cfg = _tyro(ReportConfig, ReportConfig(), args, "actionbind report [RESULTS...]",
                "Table 1, Fig. 1 and figures from result records (default source: results/).")
    print(f"report: {write_report(sources or ['results'], cfg.out, cfg.readme)}")
    return 0


def cmd_demo(args: list[str]) -> int:
    from actionbind.demo import DemoConfig, run_demo

    cfg = _tyro(DemoConfig, DemoConfig(), args, "actionbind demo")
    run_demo(cfg)
    return 0


def _terminate(signum, frame):
    raise KeyboardInterrupt


VERBS = {"presets": cmd_presets, "collect": cmd_collect, "train": cmd_train, "eval": cmd_eval,
         "bench": cmd_bench, "sweep": cmd_sweep, "report": cmd_report,
         "demo": cmd_demo}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    verb, rest = argv[0], argv[1:]
    signal.signal(signal.SIGTERM, _terminate)  # `kill` cleans up like Ctrl-C: no half-written files
    if verb not in VERBS:
        print(f"actionbind: error: unknown command {verb!r}; expected one of {', '.join(VERBS)}", file=sys.stderr)
        return 2
    try:
        return VERBS[verb](rest)
    except ActionbindError as e:
        print(f"actionbind {verb}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"actionbind {verb}: interrupted (finished files are intact; `train --resume` continues a run)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
