"""Arithmetic expressions of mission files, parsed by lark and compiled to CasADi (docs/mission.md).

The grammar ``grammar/expr.lark`` gives ``+ - * / ^ **``, unary minus, parentheses, numbers, the
functions of :data:`FUNCTIONS`, the constant ``pi`` and names. ``^`` and ``**`` are right-associative
and bind tighter than unary minus (``-x^2 == -(x^2)``). An expression is nested at most
:data:`~tubeplan.limits.MAX_NESTING` levels deep (``a + b + c`` nests one level per ``+``), so
that compiling it stays within Python's recursion limit. Parsing yields a small frozen tree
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

from tubeplan.errors import SpecSyntaxError
from tubeplan.limits import MAX_NESTING
from tubeplan.resources import grammar_text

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


def _binop(op: str) -> Callable[[Any, Any, list], BinOp]:
    """The transformer method building a :class:`BinOp` of ``op`` (its operands are the first and last child)."""

    def method(self, meta, children: list) -> BinOp:
        left, right = children[0], children[-1]
        return BinOp(op, left, right, _col(meta))

    return method


@lark.v_args(meta=True)
class _ToTree(lark.Transformer):
    """Builds the frozen tree, keeping the 1-based column of every node for error messages."""

    def number(self, meta, children):
        return Num(float(children[0]), _col(meta))

    def name(self, meta, children):
        return Name(str(children[0]), _col(meta))

    def call(self, meta, children):
        fname, *args = children
        return Call(str(fname), tuple(a for a in args if a is not None), _col(meta))

    add = _binop("+")
    sub = _binop("-")
    mul = _binop("*")
    div = _binop("/")
    pow = _binop("^")

    def neg(self, meta, children):
        return Neg(children[0], _col(meta))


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
