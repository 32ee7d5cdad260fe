"""The registry and configs as data: one place names the algorithms, every setting is
reachable, a run's config.json rebuilds the same trainer, unused options are refused."""

from __future__ import annotations

import dataclasses
import json

import pytest
from typer.testing import CliRunner

from eahrl.agents import settings
from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.hac import HACConfig
from eahrl.agents.registry import ALGORITHMS, get_algorithm
from eahrl.cli import app
from eahrl.experiments.protocol import ABLATIONS, BUDGETS, train_command
from eahrl.rl.driver import LoopConfig
from eahrl.rl.sac import SACConfig

runner = CliRunner()


def test_registry_holds_the_papers_four_algorithms_in_its_order():
    assert tuple(ALGORITHMS) == ("eahrl", "hac", "sac", "sac_her")
    with pytest.raises(ValueError, match="unknown algorithm 'bogus'.*eahrl, hac, sac, sac_her"):
        get_algorithm("bogus")


def test_override_parses_by_the_fields_type_and_rebuilds_the_path():
    c = settings.override(EAHRLConfig(), "llc.learning_rate", "1e-4")
    assert c.llc.learning_rate == 1e-4 and c.hlc == EAHRLConfig().hlc
    c = settings.apply_sets(c, ["horizon=7", "use_her=false", "her_strategies=future,final",
                                "llc.hidden=32,16", "rewards.r_l5=30", "llc.target_entropy=none"])
    assert (c.horizon, c.use_her, c.her_strategies) == (7, False, ("future", "final"))
    assert c.llc.hidden == (32, 16) and c.rewards.r_l5 == 30.0 and c.llc.target_entropy is None
    assert isinstance(c.rewards.r_l5, float) and isinstance(c.horizon, int)


@pytest.mark.parametrize("assignment, message", [
    ("horizon=abc", "horizon: expected int"),
    ("llc.learning_rate=nan", "llc.learning_rate: expected float"),
    ("use_her=maybe", "use_her: expected bool"),
    ("nope=1", "has no setting 'nope'"),
    ("llc=1", "a group of settings"),
    ("horizon", "expected FIELD=VALUE"),
    ("horizon=0", "horizon must be at least 1"),  # the dataclass's own check runs
    ("switch_mode=sometimes", "switch_mode: never, always or adaptive"),
])
def test_bad_assignments_are_refused_with_one_line(assignment, message):
    with pytest.raises(ValueError, match=message):
        settings.apply_sets(EAHRLConfig(), [assignment])


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_every_config_round_trips_through_json(name):
    algo = get_algorithm(name)
    config = algo.config_type()
    leaves = settings.settings(algo.config_type)
    assert leaves and all(doc for _, _, doc in leaves), "every setting has a docstring"
    # change every numeric leaf, then go through JSON and back
    for path, value, _ in leaves:
        if isinstance(value, int | float) and not isinstance(value, bool) and value:
            try:
                config = settings.override(config, path, type(value)(value * 2))
            except ValueError:  # a bound the config checks (e.g. a fraction above 1)
                pass
    data = json.loads(json.dumps(dataclasses.asdict(config)))
    assert algo.config_from_dict(data) == config


def test_shared_options_map_to_each_algorithms_fields_and_unused_ones_are_refused():
    hac = get_algorithm("hac").build_config({"buffer_size": 5000, "learning_starts": 7,
                                             "hidden": "32"})
    assert hac.low.buffer_size == hac.high.buffer_size == 5000
    assert (hac.low.learning_starts, hac.high.learning_starts) == (7, 0)
    assert hac.low.hidden == hac.high.hidden == (32,)
    eahrl = get_algorithm("eahrl").build_config({"no_predictor": True, "switch": "never"})
    assert not eahrl.use_predictor and eahrl.switch_mode == "never"
    for name, option in (("hac", "her_strategy"), ("sac", "no_predictor"),
                         ("sac", "switch_min_episodes"), ("sac_her", "no_her")):
        with pytest.raises(ValueError, match=f"--{option.replace('_', '-')}: {name} does not "
                                             "use it"):
            get_algorithm(name).build_config({option: "x"})


def test_defaults_equal_what_the_cli_built_before_the_registry():
    # the earlier CLI built these by hand; the identity runs rest on them being the same
    low = SACConfig(hidden=(256, 256), buffer_size=1_000_000, batch_size=64,
                    learning_rate=3e-4, learning_starts=100)
    assert get_algorithm("sac").build_config().sac == low
    assert get_algorithm("hac").build_config() == HACConfig(
        low=low, high=dataclasses.replace(low, learning_starts=0))
    assert get_algorithm("eahrl").build_config().llc == low


@pytest.mark.parametrize("name", ["eahrl", "hac", "sac", "sac_her"])
def test_a_trainers_description_rebuilds_the_same_trainer(name):
    algo = get_algorithm(name)
    config = algo.build_config({"hidden": "8", "buffer_size": 500, "batch_size": 4})
    loop = LoopConfig(n_envs=1, chunk_steps=10, eval_episodes=3, eval_seed=5)
    trainer = algo.make_trainer(config, "E2", loop)
    again = algo.from_description(json.loads(json.dumps(trainer.describe())))
    assert again.describe() == trainer.describe()
    assert again.summary_header() == trainer.summary_header()


def test_ablations_and_budgets_are_config_overrides_of_registered_algorithms():
    for ablation in ABLATIONS.values():
        config = get_algorithm(ablation.algo).build_config({}, ablation.sets)
        assert config != get_algorithm(ablation.algo).build_config()
    command = train_command("eahrl_no_her", 1, BUDGETS["small"], "out")
    assert command[command.index("--set") + 1] == "use_her=false"
    # one data protocol: every algorithm gets the budget's lanes and episodes
    small = {algo: BUDGETS["small"].settings(algo) for algo in ALGORITHMS}
    assert {s["n_envs"] for s in small.values()} == {4}
    assert {s["episodes"] for s in small.values()} == {1500}


def test_train_help_lists_every_algorithm_and_its_settings():
    result = runner.invoke(app, ["train", "--help"], terminal_width=200)
    assert result.exit_code == 0
    for name, algo in ALGORITHMS.items():
        assert f"{name}: {algo.summary}" in result.output
    for setting in ("energy_lambda", "horizon", "subgoal_range_m", "her_strategies"):
        assert setting in result.output


def test_list_settings_prints_every_field_with_its_value_and_meaning():
    result = runner.invoke(app, ["train", "--algo", "eahrl", "--list-settings", "--set",
                                 "horizon=12", "--learning-rate", "1e-3"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert "horizon = 12    # T_c: LLC steps per option at most (paper 5.3); also the" \
           in "\n".join(lines)
    assert any(line.startswith("llc.learning_rate = 0.001") for line in lines)
    assert len(lines) == len(settings.settings(EAHRLConfig))


@pytest.mark.parametrize("args, message", [
    (["--algo", "hac", "--her-strategy", "future"], "--her-strategy: hac does not use it"),
    (["--algo", "sac", "--no-predictor"], "--no-predictor: sac does not use it"),
    (["--algo", "eahrl", "--set", "horizon=x"], "horizon: expected int"),
    (["--algo", "bogus"], "--algo: unknown algorithm 'bogus' (known: eahrl, hac"),
])
def test_train_refuses_what_the_algorithm_does_not_use(tmp_path, args, message):
    result = runner.invoke(app, ["train", *args, "--steps", "10", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert f"error: {message}" in result.output
    assert not any(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.parametrize("algo, assignment, message", [
    ("eahrl", "cruise_speed_mps=0", "cruise_speed_mps: must be finite and positive"),
    ("eahrl", "hlc_updates_every=0", "hlc_updates_every: must be at least 1"),
    ("eahrl", "margin_floor=5", "margin_floor: must be between 0 and 1"),
    ("eahrl", "rewards.critical_battery_frac=-3", "rewards.critical_battery_frac: a battery"),
    ("eahrl", "rewards.r_l5=0.1", "rewards.r_l5: the collision penalty must exceed"),
    ("eahrl", "switch_min_episodes=-1", "switch_min_episodes: must be finite and non-negative"),
    ("hac", "test_prob=1.5", "test_prob: must be between 0 and 1"),
    ("hac", "horizon=0", "horizon: must be at least 1"),
    ("hac", "subgoal_range_m=-100", "subgoal_range_m: must be finite and positive"),
    ("sac", "sac.hidden=8,,8", "sac.hidden: expected comma-separated values"),
])
def test_configs_refuse_values_outside_their_ranges(algo, assignment, message):
    with pytest.raises(ValueError, match=message):
        get_algorithm(algo).build_config({}, [assignment])
