"""Every file read back is read whole or refused: a field missing (unless the file's format
had no such field, when the documented old value is used) or of another type is one
ValueError line naming the file and the field, never a silent default or a traceback.

Only the metrics checks on resume train, one tiny run shared by the file; every other check
reads a copy of a shipped or committed file, edited, and stops before anything compiles."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conftest import TINY_TRAIN
from typer.testing import CliRunner

from eahrl.agents import loading
from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.cli import app

ROOT = Path(__file__).resolve().parents[1]
HAC_RUN = ROOT / "results" / "paper" / "runs" / "hac" / "seed0"
POWER_FILES = sorted((ROOT / "src" / "eahrl" / "data").glob("power_params*.json"))
TINY = TINY_TRAIN
runner = CliRunner()


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text, text
    return text


def _cli_error(result) -> str:
    assert result.exit_code == 2, (result.output, result.exception)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


def _agent_copy(tmp_path: Path, edit) -> Path:
    """The shipped ``eahrl`` agent in ``tmp_path``, its config.json changed by ``edit``."""
    folder = Path(shutil.copytree(loading.AGENTS_DIR / "eahrl", tmp_path / "agent"))
    config = json.loads((folder / "config.json").read_text())
    edit(config)
    (folder / "config.json").write_text(json.dumps(config))
    return folder


def _no_network(*args, **kwargs):
    raise AssertionError("the networks were built before the config was checked")


@pytest.mark.parametrize("edit, message", [
    (lambda c: c["build"]["config"].pop("adaptive_margin"), "lacks config.adaptive_margin"),
    (lambda c: c["build"]["config"]["llc"].pop("tau"), "lacks config.llc.tau"),
    (lambda c: c["build"]["config"].update(horizon="20"),
     'config.horizon: expected a whole number, got "20"'),
    (lambda c: c["build"]["config"].update(energy_lambda=[1, 2]),
     "config.energy_lambda: expected a number, got [1, 2]"),
    (lambda c: c["build"]["config"].update(use_her=1), "config.use_her: expected true or false"),
    (lambda c: c.pop("build"), "lacks build"),
    (lambda c: c["build"].pop("eval_seed"), "lacks eval_seed"),
    (lambda c: c.update(algo="dqn"), "unknown algorithm 'dqn'"),
])
def test_an_agent_config_with_a_field_missing_or_mistyped_is_refused_naming_both(
        tmp_path, monkeypatch, edit, message):
    folder = _agent_copy(tmp_path, edit)
    monkeypatch.setattr(loading.jax, "eval_shape", _no_network)
    with pytest.raises(ValueError) as exc:
        loading.load_pretrained(folder)
    assert _one_line(exc).startswith(f"{folder / 'config.json'}: {message}")


def test_an_agent_saved_before_the_later_settings_reads_with_their_old_values(tmp_path):
    from dataclasses import fields

    from eahrl.agents.registry import get_algorithm

    # An agent of format 1 saved before the later settings lacks them in its config.json.
    folder = tmp_path / "older"
    shutil.copytree(loading.AGENTS_DIR / "eahrl", folder)
    config = json.loads((folder / "config.json").read_text())
    for name in EAHRLConfig.ADDED_SETTINGS:
        config["build"]["config"].pop(name, None)
    (folder / "config.json").write_text(json.dumps(config))
    build = loading._read_agent_config(folder / "config.json")["build"]
    older = get_algorithm("eahrl").config_from_dict(build["config"], "config.")
    for name, value in EAHRLConfig.ADDED_SETTINGS.items():
        assert getattr(older, name) == value, name
    # and what a shipped agent lacks is only ever one of those later settings
    known = {f.name for f in fields(EAHRLConfig)}
    for name in ("eahrl", "eahrl-governor"):
        shipped = json.loads((loading.AGENTS_DIR / name / "config.json").read_text())
        assert set(shipped["build"]["config"]) <= known, name
        assert known - set(shipped["build"]["config"]) <= set(EAHRLConfig.ADDED_SETTINGS)
    governor = json.loads((loading.AGENTS_DIR / "eahrl-governor" / "config.json").read_text())
    assert governor["build"]["config"]["governor"]
    loading.load_pretrained(folder)  # and it flies


def test_a_hac_run_config_without_its_scenario_is_refused_naming_the_file(tmp_path):
    run = tmp_path / "hac"
    run.mkdir()
    config = json.loads((HAC_RUN / "config.json").read_text())
    del config["build"]["scenario"]
    (run / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError) as exc:  # refused before its (absent) checkpoint is read
        loading.load_run_policy(run)
    assert _one_line(exc) == f"{run / 'config.json'}: lacks scenario"
    config["build"] = "x"
    (run / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError) as exc:
        loading.load_run_policy(run)
    assert _one_line(exc) == f'{run / "config.json"}: build: expected an object, got "x"'


def test_power_params_without_a_coefficient_are_refused_and_the_shipped_ones_load(tmp_path):
    from eahrl.energy import PowerParams

    assert [p.name for p in POWER_FILES] == [
        "power_params.json",
        "power_params_airspeed.json",
        "power_params_m100.json",
        "power_params_m100_airspeed.json",
    ]
    for path in POWER_FILES:
        PowerParams.load(path)
    doc = json.loads(POWER_FILES[0].read_text())
    del doc["coefficients"]["c_profile"]
    bad = tmp_path / "params.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as exc:
        PowerParams.load(bad)
    assert _one_line(exc) == f"{bad}: lacks power-model coefficient(s) c_profile"
    bad.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ValueError, match=f"^{bad}: cannot read power-model coefficients"):
        PowerParams.load(bad)


# --- files of a run: summary.json on export, metrics.csv on resume ---------------------------


@pytest.fixture
def run_copy(finished_tiny_run, tmp_path):
    """A copy of a finished TINY run (2 chunks, one checkpoint at its end) for a test to
    damage."""
    return Path(shutil.copytree(finished_tiny_run, tmp_path / "run"))


def test_a_damaged_summary_is_named_on_export(run_copy, tmp_path):
    summary = run_copy / "summary.json"
    provenance = {k: v for k, v in json.loads(summary.read_text()).items()
                  if k in ("algo", "task")}
    summary.write_text(json.dumps(provenance))
    args = ["export-agent", "--checkpoint", str(run_copy), "--name", "mine",
            "--agents-dir", str(tmp_path / "agents")]
    assert _cli_error(runner.invoke(app, args)) == f"error: {summary}: lacks seeds, per_seed"
    assert not (tmp_path / "agents" / "mine").exists()


@pytest.fixture
def no_compile(monkeypatch):
    from eahrl.rl import driver

    def refuse(*args, **kwargs):
        raise AssertionError("compiled before metrics.csv was checked")

    monkeypatch.setattr(driver, "compile_seed_programs", refuse)


def _resume(run: Path):
    return runner.invoke(app, [*TINY, "--out", str(run), "--resume", str(run)])


@pytest.mark.parametrize("damage, message", [
    (lambda p: p.write_text("".join(p.read_text().splitlines(keepends=True)[:2])),
     "holds 1 of the 2 rows its checkpoint counts"),
    (lambda p: p.unlink(), "missing, and its checkpoint counts 2 rows in it"),
    (lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe" * 8), "not readable as CSV text"),
])
def test_a_resume_refuses_a_metrics_file_short_of_its_checkpoint_before_compiling(
        run_copy, no_compile, damage, message):
    metrics = run_copy / "metrics.csv"
    damage(metrics)
    before = {p: p.read_bytes() for p in run_copy.rglob("*") if p.is_file()}
    line = _cli_error(_resume(run_copy))
    assert line.startswith(f"error: {metrics}: {message}"), line
    assert {p: p.read_bytes() for p in run_copy.rglob("*") if p.is_file()} == before


def test_rows_past_the_checkpoint_are_cut_and_other_columns_refused(tmp_path):
    from eahrl.rl.checkpoint import CheckpointError
    from eahrl.rl.driver import cut_metrics

    path = tmp_path / "metrics.csv"
    columns = ("chunk", "seed", "x")
    path.write_text("chunk,seed,x\n1,0,0.5\n2,0,0.25\n3,0,")  # the last one half written
    cut_metrics(path, 2, columns)
    assert path.read_text() == "chunk,seed,x\n1,0,0.5\n2,0,0.25\n"
    with pytest.raises(CheckpointError, match=f"^{path}: its header is not this run's"):
        cut_metrics(path, 2, ("chunk", "seed", "y"))
    path.write_text("chunk,seed,x\n1,0\n2,0,0.25\n")
    with pytest.raises(CheckpointError, match=f"^{path}: row 1 has 2 fields, the header 3"):
        cut_metrics(path, 2, columns)


def test_a_metrics_file_with_the_levels_older_column_names_resumes_under_the_new_ones(tmp_path):
    from eahrl.rl.driver import cut_metrics

    path = tmp_path / "metrics.csv"
    path.write_text("chunk,losses/low_qf_loss,losses/high_actor_loss\r\n1,0.5,0.25\r\n2,0.1,0.2\r\n")
    cut_metrics(path, 1, ("chunk", "losses/llc_qf_loss", "losses/hlc_actor_loss"))
    assert path.read_text() == "chunk,losses/llc_qf_loss,losses/hlc_actor_loss\n1,0.5,0.25\n"
