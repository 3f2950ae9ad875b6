"""The ``actionbind`` command: a thin mapping of verbs to library functions.

    actionbind --version                    the version
    actionbind --debug VERB ...             show Python tracebacks for errors (also ACTIONBIND_DEBUG=1)
    actionbind presets                      list the named settings
    actionbind collect PRESET [--field v]   write a dataset (HDF5)
    actionbind train PRESET [--field v]     train a world model into a run folder
    actionbind train --resume RUN           continue an interrupted run
    actionbind eval RUN [--data PATH ...]   Hits@k / MRR at 1, 5, 10 steps and slot correlation; for a
                                            pick-and-place run: position probe, action ranking, attention
    actionbind eval --pretrained ROW        the same for a trained model of the zoo (RUN may also be a
                                            model file, zoo/<row>/seed<k>.safetensors)
    actionbind bench [--field v]            throughput, FLOP/s, speed-ups over the reference paths
    actionbind sweep PRESET... --seeds 0-4  every preset at every seed, resumable (local or Ray), records in
                                            results/
    actionbind overlap TRAIN DATA...        how much of each eval split its train split holds verbatim
    actionbind ceiling DATA... --keep I...  Hits@k / MRR of an embedding that resolves only part of the state
    actionbind report [RESULTS...]          Table 1 (ours beside the paper), Fig. 1 and figures from records
    actionbind demo                         the quick Shapes reproduction (collect, train, eval, table)

Every preset field can be overridden (``actionbind train shapes-hard --help`` lists them).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import warnings
from pathlib import Path
from typing import Literal

from actionbind.errors import (ActionbindError, ActionbindWarning, UsageError, flags_or_usage_error, parse_flags,
                               suggest)


def preset_lines(table: dict) -> str:
    """One line per preset: its name and what it reproduces, the descriptions in one column."""
    width = max(map(len, table), default=0)
    return "\n".join(f"  {name:{width}s}  {desc}" for name, (desc, _) in table.items())


class ShownHelp(Exception):
    """Help was asked for and printed: exit 0."""


def _split_preset(verb: str, args: list[str], table: dict) -> tuple[str, list[str]]:
    if args[:1] in (["-h"], ["--help"]):
        print(f"usage: actionbind {verb} PRESET [--field value ...]   (`actionbind {verb} PRESET --help` lists "
              f"the fields)\n\n{verb} presets:\n{preset_lines(table)}")
        raise ShownHelp
    if not args or args[0].startswith("-"):
        raise UsageError(f"`actionbind {verb}` needs a preset name first (`actionbind {verb} --help` lists "
                              f"them): {', '.join(table)}")
    return args[0], args[1:]


def cmd_presets(args: list[str]) -> int:
    from actionbind import presets

    for title, table in (("collect", presets.COLLECT), ("train", presets.TRAIN)):
        print(f"{title} presets:\n{preset_lines(table)}")
    return 0


def cmd_collect(args: list[str]) -> int:
    from actionbind import presets
    from actionbind.data import collect_dataset

    name, rest = _split_preset("collect", args, presets.COLLECT)
    default = presets.get(presets.COLLECT, name, "collect")
    cfg = parse_flags(type(default), default, rest, f"actionbind collect {name}", presets.COLLECT[name][0])
    print(json.dumps(collect_dataset(cfg), indent=2, default=str))
    return 0


def cmd_train(args: list[str]) -> int:
    from actionbind import presets
    from actionbind.config import TrainConfig
    from actionbind.precision import tune_cpu_allocator_for
    from actionbind.runs.load import load_config
    from actionbind.train import train

    if args[:1] == ["--resume"]:
        if len(args) < 2 or args[1].startswith("-"):
            raise UsageError("usage: actionbind train --resume RUN_DIR")
        if len(args) > 2:
            raise UsageError(f"usage: actionbind train --resume RUN_DIR (a resumed run keeps its config.json; "
                             f"{' '.join(args[2:])!r} cannot change it)")
        tune_cpu_allocator_for(load_config(args[1])[0].device)  # what train() reads first: the same errors
        run_dir = train(None, resume=args[1])  # type: ignore[arg-type]
    else:
        name, rest = _split_preset("train", args, presets.TRAIN)
        default = presets.get(presets.TRAIN, name, "train")
        cfg = parse_flags(TrainConfig, default, rest, f"actionbind train {name}", presets.TRAIN[name][0])
        tune_cpu_allocator_for(cfg.device)
        run_dir = train(cfg, preset=name)
    print(f"run folder: {run_dir}")
    from actionbind.evaluate import evaluate_run
    from actionbind.report.tables import format_result

    cfg, preset = load_config(run_dir)
    result = evaluate_run(run_dir)
    if result is not None:
        print(format_result(Path(run_dir).name, result, preset, cfg.model.kind))
    return 0


def cmd_eval(args: list[str]) -> int:
    from actionbind.evaluate import eval_config_class, evaluate_config
    from actionbind.kinds import DEFAULT_KIND
    from actionbind.precision import tune_cpu_allocator_for
    from actionbind.report.tables import format_result
    from actionbind.runs.load import load_config

    if args[:1] == ["--pretrained"]:                   # a model of the zoo by its row name
        from actionbind import zoo

        if len(args) < 2 or args[1].startswith("-"):
            raise UsageError("--pretrained needs a row name, e.g. actionbind eval --pretrained shapes-hard")
        args = [str(zoo.find(args[1])), *args[2:]]
    if not args or args[0].startswith("-"):
        if any(a in ("-h", "--help") for a in args):
            cls = eval_config_class(DEFAULT_KIND)
            parse_flags(cls, cls(), args, "actionbind eval RUN")
        raise UsageError("usage: actionbind eval RUN_DIR | MODEL.safetensors | --pretrained ROW [--data EVAL.h5 ...] "
                         "(--help after the run lists the options of its kind of run)")
    run, args = args[0], args[1:]
    train_cfg, preset = load_config(run)
    kind = train_cfg.model.kind
    cls = eval_config_class(kind)
    from actionbind.runs.load import is_entry

    cfg = parse_flags(cls, cls(run=run, save=not is_entry(run)), args, f"actionbind eval RUN ({kind} run)")
    if cfg.save and is_entry(run):
        raise UsageError(f"{run} is a model file, not a run folder: evaluate it with --no-save (and --json FILE)")
    tune_cpu_allocator_for(cfg.device)
    result = evaluate_config(cfg)
    if cfg.json:
        from actionbind.atomic import atomic_write_text

        atomic_write_text(cfg.json, json.dumps(result, indent=2))
    print(format_result(Path(run).name, result, preset, kind))
    if cfg.save:
        print(f"results: {Path(run) / 'eval.json'}" + (f" and {cfg.json}" if cfg.json else ""))
    elif cfg.json:
        print(f"results: {cfg.json}")
    return 0


def cmd_bench(args: list[str]) -> int:
    from actionbind.bench import BenchConfig, run_bench
    from actionbind.precision import tune_cpu_allocator_for

    cfg = parse_flags(BenchConfig, BenchConfig(), args, "actionbind bench")
    tune_cpu_allocator_for(None)  # the benchmark records the allocator beside its timings, on any device
    run_bench(cfg)
    return 0


def cmd_sweep(args: list[str]) -> int:
    import tyro

    from actionbind import presets
    from actionbind.sweep import SweepConfig, run_sweep

    names = []
    while args and not args[0].startswith("-"):
        names.append(args.pop(0))
    prog = "actionbind sweep PRESET..."
    cfg, overrides = flags_or_usage_error(
        lambda: tyro.cli(SweepConfig, args=args, return_unknown_args=True, prog=prog,
                         description="Train every PRESET at every seed (other flags: `train` overrides applied to "
                                     "every job). Training presets:\n" + preset_lines(presets.TRAIN)), prog)
    states = run_sweep(names, cfg, overrides)
    return 1 if "failed" in states.values() else 0


def cmd_overlap(args: list[str]) -> int:
    from dataclasses import dataclass

    from actionbind.data.overlap import format_overlap, split_overlap

    @dataclass(frozen=True)
    class OverlapConfig:
        horizons: tuple[int, ...] = (1, 5, 10)
        """Ranking horizons whose queries (obs_0, a_0..a_{h-1}, obs_h) are looked up in the train split."""
        json: bool = False
        """Print each result as JSON too."""

    paths = []
    while args and not args[0].startswith("-"):
        paths.append(args.pop(0))
    cfg = parse_flags(OverlapConfig, OverlapConfig(), args, "actionbind overlap TRAIN DATA...",
                      "Fractions of each DATA split's observations, state ids and ranking queries found in TRAIN.")
    if len(paths) < 2:
        raise UsageError("usage: actionbind overlap TRAIN.h5 DATA.h5 [DATA.h5 ...]")
    for data in paths[1:]:
        result = split_overlap(paths[0], data, cfg.horizons)
        if cfg.json:
            print(json.dumps(result))
        print(format_overlap(result))
    return 0


def cmd_ceiling(args: list[str]) -> int:
    from dataclasses import dataclass

    import numpy as np

    from actionbind.data.hdf5 import check_state_ids, decode_attr, open_dataset
    from actionbind.metrics.ceiling import partial_state_ceiling

    @dataclass(frozen=True)
    class CeilingConfig:
        keep: tuple[int, ...] = ()
        """Indices into each flattened state id that the embedding resolves (Pong RAM: 49 ball x, 54 ball y,
        50 computer paddle, 51 agent paddle)."""
        horizons: tuple[int, ...] = (1, 5, 10)
        """Ranking horizons: the targets are the states at these steps."""
        dedup: Literal["mask", "none"] = "mask"
        """The evaluation's dedup rule (mask: the Atari default; none: the grid worlds')."""
        json: bool = False
        """Print each result as JSON too."""

    paths = []
    while args and not args[0].startswith("-"):
        paths.append(args.pop(0))
    cfg = parse_flags(CeilingConfig, CeilingConfig(), args, "actionbind ceiling DATA... --keep I...",
                      "Expected Hits@k and MRR, at each horizon, of an embedding that resolves only the state-id "
                      "entries --keep (ties broken at random), from the state ids of DATA alone.")
    if not paths or not cfg.keep:
        raise UsageError("usage: actionbind ceiling DATA.h5 [DATA.h5 ...] --keep I [I ...]")
    for path in paths:
        with open_dataset(path) as f:
            key = decode_attr(f.attrs.get("state_id", ""))
            if not key or key not in f:
                raise ActionbindError(f"{path} stores no state ids (attribute state_id names none)")
            ids = f[key][:]                                                        # [E, T+1, ...]
        check_state_ids(path, key, ids)
        width = int(np.prod(ids.shape[2:], dtype=np.int64))
        if max(cfg.keep) >= width or min(cfg.keep) < 0:
            raise ActionbindError(f"--keep {list(cfg.keep)}: {path} holds {width} state-id entries per step "
                                  f"({key} {tuple(ids.shape[2:])}), so indices must lie in [0, {width})")
        if max(cfg.horizons) >= ids.shape[1] or min(cfg.horizons) < 0:
            raise ActionbindError(f"--horizons {list(cfg.horizons)}: {path} holds steps 0..{ids.shape[1] - 1}")
        result = {"data": path, "state_id": key, "keep": list(cfg.keep), "dedup": cfg.dedup,
                  "horizons": {str(h): partial_state_ceiling(ids[:, h], cfg.keep, dedup=cfg.dedup)
                               for h in cfg.horizons}}
        if cfg.json:
            print(json.dumps(result))
        cells = [f"{h} step{'s' * (h != '1')} H@1 {100 * r['hits@1']:.1f}% MRR {100 * r['mrr']:.1f}% "
                 f"({100 * r['ambiguous']:.1f}% tied)" for h, r in result["horizons"].items()]
        print(f"{Path(path).name}, {key} entries {list(cfg.keep)}, dedup {cfg.dedup}: " + "; ".join(cells))
    return 0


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
    cfg = parse_flags(ReportConfig, ReportConfig(), args, "actionbind report [RESULTS...]",
                      "Table 1, Fig. 1 and figures from result records (default source: results/).")
    print(f"report: {write_report(sources or ['results'], cfg.out, cfg.readme)}")
    return 0


def cmd_demo(args: list[str]) -> int:
    from actionbind.demo import DemoConfig, run_demo
    from actionbind.precision import tune_cpu_allocator_for

    cfg = parse_flags(DemoConfig, DemoConfig(), args, "actionbind demo")
    tune_cpu_allocator_for("auto")  # the device of the demo's presets and evaluations
    run_demo(cfg)
    return 0


RESUME = {"collect": "no final file was written; rerun the same command (a pick-and-place collection resumes "
                     "from its finished chunks)",
          "train": "continue with `actionbind train --resume RUN_DIR`",
          "sweep": "rerun the same command to continue the sweep",
          "eval": "rerun the evaluation", "overlap": "rerun it", "ceiling": "rerun it", "bench": "rerun the benchmark",
          "demo": "rerun the demo (it resumes)"}

USER_ERRORS = (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)
"""OS errors that name a path the user gave: reported in one line like an ActionbindError."""


VERBS = {"presets": cmd_presets, "collect": cmd_collect, "train": cmd_train, "eval": cmd_eval,
         "bench": cmd_bench, "sweep": cmd_sweep, "overlap": cmd_overlap, "ceiling": cmd_ceiling, "report": cmd_report,
         "demo": cmd_demo}


def main(argv: list[str] | None = None) -> int:
    try:
        code = _main(argv)
        sys.stdout.flush()               # a closed pipe shows here, not in the interpreter's flush at exit
        return code
    except BrokenPipeError:
        # the reader of our output left (`actionbind --help | head -1`): as Python's docs advise ("Note on
        # SIGPIPE"), point stdout at devnull so that the flush at exit does not fail a second time, and exit 1
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):   # stdout replaced by an object without a descriptor
            pass
        return 1


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        cmd_presets([])
        return 0
    if argv[0] in ("-V", "--version"):
        from actionbind import __version__

        print(f"actionbind {__version__}")
        return 0
    debug = os.environ.get("ACTIONBIND_DEBUG", "") not in ("", "0")
    if argv[0] == "--debug":
        debug, argv = True, argv[1:]
        if not argv:
            print("actionbind: error: --debug needs a command after it (actionbind --debug VERB ...)",
                  file=sys.stderr)
            return 2
    verb, rest = argv[0], argv[1:]
    from actionbind import interrupt

    restore = interrupt.install()        # Ctrl-C and `kill` stop the work at its next check point
    try:
        with warnings.catch_warnings():  # restores the caller's warning display (main() may run inside tests)
            warnings.showwarning = _one_line_warnings(verb, warnings.showwarning)
            return _run(verb, rest, debug)
    finally:                             # main() may run inside another program (tests)
        restore()


def _one_line_warnings(verb: str, show):
    """A ``warnings.showwarning`` that prints an :class:`ActionbindWarning` as one ``actionbind VERB: warning:``
    line (the input's problem, not a place in our code) and leaves other warnings to ``show``."""
    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, ActionbindWarning):
            print(f"actionbind {verb}: warning: {message}", file=file or sys.stderr)
        else:
            show(message, category, filename, lineno, file, line)
    return showwarning


def _run(verb: str, rest: list[str], debug: bool) -> int:
    if verb not in VERBS:
        hint = suggest(verb, VERBS) or f"; expected one of {', '.join(VERBS)}"
        print(f"actionbind: error: unknown command {verb!r}{hint}", file=sys.stderr)
        return 2
    try:
        return VERBS[verb](rest)
    except ShownHelp:
        return 0
    except (ActionbindError, *USER_ERRORS) as e:
        if debug:
            raise
        # an OSError raised with a message only (safetensors' FileNotFoundError) has neither strerror nor filename
        msg = str(e) if isinstance(e, ActionbindError) or e.strerror is None else f"{e.strerror}: {e.filename}"
        print(f"actionbind {verb}: error: {msg}", file=sys.stderr)
        return 2 if isinstance(e, UsageError) else 1
    except KeyboardInterrupt as e:
        signum = getattr(e, "signum", signal.SIGINT)
        where = getattr(e, "resume_hint", "") or RESUME.get(verb, "rerun the command")
        print(f"actionbind {verb}: interrupted by {signal.Signals(signum).name}; {where}", file=sys.stderr)
        return 128 + signum


if __name__ == "__main__":
    sys.exit(main())
