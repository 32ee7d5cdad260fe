#!/usr/bin/env bash
# The lowest versions that pyproject.toml allows, installed together and checked.
#
#   .ci/lowest_pins.sh                      # every direct dependency at its lower bound
#   .ci/lowest_pins.sh jax==0.4.35 ...      # the same with some pins replaced (for bisecting)
#
# It builds a fresh venv (LOWEST_PINS_VENV, default /tmp/eahrl-lowest-pins) with $PYTHON
# (default python3), writes a constraints file with NAME==X for every `NAME>=X` among
# [project] dependencies (plus the arguments), installs the dependencies with it in one
# resolve, eahrl itself with --no-deps, then runs a smoke subset that imports every part:
# the simulator, the Gymnasium envs and env checker, scenarios, the CLI, a tiny training run
# with its orbax checkpoint and export, telemetry, a shipped agent flying two missions, the
# power model and the shipped battery predictor on the M100 flights. Downloads packages: not
# part of `make test`.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
VENV=${LOWEST_PINS_VENV:-/tmp/eahrl-lowest-pins}
start=$(date +%s)

# pip, quiet, without the notes of a find-links folder that a machine's pip.conf may name
pip() { "$VENV/bin/pip" "$@" 2>&1 | { grep -v "^WARNING: Location '.*' is ignored" || true; }; }

rm -rf "$VENV"
"$PYTHON" -m venv "$VENV"
pip install --quiet --upgrade pip

"$VENV/bin/python" - "$VENV/constraints.txt" "$VENV/requirements.txt" "$@" <<'EOF'
import re
import sys
import tomllib

constraints, requirements, *overrides = sys.argv[1:]
with open("pyproject.toml", "rb") as f:
    deps = tomllib.load(f)["project"]["dependencies"]
pins = {}
for dep in deps:
    m = re.fullmatch(r"\s*([A-Za-z0-9_.\-]+)\s*>=\s*([^,;\s]+)\s*", dep)
    if m is None:
        sys.exit(f"error: pyproject.toml: {dep!r} is not NAME>=VERSION")
    pins[m[1].lower()] = m[2]
for item in overrides:
    name, sep, version = item.partition("==")
    if not sep or name.lower() not in pins:
        sys.exit(f"error: {item!r} is not NAME==VERSION of a direct dependency")
    pins[name.lower()] = version
with open(constraints, "w") as f:
    f.writelines(f"{name}=={version}\n" for name, version in pins.items())
with open(requirements, "w") as f:
    f.writelines(f"{dep}\n" for dep in deps)
EOF
echo "constraints:"; sed 's/^/  /' "$VENV/constraints.txt"

# One resolve: the dependencies at their pins together with the test runner, so that no
# package pulls a newer one of another afterwards.
pip install --quiet -c "$VENV/constraints.txt" -r "$VENV/requirements.txt" \
    "pytest>=8"
pip install --quiet --no-deps -e .
pip check
echo "resolved:"
pip list --format=freeze \
    | grep -iE '^(jax|jaxlib|flax|optax|gymnasium|numpy|matplotlib|typer|click|rich|scipy|orbax-checkpoint|ml.dtypes|chex|tensorstore)==' \
    | sed 's/^/  /'

# the compile cache in the venv; XLA without LLVM's optimisation passes, as in the test suite
export JAX_COMPILATION_CACHE_DIR="$VENV/jax-cache"
export XLA_FLAGS="${XLA_FLAGS:-} --xla_backend_optimization_level=0"
"$VENV/bin/pytest" -q -p no:cacheprovider \
    tests/test_gym_env.py tests/test_scenarios.py tests/test_cli.py tests/test_strict_loading.py \
    tests/test_loop_speed_checkpoint.py tests/test_telemetry.py
"$VENV/bin/eahrl" evaluate --pretrained eahrl --scenario E1 --episodes 2 --seed 0 --json \
    > "$VENV/evaluate.json"
"$VENV/bin/eahrl" energy evaluate --data data/m100 --json > "$VENV/energy.json"
"$VENV/bin/eahrl" battery evaluate --data data/m100 --json > "$VENV/battery.json"
# JAX takes one CPU device per core when told before it starts (`eahrl battery fit`)
"$VENV/bin/python" -c "import os; from eahrl.battery.fit import use_all_cpu_cores as f; \
assert f() == len(os.sched_getaffinity(0)), 'jax_num_cpu_devices had no effect'"
echo "lowest pins: passed in $(( $(date +%s) - start )) s"
