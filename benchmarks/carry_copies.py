"""Which carried arrays a training chunk's optimized program copies in each loop iteration,
and who reads the copies (docs/rl.md, "One core per unit"):

    taskset -c 0 .venv/bin/python benchmarks/carry_copies.py eahrl --dump /tmp/hlo_eahrl

Compiles the paper budget's chunk of ALGO (`make_unit_trainer(ALGO, paper)`, one seed, the
program `eahrl train` runs) with XLA's optimized HLO dumped to ``--dump``, without the
compilation cache (a cached program is not compiled, so nothing would be dumped). Then, for
every ``while`` loop of the program, it lists the ``copy`` instructions that read one of the
loop's carried values (through bitcasts): the state leaf the value is (its path in the
chunk's state, traced from the program's parameters through the enclosing loops), its shape
and bytes, and the source lines of the copy's readers. A carried array copied in every
iteration is memory traffic the bare update does not have; the readers say why XLA keeps the
old value alive next to the new one. ``--hlo FILE`` analyses a dump made before instead of
compiling.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections import defaultdict
from pathlib import Path

INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?(?P<name>[\w.\-]+)\s*=\s*(?P<shape>.+?)\s+"
                   r"(?P<op>[\w\-]+)\((?P<args>.*?)\)(?P<rest>.*)$")
COMP = re.compile(r"^(?:ENTRY\s+)?%?(?P<name>[\w.\-]+)\s*(?:\(|\{)")
OPERAND = re.compile(r"%([\w.\-]+)")
DTYPE_BYTES = {"f32": 4, "s32": 4, "u32": 4, "pred": 1, "f16": 2, "bf16": 2, "s8": 1,
               "u8": 1, "f64": 8, "s64": 8, "u64": 8}


def shape_bytes(shape: str) -> int:
    total = 0
    for dtype, dims in re.findall(r"(\w+)\[([\d,]*)\]", shape):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        total += n * DTYPE_BYTES.get(dtype, 4)
    return total


def frames(text: str) -> dict[int, str]:
    """Stack frame id -> its eahrl source lines, innermost first ("trainer.py:466 <
    loop.py:180"), from the module's FileNames / FileLocations / StackFrames tables."""
    tables, section = {"FileNames": {}, "FileLocations": {}, "StackFrames": {}}, None
    for line in text.splitlines():
        if line.strip() in tables:
            section = line.strip()
            continue
        m = re.match(r"^(\d+) (.*)$", line)
        if section and m:
            tables[section][int(m[1])] = m[2]
        elif not line.strip():
            continue
        else:
            section = None
    files = {k: v.strip('"') for k, v in tables["FileNames"].items()}
    locations = {}
    for k, v in tables["FileLocations"].items():
        f, ln = re.search(r"file_name_id=(\d+)", v), re.search(r"\bline=(\d+)", v)
        if f and ln:
            locations[k] = (files.get(int(f[1]), "?"), int(ln[1]))
    parents = {}
    for k, v in tables["StackFrames"].items():
        loc, parent = re.search(r"file_location_id=(\d+)", v), re.search(
            r"parent_frame_id=(\d+)", v)
        parents[k] = (int(loc[1]) if loc else None, int(parent[1]) if parent else 0)
    out = {}
    for k in parents:
        chain, seen, f = [], set(), k
        while f in parents and f not in seen:
            seen.add(f)
            loc, parent = parents[f]
            file, line = locations.get(loc, ("?", 0))
            if "/eahrl/" in file and "/site-packages/" not in file:
                chain.append(f"{Path(file).name}:{line}")
            f = parent
        out[k] = " < ".join(chain[:3])
    return out


def parse(text: str):
    """Computations of an HLO module: name -> list of instruction dicts (in text order)."""
    comps, current, entry = {}, None, None
    for line in text.splitlines():
        if not line.startswith(" ") and line.rstrip().endswith("{"):
            m = COMP.match(line)
            if m:
                current = m["name"]
                comps[current] = []
                if line.startswith("ENTRY"):
                    entry = current
            continue
        if line.startswith("}"):
            current = None
            continue
        m = INSTR.match(line)
        if m and current is not None:
            rest = m["rest"]
            ins = {"name": m["name"], "shape": m["shape"], "op": m["op"],
                   "operands": OPERAND.findall(m["args"]), "rest": rest,
                   "root": line.lstrip().startswith("ROOT")}
            idx = re.search(r"index=(\d+)", rest)
            ins["index"] = int(idx[1]) if idx else None
            num = re.match(r"\s*(\d+)\s*$", m["args"]) if m["op"] == "parameter" else None
            ins["param_number"] = int(num[1]) if num else None
            body = re.search(r"body=%?([\w.\-]+)", rest)
            ins["body"] = body[1] if body else None
            frame = re.search(r"stack_frame_id=(\d+)", rest)
            op_name = re.search(r'op_name="([^"]+)"', rest)
            ins["frame"] = int(frame[1]) if frame else None
            ins["op_name"] = op_name[1] if op_name else None
            comps[current].append(ins)
    return comps, entry


def origins(comps, entry, leaf_names):
    """For every while body: carried tuple index -> the state leaf it holds, where it is a
    parameter passed through (None where the loop computes it)."""
    by_name = {c: {i["name"]: i for i in ins} for c, ins in comps.items()}
    result = {}

    def source_of(comp, name, outer_map):
        """The leaf a value of ``comp`` is: an entry parameter or an enclosing loop's element."""
        seen = 0
        ins = by_name[comp].get(name)
        while ins is not None and seen < 50:
            seen += 1
            if ins["op"] == "parameter":
                if comp == entry and ins["param_number"] is not None:
                    return leaf_names.get(ins["param_number"])
                return None
            if ins["op"] == "get-tuple-element":
                base = by_name[comp].get(ins["operands"][0])
                if base is not None and base["op"] == "parameter" and comp != entry:
                    return outer_map.get(ins["index"])
                if base is not None and base["op"] == "while":
                    # a loop's output element k is the state leaf its carried element k is
                    return loop_init(comp, base, outer_map).get(ins["index"])
                return None
            if ins["op"] in ("bitcast", "copy", "reshape") and ins["operands"]:
                ins = by_name[comp].get(ins["operands"][0])
                continue
            return None
        return None

    def loop_init(comp, loop, outer_map):
        """Carried element -> state leaf of ``loop`` (a while instruction of ``comp``)."""
        if loop["body"] in result:
            return result[loop["body"]]
        init = by_name[comp].get(loop["operands"][0])
        mapping = {}
        if init is not None and init["op"] == "tuple":
            for k, operand in enumerate(init["operands"]):
                mapping[k] = source_of(comp, operand, outer_map)
        result[loop["body"]] = mapping
        return mapping

    def walk(comp, outer_map):
        for ins in comps[comp]:
            if ins["op"] == "while" and ins["body"] is not None:
                walk(ins["body"], loop_init(comp, ins, outer_map))
    walk(entry, {})
    return result


def carried_copies(comps, body, frame_names):
    """Copies in ``body`` whose operand is (through bitcasts) an element of its parameter."""
    by_name = {i["name"]: i for i in comps[body]}
    users = defaultdict(list)
    for i in comps[body]:
        for o in i["operands"]:
            users[o].append(i)
    out = []
    for ins in comps[body]:
        if ins["op"] != "copy":
            continue
        src = by_name.get(ins["operands"][0]) if ins["operands"] else None
        while src is not None and src["op"] == "bitcast":
            src = by_name.get(src["operands"][0])
        if src is None or src["op"] != "get-tuple-element":
            continue
        base = by_name.get(src["operands"][0])
        if base is None or base["op"] != "parameter":
            continue
        readers = sorted({frame_names.get(u["frame"]) or u["op_name"] or u["op"]
                          for u in users[ins["name"]]})
        out.append({"index": src["index"], "shape": ins["shape"],
                    "bytes": shape_bytes(ins["shape"]), "readers": readers,
                    "to_root": any(u["root"] for u in users[ins["name"]])})
    return out


def leaf_names_of(state_shapes) -> dict[int, str]:
    import jax

    paths = jax.tree_util.tree_flatten_with_path(state_shapes)[0]
    return {k: jax.tree_util.keystr(p) for k, (p, _) in enumerate(paths)}


def chunk_program(algo: str, dump: Path | None):
    """The paper unit's jitted chunk and its state's shapes; ``dump``: XLA dumps there."""
    if dump is not None:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + f" --xla_dump_to={dump} --xla_dump_hlo_as_text")
    import jax

    from eahrl.experiments.protocol import get_budget
    from eahrl.experiments.reproduce import make_unit_trainer
    from eahrl.rl.programs import seed_programs

    trainer = make_unit_trainer(algo, get_budget("paper"))
    keys = jax.random.PRNGKey(0)[None]
    init, chunk = seed_programs(trainer, 1)
    return chunk, jax.eval_shape(init, keys)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("algo", help="a registered algorithm or ablation row, e.g. eahrl")
    ap.add_argument("--dump", type=Path, default=Path("/tmp/hlo_dump"))
    ap.add_argument("--hlo", type=Path, default=None,
                    help="analyse this *after_optimizations.txt instead of compiling")
    ap.add_argument("--min-bytes", type=int, default=4096,
                    help="list only copies of at least this many bytes")
    args = ap.parse_args(argv)
    chunk, shapes = chunk_program(args.algo, None if args.hlo else args.dump)
    names = leaf_names_of(shapes)
    if args.hlo is None:
        chunk.lower(shapes).compile()
        files = sorted(args.dump.glob("*after_optimizations.txt"))
        if not files:
            sys.exit(f"no optimized HLO in {args.dump}")
        hlo = max(files, key=lambda f: f.stat().st_size)  # the chunk is the largest program
    else:
        hlo = args.hlo
    text = hlo.read_text()
    comps, entry = parse(text)
    frame_names = frames(text)
    maps = origins(comps, entry, names)
    print(f"{hlo.name}: {len(comps)} computations, {len(maps)} while loops")
    for body, mapping in maps.items():
        copies = [c for c in carried_copies(comps, body, frame_names)
                  if c["bytes"] >= args.min_bytes]
        if not copies:
            continue
        total = sum(c["bytes"] for c in copies)
        print(f"\nloop body {body}: {len(copies)} copies of carried arrays, "
              f"{total / 1e6:.2f} MB per iteration")
        for c in sorted(copies, key=lambda c: -c["bytes"]):
            leaf = mapping.get(c["index"]) or f"(element {c['index']}, computed in the loop)"
            print(f"  {c['bytes'] / 1e3:8.1f} kB {c['shape'].split('{')[0]:<22} {leaf}"
                  f"{'  -> root' if c['to_root'] else ''}")
            print(f"             read by: {', '.join(c['readers'][:6])}")


if __name__ == "__main__":
    main()
