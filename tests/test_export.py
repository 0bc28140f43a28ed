"""The exports for model checkers (``synth --export-tba``, ``--export-product``), checked by running them.

Two small interpreters, written from the formats' public descriptions (TChecker's file format,
UPPAAL's XML and query language), read what synth writes and decide the Büchi question on the
integer tick grid: every event of the network is a WTS transition whose duration is a whole number
of ticks, so the network's runs are exactly those whose clock values are integers, and a clock
above every constant it is compared with behaves like any larger value. Their verdicts are
compared with synth's: a run exists iff the network accepts. Where ``tck-liveness`` is on PATH it
is asked as well.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from fractions import Fraction
from pathlib import Path

import networkx as nx
import pytest
from click.testing import CliRunner
from helpers import formula_strategy, paper_formula, paper_wts, wts_of, wts_strategy
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_tck import DECLARATIONS, attributes, check_tck

from tubeplan.cli.commands import cli
from tubeplan.core.errors import InputError
from tubeplan.logic.exports import (
    event_name,
    explore_wts,
    letter_of_event,
    product_tck,
    product_uppaal,
    tba_text,
    uppaal_query,
)
from tubeplan.model import mitl
from tubeplan.model.formats import dumps, wts_to_dict
from tubeplan.stages.synth import synthesize

Fr = Fraction
SLOW_FORMULA = "F(!a|a) & G(F[4,inf)(b U(3.5,4.5] b)) & G F(F[3.5,5.5](b<->a))"
OPS = {"<": lambda a, b: a < b, "<=": lambda a, b: a <= b, "==": lambda a, b: a == b,
       ">=": lambda a, b: a >= b, ">": lambda a, b: a > b}


# -- an interpreter of TChecker networks on the tick grid ------------------------------------------


def tck_network(text: str) -> dict:
    """Processes (locations, initial, labels, edges), syncs and clocks of a ``.tck`` text."""
    procs, syncs, clocks = {}, [], []
    for d in DECLARATIONS.parse(text).children:
        args = [str(c) for c in d.children if not hasattr(c, "data")]
        attrs = next((attributes(str(c.children[0])) for c in d.children if getattr(c, "data", None) == "attrs"), {})
        if d.data == "clock":
            clocks.append(args[-1])
        elif d.data == "process":
            procs[args[0]] = {"initial": None, "labels": {}, "edges": {}}
        elif d.data == "location":
            p = procs[args[0]]
            if "initial" in attrs:
                p["initial"] = args[1]
            p["labels"][args[1]] = set(filter(None, attrs.get("labels", "").split(",")))
        elif d.data == "edge":
            proc, src, dst, ev = args
            guard = [re.fullmatch(r"(\w+)(<=|>=|==|<|>)(\d+)", a.strip()).groups()
                     for a in attrs.get("provided", "").split("&&") if a.strip()]
            do = [tuple(u.strip().split("=")) for u in attrs.get("do", "").split(";") if u.strip()]
            procs[proc]["edges"].setdefault(src, []).append((ev, [(c, op, int(k)) for c, op, k in guard], do, dst))
        elif d.data == "sync":
            syncs.append([tuple(c.split("@")) for c in args])
    return {"procs": procs, "syncs": syncs, "clocks": clocks}


def tck_accepts(text: str, labels: list) -> bool:
    """Whether the network has a run visiting every label of ``labels`` infinitely often (integer delays)."""
    net = tck_network(text)
    procs, clocks = net["procs"], net["clocks"]
    names = list(procs)
    consts = [k for p in procs.values() for es in p["edges"].values() for e in es for _, _, k in e[1]]
    cap = max(consts, default=0) + 1
    synced = {(p, ev) for s in net["syncs"] for p, ev in s}

    def moves(locs, vals):
        """Global edges from ``locs`` after ``vals``: sync vectors, then asynchronous edges."""
        env = dict(zip(clocks, vals))
        enabled = {}
        for i, p in enumerate(names):
            for ev, guard, do, dst in procs[p]["edges"].get(locs[i], []):
                if all(OPS[op](env[c], k) for c, op, k in guard):
                    enabled.setdefault((p, ev), []).append((do, dst))
        vectors = [[(names.index(p), enabled.get((p, ev), [])) for p, ev in s] for s in net["syncs"]]
        vectors += [[(names.index(p), [e])] for (p, ev), es in enabled.items() if (p, ev) not in synced for e in es]
        for vec in vectors:
            if not all(es for _, es in vec):
                continue
            combos = [[]]
            for i, es in vec:
                combos = [c + [(i, e)] for c in combos for e in es]
            for combo in combos:
                new_locs, new = list(locs), dict(env)
                for i, (do, dst) in combo:
                    new_locs[i] = dst
                    for lhs, rhs in do:  # TChecker applies updates one after the other
                        new[lhs] = int(rhs) if rhs.isdigit() else new[rhs]
                yield tuple(new_locs), tuple(min(new[c], cap) for c in clocks)

    start = (tuple(procs[p]["initial"] for p in names), tuple(0 for _ in clocks))
    graph = nx.DiGraph()
    graph.add_node(start)
    stack, seen = [start], {start}
    while stack:
        locs, vals = node = stack.pop()
        for delay in range(cap + 1):
            for nxt in moves(locs, tuple(min(v + delay, cap) for v in vals)):
                graph.add_edge(node, nxt)
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
    for comp in nx.strongly_connected_components(graph):
        some = next(iter(comp))
        if len(comp) == 1 and not graph.has_edge(some, some):
            continue
        visited = set().union(*(procs[p]["labels"][loc] for locs, _ in comp for p, loc in zip(names, locs)))
        if set(labels) <= visited:
            return True
    return False


def liveness_labels(text: str) -> list:
    """The labels the file's own header tells ``tck-liveness -l`` to use."""
    return re.search(r"tck-liveness -a couvscc -l (\S+)", text).group(1).split(",")


# -- an interpreter of the UPPAAL network on the tick grid ------------------------------------------


def fresh(slot, m):
    """The lowest clock index that ``slot[0:m]`` does not use (the export's ``fresh``, as documented)."""
    return min(set(range(len(slot) + 1)) - set(slot[:m]))


def _py(expr: str) -> str:
    return expr.replace("&&", " and ").replace("||", " or ")


def uppaal_network(text: str) -> dict:
    root = ET.fromstring(text)
    decl = root.find("declaration").text
    slots = int(m.group(1)) if (m := re.search(r"const int SLOTS = (\d+);", decl)) else 0
    clocks = [c.strip() for line in re.findall(r"^clock ([^;\[]+);", decl, re.M) for c in line.split(",")]
    templates = {}
    for t in root.findall("template"):
        ids = {loc.get("id") for loc in t.findall("location")}
        edges = {}
        for tr in t.findall("transition"):
            src, dst = tr.find("source").get("ref"), tr.find("target").get("ref")
            assert src in ids and dst in ids
            lab = {l.get("kind"): l.text for l in tr.findall("label")}
            edges.setdefault(src, []).append((lab.get("guard") or "true", lab["synchronisation"],
                                              [u.strip() for u in (lab.get("assignment") or "").split(", ") if u],
                                              dst))
        templates[t.find("name").text] = {"init": t.find("init").get("ref"), "edges": edges}
    system = re.fullmatch(r"system (\w+), (\w+);", root.find("system").text.strip()).groups()
    return {"slots": slots, "clocks": clocks, "templates": templates, "system": system,
            "phase": "phase" in decl}


def uppaal_accepts(text: str, acceptance_clock: str = "since_acc") -> bool:
    """Whether some run takes edges that reset ``acceptance_clock`` infinitely often (integer delays)."""
    net = uppaal_network(text)
    names = net["system"]
    temps = [net["templates"][n] for n in names]
    consts = [int(k) for t in temps for es in t["edges"].values() for g, _, _, _ in es
              for k in re.findall(r"[<>=]=?\s*(\d+)", g)]
    cap = max(consts, default=0) + 1
    scalars = [c for c in net["clocks"] if c != acceptance_clock]

    def env_of(vals, ints):
        env = dict(zip(scalars, vals[1]))
        env.update(c=list(vals[0]), slot=list(ints[0]), phase=ints[1], true=True)
        env["fresh"] = lambda m: fresh(env["slot"], m)
        return env

    def step(locs, vals, ints):
        env = env_of(vals, ints)
        out = {}
        for i, t in enumerate(temps):
            for g, sync, upd, dst in t["edges"].get(locs[i], []):
                if eval(_py(g), {}, env):
                    out.setdefault((i, sync[:-1], sync[-1]), []).append((upd, dst))
        for (i, ch, kind), sends in out.items():
            if kind != "!":
                continue
            for (j, ch2, kind2), recvs in out.items():
                if ch2 != ch or kind2 != "?" or j == i:
                    continue
                for upd_s, dst_s in sends:
                    for upd_r, dst_r in recvs:
                        new = env_of(vals, ints)
                        accepting = False
                        for u in upd_s + upd_r:  # the sender's updates first, each in turn
                            if u.startswith(acceptance_clock):
                                accepting = True
                                continue
                            lhs, rhs = u.split(" = ")
                            exec(f"{lhs} = {rhs}", {}, new)
                        locs2 = list(locs)
                        locs2[i], locs2[j] = dst_s, dst_r
                        v = (tuple(min(x, cap) for x in new["c"]), tuple(min(new[c], cap) for c in scalars))
                        yield tuple(locs2), v, (tuple(new["slot"]), new["phase"]), accepting

    start = (tuple(t["init"] for t in temps), ((0,) * net["slots"], (0,) * len(scalars)),
             (tuple(range(net["slots"])), 0))
    graph = nx.DiGraph()
    stack, seen = [start], {start}
    graph.add_node(start)
    while stack:
        node = stack.pop()
        locs, vals, ints = node
        for d in range(cap + 1):
            later = (tuple(min(x + d, cap) for x in vals[0]), tuple(min(x + d, cap) for x in vals[1]))
            for l2, v2, i2, acc in step(locs, later, ints):
                nxt = (l2, v2, i2)
                if acc or not graph.has_edge(node, nxt):
                    graph.add_edge(node, nxt, acc=acc or graph.get_edge_data(node, nxt, {}).get("acc", False))
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
    for comp in nx.strongly_connected_components(graph):
        if any(graph[u][v]["acc"] for u in comp for v in graph[u] if v in comp):
            return True
    return False


# -- helpers ---------------------------------------------------------------------------------


def exports_of(wts, formula):
    result = synthesize(wts, formula, explain=False)
    exp = explore_wts(result.automaton, wts, result.unit)
    return result, exp


def write_wts(tmp_path, wts, name="wts.json"):
    path = tmp_path / name
    path.write_text(dumps(wts_to_dict(wts)))
    return path


UNDERSCORE_WTS = wts_of([("s0", []), ("s1", ["a_b"]), ("s2", ["a", "b"]), ("s3", ["p1_2", "a"])],
                        [("s0", "s1", "1"), ("s1", "s2", "1"), ("s2", "s0", "2"), ("s2", "s3", "1"),
                         ("s3", "s0", "1")], ["s0"])


# -- event names -------------------------------------------------------------------------------


def test_event_names_of_known_letters():
    assert event_name(frozenset()) == "e"
    assert event_name({"a", "b"}) == "e_a_b"
    assert event_name({"a_b"}) == "e_aUb"
    assert event_name({"_x", "goal1"}) == "e_Ux_goal1"
    assert event_name({"p1_2", "a"}) == "e_a_p1U2"


PROP = st.from_regex(r"[a-z_][a-z0-9_]{0,4}", fullmatch=True)


@given(st.frozensets(PROP, max_size=4), st.frozensets(PROP, max_size=4))
def test_distinct_letters_have_distinct_events_and_names_read_back(a, b):
    assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", event_name(a))  # a TChecker and UPPAAL identifier
    assert letter_of_event(event_name(a)) == a
    assert (event_name(a) == event_name(b)) == (a == b)


# -- TChecker syntax -----------------------------------------------------------------------------


def test_propositions_with_underscores_and_digits_give_one_event_per_letter(tmp_path):
    f = mitl.parse("G F a_b & G F (a & b) & G (p1_2 -> F[0,3] a_b)")
    result, exp = exports_of(UNDERSCORE_WTS, f)
    assert result.run.satisfiable
    for text in (tba_text(exp, "tck"), product_tck(exp, UNDERSCORE_WTS)):
        check_tck(text)  # raises on a second declaration of an event
        events = re.findall(r"^event:(\w+)$", text, re.M)
        assert {"e_aUb", "e_a_b", "e_a_p1U2", "e"} <= set(events)
        used = set(re.findall(r"^edge:tba:\w+:\w+:(\w+)\{", text, re.M))
        assert used <= set(events)
    net = product_tck(exp, UNDERSCORE_WTS)
    assert tck_accepts(net, liveness_labels(net))
    # the letter {a_b} and the letter {a, b} are told apart: a_b alone cannot be seen twice in a row
    g = mitl.parse("G F (a & b) & G (a_b -> !a)")
    _, exp2 = exports_of(UNDERSCORE_WTS, g)
    assert "edge:wts:s0:s1:e_aUb{" in product_tck(exp2, UNDERSCORE_WTS)


@pytest.mark.parametrize("formula", ["a U b & G !b", "G F a & G !a", "F a & G F b & G !b"])
def test_every_acceptance_label_is_declared_when_no_location_is_accepting(formula):
    wts = wts_of([("s0", ["a"]), ("s1", [])], [("s0", "s1", "1"), ("s1", "s0", "1")], ["s0"])
    result, exp = exports_of(wts, mitl.parse(formula))
    assert not result.run.satisfiable
    for text in (tba_text(exp, "tck"), product_tck(exp, wts)):
        summary = check_tck(text)
        labels = liveness_labels(text)
        declared = {l for ls in summary["labels"].values() for l in ls.split(",") if l}
        assert set(labels) <= declared
        assert summary["labels"]["unreachable"]
        assert "no reachable location carries" in text
        assert "edge:tba:l0:unreachable" not in text and ":unreachable:" not in text
    assert not tck_accepts(product_tck(exp, wts), liveness_labels(product_tck(exp, wts)))


def test_the_export_reads_only_the_letters_of_the_wts():
    result, exp = exports_of(paper_wts(), mitl.parse(SLOW_FORMULA))
    assert exp.letters == [frozenset()]  # the paper's states carry neither a nor b
    text = tba_text(exp, "tck")
    assert re.findall(r"^event:(\w+)$", text, re.M) == ["e"]
    assert "restricted to the runs of the WTS: the letters {}" in text
    check_tck(text)


# -- the product network against synth ----------------------------------------------------------


def test_paper_product_is_non_empty_and_empty_without_a_run():
    wts = paper_wts()
    result, exp = exports_of(wts, paper_formula())
    assert result.run.satisfiable
    text = product_tck(exp, wts, "WTS paper")
    summary = check_tck(text)
    assert summary["locations"] == len(exp.locations) + len(wts.states) + 1
    assert tck_accepts(text, liveness_labels(text))
    assert uppaal_accepts(product_uppaal(exp, wts))
    result, exp = exports_of(wts, mitl.parse("G !obs & F[0,2.5] goal1"))  # R5 at 3 s at the earliest
    assert not result.run.satisfiable
    text = product_tck(exp, wts)
    assert not tck_accepts(text, liveness_labels(text))
    assert not uppaal_accepts(product_uppaal(exp, wts))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wts_strategy(), formula_strategy(2))
def test_product_network_accepts_iff_synth_finds_a_run(wts, formula):
    try:
        result, exp = exports_of(wts, formula)
    except InputError:
        event("too large")
        return
    event(f"synth {'finds a run' if result.run.satisfiable else 'finds none'}")
    text = product_tck(exp, wts)
    check_tck(text)
    assert tck_accepts(text, liveness_labels(text)) == result.run.satisfiable
    check_tck(tba_text(exp, "tck"))
    assert uppaal_accepts(product_uppaal(exp, wts)) == result.run.satisfiable


# -- UPPAAL --------------------------------------------------------------------------------------

# UPPAAL's flat-1_2.dtd, written from its public description (the element and attribute
# declarations, without the layout attributes x, y and color that the export does not use)
FLAT_DTD = {
    "nta": r"(imports )?(declaration )?(template )+(instantiation )?system ",
    "template": r"name (parameter )?(declaration )?(location )*(init )?(transition )*",
    "location": r"(name )?(label )*(urgent )?(committed )?",
    "transition": r"source target (label )*(nail )*",
    "name": "", "parameter": "", "declaration": "", "label": "", "init": "", "source": "", "target": "",
    "system": "", "imports": "", "instantiation": "", "urgent": "", "committed": "", "nail": "",
}
REQUIRED = {"location": {"id"}, "source": {"ref"}, "target": {"ref"}, "label": {"kind"}, "init": {"ref"}}
ALLOWED = {"location": {"id", "x", "y", "color"}, "init": {"ref"}, "source": {"ref"}, "target": {"ref"},
           "label": {"kind", "x", "y"}, "transition": {"id", "x", "y", "color"}, "name": {"x", "y"}}
LABEL_KINDS = {"invariant", "guard", "synchronisation", "assignment", "select", "comments"}


def validate_flat_dtd(text: str) -> None:
    """Content models, attributes and ID/IDREF integrity of UPPAAL's flat-1_2.dtd."""
    assert "<!DOCTYPE nta PUBLIC '-//Uppaal Team//DTD Flat System 1.1//EN'" in text
    root = ET.fromstring(text)
    ids, refs = set(), []
    for el in root.iter():
        assert el.tag in FLAT_DTD, el.tag
        children = "".join(c.tag + " " for c in el)
        assert re.fullmatch(FLAT_DTD[el.tag], children), (el.tag, children)
        if not FLAT_DTD[el.tag]:
            assert not list(el)
        assert REQUIRED.get(el.tag, set()) <= set(el.attrib) <= ALLOWED.get(el.tag, set())
        if el.tag == "location":
            assert el.get("id") not in ids
            ids.add(el.get("id"))
        if el.tag in ("init", "source", "target"):
            refs.append(el.get("ref"))
        if el.tag == "label":
            assert el.get("kind") in LABEL_KINDS
    assert set(refs) <= ids


def test_uppaal_export_follows_the_flat_dtd_and_declares_what_it_uses():
    result, exp = exports_of(UNDERSCORE_WTS, mitl.parse("G F a_b & G F (a & b) & G (p1_2 -> F[0,3] a_b)"))
    text = product_uppaal(exp, UNDERSCORE_WTS)
    # no validating XML parser is a dependency: the DTD's content models are checked structurally
    validate_flat_dtd(text)
    decl = ET.fromstring(text).find("declaration").text
    channels = {c.strip() for c in re.search(r"^chan ([^;]+);", decl, re.M).group(1).split(",")}
    syncs = {l.text[:-1] for l in ET.fromstring(text).iter("label") if l.get("kind") == "synchronisation"}
    assert syncs <= channels and "e_aUb" in channels and "e_a_b" in channels
    assert "int fresh(int m)" in decl and "clock c[SLOTS];" in decl
    assert len(result.automaton.acceptance) == 2 and "int[0,1] phase = 0;" in decl
    assert uppaal_accepts(text)


def test_uppaal_query_is_a_liveness_bound_that_holds_on_the_accepting_lasso():
    wts = paper_wts()
    result, exp = exports_of(wts, mitl.parse("G F goal2 & G !obs"))
    query = uppaal_query(exp, wts)
    bound = int(re.search(r"^E\[\] since_acc <= (\d+)$", query, re.M).group(1))
    # synth's lasso visits acceptance every period; the bound must allow at least that
    assert result.run.satisfiable and bound >= result.run.period / result.unit


# -- the command line --------------------------------------------------------------------------


def test_cli_writes_both_products_and_the_query(tmp_path):
    wts = write_wts(tmp_path, paper_wts())
    args = ["synth", str(wts), "--formula", "G !obs & F[6,12] goal1 & F[20,30] goal2", "-q", "-o",
            str(tmp_path / "run.json")]
    result = CliRunner().invoke(cli, args + ["--export-product", str(tmp_path / "p.tck"),
                                             "--export-tba", str(tmp_path / "t.tck")])
    assert result.exit_code == 0 and result.output == ""
    text = (tmp_path / "p.tck").read_text()
    check_tck(text)
    check_tck((tmp_path / "t.tck").read_text())
    assert tck_accepts(text, liveness_labels(text))
    result = CliRunner().invoke(cli, args + ["--export-product", str(tmp_path / "p.xml")])
    assert result.exit_code == 0
    assert (tmp_path / "p.q").read_text().rstrip().splitlines()[-1].startswith("E[] since_acc <= ")
    validate_flat_dtd((tmp_path / "p.xml").read_text())


@pytest.mark.parametrize("option, name, message", [
    ("--export-product", "p.dot", "p.dot: product export needs a .tck or .xml file name"),
    ("--export-tba", "t.xml", "t.xml: automaton export needs a .tck, .dot or .json file name"),
])
def test_cli_refuses_an_unknown_export_suffix(tmp_path, option, name, message):
    wts = write_wts(tmp_path, paper_wts())
    result = CliRunner().invoke(cli, ["synth", str(wts), "--formula", "F goal1", "-o", str(tmp_path / "r.json"),
                                      option, str(tmp_path / name)])
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "r.json").exists()


def test_cli_size_limit_of_the_export(tmp_path):
    wts = write_wts(tmp_path, paper_wts())
    out = tmp_path / "p.tck"
    result = CliRunner().invoke(cli, ["synth", str(wts), "--formula", "G !obs & F[6,12] goal1", "-o",
                                      str(tmp_path / "r.json"), "--export-product", str(out),
                                      "--max-export-edges", "5"])
    assert result.exit_code == 2
    assert "the export has more than 5 edges; raise --max-export-edges" in result.output
    assert not out.exists() and "Traceback" not in result.output


def test_the_large_automaton_exports_in_seconds(tmp_path):
    wts = write_wts(tmp_path, wts_of([("s0", []), ("s1", ["a"]), ("s2", ["b"])],
                                     [("s0", "s1", "1"), ("s1", "s2", "1"), ("s2", "s0", "1"), ("s2", "s2", "1")],
                                     ["s0"]))
    started = time.perf_counter()
    result = CliRunner().invoke(cli, ["synth", str(wts), "--formula", SLOW_FORMULA, "-q", "-o",
                                      str(tmp_path / "r.json"), "--export-tba", str(tmp_path / "t.tck"),
                                      "--export-product", str(tmp_path / "p.tck")])
    assert result.exit_code == 0
    assert time.perf_counter() - started < 10
    summary = check_tck((tmp_path / "t.tck").read_text())
    assert len(summary["clocks"]) == 7 and summary["edges"] > 1000  # six clocks and z


# -- TChecker itself, where installed ------------------------------------------------------------

TCK = shutil.which("tck-liveness")


@pytest.mark.skipif(TCK is None, reason="tck-liveness (TChecker) is not on PATH")
@pytest.mark.parametrize("formula", ["G !obs & F[6,12] goal1 & F[20,30] goal2", "F[0,5] goal1",
                                     "G F goal2 & G F goal1 & G !obs", "goal1 U goal2 & G !goal2"])
def test_tchecker_decides_the_product_as_synth_does(tmp_path, formula):  # pragma: no cover - needs TChecker
    wts = paper_wts()
    result, exp = exports_of(wts, mitl.parse(formula))
    path = tmp_path / "p.tck"
    path.write_text(product_tck(exp, wts))
    labels = ",".join(liveness_labels(path.read_text()))
    for algo in ("couvscc",) + (("ndfs",) if "," not in labels else ()):
        out = subprocess.run([TCK, "-a", algo, "-l", labels, str(path)], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert re.search(r"CYCLE (true|false)", out.stdout).group(1) == str(result.run.satisfiable).lower()
    tba = tmp_path / "t.tck"
    tba.write_text(tba_text(exp, "tck"))
    syntax = shutil.which("tck-syntax") or str(Path(TCK).with_name("tck-syntax"))
    assert subprocess.run([syntax, "-c", str(tba)], capture_output=True).returncode == 0


@pytest.mark.skipif(TCK is None, reason="tck-liveness (TChecker) is not on PATH")
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wts_strategy(), formula_strategy(2))
def test_tchecker_agrees_with_synth_on_random_cases(wts, formula):  # pragma: no cover - needs TChecker
    try:
        result, exp = exports_of(wts, formula)
    except InputError:
        return
    text = product_tck(exp, wts)
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "p.tck"
        path.write_text(text)
        out = subprocess.run([TCK, "-a", "couvscc", "-l", ",".join(liveness_labels(text)), str(path)],
                             capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert re.search(r"CYCLE (true|false)", out.stdout).group(1) == str(result.run.satisfiable).lower()


# -- the paper-feasible mission end to end --------------------------------------------------------


@pytest.mark.slow
def test_paper_feasible_mission_product(tmp_path):
    mission = Path(__file__).parent.parent / "missions" / "paper-feasible.yaml"
    wts = tmp_path / "wts.json"
    run = subprocess.run([sys.executable, "-m", "tubeplan", "abstract", str(mission), "-q", "-o", str(wts),
                          "--workers", "1"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    for formula, status in ((None, 0), ("F[0,5] goal1", 1)):
        out = tmp_path / "p.tck"
        args = ["synth", str(wts), "-q", "-o", str(tmp_path / "r.json"), "--export-product", str(out)]
        result = CliRunner().invoke(cli, args + (["--formula", formula] if formula else []))
        assert result.exit_code == status
        text = out.read_text()
        check_tck(text)
        assert tck_accepts(text, liveness_labels(text)) == (status == 0)


def test_progress_reports_the_product_nodes_explored(tmp_path):
    from tubeplan.stages.synth import synth_file

    calls = []
    wts = write_wts(tmp_path, UNDERSCORE_WTS)
    synth_file(wts, "G F a_b & G (p1_2 -> F[0,3] a_b)", str(tmp_path / "r.json"),
               export_product=tmp_path / "p.tck", progress=lambda done, known: calls.append((done, known)))
    assert calls and all(d <= k for d, k in calls) and calls[-1][0] == calls[-1][1]
    assert calls == sorted(calls)
