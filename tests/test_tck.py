"""The exported ``.tck`` file follows TChecker's input language.

A small lark grammar of TChecker's declarations (``system``, ``event``, ``clock``, ``int``,
``process``, ``location``, ``edge``, ``sync``, each with optional ``{key: value : ...}`` attributes),
of its guards (``provided:``) and of its statements (``do:``), after TChecker's FORMAT.md; plus the
rules that objects are declared before use and that every process has an initial location.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from fractions import Fraction

import pytest
from click.testing import CliRunner
from helpers import paper_formula, paper_wts, pinwheel
from lark import Lark

from tubeplan.cli.commands import cli
from tubeplan.logic.automaton import TimedBuchiAutomaton, explore
from tubeplan.logic.exports import tba_text as export_text
from tubeplan.model import mitl
from tubeplan.model.formats import dumps, wts_to_dict

DECLARATIONS = Lark(r"""
    start: (decl? _NL)* decl?
    ?decl: system | event | clock | int | process | location | edge | sync
    system: "system" ":" ID attrs?
    event: "event" ":" ID attrs?
    clock: "clock" ":" NUMBER ":" ID attrs?
    int: "int" ":" NUMBER ":" SIGNED ":" SIGNED ":" SIGNED ":" ID attrs?
    process: "process" ":" ID attrs?
    location: "location" ":" ID ":" ID attrs?
    edge: "edge" ":" ID ":" ID ":" ID ":" ID attrs?
    sync: "sync" ":" SYNC (":" SYNC)+ attrs?
    attrs: ATTRS
    ATTRS: /\{[^{}\n]*\}/
    ID: /[A-Za-z_][A-Za-z0-9_.]*/
    SYNC: /[A-Za-z_][A-Za-z0-9_]*@[A-Za-z_][A-Za-z0-9_]*\??/
    NUMBER: /[0-9]+/
    SIGNED: /-?[0-9]+/
    COMMENT: /#[^\n]*/
    _NL: /(\r?\n)+/
    %ignore COMMENT
    %ignore /[ \t]+/
""", parser="lalr")

GUARDS = Lark(r"""
    start: atom ("&&" atom)*
    atom: ID CMP expr | "true"
    expr: ID | NUMBER | ID "-" ID
    CMP: "<=" | ">=" | "==" | "<" | ">"
    ID: /[A-Za-z_][A-Za-z0-9_]*/
    NUMBER: /[0-9]+/
    %ignore " "
""", parser="lalr")

STATEMENTS = Lark(r"""
    start: stmt (";" stmt)*
    stmt: ID "=" (NUMBER | ID | ID "+" NUMBER) | "nop"
    ID: /[A-Za-z_][A-Za-z0-9_]*/
    NUMBER: /[0-9]+/
    %ignore " "
""", parser="lalr")


def attributes(token: str) -> dict:
    """``{key: value : key: value}`` -> dict: keys and values alternate, a value may be empty."""
    body = token[1:-1].strip()
    if not body:
        return {}
    parts = [p.strip() for p in body.split(":")]
    assert len(parts) % 2 == 0, f"attributes must be key: value pairs: {token!r}"
    keys, values = parts[0::2], parts[1::2]
    assert all(k.isidentifier() for k in keys), f"bad attribute key in {token!r}"
    return dict(zip(keys, values))


def check_tck(text: str) -> dict:
    """Parse ``text`` as TChecker declarations and check declare-before-use; return a summary."""
    tree = DECLARATIONS.parse(text)
    declared = {"event": set(), "clock": set(), "process": set(), "location": set()}
    initial = {}
    labels = {}
    edges = 0
    decls = list(tree.children)
    assert decls and decls[0].data == "system", "a model starts with its system declaration"
    for d in decls:
        args = [str(c) for c in d.children if not hasattr(c, "data")]
        attrs = next((attributes(str(c.children[0])) for c in d.children if getattr(c, "data", None) == "attrs"), {})
        if d.data in ("event", "clock", "process"):
            # TChecker: "multiple declarations of event ..."; clocks and processes alike
            assert args[-1] not in declared[d.data], f"multiple declarations of {d.data} {args[-1]}"
            declared[d.data].add(args[-1])
        elif d.data == "sync":
            procs = [c.split("@")[0] for c in args]
            assert len(procs) >= 2 and len(set(procs)) == len(procs), f"bad sync {args}"
            for c in args:
                proc, ev = c.rstrip("?").split("@")
                assert proc in declared["process"] and ev in declared["event"], f"undeclared in sync {c}"
        elif d.data == "location":
            proc, name = args
            assert proc in declared["process"], f"location of undeclared process {proc}"
            assert (proc, name) not in declared["location"], f"multiple declarations of location {proc}:{name}"
            declared["location"].add((proc, name))
            if "initial" in attrs:
                initial.setdefault(proc, []).append(name)
            labels[name] = attrs.get("labels", "")
        elif d.data == "edge":
            proc, src, dst, ev = args
            assert (proc, src) in declared["location"] and (proc, dst) in declared["location"]
            assert ev in declared["event"], f"undeclared event {ev}"
            if attrs.get("provided"):
                for atom in GUARDS.parse(attrs["provided"]).find_data("atom"):
                    names = [str(t) for t in atom.scan_values(lambda t: t.type == "ID")]
                    assert all(n in declared["clock"] for n in names), f"undeclared clock in {attrs['provided']}"
            if attrs.get("do"):
                for stmt in STATEMENTS.parse(attrs["do"]).find_data("stmt"):
                    names = [str(t) for t in stmt.scan_values(lambda t: t.type == "ID")]
                    assert all(n in declared["clock"] for n in names)
            edges += 1
    for proc in declared["process"]:
        assert len(initial.get(proc, [])) == 1, f"process {proc} needs one initial location"
    return {"locations": len(declared["location"]), "edges": edges, "clocks": declared["clock"], "labels": labels}


def test_grammar_accepts_tcheckers_own_example():
    # TChecker's examples/ad94.txt, as in its repository
    text = """# comment
system:ad94_fig10

clock:1:x
clock:1:y

event:a
event:b
event:c
event:d

process:P
location:P:l0{initial:}
location:P:l1{}
location:P:l2{}
location:P:l3{labels: green}
edge:P:l0:l1:a{do:y=0}
edge:P:l1:l2:b{provided: y==1}
edge:P:l1:l3:c{provided: x<1}
edge:P:l2:l3:c{provided: x<1}
edge:P:l3:l1:a{provided: y<1 : do:y=0}
edge:P:l3:l3:d{provided: x>1}
"""
    summary = check_tck(text)
    assert summary["locations"] == 4 and summary["edges"] == 6 and summary["labels"]["l3"] == "green"


@pytest.mark.parametrize("case", ["paper", "pinwheel", "until"])
def test_exported_tck_parses_and_matches_the_json(case):
    if case == "paper":
        tba, delay = TimedBuchiAutomaton(paper_formula(), Fraction(1, 10)), 45
    elif case == "pinwheel":
        tba, delay = TimedBuchiAutomaton(pinwheel((2, 3, 4))[1]), 1
    else:
        I = mitl.Interval
        f = mitl.Always(I(), mitl.Until(I(Fraction(1), None, False, False), mitl.Prop("a"),
                                        mitl.Next(I(Fraction(0), Fraction(2), True, True), mitl.Prop("b"))))
        tba, delay = TimedBuchiAutomaton(f), 1
    exp = explore(tba, delay)
    summary = check_tck(export_text(exp, "tck"))
    data = json.loads(export_text(exp, "json"))
    assert summary["locations"] == len(data["locations"])
    assert summary["edges"] == len(data["edges"])
    assert summary["clocks"] == set(data["clocks"])
    n_sets = len(tba.acceptance)
    expected = {"acc"} if n_sets <= 1 else {f"acc{k}" for k in range(n_sets)}
    used = {l for ls in summary["labels"].values() for l in ls.split(",") if l}
    assert used <= expected and (used == expected or n_sets == 0)


def test_cli_export_tba_tck(tmp_path):
    wts = tmp_path / "wts.json"
    wts.write_text(dumps(wts_to_dict(paper_wts())))
    out = tmp_path / "tba.tck"
    result = CliRunner().invoke(cli, ["synth", str(wts), "--formula", "G !obs & F[6,12] goal1 & F[20,30] goal2",
                                      "-o", str(tmp_path / "run.json"), "--export-tba", str(out)])
    assert result.exit_code == 0, result.output
    summary = check_tck(out.read_text())
    assert summary["locations"] == 4


@pytest.mark.parametrize("suffix", ["dot", "json", "JSON"])
def test_cli_export_tba_other_formats(tmp_path, suffix):
    wts = tmp_path / "wts.json"
    wts.write_text(dumps(wts_to_dict(paper_wts())))
    out = tmp_path / f"tba.{suffix}"
    result = CliRunner().invoke(cli, ["synth", str(wts), "--formula", "G !obs & F[20,30] goal2", "-q",
                                      "-o", str(tmp_path / "run.json"), "--export-tba", str(out)])
    assert result.exit_code == 0, result.output
    text = out.read_text()
    if suffix == "dot":
        assert text.startswith("digraph tba {") and "x0>=200" in text
    else:
        data = json.loads(text)
        assert data["time_unit"] == "0.1" and data["min_delay_ticks"] == 10
        assert {"x0<200", "z>=10"} <= {g for e in data["edges"] for g in e["guard"]}


@pytest.mark.skipif(shutil.which("tck-syntax") is None, reason="TChecker is not installed")
def test_tchecker_itself_accepts_the_file(tmp_path):  # pragma: no cover - needs TChecker
    path = tmp_path / "tba.tck"
    path.write_text(export_text(explore(TimedBuchiAutomaton(paper_formula(), Fraction(1, 10)), 45), "tck"))
    assert subprocess.run(["tck-syntax", "-c", str(path)], capture_output=True).returncode == 0
