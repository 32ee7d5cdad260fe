"""A shipped agent against its ONNX export on seeded missions: actions and outcomes.

    .venv/bin/python benchmarks/onnx_agent_check.py --agent eahrl --scenario E1 --missions 50 \
        --out results/deploy/onnx_eahrl_E1.json

Exports the agent (``eahrl export-agent --format onnx``) into a temporary folder, timing it, then
flies each mission three ways through the Gymnasium env (``onboard=True``): the Python agent
(``eahrl.load_agent``), the ONNX agent on the Python agent's observations (the largest action
difference over the mission), and the ONNX agent flying the mission itself. The missions are
also flown by the batched rollout of ``eahrl evaluate``: each flight's outcome is compared with
its, and the Python agent's actions and return with its (the env steps one mission per call
and the rollout all of them in one scan; the two programs round apart, and the gap can grow
along a flight).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np

import eahrl
from eahrl import io
from eahrl.agents.deployed import fly_episode
from eahrl.agents.loading import load_pretrained
from eahrl.agents.onnx_export import export_onnx
from eahrl.rollout import rollout
from eahrl.sim.core import mission_key
from eahrl.sim.scenarios import load_scenario


def outcome(info) -> str:
    for name in ("is_success", "collision", "depleted"):
        if info[name]:
            return name
    return "other"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", default="eahrl")
    parser.add_argument("--scenario", default="E1")
    parser.add_argument("--missions", type=int, default=50)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    agent = eahrl.load_agent(args.agent, scenario=args.scenario)
    folder = Path(tempfile.mkdtemp()) / "onnx"
    start = time.perf_counter()
    export_onnx(agent, folder, scenario_name=args.scenario)
    export_s = time.perf_counter() - start
    spec = importlib.util.spec_from_file_location("run_agent", folder / "run_agent.py")
    runner = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(runner)
    onnx_agent = runner.OnnxAgent(folder)

    seeds = list(range(args.missions))
    policy, _ = load_pretrained(args.agent)
    keys = jax.numpy.stack([mission_key(s)[1] for s in seeds])
    _, infos = rollout(policy, load_scenario(args.scenario).to_params(), keys)
    env = gym.make("eahrl/SarDelivery-v0", scenario=args.scenario, onboard=True)
    rows_out, worst_replay = [], 0.0
    same_python, same_onnx, close_actions, return_gaps = 0, 0, 0, []
    for i, seed in enumerate(seeds):
        agent.reset()
        rows, actions, total, info = fly_episode(env, agent.act, seed)
        reference = np.asarray(infos["action"][:len(actions), i])
        gap = float(np.max(np.abs(actions - reference)))
        close_actions += gap <= 1e-4
        return_gaps.append(abs(total - float(np.sum(infos["reward"][:, i]))))
        onnx_agent.reset()
        replayed = np.stack([onnx_agent.act(r) for r in rows])
        worst_replay = max(worst_replay, float(np.max(np.abs(replayed - actions))))
        onnx_agent.reset()
        _, flown, onnx_total, onnx_info = fly_episode(
            env, lambda o: onnx_agent.act(o["onboard"]), seed)
        evaluate = ("is_success" if infos["is_success"][:, i].any() else
                    "collision" if infos["collision"][:, i].any() else
                    "depleted" if infos["depleted"][:, i].any() else "other")
        same_python += outcome(info) == evaluate
        same_onnx += outcome(onnx_info) == evaluate
        rows_out.append({"seed": seed, "evaluate": evaluate, "python": outcome(info),
                         "onnx": outcome(onnx_info), "steps": len(actions),
                         "onnx_steps": len(flown), "python_return": round(total, 4),
                         "onnx_return": round(onnx_total, 4),
                         "max_action_difference_python_vs_evaluate": gap})
    result = {
        "agent": args.agent, "scenario": args.scenario, "missions": len(seeds),
        "export_s": round(export_s, 1),
        "max_action_difference_onnx_vs_python": worst_replay,
        "python_actions_within_1e-4_of_evaluate": close_actions,
        "python_return_difference_to_evaluate": {
            "median": float(np.median(return_gaps)), "max": float(np.max(return_gaps))},
        "python_outcome_as_evaluate": same_python, "onnx_outcome_as_evaluate": same_onnx,
        "command": f"benchmarks/onnx_agent_check.py --agent {args.agent} --scenario "
                   f"{args.scenario} --missions {args.missions}",
        "missions_flown": rows_out,
    }
    io.write_json(args.out, result)
    print(json.dumps({k: v for k, v in result.items() if k != "missions_flown"}, indent=1))


if __name__ == "__main__":
    main()
