"""Nothing lost: run directories are owned (no silent overwrite, one writer at a time), shipped
agents are not overwritten by an export, and `eahrl train` refuses nonsense before any work."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TINY_TRAIN, lock_held_by_a_live_process
from typer.testing import CliRunner

from eahrl.cli import app

runner = CliRunner()
TINY = TINY_TRAIN


def _train(*extra):
    return runner.invoke(app, [*TINY, *extra])


def _error(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    return lines[0]


@pytest.fixture
def finished_run(finished_tiny_run):
    """A finished TINY run (read only: the tests that damage or refuse a run copy it)."""
    return finished_tiny_run


class ReachedThePrograms(Exception):
    """Where a run builds its programs: every check of its folder let it through."""


def _stop_at_the_programs(monkeypatch) -> None:
    from eahrl.rl import driver

    def reached(*args, **kwargs):
        raise ReachedThePrograms

    monkeypatch.setattr(driver, "seed_programs", reached)


@pytest.fixture
def stop_at_the_programs(monkeypatch):
    """Ends a run that its folder checks accepted where it would build its programs: what a
    test of a folder's acceptance needs, without the seconds of tracing and training (whole
    runs are the finished run's and the progress test's)."""
    _stop_at_the_programs(monkeypatch)


def _accepted(result) -> bool:
    return isinstance(result.exception, ReachedThePrograms)


def _copy_of(run, tmp_path):
    return Path(shutil.copytree(run, tmp_path / "x"))


def test_a_fresh_run_refuses_an_out_that_holds_a_run_and_overwrite_clears_it(
        tmp_path, finished_run, stop_at_the_programs):
    out = _copy_of(finished_run, tmp_path)
    first = (out / "summary.json").read_text()
    (out / "checkpoints" / "99").mkdir()  # a later checkpoint of the old run
    line = _error(_train("--out", str(out), "--steps", "100"))
    assert line.startswith(f"error: --out {out} holds a run") and "--resume" in line \
        and "--overwrite" in line
    assert (out / "summary.json").read_text() == first  # nothing touched
    assert _accepted(_train("--out", str(out), "--steps", "100", "--overwrite"))
    # the old run is gone whole before the new one starts
    assert sorted(p.name for p in out.iterdir()) == ["eahrl-run.json"]


def test_a_second_writer_is_refused_and_a_stale_lock_is_taken_over(tmp_path,
                                                                     stop_at_the_programs):
    out = tmp_path / "x"
    out.mkdir()
    with lock_held_by_a_live_process(out) as pid:
        line = _error(_train("--out", str(out)))
        assert f"process {pid}" in line and "writing" in line
    assert _accepted(_train("--out", str(out)))  # the holder died: its lock is stale
    assert not (out / "run.lock").exists()  # released on the way out


COUNTS = "must be between 1 and 2,147,483,647 (the loop's 32-bit counters), got"


@pytest.mark.parametrize("args, message", [
    (["--episodes", "0"], f"--episodes: {COUNTS} 0"),
    (["--episodes", "-5"], f"--episodes: {COUNTS} -5"),
    (["--steps", "-10"], f"--steps: {COUNTS} -10"),
    (["--learning-rate", "nan"], "learning_rate: must be finite and positive"),
    (["--learning-rate", "-1e-3"], "learning_rate: must be finite and positive"),
    (["--hidden", "0"], "hidden: every width must be at least 1"),
    (["--seed", str(2**32)], "--seed: seeds must be in [0, 2^32)"),
    (["--seed", "-1"], "--seed: seeds must be in [0, 2^32)"),
    (["--checkpoint-every", "-1"], "--checkpoint-every: must be at least 0"),
    (["--eval-at", "-3"], "--eval-at: episode counts must be positive"),
])
def test_nonsense_is_refused_with_one_line_before_any_work(tmp_path, args, message):
    out = tmp_path / "x"
    line = _error(_train("--out", str(out), *args))
    assert line.startswith("error: ") and message in line, line
    assert not out.exists() or not any(out.iterdir())


def test_export_goes_to_a_user_folder_and_never_over_a_shipped_agent(tmp_path, monkeypatch,
                                                                     finished_run):
    from eahrl.agents import loading

    out = _copy_of(finished_run, tmp_path)
    monkeypatch.setenv("EAHRL_AGENTS_DIR", str(tmp_path / "mine"))
    shipped = loading.available_agents(loading.AGENTS_DIR)
    assert "eahrl" in shipped
    before = (loading.AGENTS_DIR / "eahrl" / loading.PARAMS_FILE).read_bytes()
    line = _error(runner.invoke(app, ["export-agent", "--checkpoint", str(out), "--name",
                                      "eahrl"]))
    assert "shipped agent" in line and "--name" in line
    assert (loading.AGENTS_DIR / "eahrl" / loading.PARAMS_FILE).read_bytes() == before
    result = runner.invoke(app, ["export-agent", "--checkpoint", str(out), "--name", "mine1"])
    assert result.exit_code == 0, result.output
    source = json.loads((tmp_path / "mine" / "mine1" / "config.json").read_text())["source"]
    final = json.loads((out / "summary.json").read_text())["per_seed"][str(source["seed"])]
    # the checkpoint taken is the last one, which a finished run writes at its final evaluation
    assert source["checkpoint"] >= 1 and source["steps"] == final["steps"] == 200
    assert not (loading.AGENTS_DIR / "mine1").exists()
    # a second export of the same name needs --overwrite
    line = _error(runner.invoke(app, ["export-agent", "--checkpoint", str(out), "--name",
                                      "mine1"]))
    assert "--overwrite" in line
    # --pretrained finds user agents by name
    policy, config = loading.load_pretrained("mine1")
    assert config["name"] == "mine1" and policy.name == "sac"


def test_a_resume_with_other_options_is_refused_before_compiling_and_writes_nothing(
        tmp_path, finished_run, monkeypatch):
    from eahrl.rl import driver

    out = _copy_of(finished_run, tmp_path)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def no_compile(*args, **kwargs):
        raise AssertionError("compiled before the checkpoint was checked")

    monkeypatch.setattr(driver, "compile_seed_programs", no_compile)
    args = [*TINY, "--out", str(out), "--resume", str(out)]
    args[args.index("--hidden") + 1] = "16"
    line = _error(runner.invoke(app, args))
    assert line.startswith("error: checkpoint") and "different run" in line
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_damaged_config_json_is_named_in_one_line(tmp_path, finished_run):
    out = _copy_of(finished_run, tmp_path)
    (out / "config.json").write_text('{"algo": "sac", "build": "\x01')
    line = _error(runner.invoke(app, ["evaluate", "--checkpoint", str(out), "--episodes", "2"]))
    assert line.startswith(f"error: {out / 'config.json'}: not readable JSON")


def _cli(*args):
    return [sys.executable, "-c", "from eahrl.cli import main; main()", *args]


def test_progress_off_a_terminal_names_its_phases_and_counts_end_at_the_total(tmp_path):
    # in this process: the runner's stderr is no terminal either, and it keeps stderr apart
    args = [a for a in TINY if a != "--quiet"] + ["--out", str(tmp_path / "x")]
    args[args.index("--steps") + 1] = "250"  # 3 chunks of 100: stops past the asked 250
    done = runner.invoke(app, args)
    assert done.exit_code == 0, done.output
    assert "[train]" not in done.stdout  # progress goes to stderr only
    lines = [line for line in done.stderr.splitlines() if line.startswith("[train]")]
    assert "work goes in chunks of 100 steps" in done.stderr
    assert lines[0] == "[train] compiling the training program"
    assert any(line.startswith("[train] final evaluation, seed 0") for line in lines)
    counts = [int(line.split()[3].split("/")[0]) for line in lines
              if line.startswith("[train] training")]
    assert counts == [100, 200, 250]  # shown up to the asked total, never past it
    assert lines[-1].startswith("[train] done 250/250")
    summary = json.loads((tmp_path / "x" / "summary.json").read_text())
    assert summary["per_seed"]["0"]["steps"] == 300  # the true count is recorded


def test_a_truncated_checkpoint_gives_one_line_and_no_asyncio_tracebacks(
        tmp_path, finished_run):
    # the resume runs as its own process: orbax's threads would print their tracebacks to the
    # real stderr, and at the interpreter's exit
    out = _copy_of(finished_run, tmp_path)
    args = list(TINY) + ["--out", str(out)]
    latest = max((p for p in (out / "checkpoints").iterdir() if p.name.isdigit()),
                 key=lambda p: int(p.name))
    for chunk in (latest / "state").rglob("d/*"):
        chunk.write_bytes(chunk.read_bytes()[:10])
    done = subprocess.run(_cli(*args, "--resume", str(out)), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"error: checkpoint {latest}: unreadable arrays (ValueError); the files are damaged"]


def test_a_damaged_checkpoint_metadata_file_is_named(tmp_path, finished_run):
    out = _copy_of(finished_run, tmp_path)
    latest = max((p for p in (out / "checkpoints").iterdir() if p.name.isdigit()),
                 key=lambda p: int(p.name))
    (latest / "meta" / "metadata").write_text('{"format": "\x01')
    line = _error(_train("--out", str(out), "--resume", str(out)))
    assert line.startswith(f"error: checkpoint {latest}: unreadable metadata {latest / 'meta'} "
                           "(JSONDecodeError: Invalid control character")


@pytest.mark.parametrize("args, message", [
    (["--steps", "99999999999999999999"], "--steps: must be between 1 and 2,147,483,647"),
    (["--seeds", "1000000000"], "--seeds: at most 256 at once"),
    (["--n-envs", "1000000000"], "--n-envs: must be between 1 and 65,536"),
    (["--eval-seed", "-1"], "--eval-seed: missions -1 .. 0 must lie in [0, 2^32)"),
])
def test_counts_and_seeds_have_upper_bounds_too(tmp_path, args, message):
    line = _error(_train("--out", str(tmp_path / "x"), *args))
    assert message in line, line


def test_output_paths_under_a_file_are_refused_in_one_line(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("")
    line = _error(_train("--out", str(blocker / "run")))
    assert line.startswith(f"error: --out {blocker / 'run'}: cannot create the folder")
    line = _error(runner.invoke(app, ["render", "--out", str(blocker / "m.png")]))
    assert line.startswith(f"error: --out {blocker / 'm.png'}: cannot create the folder")


def test_a_start_that_failed_before_its_first_chunk_does_not_block_the_next(
        tmp_path, stop_at_the_programs):
    from eahrl.rl.run_dir import write_marker

    out = tmp_path / "x"
    out.mkdir()
    write_marker(out)  # what a start that died while compiling leaves
    (out / "config.json").write_text("{}")
    assert _accepted(_train("--out", str(out)))


def _tree(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() if p.is_file() else None
            for p in folder.rglob("*")}


@pytest.fixture
def no_compile(monkeypatch):
    """Fails a test whose refusal came after the work had begun."""
    from eahrl.rl import driver

    def refused_too_late(*args, **kwargs):
        raise AssertionError("the run got as far as its programs before it was refused")

    monkeypatch.setattr(driver, "seed_programs", refused_too_late)


@pytest.mark.parametrize("how", ["symlink", "direct"])
def test_an_out_in_the_shipped_agents_is_refused_and_they_stay_byte_identical(
        tmp_path, no_compile, how):
    from eahrl.agents import loading

    shipped = loading.AGENTS_DIR / "eahrl"
    before = _tree(loading.AGENTS_DIR)
    out = shipped
    if how == "symlink":
        out = tmp_path / "agent"
        out.symlink_to(shipped, target_is_directory=True)
    for extra in ([], ["--overwrite"]):
        line = _error(_train("--out", str(out), *extra))
        assert line.startswith(f"error: --out {out}: resolves to {shipped.resolve()}, inside "
                               "the installed eahrl package"), line
        assert "give a folder of your own" in line
        assert _tree(loading.AGENTS_DIR) == before
    _error(_train("--out", str(out), "--resume", str(out)))  # the CLI may say why first
    assert _tree(loading.AGENTS_DIR) == before


@pytest.mark.parametrize("mode", ["fresh", "overwrite", "resume"])
def test_a_folder_of_another_tool_is_refused_whatever_the_options_and_left_as_it_was(
        tmp_path, no_compile, mode):
    out = tmp_path / "theirs"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "model_epoch99.pt").write_bytes(b"\x80\x02torch weights")
    (out / "metrics.csv").write_text("epoch,loss\n99,0.01\n")
    before = _tree(out)
    extra = {"fresh": [], "overwrite": ["--overwrite"], "resume": ["--resume", str(out)]}[mode]
    line = _error(_train("--out", str(out), *extra))
    if mode != "resume":  # a --resume is refused by the CLI's own check first, in its words
        assert line == (f"error: --out {out}: the folder holds files that are not an eahrl "
                        "run (checkpoints, metrics.csv); give an empty or new folder "
                        "(--overwrite clears only eahrl runs)")
    assert _tree(out) == before


@pytest.mark.parametrize("config", ['{"experiment": "mine", "lr": 0.1}', "{}", "not json"])
def test_a_users_folder_with_its_own_config_json_is_refused_and_unchanged(
        tmp_path, no_compile, config):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "config.json").write_text(config)
    before = _tree(out)
    for extra in ([], ["--overwrite"]):
        line = _error(_train("--out", str(out), *extra))
        assert line.startswith(f"error: --out {out}: the folder holds files that are not an "
                               "eahrl run (config.json)"), line
        assert _tree(out) == before


def test_a_run_is_marked_first_and_the_marker_names_its_files(
        tmp_path, finished_run, monkeypatch):
    from eahrl.rl import driver, run_dir

    marker = json.loads((finished_run / run_dir.MARKER_FILE).read_text())
    assert marker == {"format": "eahrl-run", "version": 1, "files": list(run_dir.RUN_FILES)}

    def stopped_before_any_file(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(driver, "seed_programs", stopped_before_any_file)
    out = tmp_path / "x"
    assert _train("--out", str(out)).exit_code == 130
    assert sorted(p.name for p in out.iterdir()) == [run_dir.MARKER_FILE]


def test_overwrite_of_a_run_beside_a_users_file_is_refused_and_changes_nothing(
        tmp_path, finished_run, no_compile):
    out = _copy_of(finished_run, tmp_path)
    (out / "notes.txt").write_text("seed 0 looked odd")
    before = _tree(out)
    line = _error(_train("--out", str(out), "--overwrite"))
    assert line == (f"error: --out {out}: holds files that are not the run's (notes.txt); move "
                    "them out before --overwrite, or give another --out")
    assert _tree(out) == before


def test_a_damaged_marker_is_refused_in_one_line(tmp_path, finished_run, no_compile):
    out = _copy_of(finished_run, tmp_path)
    marker = out / "eahrl-run.json"
    for text in ('{"format": "eahrl-run", "version": 1, "files": ["../../elsewhere"]}',
                 '{"format": "other"}', '{"format": '):
        marker.write_text(text)
        before = _tree(out)
        line = _error(_train("--out", str(out), "--overwrite"))
        assert line.startswith(f"error: --out {out}: {marker} is not "), line
        assert _tree(out) == before


def test_a_run_from_before_the_marker_resumes_and_overwrite_clears_only_its_files(
        tmp_path, finished_run, monkeypatch):
    # ours by its config.json: --resume takes it (and adds nothing to it), --overwrite clears
    # the names a run has always written, nothing else
    out = _copy_of(finished_run, tmp_path)
    (out / "eahrl-run.json").unlink()
    before = _tree(out)
    args = [*TINY, "--out", str(out), "--resume", str(out)]
    args[args.index("--hidden") + 1] = "16"  # refused by the checkpoint: the folder was taken
    line = _error(runner.invoke(app, args))
    assert line.startswith("error: checkpoint") and "different run" in line
    assert _tree(out) == before
    line = _error(_train("--out", str(out)))
    assert line.startswith(f"error: --out {out} holds a run")
    _stop_at_the_programs(monkeypatch)
    assert _accepted(_train("--out", str(out), "--steps", "100", "--overwrite"))
    assert sorted(p.name for p in out.iterdir()) == ["eahrl-run.json"]


def test_a_lone_config_json_of_ours_from_before_the_marker_is_a_failed_start(
        tmp_path, stop_at_the_programs):
    out = tmp_path / "x"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"algo": "sac", "build": {}, "fingerprint": ""}))
    assert _accepted(_train("--out", str(out)))
    assert (out / "eahrl-run.json").exists()


def test_the_driver_refuses_a_folder_not_ours_for_a_resume_too(tmp_path):
    from eahrl.rl.run_dir import RunDirError, check_run_dir, claim_run_dir

    out = tmp_path / "theirs"
    (out / "checkpoints" / "1").mkdir(parents=True)  # a step that our checkpoints would read
    before = _tree(out)
    for resume, overwrite in ((True, False), (False, False), (False, True)):
        for check in (check_run_dir, claim_run_dir):
            with pytest.raises(RunDirError, match="not an eahrl run"):
                check(out, resume, overwrite)
    assert _tree(out) == before
