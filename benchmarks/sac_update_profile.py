"""Where one SAC update's time goes, in CPU time (robust to other jobs' load, unlike wall time).

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        .venv/bin/python benchmarks/sac_update_profile.py
    .venv/bin/python benchmarks/sac_update_profile.py --ops       # the update, op by op
    .venv/bin/python benchmarks/sac_update_profile.py --flags= \\
        --flags=--xla_cpu_experimental_ynn_fusion_type=            # XLA flags, A/B

``--ops`` traces 1,000 bare updates with ``jax.profiler`` and sums the time of each compiled
op per update, grouped by kind (library fusions such as YNNPACK's, plain dots, elementwise
fusions, copies, loops), with GFLOP/s for the matrix products. ``--flags`` runs the bare update
in a fresh process per set of XLA flags (they are read once per process), the sets taking turns
for ``--rounds`` rounds, and reports each set's median updates per second (wall time) and
whether its updated parameters are bit-identical to the first set's.

Compiles, in one process, (1) the bare update (paper sizes: batch 64, 256x256, Pendulum's
3 -> 1), (2) the full training loop (env step, replay write, sample, update) per step,
(3) 16 chained 64x256x256 matmuls (the forward/input-gradient matmuls an update holds) and
(4) the weight-gradient matmul x^T dy of two critics (contraction over the batch of 64), then
times them round-robin, best of many rounds, by process CPU time. On a machine shared with
other jobs wall time mostly measures the others; CPU time measures the program.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.rl.buffer import buffer_sample
from eahrl.rl.loop import TrainConfig, make_train
from eahrl.rl.sac import SACConfig
from eahrl.rl.toy_tasks import pendulum_task

N = 200  # units per timed call
MATMUL_FLOP = 2 * 64 * 256 * 256


def _scan(body, carry):
    return lambda c: jax.lax.scan(lambda c, _: (body(c), None), c, None, length=N)[0]


def _setup():
    """(trainer, a runner state whose buffer holds one chunk, a batch sampled from it)."""
    trainer = make_train(TrainConfig(sac=SACConfig(buffer_size=20_000, learning_starts=0),
                                     chunk_steps=N), pendulum_task())
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    state = jax.jit(trainer.run_chunk)(state)
    return trainer, state, buffer_sample(state.buffer, jax.random.PRNGKey(1), 64)


def _bare_program(trainer, state, batch, n_updates: int):
    """(compiled scan of n_updates bare updates on one batch, its arguments, compile seconds)."""
    keys = jax.random.split(jax.random.PRNGKey(2), n_updates)

    def bare(agent, keys):
        return jax.lax.scan(lambda a, k: (trainer.sac.update(a, batch, k)[0], None),
                            agent, keys)[0]

    lowered = jax.jit(bare).lower(state.agent, keys)
    t0 = time.perf_counter()
    compiled = lowered.compile()
    return compiled, (state.agent, keys), time.perf_counter() - t0


def _dot_flops(hlo: str) -> dict[str, float]:
    """FLOPs of every dot instruction of an HLO module (fused or not), by instruction name."""
    shapes = {name: [int(d) for d in dims.split(",") if d]
              for name, dims in re.findall(r"%(\S+) = f32\[([\d,]*)\]", hlo)}
    out = {}
    for m in re.finditer(r"%(\S+) = f32\[([\d,]*)\]\S* dot\(%([^,\s]+),[^)]*\)"
                         r".*?lhs_contracting_dims=\{(\d+)\}", hlo):
        k = shapes.get(m.group(3), [1] * (int(m.group(4)) + 1))[int(m.group(4))]
        out[m.group(1)] = 2.0 * float(np.prod([int(d) for d in m.group(2).split(",") if d])) * k
    return out


def op_profile(n_updates: int = 1000) -> None:
    f, args, _ = _bare_program(*_setup(), n_updates)
    jax.block_until_ready(f(*args))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            jax.block_until_ready(f(*args))
        events = json.load(gzip.open(next(Path(d).rglob("*.trace.json.gz"))))["traceEvents"]
    hlo = f.as_text()
    # the fusion computations' dots, credited to the fusion instruction that calls them
    calls = dict(re.findall(r"%(\S+) = \S+ fusion\(.*?calls=%(\S+?)[,\s]", hlo))
    bodies = {name: body for name, body in re.findall(r"\n%(\S+) \([^\n]*\{\n(.*?)\n\}", hlo,
                                                        re.S)}
    flops = _dot_flops(hlo)
    for fusion, comp in calls.items():
        inner = _dot_flops(bodies.get(comp, ""))
        if inner:
            flops[fusion] = sum(inner.values())
    per_op = collections.Counter()  # µs per update; "end: X" events are X's tail
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(("$", "ThunkExecutor", "Pjit")):
            per_op[e["name"].removeprefix("end: ")] += e["dur"] / n_updates
    kinds = collections.defaultdict(lambda: [0.0, 0.0, 0])  # µs, flops, ops
    for name, us in per_op.items():
        kind = re.sub(r"\.\d+$", "", name)
        kind = kind if kind in ("dot", "copy", "while", "cond") or "ynn" in kind or "xnn" in kind \
            else ("other fusion" if "fusion" in kind else "other")
        kinds[kind][0] += us
        kinds[kind][1] += flops.get(name, 0.0)
        kinds[kind][2] += 1
    total = sum(v[0] for v in kinds.values())
    print(f"one bare update, op by op (jax.profiler, {n_updates} updates; "
          f"{jax.devices()[0].platform}, load {os.getloadavg()[0]:.1f}): {total:.0f} µs")
    for kind, (us, fl, n) in sorted(kinds.items(), key=lambda kv: -kv[1][0]):
        rate = f"{fl / us / 1e3:6.1f} GFLOP/s" if fl else ""
        print(f"  {kind:14s} {us:7.1f} µs  {us / total:4.0%}  {n:3d} ops  {rate}")
    print("  largest ops:")
    for name, us in per_op.most_common(12):
        rate = f"  {flops[name] / us / 1e3:6.1f} GFLOP/s" if name in flops else ""
        print(f"    {name:28s} {us:7.1f} µs{rate}")


def _one_flag_run(n_updates: int) -> None:
    """Child of --flags: time the bare update under this process's XLA_FLAGS, print JSON."""
    f, args, compile_s = _bare_program(*_setup(), n_updates)
    out = jax.block_until_ready(f(*args))
    digest = hashlib.sha1(b"".join(np.asarray(x).tobytes()
                                   for x in jax.tree_util.tree_leaves(out))).hexdigest()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(3):
        jax.block_until_ready(f(*args))
    wall = time.perf_counter() - t0
    print(json.dumps({"updates_per_s": 3 * n_updates / wall,
                      "cores_busy": (time.process_time() - c0) / wall,
                      "compile_s": compile_s, "digest": digest}))


def flag_ab(flag_sets: list[str], rounds: int, n_updates: int = 1000) -> None:
    rows = {flags: [] for flags in flag_sets}  # one child's JSON per round
    for _ in range(rounds):
        for flags in flag_sets:
            env = dict(os.environ, XLA_FLAGS=flags)
            proc = subprocess.run([sys.executable, __file__, "--_one-flag-run", str(n_updates)],
                                  env=env, capture_output=True, text=True, check=False)
            if proc.returncode:
                raise SystemExit(f"XLA_FLAGS={flags!r}: {proc.stderr.strip().splitlines()[-1]}")
            rows[flags].append(json.loads(proc.stdout.strip().splitlines()[-1]))
    first = rows[flag_sets[0]][-1]["digest"]
    print(f"bare update under XLA flag sets, {rounds} alternating rounds, medians of "
          "updates/s (wall), CPU time / wall time, and compile time:")
    for flags in flag_sets:
        med = {k: np.median([r[k] for r in rows[flags]])
               for k in ("updates_per_s", "cores_busy", "compile_s")}
        same = "bit-identical" if rows[flags][-1]["digest"] == first else "DIFFERENT bits"
        print(f"  {med['updates_per_s']:6.0f}/s  {med['cores_busy']:4.2f} cores busy"
              f"  compile {med['compile_s']:4.2f} s  {same:14s}  XLA_FLAGS={flags!r}")


def main(rounds: int = 15) -> None:
    trainer, state, batch = _setup()
    bare = _bare_program(trainer, state, batch, N)[:2]

    x = jax.random.normal(jax.random.PRNGKey(3), (2, 64, 256))
    w = jax.random.normal(jax.random.PRNGKey(4), (256, 256)) * 0.06

    def dots(h):  # 16 dependent forward matmuls
        for _ in range(16):
            h = jnp.tanh(h @ w)
        return h

    def wgrad(c):  # two critics' dW = x^T dy, as the critic step computes them
        g = jnp.einsum("cbi,cbj->cij", x + c, x)
        return c + 1e-6 * g[0, 0, 0]

    progs = {
        "bare update": bare,
        "training loop step": (jax.jit(trainer.run_chunk).lower(state).compile(), (state,)),
        "16 fwd matmuls 64x256x256": (jax.jit(_scan(dots, x[0])).lower(x[0]).compile(),
                                      (x[0],)),
        "2 weight-grad matmuls": (jax.jit(_scan(wgrad, 0.0)).lower(0.0).compile(), (0.0,)),
    }
    best = dict.fromkeys(progs, np.inf)
    for f, args in progs.values():
        jax.block_until_ready(f(*args))
    load = os.getloadavg()[0]
    for _ in range(rounds):
        for name, (f, args) in progs.items():
            c0 = time.process_time()
            jax.block_until_ready(f(*args))
            best[name] = min(best[name], (time.process_time() - c0) / N)
    flops = {"16 fwd matmuls 64x256x256": 16 * MATMUL_FLOP, "2 weight-grad matmuls":
             2 * MATMUL_FLOP}
    print(f"CPU time per unit, best of {rounds} rounds (load {load:.1f} -> "
          f"{os.getloadavg()[0]:.1f}, {jax.devices()[0].platform})")
    for name, t in best.items():
        extra = f"  {flops[name] / t / 1e9:5.1f} GFLOP/s" if name in flops else ""
        print(f"  {name:28s} {1e3 * t:6.3f} ms  ({1 / t:5.0f}/s){extra}")
    print(f"  loop / bare update: {best['bare update'] / best['training loop step']:.0%}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ops", action="store_true", help="profile the bare update op by op")
    parser.add_argument("--flags", action="append", metavar="XLA_FLAGS",
                        help="an XLA_FLAGS value to compare the bare update under; repeat it, "
                             "written --flags=VALUE (--flags= for XLA's defaults)")
    parser.add_argument("--rounds", type=int, default=None,
                        help="timing rounds (default 15; 3 with --flags)")
    parser.add_argument("--_one-flag-run", type=int, default=None, help=argparse.SUPPRESS)
    a = parser.parse_args()
    if a._one_flag_run is not None:
        _one_flag_run(a._one_flag_run)
    elif a.ops:
        op_profile()
    elif a.flags:
        flag_ab(a.flags, a.rounds or 3)
    else:
        main(a.rounds or 15)
