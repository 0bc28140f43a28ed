"""``tubeplan init``: the template and the example missions, as a user meets them."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli
from tubeplan.cli.init import TEMPLATE, example_names, example_text

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = ["crossing", "deadline", "paper", "paper-feasible", "patrol", "swap", "unreachable", "warehouse"]
# team missions: `tubeplan check` reads them, `tubeplan run` does not plan for a team yet
TEAM_EXAMPLES = {"swap"}
# `tubeplan check` statuses: paper.yaml is infeasible as stated (its start cannot be held), and
# unreachable.yaml's deadline is shorter than any motion the boxes allow (missions/expected.txt lists run's).
CHECK_STATUS = {"paper": 1, "paper-feasible": 0, "patrol": 0, "deadline": 0, "unreachable": 1, "crossing": 0,
                "warehouse": 0, "swap": 0}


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
    assert run_statuses == set(EXAMPLES) - TEAM_EXAMPLES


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
                             "patrol, swap, unreachable, warehouse\n")
    assert not target.exists()


def test_a_file_that_cannot_be_written_is_one_message(tmp_path):
    (tmp_path / "plain").write_text("", encoding="utf-8")
    result = invoke("init", tmp_path / "plain" / "m.yaml")  # a folder that is a file
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1


@pytest.mark.parametrize("kind", ["file", "link-file", "link-dir", "dangling", "loop", "fifo", "socket", "device", "dir"])
def test_init_keeps_an_entry_of_any_kind_at_file(tmp_path, kind):
    from pathkinds import make_entry, snapshot

    target = tmp_path / "mission.yaml"
    if not make_entry(kind, target):
        pytest.skip("making a device node needs privileges this user does not have")
    before = snapshot(tmp_path)
    result = invoke("init", target)
    assert result.exit_code == 2
    what = {"link-file": " (a symbolic link)", "dangling": " (a symbolic link)", "loop": " (a symbolic link)",
            "fifo": " (a FIFO)", "socket": " (a socket)", "device": " (a device)"}.get(kind, "")
    if kind in ("dir", "link-dir"):
        assert result.stderr == f"error: {target}: is a folder, not a file to write\n"
    else:
        assert result.stderr == f"error: {target}: exists{what}; --force overwrites it\n"
    assert snapshot(tmp_path) == before


def test_force_writes_through_a_link_as_an_output_does_and_refuses_a_loop(tmp_path):
    from pathkinds import make_entry

    dangling, loop = tmp_path / "new.yaml", tmp_path / "loop.yaml"
    make_entry("dangling", dangling)
    make_entry("loop", loop)
    assert invoke("init", dangling, "--force").exit_code == 0
    assert dangling.is_symlink() and (tmp_path / os.readlink(dangling)).read_text(encoding="utf-8") == TEMPLATE
    result = invoke("init", loop, "--force")
    assert (result.exit_code, result.stderr) == (2, f"error: {loop}: cannot write: Too many levels of symbolic links\n")
    assert os.readlink(loop) == "loop.yaml"


def test_a_file_made_while_init_writes_is_kept(tmp_path, monkeypatch):
    """Without --force nothing is replaced, not even a file that appears between the look and the write."""
    import tubeplan.core.outputs

    target = tmp_path / "mission.yaml"
    real = tubeplan.core.outputs._temporary

    def meanwhile(folder, name):
        opened = real(folder, name)
        target.write_text("mine\n", encoding="utf-8")  # after the look, before the file is put in place
        return opened

    monkeypatch.setattr(tubeplan.core.outputs, "_temporary", meanwhile)
    result = invoke("init", target)
    assert (result.exit_code, result.stderr) == (2, f"error: {target}: exists\n")
    assert target.read_text(encoding="utf-8") == "mine\n"
    assert [p.name for p in tmp_path.iterdir()] == ["mission.yaml"]


@pytest.mark.parametrize("char", ["a", "é", "\U0001F916"])
def test_init_writes_a_name_of_255_bytes(tmp_path, char):
    stem = char * ((255 - len(".yaml")) // len(char.encode()))
    name = stem + "x" * (255 - len(".yaml") - len(stem.encode())) + ".yaml"
    assert len(name.encode()) == 255
    assert invoke("init", tmp_path / name).exit_code == 0
    assert [p.name for p in tmp_path.iterdir()] == [name]
    assert (tmp_path / name).read_text(encoding="utf-8") == TEMPLATE


def test_init_with_a_name_too_long_is_one_message(tmp_path):
    target = tmp_path / ("m" * 300 + ".yaml")
    result = invoke("init", target)
    assert (result.exit_code, result.stderr) == (2, f"error: {target}: cannot write: File name too long\n")
    assert list(tmp_path.iterdir()) == []


def test_init_with_an_empty_name_is_refused():
    result = invoke("init", "")
    assert (result.exit_code, result.stderr) == (2, "error: an empty file name\n")
