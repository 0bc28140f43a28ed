"""The package reads as the pipeline: its folders are the layers, and imports run only downward.

``tubeplan/`` holds ``__init__.py``, ``__main__.py`` and one sub-package per layer. Each
sub-package's ``__init__`` docstring says what it owns and ends with a ``May import:`` line
naming the sub-packages it may use; the test reads that line, so the docstring is the rule.
The layers form an order (no two may import each other), a module never imports a sub-package
its layer does not name (lazy imports inside functions included), and within a sub-package the
modules' imports form no cycle.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import networkx as nx
import pytest

import tubeplan

PACKAGE = Path(tubeplan.__file__).parent

#: the layers, lowest first: the order a reader meets them in docs/method.md
LAYERS = ["core", "model", "logic", "control", "stages", "report", "cli"]
TOP_FILES = {"__init__.py", "__main__.py"}
#: the data an installed wheel adds at the top (the grammars and the example missions; see pyproject.toml)
WHEEL_DATA = {"grammar", "examples"}
#: the longest a module may grow before it is split along a seam a reader would name
MAX_MODULE_LINES = 700


def allowed(layer: str) -> set:
    """The sub-packages that ``layer``'s ``__init__`` docstring lets it import."""
    doc = ast.get_docstring(ast.parse((PACKAGE / layer / "__init__.py").read_text())) or ""
    found = re.search(r"^May import: (.*?)\.?\s*\Z", doc, re.M | re.S)
    assert found, f"tubeplan/{layer}/__init__.py: no closing 'May import:' line"
    if found.group(1).startswith("nothing"):
        return set()
    names = [n.strip() for n in found.group(1).replace("\n", " ").split(",")]
    assert all(n.startswith("tubeplan.") for n in names), names
    return {n.removeprefix("tubeplan.") for n in names}


def modules() -> list:
    """``(layer, module name, path)`` of every module in a sub-package."""
    return sorted((p.parent.name, p.stem, p) for p in PACKAGE.glob("*/*.py"))


def imports(path: Path) -> set:
    """``(layer, module)`` of every tubeplan module that ``path`` imports, anywhere in it.

    ``module`` is None for an import of a sub-package itself (``from tubeplan.logic import x``
    names module ``x``; ``import tubeplan.logic`` names none).
    """
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "tubeplan":
            parts = node.module.split(".")
            if len(parts) >= 3:
                out.add((parts[1], parts[2]))
            elif len(parts) == 2:
                out.update((parts[1], a.name) for a in node.names)
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "tubeplan" and len(parts) >= 2:
                    out.add((parts[1], parts[2] if len(parts) > 2 else None))
    return out


def test_the_top_holds_only_the_layers():
    entries = {p.name for p in PACKAGE.iterdir() if p.name != "__pycache__"}
    assert entries - WHEEL_DATA == TOP_FILES | set(LAYERS)
    assert all((PACKAGE / layer / "__init__.py").is_file() for layer in LAYERS)


def test_the_layers_docstrings_name_only_lower_layers():
    for i, layer in enumerate(LAYERS):
        assert allowed(layer) <= set(LAYERS[:i]), f"{layer} may import {sorted(allowed(layer) - set(LAYERS[:i]))}"


@pytest.mark.parametrize("layer, module, path", modules(), ids=lambda v: v if isinstance(v, str) else None)
def test_imports_run_only_downward(layer, module, path):
    outside = {f"{lay}.{mod}" for lay, mod in imports(path) if lay != layer and lay not in allowed(layer)}
    assert not outside, f"tubeplan.{layer}.{module} imports {sorted(outside)}, which {layer} may not import"


def test_the_top_imports_only_the_foundations_eagerly():
    """``import tubeplan`` stays light: the package's ``__init__`` imports only core at module level."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    eager = {n.module for n in tree.body if isinstance(n, ast.ImportFrom) and n.module}
    assert {m for m in eager if m.startswith("tubeplan")} <= {"tubeplan.core.errors"}


def test_no_import_cycles_within_a_layer():
    graph = nx.DiGraph()
    for layer, module, path in modules():
        graph.add_node((layer, module))
        graph.add_edges_from(((layer, module), dep) for dep in imports(path) if dep[0] == layer and dep[1])
    assert list(nx.simple_cycles(graph)) == []


@pytest.mark.parametrize("layer, module, path", [m for m in modules() if m[1] != "__main__"],
                         ids=lambda v: v if isinstance(v, str) else None)
def test_every_module_says_first_what_it_owns(layer, module, path):
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc, f"tubeplan.{layer}.{module} has no docstring"
    first = doc.split("\n", 1)[0]
    assert first.endswith(".") and len(first) > 20, f"tubeplan.{layer}.{module}: first line {first!r}"


def test_modules_stay_short():
    long = {f"{layer}/{module}.py": n for layer, module, path in modules()
            if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}, f"split these along a seam: {long}"


def test_the_docstring_rule_is_read():
    """The ``May import:`` line is parsed as written: a layer with none fails, a list is read whole."""
    assert allowed("core") == set()
    assert allowed("stages") == {"core", "model", "logic", "control"}
