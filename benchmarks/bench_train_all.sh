#!/usr/bin/env bash
# `eahrl bench train` for every registered algorithm on `train`, one after the other, into
# OUT/<algo>.json (the loop against its own bare updates; docs/rl.md):
#   benchmarks/bench_train_all.sh results/speed/bench_train
# Run it on an otherwise idle machine: each JSON records the load average at its start and
# end. About 3-5 minutes per algorithm on 2 cores. EAHRL=path/to/eahrl overrides the CLI.
# PINNED=1 runs them as `eahrl reproduce --budget paper --jobs 2` runs its units: two at a time
# (eahrl beside hac, then sac beside sac_her), each on a core of its own (--cpu-threads 1),
# with the paper budget's 1,000,000-transition buffer:
#   PINNED=1 benchmarks/bench_train_all.sh results/speed/bench_train/pinned
# CHUNKS=N times N chunks per algorithm instead of the CLI's default of 8 (docs/rl.md,
# "Why eight chunks").
set -euo pipefail
OUT=$1; E=${EAHRL:-$(dirname "$0")/../.venv/bin/eahrl}
mkdir -p "$OUT"
bench() {  # bench ALGO [command prefix...]: one algorithm into OUT/ALGO.json, atomically
  local algo=$1; shift
  "$@" "$E" bench train --algo "$algo" --scenario train --n-envs 4 --json --quiet \
    ${CHUNKS:+--chunks $CHUNKS} \
    ${PINNED:+--cpu-threads 1 --buffer-size 1000000} > "$OUT/$algo.json.tmp"
  mv "$OUT/$algo.json.tmp" "$OUT/$algo.json"
}
if [ -n "${PINNED:-}" ]; then
  # taskset gives each process one core; --cpu-threads 1 then keeps XLA to it
  bench eahrl taskset -c 0 & bench hac taskset -c 1; wait
  bench sac taskset -c 0 & bench sac_her taskset -c 1; wait
else
  for algo in sac sac_her hac eahrl; do bench "$algo"; done
fi
python3 - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| algo | loop/bare | median chunk | env steps/s | checkpoint s | evaluation s | load start → end |")
print("| --- | --- | --- | --- | --- | --- | --- |")
for algo in ("sac", "sac_her", "hac", "eahrl"):
    r = json.loads((out / f"{algo}.json").read_text())
    load = r.get("load_average_start_end")
    print(f"| {algo} | {r['loop_vs_bare']:.3f} | {r.get('loop_vs_bare_median_chunk', float('nan')):.3f} | "
          f"{r['env_steps_per_s']:.0f} | {r['checkpoint_s']:.1f} | {r['evaluation_s']:.1f} | "
          f"{load[0]:.1f} → {load[1]:.1f} |")
PY
