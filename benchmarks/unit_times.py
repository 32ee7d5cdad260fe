"""Where a reproduction's wall time went, unit by unit, over every invocation that made it.

    python benchmarks/unit_times.py results/paper/reproduce_*.log

A reproduction that was stopped and resumed (the same ``eahrl reproduce`` command again) has
one stderr log per invocation. This reads the progress lines of each (``[3/15] train sac seed
0: resumed in 347 s``), in the order given, and prints a Markdown table: each unit's seconds in
each log (``kept`` where that invocation found it finished) and its total. A unit that an
invocation was stopped in the middle of is not in that log, so its seconds there are missing
and the table marks it ``cut``: its total undercounts by that part.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

LINE = re.compile(r"^\[\d+/\d+\] (?P<unit>(train|eval) .+?): (?P<status>trained|resumed|"
                  r"evaluated|kept)(?: in (?P<seconds>\d+) s)?")


def read(log: Path) -> dict[str, tuple[str, int | None]]:
    units = {}
    for line in log.read_text().splitlines():
        m = LINE.match(line)
        if m:
            seconds = m["seconds"]
            units[m["unit"]] = (m["status"], None if seconds is None else int(seconds))
    return units


def table(logs: list[Path]) -> str:
    parts = [read(log) for log in logs]
    names = list(dict.fromkeys(u for s in parts for u in s))
    header = ["unit", *(f"log {i + 1}" for i in range(len(logs))), "total s"]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for name in names:
        cells, total, resumed = [], 0, False
        for part in parts:
            status, seconds = part.get(name, (None, None))
            resumed |= status == "resumed"
            if seconds is not None:
                total += seconds
                cells.append(f"{seconds:,} ({status})")
            else:
                cells.append(status or "-")
        # a unit first logged as resumed began in an invocation that was stopped while it ran
        cut = " + cut" if resumed else ""
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {total:,}{cut} |")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python benchmarks/unit_times.py LOG [LOG ...]")
    print(table([Path(a) for a in sys.argv[1:]]))
