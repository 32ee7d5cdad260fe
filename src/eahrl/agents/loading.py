"""Any trained agent as a :class:`~eahrl.policies.Policy`: from a run directory, or shipped.

    policy, info = load_run_policy(Path("runs/sac"))          # sac, sac_her, eahrl or hac run
    export_agent(Path("runs/eahrl"), "my_agent")         # -> data/agents/my_agent/
    policy, info = load_pretrained("eahrl")              # a shipped agent, no network

A training run directory holds everything (replay buffers, optimiser states) so that it can
resume; a shipped agent holds only what acting needs: the actor parameters of each level
(and, for ``eahrl``, the switch flag and the feasibility margin the policy reads), in one
flax msgpack file, plus ``config.json`` to rebuild the networks and the sha256 of the
parameters file (``params_sha256``), checked when it loads: a damaged or mixed folder is
refused. An agent folder is written whole beside its place and renamed in
(:func:`eahrl.io.write_folder`), so an export cut short leaves the old agent or the new one,
never a mix; agents exported before the checksum load unchecked. Every run directory's
``config.json`` holds its trainer's description, which the registry's algorithm rebuilds the
trainer from; directories written before the one driver (hierarchical runs with the
description at the top level, flat runs with none, whose checkpoint fingerprint holds it) are
still read. Every file is read whole: a field missing or of another type is a one-line
ValueError naming the file and the field (only the settings an algorithm's config lists in
``ADDED_SETTINGS`` may be absent, :func:`eahrl.agents.settings.from_dict`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path

import jax
import numpy as np

from eahrl import io
from eahrl.agents.registry import ALGORITHMS, get_algorithm
from eahrl.agents.settings import FLIGHT_SETTINGS, check_fields
from eahrl.policies import Policy
from eahrl.rl.driver import get_path, parts_namespace

FORMAT = "eahrl-agent/1"
PARAMS_FILE = "params.msgpack"
CHECKSUM_KEY = "params_sha256"
"""The ``config.json`` key holding the sha256 of :data:`PARAMS_FILE` (absent before it)."""
AGENTS_DIR = Path(__file__).resolve().parent.parent / "data" / "agents"
"""Where shipped agents live (package data): ``<name>/config.json`` and ``params.msgpack``."""


def user_agents_dir() -> Path:
    """Where ``export-agent`` writes by default: ``$EAHRL_AGENTS_DIR``, else
    ``$XDG_DATA_HOME/eahrl/agents`` (``~/.local/share/eahrl/agents``)."""
    if os.environ.get("EAHRL_AGENTS_DIR"):
        return Path(os.environ["EAHRL_AGENTS_DIR"])
    data = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(data) / "eahrl" / "agents"


AGENT_FIELDS = {"format": str, "name": str, "algo": str, "parts": tuple[str, ...],
                "build": dict, "source": dict}
"""What every exported agent's ``config.json`` holds (``flown_with`` and ``trained_with``
only where it flies with other settings than it trained with)."""
RUN_FIELDS = {"algo": str, "build": dict, "fingerprint": str, "seeds": tuple[int, ...]}
"""What a run's ``config.json`` holds since the one driver."""


@contextlib.contextmanager
def _naming(path: Path):
    """A ValueError raised inside names ``path``: the file the user opens to mend it."""
    try:
        yield
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _build(algo: str, build: dict, source: Path):
    """The trainer of ``algo`` from its description (what its ``describe()`` wrote) in the
    file ``source``; a description it cannot rebuild is refused in one line naming it."""
    with _naming(source):
        if algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {algo!r} (known: {', '.join(ALGORITHMS)})")
        return get_algorithm(algo).from_description(build)


def _checkpoint_meta(ckpt_dir: Path) -> dict:
    """The JSON metadata of the latest training checkpoint (its fingerprint among it)."""
    import orbax.checkpoint as ocp

    from eahrl.rl.checkpoint import latest_step

    step = latest_step(ckpt_dir)
    if step is None:
        raise ValueError(f"{ckpt_dir.parent}: no checkpoint to load")
    options = ocp.CheckpointManagerOptions(enable_async_checkpointing=False)
    try:
        with ocp.CheckpointManager(ckpt_dir.resolve(), options=options,
                                   item_names=("state", "meta")) as manager:
            meta = manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return dict(meta["meta"])
    except Exception as exc:  # orbax raises many kinds on damaged files
        raise ValueError(f"checkpoint {ckpt_dir / str(step)}: unreadable metadata "
                         f"{ckpt_dir / str(step) / 'meta'} ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:80]})") from None


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return data


def _describe(run_dir: Path) -> tuple[str, dict, str, list]:
    """(algo, build description, checkpoint fingerprint, seeds) of a run directory."""
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    config_path = run_dir / "config.json"
    if config_path.exists():
        describe = _read_json(config_path)
        if "build" in describe:  # every run since the one driver
            with _naming(config_path):
                run = check_fields(describe, RUN_FIELDS)
            return run["algo"], run["build"], run["fingerprint"], list(run["seeds"])
        if describe.get("algo") in ("eahrl", "hac"):  # earlier hierarchical runs
            with _naming(config_path):
                run = check_fields(describe, {k: v for k, v in RUN_FIELDS.items()
                                              if k != "build"})
            return run["algo"], describe, run["fingerprint"], list(run["seeds"])
    # earlier flat runs: the checkpoint's fingerprint describes the task and the SAC config
    meta = _checkpoint_meta(run_dir / "checkpoints")
    fingerprint = json.loads(meta["fingerprint"])
    algo = fingerprint.get("algo")
    if algo not in ALGORITHMS:
        raise ValueError(f"{run_dir}: unknown algorithm {algo!r} in its checkpoint")
    return algo, fingerprint, meta["fingerprint"], list(fingerprint["seeds"])


def _restore_parts(run_dir: Path, seed_index: int) -> tuple[str, dict, object, dict, dict]:
    """(algo, build, trainer, {path: params of seed ``seed_index``}, where they come from) of
    a run; where: the seed, and the checkpoint's number and its steps and episodes."""
    from eahrl.rl.checkpoint import restore_checkpoint

    run_dir = Path(run_dir)
    algo, build, fingerprint, seeds = _describe(run_dir)
    n_seeds = len(seeds)
    if not 0 <= seed_index < n_seeds:
        raise ValueError(f"--seed-index: {run_dir} has {n_seeds} seed(s), got {seed_index}")
    trainer = _build(algo, build, run_dir / "config.json")
    template = jax.eval_shape(jax.vmap(trainer.init),
                              jax.numpy.zeros((n_seeds, 2), jax.numpy.uint32))
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    state, meta = restore_checkpoint(run_dir / "checkpoints", template, fingerprint)
    parts = {p: jax.tree_util.tree_map(lambda x: np.asarray(x)[seed_index], get_path(state, p))
             for p in trainer.policy_parts}
    return algo, build, trainer, parts, _taken_at(trainer, state, meta, seed_index,
                                                  seeds[seed_index])


def _taken_at(trainer, state, meta: dict, seed_index: int, seed) -> dict:
    # from the checkpoint itself: an unfinished run has no summary.json yet
    where = {"seed": seed, "checkpoint": meta.get("host", {}).get("checkpoint")}
    # the state counts vector steps, each one step of every environment
    where["steps"] = int(np.asarray(state.steps)[seed_index]) * trainer.n_envs
    where["episodes"] = int(np.asarray(state.episodes)[seed_index])
    return where


def load_run_policy(run_dir: Path, seed_index: int = 0) -> tuple[Policy, dict]:
    """The trained agent of a run directory (``eahrl train --out``; latest checkpoint, seed
    ``seed_index``) as a deterministic Policy, and ``{"algo", "source"}``."""
    algo, _, trainer, parts, _ = _restore_parts(Path(run_dir), seed_index)
    return trainer.policy(parts_namespace(parts)), {"algo": algo, "source": str(run_dir),
                                                    "seed_index": seed_index}




def with_flight_settings(config: dict, assignments: list[str] | tuple[str, ...]) -> dict:
    """An agent's ``config.json`` with each ``FIELD=VALUE`` of
    :data:`~eahrl.agents.settings.FLIGHT_SETTINGS` set; ``flown_with`` records the values
    flown, ``trained_with`` those it was trained with."""
    if not assignments:
        return config
    from eahrl.agents.settings import from_dict, override

    algo = config.get("algo")
    allowed = FLIGHT_SETTINGS.get(algo, ())
    if not allowed:
        raise ValueError(f"--fly-with: a {algo} agent has no flight settings")
    settings = dict(config["build"]["config"])
    cfg = from_dict(get_algorithm(algo).config_type, settings)
    flown, trained = dict(config.get("flown_with", {})), dict(config.get("trained_with", {}))
    for item in assignments:
        path, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not path:
            raise ValueError(f"--fly-with: expected FIELD=VALUE, got {item!r}")
        if path not in allowed:
            raise ValueError(f"--fly-with {path}: not a flight setting of {algo} "
                             f"(flight settings: {', '.join(allowed)})")
        trained.setdefault(path, getattr(cfg, path))
        cfg = override(cfg, path, value, f"--fly-with {path}")
        flown[path] = settings[path] = getattr(cfg, path)
    # only the settings given change: a field the file is silent on keeps its meaning (an
    # older run's, filled in when the trainer is rebuilt)
    build = {**config["build"], "config": settings}
    return {**config, "build": build, "flown_with": flown, "trained_with": trained}


def _agent_folder(name: str, agents_dir: Path | None, overwrite: bool,
                  into_package: bool) -> Path:
    """Where an agent called ``name`` is written, after the checks of :func:`export_agent`
    and after removing what an interrupted export left in that agents folder."""
    if not name or not all(c.isalnum() or c in "-_." for c in name) or name.startswith("."):
        raise ValueError(f"--name: letters, digits, '-', '_' and '.' only, got {name!r}")
    if agents_dir is not None and into_package:
        raise ValueError("--agents-dir and --into-package: choose one")
    root = Path(agents_dir) if agents_dir is not None else (
        AGENTS_DIR if into_package else user_agents_dir())
    shipped = root.resolve() == AGENTS_DIR.resolve()
    if not shipped and name in available_agents(AGENTS_DIR):
        raise ValueError(f"--name {name}: a shipped agent's name (--pretrained {name} loads "
                         "the shipped one); choose another --name, or replace the shipped "
                         "agent with --into-package --overwrite")
    # before the check for an agent already there: an export that died between its renames
    # left that agent aside, and it is put back
    io.remove_strays(root)
    if (root / name / "config.json").exists() and not overwrite:
        what = "a shipped agent" if shipped else "an agent"
        raise ValueError(f"{root / name} holds {what} already; replace it with --overwrite")
    return root / name


def _write_agent(out: Path, params: bytes, config: dict) -> Path:
    """Put the agent folder ``out`` in place whole (see :func:`eahrl.io.write_folder`)."""
    config = {**config, CHECKSUM_KEY: hashlib.sha256(params).hexdigest()}
    return io.write_folder(out, {PARAMS_FILE: params,
                                 "config.json": io.json_text(config).encode()})


def _refuse_if_written(run_dir: Path) -> None:
    from eahrl.rl.run_dir import writer_of

    who = writer_of(run_dir)
    if who is not None:
        raise ValueError(f"--checkpoint {run_dir}: the run is being written (by {who}, which "
                         f"holds {run_dir / 'run.lock'}); export it once that process has "
                         "finished")


def _final_evaluation(run_dir: Path, seed_index: int) -> dict:
    """What a finished run's summary.json says of seed ``seed_index``'s final evaluation
    ({} while the run has not finished), each field checked."""
    summary_path = run_dir / "summary.json"
    if not summary_path.exists():
        return {}
    summary = _read_json(summary_path)
    with _naming(summary_path):
        fields = check_fields(summary, {"seeds": tuple[int, ...], "per_seed": dict})
        if not 0 <= seed_index < len(fields["seeds"]):
            raise ValueError(f"seeds: no seed at index {seed_index}")
        seed = fields["seeds"][seed_index]
        per_seed = check_fields(fields["per_seed"], {str(seed): dict}, "per_seed.")[str(seed)]
        per_seed = check_fields(per_seed, {"steps": int, "final": dict}, f"per_seed.{seed}.")
    return {"final_evaluation": per_seed["final"], "final_evaluation_steps": per_seed["steps"]}


def export_agent(run_dir: Path, name: str, seed_index: int = 0,
                 agents_dir: Path | None = None, overwrite: bool = False,
                 into_package: bool = False, fly_with: tuple[str, ...] = ()) -> Path:
    """Write the acting part of a run's agent to ``agents_dir/name`` (default: the user's
    folder, :func:`user_agents_dir`; ``into_package``: the package's shipped agents):
    ``params.msgpack`` (flax msgpack) and ``config.json``, the checkpoint's steps and episodes
    among its ``source``. An existing agent of that name is replaced only with ``overwrite``;
    a shipped agent's name is refused outside the package (``--pretrained`` would load the
    shipped one), and so is a run that a live process is still writing. ``fly_with``: flight
    settings (:func:`with_flight_settings`)."""
    from flax import serialization

    out = _agent_folder(name, agents_dir, overwrite, into_package)
    run_dir = Path(run_dir)
    _refuse_if_written(run_dir)
    algo, build, trainer, parts, taken = _restore_parts(run_dir, seed_index)
    _refuse_if_written(run_dir)  # it may have started while its checkpoint was read
    state = {path: serialization.to_state_dict(value) for path, value in parts.items()}
    source = {"run_dir": str(run_dir), "seed_index": seed_index, **taken,
              **_final_evaluation(run_dir, seed_index)}
    config = {"format": FORMAT, "name": name, "algo": algo, "parts": list(trainer.policy_parts),
              "build": build, "source": source}
    return _write_agent(out, serialization.msgpack_serialize(state),
                        with_flight_settings(config, fly_with))


def reexport_agent(name_or_path: str | Path, name: str, fly_with: tuple[str, ...] = (),
                   agents_dir: Path | None = None, overwrite: bool = False,
                   into_package: bool = False) -> Path:
    """An exported or shipped agent written again as ``name``, with other flight settings:
    the same parameters, checked to load first."""
    folder = resolve_pretrained(name_or_path)
    load_pretrained(folder, fly_with=fly_with)  # it loads and flies with these settings
    out = _agent_folder(name, agents_dir, overwrite, into_package)
    config = with_flight_settings(_read_json(folder / "config.json"), fly_with)
    params = _read_params(folder, config)  # the bytes checked, not others read after
    return _write_agent(out, params, {**config, "name": name})


def _read_params(folder: Path, config: dict) -> bytes:
    """The agent's parameters file, checked against the sha256 its config.json records."""
    path = folder / PARAMS_FILE
    try:
        params = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: not readable ({exc.strerror or type(exc).__name__})") \
            from None
    want = config.get(CHECKSUM_KEY)
    if want is not None and hashlib.sha256(params).hexdigest() != want:
        raise ValueError(f"{path}: does not match the sha256 in {folder / 'config.json'}; the "
                         "agent is damaged or half-written, export it again")
    return params


def available_agents(agents_dir: Path | None = None) -> list[str]:
    root = Path(agents_dir or AGENTS_DIR)
    # a name never starts with ".": those are an export's temporary folders
    return sorted(p.parent.name for p in root.glob("*/config.json")
                  if not p.parent.name.startswith(".")) if root.is_dir() else []


def resolve_pretrained(name_or_path: str | Path, agents_dir: Path | None = None) -> Path:
    """The folder of an agent: by name among the shipped ones (they win), then the user's
    exported ones (:func:`user_agents_dir`), else a folder path. With ``agents_dir`` only that
    folder is searched by name."""
    roots = [Path(agents_dir)] if agents_dir is not None else [AGENTS_DIR, user_agents_dir()]
    for root in roots:
        if (root / str(name_or_path) / "config.json").is_file():
            return root / str(name_or_path)
    path = Path(name_or_path)
    if (path / "config.json").is_file():
        return path
    known = sorted({n for root in roots for n in available_agents(root)})
    raise ValueError(f"--pretrained: no agent {str(name_or_path)!r} "
                     f"({'known: ' + ', '.join(known) if known else 'none shipped yet'})")


def _read_agent_config(path: Path) -> dict:
    """An exported agent's ``config.json``, its fields checked (:data:`AGENT_FIELDS`); the
    description in ``build`` is checked where the trainer is rebuilt from it."""
    config = _read_json(path)
    if config.get("format") != FORMAT:
        raise ValueError(f"{path.parent}: not an exported eahrl agent (format "
                         f"{config.get('format')!r})")
    with _naming(path):
        check_fields(config, AGENT_FIELDS)
        check_fields(config, {k: dict for k in ("flown_with", "trained_with") if k in config})
    return config


def load_pretrained(name_or_path: str | Path, agents_dir: Path | None = None,
                    fly_with: tuple[str, ...] = ()) -> tuple[Policy, dict]:
    """A shipped (or exported) agent as a Policy, and its ``config.json``; no network.
    ``fly_with``: flight settings other than its own (:func:`with_flight_settings`)."""
    from flax import serialization

    folder = resolve_pretrained(name_or_path, agents_dir)
    config_path = folder / "config.json"
    config = _read_agent_config(config_path)
    params = _read_params(folder, config)
    # the file's own settings first: an error of the file names it, not --fly-with
    trainer = _build(config["algo"], config["build"], config_path)
    if fly_with:
        config = with_flight_settings(config, fly_with)
        trainer = _build(config["algo"], config["build"], config_path)
    template = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))  # shapes only: no buffer
    try:
        state = serialization.msgpack_restore(params)
    except Exception as exc:  # msgpack raises several kinds on damaged bytes
        raise ValueError(f"{folder / PARAMS_FILE}: unreadable ({type(exc).__name__})") from None
    parts = {}
    for path in trainer.policy_parts:
        want = get_path(template, path)
        if path not in state:
            raise ValueError(f"{folder}: {PARAMS_FILE} lacks {path}")
        value = serialization.from_state_dict(want, state[path])
        got_leaves, got_def = jax.tree_util.tree_flatten(value)
        want_leaves, want_def = jax.tree_util.tree_flatten(want)
        if got_def != want_def or any(np.shape(g) != w.shape
                                      for g, w in zip(got_leaves, want_leaves, strict=True)):
            raise ValueError(f"{folder}: {path} has other shapes than its config's networks")
        parts[path] = jax.tree_util.tree_map(lambda g, w: np.asarray(g, w.dtype), value, want)
    return trainer.policy(parts_namespace(parts)), config
