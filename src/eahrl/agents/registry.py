"""The registry: the one place where the algorithms are named.

The CLI (``eahrl train --algo``, its help, ``export-agent``, ``evaluate --checkpoint``, ``bench
train``), ``eahrl reproduce`` (its rows: the records with ``in_protocol``), its report and the
agent loader all read it. Adding an algorithm is one new module under ``eahrl/agents/`` that
ends with an :class:`~eahrl.agents.algorithm.Algorithm` record, and one line here
(``docs/architecture.md``, "Adding an algorithm").
"""

from __future__ import annotations

from dataclasses import replace

from eahrl.agents import hac, sac, sac_her
from eahrl.agents.algorithm import Algorithm, UpdateLevel
from eahrl.agents.eahrl import trainer as eahrl


def _hac_levels(trainer: hac.HACTrainer) -> tuple[UpdateLevel, ...]:
    cfg = trainer.config
    return (UpdateLevel("low", ((trainer.low, cfg.low.batch_size),), "low_updates"),
            UpdateLevel("high", ((trainer.high, cfg.high.batch_size),), "high_updates"))


def _eahrl_levels(trainer: eahrl.HierarchicalTrainer) -> tuple[UpdateLevel, ...]:
    # an HLC update trains the choice and the budget head on one sample
    cfg, agents = trainer.config, trainer.agents
    return (UpdateLevel("LLC", ((agents.llc, cfg.llc.batch_size),), "llc_updates"),
            UpdateLevel("HLC", ((agents.hlc, cfg.hlc.batch_size),
                                (agents.budget, cfg.hlc.batch_size)), "hlc_updates"))


ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in (
    replace(eahrl.ALGORITHM, update_levels=_eahrl_levels),
    replace(hac.ALGORITHM, update_levels=_hac_levels),
    sac.ALGORITHM,
    sac_her.ALGORITHM,
)}
"""Every algorithm, the paper's order: the proposed EA-HRL, HAC + SAC, flat SAC, SAC + HER."""


def get_algorithm(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        raise ValueError(f"--algo: unknown algorithm {name!r} (known: {', '.join(ALGORITHMS)})")
    return ALGORITHMS[name]
