"""The registry: the one place where the algorithms are named.

The CLI (``eahrl train --algo``, its help, ``export-agent``, ``evaluate --checkpoint``, ``bench
train``), ``eahrl reproduce`` (its rows: the records with ``in_protocol``), its report and the
agent loader all read it. Adding an algorithm is one new module under ``eahrl/agents/`` that
ends with an :class:`~eahrl.agents.algorithm.Algorithm` record, and one line here
(``docs/architecture.md``, "Adding an algorithm").
"""

from __future__ import annotations

from eahrl.agents import hac, sac, sac_her
from eahrl.agents.algorithm import Algorithm
from eahrl.agents.eahrl import trainer as eahrl

ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in (
    eahrl.ALGORITHM,
    hac.ALGORITHM,
    sac.ALGORITHM,
    sac_her.ALGORITHM,
)}
"""Every algorithm, the paper's order: the proposed EA-HRL, HAC + SAC, flat SAC, SAC + HER."""


def get_algorithm(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        raise ValueError(f"--algo: unknown algorithm {name!r} (known: {', '.join(ALGORITHMS)})")
    return ALGORITHMS[name]
