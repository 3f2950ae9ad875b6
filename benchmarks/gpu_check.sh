#!/usr/bin/env bash
# The short GPU check of the speed work (issue 3): training steps on CUDA with AMP against fp32 and the K-pass
# reference (`actionbind bench --device cuda`), evaluation of 10000 episodes, and a 3-epoch Shapes hard-attention
# run on the full 100k-transition data set, on a machine whose Python already holds a CUDA build of PyTorch
# but which cannot reach a package index.
#
#   benchmarks/gpu_check.sh fetch            # here, where pip works: the wheels such a machine lacks (tyro,
#                                            # gymnasium and their needs; ale-py and matplotlib 3.8 built for
#                                            # its CPython 3.12) into .whl/ (git-ignored)
#   benchmarks/gpu_check.sh run OUT [DEVICE] # there, from the repository root: install .whl/ into /tmp/site,
#                                            # run the check; results in OUT: log, bench-DEVICE.json, train-*.json(l)
#   benchmarks/gpu_check.sh rows OUT MINUTES SWEEP_DIR PRESET...
#                                            # there: Table 1 rows at seed 0 through `actionbind sweep --collect
#                                            # --out SWEEP_DIR --results results` (SWEEP_DIR as in docs/guide.md's
#                                            # command for the row), time-boxed to MINUTES; OUT gets log, rows.tgz
#                                            # (new records, the runs' small files) and, for runs left
#                                            # unfinished, state.tgz.part-NN (under 16 MiB each): copy those into
#                                            # .gpu-state/ here and carry it in the next call, which resumes them
#
# DEVICE defaults to cuda; `run OUT cpu` with QUICK=1 is a dry run of the same commands on tiny sizes.
set -euo pipefail
cd "$(dirname "$0")/.."

WHEELS="tyro==1.0.17 docstring-parser==0.18.0 typeguard==4.7.0 typing-extensions==4.15.0 gymnasium==1.4.0
farama-notifications==0.0.6"
# Compiled wheels for the GPU machine's interpreter: the Atari emulator (the collection's bytes depend on its
# version) and the matplotlib whose drawing the Cubes renderers replay bit for bit (3.7-3.8).
BINARY_WHEELS="ale-py==0.12.1 matplotlib==3.8.4"
PY_TAG=3.12

setup_env() {   # the carried wheels into /tmp/site, the package from src/, unbuffered output
    if [ -d .whl ]; then
        local wheels=(.whl/*-none-any.whl)   # the compiled ones only where the interpreter is theirs
        [ "$(python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')" = "$PY_TAG" ] \
            && wheels+=(.whl/*-cp"${PY_TAG/./}"-*.whl)
        python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
            "${wheels[@]}"
        export PYTHONPATH="$PWD/src:/tmp/site${PYTHONPATH:+:$PYTHONPATH}"
    else
        export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
    fi
    export PYTHONUNBUFFERED=1
}
ab() { python3 -m actionbind.cli "$@"; }
show_torch() {
    python3 -c "import torch; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(),
          torch.cuda.get_device_name(0) if torch.cuda.is_available() else '')"
}

case "${1:-}" in
fetch)
    grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
    # shellcheck disable=SC2086
    python3 -m pip download --no-deps --only-binary=:all: -d .whl $WHEELS
    # shellcheck disable=SC2086
    python3 -m pip download --no-deps --only-binary=:all: --python-version "$PY_TAG" --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
        -d .whl $BINARY_WHEELS
    grep -qx '/.gpu-state/' .git/info/exclude || echo '/.gpu-state/' >> .git/info/exclude
    ls -l .whl
    ;;
run)
    out=${2:?usage: gpu_check.sh run OUT [DEVICE]}
    device=${3:-cuda}
    mkdir -p "$out"
    setup_env
    if [ "${QUICK:-0}" = 1 ]; then
        sizes=(--batch 256 --large-batch 8 --steps 2 --reference-steps 1 --eval-episodes 50)
        episodes=20; eval_episodes=20; epochs=1
    else
        sizes=(--steps 20 --reference-steps 3 --eval-episodes 10000)
        episodes=1000; eval_episodes=1000; epochs=3
    fi
    {
        show_torch
        ab bench --device "$device" --encoders small medium large fwm --cubes-frames 0 "${sizes[@]}" \
            --out "$out/bench-$device.json"
        ab collect shapes-train --episodes "$episodes" --workers 8 --out data/gpu-check-train.h5
        ab collect shapes-eval --episodes "$eval_episodes" --out data/gpu-check-eval.h5
        rm -rf "runs/gpu-check/shapes-hard-$device"
        ab train shapes-hard --device "$device" --epochs "$epochs" --train-data data/gpu-check-train.h5 \
            --eval-data data/gpu-check-eval.h5 --out-dir runs/gpu-check --run-name "shapes-hard-$device"
        for f in metadata.json metrics.jsonl eval.json; do   # the device tool returns at most 8 files
            cp "runs/gpu-check/shapes-hard-$device/$f" "$out/train-$f"
        done
    } 2>&1 | tee "$out/log"
    ;;
rows)
    usage="usage: gpu_check.sh rows OUT MINUTES SWEEP_DIR PRESET..."
    out=${2:?$usage}; minutes=${3:?$usage}; sweep=${4:?$usage}
    shift 4
    [ $# -gt 0 ] || { echo "$usage" >&2; exit 2; }
    mkdir -p "$out"
    setup_env
    start=$(mktemp)                          # records newer than this are this call's
    {
        show_torch
        if ls .gpu-state/state.tgz.part-* >/dev/null 2>&1; then   # an earlier call's unfinished runs
            cat .gpu-state/state.tgz.part-* | tar xzf -
            echo "restored from .gpu-state/: $(ls -d "$sweep"/runs/*/ 2>/dev/null | tr '\n' ' ')"
        fi
        # The same sweep folder and results store as docs/guide.md's commands, so the records are the rows'.
        ab sweep "$@" --seeds 0 --collect --out "$sweep" --results results \
            --max-hours "$(python3 -c "print($minutes / 60)")" || echo "sweep exited with status $?"
        ab sweep "$@" --seeds 0 --out "$sweep" --results results --dry-run || true
    } 2>&1 | tee "$out/log"
    new=$(find results -name 'seed*.json' -newer "$start" 2>/dev/null || true)
    echo "new records: ${new:-none}" | tee -a "$out/log"
    # This call's records and the small files of every run (no weights), then the resumable state of the runs
    # that have no record yet (copy the new records into results/ here before carrying .gpu-state/ again).
    # shellcheck disable=SC2086
    tar czf "$out/rows.tgz" --exclude='*.safetensors' --exclude=trainer_state.pt --exclude=.lock $new "$sweep"
    unfinished=$(python3 - "$sweep" <<'PY'
import json, sys
from pathlib import Path
from actionbind import sweep
manifest = Path(sys.argv[1]) / "manifest.json"
for job in json.loads(manifest.read_text())["jobs"] if manifest.exists() else []:
    if sweep.status(job, "results")[0] in ("partial", "trained"):   # resumable, no record yet
        print(Path(job["config"]["out_dir"]) / job["name"])
PY
)
    if [ -n "$unfinished" ]; then
        # shellcheck disable=SC2086
        tar czf - --exclude=.lock "$sweep/manifest.json" $unfinished \
            | split -b 15M -d - "$out/state.tgz.part-"
        ls -l "$out"/state.tgz.part-*
    fi
    ;;
*)
    sed -n '2,20p' "$0"
    exit 2
    ;;
esac
