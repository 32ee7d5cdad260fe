"""SAC on Pendulum side by side: eahrl's JAX loop, SBX and Stable-Baselines3, one run.

    /tmp/peers/bin/python benchmarks/sac_peers.py --steps 20000 --repeats 2 \\
        --eahrl .venv/bin/eahrl --parallel 2 --out results/peers/sac_peers.json
    .venv/bin/python benchmarks/sac_peers.py --plot results/peers/sac_peers.json \\
        --figure docs/figures/sac_pendulum_curve.png

Run it with a Python that has ``sbx-rl`` and ``stable-baselines3`` installed (they are not
eahrl dependencies; e.g. a separate venv); eahrl itself runs as ``eahrl bench sac --json``
through the ``--eahrl`` executable. Each agent trains in its own process with the paper's
hyperparameters (Table 2: two hidden layers of 256, ReLU, Adam 3e-4, L2 1e-5 as coupled
weight decay, batch 64, gamma 0.99, tau 0.005, target update every 5 updates (SBX has no
such option: it updates every step), alpha from 0.2, auto-tuned), one gradient update per
environment step, 100 random steps first. Repeat ``k`` trains seed ``k`` of every agent.
Throughput is environment steps per second of wall time from building the agent (networks,
optimisers, replay buffer) to the end of training, compilation included (and, for eahrl, also
without); the peers' ``learn`` alone is recorded too (``steps_per_s_learn_only``). The
return is the mean of 50 deterministic episodes after training on Gymnasium's Pendulum-v1
from ``reset(seed=10000 + i)``, the same 50 starts for every agent (eahrl's actor is run on
Gymnasium's env for this: ``eahrl bench sac --gym-eval-episodes``); the start decides much
of a pendulum episode's return, so 10 episodes from different starts were not comparable.
The curve is the mean return of the training episodes finished in each 1000 steps.

Fairness on a shared machine: the agents run one after the other, in the order eahrl, SBX,
SB3 on even repeats and reversed on odd ones, so a load that drifts during the run biases no
agent systematically; each run records the 1-minute load average before and after it and
the CPU seconds it used. Every agent gets one compute thread (torch.set_num_threads(1),
XLA's single-threaded CPU client): updates this small do not gain from a second thread, and
on a loaded 2-core machine SB3 with torch's default two threads ran at 2.5 steps/s against
47 with one.

``--parallel N`` then starts one eahrl benchmark alone and N at once (each pinned to its own
core with ``taskset`` when there are enough cores) and compares their summed throughput.
The JSON is rewritten after every run, so a run stopped early keeps what it measured.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HYPER = dict(learning_rate=3e-4, learning_starts=100, batch_size=64, tau=0.005, gamma=0.99,
             train_freq=1, gradient_steps=1, ent_coef="auto_0.2")
NET = [256, 256]
L2 = 1e-5
EVAL_SEEDS = range(10_000, 10_050)  # eahrl's GYM_EVAL_SEED onward
CURVE_EVERY = 1000  # steps per point of the training curve (eahrl's chunk)
AGENTS = ("eahrl", "sbx", "sb3")
# eahrl with its target critics moved every update, as SBX (no interval option) and SB3 (its
# interval counts gradient steps inside one ``train`` call, always 0 with gradient_steps=1)
# really run: the like-for-like return comparison; not in the default set
SAME_AS_PEERS = "eahrl_targets_every_update"
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
ROOT = Path(__file__).resolve().parents[1]


def _eahrl_io():
    """eahrl.io loaded from its file: the peers' venv has no eahrl (nor its dependencies)."""
    spec = importlib.util.spec_from_file_location("eahrl_io", ROOT / "src" / "eahrl" / "io.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def binned_curve(episodes: list[tuple[int, float]], steps: int) -> list[list[float]]:
    """[[step, mean return of the episodes that ended in (step - CURVE_EVERY, step]]], as eahrl's
    per-chunk training returns; bins without a finished episode are left out."""
    curve = []
    for end in range(CURVE_EVERY, steps + 1, CURVE_EVERY):
        inside = [r for t, r in episodes if end - CURVE_EVERY < t <= end]
        if inside:
            curve.append([end, sum(inside) / len(inside)])
    return curve


def run_peer(which: str, steps: int, seed: int) -> dict:
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)

    class Episodes(BaseCallback):
        """(step, return) of every finished training episode (SB3's Monitor fills ``episode``)."""

        def __init__(self):
            super().__init__()
            self.episodes: list[tuple[int, float]] = []

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    self.episodes.append((self.num_timesteps, float(info["episode"]["r"])))
            return True

    env = gym.make("Pendulum-v1")
    if which == "sbx":
        import jax
        from sbx import SAC

        jax.block_until_ready(jax.numpy.zeros(1))  # backend up before the clock, as for eahrl
    else:
        from stable_baselines3 import SAC
    # the clock runs from building the agent (networks, optimisers, replay buffer; SBX compiles
    # its initialisation here, 2.8 s) to the end of training, as eahrl's runs from its init
    t0 = time.perf_counter()
    if which == "sbx":
        model = SAC("MlpPolicy", env, buffer_size=steps, seed=seed, verbose=0,
                    policy_kwargs=dict(net_arch=NET, optimizer_class=adam_l2), **HYPER)
    else:
        model = SAC("MlpPolicy", env, buffer_size=steps, seed=seed, verbose=0, device="cpu",
                    target_update_interval=5,
                    policy_kwargs=dict(net_arch=NET, optimizer_kwargs={"weight_decay": L2}),
                    **HYPER)
    callback = Episodes()
    t1 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=callback)
    wall = time.perf_counter() - t0
    return {"agent": which, "steps": steps, "seed": seed, "steps_per_s": steps / wall,
            "wall_s": wall, "construct_s": t1 - t0,
            "steps_per_s_learn_only": steps / (wall - (t1 - t0)),
            "final_return": _evaluate(model),
            "training_curve": binned_curve(callback.episodes, steps)}


def _single_thread_env() -> dict:
    return dict(os.environ, XLA_FLAGS=SINGLE_THREAD_XLA, OMP_NUM_THREADS="1",
                EAHRL_COMPILE_CACHE="0",  # compile time is part of what is compared
                MKL_NUM_THREADS="1")


def _ours_cmd(eahrl: str, steps: int, seed: int = 0, evaluate: bool = True,
              target_update_interval: int = 5) -> list[str]:
    return [eahrl, "bench", "sac", "--env", "pendulum", "--steps", str(steps), "--seed",
            str(seed), "--gym-eval-episodes", str(len(EVAL_SEEDS) if evaluate else 0),
            "--target-update-interval", str(target_update_interval), "--json"]


def _ours_row(out: str) -> dict:
    r = json.loads(out)
    gym = r.get("gym_eval") or {}
    return {"agent": "eahrl", "steps": r["steps"], "seed": r["seed"],
            "steps_per_s": r["steps_per_s"],
            "steps_per_s_excluding_compile": r["steps_per_s_excluding_compile"],
            "compile_s": r["compile_s"],
            "bare_updates_per_s": r["bare_updates_per_s"],
            "bare_updates_per_s_min_max": r["bare_updates_per_s_min_max"],
            "loop_updates_per_s": r["loop_updates_per_s"],
            "loop_vs_bare_update": r["loop_vs_bare_update"],
            "loop_vs_bare_update_median_pair": r["loop_vs_bare_update_median_pair"],
            "wall_s": r["compile_s"] + r["train_s"],
            "final_return": gym.get("mean_return"),
            "final_return_jax_pendulum": r["final_return"],
            "training_curve": r["training_curve"]}


def run_one(agent: str, steps: int, eahrl: str, seed: int) -> dict:
    """One agent in its own process; adds the load average around it and its CPU seconds."""
    if agent in ("eahrl", SAME_AS_PEERS):
        cmd = _ours_cmd(eahrl, steps, seed, target_update_interval=5 if agent == "eahrl" else 1)
    else:
        cmd = [sys.executable, __file__, "--only", agent, "--steps", str(steps), "--seed",
               str(seed)]
    load_before = os.getloadavg()[0]
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run(cmd, capture_output=True, text=True, env=_single_thread_env())
    if out.returncode:
        raise SystemExit(f"{agent} failed with status {out.returncode}: "
                         f"{out.stderr.strip().splitlines()[-1:]}")
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    text = out.stdout.strip()
    if agent in ("eahrl", SAME_AS_PEERS):
        row = dict(_ours_row(text), agent=agent)
    else:
        row = json.loads(text.splitlines()[-1])
    row.update(load_before=load_before, load_after=os.getloadavg()[0],
               cpu_s=(cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime))
    return row


def parallel(eahrl: str, steps: int, n: int) -> dict:
    """One eahrl benchmark alone, then ``n`` at once; pinned one core each where possible."""
    env = _single_thread_env()
    cores = sorted(os.sched_getaffinity(0))
    pin = shutil.which("taskset") is not None and len(cores) >= n

    def start(i: int | None) -> subprocess.Popen:
        cmd = _ours_cmd(eahrl, steps, evaluate=False)
        if pin and i is not None:
            cmd = ["taskset", "-c", str(cores[i]), *cmd]
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)

    def finish(procs) -> list[dict]:
        rows = []
        for p in procs:
            out, _ = p.communicate()
            if p.returncode:
                raise SystemExit(f"eahrl bench sac failed with status {p.returncode}")
            rows.append(_ours_row(out))
        return rows

    load_alone = os.getloadavg()[0]
    t0 = time.perf_counter()
    alone = finish([start(0)])[0]
    wall_alone = time.perf_counter() - t0
    load_together = os.getloadavg()[0]
    t0 = time.perf_counter()
    together = finish([start(i) for i in range(n)])
    wall_together = time.perf_counter() - t0
    rate = alone["steps_per_s_excluding_compile"]
    total = sum(r["steps_per_s_excluding_compile"] for r in together)
    return {"processes": n, "steps": steps, "pinned": pin,
            "load_before_alone": load_alone, "load_before_together": load_together,
            "load_after": os.getloadavg()[0],
            "one_alone_steps_per_s": rate,
            "together_steps_per_s": total, "speedup": total / rate,
            "per_process": [r["steps_per_s_excluding_compile"] for r in together],
            # whole processes (compile, bare-update timing and evaluation included)
            "wall_alone_s": wall_alone, "wall_together_s": wall_together,
            "speedup_whole_process": n * wall_alone / wall_together}


def summarize(runs: list[dict]) -> dict:
    out = {}
    for agent in (*AGENTS, SAME_AS_PEERS):
        mine = [r for r in runs if r["agent"] == agent]
        if not mine:
            continue
        rates = [r["steps_per_s"] for r in mine]
        out[agent] = {"runs": len(mine), "steps_per_s_median": statistics.median(rates),
                      "steps_per_s_all": rates,
                      "final_return_mean": statistics.fmean(r["final_return"] for r in mine),
                      "final_return_all": [r["final_return"] for r in mine]}
        if agent in ("eahrl", SAME_AS_PEERS):
            excl = [r["steps_per_s_excluding_compile"] for r in mine]
            out[agent]["steps_per_s_excluding_compile_median"] = statistics.median(excl)
            out[agent]["bare_updates_per_s_median"] = statistics.median(
                r["bare_updates_per_s"] for r in mine)
            out[agent]["loop_vs_bare_update_all"] = [r["loop_vs_bare_update"] for r in mine]
            out[agent]["loop_vs_bare_update_median_pair_all"] = [
                r["loop_vs_bare_update_median_pair"] for r in mine]
    if "eahrl" in out:
        for peer in ("sbx", "sb3"):
            if peer in out:
                ours, theirs = out["eahrl"], out[peer]
                out[f"eahrl_over_{peer}"] = ours["steps_per_s_median"] / theirs[
                    "steps_per_s_median"]
                out[f"eahrl_excluding_compile_over_{peer}"] = ours[
                    "steps_per_s_excluding_compile_median"] / theirs["steps_per_s_median"]
                # the same ratio per repeat: the agents of one repeat ran back to back
                out[f"eahrl_over_{peer}_per_repeat"] = [
                    a["steps_per_s"] / b["steps_per_s"]
                    for a, b in zip([r for r in runs if r["agent"] == "eahrl"],
                                    [r for r in runs if r["agent"] == peer], strict=False)]
    return out


def plot(json_path: str, figure: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(Path(json_path).read_text())
    fig, ax = plt.subplots(figsize=(6, 3.6))
    colors = {"eahrl": "tab:blue", "sbx": "tab:orange", "sb3": "tab:green",
              SAME_AS_PEERS: "tab:purple"}
    labels = {"eahrl": "eahrl, targets every 5 updates (paper)", "sbx": "SBX",
              "sb3": "Stable-Baselines3", SAME_AS_PEERS: "eahrl, targets every update"}
    seen = set()
    for r in data["runs"]:
        curve = r.get("training_curve") or []
        if not curve:
            continue
        steps, returns = zip(*curve, strict=True)
        label = None if r["agent"] in seen else labels[r["agent"]]
        seen.add(r["agent"])
        ax.plot(steps, returns, color=colors[r["agent"]], alpha=0.8, label=label)
    ax.axhline(-250, color="grey", ls=":", lw=1, label="-250 (swing-up threshold)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("training episode return\n(mean per 1000 steps)")
    ax.set_title(f"SAC on Pendulum-v1, seeds 0-{data['repeats'] - 1} (one run each)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    io = _eahrl_io()
    with io.atomic_path(figure) as tmp:
        fig.savefig(tmp, dpi=120, format=Path(figure).suffix.lstrip(".") or "png")
    print(f"wrote {figure}")


def table(json_path: str) -> str:
    """The README's markdown table of a result JSON: one row per run, then the ratios."""
    data = json.loads(Path(json_path).read_text())
    rows = ["| repeat (seed) | agent | steps/s (compile incl.) | without compile | loop / bare "
            "update | return (50 Gymnasium starts) | load before |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted(data["runs"], key=lambda r: (r["repeat"], r["agent"])):
        ours = "steps_per_s_excluding_compile" in r
        rows.append(
            f"| {r['repeat']} ({r.get('seed', 0)}) | {r['agent']} | {r['steps_per_s']:.0f} | "
            + (f"{r['steps_per_s_excluding_compile']:.0f} | {r['loop_vs_bare_update']:.0%} | "
               if ours else "— | — | ")
            + f"{r['final_return']:.1f} | {r['load_before']:.2f} |")
    s = data["summary"]
    lines = ["\n".join(rows), ""]
    for peer in ("sbx", "sb3"):
        if f"eahrl_over_{peer}" in s:
            per = ", ".join(f"{x:.2f}" for x in s[f"eahrl_over_{peer}_per_repeat"])
            lines.append(f"- eahrl / {peer}: {per} per repeat (median of the rates "
                         f"{s[f'eahrl_over_{peer}']:.2f} ×)")
    for agent in (*AGENTS, SAME_AS_PEERS):
        if agent in s:
            lines.append(f"- {agent}: mean return {s[agent]['final_return_mean']:.1f} over "
                         f"{s[agent]['runs']} seed(s)")
    if "parallel" in data:
        p = data["parallel"]
        lines.append(f"- {p['processes']} processes at once: {p['together_steps_per_s']:.0f} "
                     f"steps/s against {p['one_alone_steps_per_s']:.0f} alone "
                     f"({p['speedup']:.2f} ×)")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=1,
                        help="runs of each agent, in alternating order")
    parser.add_argument("--eahrl", default="eahrl", help="the eahrl executable")
    parser.add_argument("--agents", default=",".join(AGENTS),
                        help="comma-separated subset of eahrl,sbx,sb3")
    parser.add_argument("--parallel", type=int, default=0,
                        help="also time N eahrl runs at once against one alone")
    parser.add_argument("--parallel-steps", type=int, default=5000)
    parser.add_argument("--out", help="write the JSON here (rewritten after every run)")
    parser.add_argument("--plot", metavar="JSON", help="draw the training curves of a JSON")
    parser.add_argument("--figure", default="docs/figures/sac_pendulum_curve.png")
    parser.add_argument("--table", metavar="JSON", help="print the markdown table of a JSON")
    parser.add_argument("--only", choices=("sbx", "sb3"), help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.only:  # a child process: one peer alone
        print(json.dumps(run_peer(args.only, args.steps, args.seed)))
        return
    if args.plot:
        plot(args.plot, args.figure)
        return
    if args.table:
        print(table(args.table))
        return
    agents = [a for a in args.agents.split(",") if a]
    unknown = sorted(set(agents) - {*AGENTS, SAME_AS_PEERS})
    if unknown or args.steps < CURVE_EVERY or args.repeats < 1:
        raise SystemExit(f"bad arguments: agents {unknown or agents}, --steps >= "
                         f"{CURVE_EVERY}, --repeats >= 1")
    if set(agents) & {"sbx", "sb3"}:
        try:
            import sbx  # noqa: F401
            import stable_baselines3  # noqa: F401
        except ImportError:
            raise SystemExit("install sbx-rl and stable-baselines3 to run the peers") from None
    io = _eahrl_io()
    result = {"command": " ".join([Path(sys.executable).name, *sys.argv]),
              "steps": args.steps, "repeats": args.repeats, "cpus": os.cpu_count(),
              "load_average_start": os.getloadavg(), "runs": []}

    def save():
        result["summary"] = summarize(result["runs"])
        result["load_average_end"] = os.getloadavg()
        if args.out:
            io.write_json(args.out, result)

    for repeat in range(args.repeats):
        for agent in agents if repeat % 2 == 0 else agents[::-1]:
            row = run_one(agent, args.steps, args.eahrl, seed=repeat)
            row["repeat"] = repeat
            result["runs"].append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "training_curve"}),
                  file=sys.stderr)
            save()
    if args.parallel:
        result["parallel"] = parallel(args.eahrl, args.parallel_steps, args.parallel)
        print(json.dumps(result["parallel"]), file=sys.stderr)
        save()
    s = result["summary"]
    print(f"{'agent':8} {'steps/s':>9} {'eahrl x':>8} {'return':>8}   (medians of "
          f"{args.repeats} run(s), load {result['load_average_start'][0]:.1f} -> "
          f"{result['load_average_end'][0]:.1f})")
    for agent in agents:
        ratio = {"eahrl": 1.0, SAME_AS_PEERS: float("nan")}.get(
            agent, s.get(f"eahrl_over_{agent}", float("nan")))
        print(f"{agent:8} {s[agent]['steps_per_s_median']:9.0f} {ratio:8.2f} "
              f"{s[agent]['final_return_mean']:8.0f}")
    if "eahrl" in s:
        e = s["eahrl"]
        print(f"eahrl without compile {e['steps_per_s_excluding_compile_median']:.0f} steps/s; "
              f"bare update {e['bare_updates_per_s_median']:.0f}/s (timed between the loop's "
              f"chunks); loop/bare " + ", ".join(f"{x:.0%}" for x in e["loop_vs_bare_update_all"])
              + " (median chunk pair " + ", ".join(
                  f"{x:.0%}" for x in e["loop_vs_bare_update_median_pair_all"]) + ")")
    if args.parallel:
        p = result["parallel"]
        print(f"{p['processes']} processes at once: {p['together_steps_per_s']:.0f} steps/s "
              f"against {p['one_alone_steps_per_s']:.0f} alone ({p['speedup']:.2f}x; whole "
              f"processes {p['speedup_whole_process']:.2f}x)")


if __name__ == "__main__":
    main()
