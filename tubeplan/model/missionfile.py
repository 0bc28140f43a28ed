"""Reading the mission file (docs/mission.md): YAML read once into a Mission, every error located.

:func:`load_mission` reads the YAML text once (``yaml.compose``), keeps the line and column of every
node under its key path (``regions[3].radius``; list indices start at 0) and validates everything
the file alone can decide (:mod:`tubeplan.model.validation`) into the dataclasses of
:mod:`tubeplan.model.mission`. A malformed file raises :class:`~tubeplan.core.errors.MissionError`
(exit status 2) naming the file, key path, line and column (1-based), e.g.
``missions/x.yaml:12:7: regions[3].radius: must be positive, got -0.7``. Whether a well-formed
mission is *feasible* (tube, tightened sets, Assumptions 3 and 4, holdability) is decided by
:mod:`tubeplan.stages.check`. A team mission (``robots:``) is :mod:`tubeplan.model.teamfile`'s.

Defaults of the optional keys
-----------------------------
- ``name``: the file name without its extension; ``description``: empty.
- ``robot.initial.velocity``: zero.
- ``dynamics.disturbance``: zero (``"0"`` for every coordinate).
- ``bounds``: both ``lipschitz`` and ``J_lower`` null, i.e. estimated from the Jacobians of ``f`` by
  :mod:`tubeplan.control.lemma1` (which says so).
- ``tube``: ``{mode: auto}``: the LMI tube when it is certified, else Lemma 1's, else the less
  conservative of the two with the reasons neither is certified (:mod:`tubeplan.control.tube`). ``mode: lmi``
  and ``mode: auto`` take an optional ``max_gain`` (a bound on ``|K|_2``); ``mode: lemma`` takes ``k``
  and ``rho`` (numbers or ``auto``); ``mode: given`` states ``k``, ``e_radius`` and ``v_radius``.
- ``nmpc.Q`` and ``nmpc.P``: the 2n x 2n identity; ``nmpc.R``: the n x n identity.
- ``nmpc.terminal_epsilon``: ``sqrt(lambda_min(P)) * (p_min - r) / 2`` where ``p_min`` is the
  smallest region radius and ``r`` the robot radius, so that the terminal ball
  ``eps / sqrt(lambda_min(P))`` of Theorem 1 takes at most half of the room the robot has inside
  the smallest region, leaving the other half to the tube. With ``P: auto`` it is computed as if
  ``lambda_min(P) = 1``.
- ``nmpc.nominal_reset``: false, so that the nominal trajectory, and with it the transition
  times, does not depend on the disturbance (``true`` is the paper's (18b), the nominal
  state reset to the measured one at every sampling time); ``nmpc.max_transition_time``: 30 (seconds);
  ``nmpc.terminal``: ``soft``; ``nmpc.solver``: ``auto``.
- ``abstraction``: ``{dwell: null, skip_labels: []}``.
- ``initial_region``: the region whose ball contains the robot's initial ball.

Propositions of the specification that no region carries are legal; they are collected as
:class:`~tubeplan.model.mission.MissionWarning` in ``Mission.warnings``.

Limits (:mod:`tubeplan.core.limits`): the document is nested at most ``MAX_NESTING`` levels deep (also
once its aliases are expanded), its aliases reach at most ``MAX_YAML_ALIAS_NODES`` nodes in all
(a "billion laughs" file is refused before it is expanded), an alias may not refer to a node that
contains it, and the FHOCP horizon is at most ``MAX_HORIZON_STEPS`` sampling times.
"""
from __future__ import annotations

import difflib
import hashlib
import math
import re
import sys
from fractions import Fraction
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np
import yaml

from tubeplan.core.decimals import format_vector
from tubeplan.core.errors import InputError, MissionError, SpecSyntaxError
from tubeplan.core.limits import MAX_HORIZON_STEPS, MAX_NESTING, MAX_YAML_ALIAS_NODES
from tubeplan.model import mitl
from tubeplan.model.expr import RESERVED, parse_expr, undeclared
from tubeplan.model.mission import (
    AUTO,
    DEFAULT_MAX_TRANSITION_TIME,
    SOLVERS,
    Abstraction,
    Auto,
    Bounds,
    Box,
    Dynamics,
    Matrix,
    Mission,
    MissionWarning,
    NmpcSettings,
    Region,
    Robot,
    TubeSettings,
    lambda_min,
)
from tubeplan.model.validation import YAML, Position, Positions, Validator, join, line_column

__all__ = ["load_mission", "load_mission_text", "read_source", "Reader", "Shapes", "is_team", "check_version",
           "single_mission", "build_mission"]


# ------------------------------------------------------------------------------------------------
# Reading the YAML document with positions


_MAX_INT_DIGITS = 1000


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing documents too deep or too large through aliases as it composes them.

    PyYAML composes recursively (one Python frame per level) and leaves aliases for its users to
    expand; both limits are checked before the composer descends or an alias is taken.
    """

    def __init__(self, text: str, file: Optional[str]):
        self._file, self._text = file, text
        self._depth = 0
        self._expanded = 0  # nodes reached through aliases so far
        self._sizes: dict = {}  # id(node) -> its number of nodes, aliases expanded
        self._done: set = set()  # ids of collection nodes composed to their end
        super().__init__(text)

    def _refuse(self, message: str, mark) -> None:
        line, column = mark.line + 1, mark.column + 1
        raise MissionError(message, file=self._file, line=line, column=column,
                           context=_caret_line(self._text, line, column))

    def _size(self, node) -> int:
        size = self._sizes.get(id(node))
        if size is None:
            if isinstance(node, yaml.MappingNode):
                children = [n for pair in node.value for n in pair]
            elif isinstance(node, yaml.SequenceNode):
                children = node.value
            else:
                children = []
            size = self._sizes[id(node)] = 1 + sum(self._size(child) for child in children)
        return size

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) and event.anchor in self.anchors:
            node = self.anchors[event.anchor]
            if isinstance(node, yaml.CollectionNode) and id(node) not in self._done:
                self._refuse(f"recursive alias *{event.anchor}: the node anchored &{event.anchor} contains itself",
                             event.start_mark)
            self._expanded += self._size(node)
            if self._expanded > MAX_YAML_ALIAS_NODES:
                self._refuse(f"aliases expand the document beyond {MAX_YAML_ALIAS_NODES} nodes (an alias of an "
                             "alias of ... grows exponentially); write the values out", event.start_mark)
            return super().compose_node(parent, index)
        if not isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            return super().compose_node(parent, index)
        if self._depth >= MAX_NESTING:
            self._refuse(f"nested more than {MAX_NESTING} levels deep", event.start_mark)
        self._depth += 1
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        self._done.add(id(node))
        return node


def _indent_of_line(text: str, line: int) -> int:
    """How many spaces line ``line`` (0-based) of ``text`` starts with."""
    lines = text.split("\n")
    return len(lines[line]) - len(lines[line].lstrip(" ")) if 0 <= line < len(lines) else 0


def _yaml_problem(exc: yaml.MarkedYAMLError, text: str) -> tuple:
    """PyYAML's complaint in plain words with the likely fix, and the mark to point at."""
    problem = exc.problem or exc.context or "malformed YAML"
    mark, context = exc.problem_mark or exc.context_mark, exc.context_mark
    opened = f" (opened at line {context.line + 1}, column {context.column + 1})" if context else ""
    if "expected <block end>" in problem or "expected <block mapping start>" in problem:
        above = [k for k in range(mark.line - 1, -1, -1) if text.split("\n")[k].strip()
                 and not text.split("\n")[k].lstrip().startswith("#")] if mark else []
        here = _indent_of_line(text, mark.line) if mark else 0
        near = f" (the line above starts at column {_indent_of_line(text, above[0]) + 1})" if above else ""
        return (f"this line is indented to column {here + 1}, which matches no key above it{near}: keys of one "
                "mapping start in the same column, and a nested mapping is indented further than its key"), mark
    if "cannot start any token" in problem and "\\t" in problem:
        return "a tab: YAML indents with spaces only; replace the tab by spaces", mark
    if "could not find expected ':'" in problem:
        where = context or mark
        return ("a line without ':' where a key was expected: write `key: value` (a plain value on its own line "
                "is not allowed in a mapping)"), where
    if "expected ',' or ']'" in problem:
        return f"a list in brackets is not closed here{opened}: add the missing ']' (or the ',' between items)", mark
    if "expected ',' or '}'" in problem:
        return f"a mapping in braces is not closed here{opened}: add the missing '}}' (or the ',' between items)", mark
    if "while scanning a quoted scalar" in (exc.context or ""):
        return f"a quoted string is not closed{opened}: add the closing quote", context or mark
    if "mapping values are not allowed here" in problem:
        return ("a ':' followed by a space inside a value: put the value in quotes, or start a nested mapping on "
                "the next line, indented"), mark
    if "found duplicate" in problem or "found undefined" in problem:
        return problem, mark
    return problem, mark


class Reader(Positions):
    """The document's values, located by the YAML marks of every node and of every key (see :class:`Positions`)."""

    def __init__(self, text: str, file: Optional[str]):
        super().__init__(file)
        self.scalars: dict[str, yaml.ScalarNode] = {}
        loader = None
        try:
            loader = _Loader(text, file)  # reading the text already refuses control characters
            node = loader.get_single_node()
            if node is None:
                raise MissionError("the file is empty; a mission is a YAML mapping starting with 'tubeplan: 1'",
                                   file=file, line=1, column=1)
            self._walk(node, "", 1)
            self.data = loader.construct_document(node)
        except yaml.reader.ReaderError as exc:
            line, column = line_column(text, exc.position)
            char = chr(exc.character) if isinstance(exc.character, int) else exc.character
            raise MissionError(f"invalid YAML: the character {char!r} is not allowed (YAML text holds no "
                               "control characters other than tab and line breaks)", file=file, line=line,
                               column=column, context=_caret_line(text, line, column)) from None
        except yaml.MarkedYAMLError as exc:
            problem, mark = _yaml_problem(exc, text)
            at: Position = (mark.line + 1, mark.column + 1) if mark else (None, None)
            raise MissionError(f"invalid YAML: {problem}", file=file, line=at[0], column=at[1],
                               context=_caret_line(text, *at)) from None
        except yaml.YAMLError as exc:
            raise MissionError(f"invalid YAML: {exc}", file=file, line=1, column=1) from None
        finally:
            if loader is not None:
                loader.dispose()

    def _walk(self, node, path: str, depth: int) -> None:
        if depth > MAX_NESTING:  # deeper through aliases than the text itself
            raise MissionError(f"nested more than {MAX_NESTING} levels deep once its aliases are expanded",
                               file=self.file, path=path, line=node.start_mark.line + 1,
                               column=node.start_mark.column + 1)
        self.values[path] = (node.start_mark.line + 1, node.start_mark.column + 1)
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, value_node in node.value:
                key = key_node.value if isinstance(key_node, yaml.ScalarNode) else "?"
                child = join(path, key)
                if key in seen:
                    raise MissionError(f"duplicate key {key!r}", file=self.file, path=child,
                                       line=key_node.start_mark.line + 1, column=key_node.start_mark.column + 1)
                seen.add(key)
                self.keys[child] = (key_node.start_mark.line + 1, key_node.start_mark.column + 1)
                self._walk(value_node, child, depth + 1)
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                self._walk(item, join(path, i), depth + 1)
        else:
            if node.tag == "tag:yaml.org,2002:int" and len(node.value) > _MAX_INT_DIGITS:
                # YAML would build the integer, and Python refuses more than 4300 digits
                raise MissionError(f"an integer of {len(node.value)} digits is out of range", file=self.file,
                                   path=path, line=node.start_mark.line + 1, column=node.start_mark.column + 1)
            self.scalars[path] = node

    def text_error(self, path: str, column: int, message: str, context=None) -> MissionError:
        """A MissionError at ``column`` (1-based) of the text of the scalar at ``path``."""
        line, start = self.text_start(path)
        return MissionError(message, file=self.file, path=path, line=line,
                            column=None if start is None else start + column - 1, context=context)

    def text_start(self, path: str) -> tuple:
        """Line and column of the first character of the scalar's text (inside the quotes)."""
        node = self.scalars.get(path)
        if node is None:
            return self.position(path)
        line, column = node.start_mark.line + 1, node.start_mark.column + 1
        if node.style in ("'", '"'):
            column += 1
        elif node.style in ("|", ">"):
            line, column = line + 1, None  # the text starts on the next line, indented
        return line, column


def _caret_line(text: str, line, column) -> Optional[str]:
    if line is None or column is None:
        return None
    lines = text.splitlines()
    if not 1 <= line <= len(lines):
        return None
    return f"  {lines[line - 1]}\n  {' ' * (column - 1)}^"


# ------------------------------------------------------------------------------------------------
# The mission's own shapes


_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class Shapes(Validator[float]):
    """The shapes only a mission has (boxes, weight matrices, names, expressions), on the shared ones."""

    def __init__(self, reader: Reader, rename: Callable[[str], str] = str):
        super().__init__(YAML, reader)
        self.reader = reader
        #: the key path of the file a path of a one-robot mission stands for (a team robot's own keys)
        self.rename = rename

    def error(self, path: str, message: str, *, key: bool = False) -> InputError:
        return super().error(self.rename(path), message, key=key)

    def text_error(self, path: str, column: int, message: str, context=None) -> MissionError:
        """A MissionError at ``column`` (1-based) of the text of the scalar at ``path``."""
        return self.reader.text_error(self.rename(path), column, message, context)

    def box(self, value, path: str, n: int) -> Box:
        self.mapping(value, path, required=("lower", "upper"))
        lower = self.vector(value["lower"], join(path, "lower"), n)
        upper = self.vector(value["upper"], join(path, "upper"), n)
        for i, (lo, hi) in enumerate(zip(lower, upper)):
            if not lo < hi:
                self.fail(join(join(path, "upper"), i),
                          f"must exceed lower[{i}] = {self.show(lo)}, got {self.show(hi)}")
        return Box(lower, upper)

    def matrix_or_auto(self, value, path: str, size: int) -> Union[Matrix, Auto]:
        """``auto`` (:data:`AUTO`) or a :meth:`matrix`."""
        if value == "auto":
            return AUTO
        return self.matrix(value, path, size, allow_auto=True)

    def matrix(self, value, path: str, size: int, *, allow_auto: bool = False) -> Matrix:
        """A diagonal (list of ``size`` numbers) or a full matrix (``size`` rows), symmetric positive definite.

        ``allow_auto``: the value may also be ``auto`` (see :meth:`matrix_or_auto`), as its error says.
        """
        self.sequence(value, path, f"a list of {size} diagonal entries or {size} rows of {size}"
                      f"{' or auto' if allow_auto else ''}", nonempty=True)
        if all(isinstance(row, list) for row in value):
            if len(value) != size:
                self.fail(path, f"must have {size} rows, got {len(value)}")
            rows = tuple(self.vector(row, join(path, i), size) for i, row in enumerate(value))
        else:
            diag = self.vector(value, path, size)
            rows = tuple(tuple(diag[i] if i == j else 0.0 for j in range(size)) for i in range(size))
        m = np.array(rows)
        if not np.allclose(m, m.T, rtol=0, atol=1e-12):
            self.fail(path, "must be symmetric")
        lam = float(np.linalg.eigvalsh(m).min())
        if lam <= 0:
            self.fail(path, f"must be positive definite, smallest eigenvalue {lam:.6g}")
        return rows

    def names(self, value, path: str, n: Optional[int], taken: dict) -> tuple:
        self.sequence(value, path, "a non-empty list of names", nonempty=True)
        if n is not None and len(value) != n:
            self.fail(path, f"must have {n} names (as many as dynamics.position), got {len(value)}")
        out = []
        for i, name in enumerate(value):
            p = join(path, i)
            if not isinstance(name, str) or not _NAME.match(name):
                self.fail(p, "must be a name (letters, digits, _; not starting with a digit), "
                             f"got {self.show(name)}")
            if name in RESERVED:
                self.fail(p, f"{name!r} is reserved (a function, a constant or the time t)")
            if name in taken:
                self.fail(p, f"name {name!r} is already used at {taken[name]}")
            taken[name] = p
            out.append(name)
        return tuple(out)

    def expressions(self, value, path: str, n: int, declared, what: str = "") -> tuple:
        """A list of ``n`` expressions over ``declared``; ``what`` says what each one is for."""
        if not isinstance(value, list) or len(value) != n:
            got = f"{len(value)} entries" if isinstance(value, list) else self.got(value)
            self.fail(path, f"must be a list of {n} expressions{what}, got {got}")
        return tuple(self.expression(e, join(path, i), declared) for i, e in enumerate(value))

    def expression(self, value, path: str, declared) -> str:
        if self.is_number(value):
            return repr(value)
        text = self.string(value, path)
        try:
            tree = parse_expr(text)
        except SpecSyntaxError as exc:
            raise self.text_error(path, exc.column, f"expression syntax error: {exc.message}",
                                    exc.caret) from None
        missing = undeclared(tree, declared)
        if missing:
            bad = missing[0]
            shown = ", ".join(sorted(declared)) or "none"
            close = difflib.get_close_matches(bad.name, sorted(declared), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            caret = SpecSyntaxError("", text=text, column=bad.column).caret
            raise self.text_error(path, bad.column, f"undeclared name {bad.name!r} (declared: {shown}){hint}",
                                    caret)
        return text


# ------------------------------------------------------------------------------------------------
# The loader


_TOP_REQUIRED = ("tubeplan", "workspace", "robot", "dynamics", "constraints", "nmpc", "regions", "specification")
_TOP_OPTIONAL = ("name", "description", "bounds", "tube", "abstraction", "initial_region", "planning")


def read_source(path: Union[str, Path]) -> tuple[str, str, str]:
    """``(text, default name, file name)`` of the mission file at ``path`` (``-`` reads stdin)."""
    if str(path) == "-":
        file, stem = "<stdin>", "stdin"
        data = sys.stdin.buffer.read() if hasattr(sys.stdin, "buffer") else sys.stdin.read()
    else:
        file, stem = str(path), Path(path).stem
        try:
            data = Path(path).read_bytes()
        except FileNotFoundError:
            raise MissionError("no such file", file=file) from None
        except OSError as exc:
            raise MissionError(f"cannot read: {exc.strerror}", file=file) from None
    return (data if isinstance(data, str) else YAML.decode(data, file)), stem, file


def load_mission(path: Union[str, Path]) -> Mission:
    """Read and validate the mission file at ``path`` (``-`` reads stdin).

    Parameters
    ----------
    path : str or pathlib.Path
        The mission file (docs/mission.md); ``-`` reads standard input.

    Returns
    -------
    Mission
        The validated mission, with its formula parsed and its warnings.

    Raises
    ------
    MissionError
        A file that cannot be read or does not follow the format, located by file, key path,
        line and column; a team mission (``robots:``), which
        :func:`tubeplan.model.teamfile.load_team_mission` reads.
    """
    text, stem, file = read_source(path)
    return load_mission_text(text, stem, file=file)


def load_mission_text(text: str, name: str = "mission", file: Optional[str] = None) -> Mission:
    """Validate the mission ``text``; ``name`` is the default mission name, ``file`` the path shown in errors."""
    return single_mission(Reader(text, file), text, name)


def is_team(data) -> bool:
    """Whether the document ``data`` is a team mission: a mapping with the key ``robots``."""
    return isinstance(data, dict) and "robots" in data


def check_version(v: Shapes, data) -> None:
    """The format version ``tubeplan: 1``."""
    version = data["tubeplan"]
    if isinstance(version, bool) or version != 1:
        v.fail("tubeplan", f"unsupported mission format version {v.show(version)}; this tubeplan reads 1")


def single_mission(reader: Reader, text: str, name: str) -> Mission:
    """The one-robot mission the document of ``reader`` holds (a team mission is refused, saying what reads it)."""
    v = Shapes(reader)
    data = reader.data
    if is_team(data):
        if "robot" in data:
            v.fail_key("robot", "a mission has either robot: (one robot) or robots: (a team), not both")
        count = f" of {len(data['robots'])} robots" if isinstance(data["robots"], list) else ""
        v.fail_key("robots", f"this is a team mission{count}: tubeplan.load_team_mission reads it and "
                   "`tubeplan check` checks it; abstract, execute and run plan for one robot only in this version")
    data = v.mapping(data, "", _TOP_REQUIRED, _TOP_OPTIONAL)
    check_version(v, data)
    return build_mission(v, data, name, text, dict(reader.values),
                         {path: reader.text_start(path) for path in reader.scalars})


def build_mission(v: Shapes, data: dict, name: str, text: str, locations: dict, text_starts: dict) -> Mission:
    """The :class:`Mission` of the one-robot document ``data`` (its top level already checked).

    ``v`` locates every path in the file (a team robot's renames its own keys); ``locations`` and
    ``text_starts`` are what the mission keeps of the file's positions, by one-robot key path.
    """
    mission_name = v.string(data["name"], "name") if "name" in data else name
    description = v.string(data["description"], "description") if "description" in data else ""

    # dynamics first: it fixes n
    dyn = v.mapping(data["dynamics"], "dynamics",
                    ("position", "velocity", "input", "f", "disturbance_bound"), ("disturbance",))
    taken: dict = {}
    position = v.names(dyn["position"], "dynamics.position", None, taken)
    n = len(position)
    velocity_names = v.names(dyn["velocity"], "dynamics.velocity", n, taken)
    input_names = v.names(dyn["input"], "dynamics.input", n, taken)
    declared = set(position) | set(velocity_names) | set(input_names)
    f_text = v.expressions(dyn["f"], "dynamics.f", n, declared, " (one per velocity coordinate)")
    if "disturbance" in dyn and dyn["disturbance"] is not None:
        d_text = v.expressions(dyn["disturbance"], "dynamics.disturbance", n, declared | {"t"})
    else:
        d_text = ("0",) * n
    d_bound = v.real(dyn["disturbance_bound"], "dynamics.disturbance_bound", nonnegative=True)
    dynamics = Dynamics(position, velocity_names, input_names, f_text, d_text, d_bound)

    workspace = v.box(data["workspace"], "workspace", n)

    rob = v.mapping(data["robot"], "robot", ("radius", "initial"))
    radius = v.real(rob["radius"], "robot.radius", positive=True)
    init = v.mapping(rob["initial"], "robot.initial", ("position",), ("velocity",))
    x0 = v.vector(init["position"], "robot.initial.position", n)
    v0 = v.vector(init["velocity"], "robot.initial.velocity", n) if "velocity" in init else (0.0,) * n
    robot = Robot(radius, x0, v0)

    cons = v.mapping(data["constraints"], "constraints", ("velocity", "input"))
    velocity_box = v.box(cons["velocity"], "constraints.velocity", n)
    input_box = v.box(cons["input"], "constraints.input", n)

    bounds = _bounds(v, data.get("bounds"))
    tube = _tube(v, data.get("tube"))
    regions = _regions(v, data["regions"], n, workspace, radius)
    nmpc = _nmpc(v, data["nmpc"], n, regions, radius)
    abstraction = _abstraction(v, data.get("abstraction"))
    time_margin = _planning(v, data.get("planning"))
    initial_region = _initial_region(v, data, regions, robot)

    specification = v.string(data["specification"], "specification")
    warnings = _check_formula(v, specification, regions)

    file = v.reader.file
    return Mission(
        name=mission_name, description=description, source=str(file) if file else "",
        sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        workspace=workspace, robot=robot, dynamics=dynamics, velocity=velocity_box, input=input_box,
        bounds=bounds, tube=tube, nmpc=nmpc, abstraction=abstraction, regions=regions,
        initial_region=initial_region, specification=specification, warnings=tuple(warnings),
        time_margin=time_margin, locations=locations, text_starts=text_starts,
    )


def _bounds(v: Shapes, value) -> Bounds:
    if value is None:
        return Bounds()
    v.mapping(value, "bounds", (), ("lipschitz", "J_lower"))
    lip = value.get("lipschitz")
    jl = value.get("J_lower")
    return Bounds(
        lipschitz=None if lip is None else v.real(lip, "bounds.lipschitz", nonnegative=True),
        J_lower=None if jl is None else v.real(jl, "bounds.J_lower"),
    )


def _tube(v: Shapes, value) -> TubeSettings:
    if value is None:
        return TubeSettings()
    v.mapping(value, "tube", (), ("mode", "k", "rho", "e_radius", "v_radius", "max_gain"))
    mode = v.choice(value.get("mode", "auto"), "tube.mode", ("auto", "lmi", "lemma", "given"))
    used = {"auto": ("max_gain",), "lmi": ("max_gain",), "lemma": ("k", "rho"),
            "given": ("k", "e_radius", "v_radius")}[mode]
    for key in ("k", "rho", "e_radius", "v_radius", "max_gain"):
        if key in value and key not in used:
            takers = [m for m, keys in (("lemma", ("k", "rho")), ("given", ("k", "e_radius", "v_radius")),
                                        ("lmi or auto", ("max_gain",))) if key in keys]
            v.fail_key(f"tube.{key}", f"is used only by mode: {' and '.join(takers)}, not by mode: {mode}")

    def number_or_auto(key: str) -> Union[float, Auto]:
        x = value.get(key, "auto")
        return AUTO if x == "auto" else v.real(x, f"tube.{key}", positive=True)

    if mode in ("auto", "lmi"):
        gain = value.get("max_gain")
        return TubeSettings(mode, max_gain=None if gain is None else v.real(gain, "tube.max_gain", positive=True))
    if mode == "lemma":
        return TubeSettings("lemma", number_or_auto("k"), number_or_auto("rho"))
    for key in ("k", "e_radius", "v_radius"):
        if key not in value:
            v.fail_key("tube", f"missing required key {key!r} (mode: given states k, e_radius, v_radius)")
    return TubeSettings("given", v.real(value["k"], "tube.k", positive=True), None,
                        v.real(value["e_radius"], "tube.e_radius", nonnegative=True),
                        v.real(value["v_radius"], "tube.v_radius", nonnegative=True))


def _regions(v: Shapes, value, n: int, workspace: Box, robot_radius: float) -> tuple:
    v.sequence(value, "regions", "a non-empty list of regions", nonempty=True)
    regions: list[Region] = []
    ids: dict[str, int] = {}
    for i, item in enumerate(value):
        path = f"regions[{i}]"
        v.mapping(item, path, ("id", "center", "radius"), ("labels",))
        rid = v.identifier(item["id"], f"{path}.id", integer=True)
        if rid in ids:
            v.fail(f"{path}.id", f"duplicate region id {rid!r} (also regions[{ids[rid]}])")
        ids[rid] = i
        center = v.vector(item["center"], f"{path}.center", n)
        radius = v.real(item["radius"], f"{path}.radius", positive=True)
        region = Region(rid, center, radius, v.labels(item.get("labels") or [], f"{path}.labels"))
        if radius <= robot_radius:
            v.fail(f"{path}.radius", f"region {rid} is not larger than the robot: radius {v.show(radius)} "
                   f"<= robot radius {v.show(robot_radius)}")
        if not workspace.contains(center, radius):
            v.fail(path, f"region {rid} (center {format_vector(center)}, radius {v.show(radius)}) is not inside "
                   f"the workspace {format_vector(workspace.lower)}..{format_vector(workspace.upper)}")
        for other in regions:
            gap = math.dist(center, other.center) - radius - other.radius
            if gap < 0:
                v.fail(path, f"region {rid} overlaps region {other.id} (regions[{ids[other.id]}]): the "
                       f"distance between their centres is {math.dist(center, other.center):.6g} "
                       f"< {radius + other.radius:.6g}, the sum of their radii")
        regions.append(region)
    return tuple(regions)


def _eye(m: int) -> Matrix:
    return tuple(tuple(1.0 if i == j else 0.0 for j in range(m)) for i in range(m))


def _nmpc(v: Shapes, value, n: int, regions, robot_radius: float) -> NmpcSettings:
    v.mapping(value, "nmpc", ("sampling_time", "horizon"),
              ("Q", "R", "P", "terminal_epsilon", "nominal_reset", "max_transition_time", "terminal", "solver"))
    h = v.real(value["sampling_time"], "nmpc.sampling_time", positive=True)
    horizon = v.real(value["horizon"], "nmpc.horizon", positive=True)
    steps = Fraction(repr(horizon)) / Fraction(repr(h))  # both exact decimals, as written
    if steps < 1 or steps.denominator != 1:
        v.fail("nmpc.horizon", f"must be a whole number (at least 1) of sampling times "
               f"{v.show(h)}, got {v.show(horizon)} = {float(steps):.6g} sampling times")
    if round(steps) > MAX_HORIZON_STEPS:
        v.fail("nmpc.horizon", f"the horizon {v.show(horizon)} s is {round(steps)} sampling times of "
               f"{v.show(h)} s; at most {MAX_HORIZON_STEPS}: the FHOCP has variables for every step, and a "
               f"pair of regions takes about 15 s of CPU at 100 steps (the examples use 12 to 15)")
    Q = v.matrix(value["Q"], "nmpc.Q", 2 * n) if "Q" in value else _eye(2 * n)
    R = v.matrix(value["R"], "nmpc.R", n) if "R" in value else _eye(n)
    P = v.matrix_or_auto(value["P"], "nmpc.P", 2 * n) if "P" in value else _eye(2 * n)
    if value.get("terminal_epsilon") is not None:
        eps = v.real(value["terminal_epsilon"], "nmpc.terminal_epsilon", positive=True)
    else:
        eps = math.sqrt(lambda_min(P)) * (min(r.radius for r in regions) - robot_radius) / 2
    reset = v.boolean(value["nominal_reset"], "nmpc.nominal_reset") if "nominal_reset" in value else False
    tmax = (v.real(value["max_transition_time"], "nmpc.max_transition_time", positive=True)
            if "max_transition_time" in value else DEFAULT_MAX_TRANSITION_TIME)
    terminal = v.choice(value.get("terminal", "soft"), "nmpc.terminal", ("soft", "hard"))
    solver = v.choice(value.get("solver", "auto"), "nmpc.solver", SOLVERS)
    return NmpcSettings(h, horizon, Q, R, P, eps, reset, tmax, terminal, solver)


def _abstraction(v: Shapes, value) -> Abstraction:
    if value is None:
        return Abstraction()
    v.mapping(value, "abstraction", (), ("dwell", "skip_labels"))
    dwell = value.get("dwell")
    dwell = None if dwell is None else v.real(dwell, "abstraction.dwell", positive=True)
    skip = v.sequence(value.get("skip_labels") or [], "abstraction.skip_labels", "a list of labels")
    labels = tuple(v.string(s, f"abstraction.skip_labels[{i}]") for i, s in enumerate(skip))
    return Abstraction(dwell, labels)


def _planning(v: Shapes, value) -> Fraction:
    """``planning.time_margin`` as the exact decimal written (0 when absent)."""
    if value is None:
        return Fraction(0)
    v.mapping(value, "planning", (), ("time_margin",))
    if "time_margin" not in value:
        return Fraction(0)
    margin = v.real(value["time_margin"], "planning.time_margin", nonnegative=True)
    return Fraction(repr(margin))


def _initial_region(v: Shapes, data, regions, robot: Robot) -> str:
    holding = [r for r in regions if r.contains_ball(robot.initial_position, robot.radius)]
    if "initial_region" in data:
        rid = v.identifier(data["initial_region"], "initial_region", integer=True)
        match = [r for r in regions if r.id == rid]
        if not match:
            close = difflib.get_close_matches(rid, [r.id for r in regions], n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            v.fail("initial_region", f"no region has id {rid!r}{hint}")
        if match[0] not in holding:
            v.fail("robot.initial.position",
                   f"the robot's ball (centre {format_vector(robot.initial_position)}, radius {v.show(robot.radius)}) "
                   f"does not lie inside its initial region {rid}")
        return rid
    if not holding:
        nearest = min(regions, key=lambda r: math.dist(r.center, robot.initial_position) - r.radius)
        v.fail("robot.initial.position",
               f"the robot starts in no region: its ball (centre {format_vector(robot.initial_position)}, radius "
               f"{v.show(robot.radius)}) lies inside none of the regions (nearest: {nearest.id} at "
               f"{format_vector(nearest.center)}, radius {v.show(nearest.radius)})")
    return holding[0].id


def _check_formula(v: Shapes, specification: str, regions) -> list:
    try:
        formula = mitl.parse(specification)
    except SpecSyntaxError as exc:
        raise v.text_error("specification", exc.column, f"formula syntax error: {exc.message}",
                           exc.caret) from None
    carried = frozenset().union(*(r.labels for r in regions))
    warnings = []
    for prop in sorted(mitl.propositions(formula) - carried):
        close = difflib.get_close_matches(prop, sorted(carried), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        # a proposition is a whole word, but an operator letter may touch it (`Fgoal`)
        at = v.text_error("specification", mitl.proposition_column(specification, prop) or 1, "")
        warnings.append(MissionWarning(
            "unused-proposition",
            f"proposition {prop!r} of the formula is carried by no region, so it is false everywhere "
            f"(labels in use: {', '.join(sorted(carried)) or 'none'}){hint}",
            file=v.reader.file, path="specification", line=at.line, column=at.column))
    return warnings
