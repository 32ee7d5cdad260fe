"""What the training loop needs to know about a problem: a :class:`Task`.

A task bundles a single-environment ``reset``/``step`` (the simulator's signatures), how to
read the goal-free observation, the achieved goal and the current goal off a state
(``observe``), how the network input is built from an observation and a goal (``compose``,
identity for agents without goals), the reward function hindsight relabeling recomputes
with, the HER strategies (None: plain replay), and a host-side ``evaluate``. Optional hooks
(``store``, ``sample``) let a task keep and replay something other than the raw steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from eahrl.rl.buffer import HERConfig
from eahrl.rl.seed_axis import seed_cond
from eahrl.sim.batch import where_lanes


def identity_compose(obs: jax.Array, goal: jax.Array) -> jax.Array:
    return obs


@dataclass(frozen=True, eq=False)  # hashed by identity: a static argument of jitted code
class Task:
    name: str
    obs_dim: int
    """Width of the network input, ``compose(obs, goal)``."""
    action_dim: int
    max_episode_steps: int
    reset: Callable[[jax.Array], Any]
    step: Callable[[jax.Array, Any, jax.Array], tuple]
    observe: Callable[[Any], tuple[jax.Array, jax.Array, jax.Array]]
    """state -> (goal-free observation, achieved goal, current goal), unbatched."""
    compose: Callable[[jax.Array, jax.Array], jax.Array] = identity_compose
    """(observation, goal) -> network input; works on batches (leading axes)."""
    reward_fn: Callable[[jax.Array, jax.Array, Any], jax.Array] | None = None
    her: HERConfig | None = None
    evaluate: Callable[..., dict] | None = None
    """(sac, actor_params) -> dict of figures; runs on the host, may compile."""
    policy: Callable[..., Any] | None = None
    """(sac, actor_params) -> a deterministic :class:`~eahrl.policies.Policy` that flies
    missions (simulator tasks only)."""
    describe: dict | None = None
    """What identifies the task in checkpoints and summaries (scenario, reward, ...)."""
    store: Callable[..., Any] | None = None
    """(transition, state, next_state, info) -> the transition the buffer keeps, unbatched;
    for tasks whose learning problem is not the episode's (SAC + HER stores goal phases with
    the goal task's reward while the mission goes on). None: the step as it was."""
    sample: Callable[..., Any] | None = None
    """(buffer, key, batch_size) -> a :class:`~eahrl.rl.sac.Batch`; None: the buffer's own
    sampling with ``her``, ``reward_fn`` and ``compose``."""

    def autoreset(self, key: jax.Array, states, done: jax.Array):
        """Fresh episodes in the lanes that finished (lanes stacked on axis 0).

        The ``cond`` skips the resets on the steps where no lane finished (several seeds
        vmapped: no lane of any seed, :func:`~eahrl.rl.seed_axis.seed_cond`); a mission
        generation per lane and step would cost the simulator more than its step.
        """
        def fresh(_):
            new = jax.vmap(self.reset)(jax.random.split(key, done.shape[0]))
            return where_lanes(done, new, states)

        return seed_cond(jnp.any(done), fresh, lambda _: states, None)
