"""``eahrl bench train``: the training loop of any registered algorithm on the real task, against
the bare updates of its own networks, and what a run pays besides (checkpoints, evaluations).

    result = run_train_benchmark("eahrl", "train", n_envs=4, chunks=8)

One run measures, in one process:

- the loop: the algorithm's trainer built as ``eahrl train`` builds it (its config's
  defaults, one seed, no checkpoints or evaluations), its init and chunk compiled ahead (the
  compile seconds apart), then ``chunks`` chunks: environment steps per second and the
  updates each level really ran per second (none in the warm-ups);
- the bare updates of every level (the registry record's ``update_levels``): a jitted scan of
  updates of that level's networks, at its own batch and network size, on fixed random batches
  (:func:`eahrl.bench.updates.bare_update_program`); a block per level after every chunk, as many
  updates as the level runs per chunk once learning, so the loop and its ceiling see the same
  machine (a shared virtual machine's core speed drifts by 10-20 % within minutes);
- ``loop_vs_bare``: the seconds the bare updates would take for the loop's own update counts
  (each level's count over its bare rate, summed) over the loop's seconds: 1.0 means the loop
  costs no more than its updates, and it is defined the same way for one level or two;
- one checkpoint write of the trained state (:func:`eahrl.rl.checkpoint.save_checkpoint`, into
  a temporary folder) and one evaluation of ``eval_missions`` seeded missions (the trainer's
  own ``evaluate``, the driver's path: its compilation included, as the driver pays it);
- the 1-minute load average at the start and the end, the CPUs, JAX's version and backend.

Compile seconds come twice: wall time (``compile_s``: the loop's init and chunk compiled and
the init run) and what JAX itself reports spending on tracing, lowering and compiling or
loading from the persistent cache (``*_compile_s_jax``, :func:`compile_seconds`; summed over
threads, so above the wall time where the init compiles beside the chunk): for the loop,
inside the evaluation, and inside the timed chunks (0 unless something recompiles there).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import jax
import numpy as np

from eahrl.agents.algorithm import UpdateLevel
from eahrl.agents.registry import get_algorithm
from eahrl.bench.updates import bare_update_program
from eahrl.rl.cpu_threads import available_cores
from eahrl.rl.driver import LoopConfig
from eahrl.rl.programs import compile_seed_programs
from eahrl.rl.sac import SAC

COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                  "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")
"""What JAX reports of a compilation (the last includes a load from the persistent cache)."""


@contextlib.contextmanager
def compile_seconds():
    """Seconds JAX spends inside the block tracing, lowering and compiling (or loading from the
    persistent cache): a list whose one item grows as JAX reports them."""
    total = [0.0]

    def listen(event: str, duration: float, **kwargs) -> None:
        if event in COMPILE_EVENTS:
            total[0] += duration

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield total
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def chunk_updates(levels: Sequence[UpdateLevel], per_step: Mapping[str, float],
                  chunk_steps: int) -> dict[str, int]:
    """Updates each level runs in a chunk once learning: the size of its bare block."""
    return {lv.name: max(1, round(chunk_steps * per_step.get(lv.name, 1.0))) for lv in levels}


def mix_groups(levels: Sequence[UpdateLevel], per_step: Mapping[str, float], chunk_steps: int
               ) -> tuple[tuple[tuple[tuple[SAC, int], ...], int], ...] | None:
    """The levels' updates of one chunk as :func:`eahrl.bench.updates.bare_mix_program` runs them
    interleaved: (groups of (parts, repeats), blocks), in the loop's ratio of updates (eahrl:
    8 LLC updates to one HLC update; hac: one to one). None when the ratio is not whole."""
    rates = [per_step.get(lv.name, 1.0) for lv in levels]
    least = min(rates)
    repeats = [r / least for r in rates]
    if any(abs(r - round(r)) > 1e-9 for r in repeats):
        return None
    n_blocks = max(1, round(chunk_steps * least))
    return tuple((lv.parts, round(r)) for lv, r in zip(levels, repeats, strict=True)), n_blocks


def _network(sac: SAC, batch_size: int) -> dict:
    return {"head": "categorical" if sac.discrete else "gaussian", "obs_dim": sac.obs_dim,
            "actions": sac.n_actions or sac.action_dim, "hidden": list(sac.config.hidden),
            "batch_size": batch_size}


def _folder_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**20


def run_train_benchmark(algo: str, scenario: str = "train", n_envs: int = 4, chunks: int = 8,
                        chunk_steps: int = 1000, eval_missions: int = 500, seed: int = 0,
                        options: Mapping | None = None, sets: Sequence[str] = (),
                        progress: Callable[[str], None] | None = None) -> dict:
    """Loop vs bare updates, checkpoint and evaluation seconds of ``algo`` on ``scenario``
    (see the module docstring); ``options`` and ``sets`` as ``eahrl train`` takes them."""
    say = progress or (lambda line: None)
    if chunks < 1:
        raise ValueError(f"--chunks: must be at least 1, got {chunks}")
    algorithm = get_algorithm(algo)
    config = algorithm.build_config(options, list(sets))
    if algorithm.max_envs is not None and n_envs > algorithm.max_envs:
        raise ValueError(f"--n-envs: {algo} trains at most {algorithm.max_envs} "
                         f"environment(s) per seed, got {n_envs}")
    loop = LoopConfig(n_envs=n_envs, chunk_steps=chunk_steps, eval_episodes=max(eval_missions, 1))
    trainer = algorithm.make_trainer(config, scenario, loop)
    levels = algorithm.update_levels(trainer)
    per_step = algorithm.updates_per_vector_step(config)
    block = chunk_updates(levels, per_step, chunk_steps)

    load_start = os.getloadavg()[0]
    say(f"compiling the bare updates ({', '.join(lv.name for lv in levels)})")
    t0 = time.perf_counter()
    bare = {lv.name: bare_update_program(lv.parts, block[lv.name]) for lv in levels}
    bare_setup_s = time.perf_counter() - t0  # compiles, and runs one block to warm up

    say("compiling the training loop")
    keys = jax.random.PRNGKey(seed)[None]
    t0 = time.perf_counter()
    with compile_seconds() as jax_compile:
        init, chunk = compile_seed_programs(trainer, keys)  # the programs `eahrl train` runs
        state = jax.block_until_ready(init(keys))
    compile_s = time.perf_counter() - t0

    chunk_s: list[float] = []
    counts = {lv.name: [] for lv in levels}  # updates the loop ran per chunk
    bare_s = {lv.name: [] for lv in levels}  # seconds of each bare block, one per chunk
    chunks_compile_s = 0.0  # 0 unless something in the loop compiles after the first chunk
    for i in range(chunks):
        t0 = time.perf_counter()
        with compile_seconds() as compiled:
            state = jax.block_until_ready(chunk(state))
            sums = jax.device_get(state.chunk)  # the driver reads these after every chunk
        chunk_s.append(time.perf_counter() - t0)
        chunks_compile_s += compiled[0]
        for lv in levels:
            counts[lv.name].append(int(np.sum(getattr(sums, lv.counter))))
            bare_s[lv.name].append(bare[lv.name]())
        say(f"chunk {i + 1}/{chunks}: {chunk_steps * n_envs / chunk_s[-1]:,.0f} env steps/s")
    loop_s = float(np.sum(chunk_s))

    rate = {n: block[n] * len(s) / float(np.sum(s)) for n, s in bare_s.items()}
    bare_for_loop = sum(sum(counts[n]) / rate[n] for n in counts)
    per_chunk = [sum(counts[n][i] * bare_s[n][i] / block[n] for n in counts) / chunk_s[i]
                 for i in range(chunks)]
    level_rows = {}
    for lv in levels:
        n, done = lv.name, sum(counts[lv.name])
        level_rows[n] = {
            "networks": [_network(sac, size) for sac, size in lv.parts],
            "loop_updates": done, "loop_updates_per_s": done / loop_s,
            "bare_block_updates": block[n], "bare_updates_per_s": rate[n],
            "bare_updates_per_s_min_max": [block[n] / max(bare_s[n]), block[n] / min(bare_s[n])],
            "loop_vs_bare": done / loop_s / rate[n]}

    say("writing one checkpoint")
    from eahrl.rl.checkpoint import save_checkpoint

    with tempfile.TemporaryDirectory(prefix="eahrl-bench-") as tmp:
        folder = Path(tmp) / "checkpoints"
        t0 = time.perf_counter()
        save_checkpoint(folder, 1, state, {"fingerprint": "bench", "host": {}})
        checkpoint_s = time.perf_counter() - t0
        checkpoint_mb = _folder_mb(folder)
    evaluation_s = evaluation_compile_s = None
    if eval_missions:
        say(f"evaluating {eval_missions} missions")
        t0 = time.perf_counter()
        with compile_seconds() as compiled:
            trainer.evaluate(state, 0)
        evaluation_s, evaluation_compile_s = time.perf_counter() - t0, compiled[0]

    env_steps = chunks * chunk_steps * n_envs
    return {
        "algo": algo, "scenario": scenario, "n_envs": n_envs, "chunk_steps": chunk_steps,
        "chunks": chunks, "seed": seed, "env_steps": env_steps, "loop_s": loop_s,
        "env_steps_per_s": env_steps / loop_s,
        "updates_per_s": sum(sum(c) for c in counts.values()) / loop_s,
        "levels": level_rows,
        "bare_s_for_loop_mix": bare_for_loop, "loop_vs_bare": bare_for_loop / loop_s,
        "loop_vs_bare_median_chunk": float(np.median(per_chunk)),
        "chunk_s": chunk_s, "compile_s": compile_s, "compile_s_jax": jax_compile[0],
        "chunks_compile_s_jax": chunks_compile_s, "bare_setup_s": bare_setup_s,
        "checkpoint_s": checkpoint_s, "checkpoint_mb": checkpoint_mb,
        "eval_missions": eval_missions, "evaluation_s": evaluation_s,
        "evaluation_compile_s_jax": evaluation_compile_s,
        "load_average_start_end": [load_start, os.getloadavg()[0]],
        "cpu_count": os.cpu_count(), "cpu_threads": len(available_cores()),
        "jax_version": jax.__version__,
        "backend": jax.default_backend(), "device": str(jax.devices()[0].device_kind),
        "compile_cache": (jax.config.jax_compilation_cache_dir
                          if jax.config.jax_enable_compilation_cache else None),
    }


def summary_table(r: dict) -> str:
    """The human summary of `eahrl bench train`: one row per level, then the run's costs."""
    load = r["load_average_start_end"]
    lines = [f"{r['algo']} on {r['scenario']}: {r['chunks']} chunks x {r['chunk_steps']} steps "
             f"x {r['n_envs']} env(s), one seed; compile {r['compile_s']:.1f} s; load "
             f"{load[0]:.2f} -> {load[1]:.2f} on {r['cpu_count']} CPUs "
             f"({r.get('cpu_threads', '?')} for this process); jax {r['jax_version']} "
             f"{r['backend']}",
             f"{'level':<8}{'updates/s':>12}{'bare updates/s':>16}{'loop/bare':>11}"]
    for name, lv in r["levels"].items():
        lines.append(f"{name:<8}{lv['loop_updates_per_s']:>12,.0f}"
                     f"{lv['bare_updates_per_s']:>16,.0f}{lv['loop_vs_bare']:>11.2f}")
    evaluation = ("no evaluation" if r["evaluation_s"] is None
                  else f"{r['evaluation_s']:.1f} s per evaluation of {r['eval_missions']} "
                       f"missions ({r['evaluation_compile_s_jax']:.1f} s of it compiling)")
    lines += [f"{'all':<8}{r['updates_per_s']:>12,.0f}{'':>16}{r['loop_vs_bare']:>11.2f}"
              "   (bare seconds of the loop's updates / loop seconds)",
              f"{r['env_steps_per_s']:,.0f} env steps/s; {r['checkpoint_s']:.2f} s per checkpoint "
              f"({r['checkpoint_mb']:,.0f} MB); {evaluation}"]
    return "\n".join(lines)
