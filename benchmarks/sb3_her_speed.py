"""Stable-Baselines3 SAC + HER on ``eahrl/SarDeliveryGoal-v0`` against plain SB3 SAC on a Box
environment with the same observation size, side by side in one run.

    /tmp/sb3venv/bin/python benchmarks/sb3_her_speed.py --steps 2000 \\
        --out results/peers/sb3_her_speed.json

Run it with a Python that has ``stable-baselines3`` (the ``sb3`` extra: ``pip install -e
.[sb3]``; torch is not an eahrl dependency, so e.g. a separate venv).

The runs, same SAC settings (SB3's defaults: two hidden layers of 256, batch 256, one update
per step, ``learning_starts`` 100 random steps first), same number of steps:

- ``her``: ``MultiInputPolicy`` with ``HerReplayBuffer`` (``future``, 4 sampled goals,
  ``copy_info_dict=True``: the goal env's ``compute_reward`` needs ``info["p0"]`` and
  ``info["goal_free_reward"]``) on the goal env. Its Dict observation flattens to
  ``observation`` (17) + ``achieved_goal`` (2) + ``desired_goal`` (2) = 21 inputs.
- ``plain``: ``MlpPolicy`` with the plain ``ReplayBuffer`` on :class:`PlainBoxEnv`, a NumPy
  random walk with a Box observation of the same 21 floats and near-zero step cost: SAC's own
  speed, the reference.
- ``flat`` (``--flat``): ``MlpPolicy`` on the goal env wrapped in Gymnasium's
  ``FlattenObservation``: the same simulator without HER, to split the cost between the
  simulator step and HER's relabelling.

Throughput is environment steps per second of ``model.learn`` wall time; building the agent
is outside it, and the goal env's JAX programs are compiled before (a reset and a step: the
compilation is a one-off of a few seconds, recorded as ``compile_s``). Fairness on a shared
machine: the runs alternate, in the order given on even repeats and reversed on odd ones;
each records the 1-minute load average before and after and its CPU seconds. torch gets one
thread (``--torch-threads``): on a loaded 2-core machine torch's default two threads fight
with XLA's and slowed SB3 by an order of magnitude (see ``benchmarks/sac_peers.py``).
``ratio`` is HER's steps/s over plain's (best repeat of each; the median is recorded too);
``ratio_cpu`` the same from CPU seconds per step (median), which a load from other work
distorts less than wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PlainBoxEnv(gym.Env):
    """A Box-observation environment that costs next to nothing per step: a point random walk
    with the goal env's observation size, episodes of at most ``horizon`` steps."""

    def __init__(self, obs_size: int, horizon: int = 200):
        self.observation_space = spaces.Box(-4.0, 4.0, (obs_size,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.horizon = horizon
        self._obs = np.zeros(obs_size, np.float32)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._obs = self.np_random.uniform(-0.5, 0.5, self._obs.shape).astype(np.float32)
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        self._obs[:2] = np.clip(self._obs[:2] + 0.05 * a, -3.0, 3.0)
        self._t += 1
        reward = -float(np.abs(self._obs[:2]).sum())
        terminated = bool(np.abs(self._obs[:2]).max() > 2.5)
        truncated = self._t >= self.horizon
        return self._obs.copy(), reward, terminated, truncated, {}


def _load() -> float:
    return os.getloadavg()[0]


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def make_env(kind: str, scenario: str):
    import eahrl  # noqa: F401  (registers the environments)

    goal = gym.make("eahrl/SarDeliveryGoal-v0", scenario=scenario)
    obs_size = int(gym.spaces.flatdim(goal.observation_space))
    if kind == "her":
        return goal
    if kind == "flat":
        return gym.wrappers.FlattenObservation(goal)
    goal.close()
    return PlainBoxEnv(obs_size)


def warm_up(env) -> float:
    """Compile the env's programs (a reset and a step); seconds taken."""
    start = time.perf_counter()
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.reset(seed=1)
    return time.perf_counter() - start


def run_one(kind: str, args, seed: int) -> dict:
    from stable_baselines3 import SAC, HerReplayBuffer

    env = make_env(kind, args.scenario)
    compile_s = warm_up(env)
    common = dict(learning_starts=args.learning_starts, buffer_size=max(args.steps, 10_000),
                  seed=seed, device="cpu", verbose=0)
    if kind == "her":
        model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                    replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future",
                                              copy_info_dict=True), **common)
    else:
        model = SAC("MlpPolicy", env, **common)
    load_before, cpu_before = _load(), _cpu_s()
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    wall = time.perf_counter() - start
    row = {"run": kind, "seed": seed, "steps": args.steps, "wall_s": wall,
           "steps_per_s": args.steps / wall, "cpu_s": _cpu_s() - cpu_before,
           "compile_s": compile_s, "load_before": load_before, "load_after": _load(),
           "obs_size": int(gym.spaces.flatdim(env.observation_space))}
    env.close()
    return row


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--learning-starts", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--scenario", default="train")
    parser.add_argument("--flat", action="store_true",
                        help="also time SAC on the flattened goal env (no HER)")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args(argv)

    import stable_baselines3
    import torch

    torch.set_num_threads(args.torch_threads)
    kinds = ["plain", "her"] + (["flat"] if args.flat else [])
    rows = []
    for repeat in range(args.repeats):
        for kind in kinds if repeat % 2 == 0 else kinds[::-1]:
            row = run_one(kind, args, seed=repeat)
            rows.append(row)
            print(f"{kind:>5} repeat {repeat}: {row['steps_per_s']:7.1f} steps/s "
                  f"({row['wall_s']:.1f} s, load {row['load_before']:.2f} -> "
                  f"{row['load_after']:.2f})", flush=True)

    def best(kind):
        return max(r["steps_per_s"] for r in rows if r["run"] == kind)

    def median(kind):
        return statistics.median(r["steps_per_s"] for r in rows if r["run"] == kind)

    def cpu_ms(kind):
        return statistics.median(1e3 * r["cpu_s"] / r["steps"] for r in rows if r["run"] == kind)

    summary = {kind: {"best_steps_per_s": best(kind), "median_steps_per_s": median(kind),
                      "median_cpu_ms_per_step": cpu_ms(kind)} for kind in kinds}
    result = {
        "ratio": best("her") / best("plain"),
        "ratio_median": median("her") / median("plain"),
        "ratio_cpu": cpu_ms("plain") / cpu_ms("her"),
        "summary": summary,
        "runs": rows,
        "settings": {"steps": args.steps, "learning_starts": args.learning_starts,
                     "repeats": args.repeats, "scenario": args.scenario,
                     "torch_threads": args.torch_threads, "her": {
                         "n_sampled_goal": 4, "goal_selection_strategy": "future",
                         "copy_info_dict": True}},
        "versions": {"stable_baselines3": stable_baselines3.__version__,
                     "torch": torch.__version__, "gymnasium": gym.__version__,
                     "python": platform.python_version()},
        "machine": {"cpus": os.cpu_count(), "load_avg_1_5_15": list(os.getloadavg())},
    }
    if "flat" in summary:
        result["ratio_flat"] = best("flat") / best("plain")
    print(f"HER on the goal env: {best('her'):.1f} steps/s, plain SAC: {best('plain'):.1f} "
          f"steps/s, ratio {result['ratio']:.3f} (median {result['ratio_median']:.3f}, "
          f"CPU time {result['ratio_cpu']:.3f})")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
