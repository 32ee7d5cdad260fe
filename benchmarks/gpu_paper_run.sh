#!/usr/bin/env bash
# The figures of one NVIDIA GPU, in under 10 minutes, as JSON files.
#
#   benchmarks/gpu_paper_run.sh [OUT_DIR]        # default: $OUT if set, else gpu_figures
#   WHEELS=/path/to/wheels benchmarks/gpu_paper_run.sh   # install offline from a folder
#
# Not run on a GPU yet: none of its figures is in the documentation; docs/reproduce.md says
# what it measures, not what it found.
#
# Each step has its own time limit (the sum stays under 600 s) and writes OUT_DIR/<step>.json
# (its stdout) and OUT_DIR/<step>.log (its stderr); OUT_DIR/steps.jsonl gets one line per
# step: its name, exit status and seconds. A step that fails or runs out of time is recorded
# and the next one runs.
#
#  1. install   the CUDA extra (pip install -e ".[cuda]": jax[cuda12] at this jax's version),
#               from WHEELS (--no-index) when given; skipped when JAX already sees a GPU
#  2. device    jax.default_backend() and the devices (the steps below need "gpu")
#  3. bench_env `eahrl bench env`: the batched simulator's steps per second
#  4. bench_train_<algo>  `eahrl bench train` of each algorithm: the loop against its bare
#               updates, one checkpoint, one evaluation
#  5. seeds_<n>  `eahrl train --seeds n` (vmapped: the accelerator's layout) against one seed:
#               the whole process's seconds, from its timing.json
#  6. small     a one-seed `small` reproduction of two rows with fewer test missions; it
#               resumes where it stopped when run again, and what finished in its time
#               limit is summed up in small.json (its report, when it got that far)
set -uo pipefail

OUT_DIR="${1:-${OUT:-gpu_figures}}"
mkdir -p "$OUT_DIR"
OUT_DIR=$(cd "$OUT_DIR" && pwd)
cd "$(dirname "$0")/.."
export OUT_DIR PYTHON="${PYTHON:-.venv/bin/python}" EAHRL="${EAHRL:-.venv/bin/eahrl}"
export EAHRL_COMPILE_CACHE="$OUT_DIR/compile_cache"  # compiles once here, kept for a rerun

step() {  # step NAME SECONDS COMMAND...: stdout to NAME.json, stderr to NAME.log
    local name=$1 limit=$2 start status
    shift 2
    if declare -F "$1" > /dev/null; then  # a function of this script, in a bash of its own
        set -- bash -c '"$@"' _ "$@"
    fi
    start=$(date +%s)
    timeout --kill-after=10 "$limit" "$@" > "$OUT_DIR/$name.json" 2> "$OUT_DIR/$name.log"
    status=$?
    printf '{"step": "%s", "exit": %d, "timed_out": %s, "seconds": %d, "limit_s": %d}\n' \
        "$name" "$status" "$([ "$status" -eq 124 ] || [ "$status" -eq 137 ] && echo true \
        || echo false)" "$(( $(date +%s) - start ))" "$limit" >> "$OUT_DIR/steps.jsonl"
    return $status
}

gpu_seen() {
    "$PYTHON" -c 'import jax, sys; sys.exit(0 if jax.default_backend() == "gpu" else 1)' \
        2>/dev/null
}

install_cuda() {
    if gpu_seen; then
        echo '{"installed": false, "reason": "JAX already sees a GPU"}'
        return 0
    fi
    local version
    version=$("$PYTHON" -c 'import jax; print(jax.__version__)')
    local pip=("$PYTHON" -m pip install --quiet)
    [ -n "${WHEELS:-}" ] && pip+=(--no-index --find-links "$WHEELS")
    "${pip[@]}" -e ".[cuda]" "jax[cuda12]==$version" >&2 || return 1
    echo "{\"installed\": true, \"jax\": \"$version\"}"
}

show_device() {
    "$PYTHON" - <<'EOF'
import json, jax
devices = jax.devices()
print(json.dumps({"backend": jax.default_backend(), "jax": jax.__version__,
                  "devices": [str(d) for d in devices],
                  "device_kind": devices[0].device_kind}))
raise SystemExit(0 if jax.default_backend() == "gpu" else 1)
EOF
}

time_seeds() {  # time_seeds N: one eahrl train run of N vmapped seeds, its timing.json
    local run="$OUT_DIR/runs/seeds$1" start
    rm -rf "$run"
    start=$(date +%s.%N)
    "$EAHRL" train --algo sac --scenario train --steps 8000 --n-envs 4 --seeds "$1" \
        --seed-layout vmapped --eval-at "" --eval-episodes 20 --checkpoint-every 0 \
        --out "$run" --quiet > /dev/null || return 1
    "$PYTHON" - "$run" "$start" "$1" <<'EOF'
import json, sys, time
from pathlib import Path
run, start, seeds = Path(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
timing = json.loads((run / "timing.json").read_text())
print(json.dumps({"command": "eahrl train --algo sac --scenario train --steps 8000 --n-envs 4 "
                  f"--seeds {seeds} --seed-layout vmapped --eval-at '' --eval-episodes 20 "
                  "--checkpoint-every 0", "process_s": time.time() - start,
                  "loop_s": timing["wall_s"], "seed_layout": timing.get("seed_layout"),
                  "backend": timing.get("backend")}))
EOF
}

small_reproduction() {
    local out="$OUT_DIR/small"
    "$EAHRL" reproduce --budget small --seeds 1 --only eahrl,sac --test-missions 50 \
        --out "$out" > "$OUT_DIR/small_reproduce.json" 2> "$OUT_DIR/small_reproduce.log"
    local status=$?
    "$PYTHON" - "$out" "$status" <<'EOF'
import json, sys
from pathlib import Path
out, status = Path(sys.argv[1]), int(sys.argv[2])
runs = {str(p.parent.relative_to(out / "runs")): json.loads(p.read_text())
        for p in sorted((out / "runs").glob("*/*/timing.json"))}
print(json.dumps({"exit": status, "finished_runs": runs,
                  "report": (out / "report.md").is_file()}))
EOF
    return $status
}

: > "$OUT_DIR/steps.jsonl"
export -f gpu_seen install_cuda show_device time_seeds small_reproduction
step install 120 install_cuda
step device 20 show_device || { echo "no GPU for JAX: see $OUT_DIR/device.log" >&2; exit 1; }
step bench_env 40 "$EAHRL" bench env --batch-sizes 64,1024,4096 --gym-steps 500 --json
for algo in sac sac_her hac eahrl; do
    step "bench_train_$algo" 55 "$EAHRL" bench train --algo "$algo" --chunks 2 \
        --eval-missions 50 --json --quiet
done
step seeds_1 45 time_seeds 1
step seeds_3 55 time_seeds 3
step small 90 small_reproduction
echo "figures in $OUT_DIR (steps.jsonl: each step's status and seconds)" >&2
