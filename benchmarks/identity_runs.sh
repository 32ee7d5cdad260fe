#!/usr/bin/env bash
# Short fixed-seed training runs of every algorithm; prints the SHA-256 of each summary.json
# and one digest of the arrays in each run's last checkpoint (benchmarks/identity_leaves.py).
# Run it before and after a change that should not change behaviour and compare the hashes:
#   benchmarks/identity_runs.sh /tmp/before   (on the old commit)
#   benchmarks/identity_runs.sh /tmp/after    (on the new one)
# About 4-5 minutes on 2 cores. EAHRL=path/to/eahrl overrides the CLI used.
set -euo pipefail
R=$1; E=${EAHRL:-$(dirname "$0")/../.venv/bin/eahrl}; rm -rf "$R"; mkdir -p "$R"
C="--steps 1500 --chunk-steps 500 --eval-episodes 8 --eval-at 2 --checkpoint-every 0 --quiet --learning-starts 200 --buffer-size 20000"
$E train --algo sac --scenario train $C --n-envs 2 --out "$R/sac" > /dev/null
$E train --algo sac --scenario pendulum --steps 2000 --chunk-steps 500 --quiet --out "$R/sac_pendulum" > /dev/null
$E train --algo sac_her --scenario train $C --n-envs 2 --out "$R/sac_her" > /dev/null
$E train --algo sac_her --scenario pointgoal --steps 2000 --chunk-steps 500 --eval-episodes 20 --quiet --out "$R/sac_her_pointgoal" > /dev/null
$E train --algo eahrl --scenario train $C --n-envs 2 --seeds 2 --out "$R/eahrl" > /dev/null
$E train --algo hac --scenario train $C --out "$R/hac" > /dev/null
PY=${PYTHON:-$(dirname "$0")/../.venv/bin/python}
"$PY" "$(dirname "$0")/identity_leaves.py" "$R"/*
cd "$R"; sha256sum */summary.json
