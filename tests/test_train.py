"""The training loop: seeds by vmap, exact resume after SIGKILL, refused checkpoints, the CLI."""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

from eahrl.agents.registry import get_algorithm
from eahrl.cli import app
from eahrl.rl.driver import LoopConfig, RunSpec, run_training
from eahrl.rl.loop import SingleLevelConfig, make_train
from eahrl.rl.programs import compile_seed_programs
from eahrl.rl.sac import SACConfig
from eahrl.rl.seed_axis import over_seeds
from eahrl.rl.toy_tasks import pendulum_task

SMALL = SACConfig(hidden=(16, 16), buffer_size=2000, batch_size=16, learning_starts=50)


@pytest.fixture(scope="module")
def small_loop():
    """The SMALL trainer on the pendulum and its whole two-chunk run as one jitted program,
    shared: that program is one of the largest compilations here."""
    trainer = make_train(SingleLevelConfig(SMALL), pendulum_task(), LoopConfig(chunk_steps=100))
    return trainer, jax.jit(lambda k: trainer.train(k, 2))


# the learning tier's: the two-seed program is vmapped whole training, one of the largest
# compilations of the suite; vmapped as the driver's program is (eahrl.rl.seed_axis)
@pytest.mark.learning
def test_two_vmapped_seeds_match_two_single_seed_runs(small_loop):
    trainer, single = small_loop
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    both = jax.jit(over_seeds(lambda k: trainer.train(k, 2)))(keys)
    for i in range(2):
        alone = single(keys[i])
        assert int(alone.steps) == 200 and int(alone.agent.n_updates) == 151
        jax.tree_util.tree_map(
            lambda a, b, i=i: np.testing.assert_allclose(a[i], b, rtol=2e-4, atol=2e-5),
            both.agent, alone.agent)
        np.testing.assert_allclose(both.buffer.data.reward[i], alone.buffer.data.reward,
                                   rtol=2e-4, atol=2e-5)


def test_compiled_seed_programs_run_the_training_loop(small_loop):
    # the drivers' programs (init compiled on a second thread, the chunk from abstract shapes)
    # against the loop run as one jitted program (bit-identical with jaxlib 0.10.2 on CPU;
    # compared within float tolerance, as another XLA may fuse the two programs differently)
    trainer, single = small_loop
    keys = jnp.stack([jax.random.PRNGKey(3)])
    init, chunk = compile_seed_programs(trainer, keys)
    state = chunk(chunk(init(keys)))
    whole = single(keys[0])
    assert int(state.steps[0]) == 200
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a[0], b, rtol=1e-5, atol=1e-6),
                           (state.agent, state.buffer, state.key), (whole.agent, whole.buffer,
                                                                     whole.key))


# a whole training run of a mission agent, metrics and evaluation included: the learning tier's
@pytest.mark.parametrize("algo", [pytest.param("sac_her", marks=pytest.mark.learning),
                                  pytest.param("sac", marks=pytest.mark.slow)])
def test_sim_tasks_train_and_evaluate(tmp_path, algo):
    algorithm = get_algorithm(algo)
    options = {"hidden": "16", "buffer_size": 1000, "batch_size": 8, "learning_starts": 20}
    if algo == "sac_her":
        options["her_strategy"] = "future,failure"
    config = algorithm.build_config(options)
    trainer = algorithm.make_trainer(config, "train", LoopConfig(n_envs=2, chunk_steps=40,
                                                                 eval_episodes=3))
    # two chunks: 160 environment steps of 2 lanes in chunks of 40 vector steps
    spec = RunSpec(total_steps=160, seeds=(0,), eval_at=(), checkpoint_every=0)
    summary = run_training(trainer, spec, tmp_path / algo)
    final = summary["per_seed"]["0"]["final"]
    assert final["episodes"] == 3 and 0.0 <= final["success_rate"] <= 1.0
    assert final["policy"] == algo
    rows = (tmp_path / algo / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("chunk,seed,global_step")


def _cli(*args, env):
    return [sys.executable, "-c", "from eahrl.cli import main; main()", *args]


TRAIN_ARGS = ("train", "--algo", "sac", "--scenario", "pendulum", "--steps", "3000",
              "--hidden", "16,16", "--buffer-size", "4000", "--chunk-steps", "250",
              "--checkpoint-every", "2", "--eval-episodes", "3", "--eval-at", "5,10",
              "--quiet")


def test_resume_without_checkpoint_is_refused(tmp_path):
    # in this process: the refusal comes before any compilation; tests/test_run_safety.py
    # checks the one-line errors of a real `eahrl train` process
    result = CliRunner().invoke(app, [*TRAIN_ARGS, "--resume", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert result.stderr.strip() == (f"error: --resume {tmp_path}: holds no run to continue "
                                     f"(no checkpoint); start it with --out {tmp_path}, without "
                                     "--resume")
    assert result.stdout == ""


def test_sac_benchmark_reports_throughput_bare_update_and_curve():
    from eahrl.bench.sac import run_sac_benchmark

    r = run_sac_benchmark("pendulum", steps=200, chunk_steps=100, sac=SMALL)
    assert r["steps"] == 200 and r["steps_per_s"] > 0
    # compilation is inside the first figure only, so excluding it can only be faster
    assert r["steps_per_s_excluding_compile"] > r["steps_per_s"]
    # the bare update is timed after each chunk; its rate is the total over those blocks
    slowest, fastest = r["bare_updates_per_s_min_max"]
    assert slowest <= r["bare_updates_per_s"] <= fastest
    # the loop's share counts the updates it ran: none in the first learning_starts steps
    updates = 200 - SMALL.learning_starts + 1
    assert r["loop_updates_per_s"] == pytest.approx(updates / r["train_s"])
    assert r["loop_vs_bare_update"] == pytest.approx(
        r["loop_updates_per_s"] / r["bare_updates_per_s"])
    assert r["gym_eval"] is None and r["seed"] == 0
    # the first 200-step episode ends in the second chunk: the first has no point (not a 0)
    assert [s for s, _ in r["training_curve"]] == [200]
    assert r["training_curve"][0][1] == r["last_training_return"] < 0
    assert len(r["load_average_start_end"]) == 2
    with pytest.raises(ValueError, match="unknown env"):
        run_sac_benchmark("cartpole", steps=100)


def test_gymnasium_pendulum_scores_the_actor_from_the_peers_starts():
    import gymnasium as gym

    from eahrl.bench.sac import gymnasium_pendulum_returns
    from eahrl.rl.sac import SAC

    sac = SAC(SMALL, obs_dim=3, action_dim=1)
    params = jax.jit(sac.init)(jax.random.PRNGKey(0))  # one program, not one per operation
    returns = gymnasium_pendulum_returns(sac, params.actor_params, episodes=2)
    # an untrained actor from the two starts: one return per episode, each the sum of 200
    # Pendulum costs in [-16.27, 0]
    assert len(returns) == 2 and all(-16.28 * 200 <= r <= 0 for r in returns)
    # the same starts as gymnasium's reset(seed=10000 + i): replaying the first episode by hand
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=10_000)
    # the weights an argument, as in gymnasium_pendulum_returns: the same compiled program
    act = jax.jit(lambda p, o: sac.act(p, o, jax.random.PRNGKey(0), deterministic=True))
    total, done = 0.0, False
    while not done:
        action = np.asarray(act(params.actor_params, obs))
        obs, reward, terminated, truncated, _ = env.step(2.0 * action)
        total += float(reward)
        done = terminated or truncated
    assert returns[0] == pytest.approx(total)
