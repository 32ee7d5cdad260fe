"""Artifacts written whole and checked when read: an exported agent goes into place in one
rename and carries the sha256 of its parameters; a battery model file carries a checksum and
finite weights. Agent folders are copies of the shipped ones: no training, no compiling."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import lock_held_by_a_live_process
from flax import serialization
from typer.testing import CliRunner

from eahrl import io
from eahrl.agents import loading
from eahrl.cli import app

runner = CliRunner()
DEAD_PID = 2**31 - 1  # above any pid_max: never a live process


class Crash(BaseException):
    """The process dying: nothing after it runs, no handler, no cleanup."""


def _agent(name: str) -> tuple[bytes, dict]:
    folder = loading.AGENTS_DIR / name
    return ((folder / loading.PARAMS_FILE).read_bytes(),
            json.loads((folder / "config.json").read_text()))


def _installed(root: Path, name: str, shipped: str = "eahrl") -> Path:
    return Path(shutil.copytree(loading.AGENTS_DIR / shipped, root / name))


def _whole(folder: Path) -> tuple[bytes, str]:
    """(params, name) of the agent in ``folder``, refused if its two files do not belong
    together: what load_pretrained checks before it builds anything."""
    config = json.loads((folder / "config.json").read_text())
    return loading._read_params(folder, config), config["name"]


def _strays(root: Path) -> list[str]:
    return [p.name for p in root.iterdir() if io._STRAY.fullmatch(p.name)]


def _crash_at(monkeypatch, point: str) -> None:
    """From ``point`` on, the process is dead: each later rename, removal or write crashes."""
    dead = []
    real_rename, real_write, real_rmtree = os.rename, io._write_synced, shutil.rmtree
    renames = []

    def die():
        dead.append(True)
        raise Crash(point)

    def rename(src, dst):
        renames.append(src)
        if dead or point == f"rename{len(renames)}":
            die()
        real_rename(src, dst)

    def write(path, data):
        if dead or (point == "write" and path.name == "config.json"):
            die()
        real_write(path, data)

    def rmtree(path, *args, **kwargs):
        if dead or (point == "remove_old" and ".old-" in Path(path).name):
            die()
        real_rmtree(path, *args, **kwargs)

    monkeypatch.setattr(os, "rename", rename)
    monkeypatch.setattr(io, "_write_synced", write)
    monkeypatch.setattr(io.shutil, "rmtree", rmtree)


# where an overwrite dies: what is in the agent's place after, and how many temporary folders
CRASHES = {"write": ("old", 1),  # writing the new folder
           "rename1": ("old", 1),  # moving the old agent aside
           "rename2": (None, 2),  # renaming the new one in: the old one waits aside, whole
           "remove_old": ("new", 1)}  # deleting the old one


@pytest.mark.parametrize("point", CRASHES)
def test_an_overwrite_cut_short_leaves_the_old_agent_or_the_new_one_never_a_mix(
        tmp_path, monkeypatch, point):
    root = tmp_path / "agents"
    out = _installed(root, "mine")
    old = _whole(out)
    params, config = _agent("eahrl-governor")
    with monkeypatch.context() as m:
        _crash_at(m, point)
        with pytest.raises(Crash):
            loading._write_agent(out, params, {**config, "name": "mine"})
    new = (params, "mine")
    in_place, strays = CRASHES[point]
    if in_place is None:
        assert not out.exists()
    else:
        assert _whole(out) == {"old": old, "new": new}[in_place]
    assert len(_strays(root)) == strays
    # the next export into the folder cleans up, and finds the old agent back where it was
    # missing: not replaced unasked
    with pytest.raises(ValueError, match="--overwrite"):
        loading._agent_folder("mine", root, overwrite=False, into_package=False)
    assert _strays(root) == []
    assert _whole(out) == (new if point == "remove_old" else old)


@pytest.mark.parametrize("point", ["write", "rename1"])
def test_a_first_export_cut_short_leaves_no_agent_and_a_stray_that_goes(
        tmp_path, monkeypatch, point):
    root = tmp_path / "agents"
    params, config = _agent("eahrl")
    with monkeypatch.context() as m:
        _crash_at(m, point)
        with pytest.raises(Crash):
            loading._write_agent(root / "mine", params, config)
    assert not (root / "mine").exists()
    assert loading.available_agents(root) == []  # a temporary folder is no agent
    out = loading._agent_folder("other", root, overwrite=False, into_package=False)
    assert _strays(root) == []
    loading._write_agent(out, params, {**config, "name": "other"})
    assert loading.available_agents(root) == ["other"]


def test_a_failed_rename_keeps_the_old_agent_in_place(tmp_path, monkeypatch):
    root = tmp_path / "agents"
    out = _installed(root, "mine")
    old = _whole(out)
    real = os.rename
    calls = []

    def rename(src, dst):
        calls.append(src)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OSError):
        loading._write_agent(out, *_agent("eahrl-governor"))
    assert _whole(out) == old and _strays(root) == []


def test_only_strays_of_dead_writers_are_removed(tmp_path):
    root = tmp_path / "agents"
    root.mkdir()
    hex12 = "0123456789ab"
    dead = root / f".mine.new-{DEAD_PID}-{hex12}"
    live = root / f".mine.new-{os.getppid()}-{hex12}"  # a writer still at work
    foreign = [root / ".mine.new-backup", root / ".cache", root / f"mine.new-{DEAD_PID}-{hex12}"]
    for folder in (dead, live, *foreign):
        folder.mkdir()
    (root / f".x.old-{DEAD_PID}-{hex12}").write_text("a file, not our folder")
    loading._agent_folder("fresh", root, overwrite=False, into_package=False)
    assert not dead.exists()
    assert live.exists() and all(f.exists() for f in foreign)
    assert (root / f".x.old-{DEAD_PID}-{hex12}").exists()


def _one_line_error(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    return lines[0]


def test_a_damaged_or_mixed_agent_is_refused_in_one_line(tmp_path):
    folder = _installed(tmp_path, "mine")
    params = bytearray((folder / loading.PARAMS_FILE).read_bytes())
    params[len(params) // 2] ^= 0x01
    (folder / loading.PARAMS_FILE).write_bytes(bytes(params))
    with pytest.raises(ValueError, match="sha256") as caught:
        loading.load_pretrained(folder)
    assert str(caught.value).startswith(f"{folder / loading.PARAMS_FILE}: ")
    assert "\n" not in str(caught.value)
    line = _one_line_error(runner.invoke(app, ["evaluate", "--pretrained", str(folder),
                                               "--episodes", "1"]))
    assert line.startswith(f"error: {folder / loading.PARAMS_FILE}: does not match")
    # new parameters beside an old config.json: what two separate writes could leave
    mixed = _installed(tmp_path, "mixed")
    shutil.copy(loading.AGENTS_DIR / "eahrl-governor" / loading.PARAMS_FILE, mixed)
    with pytest.raises(ValueError, match="damaged or half-written"):
        loading.load_pretrained(mixed)


def test_an_agent_exported_before_the_checksum_still_reads(tmp_path):
    folder = _installed(tmp_path, "old")
    config = json.loads((folder / "config.json").read_text())
    del config[loading.CHECKSUM_KEY]
    (folder / "config.json").write_text(json.dumps(config))
    assert loading._read_params(folder, config) == _agent("eahrl")[0]


def test_an_export_records_the_checkpoint_it_took_and_its_checksum(tmp_path, monkeypatch):
    params, config = _agent("eahrl")
    run = tmp_path / "run"  # an unfinished run: no summary.json
    run.mkdir()
    parts = serialization.msgpack_restore(params)
    trainer = SimpleNamespace(policy_parts=config["parts"], n_envs=4)
    state = SimpleNamespace(steps=np.array([10, 25]), episodes=np.array([3, 7]))
    taken = loading._taken_at(trainer, state, {"host": {"checkpoint": 5}}, 1, 11)
    assert taken == {"seed": 11, "checkpoint": 5, "steps": 100, "episodes": 7}
    monkeypatch.setattr(loading, "_restore_parts", lambda run_dir, seed_index: (
        "eahrl", config["build"], trainer, parts, taken))
    folder = loading.export_agent(run, "mine", seed_index=1, agents_dir=tmp_path / "agents")
    written, _ = _whole(folder)
    assert written == params
    source = json.loads((folder / "config.json").read_text())["source"]
    assert source == {"run_dir": str(run), "seed_index": 1, **taken}


def test_an_export_of_a_run_still_training_is_refused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    with lock_held_by_a_live_process(run) as pid:
        line = _one_line_error(runner.invoke(app, [
            "export-agent", "--checkpoint", str(run), "--name", "mine", "--agents-dir",
            str(tmp_path / "agents")]))
    assert line.startswith(f"error: --checkpoint {run}: the run is being written")
    assert f"process {pid}" in line
    assert not (tmp_path / "agents" / "mine").exists()
    # its process gone, the lock is stale: the run is read (and here found to hold none)
    from eahrl.rl.run_dir import writer_of

    assert writer_of(run) is None


# --- battery model files ----------------------------------------------------------------------


def _shipped_doc() -> dict:
    """The shipped simulator model's contents, a fresh copy each time."""
    from eahrl.battery.model import shipped_path

    return serialization.msgpack_restore(shipped_path("power-sim").read_bytes())


def test_a_battery_file_with_flipped_bytes_is_refused_naming_it(tmp_path):
    from eahrl.battery import load, load_shipped, save

    path = tmp_path / "m.msgpack"
    save(load_shipped("power-sim"), path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10  # inside the weights: msgpack still reads it
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError) as caught:
        load(path)
    assert str(caught.value).startswith(f"{path}: damaged battery model file")
    assert "sha256" in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.parametrize("value", [np.nan, -np.inf])
def test_a_battery_file_with_a_nan_weight_is_refused_naming_it(tmp_path, value):
    from eahrl.battery import load

    doc = _shipped_doc()  # an older file: no checksum, so finiteness decides
    dense = doc["params"]["params"]["dense"]
    dense["kernel"] = dense["kernel"].copy()  # restored arrays are read-only views
    dense["kernel"][3, 5] = value
    path = tmp_path / "nan.msgpack"
    path.write_bytes(serialization.msgpack_serialize(doc))
    with pytest.raises(ValueError, match="NaN or inf") as caught:
        load(path)
    assert str(caught.value).startswith(
        f"{path}: damaged battery model file (params/params/dense/kernel holds")


def test_a_battery_model_that_diverged_is_refused_when_read_back(tmp_path):
    import jax

    from eahrl.battery import load, load_shipped, save

    good = load_shipped("power-sim")
    bad = jax.tree.map(lambda x: np.full(x.shape, np.nan, np.float32), good.params)
    path = tmp_path / "diverged.msgpack"
    save(type(good)(params=bad, norm=good.norm, config=good.config), path)
    with pytest.raises(ValueError, match="NaN or inf") as caught:
        load(path)
    assert str(caught.value).startswith(f"{path}: damaged battery model file")


def test_the_shipped_battery_models_keep_their_weights_bit_for_bit_when_saved_again(tmp_path):
    import jax

    from eahrl.battery import load, load_shipped, save

    for name in ("power-sim", "power-m100"):
        shipped = load_shipped(name)
        save(shipped, tmp_path / f"{name}.msgpack")
        again = load(tmp_path / f"{name}.msgpack")
        for a, b in zip(jax.tree.leaves((shipped.params, shipped.norm)),
                        jax.tree.leaves((again.params, again.norm)), strict=True):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
