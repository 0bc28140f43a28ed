"""The public API: every function of ``tubeplan.__all__`` documents each of its parameters and
what it returns (numpydoc sections), and the examples in the package's docstrings run."""
from __future__ import annotations

import doctest
import importlib
import inspect
import pkgutil
import re

import pytest

import tubeplan

FUNCTIONS = [name for name in tubeplan.__all__ if inspect.isfunction(getattr(tubeplan, name, None))]


def sections(doc: str) -> dict:
    """numpydoc sections of ``doc``: title -> the lines under its underline."""
    lines = inspect.cleandoc(doc).splitlines()
    out, title = {}, None
    for i, line in enumerate(lines):
        if i + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[i + 1].strip()) and line.strip():
            title = line.strip()
            out[title] = []
        elif title is not None and not re.fullmatch(r"-{3,}", line.strip()):
            out[title].append(line)
    return out


def documented_parameters(lines: list) -> set:
    names = set()
    for line in lines:
        match = re.match(r"^([A-Za-z_][A-Za-z0-9_]*(?:\s*,\s*[A-Za-z_][A-Za-z0-9_]*)*)\s*:", line)
        if match and not line.startswith(" "):
            names.update(n.strip() for n in match.group(1).split(","))
    return names


def test_the_api_is_the_pipeline():
    assert FUNCTIONS == ["load_mission", "load_team_mission", "check_mission", "abstract_mission", "synthesize", "execute_run", "evaluate"]


@pytest.mark.parametrize("name", FUNCTIONS)
def test_every_parameter_is_documented(name):
    fn = getattr(tubeplan, name)
    found = sections(fn.__doc__ or "")
    params = [p for p in inspect.signature(fn).parameters if p not in ("self", "cls")]
    missing = set(params) - documented_parameters(found.get("Parameters", []))
    assert not missing, f"{name}: undocumented parameters {sorted(missing)}"
    assert found.get("Returns"), f"{name}: no Returns section"


@pytest.mark.parametrize("name", FUNCTIONS)
def test_a_parameter_takes_one_kind_of_value(name):
    """No parameter of the API accepts 'a formula or its text': text is parsed by the caller."""
    hints = inspect.signature(getattr(tubeplan, name)).parameters
    for p in hints.values():
        annotation = str(p.annotation)
        assert not ("Formula" in annotation and "str" in annotation), (name, p.name, annotation)


def test_the_docstring_test_fails_on_an_undocumented_parameter():
    def f(a, b):
        """Do.

        Parameters
        ----------
        a : int
            A.

        Returns
        -------
        int
        """
    documented = documented_parameters(sections(f.__doc__)["Parameters"])
    assert documented == {"a"} and set(inspect.signature(f).parameters) - documented == {"b"}


def test_the_docstring_examples_run():
    attempted = 0
    for info in pkgutil.walk_packages(tubeplan.__path__, "tubeplan."):
        if info.name.rsplit(".", 1)[-1].startswith("_"):
            continue
        module = importlib.import_module(info.name)
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        assert result.failed == 0, f"{info.name}: {result.failed} failing example(s)"
        attempted += result.attempted
    assert attempted >= 5
