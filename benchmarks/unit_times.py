"""Where a reproduction's wall time went, unit by unit, over all its starts.

    python benchmarks/unit_times.py results/paper/start1.log results/paper/start2.log ...

Reads the progress lines that ``eahrl reproduce`` prints to stderr (``[3/15] train sac seed 0:
resumed in 347 s``), one log per start, and prints a Markdown table: each unit's seconds in
each start (``kept`` where a start found it finished) and its total. A unit a start was
stopped in the middle of is not in that start's log, so its seconds there are missing and
the table marks it ``cut``: its total undercounts by that part.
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
    starts = [read(log) for log in logs]
    names = list(dict.fromkeys(u for s in starts for u in s))
    header = ["unit", *(f"start {i + 1}" for i in range(len(logs))), "total s"]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for name in names:
        cells, total, resumed = [], 0, False
        for start in starts:
            status, seconds = start.get(name, (None, None))
            resumed |= status == "resumed"
            if seconds is not None:
                total += seconds
                cells.append(f"{seconds:,} ({status})")
            else:
                cells.append(status or "-")
        # a unit first logged as resumed began in a start that was stopped while it ran
        cut = " + cut" if resumed else ""
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {total:,}{cut} |")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python benchmarks/unit_times.py START1.log [START2.log ...]")
    print(table([Path(a) for a in sys.argv[1:]]))
