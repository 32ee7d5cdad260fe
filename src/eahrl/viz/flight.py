"""Fly one mission and draw it: the figure `eahrl render`, `eahrl demo` and the report use.

Any :class:`~eahrl.policies.Policy` can fly. The dotted line on the map joins the planner's
waypoints for the planner, and the upper level's successive goals for a policy that exposes
them through ``Policy.upper_goal``.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from eahrl.policies import Policy


def upper_choices(policy: Policy, params, reset_key) -> np.ndarray:
    """The goals the upper level of ``policy`` chose while flying one mission, in order, as
    an [n, 2] m array that starts at the drone's start position.

    The goal is read off the policy state after every step through ``policy.upper_goal``; a
    new row is kept whenever it moves. Hierarchical policies act deterministically, so this is
    the mission ``rollout`` flies for the same reset key.
    """
    if policy.upper_goal is None:
        raise ValueError(f"policy {policy.name!r} exposes no upper goal (upper_goal is None)")
    from eahrl.sim.core import reset, step

    state = reset(reset_key, params)[1]
    ps = jax.jit(policy.init)(reset_key, state, params)
    act, advance = jax.jit(policy.act), jax.jit(step)
    goals = [np.asarray(state.position)]
    for t in range(int(params.max_steps)):
        key = jax.random.PRNGKey(t)
        action, ps = act(key, ps, state, params)
        goal = np.asarray(policy.upper_goal(ps))
        if not np.allclose(goal, goals[-1]):
            goals.append(goal)
        _, state, *_ = advance(key, state, action, params)
        if bool(state.done):
            break
    return np.stack(goals)


OUTCOME_WORDS = {"success": "success", "obstacle": "obstacle hit", "boundary": "left the area",
                 "depletion": "battery depleted", "timeout": "timeout"}
"""How a figure's title names each end of a mission (evaluation.END_CAUSES)."""


def fly_and_draw(scenario_name, seed: int, policy_name: str, out: Path,
                 policy: Policy | None = None) -> dict:
    """Fly mission `seed` of a scenario (a preset's name, a TOML file, or a
    :class:`~eahrl.sim.scenarios.Scenario`, e.g. a family's draw) and write its figure;
    return the mission's figures.

    ``policy`` (a Policy object, e.g. a loaded trained agent) flies when given, otherwise the
    named policy (``planner`` or ``random``). The dotted line joins the planner's waypoints
    for the planner, and the upper level's choices in order for a policy with ``upper_goal``.
    """
    from eahrl.evaluation import (
        END_CAUSES,
        check_mission_seeds,
        mission_keys,
        mission_outcomes,
        summarise,
    )
    from eahrl.policies import get_policy
    from eahrl.rollout import rollout
    from eahrl.sim.batch import batched_reset
    from eahrl.sim.scenarios import load_scenario
    from eahrl.viz.mission_plot import mission_figure, save_figure

    scenario = (load_scenario(scenario_name) if isinstance(scenario_name, str | Path)
                else scenario_name)
    params = scenario.to_params()
    if policy is not None:
        policy_name = policy.name
    else:
        policy = get_policy(policy_name)
    check_mission_seeds(seed, 1)
    keys = mission_keys(seed, 1)
    final, infos = rollout(policy, params, keys)
    first = jax.tree.map(lambda x: x[0], jax.jit(batched_reset)(keys, params)[1])
    last = jax.tree.map(lambda x: x[0], final)
    alive = ~np.concatenate([[False], np.asarray(infos["terminated"] | infos["truncated"])[:-1, 0]])
    alive = np.logical_and.accumulate(alive)
    path = np.vstack([np.asarray(first.position)[None], np.asarray(infos["position"])[alive, 0]])
    battery = np.concatenate([[float(first.battery_wh)], np.asarray(infos["battery_wh"])[alive, 0]])
    times = np.concatenate([[0.0], np.asarray(infos["time_s"])[alive, 0]])
    waypoints, waypoints_label, plan_fits = None, "planned path", None
    if policy_name == "planner":
        from eahrl.planner import plan_mission

        plan = plan_mission(first, params)
        waypoints, plan_fits = plan.waypoints, bool(plan.feasible)
    elif policy.upper_goal is not None:
        waypoints = upper_choices(policy, params, keys[0])
        waypoints_label = "upper level's goals, in order"
    outcomes = mission_outcomes(final, infos)
    summary = summarise(outcomes)
    outcome = OUTCOME_WORDS[END_CAUSES[int(outcomes["end"][0])]]
    title = (f"{scenario.name}, seed {seed}, {policy_name}: {outcome}; "
             f"{summary['mean_energy_wh']:.2f} Wh, {summary['mean_path_length_m']:.0f} m, "
             f"{summary['mean_mission_time_s']:.0f} s")
    save_figure(mission_figure(first, last, params, path, battery, times, waypoints, title,
                               waypoints_label=waypoints_label), out)
    summary.update(scenario=scenario.name, seed=seed, policy=policy_name, outcome=outcome,
                   figure=str(out))
    if plan_fits is not None:  # the planner says whether its plan fits the battery
        summary["plan_fits_battery"] = plan_fits
    return summary
