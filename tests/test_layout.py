"""The house's layout: the harness's modules import one another without a circle (counting the
imports inside functions too), its folders in one direction (the doors, at the package's top,
over running/ and reading/, both over record/ and tasks/), and `algos/` imports nothing from
`harness/` (an algorithm owns learning; the harness owns budgets, evaluation, files and
parallelism)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: str) -> dict[str, set[str]]:
    """module -> the modules of the project it imports, anywhere in its code."""
    modules = {_module(p): p for p in (ROOT / package).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # `from pkg import submodule` imports the submodule; `from pkg import name`, pkg
                subs = {f"{node.module}.{a.name}" for a in node.names} & set(modules)
                found |= subs if len(subs) == len(node.names) else subs | {node.module}
        graph[name] = {m for m in found if m.split(".")[0] in ("harness", "algos")}
    return graph


def cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A circle of imports among the graph's modules, or None."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph.get(m, ())):
            if n not in graph or n == m:
                continue
            if state.get(n) == 1:
                return path[path.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_the_harness_modules_import_one_another_without_a_circle():
    graph = import_graph("harness")
    # a package's __init__ importing its own submodules is how it exposes them, not a circle
    packages = {m for m in graph if (ROOT / m.replace(".", "/") / "__init__.py").exists()}
    for m in graph:
        graph[m] = {n for n in graph[m] if not (m in packages and n.startswith(m + "."))}
    assert cycle(graph) is None, " -> ".join(cycle(graph))


def test_algos_import_nothing_from_the_harness():
    arrows = {m: sorted(n for n in deps if n.startswith("harness")) for m, deps in import_graph("algos").items()}
    assert {m: d for m, d in arrows.items() if d} == {}


def test_a_planted_circle_is_found():
    assert cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert cycle({"a": {"b"}, "b": set()}) is None


# What each folder of the harness may import of the others: the doors (the command line and the API,
# at the package's top) anything; running/ and reading/ only record/ and tasks/ (reading finished
# runs never needs the code that runs them, nor the other way round); record/ and tasks/ only each other.
MAY_IMPORT = {
    "doors": {"doors", "running", "reading", "record", "tasks"},
    "running": {"running", "record", "tasks"},
    "reading": {"reading", "record", "tasks"},
    "record": {"record", "tasks"},
    "tasks": {"record", "tasks"},
}


def folder(module: str) -> str:
    """harness.running.plan -> running; harness.cli (the package's top) -> doors."""
    parts = module.split(".")
    if len(parts) > 2 and parts[1] in MAY_IMPORT:
        return parts[1]
    return parts[1] if len(parts) > 1 and parts[1] in MAY_IMPORT else "doors"


def wrong_way(graph: dict[str, set[str]]) -> list[str]:
    """Every import against the folders' direction, as `importer -> imported`."""
    return sorted(
        f"{m} -> {n}"
        for m, deps in graph.items()
        for n in deps
        if n.startswith("harness.") and folder(n) not in MAY_IMPORT[folder(m)]
    )


def test_the_harness_folders_import_in_one_direction():
    graph = import_graph("harness")
    assert {folder(m) for m in graph} == set(MAY_IMPORT), sorted(graph)  # every folder has its modules
    assert wrong_way(graph) == []


def test_a_planted_import_against_the_direction_is_found():
    graph = {
        "harness.reading.compare": {"harness.running.plan", "harness.record.results"},
        "harness.record.results": {"harness.cli"},
        "harness.running.plan": {"harness.record.identity", "harness.tasks"},
    }
    assert wrong_way(graph) == ["harness.reading.compare -> harness.running.plan", "harness.record.results -> harness.cli"]
