"""The SHA-256 of every array in a run's last checkpoint, sorted, folded into one digest per
run: two runs whose checkpoints hold the same arrays (parameters, optimiser states, buffers,
environment states) print the same line, even when the runner's tree is ordered otherwise.
  python benchmarks/identity_leaves.py RUN_DIR [RUN_DIR ...]
"""

import hashlib
import json
import logging
import sys
from pathlib import Path

import numpy as np
import orbax.checkpoint as ocp

logging.getLogger("absl").setLevel(logging.ERROR)


def leaf_digests(run: Path) -> list[str]:
    ckpts = sorted((p for p in (run / "checkpoints").iterdir() if p.name.isdigit()),
                   key=lambda p: int(p.name))
    last = ckpts[-1]
    meta = json.loads((last / "meta" / "metadata").read_text())
    tree = ocp.PyTreeCheckpointer().restore((last / "state").resolve())
    out = []
    for name in sorted(tree):
        x = np.asarray(tree[name])
        out.append(hashlib.sha256(f"{x.dtype}{x.shape}".encode() + x.tobytes()).hexdigest())
    # zero-size leaves are not stored; their shapes still count
    out += [f"empty{s}" for s in meta["stored"] if 0 in s[1:] or (s and s[0] == 0)]
    return sorted(out)


for arg in sys.argv[1:]:
    d = leaf_digests(Path(arg))
    print(hashlib.sha256("".join(d).encode()).hexdigest()[:16], len(d), arg)
