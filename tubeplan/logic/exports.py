"""Exports for external model checkers: the timed Büchi automaton, and its product with a WTS as a network.

``synth --export-tba`` writes the automaton of :mod:`tubeplan.logic.automaton` (TChecker ``.tck``,
Graphviz ``.dot``, ``.json``); ``synth --export-product`` writes the network of that automaton
and a timed automaton of the WTS, for TChecker (``.tck``) or UPPAAL (``.xml`` with a ``.q`` query
file beside it). docs/formats.md ("Exports") tells users how to check a mission with them.

What is exported
----------------
The whole automaton of a formula grows exponentially with its clocks: :func:`explore_wts` follows
instead the runs of the WTS through the same on-the-fly construction that ``synth`` searches
(:meth:`~tubeplan.logic.automaton.TimedBuchiAutomaton.step` on exact clock values in ticks), and keeps
every automaton edge that some run of the WTS takes. The letters are those the WTS's states carry
and the guards those its durations reach. The exported automaton is a part of the whole one
that contains every run over a timed word of the WTS, so on those words it accepts exactly what the
whole automaton accepts: composed with the WTS, it has an accepting run iff synth finds one.

Event names
-----------
A letter (the set of the formula's propositions that hold) is the event ``e`` followed, for each
proposition in sorted order, by ``_`` and the proposition with every ``_`` written ``U`` (any other
character outside ``a-z0-9`` is written ``X<hex code>X``, upper case). ``{}`` is ``e``, ``{a, b}``
is ``e_a_b``, ``{a_b}`` is ``e_aUb``; :func:`letter_of_event` reads a name back. The separator
``_`` never occurs inside an encoded proposition, so distinct letters have distinct events.

Clocks and acceptance
---------------------
Constants are integer ticks of the time unit (the greatest common divisor of the durations and
the formula's bounds). ``x0, x1, …`` are the automaton's clocks, numbered by age; ``z`` is reset
on every edge and makes the first letter come at time 0 and each later one at least the least
duration after the previous one; the WTS's automaton has the clock ``y``. Acceptance is
generalised Büchi: a location carries ``acc`` (one set, or none: then every location does) or
``acc0, acc1, …`` (one label per set). A label that no reachable location carries is declared on
a location ``unreachable`` that no edge enters, so that ``tck-liveness -l`` always knows it.
"""
from __future__ import annotations

import json
from collections import deque
from fractions import Fraction
from typing import Callable, Optional
from xml.sax.saxutils import escape as _xml

from tubeplan.core.errors import InputError, printable
from tubeplan.core.limits import MAX_EXPORT_EDGES, MAX_PRODUCT_NODES
from tubeplan.logic.automaton import ExportedAutomaton, TimedBuchiAutomaton, _dec, _letters, _simplify
from tubeplan.model.formats import WTS

__all__ = [
    "event_name",
    "letter_of_event",
    "explore_wts",
    "acceptance_labels",
    "tba_text",
    "product_tck",
    "product_uppaal",
    "uppaal_query",
    "ACCEPTANCE_CLOCK",
]

#: the UPPAAL export's clock that counts the ticks since the last accepting visit
ACCEPTANCE_CLOCK = "since_acc"

_PLAIN = set("abcdefghijklmnopqrstuvwxyz0123456789")


# -- event names -------------------------------------------------------------------------------


def _encode(prop: str) -> str:
    return "".join(c if c in _PLAIN else "U" if c == "_" else f"X{ord(c):X}X" for c in prop)


def _decode(text: str) -> str:
    out, i = [], 0
    while i < len(text):
        c = text[i]
        if c == "U":
            out.append("_")
        elif c == "X":
            end = text.index("X", i + 1)
            out.append(chr(int(text[i + 1:end], 16)))
            i = end
        elif c in _PLAIN:
            out.append(c)
        else:
            raise ValueError(f"not an encoded proposition: {text!r}")
        i += 1
    return "".join(out)


def event_name(letter) -> str:
    """The event of a letter: ``e``, then ``_`` and each proposition (sorted) with ``_`` written ``U``."""
    return "".join(["e"] + ["_" + _encode(p) for p in sorted(letter)])


def letter_of_event(name: str) -> frozenset:
    """The letter of an event name (the inverse of :func:`event_name`)."""
    if name == "e":
        return frozenset()
    if not name.startswith("e_"):
        raise ValueError(f"not an event name: {name!r}")
    return frozenset(_decode(part) for part in name[2:].split("_"))


def _letter_key(letter) -> tuple:
    return (len(letter), sorted(letter))


# -- the part of the automaton that the runs of a WTS take --------------------------------------


def explore_wts(tba: TimedBuchiAutomaton, wts: WTS, unit: Fraction, *,
                max_nodes: Optional[int] = MAX_PRODUCT_NODES, max_edges: Optional[int] = MAX_EXPORT_EDGES,
                progress: Optional[Callable[[int, int], None]] = None) -> ExportedAutomaton:
    """The automaton edges that the runs of ``wts`` take, found by exploring the whole product.

    Product nodes are ``(state, location, clock values)`` with each clock capped just above the
    largest constant its slot compares it with (as :class:`tubeplan.logic.product.Product` does);
    every node is expanded once. ``progress(done, known)`` is called every few hundred nodes.
    More than ``max_nodes`` product nodes or ``max_edges`` automaton edges is an
    :class:`InputError` that names the option raising the limit.
    """
    states = [s.id for s in wts.states]
    index = {sid: i for i, sid in enumerate(states)}
    props = tba.propositions
    letters = [frozenset(s.labels) & props for s in wts.states]
    succ: list[list[tuple[int, int]]] = [[] for _ in states]
    for t in wts.transitions:
        ticks = Fraction(t.duration) / unit
        if ticks.denominator != 1 or ticks <= 0:
            raise ValueError(f"duration {t.duration} is not a positive multiple of {unit}")
        succ[index[t.source]].append((index[t.target], int(ticks)))
    min_delay = min((d for out in succ for _, d in out), default=1)
    wts_letters = sorted(set(letters), key=_letter_key)
    exp = ExportedAutomaton(tba, min_delay, letters=wts_letters,
                            scope=f"restricted to the runs of the WTS: the letters {_letters_text(wts_letters)} "
                                  f"and the clock values its durations reach")
    caps: dict = {}
    clocked: dict = {}

    def caps_of(lid):
        out = caps.get(lid)
        if out is None:
            out = caps[lid] = [1 + max((n.hi if n.hi is not None else n.lo) for n in map(tba.nodes.__getitem__, nids))
                               for _, nids in tba.locations[lid].slots]
        return out

    def clocked_of(lid):
        out = clocked.get(lid)
        if out is None:
            out = clocked[lid] = [(clock, tba.nodes[nid]) for clock, nid in tba.clocked_obligations(lid)]
        return out

    edge_ids: dict = {}
    guards: dict = {}
    located = {tba.initial}
    exp.locations.append(tba.initial)
    nodes: dict = {}
    queue: deque = deque()

    def record(lid, letter, outcomes, edge):
        key = (lid, letter, outcomes, edge)
        if key in edge_ids:
            return
        guard = guards.get((lid, outcomes))
        if guard is None:
            guard = guards[(lid, outcomes)] = _simplify(
                [c for (clock, node), o in zip(clocked_of(lid), outcomes) for c in node.guard(clock, o)])
        edge_ids[key] = len(exp.edges)
        exp.edges.append((lid, letter, guard, edge.sources, edge.target))
        if max_edges is not None and len(exp.edges) > max_edges:
            raise InputError(f"the export has more than {max_edges} edges; raise `max_export_edges`")
        exp.clocks = max(exp.clocks, len(edge.sources))
        if edge.target not in located:
            located.add(edge.target)
            exp.locations.append(edge.target)

    def visit(key):
        if key not in nodes:
            if max_nodes is not None and len(nodes) >= max_nodes:
                raise InputError(f"the export explores more than {max_nodes} product nodes; "
                                 f"raise `max_product_nodes`")
            nodes[key] = len(nodes)
            queue.append(key)

    for sid in wts.initial:
        s = index[sid]
        for edge in tba.step(tba.initial, letters[s], ()):
            record(tba.initial, letters[s], (), edge)
            visit((s, edge.target, tuple(0 for _ in tba.locations[edge.target].slots)))
    done = 0
    while queue:
        s, lid, vals = queue.popleft()
        cap, obligations = caps_of(lid), clocked_of(lid)
        for t, d in succ[s]:
            advanced = [min(v + d, c) for v, c in zip(vals, cap)]
            outcomes = tuple(node.outcome(advanced[clock]) for clock, node in obligations)
            for edge in tba.step(lid, letters[t], outcomes):
                record(lid, letters[t], outcomes, edge)
                new_caps = caps_of(edge.target)
                visit((t, edge.target, tuple(0 if src is None else min(advanced[src], c)
                                             for src, c in zip(edge.sources, new_caps))))
        done += 1
        if progress is not None and done % 256 == 0:
            progress(done, len(nodes))
    if progress is not None:
        progress(done, len(nodes))
    exp.product_nodes = len(nodes)
    return exp


def _letters_text(letters) -> str:
    return ", ".join("{" + ",".join(sorted(l)) + "}" for l in letters) or "(none)"


# -- acceptance labels -----------------------------------------------------------------------


def acceptance_labels(tba: TimedBuchiAutomaton) -> list:
    """The labels an accepting cycle must visit: ``["acc"]`` for at most one set, else ``acc0, acc1, …``."""
    n = len(tba.acceptance)
    return ["acc"] if n <= 1 else [f"acc{k}" for k in range(n)]


def _labels_of(tba: TimedBuchiAutomaton, lid: int) -> list:
    if tba.locations[lid].initial:
        return [] if tba.acceptance else ["acc"]
    if not tba.acceptance:
        return ["acc"]
    acc = tba.accepting(lid)
    if len(tba.acceptance) == 1:
        return ["acc"] if acc else []
    return [f"acc{k}" for k in sorted(acc)]


def _missing_labels(exp: ExportedAutomaton) -> list:
    used = {label for lid in exp.locations for label in _labels_of(exp.tba, lid)}
    return [label for label in acceptance_labels(exp.tba) if label not in used]


def _acceptance_lines(exp: ExportedAutomaton) -> list:
    tba = exp.tba
    if not tba.acceptance:
        lines = ["# acceptance: no unbounded until, every location is accepting (label acc)"]
    else:
        lines = ["# acceptance (generalised Buchi): an accepting run visits every label infinitely often;"]
        for label, nid in zip(acceptance_labels(tba), tba.acceptance):
            lines.append(f"#   {label}: no pending {printable(tba.describe(nid))}")
    missing = _missing_labels(exp)
    if missing:
        lines.append(f"# no reachable location carries {', '.join(missing)}: the location 'unreachable', which no "
                     f"edge enters, declares it, and every liveness check of it answers empty")
    return lines


# -- the automaton alone -----------------------------------------------------------------------


def _updates(sources: tuple) -> list:
    """Clock updates of an edge, in an order that reads every clock before overwriting it.

    Clock ``i`` takes over clock ``sources[i] > i`` (or is reset), so updating in increasing ``i``
    reads each clock before it is written (TChecker applies the updates one after the other).
    """
    return [f"x{i}=0" if src is None else f"x{i}=x{src}" for i, src in enumerate(sources) if src != i]


def _delay_guard(exp: ExportedAutomaton, src: int) -> list:
    return [("z", "==", 0)] if exp.tba.locations[src].initial else [("z", ">=", exp.min_delay)]


def _event_letters(exp: ExportedAutomaton) -> list:
    return exp.letters if exp.letters is not None else _letters(exp.tba.propositions)


def _header(exp: ExportedAutomaton, what: str) -> list:
    tba = exp.tba
    lines = [f"# {what}: {printable(tba.describe(tba.root))}"]
    if exp.scope:
        lines.append(f"# {exp.scope}")
    else:
        lines.append("# every letter and guard outcome of the automaton")
    lines += [
        f"# time unit {_dec(tba.time_unit)} s: every constant is in ticks; clocks x0.. (by age), z (delay since "
        f"the previous letter, at least {exp.min_delay} ticks)",
        "# events: e = no proposition holds; e_p_q = exactly p and q hold (sorted; '_' inside a proposition is "
        "written 'U')",
    ]
    return lines + _acceptance_lines(exp)


def _tck_process(exp: ExportedAutomaton, proc: str) -> list:
    """``location`` and ``edge`` lines of the automaton as TChecker process ``proc``."""
    tba = exp.tba
    index = {lid: i for i, lid in enumerate(exp.locations)}
    lines = []
    for lid in exp.locations:
        attrs = []
        if tba.locations[lid].initial:
            attrs.append("initial:")
        if _labels_of(tba, lid):
            attrs.append("labels:" + ",".join(_labels_of(tba, lid)))
        lines.append(f"location:{proc}:l{index[lid]}{{{' : '.join(attrs)}}}")
    missing = _missing_labels(exp)
    if missing:
        lines.append(f"location:{proc}:unreachable{{labels:{','.join(missing)}}}")
    for s, letter, g, r, t in exp.edges:
        guard = "&&".join(f"{c}{op}{k}" for c, op, k in _delay_guard(exp, s) + list(g))
        do = ";".join(_updates(r) + ["z=0"])
        lines.append(f"edge:{proc}:l{index[s]}:l{index[t]}:{event_name(letter)}{{provided:{guard} : do:{do}}}")
    return lines


def _check_line(exp: ExportedAutomaton, path: str = "FILE") -> str:
    return f"# check: tck-liveness -a couvscc -l {','.join(acceptance_labels(exp.tba))} {path}"


def tba_text(exp: ExportedAutomaton, kind: str) -> str:
    """The explored automaton as TChecker (``tck``), Graphviz (``dot``) or ``json`` text."""
    writer = _TBA_WRITERS.get(kind)
    if writer is None:
        raise InputError(f"unknown automaton export format {kind!r} (use .tck, .dot or .json)")
    return writer(exp)


def _tba_json(exp: ExportedAutomaton) -> str:
    tba = exp.tba
    index = {lid: i for i, lid in enumerate(exp.locations)}
    data = {
        "formula": tba.describe(tba.root),
        "scope": exp.scope or "every letter and guard outcome",
        "time_unit": _dec(tba.time_unit),
        "min_delay_ticks": exp.min_delay,
        "clocks": [f"x{i}" for i in range(exp.clocks)] + ["z"],
        "acceptance": [tba.describe(n) for n in tba.acceptance],
        "acceptance_labels": acceptance_labels(tba),
        "events": {event_name(letter): sorted(letter) for letter in _event_letters(exp)},
        "locations": [
            {"id": f"l{index[lid]}", "initial": tba.locations[lid].initial, "labels": _labels_of(tba, lid),
             "obligations": tba.location_text(lid)}
            for lid in exp.locations
        ],
        "edges": [
            {"source": f"l{index[s]}", "target": f"l{index[t]}", "letter": sorted(letter),
             "event": event_name(letter),
             "guard": [f"{c}{op}{k}" for c, op, k in _delay_guard(exp, s) + list(g)],
             "update": _updates(r) + ["z=0"]}
            for s, letter, g, r, t in exp.edges
        ],
    }
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def _tba_dot(exp: ExportedAutomaton) -> str:
    tba = exp.tba
    index = {lid: i for i, lid in enumerate(exp.locations)}
    lines = ["digraph tba {", "  rankdir=LR;", '  node [shape=box, fontname="monospace"];']
    lines += ["  // " + line[2:] for line in _header(exp, "timed Buchi automaton of")]
    for lid in exp.locations:
        shape = ", peripheries=2" if _labels_of(tba, lid) else ""
        text = tba.location_text(lid).replace("\\", "\\\\").replace('"', '\\"')
        lines.append(f'  l{index[lid]} [label="l{index[lid]}\\n{text}"{shape}];')
    lines.append('  start [shape=point]; start -> l0;')
    for s, letter, g, r, t in exp.edges:
        guard = " && ".join(f"{c}{op}{k}" for c, op, k in g) or "true"
        ups = _updates(r)
        reset = " / " + ", ".join(u.replace("=", ":=") for u in ups) if ups else ""
        lines.append(f'  l{index[s]} -> l{index[t]} [label="{{{",".join(sorted(letter))}}} {guard}{reset}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def _tba_tck(exp: ExportedAutomaton) -> str:
    lines = _header(exp, "timed Buchi automaton of") + [_check_line(exp), "system:tubeplan_tba"]
    lines += [f"event:{event_name(letter)}" for letter in _event_letters(exp)]
    lines += [f"clock:1:x{i}" for i in range(exp.clocks)] + ["clock:1:z", "process:tba"]
    lines += _tck_process(exp, "tba")
    return "\n".join(lines) + "\n"


_TBA_WRITERS = {"json": _tba_json, "dot": _tba_dot, "tck": _tba_tck}


# -- the product network -------------------------------------------------------------------------


def _wts_edges(exp: ExportedAutomaton, wts: WTS) -> tuple:
    """``(state letters, [(source index or None for start, target index, ticks)])`` of the WTS automaton."""
    tba = exp.tba
    index = {s.id: i for i, s in enumerate(wts.states)}
    letters = [frozenset(s.labels) & tba.propositions for s in wts.states]
    edges: list[tuple[Optional[int], int, int]] = [(None, index[sid], 0) for sid in wts.initial]
    for t in wts.transitions:
        ticks = Fraction(t.duration) / tba.time_unit
        edges.append((index[t.source], index[t.target], int(ticks)))
    return letters, edges


def _product_letters(exp: ExportedAutomaton, wts_letters: list) -> list:
    return sorted(set(_event_letters(exp)) | set(wts_letters), key=_letter_key)


def product_tck(exp: ExportedAutomaton, wts: WTS, name: str = "the WTS") -> str:
    """The network of the automaton (process ``tba``) and a timed automaton of ``wts`` (process ``wts``).

    The WTS's automaton has a location ``start`` (initial) and one location ``s<i>`` per state;
    from ``start`` an edge to each initial state at time 0, and one edge per transition with the
    guard ``y==<duration in ticks>`` and the reset ``y=0``. Each edge's event is the letter of its
    target state, synchronised with the automaton's edges of that letter.
    """
    letters, edges = _wts_edges(exp, wts)
    labels = acceptance_labels(exp.tba)
    lines = _header(exp, f"product of {printable(name)} and the timed Buchi automaton of") + [
        "# processes: tba (the automaton) and wts (one location per WTS state, clock y reset on every "
        "transition, guard y == duration); every event is synchronised",
        f"# the mission has an accepting run iff this network has one: tck-liveness -a couvscc -l "
        f"{','.join(labels)} FILE",
        "# answers non-empty (prints a lasso with -C) or empty; -a ndfs works as well for a single label",
        "system:tubeplan_mission",
    ]
    events = _product_letters(exp, letters)
    lines += [f"event:{event_name(letter)}" for letter in events]
    lines += [f"clock:1:x{i}" for i in range(exp.clocks)] + ["clock:1:z", "clock:1:y"]
    lines += ["process:tba"] + _tck_process(exp, "tba")
    lines += ["process:wts", "location:wts:start{initial:}"]
    for i, s in enumerate(wts.states):
        lines.append(f"# s{i} = WTS state {printable(s.id)}, letter {{{','.join(sorted(letters[i]))}}}")
        lines.append(f"location:wts:s{i}{{}}")
    for src, dst, ticks in edges:
        source = "start" if src is None else f"s{src}"
        attrs = f"provided:y=={ticks}" + ("" if src is None else " : do:y=0")
        lines.append(f"edge:wts:{source}:s{dst}:{event_name(letters[dst])}{{{attrs}}}")
    lines += [f"sync:tba@{event_name(letter)}:wts@{event_name(letter)}" for letter in events]
    return "\n".join(lines) + "\n"


def _acceptance_bound(exp: ExportedAutomaton, wts: WTS) -> int:
    """Ticks within which an accepting run can always visit acceptance again (see :func:`product_uppaal`)."""
    longest = max((Fraction(t.duration) / exp.tba.time_unit for t in wts.transitions), default=1)
    return (exp.product_nodes + len(wts.initial) + 1) * max(1, len(exp.tba.acceptance)) * int(longest)


def _uppaal_edges(exp: ExportedAutomaton) -> list:
    """The automaton's edges for UPPAAL: ``(source, target, letter, guard, update)`` texts.

    UPPAAL assigns only integers to clocks, so a clock cannot take over another one: the slots'
    clocks are the array ``c`` indexed through the integer array ``slot`` (``slot[i]`` is the
    physical clock of the i-th oldest slot). An edge moves the indices as the automaton moves its
    clocks, and a new slot takes the lowest free clock (the function ``fresh``), which it resets.
    With several acceptance sets, the integer ``phase`` counts the sets visited in order (the
    usual degeneralisation; one copy of the edge per phase): an edge is accepting, and resets
    :data:`ACCEPTANCE_CLOCK`, when it completes the round. With one set an edge is accepting when
    it enters an accepting location, with none every edge is.
    """
    tba = exp.tba
    k = len(tba.acceptance)
    index = {lid: i for i, lid in enumerate(exp.locations)}
    out = []
    for src, letter, guard, sources, dst in exp.edges:
        g = ["z == 0" if tba.locations[src].initial else f"z >= {exp.min_delay}"]
        g += [f"c[slot[{c[1:]}]] {op} {v}" for c, op, v in guard]
        update = [f"slot[{i}] = slot[{j}]" for i, j in enumerate(sources) if j is not None and j != i]
        if None in sources:
            m = len(sources) - 1
            update += [f"slot[{m}] = fresh({m})", f"c[slot[{m}]] = 0"]
        update.append("z = 0")
        acc = tba.accepting(dst)
        if k <= 1:
            out.append((index[src], index[dst], letter, " && ".join(g),
                        ", ".join(update + ([ACCEPTANCE_CLOCK + " = 0"] if k == 0 or acc else []))))
            continue
        for phase in range(k):
            if phase not in acc:
                continue
            done = phase + 1 == k
            extra = [f"phase = {0 if done else phase + 1}"] + ([ACCEPTANCE_CLOCK + " = 0"] if done else [])
            out.append((index[src], index[dst], letter, " && ".join(g + [f"phase == {phase}"]),
                        ", ".join(update + extra)))
        stay = [p for p in range(k) if p not in acc]
        if stay:
            cond = " || ".join(f"phase == {p}" for p in stay)
            out.append((index[src], index[dst], letter, " && ".join(g + [f"({cond})" if len(stay) > 1 else cond]),
                        ", ".join(update)))
    return out


_FRESH = """int fresh(int m) {
    // the lowest clock of c that the slots 0 .. m-1 do not use
    int p = 0;
    int i = 0;
    while (i < m) {
        if (slot[i] == p) { p++; i = 0; } else { i++; }
    }
    return p;
}
"""


def _xml_transition(src: str, dst: str, guard: str, sync: str, assign: str) -> str:
    labels = [f'<label kind="guard">{_xml(guard)}</label>' if guard else "",
              f'<label kind="synchronisation">{_xml(sync)}</label>',
              f'<label kind="assignment">{_xml(assign)}</label>' if assign else ""]
    return (f'    <transition><source ref="{src}"/><target ref="{dst}"/>'
            f'{"".join(labels)}</transition>')


def product_uppaal(exp: ExportedAutomaton, wts: WTS, name: str = "the WTS") -> str:
    """The network as UPPAAL XML (``flat-1_2.dtd``): templates ``tba`` and ``wts``, binary channels.

    The WTS's template sends the letter of each state it enters (``e_p!``), the automaton's
    receives it (``e_p?``); clocks as in :func:`_uppaal_edges`, whose accepting edges reset
    :data:`ACCEPTANCE_CLOCK`. Every delay is a WTS duration of at least one tick, and on integer
    clock values the network is a finite graph of at most ``N`` nodes that matter (``N`` = the
    product nodes, plus the start, times the acceptance sets); an accepting lasso, when there is
    one, can be chosen to accept at least every ``N * longest duration`` ticks. So the mission has
    an accepting run iff ``E[] since_acc <= N * longest`` holds (:func:`uppaal_query`).
    """
    tba = exp.tba
    letters, wts_edges = _wts_edges(exp, wts)
    events = _product_letters(exp, letters)
    n = exp.clocks
    comment = "\n".join(["// " + line[2:] for line in _header(exp, f"product of {printable(name)} and the timed "
                                                                         f"Buchi automaton of")])
    decl = [comment,
            "// templates: tba (the automaton, clocks c[slot[i]] by age) and wts (one location per WTS state,",
            "// clock y reset on every transition, guard y == duration); every letter is a binary channel",
            f"// query (in the .q file beside this one): {uppaal_query(exp, wts).splitlines()[-1]}"]
    if n:
        decl += [f"const int SLOTS = {n};", "clock c[SLOTS];",
                 f"int[0,SLOTS-1] slot[SLOTS] = {{{', '.join(str(i) for i in range(n))}}};"]
    decl.append(f"clock z, y, {ACCEPTANCE_CLOCK};")
    if len(tba.acceptance) > 1:
        decl.append(f"int[0,{len(tba.acceptance) - 1}] phase = 0;")
    decl.append(f"chan {', '.join(event_name(l) for l in events)};")
    if n:
        decl.append(_FRESH)
    out = ['<?xml version="1.0" encoding="utf-8"?>',
           "<!DOCTYPE nta PUBLIC '-//Uppaal Team//DTD Flat System 1.1//EN' "
           "'http://www.it.uu.se/research/group/darts/uppaal/flat-1_2.dtd'>",
           "<nta>", f"  <declaration>{_xml(chr(10).join(decl))}\n</declaration>", "  <template>",
           "    <name>tba</name>"]
    for i, lid in enumerate(exp.locations):
        text = f"l{i}: {tba.location_text(lid)}; acceptance sets {sorted(tba.accepting(lid))}"
        out.append(f'    <location id="a{i}"><name>l{i}</name>'
                   f'<label kind="comments">{_xml(printable(text))}</label></location>')
    out.append('    <init ref="a0"/>')
    for src, dst, letter, guard, update in _uppaal_edges(exp):
        out.append(_xml_transition(f"a{src}", f"a{dst}", guard, f"{event_name(letter)}?", update))
    out += ["  </template>", "  <template>", "    <name>wts</name>",
            '    <location id="w_start"><name>wstart</name></location>']
    for i, s in enumerate(wts.states):
        out.append(f'    <location id="w{i}"><name>s{i}</name>'
                   f'<label kind="comments">{_xml(printable(f"WTS state {s.id}"))}</label></location>')
    out.append('    <init ref="w_start"/>')
    for src, dst, ticks in wts_edges:
        out.append(_xml_transition("w_start" if src is None else f"w{src}", f"w{dst}", f"y == {ticks}",
                                   f"{event_name(letters[dst])}!", "" if src is None else "y = 0"))
    out += ["  </template>", "  <system>system tba, wts;</system>", "</nta>"]
    return "\n".join(out) + "\n"


def uppaal_query(exp: ExportedAutomaton, wts: WTS) -> str:
    """The ``.q`` file of :func:`product_uppaal`: the Büchi condition as an ``E[]`` query."""
    bound = _acceptance_bound(exp, wts)
    return ("/*\n"
            " The mission has an accepting run iff this query is satisfied: some infinite run visits\n"
            f" acceptance at least every {bound} ticks ({_dec(bound * exp.tba.time_unit)} s), which every\n"
            " accepting run of this finite network can be made to do (see the XML's declarations).\n"
            "*/\n"
            f"E[] {ACCEPTANCE_CLOCK} <= {bound}\n")
