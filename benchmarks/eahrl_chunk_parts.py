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
Each compiles, runs two chunks past the warm-up and prints the median of three timed chunks.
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
from eahrl.experiments.protocol import get_budget
from eahrl.experiments.reproduce import make_unit_trainer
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


VARIANTS = {"full": type(BASE), "no_llc_update": NoLLCUpdate, "no_updates": NoUpdates,
            "no_decisions": NoDecisions, "taken_row": type(BASE)}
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


def main() -> None:
    for name in sys.argv[1:] or [*VARIANTS, "samples"]:
        cls = VARIANTS.get(name, type(BASE))
        fields = {f: getattr(BASE, f) for f in BASE.__dataclass_fields__}
        fields["config"] = replace(BASE.config, **SETTINGS.get(name, {}))
        trainer = cls(**fields)
        keys = jax.random.PRNGKey(0)[None]
        init, chunk = compile_seed_programs(trainer, keys)
        state = jax.block_until_ready(chunk(chunk(init(keys))))  # past the 1,000-step warm-up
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
