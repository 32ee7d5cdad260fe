"""Sum the per-test XLA compilation counts that ``EAHRL_TEST_COMPILE_LOG`` writes, per file.

    EAHRL_TEST_COMPILE_LOG=/tmp/compiles JAX_COMPILATION_CACHE_DIR=$(mktemp -d) \
        .venv/bin/pytest -q -n 2 --dist loadfile
    .venv/bin/python tests/compile_report.py /tmp/compiles

Prints a Markdown table: compilations and compile seconds per test file, most first.
"""

from __future__ import annotations

import collections
import glob
import json
import sys


def main(prefix: str) -> None:
    count: collections.Counter = collections.Counter()
    seconds: collections.Counter = collections.Counter()
    for path in glob.glob(f"{prefix}.*.json"):
        for nodeid, (n, s) in json.load(open(path)).items():
            name = nodeid.split("::")[0]
            count[name] += n
            seconds[name] += s
    print("| file | compilations | compile s |")
    print("| --- | --- | --- |")
    for name, s in seconds.most_common():
        print(f"| {name} | {count[name]} | {s:.0f} |")
    print(f"| all | {sum(count.values())} | {sum(seconds.values()):.0f} |")


if __name__ == "__main__":
    main(sys.argv[1])
