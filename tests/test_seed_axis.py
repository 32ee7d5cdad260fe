"""Several seeds at once: the vmapped program keeps its branches (eahrl.rl.seed_axis), and the
seeds run in turn are the one-seed program's, bit for bit (eahrl.rl.programs, the driver)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.rl import driver
from eahrl.rl.driver import LoopConfig, RunSpec, run_training
from eahrl.rl.loop import SingleLevelConfig, make_train
from eahrl.rl.programs import SeedsInTurn, seed_programs, stack_seeds
from eahrl.rl.sac import SACConfig
from eahrl.rl.seed_axis import all_seeds, any_seed, over_seeds, seed_cond
from eahrl.rl.toy_tasks import pendulum_task

TINY = SACConfig(hidden=(8, 8), buffer_size=500, batch_size=8, learning_starts=30)
STEPS = 400  # four chunks of 100 steps, a pendulum episode (200 steps) ending every other one


def _primitives(jaxpr) -> list[str]:
    """Every primitive of a jaxpr, those of its sub-jaxprs (branches, bodies) included."""
    names = []
    for eqn in jaxpr.eqns:
        names.append(eqn.primitive.name)
        for value in eqn.params.values():
            for sub in value if isinstance(value, tuple | list) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    names += _primitives(inner)
    return names


def test_seed_cond_gives_each_seed_its_branch_and_stays_a_cond():
    def step(x):
        return seed_cond(x > 1.0, lambda v: v * 10.0, lambda v: v - 1.0, x)

    xs = jnp.array([0.5, 2.0, 3.0])
    np.testing.assert_array_equal(over_seeds(step)(xs), [-0.5, 20.0, 30.0])
    assert float(step(jnp.float32(2.0))) == 20.0  # one seed: a plain cond
    np.testing.assert_array_equal(over_seeds(step)(jnp.array([0.0, 0.5])), [-1.0, -0.5])
    vmapped = _primitives(jax.make_jaxpr(over_seeds(step))(xs).jaxpr)
    assert "cond" in vmapped
    # a plain vmap of lax.cond with a per-seed predicate: a select, both branches every time
    plain = _primitives(jax.make_jaxpr(jax.vmap(
        lambda x: jax.lax.cond(x > 1.0, lambda v: v * 10.0, lambda v: v - 1.0, x)))(xs).jaxpr)
    assert "cond" not in plain and "select_n" in plain


def test_any_and_all_seeds_are_one_value_for_every_seed():
    xs = jnp.array([0.0, 1.0, 2.0])
    both = over_seeds(lambda x: (any_seed(x > 1.5), all_seeds(x > 0.5)))(xs)
    np.testing.assert_array_equal(both[0], [True] * 3)
    np.testing.assert_array_equal(both[1], [False] * 3)
    assert bool(any_seed(jnp.array(True))) and not bool(all_seeds(jnp.array(False)))


@pytest.fixture(scope="module")
def trainer():
    return make_train(SingleLevelConfig(TINY), pendulum_task(eval_episodes=2),
                      LoopConfig(chunk_steps=100, eval_episodes=2))


def test_the_vmapped_chunk_keeps_every_cond_and_loop_of_one_seed(trainer):
    """Under the seed axis no cond of the loop (update gates, resets, the buffer's read fence)
    or while loop is turned into a select over the state."""
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    one = jax.eval_shape(trainer.init, keys[0])
    many = jax.eval_shape(jax.vmap(trainer.init), keys)
    single = _primitives(jax.make_jaxpr(trainer.run_chunk)(one).jaxpr)
    vmapped = _primitives(jax.make_jaxpr(over_seeds(trainer.run_chunk))(many).jaxpr)
    assert single.count("cond") > 0
    assert vmapped.count("cond") == single.count("cond")
    assert vmapped.count("while") == single.count("while")
    plain = _primitives(jax.make_jaxpr(jax.vmap(trainer.run_chunk))(many).jaxpr)
    assert plain.count("cond") < single.count("cond")  # what the seed axis avoids


def _run(trainer, out, seeds, layout="auto", **spec):
    return run_training(trainer, RunSpec(total_steps=STEPS, seeds=seeds, eval_at=(),
                                         checkpoint_every=spec.pop("every", 0),
                                         seed_layout=layout, **spec), out)


def _rows(path):
    lines = path.read_text().splitlines()
    head = lines[0].split(",")
    drop = head.index("charts/steps_per_s")
    return [[v for j, v in enumerate(line.split(",")) if j != drop] for line in lines]


def test_seeds_in_turn_are_the_single_seed_runs_bit_for_bit(trainer, tmp_path):
    from eahrl.rl.checkpoint import restore_checkpoint

    together = _run(trainer, tmp_path / "both", (0, 1), "in-turn")
    alone = [_run(trainer, tmp_path / f"seed{s}", (s,)) for s in (0, 1)]
    for s in (0, 1):
        assert together["per_seed"][str(s)] == alone[s]["per_seed"][str(s)]
    timing = json.loads((tmp_path / "both" / "timing.json").read_text())
    assert timing["seed_layout"] == "in-turn"

    def state(run, n):
        config = json.loads((run / "config.json").read_text())
        template = jax.eval_shape(jax.vmap(trainer.init), jnp.zeros((n, 2), jnp.uint32))
        return restore_checkpoint(run / "checkpoints", template, config["fingerprint"])[0]

    both = state(tmp_path / "both", 2)
    for s in (0, 1):
        one = state(tmp_path / f"seed{s}", 1)
        jax.tree_util.tree_map(lambda a, b, s=s: np.testing.assert_array_equal(a[s], b[0]),
                               both, one)
    vmapped = _run(trainer, tmp_path / "vmapped", (0, 1), "vmapped")
    for s in (0, 1):  # vmapped XLA rounds otherwise, in the last bits
        assert vmapped["per_seed"][str(s)]["final"]["mean_return"] == pytest.approx(
            alone[s]["per_seed"][str(s)]["final"]["mean_return"], rel=1e-3)


def test_a_seed_layout_is_part_of_the_fingerprint(trainer, tmp_path):
    _run(trainer, tmp_path / "run", (0, 1), "in-turn", every=1)
    with pytest.raises(driver.CheckpointError, match="seed_layout"):
        run_training(trainer, RunSpec(total_steps=STEPS, seeds=(0, 1), eval_at=(),
                                      checkpoint_every=1, seed_layout="vmapped"),
                     tmp_path / "run", resume=True)
    with pytest.raises(ValueError, match="--seed-layout: unknown"):
        RunSpec(total_steps=10, seeds=(0, 1), seed_layout="sideways")


@pytest.mark.parametrize("layout", ["in-turn", "vmapped"])
def test_several_seeds_stopped_and_resumed_end_as_uninterrupted(trainer, tmp_path, monkeypatch,
                                                                layout):
    whole = _run(trainer, tmp_path / "whole", (0, 1), layout, every=1)
    real, saves = driver.save_checkpoint, []

    def stop_after_the_first(*args, **kwargs):
        if saves:
            raise KeyboardInterrupt
        saves.append(1)
        return real(*args, **kwargs)

    with monkeypatch.context() as stopping:
        stopping.setattr(driver, "save_checkpoint", stop_after_the_first)
        with pytest.raises(KeyboardInterrupt):
            _run(trainer, tmp_path / "cut", (0, 1), layout, every=1)
    resumed = run_training(trainer, RunSpec(total_steps=STEPS, seeds=(0, 1), eval_at=(),
                                            checkpoint_every=1, seed_layout=layout),
                           tmp_path / "cut", resume=True)
    assert resumed == whole
    assert _rows(tmp_path / "cut" / "metrics.csv") == _rows(tmp_path / "whole" / "metrics.csv")


def test_seeds_in_turn_stack_to_the_vmapped_state_layout(trainer):
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    init, _ = seed_programs(trainer, 2, "in-turn")
    state = SeedsInTurn(init(keys[i:i + 1]) for i in range(2))
    stacked = stack_seeds(state)
    shapes = jax.eval_shape(jax.vmap(trainer.init), keys)
    assert jax.tree_util.tree_structure(stacked) == jax.tree_util.tree_structure(shapes)
    assert [x.shape for x in jax.tree_util.tree_leaves(stacked)] == \
        [x.shape for x in jax.tree_util.tree_leaves(shapes)]
    np.testing.assert_array_equal(state.steps, [0, 0])  # a field read stacks the seeds


def test_seeds_in_turn_are_stored_as_their_stacked_state(trainer, tmp_path, monkeypatch):
    """A checkpoint of seeds run in turn stores the arrays of the stacked state (trimmed the
    same way, so the same digest), without stacking their unfilled rows first."""
    from eahrl.rl import checkpoint

    monkeypatch.setattr(checkpoint, "TRIM_BYTES", 1)  # trim every leaf, as big buffers are
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    init, chunk = seed_programs(trainer, 2, "in-turn")
    state = SeedsInTurn(chunk(init(keys[i:i + 1])) for i in range(2))
    meta = {"fingerprint": "f", "host": {}}
    checkpoint.save_checkpoint(tmp_path / "in_turn", 1, state, meta)
    checkpoint.save_checkpoint(tmp_path / "stacked", 1, stack_seeds(state), meta)
    template = jax.eval_shape(jax.vmap(trainer.init), keys)
    a, meta_a = checkpoint.restore_checkpoint(tmp_path / "in_turn", template, "f")
    b, meta_b = checkpoint.restore_checkpoint(tmp_path / "stacked", template, "f")
    assert meta_a["digest"] == meta_b["digest"] and meta_a["stored"] == meta_b["stored"]
    assert meta_a["tails"]  # the buffer's unfilled rows were left out
    jax.tree_util.tree_map(np.testing.assert_array_equal, a, b)


def test_a_state_larger_than_the_memory_is_refused_before_compiling(trainer, tmp_path,
                                                                     monkeypatch):
    def no_compile(*args, **kwargs):
        raise AssertionError("compiled a state that cannot fit")

    monkeypatch.setattr(driver, "available_memory_bytes", lambda: 1000)
    monkeypatch.setattr(driver, "compile_seed_programs", no_compile)
    with pytest.raises(ValueError, match=r"^--seeds 2: the training state takes .* GiB "
                                         r"\(.* per seed, its replay buffers held whole\)"):
        _run(trainer, tmp_path / "run", (0, 1), "in-turn")


def test_eahrl_train_says_in_one_line_where_seeds_in_one_process_cannot_pay(monkeypatch):
    from eahrl.cli import train as cli_train
    from eahrl.rl import cpu_threads

    spec = RunSpec(total_steps=10, seeds=(0, 1, 2), seed_layout="vmapped")
    monkeypatch.setattr(cpu_threads, "available_cores", lambda: [0])
    assert "--seed-layout in-turn is the CPU's" in cli_train._seeds_note(spec)
    assert cli_train._seeds_note(RunSpec(total_steps=10, seeds=(0, 1))) is None  # in turn
    assert cli_train._seeds_note(RunSpec(total_steps=10, seeds=(0,))) is None
    monkeypatch.setattr(cpu_threads, "available_cores", lambda: [0, 1])
    note = cli_train._seeds_note(spec)
    assert "\n" not in note and "--cpu-threads 1" in note and "--jobs 2" in note
