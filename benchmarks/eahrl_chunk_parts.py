"""Where an eahrl training chunk of the paper budget goes, by taking parts out (docs/rl.md,
"One core per unit"):

    taskset -c 0 .venv/bin/python benchmarks/eahrl_chunk_parts.py full no_updates &
    taskset -c 1 .venv/bin/python benchmarks/eahrl_chunk_parts.py no_llc_update no_decisions

The trainer is the paper budget's unit (`make_unit_trainer("eahrl", paper)`: 4 lanes,
1,000-step chunks, 1,000,000-transition buffer). Variants, each a subclass that replaces
methods by no-ops (so the chunks that follow are no longer training; only their seconds mean
anything): ``full``; ``no_llc_update`` (the LLC's sample and update); ``no_updates`` (those and
the HLC's); ``no_decisions`` (no updates, and the HLC's next decisions replaced by zeros);
``taken_row``: the whole chunk with ``hlc_critic_taken_row=true`` (a training chunk too).
Each compiles and prints the median of three timed chunks.
``fixed_llc_batch``: the LLC updates on one fixed random batch instead of its replay samples;
``only_updates``: no simulator or decisions, both levels' samples and updates in the loop's
program; ``bare`` times the chunk's updates alone (interleaved, on fixed batches), and
``bare_llc`` the LLC's alone. Every variant starts from the state after two chunks of the
real trainer (both buffers hold data) and runs one untimed chunk of its own first.
``block_ordered`` (a probe, not the algorithm): each block's 8 environment steps first, on the
block's first weights, then its 8 LLC updates back to back, then the HLC's.
``samples`` times a scan of 1,000 of the LLC's replay samples alone (`sample_llc` with HER,
from the buffer after those two chunks, every field of each batch summed so that XLA prunes
nothing).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.agents.goal_conditioned import sample_llc
from eahrl.agents.registry import get_algorithm
from eahrl.experiments.protocol import get_budget
from eahrl.experiments.reproduce import make_unit_trainer
from eahrl.experiments.train_bench import mix_groups, update_levels
from eahrl.rl.bench import bare_mix_program, bare_update_program, random_batch
from eahrl.rl.programs import compile_seed_programs

BASE = make_unit_trainer("eahrl", get_budget("paper"))
ZERO = jnp.float32(0.0)


class NoLLCUpdate(type(BASE)):
    def _llc_update(self, agent, buffer, key):
        return agent, {"losses/qf_loss": ZERO, "losses/actor_loss": ZERO, "losses/alpha": ZERO}


class NoUpdates(NoLLCUpdate):
    def _periodic_update(self, rs, key, due):
        return rs


class NoDecisions(NoUpdates):
    def _next_decisions(self, keys, envs, ended, parts, explore):
        def decide_all(_):
            return jax.vmap(lambda k, e: self._decide(k, e, *parts, explore=explore))(keys,
                                                                                      envs)
        return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                      jax.eval_shape(decide_all, None))


LLC_BATCH = random_batch(BASE.agents.llc, BASE.config.llc.batch_size, jax.random.PRNGKey(7))


class FixedLLCBatch(type(BASE)):
    def _llc_update(self, agent, buffer, key):
        return self.agents.llc.update(agent, LLC_BATCH, jax.random.fold_in(key, 1))


def _zeros_like_output(fn, *args):
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                  jax.eval_shape(fn, *args))


class OnlyUpdates(type(BASE)):
    """The lanes stand still (no simulator, no decisions): what is left is the buffers' writes
    and both levels' samples and updates, in the loop's own program."""
    def _lane_advance(self, lane, key, llc_actor, explore_llc):
        return _zeros_like_output(super()._lane_advance, lane, key, llc_actor, explore_llc)

    def _next_decisions(self, keys, envs, ended, parts, explore):
        return _zeros_like_output(super()._next_decisions, keys, envs, ended, parts, explore)


class BlockOrdered(type(BASE)):
    """Not the algorithm, a probe of the order of work: each fast block takes its 8
    environment steps on the block's first LLC weights, then runs the 8 LLC updates back to
    back (SB3's ``train_freq=8, gradient_steps=8``), then the HLC's. The gated steps outside
    the blocks skip the LLC update."""
    def _llc_update(self, agent, buffer, key):
        return agent, {"losses/qf_loss": ZERO, "losses/actor_loss": ZERO, "losses/alpha": ZERO}

    def _fast_block(self, rs):
        rs, keys = jax.lax.scan(lambda rs, _: self._advance(rs, learning=True), rs, None,
                                length=self.fast_block_steps)

        def update(agent, key):
            return type(BASE)._llc_update(self, agent, rs.llc_buffer, key)[0], None

        llc, _ = jax.lax.scan(update, rs.llc, keys)
        return self._periodic_update(rs.replace(llc=llc), keys[-1], due=True)


VARIANTS = {"full": type(BASE), "no_llc_update": NoLLCUpdate, "no_updates": NoUpdates,
            "no_decisions": NoDecisions, "taken_row": type(BASE),
            "fixed_llc_batch": FixedLLCBatch, "only_updates": OnlyUpdates,
            "block_ordered": BlockOrdered}
SETTINGS = {"taken_row": {"hlc_critic_taken_row": True}}


def samples_program(state):
    """A jitted scan of 1,000 LLC samples from the (one seed's) buffer of ``state``."""
    buffer = jax.tree_util.tree_map(lambda x: x[0], state.llc_buffer)
    cfg = BASE.config

    def body(total, key):
        batch = sample_llc(buffer, key, cfg.llc.batch_size, BASE.her, BASE.reward_fn,
                           BASE.params)
        leaves = jax.tree_util.tree_leaves(batch)
        return total + sum(jnp.sum(x.astype(jnp.float32)) for x in leaves), None

    run = jax.jit(lambda key: jax.lax.scan(body, 0.0, jax.random.split(key, 1000))[0])
    jax.block_until_ready(run(jax.random.PRNGKey(3)))
    return lambda i: run(jax.random.PRNGKey(4 + i))


def bare_chunk():
    """The bare updates of one chunk past the warm-up (1,000 LLC and 125 HLC updates,
    interleaved as the loop runs them, on fixed batches), for reference."""
    levels = update_levels(BASE)
    per_step = get_algorithm("eahrl").updates_per_vector_step(BASE.config)
    groups, n_blocks = mix_groups(levels, per_step, BASE.loop.chunk_steps)
    return bare_mix_program(groups, n_blocks)


def bare_llc():
    """The bare LLC updates of one chunk alone (1,000 on a fixed batch)."""
    return bare_update_program(update_levels(BASE)[0].parts, BASE.loop.chunk_steps)


def main() -> None:
    warm = None  # the state after two chunks of the full trainer, shared by every variant
    for name in sys.argv[1:] or [*VARIANTS, "samples", "bare", "bare_llc"]:
        if name in ("bare", "bare_llc"):
            timer = bare_chunk() if name == "bare" else bare_llc()
            seconds = [timer() for _ in range(3)]
            print(f"{name}: median {np.median(seconds):.3f} s per chunk's updates "
                  f"({', '.join(f'{s:.2f}' for s in seconds)})", flush=True)
            continue
        keys = jax.random.PRNGKey(0)[None]
        if warm is None:  # past the 1,000-step warm-up, with real data in both buffers
            init, chunk = compile_seed_programs(BASE, keys)
            warm = jax.block_until_ready(chunk(chunk(init(keys))))
        cls = VARIANTS.get(name, type(BASE))
        fields = {f: getattr(BASE, f) for f in BASE.__dataclass_fields__}
        fields["config"] = replace(BASE.config, **SETTINGS.get(name, {}))
        trainer = cls(**fields)
        _, chunk = compile_seed_programs(trainer, keys)
        # the chunk donates its input, so each variant starts from a copy of the warm state
        state = jax.block_until_ready(chunk(jax.tree_util.tree_map(jnp.copy, warm)))
        timed = samples_program(state) if name == "samples" else None
        seconds = []
        for i in range(3):
            t0 = time.perf_counter()
            if timed is None:
                state = jax.block_until_ready(chunk(state))
            else:
                jax.block_until_ready(timed(i))
            seconds.append(time.perf_counter() - t0)
        unit = "per 1,000 samples" if timed is not None else "per chunk"
        print(f"{name}: median {np.median(seconds):.3f} s {unit} "
              f"({', '.join(f'{s:.2f}' for s in seconds)})", flush=True)


if __name__ == "__main__":
    main()
