"""Run folders: everything a run needs to be understood, resumed and evaluated later.

::

    runs/<name>/
        config.json          resolved TrainConfig (plus the preset it came from)
        metadata.json        versions, git revision, host, device, precision, CPU features, timings,
                             the training file's content digest (a resume on other data is refused)
        metrics.jsonl        one JSON object per epoch (and the final evaluation)
        tb/                  TensorBoard event files
        model.safetensors    selected weights (lowest training loss so far; final after training)
        last.safetensors     weights at the end of the last finished epoch
        checkpoint/          the last committed epoch, for --resume (:mod:`actionbind.checkpoint`)
        eval.json            results of `actionbind eval` / the end-of-training evaluation
        probe.safetensors    pick and place: the position probe of the last evaluation
        attention-<task>.*   pick and place, soft attention: weights along the demos (npz, json, png)
        .lock                while a process trains or evaluates it (:mod:`actionbind.lock`)

Every file is written to a temporary name and renamed (:mod:`actionbind.atomic`), so a killed run never leaves
a torn file. :mod:`.folder` makes and records a folder, :mod:`.load` reads a run (or a zoo model file) back,
:mod:`.tracking` reports an evaluation to TensorBoard and W&B; their names, and those of the file helpers a run
uses, are all here too.
"""

from actionbind.atomic import append_jsonl, atomic_save_npz, atomic_write, atomic_write_text, read_jsonl
from actionbind.checkpoint import file_sha256
from actionbind.lock import Lock
from actionbind.provenance import git_revision
from actionbind.runs.folder import (check_same_data, cpu_seconds, eval_lock, new_run_dir, run_lock, run_metadata,
                                    save_config, trim_metrics)
from actionbind.runs.load import (ENTRY_FORMAT, ENTRY_FORMAT_VERSION, entry_metadata, is_entry, load_config,
                                  load_model, read_weights, save_weights)
from actionbind.runs.tracking import Tracker, flat_metrics, log_evaluation

__all__ = ["ENTRY_FORMAT", "ENTRY_FORMAT_VERSION", "Lock", "Tracker", "append_jsonl", "atomic_save_npz",
           "atomic_write", "atomic_write_text", "check_same_data", "cpu_seconds", "entry_metadata", "eval_lock",
           "file_sha256", "flat_metrics", "git_revision", "is_entry", "load_config", "load_model", "log_evaluation",
           "new_run_dir", "read_jsonl", "read_weights", "run_lock", "run_metadata", "save_config", "save_weights",
           "trim_metrics"]
