"""Flying an agent with other flight settings than it was trained with (``--fly-with``): the
same parameters, the settings recorded, an older run's silent fields kept as they were."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from eahrl.agents.loading import AGENTS_DIR, load_pretrained, reexport_agent
from eahrl.cli import app
from eahrl.evaluation import evaluate
from eahrl.sim.scenarios import load_scenario

runner = CliRunner()


def test_reexport_keeps_the_parameters_and_records_the_settings(tmp_path):
    before = json.loads((AGENTS_DIR / "eahrl" / "config.json").read_text())
    floor = before["build"]["config"]["margin_floor"]
    folder = reexport_agent("eahrl", "eahrl-wider", (f"margin_floor={floor + 0.05}",),
                            agents_dir=tmp_path)
    assert (folder / "params.msgpack").read_bytes() == (
        AGENTS_DIR / "eahrl" / "params.msgpack").read_bytes()
    after = json.loads((folder / "config.json").read_text())
    assert after["name"] == "eahrl-wider"
    # what it flew with and was trained with before keeps its record; the new one joins it
    assert after["flown_with"] == {**before.get("flown_with", {}),
                                   "margin_floor": pytest.approx(floor + 0.05)}
    assert after["trained_with"] == {**before.get("trained_with", {}), "margin_floor": floor}
    # only that field changed: fields an older run's file is silent on stay silent, so the
    # trainer still fills them in with what that run did
    changed = {k for k in before["build"]["config"]
               if before["build"]["config"][k] != after["build"]["config"][k]}
    assert changed == {"margin_floor"}
    assert set(after["build"]["config"]) == set(before["build"]["config"])
    again = reexport_agent(folder, "eahrl-wider2", (f"margin_floor={floor}",),
                           agents_dir=tmp_path)
    twice = json.loads((again / "config.json").read_text())
    assert twice["flown_with"]["margin_floor"] == floor
    assert twice["trained_with"]["margin_floor"] == floor  # the first record is kept
    assert twice["build"]["config"] == before["build"]["config"]


def test_a_flight_setting_changes_how_the_agent_flies_and_loading_equals_reexporting(tmp_path):
    scenario = load_scenario("E4")
    own = evaluate(load_pretrained("eahrl")[0], scenario, 3, 0)
    # a 95 % margin leaves no survivor feasible once the drone is off the pad: it flies
    # another mission, and serves fewer of them
    strict = evaluate(load_pretrained("eahrl", fly_with=("margin_floor=0.95",
                                                         "adaptive_margin=false"))[0],
                      scenario, 3, 0)
    assert strict["success_rate"] < own["success_rate"]
    assert strict["mean_energy_wh"] != own["mean_energy_wh"]
    folder = reexport_agent("eahrl", "strict", ("margin_floor=0.95", "adaptive_margin=false"),
                            agents_dir=tmp_path)
    same = evaluate(load_pretrained(folder)[0], scenario, 3, 0)
    assert json.dumps(same, sort_keys=True) == json.dumps(strict, sort_keys=True)  # NaN-safe


@pytest.mark.parametrize(("args", "message"), [
    (["evaluate", "--pretrained", "eahrl", "--fly-with", "horizon=3"],
     "not a flight setting of eahrl"),
    (["evaluate", "--pretrained", "eahrl", "--fly-with", "margin_floor=2"],
     "margin_floor: must be between 0 and 1"),
    (["evaluate", "--pretrained", "eahrl", "--fly-with", "adaptive_margin"],
     "expected FIELD=VALUE"),
    (["evaluate", "--fly-with", "adaptive_margin=false"], "only with --pretrained"),
    (["export-agent", "--name", "x"], "give --checkpoint or --pretrained"),
])
def test_bad_flight_settings_get_one_line(args, message, tmp_path, monkeypatch):
    monkeypatch.setenv("EAHRL_AGENTS_DIR", str(tmp_path))
    result = runner.invoke(app, [*args, "--episodes", "1"] if args[0] == "evaluate" else args)
    assert result.exit_code != 0
    assert message in result.output and len(result.output.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # nothing written
