"""Forward-mode automatic differentiation of an expression tree in interval arithmetic.

:func:`evaluate` gives each node of the tree its value interval and one gradient interval per
name it depends on; a name it does not depend on has derivative exactly 0 and no entry, and a
name's derivative with respect to itself is exactly ``[1, 1]``. Sum, product, quotient and chain
rules are applied with interval arithmetic, so the gradient intervals enclose the derivatives at
every point of the box. ``abs``, ``min`` and ``max`` are only Lipschitz; at their kinks they use
Clarke's generalised gradient (``[-1, 1]`` times the argument's gradient; the componentwise hull
of the two arguments' gradients), whose convex hull keeps the mean-value inclusion
``f(b) - f(a) in J (b - a)`` valid. ``atan2`` jumps across its branch cut, where no mean-value
inclusion holds, so its derivatives there are undefined. The derivative of ``sqrt`` (and of
``x^p``, ``p < 1``) at 0 and of ``log`` at 0 are undefined too.

Each gradient entry also records the names it depends on (``d(x^2 + y^2)/dx = 2x`` depends on x
only), which lets :func:`tubeplan.control.enclosure.enclose` subdivide each entry's box along
those names alone.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np

from tubeplan.control.interval import (
    _ONE,
    Interval,
    _atan2_cut,
    _integer_exponent,
    _ipow,
    _result,
    _rpow,
    atan2,
    cos,
    exp,
    fabs,
    fmax,
    fmin,
    log,
    sin,
    sqrt,
    tan,
    tanh,
)
from tubeplan.model.expr import CONSTANTS, BinOp, Call, Expr, Name, Neg, Num

__all__ = ["Dual", "evaluate"]


def _undefined_where(x: Interval, where) -> Interval:
    return _result(x.lo, x.hi, x, undefined=where)


_MINUS_ONE = Interval.point(-1.0)
_HALF = Interval.point(0.5)
_ZERO = Interval.point(0.0)


@dataclass(frozen=True, eq=False)
class Dual:
    """A node's value and gradient over the sub-boxes.

    ``grad`` has one interval per name the value depends on (any other derivative is exactly 0);
    ``gdeps[name]`` are the names that gradient entry depends on. ``why`` / ``grad_why[name]`` say,
    in a few words, why the value / an entry is not finite (None when it is).
    """

    value: Interval
    grad: Mapping[str, Interval]
    gdeps: Mapping[str, frozenset]
    why: Optional[str] = None
    grad_why: Mapping[str, str] = field(default_factory=dict)

    @property
    def deps(self) -> frozenset:
        """The names the value depends on."""
        return frozenset(self.grad)


def _first(reasons, fallback: str) -> str:
    return next((r for r in reasons if r), fallback)


def _why(result: Interval, children, message: str) -> Optional[str]:
    """None when ``result`` is finite; else the first child's reason, or ``message`` (this node's)."""
    if result.all_finite:
        return None
    return _first((c.why for c in children), message)


def _chain(terms, message: str):
    """The gradient ``sum_t coef_t * d(child_t)``; ``coef`` None means exactly 1.

    ``terms`` are ``(coef, coef_deps, coef_why, child)``. Returns ``grad, gdeps, grad_why``.
    """
    names: list[str] = []
    for _, _, _, child in terms:
        names.extend(n for n in child.grad if n not in names)
    grad, gdeps, whys = {}, {}, {}
    for name in names:
        total: Optional[Interval] = None
        deps: set[str] = set()
        reasons: list[Optional[str]] = []
        for coef, coef_deps, coef_why, child in terms:
            g = child.grad.get(name)
            if g is None:
                continue
            part = g if coef is None else coef * g
            total = part if total is None else total + part
            deps |= child.gdeps[name]
            reasons.append(child.grad_why.get(name))
            if coef is not None:
                deps |= coef_deps
                reasons.append(coef_why)
        assert total is not None  # the name comes from some term's gradient
        grad[name], gdeps[name] = total, frozenset(deps)
        if not total.all_finite:
            whys[name] = _first(reasons, message)
    return grad, gdeps, whys


def _node(value: Interval, children, terms, value_message: str, grad_message: str) -> Dual:
    grad, gdeps, whys = _chain(terms, grad_message)
    return Dual(value, grad, gdeps, _why(value, children, value_message), whys)


def _term(coef: Interval, children, coef_message: str, child: Dual):
    """A chain-rule term whose coefficient is computed from the values of ``children``."""
    deps = frozenset().union(*(c.deps for c in children))
    return coef, deps, _why(coef, children, coef_message), child


def _unary(node: Call, a: Dual, value: Interval, coef: Interval, value_message: str,
           coef_message: str) -> Dual:
    where = f" (column {node.column})"
    return _node(value, (a,), [_term(coef, (a,), coef_message + where, a)], value_message + where,
                 f"{node.function} overflows{where}")


def _abs(node: Call, a: Dual) -> Dual:
    """``|a|`` with the Clarke gradient: the sign of ``a``, ``[-1, 1]`` where it may be 0."""
    value = fabs(a.value)
    pos, neg = a.value.lo > 0, a.value.hi < 0
    grad, gdeps, whys = {}, {}, {}
    for name, g in a.grad.items():
        m = np.maximum(np.abs(g.lo), np.abs(g.hi))
        lo = np.where(pos, g.lo, np.where(neg, -g.hi, -m))
        hi = np.where(pos, g.hi, np.where(neg, -g.lo, m))
        grad[name] = _result(lo, hi, g, a.value)
        gdeps[name] = a.gdeps[name] | a.deps
        if not grad[name].all_finite:
            whys[name] = _first((a.grad_why.get(name), a.why), f"abs overflows (column {node.column})")
    return Dual(value, grad, gdeps, _why(value, (a,), f"abs (column {node.column})"), whys)


def _minmax(node: Call, a: Dual, b: Dual) -> Dual:
    """``min``/``max`` with the Clarke gradient: the active argument's, or the hull of both's."""
    is_min = node.function == "min"
    value = fmin(a.value, b.value) if is_min else fmax(a.value, b.value)
    if is_min:
        only_a, only_b = a.value.hi < b.value.lo, b.value.hi < a.value.lo
    else:
        only_a, only_b = a.value.lo > b.value.hi, b.value.lo > a.value.hi
    grad, gdeps, whys = {}, {}, {}
    for name in list(a.grad) + [n for n in b.grad if n not in a.grad]:
        ga, gb = a.grad.get(name, _ZERO), b.grad.get(name, _ZERO)
        lo = np.where(only_a, ga.lo, np.where(only_b, gb.lo, np.minimum(ga.lo, gb.lo)))
        hi = np.where(only_a, ga.hi, np.where(only_b, gb.hi, np.maximum(ga.hi, gb.hi)))
        grad[name] = _result(lo, hi, ga, gb, a.value, b.value)
        gdeps[name] = a.gdeps.get(name, frozenset()) | b.gdeps.get(name, frozenset()) | a.deps | b.deps
        if not grad[name].all_finite:
            whys[name] = _first((a.grad_why.get(name), b.grad_why.get(name), a.why, b.why),
                                f"{node.function} overflows (column {node.column})")
    why = _why(value, (a, b), f"{node.function} (column {node.column})")
    return Dual(value, grad, gdeps, why, whys)


def _atan2(node: Call, y: Dual, x: Dual) -> Dual:
    """``atan2(y, x)``: d = (x dy - y dx) / (x^2 + y^2); undefined at the origin and across the cut."""
    where = f" (column {node.column})"
    value = atan2(y.value, x.value)
    whole = _atan2_cut(y.value, x.value)
    r2 = _ipow(x.value, 2) + _ipow(y.value, 2)
    coef_y = _undefined_where(x.value / r2, whole)
    coef_x = _undefined_where(-(y.value / r2), whole)
    message = "atan2 at the origin or across its branch cut (x < 0, y = 0)" + where
    terms = [_term(coef_y, (y, x), message, y), _term(coef_x, (y, x), message, x)]
    return _node(value, (y, x), terms, "atan2" + where, "atan2 overflows" + where)


def _call(node: Call, env) -> Dual:
    args = [_ad(a, env) for a in node.args]
    name = node.function
    if name == "abs":
        return _abs(node, args[0])
    if name in ("min", "max"):
        return _minmax(node, args[0], args[1])
    if name == "atan2":
        return _atan2(node, args[0], args[1])
    a = args[0]
    x = a.value
    if name == "exp":
        v = exp(x)
        return _unary(node, a, v, v, "exp overflows", "exp overflows")
    if name == "log":
        return _unary(node, a, log(x), _ONE / x, "log of an interval reaching 0 or below",
                      "log'(x) = 1/x is unbounded: x reaches 0")
    if name == "sqrt":
        v = sqrt(x)
        return _unary(node, a, v, _HALF / v, "sqrt of an interval reaching below 0",
                      "sqrt'(x) = 1/(2 sqrt(x)) is unbounded: x reaches 0")
    if name == "sin":
        return _unary(node, a, sin(x), cos(x), "sin", "sin' = cos")
    if name == "cos":
        return _unary(node, a, cos(x), -sin(x), "cos", "cos' = -sin")
    if name == "tan":
        v = tan(x)
        return _unary(node, a, v, _ONE + _ipow(v, 2), "tan of an interval that may reach a pole",
                      "tan' = 1 + tan^2 at a pole")
    if name == "tanh":
        v = tanh(x)
        s = _ONE - _ipow(v, 2)  # sech^2, in (0, 1]
        coef = _result(np.maximum(s.lo, 0.0), np.minimum(s.hi, 1.0), s)
        return _unary(node, a, v, coef, "tanh", "tanh'")
    raise ValueError(f"unknown function {name!r}")


def _power(node: BinOp, a: Dual, b: Dual) -> Dual:
    where = f" (column {node.column})"
    x = a.value
    if not b.grad:  # a constant exponent
        e = b.value
        k = _integer_exponent(e)
        if k == 1:
            return a
        if k == 0:
            value = _ipow(x, 0)
            return Dual(value, {}, {}, _why(value, (a,), "x^0" + where))
        if k is not None:
            value = _ipow(x, k)
            coef = Interval.point(float(k)) * _ipow(x, k - 1)
            message = ("negative power of an interval containing 0" if k < 0
                       else "integer power overflows")
        else:
            value = _rpow(x, e)
            coef = e * _rpow(x, e - _ONE)
            message = "non-integer power of an interval reaching below 0 (or 0, exponent < 0)"
        derivative = "derivative of x^p unbounded at x = 0 (p < 1)"
        return _node(value, (a, b), [_term(coef, (a, b), derivative + where, a)], message + where,
                     "power overflows" + where)
    value = _rpow(x, b.value)
    message = "x^y with x reaching 0 or below" + where
    terms = [_term(b.value * _rpow(x, b.value - _ONE), (a, b), message, a),
             _term(value * log(x), (a, b), message, b)]
    return _node(value, (a, b), terms, message, "power overflows" + where)


def _ad(node: Expr, env: Mapping[str, Interval]) -> Dual:
    if isinstance(node, Num):
        return Dual(Interval.point(node.value), {}, {})
    if isinstance(node, Name):
        if node.id in env:
            return Dual(env[node.id], {node.id: _ONE}, {node.id: frozenset()},
                        _why(env[node.id], (), f"{node.id} is unbounded"))
        if node.id in CONSTANTS:
            return Dual(Interval.point(CONSTANTS[node.id]), {}, {})
        raise KeyError(node.id)
    if isinstance(node, Neg):
        a = _ad(node.operand, env)
        return Dual(-a.value, {n: -g for n, g in a.grad.items()}, a.gdeps, a.why, a.grad_why)
    if isinstance(node, Call):
        return _call(node, env)
    a, b = _ad(node.left, env), _ad(node.right, env)
    where = f" (column {node.column})"
    if node.op == "+":
        return _node(a.value + b.value, (a, b), [(None, frozenset(), None, a),
                                                 (None, frozenset(), None, b)],
                     "sum overflows" + where, "sum overflows" + where)
    if node.op == "-":
        return _node(a.value - b.value, (a, b), [(None, frozenset(), None, a),
                                                 (_MINUS_ONE, frozenset(), None, b)],
                     "difference overflows" + where, "difference overflows" + where)
    if node.op == "*":
        terms = [_term(b.value, (b,), "product overflows" + where, a),
                 _term(a.value, (a,), "product overflows" + where, b)]
        return _node(a.value * b.value, (a, b), terms, "product overflows" + where,
                     "product overflows" + where)
    if node.op == "/":
        message = "division by an interval containing 0" + where
        value = a.value / b.value
        inverse = _ONE / b.value
        terms = [_term(inverse, (b,), message, a), _term(-(value * inverse), (a, b), message, b)]
        return _node(value, (a, b), terms, message, "quotient overflows" + where)
    if node.op == "^":
        return _power(node, a, b)
    raise ValueError(f"unknown operator {node.op!r}")


def evaluate(tree: Expr, env: Mapping[str, Interval]) -> Dual:
    """The value and gradient intervals of ``tree`` with each name bound to an :class:`Interval`.

    Gradients are with respect to the names of ``env``; ``pi`` is the double ``math.pi`` unless
    bound. Raises ``KeyError`` for a name neither bound nor a constant.
    """
    with np.errstate(all="ignore"):
        return _ad(tree, env)

