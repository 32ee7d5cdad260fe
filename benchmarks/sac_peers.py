"""SAC on Pendulum side by side: eahrl's JAX loop, SBX and Stable-Baselines3, one run.

    python benchmarks/sac_peers.py --steps 20000 --eahrl .venv/bin/eahrl [--json]
    python benchmarks/sac_peers.py --parallel 2 --steps 5000 --eahrl .venv/bin/eahrl

Run it with a Python that has ``sbx-rl`` and ``stable-baselines3`` installed (they are not
eahrl dependencies; e.g. a separate venv); eahrl itself runs as ``eahrl bench sac --json``
through the ``--eahrl`` executable. Each agent trains in its own process, one after the
other, with the paper's hyperparameters (Table 2: two hidden layers of 256, ReLU, Adam 3e-4,
L2 1e-5 as coupled weight decay, batch 64, gamma 0.99, tau 0.005, target update every 5
updates (SBX has no such option: it updates every step), alpha from 0.2, auto-tuned), one
gradient update per environment step, 100 random steps first. Throughput is environment
steps per second of wall time with compilation included; the return is the mean of 10
deterministic episodes after training.

Every agent gets one compute thread (torch.set_num_threads(1), XLA's single-threaded CPU
client): updates this small do not gain from a second thread, and on this loaded 2-core
machine SB3 with torch's default two threads ran at 2.5 steps/s against 47 with one.

``--parallel N`` instead starts N eahrl benchmarks at once and compares their summed
throughput with one alone.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HYPER = dict(learning_rate=3e-4, learning_starts=100, batch_size=64, tau=0.005, gamma=0.99,
             train_freq=1, gradient_steps=1, ent_coef="auto_0.2")
NET = [256, 256]
L2 = 1e-5
EVAL_SEEDS = range(10_000, 10_010)


def _evaluate(model, env_id: str = "Pendulum-v1") -> float:
    import gymnasium as gym
    import numpy as np

    env = gym.make(env_id)
    returns = []
    for seed in EVAL_SEEDS:
        obs, _ = env.reset(seed=seed)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def adam_l2(learning_rate, weight_decay: float = L2):
    """Adam with coupled L2 (gradient + weight_decay * w), as torch's Adam(weight_decay)."""
    import optax

    return optax.chain(optax.add_decayed_weights(weight_decay), optax.adam(learning_rate))


SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def run_peer(which: str, steps: int) -> dict:
    import gymnasium as gym
    import torch

    torch.set_num_threads(1)

    env = gym.make("Pendulum-v1")
    if which == "sbx":
        from sbx import SAC

        model = SAC("MlpPolicy", env, buffer_size=steps, seed=0, verbose=0,
                    policy_kwargs=dict(net_arch=NET, optimizer_class=adam_l2), **HYPER)
    else:
        from stable_baselines3 import SAC

        model = SAC("MlpPolicy", env, buffer_size=steps, seed=0, verbose=0, device="cpu",
                    target_update_interval=5,
                    policy_kwargs=dict(net_arch=NET, optimizer_kwargs={"weight_decay": L2}),
                    **HYPER)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    return {"agent": which, "steps": steps, "steps_per_s": steps / wall, "wall_s": wall,
            "final_return": _evaluate(model)}


def run_ours(eahrl: str, steps: int, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([eahrl, "bench", "sac", "--env", "pendulum", "--steps", str(steps),
                             "--json"], stdout=subprocess.PIPE, text=True, env=env)


def ours_result(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate()
    if proc.returncode:
        raise SystemExit(f"eahrl bench sac failed with status {proc.returncode}")
    r = json.loads(out)
    return {"agent": "eahrl", "steps": r["steps"], "steps_per_s": r["steps_per_s"],
            "steps_per_s_excluding_compile": r["steps_per_s_excluding_compile"],
            "bare_updates_per_s": r["bare_updates_per_s"],
            "loop_vs_bare_update": r["loop_vs_bare_update"], "wall_s": r["compile_s"] + r[
                "train_s"], "final_return": r["final_return"]}


def parallel(eahrl: str, steps: int, n: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=SINGLE_THREAD_XLA)
    alone = ours_result(run_ours(eahrl, steps, env))
    procs = [run_ours(eahrl, steps, env) for _ in range(n)]
    together = [ours_result(p) for p in procs]
    total = sum(r["steps_per_s_excluding_compile"] for r in together)
    return {"processes": n, "one_alone_steps_per_s": alone["steps_per_s_excluding_compile"],
            "together_steps_per_s": total,
            "speedup": total / alone["steps_per_s_excluding_compile"],
            "per_process": [r["steps_per_s_excluding_compile"] for r in together]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--eahrl", default="eahrl", help="the eahrl executable")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--parallel", type=int, default=0)
    parser.add_argument("--only", choices=("sbx", "sb3"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.only:  # a child process: one peer alone
        print(json.dumps(run_peer(args.only, args.steps)))
        return
    if args.parallel:
        print(json.dumps(parallel(args.eahrl, args.steps, args.parallel), indent=2))
        return
    try:
        import sbx  # noqa: F401
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise SystemExit("install sbx-rl and stable-baselines3 to run the peers") from None
    env = dict(os.environ, XLA_FLAGS=SINGLE_THREAD_XLA)
    results = [ours_result(run_ours(args.eahrl, args.steps, env))]
    print(json.dumps(results[-1]), file=sys.stderr)
    for which in ("sbx", "sb3"):
        out = subprocess.run([sys.executable, __file__, "--only", which, "--steps",
                              str(args.steps)], capture_output=True, text=True, check=True,
                             env=env)
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(json.dumps(results[-1]), file=sys.stderr)
    ours = results[0]["steps_per_s"]
    for r in results:
        r["eahrl_speedup"] = ours / r["steps_per_s"]
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"{'agent':8} {'steps/s':>9} {'eahrl x':>8} {'return':>8}")
    for r in results:
        print(f"{r['agent']:8} {r['steps_per_s']:9.0f} {r['eahrl_speedup']:8.2f} "
              f"{r['final_return']:8.0f}")


if __name__ == "__main__":
    main()
