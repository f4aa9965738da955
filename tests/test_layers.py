"""The package's layers import one way (``docs/architecture.md``): read from the source with
``ast``, every import of ``bicl`` in ``src/bicl`` (at module level or inside a function) goes to
a lower layer, no two units import each other through any path, function-level imports are
few and each says why, and no module outgrows 600 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

import bicl

ROOT = Path(bicl.__file__).parent

#: unit (a top-level module or package of bicl) -> layer; a unit imports only lower layers.
#: algos and analysis share a layer and do not import each other; analysis may use a learner
#: (the observability study fits the imitation learner)
LAYERS = {
    "errors": 0,
    "files": 1, "_xla": 1, "version": 1,
    "tasks": 2,
    "solvers": 3,
    "rl": 4,
    "learners": 5, "adapters": 5,
    "algos": 6, "analysis": 6,
    "experiments": 7,
    "reproduce": 8,
    "bench": 9,
    "commands": 10,
    "cli": 11,
}  # fmt: skip


def _imports():
    """(importing module path, line, imported module, inside a function, the source lines)."""
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        tree = ast.parse(text)
        lines = text.splitlines()

        def visit(node, in_function, path=path, lines=lines):
            for child in ast.iter_child_nodes(node):
                inside = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
                if isinstance(child, ast.Import):
                    names = [a.name for a in child.names]
                elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                    names = (
                        [f"bicl.{a.name}" for a in child.names]
                        if child.module == "bicl"
                        else [child.module]
                    )
                else:
                    names = []
                for name in names:
                    if name == "bicl" or name.startswith("bicl."):
                        found.append((path, child.lineno, name, in_function, lines))
                visit(child, inside)

        visit(tree, False)
    return found


def _unit(path: Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0].removesuffix(".py") if len(rel.parts) > 0 else "__init__"


def _target_unit(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_unit_has_a_layer():
    units = {_unit(p) for p in ROOT.rglob("*.py")} - {"__init__"}
    assert units <= set(LAYERS), sorted(units - set(LAYERS))


def test_imports_go_down_the_layers_and_form_no_cycle():
    graph = nx.DiGraph()
    wrong = []
    for path, line, name, _, _ in _imports():
        src, dst = _unit(path), _target_unit(name)
        if src == dst or src == "__init__":  # the package's own facade sits on top
            continue
        graph.add_edge(src, dst)
        if dst == "__init__" or LAYERS[dst] >= LAYERS[src]:
            wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not wrong, "\n".join(wrong)
    assert list(nx.simple_cycles(graph)) == []


def test_function_level_imports_are_few_and_say_why():
    inside = [(p, line, n, lines) for p, line, n, f, lines in _imports() if f]
    assert len(inside) <= 10, [f"{p.relative_to(ROOT)}:{line}" for p, line, _, _ in inside]
    for path, line, name, lines in inside:
        said = "#" in lines[line - 1] or lines[line - 2].strip().startswith("#")
        assert said, f"{path.relative_to(ROOT)}:{line}: import of {name} without a comment"


def test_no_module_over_600_lines():
    sizes = {p: len(p.read_text(encoding="utf-8").splitlines()) for p in ROOT.rglob("*.py")}
    assert {str(p.relative_to(ROOT)): n for p, n in sizes.items() if n > 600} == {}


def test_the_reader_finds_imports_of_every_form():
    # so that the checks above are not vacuous: known imports of each form are found
    found = {(str(p.relative_to(ROOT)), n, f) for p, _, n, f, _ in _imports()}
    assert ("rl/evaluation.py", "bicl.tasks.protocol", False) in found
    assert any(f for _, _, f in found)  # function-level ones too
    assert ("__init__.py", "bicl._xla", False) in found  # ``from bicl import _xla``
