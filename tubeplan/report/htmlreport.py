"""One self-contained HTML page of an execution, with every figure embedded.

It is ``report.html`` of ``tubeplan run`` and of ``tubeplan execute --html FILE``.

The page opens with a summary (the verdict, the guarantee, the plan's duration, the tightest
window, the time robustness) and links to its sections: the verdicts and the guarantee, the plan
as a table, the formula with the slack and time robustness of each of its timed operators, the tube
certificate, the replayed transitions, the abstraction's transitions and rejected pairs (when the
WTS is given), the Monte Carlo trials and every figure, embedded as a ``data:`` URI. It needs no
network and no JavaScript: the CSS is inline, every user text is escaped. Tables grow with their
rows (on a narrow screen each row is a card) and print whole; each figure is a link to its file,
relative to the page's folder, or, for a figure with no file, to itself enlarged over the page.
"""
from __future__ import annotations

import base64
import html
import io
import logging
import numbers
import os
import urllib.parse
from pathlib import Path
from typing import Callable, Optional

from tubeplan import __version__
from tubeplan.core.outputs import write_text_atomic
from tubeplan.logic.evaluator import evaluate
from tubeplan.logic.timing import robustness_text
from tubeplan.model.mitl import avoided_propositions, format_formula
from tubeplan.report.figures import drawn_figures, figure_entry
from tubeplan.report.plots import FIGURES
from tubeplan.stages.execute import Execution, ReportFigure
from tubeplan.stages.judge import Guarantee

__all__ = ["render_html", "write_html", "figure_images"]

log = logging.getLogger(__name__)

_MIME = {"png": "image/png", "svg": "image/svg+xml"}

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; margin: 0;
       color: #1d2329; background: #f6f7f9; line-height: 1.45; }
main { max-width: 1180px; margin: 0 auto; padding: 1.2rem clamp(0.75rem, 3vw, 1.6rem) 3rem; background: #fff; }
h1 { font-size: 1.5rem; margin: 0.4rem 0 0.2rem; overflow-wrap: anywhere; }
h2 { font-size: 1.15rem; margin: 2rem 0 0.5rem; border-bottom: 1px solid #d8dde3; padding-bottom: 0.2rem; }
h3 { font-size: 1rem; margin: 1.2rem 0 0.4rem; }
code, .formula { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 0.92em; }
code { overflow-wrap: anywhere; }
.formula { background: #f1f3f5; padding: 0.4rem 0.6rem; border-radius: 4px; display: inline-block; max-width: 100%;
           box-sizing: border-box; overflow-wrap: anywhere; white-space: pre-wrap; }
.badge { display: inline-block; padding: 0.1rem 0.55rem; border-radius: 3px; font-weight: 600; font-size: 0.85em;
         white-space: nowrap; border: 1px solid transparent; }
.ok { background: #d9f2df; color: #11602a; }
.bad { background: #fbdcdc; color: #8a1010; }
.na { background: #eceff2; color: #4a5560; }
.assumed { background: #fff; color: #3d4852; border-color: #9aa5b1; }
.summary { border: 1px solid #d8dde3; border-radius: 6px; padding: 0.6rem 0.9rem; margin: 0.8rem 0;
           background: #fafbfc; }
.summary dl { display: grid; grid-template-columns: max-content 1fr; gap: 0.3rem 1rem; margin: 0; }
.summary dt { font-weight: 600; color: #4a5560; }
.summary dd { margin: 0; overflow-wrap: anywhere; }
nav ul { list-style: none; padding: 0; margin: 0.6rem 0 0; display: flex; flex-wrap: wrap; gap: 0.2rem 1rem; }
nav a { font-size: 0.9rem; }
table { border-collapse: collapse; margin: 0.4rem 0 0.8rem; font-size: 0.88rem; max-width: 100%; line-height: 1.35; }
th, td { border: 1px solid #d8dde3; padding: 0.16rem 0.5rem; text-align: left; vertical-align: top;
         overflow-wrap: break-word; }
th { background: #eef1f4; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.cycle td { background: #f5f9ff; }
.figures { display: grid; grid-template-columns: repeat(auto-fill, minmax(min(100%, 480px), 1fr)); gap: 0 1.6rem; }
figure { margin: 1rem 0 1.6rem; min-width: 0; }
figure img { display: block; width: 100%; height: auto; border: 1px solid #e3e6ea; box-sizing: border-box; }
figure a.frame { display: block; cursor: zoom-in; }
figcaption { font-size: 0.85rem; color: #4a5560; margin-top: 0.3rem; }
figure .close { display: none; }
.zoom:target ~ a.frame { position: fixed; inset: 0; z-index: 10; overflow: auto; cursor: auto;
                         background: #15191d; padding: 2.6rem 0.5rem 0.5rem; }
.zoom:target ~ a.frame img { width: auto; max-width: none; margin: 0 auto; background: #fff; }
.zoom:target ~ .close { display: block; position: fixed; top: 0.5rem; right: 0.8rem; z-index: 11; color: #fff;
                        font-weight: 600; }
.note { color: #4a5560; font-size: 0.88rem; }
ul.tight { margin: 0.2rem 0 0.6rem; padding-left: 1.3rem; }
@media (max-width: 700px) {
  main { padding-top: 0.6rem; }
  .summary dl { grid-template-columns: 1fr; gap: 0; }
  .summary dd { margin-bottom: 0.4rem; }
  table.cards, table.cards tbody, table.cards tr, table.cards td { display: block; width: auto; }
  table.cards thead { display: none; }
  table.cards tr { border: 1px solid #d8dde3; border-radius: 4px; margin: 0 0 0.5rem; }
  table.cards td { border: 0; border-bottom: 1px solid #eef1f4; display: grid; gap: 0.6rem; justify-items: start;
                   padding: 0.12rem 0.5rem; overflow-wrap: anywhere;
                   grid-template-columns: minmax(6rem, 32%) minmax(0, 1fr); }
  table.cards td:last-child { border-bottom: 0; }
  table.cards td.num { text-align: left; }
  table.cards td::before { content: attr(data-label); font-weight: 600; color: #4a5560; }
  table.cards.compact tr { padding: 0.25rem 0.5rem; }
  table.cards.compact td { display: inline-block; border: 0; padding: 0.05rem 0; margin-right: 0.9rem; }
  table.cards.compact td::before { margin-right: 0.35rem; font-size: 0.92em; }
}
@page { margin: 1.4cm 1.2cm; }
@media print {
  body { background: #fff; font-size: 10pt; }
  main { max-width: none; padding: 0; }
  nav, figure .close { display: none !important; }
  a { color: inherit; text-decoration: none; }
  table { font-size: 8pt; }
  thead { display: table-header-group; }
  tr, .summary, figure { break-inside: avoid; }
  h2, h3 { break-after: avoid; }
  .figures { display: block; }
  figure img { width: auto; max-width: 100%; max-height: 22cm; margin: 0 auto; }
  .badge, th, tr.cycle td, .formula, .summary { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
}
"""


def _e(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def _num(x, digits: int = 4) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, numbers.Real):
        return f"{float(x):.{digits}g}"
    return _e(x)


def _badge(ok: Optional[bool], yes: str = "satisfied", no: str = "violated") -> str:
    if ok is None:
        return '<span class="badge na">—</span>'
    return f'<span class="badge {"ok" if ok else "bad"}">{_e(yes if ok else no)}</span>'


_NUM = ' class="num"'
#: a premise's status: proven, or assumed (taken as given: neutral, not a failure)
_PROVEN = '<span class="badge ok">proven</span>'
_ASSUMED = '<span class="badge assumed">assumed</span>'


def _table(headers: list, rows: list, classes: Optional[list] = None, numeric: tuple = (),
           compact: bool = False) -> str:
    """A table; ``rows`` hold cells already escaped; ``numeric`` are the right-aligned column indices.

    On a narrow screen a table of three columns or more is laid out as one card per row, each
    value beside its column's name (the cell's ``data-label``); ``compact``: the fields of a card
    (short values, many rows) follow one another on its lines.
    """
    labels = [_e(h) for h in headers]
    cards = len(headers) >= 3
    out = [f'<table class="cards{" compact" if compact else ""}">' if cards else "<table>",
           "<thead><tr>" + "".join(f"<th>{h}</th>" for h in labels) + "</tr></thead>", "<tbody>"]
    for k, row in enumerate(rows):
        cls = f' class="{classes[k]}"' if classes and classes[k] else ""
        # a card's cell: its column's name, then the value in one box (however many elements it has)
        cells = "".join(f'<td{_NUM if i in numeric else ""} data-label="{labels[i]}"><span>{c}</span></td>' if cards
                        else f'<td{_NUM if i in numeric else ""}>{c}</td>' for i, c in enumerate(row))
        out.append(f"<tr{cls}>{cells}</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def figure_images(ex: Execution, images: Optional[dict] = None, warn: Callable[[str], None] = log.warning) -> list:
    """``(entry, data URI)`` of every figure that applies to ``ex``.

    A figure that ``ex`` lists (its ``figures``) as PNG or SVG is embedded as it was written, from
    ``images[name]`` (its bytes, as :func:`~tubeplan.report.plots.save_figures` keeps them); any
    other figure (a PDF, one not written, one whose bytes are not given) is drawn again, as PNG.
    Nothing is read from disk.
    """
    by_name = {f.name: f for f in ex.figures or ()}
    images = images or {}
    out = []
    for name in drawn_figures(ex):
        entry = by_name.get(name)
        data = images.get(name) if entry is not None else None
        mime = _MIME.get(Path(entry.path).suffix.lstrip(".").lower()) if data is not None and entry else None
        if data is None or mime is None:
            try:
                buf = io.BytesIO()
                FIGURES[name](ex).savefig(buf, dpi=110, format="png")
                data, mime = buf.getvalue(), "image/png"
            except Exception as exc:  # a figure that cannot be drawn costs that figure only
                warn(f"report.html: figure {name} not drawn: {type(exc).__name__}: {exc}")
                continue
        uri = f"data:{mime};base64," + base64.b64encode(data).decode("ascii")
        out.append((entry or figure_entry(ex, name, None), uri))
    return out


def _plan_rows(ex: Execution) -> tuple:
    """Rows of the plan: every replayed position with its planned and real arrival and labels."""
    m = ex.mission
    labels = {g.id: sorted(g.labels) for g in m.regions}
    rp = ex.replay
    cycle_from = rp.prefix_steps + (rp.repetitions - 1) * rp.cycle_len  # the repetition taken as the cycle
    rows, classes = [], []
    trans = [s.to_dict() for s in rp.segments]  # as the report gives them
    if trans:
        first = trans[0]["source"]
        rows.append(["0", _e(first), _num(0.0), _num(0.0), _e(", ".join(labels.get(first, []))) or "—", "prefix"])
        classes.append("")
    for k, t in enumerate(trans, start=1):
        part = ("prefix" if k - 1 < rp.prefix_steps else
                f"cycle, repetition {(k - 1 - rp.prefix_steps) // max(rp.cycle_len, 1) + 1}")
        real = _num(t["end"]) if t["accepted"] else f'<span class="badge bad">{_e(t["reason"])}</span>'
        rows.append([str(k), ("→ " if t["source"] != t["target"] else "stay ") + _e(t["target"]),
                     _num(t["planned"][1]), real, _e(", ".join(labels.get(t["target"], []))) or "—", _e(part)])
        classes.append("cycle" if k - 1 >= cycle_from else "")
    return rows, classes


def _windows_table(windows: list) -> str:
    """The formula's timed operators, one row each (``margins.windows``)."""
    rows = []
    for w in windows:
        window = f"[{_num(w['window'][0])}, {'∞' if w['window'][1] is None else _num(w['window'][1])}]"
        at = w.get("window_at")
        at_text = "—" if not at else f"[{_num(at[0])}, {'∞' if at[1] is None else _num(at[1])}]"
        if w["operator"] == "G":
            event = "—" if w.get("violated_at") is None else f"fails at {_num(w['violated_at'])}"
        else:
            event = "—" if w.get("met_at") is None else f"met at {_num(w['met_at'])}"
            if w.get("violated_at") is not None:
                event = f"left side fails at {_num(w['violated_at'])}"
        ok = w.get("satisfied")
        if ok is None and "satisfied" not in w:
            ok = w.get("met_at") is not None
        rows.append([f"<code>{_e(w.get('text', w['conjunct']))}</code>", _e(w["operator"]),
                     "nested" if w.get("nested") else "top level", window, _num(w.get("opened_at")), at_text, event,
                     _num(w.get("slack_after_start")), _num(w.get("slack_before_end")), _num(w.get("slack")),
                     _shift(w, "right"), _shift(w, "left"), _num(w.get("activations")),
                     _badge(ok, "held" if w["operator"] == "G" else "met", "failed") if w.get("activations", 1) else
                     '<span class="badge na">never opened</span>'])
    if not rows:
        return '<p class="note">No timed operator was judged (the replay did not complete).</p>'
    return _table(["operator", "kind", "where", "window", "opened at [s]", "window in time [s]", "event [s]",
                   "after start [s]", "before end [s]", "slack [s]", "later [s]", "earlier [s]", "openings",
                   "tightest"], rows, numeric=(4, 7, 8, 9, 10, 11, 12), compact=True)


def _shift_value(x) -> str:
    return "any" if x == "inf" else _num(x)


def _shift(w: dict, side: str) -> str:
    """A window's time robustness on one ``side`` (``right``: later, ``left``: earlier), uniform, and
    per leg below it where that is smaller or was not computed."""
    uniform, per_leg = w.get("time_robustness"), w.get("time_robustness_per_leg")
    if uniform is None:
        return "—"
    cell = _shift_value(uniform[side])
    if per_leg is None:
        return cell + '<br><span class="note">per leg: n/a</span>'
    if per_leg[side] != uniform[side]:
        cell += f'<br><span class="note">per leg: {_shift_value(per_leg[side])}</span>'
    return cell


def _value(v) -> str:
    if isinstance(v, list):
        return ", ".join(_value(x) for x in v) or "—"
    if isinstance(v, dict):
        return f"<code>{_e(v)}</code>"
    return _num(v)


def _kv(d: dict, keys: list) -> str:
    """The entries of ``d`` named in ``keys`` that it holds (not null), as a two-column table."""
    return _table(["key", "value"], [[_e(k), _value(d[k])] for k in keys if d.get(k) not in (None, [], {})])


def _window_span(w: dict) -> str:
    at = w.get("window_at") or w["window"]
    return f"[{_num(at[0])}, {'∞' if at[1] is None else _num(at[1])}] s"


def _tightest(windows: list) -> str:
    """The summary's line on the windows (``margins.windows``): the first that failed, else the window
    with an end of least slack, else why there is none."""
    for w in windows:
        if w.get("satisfied") is False:
            when = f" at {_num(w['violated_at'])} s" if w.get("violated_at") is not None else (
                ": never met" if w["operator"] != "G" and w.get("met_at") is None else "")
            return (f'<span class="badge bad">failed</span> <code>{_e(w.get("text", w["conjunct"]))}</code>{when} '
                    f"(window {_window_span(w)})")
    bounded = [w for w in windows if w["window"][1] is not None and w.get("activations", 1)]
    timed = [w for w in bounded if w.get("slack") is not None]
    if not timed:
        if not windows:
            return "no timed operator was judged"
        return "none: every timed operator's window is unbounded" if not bounded else "no window has a slack"
    w = min(timed, key=lambda w: w["slack"])
    event = "" if w.get("met_at") is None else f", met at {_num(w['met_at'])} s"
    side = ""
    if w.get("slack_before_end") is not None and w["slack_before_end"] == w["slack"]:
        side = " before its end"
    elif w.get("slack_after_start") is not None and w["slack_after_start"] == w["slack"]:
        side = " after its start"
    return (f"<code>{_e(w.get('text', w['conjunct']))}</code>: slack {_num(w['slack'])} s{side} "
            f"(window {_window_span(w)}{event})")


def _duration(ex: Execution) -> str:
    """The summary's line on the plan: how long it is planned and how long the replay took."""
    trans = [s.to_dict() for s in ex.replay.segments]
    if not trans:
        return "no step was replayed"
    planned = trans[-1]["planned"][1] - trans[0]["planned"][0]
    steps = f"{len(trans)} step{'s' if len(trans) != 1 else ''}"
    rp = ex.replay
    cycle = ""
    if rp.cycle_len and rp.repetitions:
        cycle = (f", the cycle of {rp.cycle_len} step{'s' if rp.cycle_len != 1 else ''} replayed "
                 f"{'once' if rp.repetitions == 1 else f'{rp.repetitions} times'}")
    if all(t["accepted"] for t in trans) and trans[-1].get("end") is not None and trans[0].get("start") is not None:
        real = f"{_num(trans[-1]['end'] - trans[0]['start'])} s replayed"
    else:
        real = '<span class="badge bad">replay stopped</span>'
    return f"{_num(planned)} s planned, {real} ({steps}{cycle})"


def _guarantee_line(g: Optional[Guarantee]) -> str:
    if g is None:
        return "none stated"
    text = (f"<strong>{_e(g.scope)}</strong> (|d| &le; {_num(g.disturbance_bound)}, certificate "
            f"{_e(g.certificate or 'none')})")
    prem = g.premises
    if prem:
        proven = sum(1 for p in prem if p.proven)
        text += f"; {proven} of {len(prem)} premises proven, {len(prem) - proven} assumed"
    if g.reasons:
        text += "; " + _e("; ".join(g.reasons))
    return text


def _href(target, base: Path) -> str:
    """``target`` (a path as the report names it) as a link from a page in the folder ``base``."""
    try:
        rel = os.path.relpath(target, base)
    except ValueError:  # another drive: no relative path
        return Path(target).resolve().as_uri()
    return urllib.parse.quote(Path(rel).as_posix())


def _anchor(name: str) -> str:
    """An id of the page made of ``name`` (figure names are identifiers; anything else is replaced)."""
    return "".join(c if c.isascii() and (c.isalnum() or c in "-_") else "_" for c in name)


def render_html(ex: Execution, images: list, wts: Optional[dict] = None, warnings: Optional[list] = None,
                base=None) -> str:
    """The page (see the module docstring) of the execution ``ex`` with the figures ``images``
    (``(entry, data URI)`` pairs, :func:`figure_images`) and, when given, the WTS document.

    ``base`` is the folder the page is read from (default: the working directory): the links to
    the figures' files are relative to it.
    """
    base = Path(base if base is not None else ".")
    name = ex.mission.name
    formula = format_formula(ex.formula)
    parts = []
    sections = [("verdicts", "Verdicts"), ("plan", "Plan"), ("formula", "Formula and windows"),
                ("margins", "Margins"), ("tube", "Tube certificate"), ("transitions", "Transitions")]
    if wts is not None:
        sections.append(("abstraction", "Abstraction"))
    if ex.trials is not None:
        sections.append(("trials", "Monte Carlo"))
    sections.append(("figures", "Figures"))
    parts.append(f'<h1 id="top">{_e(name)} {_badge(ex.satisfied, "SATISFIED", "VIOLATED")}</h1>')
    parts.append(f'<p><span class="formula">{_e(formula)}</span></p>')

    # the summary
    g = ex.guarantee
    verdicts = ex.verdicts.items()
    failed = [k.replace("_", " ") for k, v in verdicts if not v.satisfied]
    verdict = _badge(ex.satisfied, "satisfied", "violated") + " " + (
        _e("; ".join(f"{k} violated" for k in failed)) if failed else
        _e(", ".join(k.replace("_", " ") for k, _ in verdicts) + ": all satisfied"))
    mg = ex.margins
    windows = mg.windows or []
    facts = [("Verdict", verdict), ("Guarantee", _guarantee_line(g)), ("Plan duration", _duration(ex)),
             ("Tightest window", _tightest(windows))]
    if mg.time_robustness is not None:
        # the formula's own verdict on the timed run, the one its robustness keeps
        held = evaluate(ex.formula, ex.realised).satisfied if ex.realised is not None else ex.satisfied
        facts.append(("Time robustness", _e(robustness_text(held, mg.time_robustness, mg.time_robustness_per_leg))))
    if mg.least_avoided_clearance is not None:
        facts.append(("Least gap to avoided regions", f"{_num(mg.least_avoided_clearance)} m"))
    parts.append('<section class="summary" id="summary" aria-label="Summary"><dl>'
                 + "".join(f"<dt>{_e(k)}</dt><dd>{v}</dd>" for k, v in facts) + "</dl>"
                 + '<nav aria-label="Sections"><ul>' + "".join(f'<li><a href="#{k}">{_e(t)}</a></li>'
                                                               for k, t in sections)
                 + "</ul></nav></section>")

    # verdicts and guarantee
    parts.append('<h2 id="verdicts">Verdicts and guarantee</h2>')
    rows = [[_e(k.replace("_", " ")), _badge(v.satisfied), _e(v.explanation or "—")] for k, v in verdicts]
    parts.append(_table(["verdict", "result", "why"], rows))
    if ex.replay.failure:
        parts.append(f'<p><span class="badge bad">replay stopped</span> {_e(ex.replay.failure)}</p>')
    if g is not None:
        parts.append(f"<p>The verdict holds for <strong>{_e(g.scope)}</strong> "
                     f"(|d| &le; {_num(g.disturbance_bound)}; "
                     f"certificate: {_e(g.certificate or 'none')}; nominal run robust to the tube: "
                     f"{_badge(g.robust.get('satisfied'), 'yes', 'no')}).</p>")
        if g.reasons:
            parts.append('<ul class="tight">' + "".join(f"<li>{_e(x)}</li>" for x in g.reasons) + "</ul>")
        prem = [[_e(p.statement), _e(p.basis), _PROVEN if p.proven else _ASSUMED] for p in g.premises]
        if prem:
            parts.append("<h3>What the guarantee rests on</h3>")
            parts.append('<p class="note">A proven premise is checked by tubeplan; an assumed one is taken as '
                         "given (about the robot, its environment or the controller's implementation) and is "
                         "not checked: the guarantee holds as far as it does.</p>")
            parts.append(_table(["premise", "basis", "status"], prem))
    prov = ex.provenance or {}
    if prov.get("status") == "mismatch":
        parts.append('<p><span class="badge bad">run planned on another mission</span> '
                     + _e("; ".join(prov.get("problems", []))) + "</p>")

    # plan
    parts.append('<h2 id="plan">Plan</h2>')
    rows, classes = _plan_rows(ex)
    parts.append('<p class="note">Every replayed step: the planned arrival time (synth), the real one '
                 "(the leg's end during the replay) and the labels of the state reached. Shaded rows: the cycle "
                 "repetition taken as the realised lasso's cycle.</p>")
    parts.append(_table(["#", "state", "planned arrival [s]", "real arrival [s]", "labels", "part"], rows, classes,
                        numeric=(0, 2, 3), compact=True))

    # formula
    parts.append('<h2 id="formula">Formula and windows</h2>')
    parts.append(f'<p><span class="formula">{_e(formula)}</span></p>')
    parts.append('<p class="note">Every timed operator, at any depth, with its tightest opening on the realised '
                 "timed run. A nested operator is opened at each position whose truth of it matters, and its "
                 "window counts from there; the slack is the distance of the meeting time to the nearer end of "
                 "the window (for G: how far the window could widen before a failing position falls in it). "
                 "Later and earlier are the time robustness, the least over its openings: how far every arrival "
                 "after an opening may move, all by the same amount, before the operator's verdict there "
                 "changes (any: no amount changes it); per leg, when smaller: with each leg late (or early) on "
                 "its own, how large the delays may grow in all.</p>")
    parts.append(_windows_table(windows))

    # margins
    parts.append('<h2 id="margins">Margins</h2>')
    avoid = sorted(avoided_propositions(ex.formula))
    regions = sorted(mg.avoided_region_clearance)
    which = (f" (here {_e(', '.join(avoid))}: {_e(', '.join(regions)) or 'no region'})" if avoid else
             " (here none: no proposition occurs only negated)")
    parts.append('<p class="note">Measured on the whole replayed real trajectory. A gap is the distance between '
                 "the robot's ball and a region (negative: they overlap). The gaps here are to the regions the "
                 f"formula avoids, those carrying a proposition that occurs only negated{which}; the transitions' "
                 "“least gap to the other regions” also counts the regions to visit that a leg passes by, so it "
                 "can be smaller.</p>")
    rows = []
    if mg.measured:
        rows.append(["least gap to the regions to avoid [m]", _num(mg.least_avoided_clearance)])
        rows.append(["least gap to the workspace boundary [m]", _num(mg.workspace_clearance)])
    tb = mg.tube
    if tb:
        rows.append(["largest position deviation / e_radius [m]",
                     f"{_num(tb.get('max_e_deviation'))} / {_num(tb.get('e_radius'))}"])
        rows.append(["largest velocity deviation / v_radius [m/s]",
                     f"{_num(tb.get('max_v_deviation'))} / {_num(tb.get('v_radius'))}"])
        rows.append(["largest tube measure (at most 1 inside)", _num(tb.get("max_ratio"))])
    if mg.measured:
        for key, measured in (("input", mg.input), ("velocity", mg.velocity)):
            rows.append([f"largest {key} / bound", f"{_num(100 * measured['ratio'], 3)} %"])
    for rid, c in mg.avoided_region_clearance.items():
        rows.append([f"least gap to {_e(rid)} (to avoid) [m]", _num(c)])
    parts.append(_table(["margin", "value"], rows, numeric=(1,)))

    # tube
    tube = ex.context.tube.to_dict()  # its numbers as the report gives them
    parts.append('<h2 id="tube">Tube certificate</h2>')
    parts.append(f"<p>Mode <code>{_e(tube.get('mode'))}</code>, "
                 f"{_badge(tube.get('certified'), 'certified', 'not certified')} by "
                 f"{_e(tube.get('certificate') or 'nothing')}.</p>")
    parts.append(_kv(tube, ["e_radius", "v_radius", "input_tightening", "tightening", "disturbance_bound", "c",
                            "gain_norm", "rho", "k", "L", "J_lower", "problems"]))

    # replayed transitions
    parts.append('<h2 id="transitions">Transitions replayed</h2>')
    parts.append('<p class="note">Each leg of the replay as the closed loop ran it. “Least gap to the other '
                 "regions”: the smallest distance, at every substep of the leg's real trajectory, between the "
                 "robot's ball and any region other than the leg's source and target, whatever its labels (a "
                 "region to visit that the leg passes by counts too); the leg is rejected where it is negative. "
                 "The Margins' gaps count only the regions to avoid.</p>")
    rows = [[_e(t["source"]), _e(t["target"]), _num(t["planned_duration"]), _num(t["duration"]),
             _badge(t["accepted"], "accepted", "rejected"), _e(t["reason"]) or "—", _num(t["max_e_deviation"]),
             _num(t["max_v_deviation"]), _num(t["min_obstacle_clearance"])]
            for t in (s.to_dict() for s in ex.replay.segments)]
    parts.append(_table(["from", "to", "planned [s]", "real [s]", "outcome", "reason", "max |e| [m]",
                         "max |e_v| [m/s]", "least gap to the other regions [m]"], rows, numeric=(2, 3, 6, 7, 8),
                        compact=True))

    # abstraction
    if wts is not None:
        parts.append('<h2 id="abstraction">Abstraction</h2>')
        tr = wts.get("transitions", [])
        rej = wts.get("rejected", [])
        parts.append(f"<p>{len(tr)} transitions, {len(rej)} rejected pairs.</p>")
        rows = []
        for t in tr:
            st = t.get("stats") or {}
            rows.append([_e(t["source"]), _e(t["target"]), _num(t["duration"]), _num(st.get("solves")),
                         _num(st.get("max_e_deviation")), _num(st.get("max_tube_ratio")),
                         _num(st.get("min_obstacle_clearance")), _num(st.get("median_solve_ms")),
                         _num(st.get("solver_fallbacks"))])
        parts.append("<h3>Transitions with their durations</h3>")
        parts.append('<p class="note">Measured on the closed loop of each pair as the abstraction simulated it; the '
                     "least gap is to every region other than the pair's two, as in the replayed transitions.</p>")
        parts.append(_table(["from", "to", "duration [s]", "solves", "max |e| [m]", "tube measure",
                             "least gap to the other regions [m]", "median solve [ms]", "fallbacks"], rows,
                            numeric=(2, 3, 4, 5, 6, 7, 8), compact=True))
        parts.append("<h3>Rejected pairs</h3>")
        if rej:
            parts.append(_table(["from", "to", "reason"], [
                [_e(x["source"]), _e(x["target"]), _e(x["reason"])] for x in rej], compact=True))
        else:
            parts.append('<p class="note">None.</p>')

    links = {entry.name: _href(entry.path, base) for entry, _ in images if entry.path}
    # trials
    trials = ex.trials
    if trials is not None:
        parts.append('<h2 id="trials">Monte Carlo</h2>')
        parts.append(f"<p>{trials.satisfied} of {trials.count} trials satisfied (seed {trials.seed}); "
                     f"inside the tube: {_badge(trials.inside_tube, 'yes', 'no')}; tube measure "
                     f"<code>{_e(trials.tube_measure)}</code>.</p>")
        rows = [[_num(x.index), _e(x.kind), _e(x.disturbance), _badge(x.satisfied),
                 _num(x.tube_ratio), _num(x.least_avoided_clearance), _e(x.failure or "—")]
                for x in trials.runs]
        parts.append(_table(["trial", "kind", "disturbance", "verdict", "tube measure",
                             "least gap to the regions to avoid [m]", "failure"], rows, numeric=(0, 4, 5),
                            compact=True))
        shown = [_figure(entry, uri, links.get(entry.name)) for entry, uri in images if entry.kind == "monte-carlo"]
        if shown:
            parts.append('<div class="figures">' + "\n".join(shown) + "</div>")

    # figures
    parts.append('<h2 id="figures">Figures</h2>')
    rows = [[f'<a href="#figure-{_anchor(entry.name)}">{_e(entry.name)}</a>', _e(entry.kind),
             "—" if entry.span is None else f"{_num(entry.span[0])} – {_num(entry.span[1])}",
             f'<a href="{_e(links[entry.name])}"><code>{_e(urllib.parse.unquote(links[entry.name]))}</code></a>'
             if entry.name in links else "embedded only"] for entry, _ in images]
    parts.append(_table(["figure", "kind", "time span [s]", "file"], rows, compact=True))
    if images:
        parts.append('<p class="note">Tap or click a figure to see it at full size'
                     + (" (its file)." if links else ".") + "</p>")
    shown = [_figure(entry, uri, links.get(entry.name)) for entry, uri in images if entry.kind != "monte-carlo"]
    if shown:
        parts.append('<div class="figures">' + "\n".join(shown) + "</div>")
    for w in warnings or []:
        parts.append(f'<p><span class="badge bad">warning</span> {_e(w)}</p>')
    parts.append(f'<p class="note">Written by tubeplan {_e(__version__)}.</p>')
    body = "\n".join(parts)
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{_e(name)}: tubeplan report</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n"
            f"{body}\n</main>\n</body>\n</html>\n")


def _figure(entry: ReportFigure, uri: str, href: Optional[str]) -> str:
    """One figure, full width, a link to see it at full size: its file (``href``, relative to the
    page) when it has one, else the same image enlarged over the page (no script: the link's
    target turns it into an overlay, which "close" ends)."""
    name = _anchor(entry.name)
    span = "" if entry.span is None else f", t = {_num(entry.span[0])} – {_num(entry.span[1])} s"
    img = f'<img src="{uri}" alt="{_e(entry.name)}: {_e(entry.caption)}">'
    zoom = close = ""
    if href is None:
        href = f"#zoom-{name}"
        zoom = f'<span class="zoom" id="zoom-{name}"></span>'
        close = f'<a class="close" href="#figure-{name}">close ✕</a>'
    return (f'<figure id="figure-{name}">{zoom}<a class="frame" href="{_e(href)}" title="see it at full size">'
            f'{img}</a>{close}\n<figcaption><strong>{_e(entry.name)}</strong> ({_e(entry.kind)}{span}): '
            f"{_e(entry.caption)}</figcaption></figure>")


def write_html(ex: Execution, path, *, images: Optional[dict] = None, wts: Optional[dict] = None,
               warn: Callable[[str], None] = log.warning) -> Path:
    """Write the page of ``ex`` to ``path`` (atomically); its figures embedded from ``images`` (their
    bytes by name, see :func:`figure_images`), the abstraction's tables from the WTS document ``wts``.

    The links to the figures' files are relative to the folder the page is read from: that of
    the execution's ``html`` (where the page will be) when it names one, else that of ``path``.
    """
    problems = []

    def note(message: str) -> None:
        problems.append(message)
        warn(message)

    embedded = figure_images(ex, images, warn=note)
    base = Path(ex.html or path).parent
    write_text_atomic(path, render_html(ex, embedded, wts, warnings=[*ex.plot_warnings, *problems], base=base))
    return Path(path)
