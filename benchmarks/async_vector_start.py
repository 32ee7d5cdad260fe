"""How long Gymnasium's async vector env takes to start 4 workers, per start method.

    .venv/bin/python benchmarks/async_vector_start.py --out results/speed/async_vector_env.json

Each case runs in a fresh interpreter: ``gymnasium.make_vec(ENV, 4, vectorization_mode=
"async")`` with the default start method (fork: the env starts no JAX before its first reset,
so forking is safe) and with ``vector_kwargs={"context": "forkserver"}`` and ``"spawn"``;
timed to the end of the first ``reset`` (every worker has compiled its reset) and then over
100 steps (the first compiles the step).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

CASE = textwrap.dedent("""
    import json, sys, time
    import gymnasium as gym
    import eahrl

    def main(env_id, context):
        kwargs = {} if context == "fork" else {"vector_kwargs": {"context": context}}
        start = time.perf_counter()
        envs = gym.make_vec(env_id, 4, vectorization_mode="async", **kwargs)
        envs.reset(seed=0)
        started = time.perf_counter() - start
        envs.action_space.seed(0)
        start = time.perf_counter()
        for _ in range(100):
            envs.step(envs.action_space.sample())
        stepped = time.perf_counter() - start
        envs.close()
        print(json.dumps({"start_and_reset_s": round(started, 1),
                          "hundred_steps_s": round(stepped, 1)}))

    if __name__ == "__main__":
        main(sys.argv[1], sys.argv[2])
""")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    script = args.out.with_suffix(".case.py")
    script.parent.mkdir(parents=True, exist_ok=True)
    script.write_text(CASE)
    results = []
    try:
        for env_id in ("eahrl/SarDelivery-v0", "eahrl/SarDeliveryGoal-v0"):
            for context in ("fork", "forkserver", "spawn"):
                # no persistent compilation cache: every worker compiles its programs
                env = {k: v for k, v in os.environ.items()
                       if k != "JAX_COMPILATION_CACHE_DIR"}
                done = subprocess.run([sys.executable, str(script), env_id, context],
                                      capture_output=True, text=True, timeout=600, env=env)
                if done.returncode != 0:
                    raise SystemExit(f"{env_id} {context}: {done.stderr[-500:]}")
                row = {"env": env_id, "context": context,
                       **json.loads(done.stdout.strip().splitlines()[-1])}
                print(json.dumps(row), flush=True)
                results.append(row)
    finally:
        script.unlink(missing_ok=True)
    load = os.getloadavg()
    from eahrl import io

    io.write_json(args.out, {"workers": 4, "cpus": os.cpu_count(),
                             "load_before_and_after": [round(x, 2) for x in load],
                             "command": "benchmarks/async_vector_start.py", "cases": results})


if __name__ == "__main__":
    main()
