"""MITL parser and printer (docs/mitl.md): spellings, precedence, intervals, errors, round trips."""
from __future__ import annotations

from fractions import Fraction

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeplan.core.errors import SpecSyntaxError
from tubeplan.model.mitl import (
    UNBOUNDED,
    Always,
    And,
    Const,
    Eventually,
    Iff,
    Implies,
    Interval,
    Next,
    Not,
    Or,
    Prop,
    Until,
    conjuncts,
    format_formula,
    format_interval,
    format_number,
    parse,
    propositions,
)

p, q, r, s = Prop("p"), Prop("q"), Prop("r"), Prop("s")
F = Fraction


def iv(lo, hi, lo_closed=True, hi_closed=True):
    return Interval(F(lo), None if hi is None else F(hi), lo_closed, hi_closed)


# ---------------------------------------------------------------------------------------------
# spellings


@pytest.mark.parametrize(
    "text, expected",
    [
        ("p", p),
        ("goal_1", Prop("goal_1")),
        ("_x9", Prop("_x9")),
        ("true", Const(True)),
        ("false", Const(False)),
        ("!p", Not(p)),
        ("not p", Not(p)),
        ("¬p", Not(p)),
        ("p & q", And(p, q)),
        ("p and q", And(p, q)),
        ("p ∧ q", And(p, q)),
        ("p | q", Or(p, q)),
        ("p or q", Or(p, q)),
        ("p ∨ q", Or(p, q)),
        ("p -> q", Implies(p, q)),
        ("p implies q", Implies(p, q)),
        ("p → q", Implies(p, q)),
        ("p <-> q", Iff(p, q)),
        ("p ↔ q", Iff(p, q)),
        ("X p", Next(UNBOUNDED, p)),
        ("next p", Next(UNBOUNDED, p)),
        ("○p", Next(UNBOUNDED, p)),
        ("F p", Eventually(UNBOUNDED, p)),
        ("eventually p", Eventually(UNBOUNDED, p)),
        ("◇p", Eventually(UNBOUNDED, p)),
        ("G p", Always(UNBOUNDED, p)),
        ("always p", Always(UNBOUNDED, p)),
        ("□p", Always(UNBOUNDED, p)),
        ("p U q", Until(UNBOUNDED, p, q)),
        ("p until q", Until(UNBOUNDED, p, q)),
        ("p 𝒰 q", Until(UNBOUNDED, p, q)),
        ("next[1,2] p", Next(iv(1, 2), p)),
        ("eventually[1,2] p", Eventually(iv(1, 2), p)),
        ("always[1,2] p", Always(iv(1, 2), p)),
        ("p until[1,2] q", Until(iv(1, 2), p, q)),
        ("◇[1,2] p", Eventually(iv(1, 2), p)),
        ("p 𝒰[1,∞) q", Until(iv(1, None), p, q)),
    ],
)
def test_every_spelling(text, expected):
    assert parse(text) == expected


def test_uppercase_operators_need_no_space_and_words_are_whole_words():
    assert parse("Fp") == Eventually(UNBOUNDED, p)
    assert parse("F[1,2]p") == Eventually(iv(1, 2), p)
    assert parse("pUq") == Until(UNBOUNDED, p, q)
    assert parse("GFp") == Always(UNBOUNDED, Eventually(UNBOUNDED, p))
    assert parse("!!p") == Not(Not(p))
    assert parse("Goal") == Always(UNBOUNDED, Prop("oal"))  # the price of glue-free operators
    # a word keyword glued to a proposition is one proposition
    assert parse("notp") == Prop("notp")
    assert parse("android | orbit") == Or(Prop("android"), Prop("orbit"))
    assert parse("infinity") == Prop("infinity")
    with pytest.raises(SpecSyntaxError):
        parse("p andq")


@pytest.mark.parametrize("keyword", ["true", "false", "not", "and", "or", "implies", "next", "eventually", "always", "until", "inf"])
def test_keywords_are_not_propositions(keyword):
    text = f"F {keyword} & q"
    if keyword in ("true", "false"):
        assert parse(text) == And(Eventually(UNBOUNDED, Const(keyword == "true")), q)
    else:
        with pytest.raises(SpecSyntaxError):
            parse(text)


# ---------------------------------------------------------------------------------------------
# precedence and associativity


@pytest.mark.parametrize(
    "text, expected",
    [
        ("p & q | r", Or(And(p, q), r)),
        ("p | q & r", Or(p, And(q, r))),
        ("p & q & r", And(And(p, q), r)),
        ("p | q | r", Or(Or(p, q), r)),
        ("p -> q -> r", Implies(p, Implies(q, r))),
        ("p <-> q <-> r", Iff(Iff(p, q), r)),
        ("p U q U r", Until(UNBOUNDED, p, Until(UNBOUNDED, q, r))),
        ("p U q & r", And(Until(UNBOUNDED, p, q), r)),
        ("p & q U r", And(p, Until(UNBOUNDED, q, r))),
        ("!p U q", Until(UNBOUNDED, Not(p), q)),
        ("F p U q", Until(UNBOUNDED, Eventually(UNBOUNDED, p), q)),
        ("p U F q", Until(UNBOUNDED, p, Eventually(UNBOUNDED, q))),
        ("!p & q", And(Not(p), q)),
        ("!(p & q)", Not(And(p, q))),
        ("G !p -> F q", Implies(Always(UNBOUNDED, Not(p)), Eventually(UNBOUNDED, q))),
        ("p | q -> r", Implies(Or(p, q), r)),
        ("p -> q <-> r", Iff(Implies(p, q), r)),
        ("p <-> q -> r", Iff(p, Implies(q, r))),
        ("(p -> q) -> r", Implies(Implies(p, q), r)),
        ("p U (q U r)", Until(UNBOUNDED, p, Until(UNBOUNDED, q, r))),
        ("(p U q) U r", Until(UNBOUNDED, Until(UNBOUNDED, p, q), r)),
        ("X F G p", Next(UNBOUNDED, Eventually(UNBOUNDED, Always(UNBOUNDED, p)))),
        ("((p))", p),
    ],
)
def test_precedence_and_associativity(text, expected):
    assert parse(text) == expected


def test_the_papers_specification():
    f = parse("G[0,inf) !obs & F[6,12] goal1 & F[20,30] goal2")
    assert f == And(
        And(Always(UNBOUNDED, Not(Prop("obs"))), Eventually(iv(6, 12), Prop("goal1"))),
        Eventually(iv(20, 30), Prop("goal2")),
    )
    assert [format_formula(c) for c in conjuncts(f)] == ["G !obs", "F[6,12] goal1", "F[20,30] goal2"]
    assert propositions(f) == {"obs", "goal1", "goal2"}


# ---------------------------------------------------------------------------------------------
# intervals


@pytest.mark.parametrize(
    "text, expected",
    [
        ("F[1,2] p", iv(1, 2, True, True)),
        ("F[1,2) p", iv(1, 2, True, False)),
        ("F(1,2] p", iv(1, 2, False, True)),
        ("F(1,2) p", iv(1, 2, False, False)),
        ("F[0.5,2.25] p", iv("0.5", "2.25")),
        ("F[ 1 , 2 ] p", iv(1, 2)),
        ("F[3,3] p", iv(3, 3)),
        ("F[0,inf) p", UNBOUNDED),
        ("F[0,inf] p", UNBOUNDED),
        ("F[0,∞) p", UNBOUNDED),
        ("F[2,inf) p", iv(2, None, True, False)),
        ("F(2,inf] p", iv(2, None, False, False)),
        ("F(2,∞) p", iv(2, None, False, False)),
        ("F[0.1,0.30] p", iv("0.1", "0.3")),
    ],
)
def test_intervals(text, expected):
    got = parse(text).interval
    assert got == expected
    assert type(got.lo) is Fraction and (got.hi is None or type(got.hi) is Fraction)


def test_decimals_are_exact():
    i = parse("F[0.1,0.3] p").interval
    assert i.lo == Fraction(1, 10) and i.hi == Fraction(3, 10)


# ---------------------------------------------------------------------------------------------
# errors: message and exact column


@pytest.mark.parametrize(
    "text, column, message",
    [
        ("p &", 4, "expected a formula after '&'"),
        ("G !obs & ", 9, "expected a formula after '&'"),
        ("p & ) q", 5, "expected a formula after '&', got ')'"),
        ("F[5,2] p", 2, "bad interval [5,2]: the lower bound exceeds the upper bound"),
        ("p & F(7.5,7] q", 6, "bad interval (7.5,7]: the lower bound exceeds the upper bound"),
        ("p # q", 3, "unknown character '#'"),
        ("p & q$", 6, "unknown character '$'"),
        ("p & Q", 5, "unknown character 'Q'"),
        ("(p & q", 7, "unbalanced '(' at column 1: expected ')' before the end of the formula"),
        ("G (p & (q | r)", 15, "unbalanced '(' at column 3: expected ')' before the end of the formula"),
        ("p & q)", 6, "unbalanced ')': no '(' to close"),
        ("p q", 3, "expected an operator or the end of the formula after 'p', got 'q'"),
        ("(p q)", 4, "expected an operator or ')' after 'p', got 'q'"),
        ("F[1 2] p", 5, "expected ',' between the interval's bounds, got '2'"),
        ("F[1,2 p", 7, "expected ']' or ')' to close the interval, got 'p'"),
        ("F[1,x] p", 5, "expected a number or 'inf' as the interval's upper bound, got 'x'"),
        ("F[-1,2] p", 3, "interval bounds must be non-negative numbers"),
        ("F[inf,2] p", 3, "expected a number in the interval after '[', got 'inf'"),
        ("p <- q", 3, "unknown token starting with '<' (implication is '->', equivalence '<->')"),
        ("inf", 1, "expected a formula, got 'inf'"),
        ("", 1, "the formula is empty"),
    ],
)
def test_syntax_errors(text, column, message):
    with pytest.raises(SpecSyntaxError) as info:
        parse(text)
    err = info.value
    assert err.message == message
    assert err.column == column
    caret_line = str(err).splitlines()[-1]
    assert caret_line.index("^") - 2 == column - 1  # the caret sits under the column
    assert str(err).splitlines()[-2] == f"  {text}"


def test_a_bound_too_long_for_python_is_a_syntax_error():
    with pytest.raises(SpecSyntaxError) as info:
        parse("F[0," + "9" * 5000 + "] p")
    assert (info.value.column, info.value.message) == (5, "interval bound of 5000 digits is out of range")


def test_syntax_error_is_an_input_error():
    from tubeplan.core.errors import InputError

    with pytest.raises(InputError):
        parse("F[")


# ---------------------------------------------------------------------------------------------
# printing


@pytest.mark.parametrize(
    "x, text",
    [(F(0), "0"), (F(12), "12"), (F(3, 2), "1.5"), (F(1, 10), "0.1"), (F(1, 8), "0.125"), (F(2501, 100), "25.01")],
)
def test_format_number(x, text):
    assert format_number(x) == text
    assert Fraction(text) == x


def test_format_number_refuses_non_decimals():
    with pytest.raises(ValueError, match="no exact decimal"):
        format_number(F(1, 3))


@pytest.mark.parametrize(
    "f",
    [
        Prop("and"),
        Prop("inf"),
        Prop("Goal"),
        Prop("go-al"),
        Prop(""),
        Eventually(Interval(F(2), F(1)), p),
        Eventually(Interval(F(-1), F(1)), p),
        Always(Interval(F(0), F(1, 3)), p),
    ],
)
def test_printing_refuses_what_no_text_expresses(f):
    with pytest.raises(ValueError):
        format_formula(f)


def test_format_interval():
    assert format_interval(UNBOUNDED) == ""
    assert format_interval(iv(1, None, False)) == "(1,inf)"
    assert format_interval(iv("0.5", 2, True, False)) == "[0.5,2)"


@pytest.mark.parametrize(
    "text, printed",
    [
        ("G[0,inf) !obs & F[6,12] goal1 & F[20,30] goal2", "G !obs & F[6,12] goal1 & F[20,30] goal2"),
        ("(p & q) & r", "p & q & r"),
        ("p & (q & r)", "p & (q & r)"),
        ("(p -> q) -> r", "(p -> q) -> r"),
        ("p -> (q -> r)", "p -> q -> r"),
        ("(p U q) U r", "(p U q) U r"),
        ("not (p or q)", "!(p | q)"),
        ("F (p U[1,2) q)", "F (p U[1,2) q)"),
        ("◇[0,∞] ¬p", "F !p"),
    ],
)
def test_printing_uses_fewest_parentheses(text, printed):
    assert format_formula(parse(text)) == printed


# ---------------------------------------------------------------------------------------------
# round trip: every AST with decimal bounds prints to text that parses back to it

_decimals = st.builds(lambda n, k: Fraction(n, 10**k), st.integers(0, 400), st.integers(0, 2))


@st.composite
def intervals(draw):
    lo = draw(_decimals)
    if draw(st.booleans()):
        return Interval(lo, None, draw(st.booleans()), False)
    hi = lo + draw(_decimals)
    return Interval(lo, hi, draw(st.booleans()), draw(st.booleans()))


atoms = st.one_of(
    st.sampled_from(["p", "q", "goal1", "obs", "_x", "a_b9"]).map(Prop),
    st.booleans().map(Const),
)
formulas = st.recursive(
    atoms,
    lambda sub: st.one_of(
        sub.map(Not),
        st.builds(And, sub, sub),
        st.builds(Or, sub, sub),
        st.builds(Implies, sub, sub),
        st.builds(Iff, sub, sub),
        st.builds(Next, intervals(), sub),
        st.builds(Eventually, intervals(), sub),
        st.builds(Always, intervals(), sub),
        st.builds(Until, intervals(), sub, sub),
    ),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(formulas)
def test_print_parse_round_trip(f):
    text = format_formula(f)
    assert parse(text) == f
    assert format_formula(parse(text)) == text


_WORDS = ["TRUE", "FALSE", "INF", "IMPLIES", "OR", "AND", "NOT", "NEXT", "EVENTUALLY", "ALWAYS", "UNTIL"]


@pytest.mark.slow  # from_lark needs a few seconds per example on this grammar
@settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.data())
def test_text_generated_from_the_grammar_parses_and_round_trips(data):
    from hypothesis.extra.lark import from_lark

    from tubeplan.model.mitlgrammar import lark_parser

    # from_lark may glue words together ("notp" is one proposition), so words get spaces
    words = {name: st.just(f" {name.lower()} ") for name in _WORDS}
    words["PROP"] = st.sampled_from(["p", "q", "goal1", "_", "x_9"]).map(lambda w: f" {w} ")
    text = data.draw(from_lark(lark_parser(), start="start", explicit=words))
    try:
        f = parse(text)
    except SpecSyntaxError as err:
        # the grammar cannot express 0 <= a <= b; nothing else may fail
        assert err.message.startswith("bad interval"), (text, str(err))
        return
    assert parse(format_formula(f)) == f


def test_grammar_ships_with_the_package():
    from tubeplan.core.resources import grammar_text

    assert "PROP" in grammar_text("mitl.lark")
