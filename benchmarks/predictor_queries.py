"""What one HLC decision's energy question costs: the Bi-LSTM asked directly vs its cruise table.

    python benchmarks/predictor_queries.py [--repeats 50]

Prints JSON: milliseconds per decision (9 candidates: to each and then to the station) for
``eahrl.battery.agent.battery_needed_wh`` at 8 fixed-point passes, and for the
``eahrl.battery.cruise_power`` table the agents use (plus the one-off time to build the table).
This is the measurement behind ``docs/hrl.md``'s "why a table".
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp


def per_call_ms(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile
    start = time.perf_counter()
    for _ in range(repeats):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - start) / repeats * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()

    from eahrl.battery import load_shipped
    from eahrl.battery.agent import battery_needed_wh, start_history
    from eahrl.battery.cruise_power import cruise_power
    from eahrl.sim.scenarios import load_scenario

    predictor = load_shipped("power-sim")
    params = load_scenario("train").to_params()
    history = start_history(predictor, jnp.zeros(2), 150.0, 0.1)
    targets = jnp.linspace(0.0, 300.0, 18).reshape(9, 2)
    after = jnp.full(9, 0.05)

    direct = jax.jit(lambda h, t: battery_needed_wh(predictor, h, jnp.zeros(2), t, jnp.zeros(2),
                                                    0.1, after, n_iter=8))
    started = time.perf_counter()
    table = cruise_power("lstm", params)
    build_s = time.perf_counter() - started
    lookup = jax.jit(lambda t: table.leg_energy_wh(jnp.zeros(2), t, 0.1, 10.0)
                     + table.leg_energy_wh(t, jnp.zeros(2), after, 10.0))
    print(json.dumps({
        "lstm_direct_ms_per_decision": per_call_ms(direct, history, targets,
                                                   repeats=args.repeats),
        "cruise_table_ms_per_decision": per_call_ms(lookup, targets, repeats=args.repeats),
        "cruise_table_build_s": build_s,
        "candidates": 9, "fixed_point_passes": 8, "device": str(jax.devices()[0]),
    }, indent=2))


if __name__ == "__main__":
    main()
