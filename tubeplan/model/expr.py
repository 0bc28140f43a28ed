"""Arithmetic expressions of mission files, parsed by lark and compiled to CasADi (docs/mission.md).

The grammar ``grammar/expr.lark`` gives ``+ - * / ^ **``, unary minus, parentheses, numbers, the
functions of :data:`FUNCTIONS`, the constant ``pi`` and names. ``^`` and ``**`` are right-associative
and bind tighter than unary minus (``-x^2 == -(x^2)``). An expression is nested at most
:data:`~tubeplan.core.limits.MAX_NESTING` levels deep, so that compiling it stays within Python's
recursion limit. A chain of ``+`` and ``-`` is parsed flat and built as a balanced tree, as is a
run of ``*``, so a sum of a thousand terms nests ten levels; each ``/``, ``^``, unary minus,
function call and parenthesised operand of an operator nests one. Parsing yields a small frozen tree
(:class:`Num`, :class:`Name`, :class:`Call`, :class:`BinOp`, :class:`Neg`); :func:`compile_expr`
maps it onto CasADi symbols. Nothing is ever passed to Python's ``eval``.

Examples
--------
>>> import casadi
>>> x = casadi.SX.sym("x")
>>> tree = parse_expr("-x^2 + 2*pi")
>>> sorted(free_names(tree))
['x']
>>> float(casadi.evalf(casadi.substitute(compile_expr(tree, {"x": x}), x, 3.0)))  # doctest: +ELLIPSIS
-2.716...
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Union, cast

import casadi
import lark

from tubeplan.core.errors import SpecSyntaxError
from tubeplan.core.limits import MAX_NESTING
from tubeplan.core.resources import grammar_text

__all__ = [
    "FUNCTIONS",
    "CONSTANTS",
    "RESERVED",
    "Expr",
    "Num",
    "Name",
    "Call",
    "BinOp",
    "Neg",
    "parse_expr",
    "free_names",
    "compile_expr",
    "undeclared",
    "UndeclaredName",
]

#: Function name -> (arity, CasADi implementation).
FUNCTIONS: dict[str, tuple[int, Callable[..., Any]]] = {
    "exp": (1, casadi.exp),
    "log": (1, casadi.log),
    "sqrt": (1, casadi.sqrt),
    "sin": (1, casadi.sin),
    "cos": (1, casadi.cos),
    "tan": (1, casadi.tan),
    "tanh": (1, casadi.tanh),
    "abs": (1, casadi.fabs),
    "min": (2, casadi.fmin),
    "max": (2, casadi.fmax),
    "atan2": (2, casadi.atan2),
}

CONSTANTS = {"pi": math.pi}

#: Words a mission may not use as a coordinate name.
RESERVED = frozenset(FUNCTIONS) | frozenset(CONSTANTS) | {"t"}


@dataclass(frozen=True)
class Num:
    value: float
    column: int


@dataclass(frozen=True)
class Name:
    id: str
    column: int


@dataclass(frozen=True)
class Call:
    function: str
    args: tuple
    column: int


@dataclass(frozen=True)
class BinOp:
    op: str  # one of + - * / ^
    left: "Expr"
    right: "Expr"
    column: int


@dataclass(frozen=True)
class Neg:
    operand: "Expr"
    column: int


Expr = Union[Num, Name, Call, BinOp, Neg]


@dataclass(frozen=True)
class UndeclaredName:
    """A name of an expression that is neither declared nor a constant (1-based column)."""

    name: str
    column: int


def _col(meta) -> int:
    return getattr(meta, "column", 0) or 0


def _column(node: Expr) -> int:
    """The column where the text of ``node`` starts (its leftmost operand's)."""
    while isinstance(node, BinOp):
        node = node.left
    return node.column


def _balanced_sum(terms: list) -> tuple:
    """``(tree, sign)`` of the signed ``terms`` ``[(+1 or -1, tree), ...]`` as a tree of height log2.

    Halves are joined with ``x + y``, ``x - y``, ``y - x`` or ``-(x + y)`` by their signs, which
    IEEE arithmetic computes exactly as the terms written in a row, up to the grouping (so only in
    the rounding of the partial sums). The first half is the larger: three terms group as written.
    """
    if len(terms) == 1:
        return terms[0][1], terms[0][0]
    mid = (len(terms) + 1) // 2
    (x, sx), (y, sy) = _balanced_sum(terms[:mid]), _balanced_sum(terms[mid:])
    if sx > 0:
        return BinOp("+" if sy > 0 else "-", x, y, _column(x)), 1
    if sy > 0:
        return BinOp("-", y, x, _column(y)), 1
    return BinOp("+", x, y, _column(x)), -1


def _balanced_product(factors: list) -> Expr:
    """The product of ``factors`` as a tree of height log2 (the first half the larger)."""
    if len(factors) == 1:
        return factors[0]
    mid = (len(factors) + 1) // 2
    left = _balanced_product(factors[:mid])
    return BinOp("*", left, _balanced_product(factors[mid:]), _column(left))


@lark.v_args(meta=True)
class _ToTree(lark.Transformer):
    """Builds the frozen tree, keeping the 1-based column of every node for error messages.

    A chain of ``+`` and ``-`` becomes a balanced tree of signed terms, and a run of ``*`` a
    balanced product (``/`` is not associative: each one nests), so that a long sum costs no depth.
    """

    def number(self, meta, children):
        return Num(float(children[0]), _col(meta))

    def name(self, meta, children):
        return Name(str(children[0]), _col(meta))

    def call(self, meta, children):
        fname, *args = children
        return Call(str(fname), tuple(a for a in args if a is not None), _col(meta))

    def sum_chain(self, meta, children):
        terms = [(1, children[0])] + [(1 if op.type == "PLUS" else -1, term)
                                      for op, term in zip(children[1::2], children[2::2])]
        tree, _sign = _balanced_sum(terms)  # the first term is positive, and so is its half
        return tree

    def product_chain(self, meta, children):
        run = [children[0]]
        for op, factor in zip(children[1::2], children[2::2]):
            if op.type == "TIMES":
                run.append(factor)
            else:
                left = _balanced_product(run)
                run = [BinOp("/", left, factor, _column(left))]
        return _balanced_product(run)

    def pow(self, meta, children):
        return BinOp("^", children[0], children[-1], _col(meta))

    def neg(self, meta, children):
        return Neg(children[-1], _col(meta))

    def pos(self, meta, children):
        return children[-1]


@functools.lru_cache(maxsize=1)
def _parser() -> lark.Lark:
    return lark.Lark(grammar_text("expr.lark"), parser="lalr", propagate_positions=True,
                     maybe_placeholders=True)


def _check_depth(tree: lark.Tree, text: str, max_depth: int) -> None:
    """Refuse a parse tree nested deeper than ``max_depth``, caret at the first node past it (iterative)."""
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if not isinstance(node, lark.Tree):
            continue
        if depth > max_depth:
            raise SpecSyntaxError(f"the expression is nested more than {max_depth} levels deep", text=text,
                                  column=getattr(node.meta, "column", 1), what="expression")
        stack.extend((child, depth + 1) for child in reversed(node.children))


def _check_tree_depth(tree: Expr, text: str, max_depth: int) -> None:
    """Refuse a tree nested deeper than ``max_depth`` (a long sum counts log2 of its terms; iterative)."""
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > max_depth:
            raise SpecSyntaxError(f"the expression is nested more than {max_depth} levels deep", text=text,
                                  column=node.column or 1, what="expression")
        stack.extend((child, depth + 1) for child in reversed(_children(node)))


def parse_expr(text: str, max_depth: int = MAX_NESTING) -> Expr:
    """Parse ``text`` into a tree; raise :class:`SpecSyntaxError` (``what='expression'``) if malformed.

    Function names and their arity are checked here too, so a tree always denotes a function;
    a tree nested more than ``max_depth`` levels deep is refused.
    """
    if not isinstance(text, str) or not text.strip():
        raise SpecSyntaxError("empty expression", text=str(text or ""), column=1, what="expression")
    try:
        tree = _parser().parse(text)
    except lark.UnexpectedCharacters as exc:
        pos = cast(int, exc.pos_in_stream)  # lark types it by its base class's None; it is set here
        raise SpecSyntaxError(f"unexpected character {text[pos]!r}", text=text,
                              column=exc.column, what="expression") from None
    except lark.UnexpectedEOF:
        raise SpecSyntaxError("unexpected end of the expression", text=text, column=len(text) + 1,
                              what="expression") from None
    except lark.UnexpectedToken as exc:
        if exc.token.type == "$END":
            raise SpecSyntaxError("unexpected end of the expression", text=text, column=len(text) + 1,
                                  what="expression") from None
        column = exc.column if isinstance(exc.column, int) and exc.column > 0 else len(text) + 1
        raise SpecSyntaxError(f"unexpected {str(exc.token)!r}", text=text, column=column,
                              what="expression") from None
    _check_depth(tree, text, max_depth)
    result = _ToTree().transform(tree)
    _check_tree_depth(result, text, max_depth)
    _check_calls(result, text)
    return result


def _children(node: Expr) -> tuple:
    if isinstance(node, BinOp):
        return (node.left, node.right)
    if isinstance(node, Neg):
        return (node.operand,)
    if isinstance(node, Call):
        return node.args
    return ()


def _walk(node: Expr):
    stack = [node]
    while stack:
        current = stack.pop()
        yield current
        stack.extend(reversed(_children(current)))


def _check_calls(tree: Expr, text: str) -> None:
    for node in _walk(tree):
        if not isinstance(node, Call):
            continue
        if node.function not in FUNCTIONS:
            known = ", ".join(sorted(FUNCTIONS))
            raise SpecSyntaxError(f"unknown function {node.function!r} (known: {known})", text=text,
                                  column=node.column, what="expression")
        arity = FUNCTIONS[node.function][0]
        if len(node.args) != arity:
            plural = "s" if arity != 1 else ""
            raise SpecSyntaxError(f"{node.function} takes {arity} argument{plural}, got {len(node.args)}",
                                  text=text, column=node.column, what="expression")


def free_names(tree: Expr) -> dict[str, int]:
    """The names used by ``tree`` other than constants, each with the column of its first use."""
    names: dict[str, int] = {}
    for node in _walk(tree):
        if isinstance(node, Name) and node.id not in CONSTANTS:
            names.setdefault(node.id, node.column)
    return names


def undeclared(tree: Expr, declared) -> list[UndeclaredName]:
    """Names of ``tree`` not in ``declared``, in order of first use."""
    found = [UndeclaredName(n, c) for n, c in free_names(tree).items() if n not in declared]
    return sorted(found, key=lambda u: u.column)


def compile_expr(tree: Expr, env: Mapping[str, object]):
    """The CasADi expression of ``tree`` with names bound by ``env`` (SX, MX or numbers).

    Numbers become ``casadi.DM`` so that constant parts never raise (``1/0`` is ``inf``).
    Raises ``KeyError`` for a name missing from ``env``; callers check names first with
    :func:`undeclared`.
    """
    if isinstance(tree, Num):
        return casadi.DM(tree.value)
    if isinstance(tree, Name):
        if tree.id in env:
            return env[tree.id]
        if tree.id in CONSTANTS:
            return casadi.DM(CONSTANTS[tree.id])
        raise KeyError(tree.id)
    if isinstance(tree, Neg):
        return -compile_expr(tree.operand, env)
    if isinstance(tree, Call):
        function = FUNCTIONS[tree.function][1]
        return function(*(compile_expr(a, env) for a in tree.args))
    left = compile_expr(tree.left, env)
    right = compile_expr(tree.right, env)
    if tree.op == "+":
        return left + right
    if tree.op == "-":
        return left - right
    if tree.op == "*":
        return left * right
    if tree.op == "/":
        return left / right
    return casadi.power(left, right)
