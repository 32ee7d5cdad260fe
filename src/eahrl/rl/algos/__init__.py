"""The algorithms, as thin layers over the SAC core: each builds a :class:`Task` for the loop.

- :mod:`eahrl.rl.algos.sac_flat`: ``sac`` — the flat view in, speed and heading out, the
  mission reward; also the JAX pendulum.
- :mod:`eahrl.rl.algos.sac_her`: ``sac_her`` — goal-conditioned view, sparse goal reward and
  the hindsight buffer; also the point-goal toy task.
"""

from __future__ import annotations

ALGOS = ("sac", "sac_her")


def build_task(algo: str, scenario: str, eval_episodes: int = 200, eval_seed: int = 0,
               her_strategies: tuple[str, ...] = ("future",), n_sampled_goal: int = 4):
    """The task of ``algo`` on ``scenario`` (a preset, a TOML file, or a toy: pendulum,
    pointgoal)."""
    from eahrl.rl.algos import sac_flat, sac_her

    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r} (known: {', '.join(ALGOS)})")
    if scenario == "pendulum":
        if algo != "sac":
            raise ValueError("pendulum has no goals: use --algo sac")
        return sac_flat.pendulum_task(eval_episodes=min(eval_episodes, 50))
    if scenario == "pointgoal":
        her = sac_her.HERConfig(her_strategies, n_sampled_goal) if algo == "sac_her" else None
        return sac_her.point_goal_task(her=her, eval_episodes=eval_episodes)
    from eahrl.sim.scenarios import load_scenario

    loaded = load_scenario(scenario)
    if algo == "sac":
        return sac_flat.flat_task(loaded, eval_episodes=eval_episodes, eval_seed=eval_seed)
    return sac_her.her_task(loaded, sac_her.HERConfig(her_strategies, n_sampled_goal),
                            eval_episodes=eval_episodes, eval_seed=eval_seed)
