"""Trained agents acting from observations: the onboard vector, ``eahrl.load_agent`` through
``gymnasium.make``, the ONNX export and its runner without JAX, and the async vector env."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import eahrl
from eahrl.agents.deployed import fly_episode
from eahrl.agents.loading import load_pretrained
from eahrl.cli import app
from eahrl.rollout import rollout
from eahrl.sim.core import mission_key, reset
from eahrl.sim.onboard import ONBOARD_SIZE, onboard_vector, state_from_onboard
from eahrl.sim.scenarios import load_scenario

SEEDS = (0, 1, 2)
READ_BY_AGENTS = ("position", "speed", "heading", "battery_wh", "energy_wh", "served",
                  "goal_index", "targets", "target_mask", "payloads_kg", "obstacles",
                  "obstacle_mask", "station", "wind_steady", "recharge_count")


@pytest.mark.parametrize("scenario", ["E1", "windy"])
def test_onboard_round_trip_keeps_what_agents_read(scenario):
    params = load_scenario(scenario).to_params()
    _, state = reset(jax.random.PRNGKey(7), params)
    vector = onboard_vector(state)
    assert vector.shape == (ONBOARD_SIZE,) and vector.dtype == np.float32
    back = state_from_onboard(vector)
    for name in READ_BY_AGENTS:
        np.testing.assert_array_equal(np.asarray(getattr(back, name)),
                                      np.asarray(getattr(state, name)), err_msg=name)
    same = jax.tree_util.tree_map(lambda a, b: (a.shape, a.dtype) == (b.shape, b.dtype),
                                  state, back)
    assert all(jax.tree_util.tree_leaves(same))  # the same compiled programs serve both


def test_agent_flies_the_missions_of_evaluate():
    """load_agent through gymnasium.make flies the missions of the batched rollout that
    `eahrl evaluate` runs: the same outcomes, returns within 1e-3, and the same actions to
    1e-4 over the first steps. The env steps one mission per call and the rollout all of them
    in one scan; the programs round apart in the last bits, and along a flight the gap can
    grow (benchmarks/onnx_agent_check.py measures it over 50 missions)."""
    agent = eahrl.load_agent("eahrl", scenario="E1")
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1", onboard=True)
    policy, _ = load_pretrained("eahrl")
    keys = jax.numpy.stack([mission_key(s)[1] for s in SEEDS])
    _, infos = rollout(policy, load_scenario("E1").to_params(), keys)
    for i, seed in enumerate(SEEDS):
        agent.reset()
        _, actions, total, info = fly_episode(env, agent.act, seed)
        reference = np.asarray(infos["action"][:len(actions), i])
        np.testing.assert_allclose(actions[:10], reference[:10], atol=1e-4)
        assert total == pytest.approx(float(np.sum(infos["reward"][:, i])), abs=1e-3)
        assert info["is_success"] == bool(infos["is_success"][:, i].any())


def test_pure_pair_matches_act_and_leaves_its_input():
    agent = eahrl.load_agent("eahrl-governor", scenario="E2")
    env = gym.make("eahrl/SarDelivery-v0", scenario="E2", onboard=True)
    obs, _ = env.reset(seed=4)
    agent.reset()
    state = agent.initial_state(obs)
    before = jax.tree_util.tree_map(np.array, state)
    for _ in range(5):
        action, state_next = agent.step(state, obs)
        np.testing.assert_array_equal(action, agent.act(obs))
        jax.tree_util.tree_map(np.testing.assert_array_equal, before,
                               jax.tree_util.tree_map(np.array, state))
        state = state_next
        before = jax.tree_util.tree_map(np.array, state)
        obs, *_ = env.step(action)


def test_agent_refuses_what_it_cannot_act_on():
    agent = eahrl.load_agent("eahrl", scenario="E1")
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1")
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="onboard=True"):
        agent.act(obs)
    with pytest.raises(ValueError, match=r"expected shape \(292,\)"):
        agent.act(np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.full(ONBOARD_SIZE, np.nan, np.float32))
    with pytest.raises(ValueError, match="no agent"):
        eahrl.load_agent("no-such-agent")


# ---------------------------------------------------------------------------------------------
# ONNX: one export (about half a minute to convert) serves the tests below.
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def onnx_export(tmp_path_factory):
    pytest.importorskip("jax2onnx")
    pytest.importorskip("onnxruntime")
    out = tmp_path_factory.mktemp("onnx") / "eahrl-onnx"
    result = CliRunner().invoke(app, ["export-agent", "--pretrained", "eahrl", "--format",
                                      "onnx", "--scenario", "E1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def _runner(folder: Path):
    sys.path.insert(0, str(folder))
    try:
        from run_agent import OnnxAgent
    finally:
        sys.path.remove(str(folder))
        sys.modules.pop("run_agent", None)
    return OnnxAgent(folder)


def test_onnx_export_writes_the_folder(onnx_export):
    names = sorted(p.name for p in onnx_export.iterdir())
    assert names == ["act.onnx", "agent.json", "init.onnx", "run_agent.py"]
    meta = json.loads((onnx_export / "agent.json").read_text())
    assert meta["onboard_size"] == ONBOARD_SIZE and meta["scenario"] == "E1"
    assert meta["agent_config"]["name"] == "eahrl"


def test_onnx_agent_matches_and_completes_the_missions(onnx_export):
    """Within 1e-4 of the JAX agent at every step of flown missions, and the ONNX agent,
    flying them itself, ends them as the JAX agent does."""
    onnx_agent = _runner(onnx_export)
    agent = eahrl.load_agent("eahrl", scenario="E1")
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1", onboard=True)
    for seed in SEEDS:
        agent.reset()
        rows, actions, _, info = fly_episode(env, agent.act, seed)
        assert info["is_success"]
        onnx_agent.reset()
        replayed = np.stack([onnx_agent.act(row) for row in rows])
        np.testing.assert_allclose(replayed, actions, atol=1e-4)
        onnx_agent.reset()
        _, flown, _, onnx_info = fly_episode(env, lambda obs: onnx_agent.act(obs["onboard"]), seed)
        assert onnx_info["is_success"] and len(flown) == len(actions)


BLOCKED = textwrap.dedent("""
    import runpy, sys
    for name in ("jax", "jaxlib", "eahrl", "flax"):
        sys.modules[name] = None  # any import of them fails
    sys.argv = sys.argv[1:]
    runpy.run_path(sys.argv[0], run_name="__main__")
""")


def test_runner_needs_neither_jax_nor_eahrl(onnx_export, tmp_path):
    agent = eahrl.load_agent("eahrl", scenario="E1")
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1", onboard=True)
    rows, actions, _, _ = fly_episode(env, agent.act, 3)
    np.savez(tmp_path / "mission.npz", onboard=rows, actions=actions)
    command = [sys.executable, "-c", BLOCKED, str(onnx_export / "run_agent.py"),
               str(onnx_export), str(tmp_path / "mission.npz"), "--check", "--atol", "1e-4"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["match"] and report["steps"] == len(actions)
    # and it fails when the recorded actions are not the agent's
    np.savez(tmp_path / "other.npz", onboard=rows, actions=actions + 0.01)
    command[-4] = str(tmp_path / "other.npz")
    assert subprocess.run(command, capture_output=True, timeout=120).returncode == 1


def test_export_onnx_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    result = CliRunner().invoke(app, ["export-agent", "--pretrained", "eahrl", "--format",
                                      "onnx", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "not an ONNX export" in result.output
    assert (tmp_path / "notes.txt").read_text() == "mine"
    result = CliRunner().invoke(app, ["export-agent", "--pretrained", "eahrl", "--format",
                                      "tflite"])
    assert result.exit_code == 2 and "--format" in result.output


@pytest.mark.slow
def test_runner_in_a_fresh_venv_with_only_numpy_and_onnxruntime(onnx_export, tmp_path):
    """A venv that holds numpy and onnxruntime and nothing else (needs the package index)."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = subprocess.run([venv / "bin" / "pip", "install", "-q", "numpy", "onnxruntime"],
                         capture_output=True, text=True, timeout=600)
    if pip.returncode != 0:
        pytest.skip(f"no package index: {pip.stderr.strip().splitlines()[-1:]}")
    listed = subprocess.run([venv / "bin" / "pip", "list"], capture_output=True, text=True)
    assert "jax" not in listed.stdout.lower() and "eahrl" not in listed.stdout.lower()
    agent = eahrl.load_agent("eahrl", scenario="E1")
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1", onboard=True)
    rows, actions, _, _ = fly_episode(env, agent.act, 5)
    np.savez(tmp_path / "mission.npz", onboard=rows, actions=actions)
    done = subprocess.run([venv / "bin" / "python", onnx_export / "run_agent.py", onnx_export,
                           tmp_path / "mission.npz", "--check", "--atol", "1e-4"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1])["match"]


# ---------------------------------------------------------------------------------------------
# Gymnasium's async vector env: forked workers, in a fresh interpreter (this one runs JAX).
# ---------------------------------------------------------------------------------------------

ASYNC = textwrap.dedent("""
    import gymnasium as gym, json, sys, time
    import eahrl

    def main():
        out = {}
        for env_id in ("eahrl/SarDelivery-v0", "eahrl/SarDeliveryGoal-v0"):
            start = time.perf_counter()
            envs = gym.make_vec(env_id, 4, vectorization_mode="async")
            envs.reset(seed=0)
            envs.action_space.seed(0)
            started = time.perf_counter() - start
            for _ in range(100):
                envs.step(envs.action_space.sample())
            out[env_id] = started
            envs.close()
        print(json.dumps(out))

    if __name__ == "__main__":
        main()
""")


def test_async_vector_env_steps_with_default_arguments(tmp_path):
    script = tmp_path / "async_envs.py"
    script.write_text(ASYNC)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert set(json.loads(done.stdout.strip().splitlines()[-1])) == {
        "eahrl/SarDelivery-v0", "eahrl/SarDeliveryGoal-v0"}


def test_fork_after_jax_is_refused_not_hung(tmp_path):
    """A worker forked from a process whose backend runs says why and exits at once."""
    script = tmp_path / "forked.py"
    script.write_text(textwrap.dedent("""
        import gymnasium as gym, jax.numpy as jnp
        import eahrl
        if __name__ == "__main__":
            jnp.ones(2).block_until_ready()
            envs = gym.make_vec("eahrl/SarDelivery-v0", 2, vectorization_mode="async")
            envs.reset(seed=0)
    """))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode != 0
    assert "vector_kwargs={'context': 'forkserver'}" in done.stderr


def test_importing_and_making_envs_starts_no_backend():
    code = textwrap.dedent("""
        import gymnasium as gym
        import eahrl
        from jax._src import xla_bridge
        for env_id in ("eahrl/SarDelivery-v0", "eahrl/SarDeliveryGoal-v0"):
            gym.make(env_id, scenario="windy").close()
        assert not xla_bridge.backends_are_initialized()
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


def test_a_training_run_acts_from_observations(finished_tiny_run):
    """A run directory (`eahrl train --out`) loads as an agent too; its actions are the
    run's policy on the same state."""
    agent = eahrl.load_agent(finished_tiny_run, scenario="E1")
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1", onboard=True)
    obs, _ = env.reset(seed=2)
    agent.reset()
    action = agent.act(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    policy = agent.policy
    state = env.unwrapped.state
    ps = jax.jit(policy.init)(jax.random.PRNGKey(0), state, agent.params)
    expected, _ = jax.jit(policy.act)(jax.random.PRNGKey(0), ps, state, agent.params)
    np.testing.assert_allclose(action, np.asarray(expected), atol=1e-6)
    with pytest.raises(ValueError, match="fly_with"):
        eahrl.load_agent(finished_tiny_run, fly_with=("governor=true",))


def test_export_without_the_converter_says_what_to_install(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "jax2onnx", None)  # the import fails
    result = CliRunner().invoke(app, ["export-agent", "--pretrained", "eahrl", "--format",
                                      "onnx", "--scenario", "E1", "--out",
                                      str(tmp_path / "x")])
    assert result.exit_code == 2
    assert 'pip install "eahrl[onnx]"' in result.output
    assert not (tmp_path / "x").exists()
