"""The package reads as the pipeline: every module says what it owns, and imports run only downward.

The stages, in the order a mission goes through them, each a set of modules. A module may import
modules of its own stage or of an earlier one, never of a later one (within a stage, the
imports form no cycle); the test parses every module's imports, lazy ones inside functions
included.
"""
from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

import tubeplan

PACKAGE = Path(tubeplan.__file__).parent

STAGES = [
    ("foundations: errors, limits, tolerances, exact numbers, shape checks, streams and files",
     {"errors", "limits", "tolerances", "decimals", "streams", "tempfiles", "resources", "casadi_calls", "shapes",
      "cachedir"}),
    ("domain: the WTS, runs, formulas, expressions, missions and loop settings",
     {"wts", "run", "mitl", "expr", "mission", "settings"}),
    ("file formats, schemas and provenance", {"formats", "schema", "provenance"}),
    ("logic: evaluation, automaton, product, lassos, time robustness and margins, and their exports",
     {"evaluator", "automaton", "exports", "product", "lassos", "robustness", "timemargin", "timing"}),
    ("control: enclosures, dynamics, tube, FHOCP, closed loop, adversary",
     {"interval", "dynamics", "motionbounds", "lmi", "tube", "criterion", "fhocp", "docking", "closedloop",
      "adversary"}),
    ("stages: check, abstract, synth, execute", {"check", "abstract", "synth", "execute"}),
    ("outputs and the command line: figures, preview, HTML, pipeline, templates, CLI",
     {"plots", "preview", "htmlreport", "pipeline", "init", "cli", "_precommit", "__main__", "__init__"}),
]
STAGE_OF = {module: i for i, (_, modules) in enumerate(STAGES) for module in modules}


def imports(path: Path) -> set:
    """The tubeplan modules that ``path`` imports, anywhere in it."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "tubeplan":
            parts = node.module.split(".")
            out.update([parts[1]] if len(parts) > 1 else [a.name for a in node.names if a.name in STAGE_OF])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("tubeplan."))
    return out - {path.stem}


MODULES = sorted(p.stem for p in PACKAGE.glob("*.py"))


def test_every_module_belongs_to_a_stage():
    assert sorted(set(MODULES) - set(STAGE_OF)) == []
    assert sorted(set(STAGE_OF) - set(MODULES)) == []


@pytest.mark.parametrize("module", MODULES)
def test_imports_run_only_downward(module):
    later = {m for m in imports(PACKAGE / f"{module}.py") if STAGE_OF.get(m, -1) > STAGE_OF[module]}
    assert not later, f"{module} ({STAGES[STAGE_OF[module]][0]}) imports a later stage: {sorted(later)}"


def test_no_import_cycles_within_a_stage():
    graph = nx.DiGraph()
    for module in MODULES:
        graph.add_node(module)
        graph.add_edges_from((module, m) for m in imports(PACKAGE / f"{module}.py")
                             if STAGE_OF.get(m) == STAGE_OF[module])
    assert list(nx.simple_cycles(graph)) == []


@pytest.mark.parametrize("module", [m for m in MODULES if m != "__main__"])
def test_every_module_says_first_what_it_owns(module):
    doc = ast.get_docstring(ast.parse((PACKAGE / f"{module}.py").read_text()))
    assert doc, f"{module} has no docstring"
    first = doc.split("\n", 1)[0]
    assert first.endswith(".") and len(first) > 20, f"{module}: first line {first!r}"
