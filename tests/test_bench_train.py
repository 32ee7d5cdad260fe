"""`eahrl bench train`: the loop against the bare updates of every level, one line for bad input;
the persistent compilation cache every `eahrl` command turns on (or off)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest
from typer.testing import CliRunner

from eahrl.cli import app
from eahrl.rl.compile_cache import compile_cache_dir

runner = CliRunner()
TINY = ("--chunks", "2", "--chunk-steps", "100", "--n-envs", "1", "--buffer-size", "500",
        "--quiet", "--json")
"""Two 100-step chunks of one lane."""


def _bench(*args: str) -> dict:
    result = runner.invoke(app, ["bench", "train", *args, *TINY])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _check_figures(r: dict, levels: tuple[str, ...]) -> None:
    assert tuple(r["levels"]) == levels
    assert r["env_steps"] == 200 and r["env_steps_per_s"] > 0 and r["loop_s"] > 0
    assert r["compile_s"] > 0 and r["chunks_compile_s_jax"] == 0  # no chunk compiles
    for lv in r["levels"].values():
        assert lv["bare_updates_per_s"] > 0 and lv["networks"]
        slowest, fastest = lv["bare_updates_per_s_min_max"]
        assert slowest <= lv["bare_updates_per_s"] <= fastest
        assert lv["loop_updates_per_s"] == pytest.approx(lv["loop_updates"] / r["loop_s"])
    # the bare seconds of the loop's own update counts, over the loop's seconds
    bare_s = sum(lv["loop_updates"] / lv["bare_updates_per_s"] for lv in r["levels"].values())
    assert r["bare_s_for_loop_mix"] == pytest.approx(bare_s)
    assert r["loop_vs_bare"] == pytest.approx(bare_s / r["loop_s"])
    assert 0 < r["loop_vs_bare"] < 2
    assert r["checkpoint_s"] > 0 and r["checkpoint_mb"] > 0
    assert len(r["load_average_start_end"]) == 2 and r["cpu_count"] >= 1
    assert r["jax_version"] and r["backend"] == "cpu"


def test_sac_loop_bare_checkpoint_and_evaluation_figures():
    # the programs of the run that test_run_safety.py trains with `eahrl train`: a worker that
    # runs both files compiles them once
    r = _bench("--algo", "sac", "--scenario", "E1", "--eval-missions", "2",
               "--set", "sac.hidden=8", "--set", "sac.learning_starts=50")
    _check_figures(r, ("SAC",))
    sac = r["levels"]["SAC"]
    # updates start once 50 environment steps are taken: steps 50..200
    assert sac["loop_updates"] == 151
    assert sac["networks"] == [{"head": "gaussian", "obs_dim": 83, "actions": 2,
                                "hidden": [8], "batch_size": 64}]
    assert sac["bare_block_updates"] == 100  # one per vector step of a chunk
    # the evaluation's compile seconds are 0 where its program came from the cache
    assert r["eval_missions"] == 2 and r["evaluation_s"] > r["evaluation_compile_s_jax"] >= 0


def test_a_level_of_several_networks_times_them_all_each_on_its_own_batch():
    from eahrl.bench.updates import bare_update_program, random_batch
    from eahrl.rl.sac import SAC, SACConfig

    choice = SAC(SACConfig(hidden=(8,)), obs_dim=5, n_actions=3)
    budget = SAC(SACConfig(hidden=(4,)), obs_dim=7, action_dim=1)
    batch = random_batch(choice, 6, jax.random.PRNGKey(0))
    assert batch.action.shape == (6,) and batch.mask.shape == (6, 3) and bool(batch.mask.all())
    assert random_batch(budget, 6, jax.random.PRNGKey(0)).action.shape == (6, 1)
    seconds = bare_update_program([(choice, 6), (budget, 10)], n_updates=3)
    assert seconds() > 0


def test_levels_interleave_in_the_loops_ratio_of_updates():
    from eahrl.agents.algorithm import UpdateLevel as Level
    from eahrl.bench.train import mix_groups
    from eahrl.bench.updates import bare_mix_program
    from eahrl.rl.sac import SAC, SACConfig

    low = SAC(SACConfig(hidden=(8,)), obs_dim=5, action_dim=2)
    high = SAC(SACConfig(hidden=(4,)), obs_dim=3, n_actions=4)
    levels = (Level("LLC", ((low, 6),), "llc_updates"), Level("HLC", ((high, 4),), "hlc_updates"))
    groups, blocks = mix_groups(levels, {"LLC": 1.0, "HLC": 1 / 8}, 1000)
    assert blocks == 125 and [(parts, n) for parts, n in groups] == [(((low, 6),), 8),
                                                                      (((high, 4),), 1)]
    assert mix_groups(levels, {"LLC": 1.0, "HLC": 1.0}, 10)[1] == 10  # hac: one to one
    assert mix_groups(levels, {"LLC": 1.0, "HLC": 0.3}, 10) is None  # not a whole ratio
    assert bare_mix_program(mix_groups(levels, {"LLC": 1.0, "HLC": 1 / 3}, 6)[0], 2)() > 0


@pytest.mark.slow  # the proposed method's programs: ~80 s to compile on a cold cache
def test_eahrl_times_both_levels_each_at_its_own_size():
    r = _bench("--algo", "eahrl", "--eval-missions", "0", "--set", "llc.hidden=32,32",
               "--set", "hlc.hidden=16")
    _check_figures(r, ("LLC", "HLC"))
    llc, hlc = r["levels"]["LLC"], r["levels"]["HLC"]
    assert llc["loop_updates"] == 101 and llc["networks"][0]["hidden"] == [32, 32]
    # an HLC update trains the candidate choice and the budget head, on a batch each
    assert [n["head"] for n in hlc["networks"]] == ["categorical", "gaussian"]
    assert {n["hidden"][0] for n in hlc["networks"]} == {16}
    assert hlc["bare_block_updates"] == 100 // 8  # hlc_updates_every = 8
    assert r["evaluation_s"] is None


def test_every_registered_algorithm_has_its_levels_in_the_bench():
    from eahrl.agents.registry import ALGORITHMS
    from eahrl.rl.driver import LoopConfig

    for name, algorithm in ALGORITHMS.items():
        config = algorithm.build_config({"buffer_size": 1000})
        trainer = algorithm.make_trainer(config, "train", LoopConfig())
        levels = algorithm.update_levels(trainer)
        # the names of the registry's update counts (the data protocol table)
        assert [lv.name for lv in levels] == list(algorithm.updates_per_vector_step(config)), name


@pytest.mark.parametrize("args, message", [
    (("--algo", "ppo"), "error: --algo: unknown algorithm 'ppo'"),
    (("--scenario", "E9"), "error: "),
    (("--chunks", "0"), "error: --chunks: must be between 1"),
    (("--n-envs", "0"), "error: --n-envs: must be between 1"),
    (("--chunk-steps", "-5"), "error: --chunk-steps: must be between 1"),
    (("--eval-missions", "-1"), "error: --eval-missions: must be between 0"),
    (("--chunks", "two"), "error: "),
])
def test_bad_flags_get_one_line_and_status_2(args, message):
    result = runner.invoke(app, ["bench", "train", *args])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(message), result.output


def test_help_explains_every_flag():
    result = runner.invoke(app, ["bench", "train", "--help"])
    assert result.exit_code == 0
    for flag in ("--algo", "--scenario", "--n-envs", "--chunks", "--chunk-steps",
                 "--eval-missions", "--seed", "--buffer-size", "--set", "--json", "--quiet"):
        assert flag in result.output, flag


# --- the persistent compilation cache ---------------------------------------------------------


def test_cache_folder_follows_the_environment(tmp_path):
    home = Path.home() / ".cache" / "eahrl" / "jax"
    assert compile_cache_dir({}) == home
    assert compile_cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "eahrl" / "jax"
    assert compile_cache_dir({"XDG_CACHE_HOME": "relative/dir"}) == home  # invalid: ignored
    assert compile_cache_dir({"JAX_COMPILATION_CACHE_DIR": "/j", "XDG_CACHE_HOME": "/x"}) \
        == Path("/j")
    for off in ("0", "off", "False"):
        assert compile_cache_dir({"EAHRL_COMPILE_CACHE": off,
                                  "JAX_COMPILATION_CACHE_DIR": "/j"}) is None
    assert compile_cache_dir({"EAHRL_COMPILE_CACHE": "1", "XDG_CACHE_HOME": "/x"}) \
        == Path("/x/eahrl/jax")
    assert compile_cache_dir({"EAHRL_COMPILE_CACHE": str(tmp_path / "c"),
                              "JAX_COMPILATION_CACHE_DIR": "/j"}) == tmp_path / "c"


STARTUP = """
import json, sys
from eahrl.cli import main
sys.argv = ["eahrl", "--help"]
try:
    main()
except SystemExit:
    pass
import jax
jax.jit(lambda x: x * 2)(1.0).block_until_ready()
print(json.dumps([jax.config.jax_compilation_cache_dir, jax.config.jax_enable_compilation_cache]))
"""


def _startup(tmp_path: Path, **env: str) -> list:
    """What a fresh `eahrl` process set up, with the user's environment replaced by ``env``."""
    clean = {k: v for k, v in os.environ.items()
             if k not in ("JAX_COMPILATION_CACHE_DIR", "EAHRL_COMPILE_CACHE")}
    clean.update(XDG_CACHE_HOME=str(tmp_path), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                 **env)
    result = subprocess.run([sys.executable, "-c", STARTUP], capture_output=True, text=True,
                            env=clean, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.splitlines()[-1])


def test_every_command_caches_in_the_user_folder_unless_turned_off(tmp_path):
    folder = tmp_path / "eahrl" / "jax"
    assert _startup(tmp_path) == [str(folder), True]
    assert any(folder.iterdir())  # the program went to the user's folder
    other = tmp_path / "elsewhere"
    assert _startup(tmp_path, EAHRL_COMPILE_CACHE=str(other)) == [str(other), True]
    assert any(other.iterdir())
    off = tmp_path / "off"
    assert _startup(off, EAHRL_COMPILE_CACHE="0")[1] is False
    assert not off.exists()
