"""The update-bound limit of a reproduction: the seconds its gradient updates alone take.

    updates = unit_updates(steps, warmup_env_steps, updates_per_env_step)   # one training
    seconds = update_seconds(updates, bare_updates_per_s)                     # at one core
    figures = update_bound(sum_of_seconds, cores, wall_s)                      # over the cores

Every training pays for its updates; the bare update rate (the jitted updates of a level's
networks on fixed batches, no environment, buffer or policy step: :mod:`eahrl.bench.updates`)
is the most any loop can run them at. The updates of all trainings at that rate, divided by
the cores that run them, is the least wall time any layout of the work can take on the
machine; a wall time over it is the efficiency (1.0: the reproduction costs only its
updates). `eahrl reproduce --dry-run` projects it from `eahrl bench train` figures, the
report measures it (``OUT/bare_updates.json``).
"""

from __future__ import annotations


def unit_updates(steps: float, warmup_env_steps: int,
                 updates_per_env_step: dict[str, float]) -> dict[str, float]:
    """Gradient updates of each level in a training of ``steps`` environment steps (all
    lanes): none in the warm-up, then the algorithm's rate per environment step."""
    learning = max(0.0, steps - warmup_env_steps)
    return {level: learning * rate for level, rate in updates_per_env_step.items()}


def update_seconds(updates: dict[str, float], bare_updates_per_s: dict[str, float] | None
                   ) -> float | None:
    """Seconds of ``updates`` at the bare rates (None without a rate for every level)."""
    if bare_updates_per_s is None or any(lv not in bare_updates_per_s for lv in updates):
        return None
    return sum(n / bare_updates_per_s[lv] for lv, n in updates.items())


def update_bound(update_s: float | None, cores: int, wall_s: float | None) -> dict:
    """The limit (``update_s`` at one core, over ``cores``) and ``wall_s``'s efficiency
    against it (None where a figure is missing)."""
    if update_s is None:
        return {"update_cpu_s": None, "update_bound_s": None, "efficiency": None}
    bound = update_s / max(1, cores)
    return {"update_cpu_s": update_s, "update_bound_s": bound,
            "efficiency": bound / wall_s if wall_s else None}


def format_update_bound(figures: dict, cores: int, wall_name: str, which: str) -> str:
    """One line: the updates' seconds at one core, the limit over ``cores``, and the wall
    time (``wall_name``) against it, the ``which`` efficiency (projected, measured)."""
    bound, efficiency = figures["update_bound_s"], figures["efficiency"]
    ratio = "" if efficiency is None else (f"; the {wall_name} is {1 / efficiency:.2f} x it "
                                           f"({which} efficiency {efficiency:.2f})")
    return (f"update-bound limit: the training updates alone take "
            f"{figures['update_cpu_s']:,.0f} s at one core at the bare update rates, over "
            f"{cores} core(s) {bound:,.0f} s ({bound / 3600:.1f} h){ratio}")
