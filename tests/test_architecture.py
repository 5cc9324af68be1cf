"""The package layout holds: imports point down the layers and never form a cycle.

The layer order is docs/architecture.md's. The graph is read from the source (ast), with
the imports inside functions counted like any other, so a cycle cannot hide behind a
function-level import. Also checked: no import of a washlab module inside a function
(the one place that must import lazily, the command group, goes through
importlib.import_module), no import of another module's `_private` name, and the size
rule of issue 17 (a module over 400 lines or a function over 80 says why in its
docstring, with a sentence starting "Long because").
"""
from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"rigs": "washlab.rigs", "components": "washlab.components", "machine": "washlab.machine",
            "pipeline": "washlab.pipeline", "data": "washlab.data"}

# lowest first; a module belongs to the longest prefix it starts with, and may import its
# own layer and the layers below it
LAYERS = [
    "washlab.data",
    "washlab.rigs.errors", "washlab.rigs.names", "washlab.rigs.fileio", "washlab.rigs.checksums",
    "washlab.rigs.timing",
    "washlab.rigs.recording", "washlab.rigs.canonical",
    "washlab.rigs.formats", "washlab.rigs.signals", "washlab.rigs.archive",
    "washlab.rigs.ingest", "washlab.rigs.average",
    "washlab.components.errors", "washlab.components.laws", "washlab.components.params",
    "washlab.components.starts", "washlab.components.registry", "washlab.components.published",
    "washlab.components.fitting", "washlab.components.loop",
    "washlab.machine.errors", "washlab.machine.model", "washlab.machine.database",
    "washlab.machine.parts", "washlab.machine.forces", "washlab.machine.native",
    "washlab.machine.assembly", "washlab.machine.solve", "washlab.machine.linear",
    "washlab.machine.validation", "washlab.machine.objectives", "washlab.machine.balancer",
    "washlab.machine.loop",
    "washlab.rigs.virtual",
    "washlab.pipeline.errors", "washlab.pipeline.cli", "washlab.pipeline.stage_graph",
    "washlab.pipeline.parallel", "washlab.pipeline.orchestrator",
    "washlab.pipeline.cluster", "washlab.pipeline.machines", "washlab.pipeline.figures",
    "washlab.pipeline.report", "washlab.pipeline.stages", "washlab.pipeline.study",
    "washlab.pipeline.chain", "washlab.pipeline.run_all", "washlab.pipeline.commands",
]
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 400, 80
SLACK = 1.1                      # "about": 10 % over before a module or function must say why
REASON = "Long because"


def _modules() -> dict[str, Path]:
    out = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


MODULES = _modules()
TREES = {name: ast.parse(path.read_text(encoding="utf-8")) for name, path in MODULES.items()}


def _layer(module: str) -> int:
    if module in PACKAGES.values():      # a top-level package's own (empty) __init__
        return min(i for i, p in enumerate(LAYERS) if p.startswith(module))
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len, default=None)
    assert best is not None, f"{module} is in no layer of tests/test_architecture.py (add it there and to docs/architecture.md)"
    return LAYERS.index(best)


def _imports(module: str, tree: ast.Module):
    """(imported module, names, line, inside a function) of every washlab import."""
    package = module if MODULES[module].name == "__init__.py" else module.rsplit(".", 1)[0]
    in_function = set()
    for f in ast.walk(tree):
        if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_function.update(id(n) for n in ast.walk(f))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
            if not base.startswith("washlab"):
                continue
            for alias in node.names:
                full = f"{base}.{alias.name}"
                target = full if full in MODULES else base
                yield target, alias.name if target == base else None, node.lineno, id(node) in in_function
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("washlab"):
                    yield alias.name, None, node.lineno, id(node) in in_function


def _graph() -> dict[str, set[str]]:
    graph = defaultdict(set)
    for module, tree in TREES.items():
        for target, _, _, _ in _imports(module, tree):
            if target in MODULES and target != module:
                graph[module].add(target)
    return graph


def test_every_module_is_in_a_layer():
    for module in MODULES:
        _layer(module)


def test_imports_point_down_the_layers():
    upward = []
    for module, tree in TREES.items():
        for target, _, line, _ in _imports(module, tree):
            if target in MODULES and _layer(target) > _layer(module):
                upward.append(f"{MODULES[module].relative_to(ROOT)}:{line} imports {target} (layer "
                              f"{LAYERS[_layer(target)]} is above {LAYERS[_layer(module)]})")
    assert not upward, "\n".join(upward)


def test_the_import_graph_has_no_cycle():
    graph, index, low, stack, on, cycles = _graph(), {}, {}, [], set(), []

    def visit(v):           # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in list(MODULES):
        if v not in index:
            visit(v)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_no_washlab_import_inside_a_function():
    found = [f"{MODULES[m].relative_to(ROOT)}:{line} imports {target}"
             for m, tree in TREES.items() for target, _, line, inside in _imports(m, tree) if inside]
    assert not found, "\n".join(found)


def test_no_private_name_is_imported_from_another_module():
    found = [f"{MODULES[m].relative_to(ROOT)}:{line} imports {name} from {target}"
             for m, tree in TREES.items() for target, name, line, _ in _imports(m, tree)
             if name is not None and name.startswith("_") and target != m]
    assert not found, "\n".join(found)


def _too_long():
    for module, tree in TREES.items():
        path = MODULES[module].relative_to(ROOT)
        lines = MODULES[module].read_text(encoding="utf-8").count("\n")
        if lines > SLACK * MAX_MODULE_LINES and REASON not in (ast.get_docstring(tree) or ""):
            yield f"{path}: {lines} lines"
        for f in ast.walk(tree):
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = f.end_lineno - f.lineno + 1
                if n > SLACK * MAX_FUNCTION_LINES and REASON not in (ast.get_docstring(f) or ""):
                    yield f"{path}:{f.lineno} {f.name}: {n} lines"


def test_modules_and_functions_stay_readable_in_one_sitting():
    found = list(_too_long())
    assert not found, (f"over ~{MAX_MODULE_LINES} lines a module, ~{MAX_FUNCTION_LINES} a function, "
                       f"without a docstring sentence '{REASON} ...':\n" + "\n".join(found))


@pytest.mark.parametrize("text, ok", [("import washlab.machine.loop", False), ("x = 1", True)])
def test_the_checks_see_an_import_inside_a_function(text, ok, monkeypatch):
    """The walker finds a function-level import (the cycle this test exists for hid there)."""
    source = f"def f():\n    {text}\n"
    tree = ast.parse(source)
    monkeypatch.setitem(MODULES, "washlab.machine.model.probe", ROOT / "machine" / "model" / "probe.py")
    found = [inside for _, _, _, inside in _imports("washlab.machine.model.probe", tree)]
    assert (not any(found)) == ok
