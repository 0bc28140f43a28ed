"""The WTS and run files (docs/formats.md): exact reading, validation and their JSON text.

Durations and times are read as the exact decimals they are written as (``5.2`` is 52/10) and
held as :class:`fractions.Fraction`; they are written back as the same shortest decimals.
"""
from __future__ import annotations

import hashlib
import json
import re
import secrets
import sys
from fractions import Fraction
from pathlib import Path
from typing import Any, Callable, Optional, Union

from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import FormatError
from tubeplan.core.limits import MAX_NESTING
from tubeplan.model.run import Run, RunStep
from tubeplan.model.validation import JSON, Positions, Validator, line_column
from tubeplan.model.wts import WTS, WTS_FORMAT, State, Trajectory, Transition

__all__ = [
    "WTS_FORMAT",
    "RUN_FORMAT",
    "read_json",
    "where",
    "load_wts",
    "load_run",
    "wts_from_dict",
    "run_from_dict",
    "wts_to_dict",
    "run_to_dict",
    "dumps",
    "sha256_text",
]

RUN_FORMAT = "tubeplan-run/1"


# ---------------------------------------------------------------------------------------------
# reading


_MAX_DIGITS = 1000  # of an integer part or an exponent: far beyond any duration, and cheap to read


class _RefusedNumber(ValueError):
    """A number literal that is read as an error: ``literal`` and why (``is not a JSON number``)."""

    def __init__(self, literal: str, why: str):
        super().__init__(f"{literal} {why}")
        self.literal = literal


def _refuse_constant(text: str):
    # NaN, Infinity, -Infinity: Python's reader takes them, JSON has no such number
    raise _RefusedNumber(text, "is not a JSON number")


def _exact_number(text: str) -> Fraction:
    """The exact value of a JSON number literal; one too large to hold quickly is refused."""
    mantissa, _, exponent = text.lower().partition("e")
    if len(mantissa) > _MAX_DIGITS or (exponent and abs(int(exponent)) > _MAX_DIGITS):
        raise _RefusedNumber(text[:20] + ("..." if len(text) > 20 else ""),
                             f"is out of range (more than {_MAX_DIGITS} digits or exponent beyond {_MAX_DIGITS})")
    return Fraction(text)


def _display_name(path) -> str:
    """The file name shown in messages (``<stdin>`` for ``-``)."""
    return "<stdin>" if str(path) == "-" else str(path)


# a JSON string (to its end, or to the end of the text when it is not closed) or a bracket
_NESTING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"?|[][{}]', re.DOTALL)


def _too_deep(text: str, limit: int) -> Optional[int]:
    """The offset of the first bracket nested more than ``limit`` deep, or None (a linear scan)."""
    depth = 0
    for m in _NESTING.finditer(text):
        c = text[m.start()]
        if c in "[{":
            depth += 1
            if depth > limit:
                return m.start()
        elif c in "]}":
            depth -= 1
    return None


def _read_text(path, name: str, what: str) -> str:
    """The UTF-8 text of ``path`` (``-``: stdin); a byte that is not UTF-8 is located."""
    try:
        if str(path) != "-":
            data = Path(path).read_bytes()
        elif hasattr(sys.stdin, "buffer"):
            data = sys.stdin.buffer.read()
        else:
            return sys.stdin.read()
    except OSError as exc:
        raise FormatError(f"{name}: cannot read {what}: {exc.strerror or exc}") from None
    return JSON.decode(data, name)


class _DuplicateKey(ValueError):
    def __init__(self, key: str):
        super().__init__(key)
        self.key = key


def _unique_keys(pairs: list) -> dict:
    """An object of the JSON reader, refusing a key that appears twice (the last one would win)."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def read_json(path, what: str) -> tuple:
    """Read JSON from ``path`` (``-`` is stdin) with exact numbers; return ``(data, text)``.

    A document nested more than :data:`~tubeplan.core.limits.MAX_NESTING` levels deep is refused
    before it is parsed (Python's JSON reader recurses once per level).
    """
    name = _display_name(path)
    text = _read_text(path, name, what)
    if not text.strip():
        if str(path) == "-":
            raise FormatError(f"{name}:1:1: standard input is empty, where a {what} file was expected: the command "
                              f"before this one in the pipe probably failed (its message is above)")
        raise FormatError(f"{name}:1:1: the file is empty, where a {what} file was expected")
    deep = _too_deep(text, MAX_NESTING)
    if deep is not None:
        line, column = line_column(text, deep)
        raise FormatError(f"{name}:{line}:{column}: nested more than {MAX_NESTING} levels deep")
    try:
        data = json.loads(text, parse_float=_exact_number, parse_int=_exact_number, parse_constant=_refuse_constant,
                          object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        try:
            _offsets(text, duplicates=True)
        except _Stop as found:
            line, column = line_column(text, found.offset)
            raise FormatError(f"{name}:{line}:{column}: {found.path}: the key {exc.key!r} appears twice in one "
                              "object (JSON readers disagree on which one counts)") from None
        raise FormatError(f"{name}: the key {exc.key!r} appears twice in one object") from None
    except json.JSONDecodeError as exc:
        hint = ""
        if re.search(r"^(tubeplan|workspace|robot|dynamics|regions|specification)\s*:", text, re.M):
            made = {"WTS": "made by `tubeplan abstract MISSION -o wts.json`",
                    "run": "made by `tubeplan synth WTS -o run.json`"}.get(what, "")
            hint = f"; this looks like a mission file (YAML), but a {what} file (JSON{', ' + made if made else ''}) " \
                   "is read here"
        raise FormatError(f"{name}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}{hint}") from None
    except _RefusedNumber as exc:
        try:
            _offsets(text, stop=_refused)
        except _Stop as found:  # the first refused number in reading order, the one the reader met
            line, column = line_column(text, found.offset)
            raise FormatError(f"{name}:{line}:{column}: {found.path or 'the document'}: {exc}") from None
        raise FormatError(f"{name}: {exc}") from None
    return data, text


_WS = re.compile(r"[ \t\n\r]*")
_SCALAR = re.compile(r"-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?|true|false|null|NaN|-?Infinity")


#: ``scanstring(text, i)``: the JSON string whose opening quote is at ``i - 1``, and the offset past its
#: closing quote (the reader's own; typeshed's stub of ``json.decoder`` leaves it out)
_scanstring: Callable[[str, int], tuple[str, int]] = getattr(json.decoder, "scanstring")  # noqa: B009


def _match_end(pattern: re.Pattern[str], text: str, i: int) -> int:
    """Where the match of ``pattern`` at ``i`` ends (the document is valid JSON there: it matches)."""
    match = pattern.match(text, i)
    assert match is not None, f"not valid JSON at offset {i}"
    return match.end()


def _refused(literal: str) -> bool:
    """Whether the reader refuses the scalar ``literal`` (see :func:`_exact_number`)."""
    if literal in ("NaN", "Infinity", "-Infinity"):
        return True
    if literal in ("true", "false", "null"):
        return False
    try:
        _exact_number(literal)
    except _RefusedNumber:
        return True
    return False


class _Stop(Exception):
    def __init__(self, path: str, offset: int):
        super().__init__(path)
        self.path, self.offset = path, offset


def _offsets(text: str, stop=None, duplicates: bool = False) -> tuple[dict[str, int], dict[str, int]]:
    """The offset of every value of the valid JSON document ``text``, and of every key, by key path.

    With ``stop`` (a test of a scalar's text), raises :class:`_Stop` at the first scalar it accepts,
    in reading order: the document need only be valid up to there. With ``duplicates``, raises
    :class:`_Stop` at the first key that its object has already (its path and the key's offset).
    """
    out: dict[str, int] = {}
    names: dict[str, int] = {}

    def skip(i: int) -> int:
        return _match_end(_WS, text, i)

    def value(i: int, path: str) -> int:
        i = out[path] = skip(i)
        if text[i] == '"':
            return _scanstring(text, i + 1)[1]
        if text[i] not in "[{":
            end = _match_end(_SCALAR, text, i)
            if stop is not None and stop(text[i:end]):
                raise _Stop(path, i)
            return end
        close, i, k = "]" if text[i] == "[" else "}", skip(i + 1), 0
        keys: set[str] = set()
        while text[i] != close:
            if close == "}":
                start = i
                key, i = _scanstring(text, i + 1)
                child = f"{path}.{key}" if path else key
                if duplicates and key in keys:
                    raise _Stop(child, start)
                keys.add(key)
                names[child] = start
                i = value(skip(i) + 1, child)  # past the colon
            else:
                i = value(i, f"{path}[{k}]")
                k += 1
            i = skip(i)
            if text[i] == ",":
                i = skip(i + 1)
        return i + 1

    value(0, "")
    return out, names


class _Offsets(Positions):
    """The positions in a JSON text (None: none) of its values and keys, found by :func:`_offsets` when first asked."""

    def __init__(self, file: str, text: Optional[str]):
        super().__init__(file)
        self.text = text

    def position(self, path: str, *, key: bool = False):
        if self.text is not None and not self.values:
            self.values, self.keys = _offsets(self.text)
        return super().position(path, key=key)

    def line_column(self, mark):
        assert self.text is not None, "the tables are filled from the text"
        return line_column(self.text, mark)


def where(doc, path: str) -> str:
    """``FILE:LINE:COL: path`` of the value at key ``path`` of the file a WTS or run was read from.

    ``FILE:LINE:COL`` of the nearest enclosing value when ``path`` is missing from the file, and
    ``path`` alone when ``doc`` was not read from a file.
    """
    if getattr(doc, "source", None) is None:
        return path
    at = _Offsets(doc.source, doc.text).where(path)
    return f"{at}: {path}" if path else at


def _validator(name: str, text: Optional[str]) -> Validator[Fraction]:
    """The checks of a JSON document read from ``text`` (None: not read from a text), in messages called ``name``."""
    return Validator(JSON, _Offsets(name, text))


def _plain(value):
    """Exact numbers back to ints/floats (for optional, informational parts of a file)."""
    if isinstance(value, Fraction):
        # beyond 2^53 every float is a whole number; and an int holds what no float can (1e400)
        return int(value) if value.denominator == 1 or abs(value) >= 2**53 else float(value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def wts_from_dict(data: Any, name: str = "<wts>", sha256: Optional[str] = None,
                  text: Optional[str] = None) -> WTS:
    """Validate a parsed WTS document (numbers as Fractions) and build a :class:`WTS`.

    ``text``, the JSON text ``data`` was read from, lets errors give a line and column.
    """
    c = _validator(name, text)
    c.mapping(data, "", closed=False)
    fmt = c.require(data, "format", "")
    if fmt != WTS_FORMAT:
        c.fail("format", f"expected {WTS_FORMAT!r}, got {_plain(fmt)!r}")
    states, seen = [], set()
    for i, s in enumerate(c.sequence(c.require(data, "states", ""), "states")):
        p = f"states[{i}]"
        c.mapping(s, p, closed=False)
        sid = c.identifier(c.require(s, "id", p), f"{p}.id")
        if sid in seen:
            c.fail(f"{p}.id", f"duplicate state id {sid!r}")
        seen.add(sid)
        labels = c.labels(c.require(s, "labels", p), f"{p}.labels")
        center = s.get("center")
        if center is not None:
            center = c.vector(center, f"{p}.center")
        radius = s.get("radius")
        if radius is not None:
            radius = c.real(radius, f"{p}.radius")
        states.append(State(sid, labels, center, radius))
    if not states:
        c.fail("states", "must list at least one state")
    initial = []
    for i, sid in enumerate(c.sequence(c.require(data, "initial", ""), "initial")):
        c.string(sid, f"initial[{i}]")
        if sid not in seen:
            c.fail(f"initial[{i}]", f"unknown state {sid!r}")
        initial.append(sid)
    if not initial:
        c.fail("initial", "must list at least one initial state")
    transitions, pairs = [], set()
    for i, t in enumerate(c.sequence(c.require(data, "transitions", ""), "transitions")):
        p = f"transitions[{i}]"
        c.mapping(t, p, closed=False)
        src = c.string(c.require(t, "source", p), f"{p}.source")
        dst = c.string(c.require(t, "target", p), f"{p}.target")
        for key, sid in (("source", src), ("target", dst)):
            if sid not in seen:
                c.fail(f"{p}.{key}", f"unknown state {sid!r}")
        if (src, dst) in pairs:
            c.fail(p, f"a second transition {src} -> {dst} (at most one per ordered pair)")
        pairs.add((src, dst))
        dur = c.number(c.require(t, "duration", p), f"{p}.duration", positive=True)
        stats = t.get("stats") or {}
        trajectory = None
        if t.get("trajectory") is not None:
            dimension = next((len(s.center) for s in states if s.center), None)
            trajectory = _trajectory(c, t["trajectory"], f"{p}.trajectory", dur, dimension)
        transitions.append(Transition(src, dst, dur, _plain(stats) if isinstance(stats, dict) else {}, trajectory))
    rejected = tuple(_plain(r) for r in c.sequence(data.get("rejected", []), "rejected") if isinstance(r, dict))
    return WTS(
        states=tuple(states),
        initial=tuple(initial),
        transitions=tuple(transitions),
        rejected=rejected,
        mission=_plain(data.get("mission")) if isinstance(data.get("mission"), dict) else None,
        tube=_plain(data.get("tube")) if isinstance(data.get("tube"), dict) else None,
        generator=_plain(data.get("generator")) if isinstance(data.get("generator"), dict) else None,
        nmpc=_plain(data.get("nmpc")) if isinstance(data.get("nmpc"), dict) else None,
        abstraction=_plain(data.get("abstraction")) if isinstance(data.get("abstraction"), dict) else None,
        stats=_plain(data.get("stats")) if isinstance(data.get("stats"), dict) else None,
        sha256=sha256,
        source=name if text is not None else None,
        text=text,
    )


def _trajectory(c: Validator[Fraction], data: Any, p: str, duration: Fraction, n: Optional[int]) -> Trajectory:
    """A transition's ``trajectory`` (docs/formats.md): times from 0 to ``duration``, one state per time.

    ``n`` is the states' dimension (None: that of the first position).
    """
    c.mapping(data, p, required=("times", "position", "velocity", "tube_radius"), optional=("path_deviation",))
    times = tuple(c.number(x, f"{p}.times[{i}]") for i, x in
                  enumerate(c.sequence(data["times"], f"{p}.times", "a list of times", nonempty=True)))
    if times[0] != 0:
        c.fail(f"{p}.times[0]", f"must be 0 (the transition's start), got {decimal_number(times[0])}")
    for i in range(1, len(times)):
        if times[i] <= times[i - 1]:
            c.fail(f"{p}.times[{i}]", f"times must increase strictly, got {decimal_number(times[i])} after "
                   f"{decimal_number(times[i - 1])}")
    if times[-1] != duration:
        c.fail(f"{p}.times[{len(times) - 1}]", f"the last time must be the transition's duration "
               f"{decimal_number(duration)}, got {decimal_number(times[-1])}")
    samples = []
    for key in ("position", "velocity"):
        rows = c.sequence(data[key], f"{p}.{key}", f"a list of {len(times)} vectors, one per time")
        if len(rows) != len(times):
            c.fail(f"{p}.{key}", f"must have {len(times)} entries, one per time, got {len(rows)}")
        if n is None and rows:
            n = len(c.sequence(rows[0], f"{p}.{key}[0]", "a list of numbers", nonempty=True))
        samples.append(tuple(c.vector(row, f"{p}.{key}[{i}]", n) for i, row in enumerate(rows)))
    radius: Union[float, tuple]
    if isinstance(data["tube_radius"], list):
        rows = data["tube_radius"]
        if len(rows) != len(times):
            c.fail(f"{p}.tube_radius", f"must be one number, or {len(times)}, one per time; got {len(rows)}")
        radius = tuple(c.real(x, f"{p}.tube_radius[{i}]", nonnegative=True) for i, x in enumerate(rows))
    else:
        radius = c.real(data["tube_radius"], f"{p}.tube_radius", nonnegative=True)
    deviation = data.get("path_deviation")
    if deviation is not None:
        deviation = c.real(deviation, f"{p}.path_deviation", nonnegative=True)
    return Trajectory(times, samples[0], samples[1], radius, deviation)


def load_wts(path) -> WTS:
    """Read and validate a WTS file (``-`` is stdin)."""
    data, text = read_json(path, "WTS")
    return wts_from_dict(data, _display_name(path), sha256_text(text), text)


def run_from_dict(data: Any, name: str = "<run>", text: Optional[str] = None) -> Run:
    """Validate a parsed run document (numbers as Fractions) and build a :class:`Run`.

    ``text``, the JSON text ``data`` was read from, lets errors give a line and column.
    """
    c = _validator(name, text)
    c.mapping(data, "", closed=False)
    fmt = c.require(data, "format", "")
    if fmt != RUN_FORMAT:
        c.fail("format", f"expected {RUN_FORMAT!r}, got {_plain(fmt)!r}")
    sat = c.boolean(c.require(data, "satisfiable", ""), "satisfiable")
    formula = data.get("formula")
    if formula is not None:
        c.string(formula, "formula")
    source = name if text is not None else None
    known = {"format", "formula", "satisfiable", "prefix", "cycle", "period", "reason"}
    extra = {k: _plain(v) for k, v in data.items() if k not in known}
    if not sat:
        reason = data.get("reason")
        return Run(False, formula=formula, reason=str(reason) if reason is not None else None, extra=extra,
                   source=source, text=text)

    def steps(key):
        out = []
        for i, s in enumerate(c.sequence(c.require(data, key, ""), key)):
            p = f"{key}[{i}]"
            c.mapping(s, p, closed=False)
            sid = c.identifier(c.require(s, "state", p), f"{p}.state")
            time = c.number(c.require(s, "time", p), f"{p}.time")
            labels = c.labels(s.get("labels", []), f"{p}.labels")
            out.append(RunStep(sid, time, labels))
        return tuple(out)

    prefix, cycle = steps("prefix"), steps("cycle")
    if not cycle:
        c.fail("cycle", "must hold at least one step")
    period = c.number(c.require(data, "period", ""), "period")
    every = list(prefix) + list(cycle)
    if every[0].time != 0:
        c.fail("prefix[0].time" if prefix else "cycle[0].time", "the run must start at time 0")
    for i in range(1, len(every)):
        if every[i].time <= every[i - 1].time:
            where = f"prefix[{i}]" if i < len(prefix) else f"cycle[{i - len(prefix)}]"
            c.fail(f"{where}.time", "times must increase strictly")
    closing = period - (cycle[-1].time - cycle[0].time)
    if closing <= 0:
        c.fail("period", f"must exceed the cycle's span {decimal_number(cycle[-1].time - cycle[0].time)}")
    return Run(True, prefix, cycle, period, formula, None, extra, source, text)


def load_run(path) -> Run:
    """Read and validate a run file (``-`` is stdin)."""
    data, text = read_json(path, "run")
    return run_from_dict(data, _display_name(path), text)


# ---------------------------------------------------------------------------------------------
# writing


def _encode(value):
    if isinstance(value, Fraction):
        return decimal_number(value)
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    if isinstance(value, tuple):
        return list(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def dumps(data, *, inline: tuple = ()) -> str:
    """Deterministic JSON text: sorted keys, two-space indent, trailing newline.

    Under a key named in ``inline`` (at any depth), a mapping's list values are each written on one
    line (a trajectory's hundreds of samples stay a few lines).
    """
    if not inline:
        return json.dumps(data, indent=2, sort_keys=True, default=_encode, allow_nan=False) + "\n"
    token = secrets.token_hex(8)
    lines: list = []

    def one_line(value):
        lines.append(json.dumps(value, separators=(",", ":"), default=_encode, allow_nan=False))
        return f"\0{token}:{len(lines) - 1}"

    def mark(value, under: bool = False):
        if isinstance(value, dict):
            return {k: one_line(v) if under and isinstance(v, (list, tuple)) else mark(v, k in inline)
                    for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [mark(v) for v in value]
        return value

    text = json.dumps(mark(data), indent=2, sort_keys=True, default=_encode, allow_nan=False) + "\n"
    return re.sub(rf'"\\u0000{token}:(\d+)"', lambda m: lines[int(m.group(1))], text)


def wts_to_dict(w: WTS) -> dict:
    """The content of the WTS file of ``w`` (:meth:`tubeplan.model.wts.WTS.to_dict`)."""
    return w.to_dict()


def run_to_dict(r: Run) -> dict:
    out = {"format": RUN_FORMAT, "satisfiable": r.satisfiable}
    if r.formula is not None:
        out["formula"] = r.formula
    if r.satisfiable:
        step = lambda s: {"state": s.state, "time": decimal_number(s.time), "labels": sorted(s.labels)}
        out["prefix"] = [step(s) for s in r.prefix]
        out["cycle"] = [step(s) for s in r.cycle]
        out["period"] = decimal_number(r.period)
    else:
        out["reason"] = r.reason or "no accepting run"
    out.update(r.extra)
    return out


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
