"""The installed package carries its grammars, schemas, example missions and its command line."""
from __future__ import annotations

import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

import tubeplan

REPO = Path(__file__).resolve().parent.parent
FROM_SOURCE = Path(tubeplan.__file__).resolve().parent == REPO / "tubeplan"


@pytest.mark.skipif(FROM_SOURCE, reason="tubeplan is imported from the source tree (editable install)")
@pytest.mark.parametrize("name", ["mitl.lark", "expr.lark"])
def test_installed_package_ships_the_grammars(name):
    packaged = resources.files("tubeplan").joinpath("grammar", name)
    assert packaged.is_file()
    assert packaged.read_text(encoding="utf-8") == (REPO / "grammar" / name).read_text(encoding="utf-8")


@pytest.mark.skipif(FROM_SOURCE, reason="tubeplan is imported from the source tree (editable install)")
@pytest.mark.parametrize("name", ["mission", "wts", "run", "report"])
def test_installed_package_ships_the_schemas(name):
    packaged = resources.files("tubeplan.model").joinpath("schemas", f"{name}.schema.json")
    assert packaged.is_file()
    assert packaged.read_text(encoding="utf-8") == (REPO / "tubeplan" / "model" / "schemas" / f"{name}.schema.json").read_text(
        encoding="utf-8")


@pytest.mark.skipif(FROM_SOURCE, reason="tubeplan is imported from the source tree (editable install)")
@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "missions").glob("*.yaml")))
def test_installed_package_ships_the_example_missions(name):
    packaged = resources.files("tubeplan").joinpath("examples", name)
    assert packaged.is_file()
    assert packaged.read_text(encoding="utf-8") == (REPO / "missions" / name).read_text(encoding="utf-8")


def test_python_m_tubeplan_and_version():
    out = subprocess.run([sys.executable, "-m", "tubeplan", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"tubeplan, version {tubeplan.__version__}"
    helped = subprocess.run([sys.executable, "-m", "tubeplan", "--help"], capture_output=True, text=True, check=True)
    for command in ("check", "abstract", "synth", "execute", "evaluate", "run", "schema", "init"):
        assert f"  {command}" in helped.stdout


def test_the_installed_tubeplan_command_runs():
    script = Path(sys.executable).with_name("tubeplan")
    if not script.is_file():
        pytest.skip("no tubeplan script beside this interpreter (tubeplan is not installed in its environment)")
    out = subprocess.run([str(script), "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"tubeplan, version {tubeplan.__version__}"
    res = subprocess.run([str(script), "schema", "nonsense"], capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.startswith("error: ") and "Traceback" not in res.stderr
