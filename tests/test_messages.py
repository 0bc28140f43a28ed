"""Messages a newcomer meets: each says what went wrong, where, and what would help."""
from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli import cli

ROOT = Path(__file__).resolve().parent.parent
PATROL = ROOT / "missions" / "patrol.yaml"


def invoke(*args, stdin=None):
    result = CliRunner().invoke(cli, [str(a) for a in args], input=stdin)
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    return result


@pytest.mark.parametrize("command, made", [(["synth"], "tubeplan abstract MISSION"),
                                           (["evaluate"], "tubeplan synth WTS")])
def test_a_mission_given_where_a_json_file_is_read_is_named_as_such(command, made):
    result = invoke(*command, PATROL)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"error: {PATROL}:1:1: not valid JSON")
    assert "this looks like a mission file (YAML)" in result.stderr and made in result.stderr


def test_an_empty_standard_input_points_at_the_command_before(tmp_path):
    result = invoke("synth", "-", "-o", tmp_path / "run.json", stdin="")
    assert result.exit_code == 2
    assert "standard input is empty, where a WTS file was expected" in result.stderr
    assert "the command before this one in the pipe probably failed" in result.stderr
    empty = tmp_path / "run.json"
    empty.write_text("")
    result = invoke("evaluate", empty)
    assert result.exit_code == 2 and f"{empty}:1:1: the file is empty, where a run file was expected" in result.stderr
