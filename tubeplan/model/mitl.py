"""MITL formulas: the frozen AST (docs/mitl.md).

The parser (lark grammar ``grammar/mitl.lark``, whose parse trees and syntax errors
:mod:`tubeplan.model.mitlgrammar` checks and words) and the printer live in this module too; the
reference evaluator (:mod:`tubeplan.logic.evaluator`) and the automaton translation
(:mod:`tubeplan.logic.automaton`) read the AST and never mutate it.

Time bounds are exact :class:`fractions.Fraction`; an unbounded interval has ``hi = None``.

Syntax decisions where docs/mitl.md leaves room (the grammar file says the same):

- ``<->`` associates to the left, ``->`` and ``U`` to the right. ``&`` and ``|`` are associative:
  a chain of either is parsed flat and built as a balanced tree (``a & b & c`` is
  ``(a & b) & c``, ``a & b & c & d`` is ``(a & b) & (c & d)``), so that its length costs no depth.
- The one-letter operators ``X F G U`` are uppercase and propositions lowercase, so no space is
  needed around them: ``Fp`` is ``F p`` and ``pUq`` is ``p U q`` (and ``Goal`` is ``G oal``).
  Word operators are whole words: ``notp`` is a proposition. The words ``true false not and
  or implies next eventually always until inf`` are never propositions.
- Bounds are decimals (``2``, ``0.25``); ``[a,inf]`` means ``[a,inf)``. ``a > b`` is a syntax
  error; an empty interval such as ``[2,2)`` is legal (``F`` over it is false, ``G`` true).
- A formula has at most :data:`~tubeplan.core.limits.MAX_FORMULA_SIZE` operators and propositions
  (``max_size`` of :func:`parse`) and is nested at most :data:`~tubeplan.core.limits.MAX_NESTING`
  levels deep (a chain of k operands of ``&`` or ``|`` nests ceil(log2 k) levels, any other
  operator one); beyond either the caret points at the first subformula past the limit. Every
  algorithm on the AST recurses once per level, so the depth limit is what keeps them within
  Python's recursion limit.
- A team formula (``parse(text, qualified=True)``) names every proposition with its robot,
  ``r1.home``: the robot id and the label are each a proposition's name, joined by ``.``
  (``grammar/mitl-team.lark``). Its AST holds them as :class:`Prop` of the qualified name, so
  an evaluator over sets of qualified labels reads it unchanged. Only a team formula reads a
  qualified proposition, and a team formula reads no other.
- The printer writes ASCII with the fewest parentheses, leaves out ``[0,inf)`` and writes
  bounds as exact decimals; a bound such as 1/3, which no decimal expresses, cannot be printed.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from fractions import Fraction
from typing import Optional

from lark import Transformer, v_args
from lark.exceptions import UnexpectedInput, VisitError

from tubeplan.core.decimals import format_number
from tubeplan.core.errors import SpecSyntaxError
from tubeplan.core.limits import MAX_FORMULA_SIZE, MAX_NESTING
from tubeplan.model.mitlgrammar import check_shape, lark_parser, line_of, syntax_error

__all__ = [
    "Interval",
    "UNBOUNDED",
    "Formula",
    "Const",
    "Prop",
    "Not",
    "And",
    "Or",
    "Implies",
    "Iff",
    "Next",
    "Eventually",
    "Always",
    "Until",
    "conjuncts",
    "children",
    "propositions",
    "is_proposition",
    "is_qualified_proposition",
    "split_qualified",
    "proposition_column",
    "parse",
    "format_formula",
    "format_interval",
    "format_number",
    "formula_horizon",
    "avoided_propositions",
    "split_polarities",
]


@dataclass(frozen=True)
class Interval:
    """A time interval ``[lo, hi]``, ``(lo, hi)`` etc.; ``hi is None`` means infinity (always open)."""

    lo: Fraction = Fraction(0)
    hi: Optional[Fraction] = None
    lo_closed: bool = True
    hi_closed: bool = False

    def __post_init__(self):
        if self.hi is None and self.hi_closed:
            object.__setattr__(self, "hi_closed", False)

    def contains(self, d: Fraction) -> bool:
        """Whether the (exact) delay ``d`` lies in the interval."""
        if d < self.lo or (d == self.lo and not self.lo_closed):
            return False
        if self.hi is None:
            return True
        return d < self.hi or (d == self.hi and self.hi_closed)

    @property
    def unbounded(self) -> bool:
        return self.hi is None

    @property
    def is_default(self) -> bool:
        """``[0, inf)``: the interval of an operator written without one."""
        return self.lo == 0 and self.lo_closed and self.hi is None

    @property
    def empty(self) -> bool:
        if self.hi is None:
            return False
        return self.hi < self.lo or (self.hi == self.lo and not (self.lo_closed and self.hi_closed))


UNBOUNDED = Interval()


class Formula:
    """Base class of every MITL AST node.

    ``str(f)`` is the formula in the tool's own syntax (:func:`format_formula`: ASCII, the fewest
    parentheses), which :func:`parse` reads back to an equal formula; ``repr(f)`` is the call that
    gives it, ``mitl.parse('F[0,5] a')``. A formula that no text expresses (a bound such as 1/3,
    a proposition name that is a keyword) is shown field by field instead.
    """

    __slots__ = ()

    def __str__(self) -> str:
        try:
            return format_formula(self)
        except (ValueError, TypeError):  # no MITL text expresses it
            return self._fields_text()

    def __repr__(self) -> str:
        try:
            return f"mitl.parse({format_formula(self)!r})"
        except (ValueError, TypeError):
            return self._fields_text()

    def _fields_text(self) -> str:
        """``Eventually(interval=Interval(...), arg=mitl.parse('a'))``: the node's fields."""
        names = getattr(self, "__dataclass_fields__", ())
        return f"{type(self).__name__}({', '.join(f'{name}={getattr(self, name)!r}' for name in names)})"


@dataclass(frozen=True, repr=False)
class Const(Formula):
    value: bool


@dataclass(frozen=True, repr=False)
class Prop(Formula):
    name: str


@dataclass(frozen=True, repr=False)
class Not(Formula):
    arg: Formula


@dataclass(frozen=True, repr=False)
class And(Formula):
    left: Formula
    right: Formula


@dataclass(frozen=True, repr=False)
class Or(Formula):
    left: Formula
    right: Formula


@dataclass(frozen=True, repr=False)
class Implies(Formula):
    left: Formula
    right: Formula


@dataclass(frozen=True, repr=False)
class Iff(Formula):
    left: Formula
    right: Formula


@dataclass(frozen=True, repr=False)
class Next(Formula):
    interval: Interval
    arg: Formula


@dataclass(frozen=True, repr=False)
class Eventually(Formula):
    interval: Interval
    arg: Formula


@dataclass(frozen=True, repr=False)
class Always(Formula):
    interval: Interval
    arg: Formula


@dataclass(frozen=True, repr=False)
class Until(Formula):
    interval: Interval
    left: Formula
    right: Formula


def conjuncts(f: Formula) -> list[Formula]:
    """The top-level conjuncts of ``f``, left to right (``[f]`` when ``f`` is no conjunction)."""
    if isinstance(f, And):
        return conjuncts(f.left) + conjuncts(f.right)
    return [f]


def children(f: Formula) -> tuple:
    """The direct subformulas of ``f``, left to right."""
    return tuple(getattr(f, name) for name in ("arg", "left", "right") if hasattr(f, name))


def propositions(f: Formula) -> frozenset[str]:
    """Every proposition name that occurs in ``f``."""
    if isinstance(f, Prop):
        return frozenset([f.name])
    return frozenset().union(*map(propositions, children(f)))


# ---------------------------------------------------------------------------------------------
# parsing


_MAX_BOUND_DIGITS = 1000  # far beyond any time bound; Python refuses integers of over 4300 digits


def _chain(kind: type, operands) -> list:
    """The operands of the chains of ``kind`` (And or Or) in ``operands``, however they are grouped."""
    items: list = []
    stack = list(reversed(operands))
    while stack:
        f = stack.pop()
        if type(f) is kind and isinstance(f, (And, Or)):
            stack.extend((f.right, f.left))
        else:
            items.append(f)
    return items


def _balanced(kind: type, items: list) -> Formula:
    """The chain ``items[0] op items[1] op ...`` as a balanced tree of ``kind`` (the first half the larger).

    Up to three operands this is the left-associated tree; a longer chain nests log2 of its
    length, not its length. ``&`` and ``|`` are associative, so every grouping means the same.
    """
    if len(items) == 1:
        return items[0]
    mid = (len(items) + 1) // 2
    return kind(_balanced(kind, items[:mid]), _balanced(kind, items[mid:]))



class _ToAst(Transformer):
    """Parse tree -> frozen AST; checks ``0 <= a <= b`` on every interval (against ``text``).

    ``qualified``: a team formula, whose every proposition names its robot.
    """

    def __init__(self, text: str, qualified: bool = False):
        super().__init__()
        self.text = text
        self.qualified = qualified

    def prop(self, children):
        token = children[0]
        if self.qualified:
            raise SpecSyntaxError(f"proposition {str(token)!r} names no robot: a team formula qualifies every "
                                  f"proposition by its robot's id, robot.label (such as r1.{token})",
                                  text=line_of(self.text, token.line), column=token.column)
        return Prop(str(token))

    def qualified_prop(self, children):
        return Prop(str(children[0]))

    def true(self, _children):
        return Const(True)

    def false(self, _children):
        return Const(False)

    def not_op(self, children):
        return Not(children[0])

    def and_op(self, children):
        return _balanced(And, children)

    def or_op(self, children):
        return _balanced(Or, children)

    def implies_op(self, children):
        return Implies(*children)

    def iff_op(self, children):
        return Iff(*children)

    def next_op(self, children):
        return Next(*_with_interval(children))

    def eventually_op(self, children):
        return Eventually(*_with_interval(children))

    def always_op(self, children):
        return Always(*_with_interval(children))

    def until_op(self, children):
        if len(children) == 2:
            return Until(UNBOUNDED, children[0], children[1])
        return Until(children[1], children[0], children[2])

    def inf(self, _children):
        return None

    def _interval(self, meta, children, lo_closed, hi_closed):
        for bound in children:
            if bound is not None and len(bound) > _MAX_BOUND_DIGITS:
                raise SpecSyntaxError(f"interval bound of {len(bound)} digits is out of range",
                                      text=line_of(self.text, bound.line), column=bound.column)
        lo = Fraction(str(children[0]))
        hi = None if children[1] is None else Fraction(str(children[1]))
        if hi is not None and lo > hi:
            opening, closing = "[" if lo_closed else "(", "]" if hi_closed else ")"
            raise SpecSyntaxError(
                f"bad interval {opening}{children[0]},{children[1]}{closing}: "
                f"the lower bound exceeds the upper bound",
                text=line_of(self.text, meta.line),
                column=meta.column,
            )
        return Interval(lo, hi, lo_closed, hi_closed)

    @v_args(meta=True)
    def closed_closed(self, meta, children):
        return self._interval(meta, children, True, True)

    @v_args(meta=True)
    def closed_open(self, meta, children):
        return self._interval(meta, children, True, False)

    @v_args(meta=True)
    def open_closed(self, meta, children):
        return self._interval(meta, children, False, True)

    @v_args(meta=True)
    def open_open(self, meta, children):
        return self._interval(meta, children, False, False)


def _with_interval(children):
    """``(interval, arg)`` of a unary temporal operator, ``[0,inf)`` when written without one."""
    if len(children) == 1:
        return UNBOUNDED, children[0]
    return children[0], children[1]



def parse(text: str, *, qualified: bool = False, max_size: int = MAX_FORMULA_SIZE,
          max_depth: int = MAX_NESTING) -> Formula:
    """Parse MITL ``text`` (docs/mitl.md) into the frozen AST.

    ``qualified``: ``text`` is a team formula, whose propositions are all qualified by a robot
    id (``r1.home``); an unqualified one is a syntax error at its column.

    Raises :class:`~tubeplan.core.errors.SpecSyntaxError` (with the column and a caret) on any
    syntax error, including an interval whose lower bound exceeds its upper bound, and on a
    formula of more than ``max_size`` operators and propositions or nested more than
    ``max_depth`` levels deep.

    Examples
    --------
    >>> f = parse("eventually[6,12] goal1 and always not obs")
    >>> print(f)
    F[6,12] goal1 & G !obs
    >>> f
    mitl.parse('F[6,12] goal1 & G !obs')
    >>> f.left.interval, f.right.arg
    (Interval(lo=Fraction(6, 1), hi=Fraction(12, 1), lo_closed=True, hi_closed=True), mitl.parse('!obs'))
    >>> sorted(propositions(parse("F[0,30] (r1.home & r2.home)", qualified=True)))
    ['r1.home', 'r2.home']
    """
    if not isinstance(text, str):
        raise TypeError(f"parse() takes a string, got {type(text).__name__}")
    if not text.strip():
        raise SpecSyntaxError("the formula is empty", text=text, column=1)
    try:
        tree = lark_parser(qualified).parse(text)
    except UnexpectedInput as exc:
        raise syntax_error(text, exc, qualified) from None
    check_shape(text, tree, max_size, max_depth)
    try:
        return _ToAst(text, qualified).transform(tree)
    except VisitError as exc:
        if isinstance(exc.orig_exc, SpecSyntaxError):
            raise exc.orig_exc from None
        raise


# ---------------------------------------------------------------------------------------------
# printing

# Binding strength of each node in the printed syntax; higher binds tighter.
_IFF, _IMPLIES, _OR, _AND, _UNTIL, _UNARY, _ATOM = range(1, 8)


def format_interval(interval: Interval) -> str:
    """``[a,b]``, ``(a,b)``, ``[a,inf)`` ...; the default ``[0,inf)`` as the empty string.

    Raises :class:`ValueError` for an interval the grammar cannot read (``a < 0`` or ``a > b``).
    """
    if interval.lo < 0 or (interval.hi is not None and interval.lo > interval.hi):
        raise ValueError(f"interval {interval} has no MITL text (it needs 0 <= a <= b)")
    if interval.is_default:
        return ""
    hi = "inf" if interval.hi is None else format_number(interval.hi)
    return (
        ("[" if interval.lo_closed else "(")
        + f"{format_number(interval.lo)},{hi}"
        + ("]" if interval.hi_closed else ")")
    )


_PROP_NAME = re.compile(r"[a-z_][a-z0-9_]*")
_KEYWORDS = frozenset("true false not and or implies next eventually always until inf".split())


def is_proposition(name: str) -> bool:
    """Whether ``name`` can be written as a proposition: ``[a-z_][a-z0-9_]*`` and not a keyword."""
    return bool(_PROP_NAME.fullmatch(name)) and name not in _KEYWORDS


def is_qualified_proposition(name: str) -> bool:
    """Whether ``name`` is a qualified proposition ``robot.label`` of a team formula (each part a proposition)."""
    robot, dot, label = name.partition(".")
    return bool(dot) and is_proposition(robot) and is_proposition(label)


def split_qualified(name: str) -> tuple[str, str]:
    """``(robot, label)`` of the qualified proposition ``name`` (``ValueError`` if it is none)."""
    if not is_qualified_proposition(name):
        raise ValueError(f"{name!r} is not a qualified proposition robot.label")
    robot, _, label = name.partition(".")
    return robot, label


def proposition_column(text: str, name: str) -> Optional[int]:
    """The 1-based column in ``text`` where the proposition ``name`` first occurs as a whole word, or None.

    An operator letter may touch a proposition (``Fgoal``); a proposition never touches another
    name's letters, digits, ``_`` or ``.`` (``home`` is not found in ``r1.home``).
    """
    found = re.search(rf"(?<![a-z0-9_.]){re.escape(name)}(?![a-z0-9_.])", text)
    return None if found is None else 1 + found.start()


_UNARY_SYMBOL = {Next: "X", Eventually: "F", Always: "G"}
_BINARY = {And: (" & ", _AND), Or: (" | ", _OR), Implies: (" -> ", _IMPLIES), Iff: (" <-> ", _IFF)}
_RIGHT_ASSOC = {Implies, Until}


def _format(f: Formula) -> tuple[str, int]:
    """``(text, strength)`` of ``f``, parenthesising children only where the grammar needs it."""

    def child(g: Formula, least: int) -> str:
        text, strength = _format(g)
        return text if strength >= least else f"({text})"

    if isinstance(f, Const):
        return ("true" if f.value else "false"), _ATOM
    if isinstance(f, Prop):
        if not (is_proposition(f.name) or is_qualified_proposition(f.name)):
            raise ValueError(f"{f.name!r} cannot be written as a proposition (see [a-z_][a-z0-9_]*, keywords)")
        return f.name, _ATOM
    if isinstance(f, Not):
        return "!" + child(f.arg, _UNARY), _UNARY
    if isinstance(f, (Next, Eventually, Always)):
        head = _UNARY_SYMBOL[type(f)] + format_interval(f.interval)
        return f"{head} {child(f.arg, _UNARY)}", _UNARY
    if isinstance(f, Until):
        # the left operand of U is a unary formula; U is right-associative
        op = " U" + format_interval(f.interval) + " "
        return child(f.left, _UNARY) + op + child(f.right, _UNTIL), _UNTIL
    if isinstance(f, (And, Or)):
        op, strength = _BINARY[type(f)]
        items = _chain(type(f), [f])
        if _balanced(type(f), items) == f:  # the grouping the parser gives the chain written flat
            return op.join(child(g, strength + 1) for g in items), strength
        return child(f.left, strength + 1) + op + child(f.right, strength + 1), strength
    if isinstance(f, (Implies, Iff)):
        op, strength = _BINARY[type(f)]
        if type(f) in _RIGHT_ASSOC:
            return child(f.left, strength + 1) + op + child(f.right, strength), strength
        return child(f.left, strength) + op + child(f.right, strength + 1), strength
    raise TypeError(f"not an MITL formula: {f!r}")


def format_formula(f: Formula) -> str:
    """ASCII text of ``f`` with the fewest parentheses; ``parse(format_formula(f)) == f``.

    Intervals are printed as exact decimals and ``[0,inf)`` is left out. Raises
    :class:`ValueError` for what no MITL text can express: a bound without a finite decimal
    expansion (such as 1/3), an interval with ``a > b``, a proposition name that is a keyword
    or not of the form ``[a-z_][a-z0-9_]*``.
    """
    return _format(f)[0]


# ---------------------------------------------------------------------------------------------
# analyses of a formula


def formula_horizon(f: Formula) -> Fraction:
    """How far past a position the truth of ``f`` there can depend on finite time bounds.

    The sum of nested finite upper bounds (lower bounds for unbounded intervals): beyond it only
    unbounded operators look, and those are judged on the repeated cycle.
    """
    if isinstance(f, (Prop, Const)):
        return Fraction(0)
    if isinstance(f, Not):
        return formula_horizon(f.arg)
    if isinstance(f, (And, Or, Implies, Iff)):
        return max(formula_horizon(f.left), formula_horizon(f.right))
    if not isinstance(f, (Until, Next, Eventually, Always)):
        raise TypeError(f"not an MITL formula: {f!r}")
    reach = f.interval.hi if f.interval.hi is not None else f.interval.lo
    if isinstance(f, Until):
        return reach + max(formula_horizon(f.left), formula_horizon(f.right))
    return reach + formula_horizon(f.arg)


def _polarities(f: Formula, positive: bool, out: dict) -> None:
    if isinstance(f, Prop):
        out.setdefault(f.name, set()).add(positive)
    elif isinstance(f, Const):
        return
    elif isinstance(f, Not):
        _polarities(f.arg, not positive, out)
    elif isinstance(f, Implies):
        _polarities(f.left, not positive, out)
        _polarities(f.right, positive, out)
    elif isinstance(f, Iff):
        for side in (f.left, f.right):
            _polarities(side, True, out)
            _polarities(side, False, out)
    elif isinstance(f, Until):
        _polarities(f.left, positive, out)
        _polarities(f.right, positive, out)
    elif isinstance(f, (And, Or)):
        _polarities(f.left, positive, out)
        _polarities(f.right, positive, out)
    elif isinstance(f, (Next, Eventually, Always)):
        _polarities(f.arg, positive, out)
    else:
        raise TypeError(f"not an MITL formula: {f!r}")


def avoided_propositions(f: Formula) -> frozenset:
    """Propositions that occur in ``f`` only under negation: regions carrying them are to be avoided."""
    pol: dict = {}
    _polarities(f, True, pol)
    return frozenset(p for p, signs in pol.items() if signs == {False})


def split_polarities(f: Formula, lower, upper, positive: bool = True) -> Formula:
    """``f`` with every proposition ``p`` renamed ``lower(p)`` where it occurs positively, ``upper(p)``
    where it occurs negatively.

    ``->`` and ``<->`` are first written with ``!``, ``&`` and ``|``, so every occurrence has one
    polarity. Every operator of the logic is monotone in its arguments, so if ``p+`` implies ``p``
    and ``p`` implies ``p-`` at every position (``p+ = lower(p)``, ``p- = upper(p)``), a run that
    satisfies the result satisfies ``f``.
    """
    def go(g, pos):
        if isinstance(g, Prop):
            return Prop(lower(g.name) if pos else upper(g.name))
        if isinstance(g, Const):
            return g
        if isinstance(g, Not):
            return Not(go(g.arg, not pos))
        if isinstance(g, Implies):
            return Or(Not(go(g.left, not pos)), go(g.right, pos))
        if isinstance(g, Iff):
            return And(Or(Not(go(g.left, not pos)), go(g.right, pos)), Or(Not(go(g.right, not pos)), go(g.left, pos)))
        if isinstance(g, (And, Or)):
            return type(g)(go(g.left, pos), go(g.right, pos))
        if isinstance(g, Until):
            return Until(g.interval, go(g.left, pos), go(g.right, pos))
        if isinstance(g, (Next, Eventually, Always)):
            return type(g)(g.interval, go(g.arg, pos))
        raise TypeError(f"unknown formula node {g!r}")

    return go(f, positive)
