"""The MITL grammar's parse trees: the lark parser, their size and depth limits, and the wording of syntax errors.

:func:`tubeplan.model.mitl.parse` reads a formula with :func:`lark_parser` (``grammar/mitl.lark``),
refuses a tree past the limits with :func:`check_shape` before any recursion on it, and turns
lark's exceptions into a :class:`~tubeplan.core.errors.SpecSyntaxError` in plain words, with the
column of the caret, with :func:`syntax_error`.
"""
from __future__ import annotations

import functools
from typing import cast

from lark import Lark, Tree
from lark.exceptions import LarkError, UnexpectedCharacters, UnexpectedToken

from tubeplan.core.errors import SpecSyntaxError

__all__ = ["lark_parser", "chain_height", "check_shape", "syntax_error", "line_of"]


@functools.lru_cache(maxsize=2)
def lark_parser(qualified: bool = False):
    """The lark parser of ``grammar/mitl.lark`` (built once; lark parsers are reentrant).

    ``qualified``: the grammar of a team formula, extended by ``grammar/mitl-team.lark`` with
    qualified propositions ``robot.label``.
    """
    from tubeplan.core.resources import grammar_text

    text = grammar_text("mitl.lark") + (grammar_text("mitl-team.lark") if qualified else "")
    return Lark(text, parser="lalr", lexer="basic", propagate_positions=True)


def chain_height(count: int) -> int:
    """How many levels a chain of ``count`` operands of ``&`` (or ``|``) nests: ceil(log2 count)."""
    return max(count - 1, 0).bit_length()


# the rules of grammar/mitl.lark that build a formula node (the others build intervals)
_FORMULA_RULES = frozenset(["prop", "qualified_prop", "true", "false", "not_op", "and_op", "or_op", "implies_op",
                            "iff_op", "next_op", "eventually_op", "always_op", "until_op"])


def check_shape(text: str, tree, max_size: int, max_depth: int) -> None:
    """Refuse a parse tree of more than ``max_size`` formula nodes or nested deeper than ``max_depth``.

    The walk is iterative and in reading order, so the caret points at the first subformula past
    the limit; the recursive algorithms on the AST only ever see formulas within both limits.
    """
    size = 0
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if not isinstance(node, Tree) or node.data not in _FORMULA_RULES:
            continue
        formulas = [c for c in node.children if isinstance(c, Tree) and c.data in _FORMULA_RULES]
        chain = node.data in ("and_op", "or_op")
        size += len(formulas) - 1 if chain else 1
        message = None
        if depth > max_depth:
            message = f"the formula is nested more than {max_depth} levels deep"
        elif size > max_size:
            message = (f"the formula has more than {max_size} operators and propositions "
                       f"(raise the limit with `max_formula_size`)")
        if message:
            line, column = getattr(node.meta, "line", 1), getattr(node.meta, "column", 1)
            raise SpecSyntaxError(message, text=line_of(text, line), column=column)
        step = chain_height(len(formulas)) if chain else 1
        stack.extend((child, depth + step) for child in reversed(node.children))


# Terminals (by their text) that may start a formula, for the wording of syntax errors.
_FORMULA_START = frozenset(
    ["(", "true", "false", "!", "¬", "not", "X", "○", "next", "F", "◇", "eventually", "G", "□", "always"]
)


def _terminal_texts(names, qualified: bool) -> set:
    """What the user would type for each expected terminal name (a qualified proposition is a ``PROP``)."""
    by_name = {t.name: t for t in lark_parser(qualified).terminals}
    out = set()
    for name in names:
        if name == "$END":
            out.add("$END")
        elif name in ("PROP", "NUMBER"):
            out.add(name)
        elif name == "QPROP":
            out.add("PROP")
        elif name in by_name:
            out.add(by_name[name].pattern.value)
    return out


def _tokens_before(text: str, pos: int, qualified: bool) -> list:
    """The tokens of ``text[:pos]`` (as far as they lex)."""
    out = []
    try:
        for tok in lark_parser(qualified).lex(text[:pos]):
            out.append(tok)
    except LarkError:
        pass
    return out


def _open_parens(tokens) -> list:
    """The formula parentheses left open by ``tokens`` (interval brackets excluded).

    An interval opens with a "(" followed by a number and closes with a ")" after a number or
    ``inf``; a formula parenthesis never does either.
    """
    stack = []
    for k, tok in enumerate(tokens):
        nxt = tokens[k + 1].type if k + 1 < len(tokens) else None
        prev = tokens[k - 1] if k > 0 else None
        if tok == "(" and nxt != "NUMBER":
            stack.append(tok)
        elif tok == ")" and not (prev is not None and (prev.type == "NUMBER" or prev in ("inf", "∞"))):
            if stack:
                stack.pop()
    return stack


def line_of(text: str, line: int) -> str:
    """Line ``line`` of ``text`` (counted from 1, clamped to the lines there are)."""
    lines = text.splitlines() or [""]
    return lines[min(max(line, 1), len(lines)) - 1]


def syntax_error(text: str, exc, qualified: bool = False) -> SpecSyntaxError:
    """A plain-worded :class:`SpecSyntaxError` from lark's UnexpectedInput (``qualified``: of a team formula)."""
    if isinstance(exc, UnexpectedCharacters):
        pos = cast(int, exc.pos_in_stream)  # lark types it by its base class's None; it is set here
        char = text[pos]
        before = _tokens_before(text, pos, qualified)
        if char == "-" and before and before[-1] in ("[", "(", ","):
            message = "interval bounds must be non-negative numbers"
        elif char in "<-":
            message = f"unknown token starting with {char!r} (implication is '->', equivalence '<->')"
        else:
            message = f"unknown character {char!r}"
        return SpecSyntaxError(message, text=line_of(text, exc.line), column=exc.column)

    if not isinstance(exc, UnexpectedToken):  # the LALR parser raises nothing else
        raise TypeError(f"unexpected lark error {exc!r}")
    tok = exc.token
    at_end = tok.type == "$END"
    if at_end:
        stripped = text.rstrip()
        pos = len(stripped)
        line = stripped.count("\n") + 1
        column = len(line_of(stripped, line)) + 1
        got = "the end of the formula"
    else:
        pos, line, column = tok.start_pos, tok.line, tok.column
        got = repr(str(tok))
    expected = _terminal_texts(exc.expected, qualified)
    before = _tokens_before(text, pos, qualified)
    after = f" after {str(before[-1])!r}" if before else ""
    open_parens = _open_parens(before)
    if expected & (_FORMULA_START | {"PROP"}):
        message = f"expected a formula{after}"
        if not at_end:
            message += f", got {got}"
    elif expected == {"NUMBER"}:
        message = f"expected a number in the interval{after}, got {got}"
    elif expected == {","}:
        message = f"expected ',' between the interval's bounds, got {got}"
    elif "NUMBER" in expected:
        message = f"expected a number or 'inf' as the interval's upper bound, got {got}"
    elif expected <= {"]", ")"}:
        message = f"expected ']' or ')' to close the interval, got {got}"
    elif not at_end and str(tok) == ")" and not open_parens:
        message = "unbalanced ')': no '(' to close"
    elif at_end and open_parens:
        message = f"unbalanced '(' at column {open_parens[-1].column}: expected ')' before the end of the formula"
    elif open_parens:
        message = f"expected an operator or ')'{after}, got {got}"
    else:
        message = f"expected an operator or the end of the formula{after}, got {got}"
    return SpecSyntaxError(message, text=line_of(text, line), column=column)
