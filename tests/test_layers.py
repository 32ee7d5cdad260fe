"""The import layering of src/eahrl: every import (function-local ones too) goes down the layer
order, no modules import each other in a cycle, and every module has a layer.

The imports are read with ``ast``, nothing is imported, so the check takes milliseconds.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "eahrl"

# Each layer may import only from the layers before it and from within itself.
LAYERS: list[list[str]] = [
    ["eahrl.io", "eahrl.telemetry", "eahrl.energy", "eahrl.data"],  # eahrl.data: no code
    ["eahrl.sim"],
    ["eahrl.planner", "eahrl.battery"],
    ["eahrl.policies", "eahrl.rollout", "eahrl.evaluation", "eahrl.family_evaluation",
     "eahrl.viz", "eahrl.envs"],
    ["eahrl.rl"],
    ["eahrl.agents"],
    ["eahrl.experiments", "eahrl.bench"],  # the train bench runs any registered algorithm
    ["eahrl.cli"],
    # The top-level package: it may import whatever it re-exports, and (being the top) may be
    # imported by none of its modules. Matched exactly, not as a prefix of everything.
    ["eahrl"],
]
TOP_PACKAGE = "eahrl"


def layer_of(module: str, layers: list[list[str]] = LAYERS) -> int | None:
    """Index of the layer whose longest package prefix matches ``module``; None when none does."""
    best, best_len = None, -1
    for index, prefixes in enumerate(layers):
        for prefix in prefixes:
            exact_only = prefix == TOP_PACKAGE
            matches = module == prefix or (not exact_only and module.startswith(prefix + "."))
            if matches and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def find_modules(root: Path = SRC) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of the package at ``root``."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = [root.name, *path.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _in_package(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def module_imports(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package modules that ``module`` imports anywhere in its file. Relative imports are
    resolved; ``from pkg import name`` counts as importing ``pkg.name`` when that is a module,
    else ``pkg``. A name that is no module of the package (a module that was moved away) is
    kept as it is written, so the check can report it."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    top = module.partition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                     for alias in node.names]
        else:
            continue
        found.update(name for name in names if _in_package(name, top) and name != module)
    return found


def import_graph(root: Path = SRC) -> tuple[list[str], list[tuple[str, str]]]:
    modules = find_modules(root)
    edges = [(m, t) for m, path in modules.items()
             for t in sorted(module_imports(m, path, modules))]
    return sorted(modules), edges


def strongly_connected(nodes: Iterable[str], edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each sorted; self-loops ignored."""
    graph: dict[str, list[str]] = {n: [] for n in nodes}
    for a, b in edges:
        graph.setdefault(a, [])
        graph.setdefault(b, [])
        if a != b:
            graph[a].append(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[v])
                if low[v] == index[v]:
                    component = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.append(w)
                        if w == v:
                            break
                    components.append(sorted(component))
    return components


def violations(nodes: Iterable[str], edges: Iterable[tuple[str, str]],
               layers: list[list[str]] = LAYERS) -> list[str]:
    """Every breach of the layering, one line each: an upward import ``a -> b``, an import
    cycle (its edges ``a -> b``), a module in no layer, or an import of a module that is not
    among ``nodes`` (it no longer exists)."""
    nodes, edges = list(nodes), sorted(set(edges))
    problems = [f"no layer: {m} (add its package to LAYERS)"
                for m in nodes if layer_of(m, layers) is None]
    known = set(nodes)
    problems += [f"import of a missing module: {a} -> {b}" for a, b in edges if b not in known]
    for a, b in edges:
        la, lb = layer_of(a, layers), layer_of(b, layers)
        if la is not None and lb is not None and lb > la:
            problems.append(f"upward import (layer {la + 1} -> {lb + 1}): {a} -> {b}")
    for component in strongly_connected(nodes, edges):
        if len(component) > 1:
            members = set(component)
            inside = ", ".join(f"{a} -> {b}" for a, b in edges
                               if a in members and b in members and a != b)
            problems.append(f"import cycle {{{', '.join(component)}}}: {inside}")
    return problems


# --- the checker itself, on hand-made graphs -------------------------------------------------

def test_layer_of_uses_the_longest_prefix_and_keeps_the_top_package_exact():
    assert layer_of("eahrl.sim.core") == 1
    assert layer_of("eahrl.planner") == 2
    assert layer_of("eahrl.cli.sim_commands") == 7
    assert layer_of("eahrl") == len(LAYERS) - 1
    assert layer_of("eahrl.nowhere") is None
    assert layer_of("eahrl.simulator") is None  # a prefix matches only at a dot
    assert layer_of("a.b.c", [["a"], ["a.b"]]) == 1


def test_checker_flags_upward_imports_cycles_and_unplaced_modules():
    nodes = ["eahrl.sim.core", "eahrl.planner.plan", "eahrl.policies", "eahrl.rollout",
             "eahrl.cli.x", "eahrl.experiments.report", "eahrl.new_thing"]
    clean = [("eahrl.planner.plan", "eahrl.sim.core"), ("eahrl.policies", "eahrl.planner.plan"),
             ("eahrl.policies", "eahrl.policies"),  # a self-import is no cycle
             ("eahrl.rollout", "eahrl.policies"), ("eahrl.cli.x", "eahrl.rollout")]
    assert violations(nodes[:-1], clean) == []
    found = violations(nodes, clean + [
        ("eahrl.planner.plan", "eahrl.policies"),  # upward, and closes a cycle
        ("eahrl.experiments.report", "eahrl.cli.x"),  # upward
    ])
    assert found == [
        "no layer: eahrl.new_thing (add its package to LAYERS)",
        "upward import (layer 7 -> 8): eahrl.experiments.report -> eahrl.cli.x",
        "upward import (layer 3 -> 4): eahrl.planner.plan -> eahrl.policies",
        "import cycle {eahrl.planner.plan, eahrl.policies}: "
        "eahrl.planner.plan -> eahrl.policies, eahrl.policies -> eahrl.planner.plan",
    ]
    # a cycle within one layer is still a cycle
    same_layer = [("eahrl.rollout", "eahrl.policies"), ("eahrl.policies", "eahrl.rollout")]
    assert [v.split(":")[0] for v in violations(nodes[:-1], same_layer)] == [
        "import cycle {eahrl.policies, eahrl.rollout}"]


def test_imports_are_read_from_source_with_relative_and_local_imports(tmp_path):
    root = tmp_path / "eahrl"
    (root / "sim").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "io.py").write_text("")
    (root / "sim" / "__init__.py").write_text("from .core import step\n")
    (root / "sim" / "core.py").write_text(
        "import numpy\n\ndef step():\n    from ..io import x\n    from . import core\n")
    (root / "viz.py").write_text("from eahrl import sim\nimport eahrl.sim.core as c\n"
                                 "from eahrl.sim.core import step\n")
    (root / "rl.py").write_text("import jax\n\ndef f():\n    from eahrl.gone.away import g\n"
                                "    from eahrl import viz\n")
    modules, edges = import_graph(root)
    assert modules == ["eahrl", "eahrl.io", "eahrl.rl", "eahrl.sim", "eahrl.sim.core",
                       "eahrl.viz"]
    assert edges == [("eahrl.rl", "eahrl.gone.away"), ("eahrl.rl", "eahrl.viz"),
                     ("eahrl.sim", "eahrl.sim.core"), ("eahrl.sim.core", "eahrl.io"),
                     ("eahrl.viz", "eahrl.sim"), ("eahrl.viz", "eahrl.sim.core")]
    layers = [["eahrl.io"], ["eahrl.sim"], ["eahrl.viz"], ["eahrl.rl"], ["eahrl"]]
    assert violations(modules, edges, layers) == [
        "import of a missing module: eahrl.rl -> eahrl.gone.away"]


# --- the real package ------------------------------------------------------------------------

def test_every_import_goes_down_the_layers_without_cycles():
    modules, edges = import_graph()
    assert len(modules) > 20, f"found only {modules} under {SRC}"
    problems = violations(modules, edges)
    if problems:
        pytest.fail(f"{len(problems)} layering violations in src/eahrl:\n  "
                    + "\n  ".join(problems), pytrace=False)
