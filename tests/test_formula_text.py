"""A formula shows itself in the tool's own MITL syntax: ``str`` is text that parses back to an equal
formula, ``repr`` the ``mitl.parse(...)`` call that gives it (docs/mitl.md)."""
from __future__ import annotations

import re
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given, settings
from test_mitl import formulas as mitl_formulas

from tubeplan.model import mitl
from tubeplan.model.mitl import (
    And,
    Eventually,
    Interval,
    Prop,
    parse,
)

DOCS = Path(__file__).resolve().parent.parent / "docs"

#: random formulas: the strategy of the printer's round-trip test
formulas = mitl_formulas


@settings(max_examples=400, deadline=None)
@given(formulas)
def test_str_is_text_that_parses_back_to_the_same_formula(f):
    text = str(f)
    assert parse(text) == f
    assert str(parse(text)) == text
    assert f"{f}" == text == mitl.format_formula(f)


@settings(max_examples=200, deadline=None)
@given(formulas)
def test_repr_is_the_parse_call_that_gives_the_formula(f):
    shown = repr(f)
    assert shown == f"mitl.parse({str(f)!r})"
    assert eval(shown, {"mitl": mitl}) == f


def cookbook_formulas():
    text = (DOCS / "mitl.md").read_text(encoding="utf-8")
    section = text[text.index("## Cookbook"):text.index("## Pitfalls")]
    return re.findall(r"^\| [^|]+ \| `([^`]+)` \|", section, flags=re.M)


def test_the_cookbook_has_formulas_to_check():
    assert len(cookbook_formulas()) >= 10


@pytest.mark.parametrize("text", cookbook_formulas())
def test_every_cookbook_formula_prints_as_itself(text):
    # the cookbook writes each formula the way the tool prints it
    f = parse(text)
    assert str(f) == text
    assert parse(str(f)) == f


@pytest.mark.parametrize("text, shown", [
    ("always (req implies eventually[0,4] srv)", "G (req -> F[0,4] srv)"),
    ("□ (req → ◇[0,4] srv)", "G (req -> F[0,4] srv)"),
    ("not mud until[4,10] goal", "!mud U[4,10] goal"),
    ("F[0,inf) a", "F a"),
    ("G[2,2) p", "G[2,2) p"),
    ("(a & b) & c", "a & b & c"),
    ("a & (b & c)", "a & (b & c)"),
    ("a -> b -> c", "a -> b -> c"),
    ("(a -> b) -> c", "(a -> b) -> c"),
    ("F[0.50,1.250] a", "F[0.5,1.25] a"),
])
def test_other_spellings_print_in_the_one_ascii_syntax(text, shown):
    assert str(parse(text)) == shown
    assert repr(parse(text)) == f"mitl.parse({shown!r})"


def test_a_formula_no_text_expresses_is_shown_field_by_field():
    third = Eventually(Interval(Fraction(1, 3), Fraction(1)), Prop("a"))
    for shown in (str(third), repr(third)):
        assert shown.startswith("Eventually(interval=Interval(lo=Fraction(1, 3)")
        assert shown.endswith("arg=mitl.parse('a'))")
    assert str(Prop("until")) == repr(Prop("until")) == "Prop(name='until')"
    # a printable part of an unprintable formula is shown as text
    assert "right=mitl.parse('G !obs')" in repr(And(third, parse("G !obs")))


def test_containers_and_messages_show_formula_text():
    from tubeplan.logic.evaluator import Verdict

    f = parse("F[0,4] goal")
    assert str([f, f.arg]) == "[mitl.parse('F[0,4] goal'), mitl.parse('goal')]"
    assert "failing=mitl.parse('F[0,4] goal')" in repr(Verdict(False, f, "no position"))

