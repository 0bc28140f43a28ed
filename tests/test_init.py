"""``tubeplan init``: the template and the example missions, as a user meets them."""
from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli import cli
from tubeplan.init import TEMPLATE, example_names, example_text

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = ["crossing", "deadline", "paper", "paper-feasible", "patrol", "unreachable", "warehouse"]
# `tubeplan check` statuses: only paper.yaml is infeasible as stated (its start cannot be held);
# unreachable.yaml is well-posed, and fails later, in synth (missions/expected.txt lists run's statuses).
CHECK_STATUS = {"paper": 1, "paper-feasible": 0, "patrol": 0, "deadline": 0, "unreachable": 0, "crossing": 0,
                "warehouse": 0}


def invoke(*args):
    result = CliRunner().invoke(cli, [str(a) for a in args])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def test_the_template_passes_check(tmp_path):
    target = tmp_path / "mission.yaml"
    assert invoke("init", target).exit_code == 0
    assert target.read_text(encoding="utf-8") == TEMPLATE
    result = invoke("check", target)
    assert result.exit_code == 0, result.output


def test_init_without_file_writes_the_template_to_stdout():
    for args in (("init",), ("init", "-")):
        result = invoke(*args)
        assert result.exit_code == 0
        assert result.stdout == TEMPLATE
    assert TEMPLATE.startswith("# yaml-language-server: $schema=mission.schema.json\n")


def test_the_examples_are_the_missions_folder():
    assert example_names() == EXAMPLES
    assert sorted(CHECK_STATUS) == EXAMPLES
    run_statuses = {line.split()[0][:-len(".yaml")] for line in (REPO / "missions" / "expected.txt").read_text().splitlines()
                    if line.strip() and not line.startswith("#")}
    assert run_statuses == set(EXAMPLES)


@pytest.mark.parametrize("name", EXAMPLES)
def test_each_example_is_copied_and_checks_with_its_status(tmp_path, name):
    target = tmp_path / f"{name}.yaml"
    assert invoke("init", target, "--example", name).exit_code == 0
    assert target.read_text(encoding="utf-8") == (REPO / "missions" / f"{name}.yaml").read_text(encoding="utf-8")
    assert example_text(name) == target.read_text(encoding="utf-8")
    result = invoke("check", target)
    assert result.exit_code == CHECK_STATUS[name], result.output


def test_list_names_every_example_with_its_description():
    result = invoke("init", "--list")
    assert result.exit_code == 0
    lines = result.stdout.splitlines()
    assert [line.split()[0] for line in lines] == EXAMPLES
    assert f"{'patrol':<14}  A damped robot with a weak position coupling patrols two stations around a pond" in lines
    assert all(len(line.split(maxsplit=1)) == 2 for line in lines)


def test_init_refuses_to_overwrite_a_file(tmp_path):
    target = tmp_path / "mission.yaml"
    target.write_text("mine\n", encoding="utf-8")
    for args in ((), ("--example", "patrol")):
        result = invoke("init", target, *args)
        assert result.exit_code == 2
        assert result.stderr == f"error: {target}: exists; --force overwrites it\n"
        assert target.read_text(encoding="utf-8") == "mine\n"
    assert [p.name for p in tmp_path.iterdir()] == ["mission.yaml"]


def test_force_overwrites(tmp_path):
    target = tmp_path / "mission.yaml"
    target.write_text("mine\n", encoding="utf-8")
    assert invoke("init", target, "--force").exit_code == 0
    assert target.read_text(encoding="utf-8") == TEMPLATE
    assert invoke("init", target, "--force", "--example", "deadline").exit_code == 0
    assert target.read_text(encoding="utf-8") == (REPO / "missions" / "deadline.yaml").read_text(encoding="utf-8")


def test_an_unknown_example_is_refused_with_the_known_names(tmp_path):
    target = tmp_path / "mission.yaml"
    result = invoke("init", target, "--example", "petrol")
    assert result.exit_code == 2
    assert result.stderr == ("error: unknown example 'petrol'; known: crossing, deadline, paper, paper-feasible, "
                             "patrol, unreachable, warehouse\n")
    assert not target.exists()


def test_a_file_that_cannot_be_written_is_one_message(tmp_path):
    (tmp_path / "plain").write_text("", encoding="utf-8")
    result = invoke("init", tmp_path / "plain" / "m.yaml")  # a folder that is a file
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1
