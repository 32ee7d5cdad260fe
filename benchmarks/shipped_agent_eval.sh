#!/usr/bin/env bash
# Fly a shipped (or exported) agent and the planner on the shipped agents' evaluation missions:
# E1-E4, recharge, windy and gale (500 seeded missions each, seeds 0-499), and the two checks
# beyond the presets, dense and many_targets (200 each), then print the table of OUT with ratios
# (benchmarks/agent_table.py). The planner's files in OUT/planner are kept when present.
#   benchmarks/shipped_agent_eval.sh eahrl results/shipped_eahrl
#   benchmarks/shipped_agent_eval.sh eahrl-governor results/shipped_eahrl_governor
# About 2-4 minutes per agent on 2 cores. EAHRL=path/to/eahrl overrides the CLI used.
set -euo pipefail
NAME=$1; OUT=$2; E=${EAHRL:-$(dirname "$0")/../.venv/bin/eahrl}
S=$(dirname "$0")/../docs/scenarios
mkdir -p "$OUT" "$OUT/planner"
fly() {  # scenario label missions
  $E evaluate --pretrained "$NAME" --scenario "$1" --episodes "$3" --seed 0 --json > "$OUT/$2.json.tmp"
  mv "$OUT/$2.json.tmp" "$OUT/$2.json"
  if [ ! -f "$OUT/planner/$2.json" ]; then
    $E evaluate --policy planner --scenario "$1" --episodes "$3" --seed 0 --json > "$OUT/planner/$2.json.tmp"
    mv "$OUT/planner/$2.json.tmp" "$OUT/planner/$2.json"
  fi
}
for env in E1 E2 E3 E4 recharge windy gale; do fly "$env" "$env" 500; done
fly "$S/dense.toml" dense 200
fly "$S/many_targets.toml" many_targets 200
python3 "$(dirname "$0")/agent_table.py" "$OUT"
