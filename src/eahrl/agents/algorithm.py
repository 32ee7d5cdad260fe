"""What the registry knows of an algorithm: an :class:`Algorithm` record, one per agent module.

    algo = get_algorithm("eahrl")                                  # eahrl.agents.registry
    config = algo.build_config({"learning_rate": 1e-4}, ["horizon=10"])
    trainer = algo.make_trainer(config, "train", LoopConfig(n_envs=4))
    trainer = algo.from_description(json.load(open("runs/x/config.json"))["build"])

Shared options (:data:`SHARED_OPTIONS`: ``eahrl train`` flags and the settings of a
reproduction budget) reach each algorithm's config through its :attr:`Algorithm.options`:
the config fields they set. An option an algorithm does not list is refused with one line,
never silently dropped. Any field, listed or not, is reachable as ``--set path=value``
(:mod:`eahrl.agents.settings`).

A record also says what the programs around training need of its algorithm: the SAC levels its
loop updates (:attr:`Algorithm.update_levels`, which ``eahrl bench train`` times against their
bare updates; the default reads a single-level :mod:`eahrl.rl.loop` trainer) and whether it is
a row of the paper's protocol (:attr:`Algorithm.in_protocol`, the rows of ``eahrl reproduce``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from eahrl.agents import settings

if TYPE_CHECKING:  # annotations only: the CLI reads SHARED_OPTIONS without importing JAX
    from eahrl.rl.driver import LoopConfig, Trainer
    from eahrl.rl.sac import SAC

SHARED_OPTIONS = {
    "hidden": "Hidden widths of every network, comma-separated.",
    "buffer_size": "Replay capacity per seed (the low level's, for the hierarchies).",
    "batch_size": "Transitions per gradient update.",
    "learning_rate": "Adam step size (the low level's, for the hierarchies).",
    "learning_starts": "Random steps before updates start.",
    "her_strategy": "HER strategies, comma-separated: future, final, episode, failure.",
    "n_sampled_goal": "HER goals per real one.",
    "no_predictor": "eahrl ablation: no B_est, no feasibility help, no λ term.",
    "no_her": "eahrl ablation: low-level replay without hindsight relabeling.",
    "switch": "eahrl: budget source: never (predictor), always (HLC's ΔB), adaptive.",
    "switch_min_episodes": "eahrl: episodes before the adaptive switch may happen.",
}


def _same(value):
    return value


@dataclass(frozen=True)
class Option:
    """A shared option mapped onto config fields (all set to ``convert(value)``)."""

    paths: tuple[str, ...]
    convert: Callable[[Any], Any] = _same


@dataclass(frozen=True)
class UpdateLevel:
    """One level of an algorithm's updates, as its loop runs them."""

    name: str
    """The level's name in the record's update counts (:attr:`Algorithm.updates`)."""
    parts: tuple[tuple[SAC, int], ...]
    """(network, batch size) of each SAC that one update of this level trains."""
    counter: str
    """The field of the loop's chunk sums that counts this level's updates."""


def single_sac_level(trainer) -> tuple[UpdateLevel, ...]:
    """The one level of a :func:`eahrl.rl.loop.make_train` trainer: its SAC, updated every
    vector step (the level :attr:`Algorithm.updates` names ``SAC`` by default)."""
    return (UpdateLevel("SAC", ((trainer.sac, trainer.config.sac.batch_size),), "updates"),)


@dataclass(frozen=True)
class Algorithm:
    name: str
    """Registry key and ``--algo`` value."""
    summary: str
    """One line for ``eahrl train --help``."""
    label: str
    """Its name in tables and figures."""
    config_type: type
    """The frozen dataclass of the algorithm's settings."""
    make_trainer: Callable[[Any, str, LoopConfig], Trainer]
    """(config, scenario: preset, TOML file or toy name, loop) -> a driver-ready trainer."""
    from_description: Callable[[dict], Trainer]
    """A trainer rebuilt from its :meth:`~eahrl.rl.driver.Trainer.describe` output."""
    options: Mapping[str, Option] = field(default_factory=dict)
    """Which shared options it takes, and the fields they set."""
    max_envs: int | None = None
    """Largest ``n_envs`` its loop supports (None: any)."""
    updates: Callable[[Any], Mapping[str, float]] | None = None
    """config -> gradient updates per vector step of each level it trains (the data
    protocol table of docs/reproduce.md); None: one SAC update per vector step."""
    update_levels: Callable[[Trainer], tuple[UpdateLevel, ...]] = single_sac_level
    """trainer -> the SAC levels its loop updates, one per key of :attr:`updates`, read from
    the trainer's own networks (``eahrl bench train`` times each against its bare updates)."""
    in_protocol: bool = True
    """A row of the paper's protocol: ``eahrl reproduce`` trains and evaluates it."""

    def updates_per_vector_step(self, config) -> dict[str, float]:
        return dict(self.updates(config)) if self.updates else {"SAC": 1.0}

    def build_config(self, options: Mapping[str, Any] | None = None,
                     sets: list[str] | tuple[str, ...] = ()):
        """The default config with the given shared options (None: not given) and then the
        ``path=value`` assignments applied."""
        config = self.config_type()
        for name, value in (options or {}).items():
            if value is None:
                continue
            if name not in self.options:
                flag = "--" + name.replace("_", "-")
                raise ValueError(f"{flag}: {self.name} does not use it (it takes: "
                                 f"{', '.join(sorted(self.options)) or 'none'}; any setting "
                                 f"with --set FIELD=VALUE)")
            option = self.options[name]
            for path in option.paths:
                config = settings.override(config, path, option.convert(value))
        return settings.apply_sets(config, list(sets))

    def config_from_dict(self, data: dict, where: str = ""):
        """The config a description's ``data`` holds (:func:`settings.from_dict`; ``where``:
        its place in the file, which errors name)."""
        return settings.from_dict(self.config_type, data, where)
