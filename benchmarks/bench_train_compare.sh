#!/usr/bin/env bash
# `eahrl bench train` of every algorithm on two source trees, side by side in one run, the two
# trees alternating per algorithm so that a drift of the machine's speed falls on both:
#   git worktree add --detach /tmp/before <commit>
#   benchmarks/bench_train_compare.sh /tmp/before/src src OUT
# writes OUT/<algo>.before.json and OUT/<algo>.after.json, then prints loop/bare of each and
# the difference. Run it on an otherwise idle machine. About 2 minutes per algorithm per tree
# on 2 cores (no evaluation is timed). EAHRL=path/to/eahrl overrides the CLI used; both trees
# run with the same installed dependencies.
set -euo pipefail
BEFORE=$(realpath "$1"); AFTER=$(realpath "$2"); OUT=$3
E=${EAHRL:-$(dirname "$0")/../.venv/bin/eahrl}
mkdir -p "$OUT"
for algo in sac sac_her hac eahrl; do
  for side in before after; do
    src=$BEFORE; [ "$side" = after ] && src=$AFTER
    PYTHONPATH=$src "$E" bench train --algo "$algo" --scenario train --n-envs 4 --json --quiet \
      --eval-missions 0 ${CHUNKS:+--chunks $CHUNKS} > "$OUT/$algo.$side.json.tmp"
    mv "$OUT/$algo.$side.json.tmp" "$OUT/$algo.$side.json"
  done
done
python3 - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| algo | loop/bare before | after | after - before | load start → end (before; after) |")
print("| --- | --- | --- | --- | --- |")
for algo in ("sac", "sac_her", "hac", "eahrl"):
    b, a = (json.loads((out / f"{algo}.{s}.json").read_text()) for s in ("before", "after"))
    lb, la = b.get("load_average_start_end"), a.get("load_average_start_end")
    print(f"| {algo} | {b['loop_vs_bare']:.3f} | {a['loop_vs_bare']:.3f} | "
          f"{a['loop_vs_bare'] - b['loop_vs_bare']:+.3f} | "
          f"{lb[0]:.1f} → {lb[1]:.1f}; {la[0]:.1f} → {la[1]:.1f} |")
PY
