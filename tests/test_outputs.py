"""Outputs you can trust: devices, FIFOs and links written through, write errors as exit 2, modes, locks,
figures that cannot break a run, and user text that cannot forge a message.

Special files are nodes made inside ``tmp_path`` (a null device, a full device on which every write
fails with ENOSPC, FIFOs, symlinks); the machine's own ``/dev`` is never touched.
"""
from __future__ import annotations

import fcntl
import json
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner
from helpers import GOOD

from tubeplan.cli.commands import cli

NULL_DEVICE = os.makedev(1, 3)
FULL_DEVICE = os.makedev(1, 7)
ENOSPC = "No space left on device"
FIGURE_NAMES = ("workspace", "errors", "velocities", "inputs", "tube", "timeline")


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def tubeplan(*args, cwd=None, **popen):
    """``python -m tubeplan ARGS`` in a subprocess (stdout and stderr captured unless given)."""
    popen.setdefault("stdout", subprocess.PIPE)
    popen.setdefault("stderr", subprocess.PIPE)
    return subprocess.run([sys.executable, "-m", "tubeplan", *map(str, args)], cwd=cwd, text=True, timeout=300,
                          **popen)


def device(path: Path, which) -> Path:
    """A character device node of our own (only a privileged user may make one: skipped otherwise)."""
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, which)
    except PermissionError:
        pytest.skip("making a device node needs privileges this user does not have")
    return path


def is_device(path: Path, which) -> bool:
    st = os.lstat(path)
    return stat.S_ISCHR(st.st_mode) and st.st_rdev == which


def no_traceback(text: str) -> None:
    assert "Traceback" not in text and "Exception ignored" not in text, text


@pytest.fixture()
def umask():
    """Set the process umask for one test (``umask(0o022)``), restored afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small mission run end to end once: its WTS and run files (read-only for the tests)."""
    out = tmp_path_factory.mktemp("small")
    result = invoke("run", "-q", GOOD, "--out", out, "--workers", 1)
    assert result.exit_code == 0, result.output
    return out


def same_run(text: str, path: Path) -> bool:
    """Whether ``text`` holds the run of the run file ``path`` (timings apart)."""
    keys = ("satisfiable", "prefix", "cycle", "period", "formula")
    ours, theirs = json.loads(text), json.loads(path.read_text())
    return {k: ours.get(k) for k in keys} == {k: theirs.get(k) for k in keys}


def _mission(tmp_path, name="small", replace=()):
    text = GOOD.read_text()
    for old, new in replace:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------------------
# 6. devices, FIFOs and symlinks are written through, never replaced


def test_output_to_a_null_device_is_written_through_and_the_device_kept(small, tmp_path):
    null = device(tmp_path / "null", NULL_DEVICE)
    result = invoke("synth", "-q", small / "wts.json", "-o", null)
    assert result.exit_code == 0, result.output
    assert result.output == ""
    assert is_device(null, NULL_DEVICE)
    assert sorted(os.listdir(tmp_path)) == ["null"]  # no temporary file left next to it


def test_output_to_a_full_device_is_exit_2_and_the_device_kept(small, tmp_path):
    full = device(tmp_path / "full", FULL_DEVICE)
    result = invoke("synth", small / "wts.json", "-o", full)
    assert result.exit_code == 2
    # one message, and no "run found" as if the run had been written
    assert result.output == f"error: {full}: cannot write: {ENOSPC}\n"
    assert is_device(full, FULL_DEVICE)
    assert sorted(os.listdir(tmp_path)) == ["full"]


def test_output_to_a_fifo_is_written_through(small, tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_text()), daemon=True)
    reader.start()
    result = invoke("synth", "-q", small / "wts.json", "-o", fifo)
    reader.join(timeout=60)
    if reader.is_alive():  # nothing opened the FIFO to write: release the reader
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        reader.join(timeout=60)
    assert result.exit_code == 0, result.output
    assert same_run(received[0], small / "run.json")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_output_through_a_symlink_replaces_the_target_and_keeps_the_link(small, tmp_path):
    (tmp_path / "data").mkdir()
    target = tmp_path / "data" / "run.json"
    target.write_text("old\n")
    link = tmp_path / "link.json"
    link.symlink_to(Path("data") / "run.json")
    result = invoke("synth", "-q", small / "wts.json", "-o", link)
    assert result.exit_code == 0, result.output
    assert link.is_symlink() and os.readlink(link) == str(Path("data") / "run.json")
    assert same_run(target.read_text(), small / "run.json")
    assert sorted(os.listdir(tmp_path / "data")) == ["run.json"]


def test_output_through_a_dangling_symlink_creates_the_target(small, tmp_path):
    link = tmp_path / "link.json"
    link.symlink_to("made.json")
    result = invoke("synth", "-q", small / "wts.json", "-o", link)
    assert result.exit_code == 0, result.output
    assert link.is_symlink()
    assert json.loads((tmp_path / "made.json").read_text())["satisfiable"] is True


def test_output_through_a_link_to_standard_output_writes_into_the_open_file(small, tmp_path):
    """Like ``-o /dev/stdout`` with stdout redirected to a file: the file gets the text, and stays the same file."""
    link = tmp_path / "stdout"
    link.symlink_to("/proc/self/fd/1")
    captured = tmp_path / "captured.txt"
    with open(captured, "w") as fh:
        inode = os.fstat(fh.fileno()).st_ino
        done = tubeplan("synth", "-q", small / "wts.json", "-o", link, stdout=fh)
    assert done.returncode == 0, done.stderr
    assert link.is_symlink() and os.readlink(link) == "/proc/self/fd/1"
    assert os.stat(captured).st_ino == inode
    assert json.loads(captured.read_text())["satisfiable"] is True


def test_output_through_a_link_to_a_pipe_goes_down_the_pipe(small, tmp_path):
    link = tmp_path / "stdout"
    link.symlink_to("/proc/self/fd/1")
    done = tubeplan("synth", "-q", small / "wts.json", "-o", link)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["satisfiable"] is True
    assert sorted(os.listdir(tmp_path)) == ["stdout"]


# ---------------------------------------------------------------------------------------------
# 7. a failed write is exit 2 with one message


STDOUT_FULL = f"error: standard output: cannot write: {ENOSPC}\n"


@pytest.mark.parametrize("command", ["check", "check --json", "synth", "evaluate", "abstract", "execute"])
def test_standard_output_on_a_full_device_is_exit_2_with_one_message(small, tmp_path, command):
    name, *options = command.split()
    inputs = {"check": [GOOD], "synth": [small / "wts.json"], "evaluate": [small / "run.json"],
              "abstract": [GOOD, "--pairs", "home:shop", "--workers", 1], "execute": [GOOD, small / "run.json"]}[name]
    full = device(tmp_path / "full", FULL_DEVICE)
    with open(full, "w") as fh:
        done = tubeplan(name, *options, *inputs, stdout=fh)
    assert (done.returncode, done.stderr) == (2, STDOUT_FULL)


def test_closed_standard_output_is_exit_2_with_one_message(small):
    for args in (["check", GOOD], ["synth", small / "wts.json"], ["evaluate", small / "run.json"]):
        done = tubeplan(*args, stdout=None, preexec_fn=lambda: os.close(1))
        assert (done.returncode, done.stderr) == (2, "error: standard output: cannot write: it is closed\n"), args


def test_a_broken_pipe_on_standard_output_is_exit_2_with_one_message(small):
    read, write = os.pipe()
    os.close(read)  # nobody will ever read
    try:
        done = tubeplan("synth", small / "wts.json", stdout=write)
    finally:
        os.close(write)
    assert (done.returncode, done.stderr) == (2, "error: standard output: cannot write: Broken pipe\n")


def test_help_on_a_full_device_is_exit_2_with_one_message(tmp_path):
    full = device(tmp_path / "full", FULL_DEVICE)
    for args in (["--help"], ["check", "--help"], ["--version"]):
        with open(full, "w") as fh:
            done = tubeplan(*args, stdout=fh)
        assert (done.returncode, done.stderr) == (2, STDOUT_FULL), args


def test_an_error_message_on_a_full_standard_error_is_exit_2(tmp_path):
    full = device(tmp_path / "full", FULL_DEVICE)
    with open(full, "w") as fh:
        done = tubeplan("check", tmp_path / "nonexistent.yaml", stderr=fh)
    assert (done.returncode, done.stdout) == (2, "")


def test_a_summary_on_a_full_standard_error_is_exit_2(small, tmp_path):
    full = device(tmp_path / "full", FULL_DEVICE)
    with open(full, "w") as fh:
        done = tubeplan("synth", small / "wts.json", "-o", tmp_path / "run.json", stderr=fh)
    assert (done.returncode, done.stdout) == (2, "")


# ---------------------------------------------------------------------------------------------
# 8. modes: 0666 & ~umask for a new file, an existing file keeps its own


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_a_new_output_file_gets_0666_minus_the_umask(small, tmp_path, umask, mask):
    umask(mask)
    result = invoke("synth", "-q", small / "wts.json", "-o", tmp_path / "run.json")
    assert result.exit_code == 0, result.output
    assert stat.S_IMODE(os.stat(tmp_path / "run.json").st_mode) == 0o666 & ~mask


def test_overwriting_a_file_keeps_its_mode(small, tmp_path, umask):
    umask(0o077)
    out = tmp_path / "run.json"
    for mode in (0o644, 0o640):
        out.write_text("old\n")
        out.chmod(mode)
        result = invoke("synth", "-q", small / "wts.json", "-o", out)
        assert result.exit_code == 0, result.output
        assert stat.S_IMODE(os.stat(out).st_mode) == mode
        assert json.loads(out.read_text())["satisfiable"] is True


@pytest.mark.slow
def test_run_writes_its_files_and_figures_with_the_umask_mode(tmp_path, umask):
    umask(0o022)
    out = tmp_path / "out"
    result = invoke("run", "-q", GOOD, "--out", out, "--workers", 1)
    assert result.exit_code == 0, result.output
    for path in [out / n for n in ("check.json", "wts.json", "run.json", "report.json")] + \
            [out / "plots" / f"{n}.png" for n in FIGURE_NAMES]:
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o644, path


# ---------------------------------------------------------------------------------------------
# 9. concurrent runs: unique temporary names, and one run at a time in an output folder


@pytest.mark.slow
def test_figures_do_not_use_fixed_temporary_names(small, tmp_path):
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / ".workspace.tmp.png").mkdir()  # what a fixed temporary name would collide with
    result = invoke("execute", "-q", GOOD, small / "run.json", "-o", tmp_path / "report.json", "--plots", plots)
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["plots"] == [str(plots / f"{n}.png") for n in FIGURE_NAMES]
    assert "plot_warnings" not in report
    assert sorted(os.listdir(plots)) == sorted([".workspace.tmp.png"] + [f"{n}.png" for n in FIGURE_NAMES])


def test_a_second_run_into_a_locked_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with open(out / ".tubeplan.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a run in progress holds it
        result = invoke("run", "-q", GOOD, "--out", out, "--workers", 1)
    assert result.exit_code == 2
    assert result.output == f"error: {out}: another tubeplan run is writing into this folder\n"
    assert sorted(os.listdir(out)) == [".tubeplan.lock"]


def test_a_stale_lock_file_does_not_block_and_the_lock_is_released(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".tubeplan.lock").write_text("")  # left behind by a killed run
    infeasible = _mission(tmp_path, replace=[("center: [3, 0]", "center: [2.1, 0]")])  # Assumption 4 fails
    result = invoke("run", "-q", infeasible, "--out", out, "--workers", 1)
    assert result.exit_code == 1, result.output
    assert result.output.startswith("check: ")
    assert (out / "check.json").is_file()
    with open(out / ".tubeplan.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # raises BlockingIOError if still held


# ---------------------------------------------------------------------------------------------
# 10. a figure that fails is a warning, never a lost report


@pytest.mark.slow
def test_mathtext_in_the_mission_name_and_a_region_id_is_drawn_as_text(tmp_path):
    # both are mathtext that matplotlib cannot parse: drawn as math, they fail with a ValueError
    mission = _mission(tmp_path, replace=[("name: small", 'name: "$\\\\foo$ mission"'), ("id: shop", 'id: "$x_$"')])
    out = tmp_path / "out"
    result = invoke("run", "-q", mission, "--out", out, "--workers", 1)
    assert result.exit_code == 0, result.output
    no_traceback(result.output)
    report = json.loads((out / "report.json").read_text())
    assert "plot_warnings" not in report
    assert report["plots"] == [str(out / "plots" / f"{n}.png") for n in FIGURE_NAMES]


@pytest.mark.slow
def test_a_plots_folder_that_cannot_be_made_is_a_warning_in_the_report(small, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where a folder should be\n")
    plots = blocker / "plots"
    report_path = tmp_path / "report.json"
    result = invoke("execute", GOOD, small / "run.json", "-o", report_path, "--plots", plots)
    assert result.exit_code == 0, result.output
    no_traceback(result.output)
    warning = f"figures not written: cannot create the folder {plots}: Not a directory"
    report = json.loads(report_path.read_text())
    assert report["plots"] == []
    assert report["plot_warnings"] == [warning]
    assert [line for line in result.output.splitlines() if line.startswith("warning")] == [f"warning: {warning}"]


@pytest.mark.slow
def test_run_replaces_whatever_holds_the_name_of_one_of_its_outputs(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plots").write_text("a file where the folder should be\n")
    result = invoke("run", GOOD, "--out", out, "--workers", 1)
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    assert report["plots"] and all(Path(p).parent == out / "plots" and Path(p).is_file() for p in report["plots"])


@pytest.mark.slow
def test_a_figure_that_cannot_be_written_is_a_warning_and_the_others_are_written(small, tmp_path):
    plots = tmp_path / "plots"
    plots.mkdir()
    full = device(plots / "errors.png", FULL_DEVICE)
    report_path = tmp_path / "report.json"
    result = invoke("execute", GOOD, small / "run.json", "-o", report_path, "--plots", plots)
    assert result.exit_code == 0, result.output
    no_traceback(result.output)
    warning = f"figure errors not written: {full}: cannot write: {ENOSPC}"
    report = json.loads(report_path.read_text())
    assert report["plot_warnings"] == [warning]
    assert report["plots"] == [str(plots / f"{n}.png") for n in FIGURE_NAMES if n != "errors"]
    assert result.output.splitlines()[0] == f"warning: {warning}"
    assert is_device(full, FULL_DEVICE)
    assert invoke("execute", "-q", GOOD, small / "run.json", "-o", report_path, "--plots", plots).output == ""


@pytest.mark.slow
def test_the_report_is_written_before_the_figures(tmp_path, monkeypatch):
    import tubeplan.report.plots

    def interrupted(ex):
        raise KeyboardInterrupt

    monkeypatch.setitem(tubeplan.report.plots.FIGURES, "workspace", interrupted)
    out = tmp_path / "out"
    result = invoke("run", "-q", GOOD, "--out", out, "--workers", 1)
    assert result.exit_code == 130
    report = json.loads((out / "report.json").read_text())
    assert report["satisfied"] is True and report["plots"] == []


# ---------------------------------------------------------------------------------------------
# 13. user text cannot forge a message line


FORGED = "shop\nerror: forged"


def _no_forged_line(text: str) -> None:
    no_traceback(text)
    assert not any(line.startswith("error: forged") for line in text.splitlines()), text


def test_printable_escapes_control_characters():
    from tubeplan.core.errors import printable

    assert printable("a\nb\r\x1b[31mc\x00\x7f\x9b\u202e\u2028 tab\tok é") == \
        "a\\nb\\r\\x1b[31mc\\x00\\x7f\\x9b\\u202e\\u2028 tab\tok é"
    assert printable(printable("x\ny")) == "x\\ny"


def test_a_newline_in_a_region_id_cannot_forge_a_mission_error(tmp_path):
    # two regions overlap: the mission error names both by id
    mission = _mission(tmp_path, replace=[("id: shop, center: [3, 0]", 'id: "shop\\nerror: forged", center: [0, 1.5]')])
    result = invoke("check", mission)
    assert result.exit_code == 2
    _no_forged_line(result.output)
    assert "region shop\\nerror: forged" in result.output


def test_a_newline_in_a_region_id_cannot_forge_a_check_line(tmp_path):
    # the robot with its tube is too large to keep clear of the forged region: a check finding names it
    mission = _mission(tmp_path, name="near", replace=[
        ("id: shop, center: [3, 0]", 'id: "shop\\nerror: forged", center: [2.1, 0]'),
        ("name: small", 'name: "small\\nerror: forged"')])
    for args in (["check", mission], ["check", "--json", mission]):
        result = invoke(*args)
        _no_forged_line(result.output)
    assert "shop\\nerror: forged" in invoke("check", mission).output


@pytest.mark.slow
def test_a_newline_in_names_cannot_forge_a_summary_line(tmp_path):
    mission = _mission(tmp_path, replace=[("id: shop", 'id: "shop\\nerror: forged"'),
                                          ("name: small", 'name: "small\\nerror: forged"')])
    out = tmp_path / "out"
    result = invoke("run", mission, "--out", out, "--workers", 1)
    assert result.exit_code == 0, result.output
    _no_forged_line(result.output)
    assert "small\\nerror: forged: SATISFIED" in result.output
    run = out / "run.json"
    for args in (["synth", out / "wts.json", "-o", tmp_path / "r.json"],
                 ["synth", out / "wts.json", "--formula", "F[0,1] goal"],
                 ["evaluate", run, "--formula", "G !goal"],
                 ["execute", mission, run, "-o", tmp_path / "report.json"]):
        result = invoke(*args)
        _no_forged_line(result.output)


def test_a_newline_in_a_wts_state_id_cannot_forge_an_error(small, tmp_path):
    wts = json.loads((small / "wts.json").read_text())
    for s in wts["states"]:
        if s["id"] == "shop":
            s["id"] = FORGED
    wts["initial"] = [FORGED if i == "shop" else i for i in wts["initial"]]
    for t in wts["transitions"]:
        t["source"], t["target"] = (FORGED if x == "shop" else x for x in (t["source"], t["target"]))
    # a second transition between the same two states: the error names them
    wts["transitions"].append(dict(next(t for t in wts["transitions"] if t["source"] == FORGED)))
    bad = tmp_path / "wts.json"
    bad.write_text(json.dumps(wts))
    result = invoke("synth", bad)
    assert result.exit_code == 2
    _no_forged_line(result.output)
    assert "shop\\nerror: forged" in result.output


def test_log_messages_are_escaped(tmp_path):
    import logging

    # any command sets up the log on stderr; its messages carry region ids and file names
    invoke("check", tmp_path / "nonexistent.yaml")
    record = logging.LogRecord("tubeplan", logging.WARNING, __file__, 1, "%s -> home: simulation failed",
                               (FORGED,), None)
    [handler] = logging.getLogger().handlers
    assert handler.format(record) == "shop\\nerror: forged -> home: simulation failed"


# ---------------------------------------------------------------------------------------------
# 14. names as long as a file name may be, and longer; whatever already holds an output's name


def _long(length: int, char: str = "a", suffix: str = ".json") -> str:
    """A file name of ``length`` bytes in UTF-8: ``char`` repeated (a few ASCII letters to make up), then ``suffix``."""
    room = length - len(suffix.encode())
    count = room // len(char.encode())
    return char * count + "b" * (room - count * len(char.encode())) + suffix


@pytest.mark.parametrize("char", ["a", "é", "€", "\U0001F916"])
def test_an_output_name_of_255_bytes_is_written_and_no_temporary_is_left(small, tmp_path, char):
    name = _long(255, char)
    assert len(name.encode()) == 255
    result = invoke("synth", "-q", small / "wts.json", "-o", tmp_path / name)
    assert result.exit_code == 0, result.output
    assert os.listdir(tmp_path) == [name]
    assert same_run((tmp_path / name).read_text(), small / "run.json")


def test_an_output_name_too_long_is_one_message_and_nothing_written(small, tmp_path):
    for name in (_long(256), _long(300, "é"), _long(1000)):
        out = tmp_path / name
        result = invoke("synth", "-q", small / "wts.json", "-o", out)
        assert (result.exit_code, result.output) == (2, f"error: {out}: cannot write: File name too long\n")
        result = invoke("synth", "-q", small / "wts.json", "-o", tmp_path / "run.json", "--export-tba",
                        tmp_path / _long(300, suffix=".tck"))
        assert result.exit_code == 2 and result.output.endswith(": cannot write: File name too long\n")
        no_traceback(result.output)
    folder = tmp_path / ("d" * 256) / "run.json"  # a folder on the way whose name is too long
    result = invoke("synth", "-q", small / "wts.json", "-o", folder)
    assert (result.exit_code, result.output) == (2, f"error: {folder}: cannot write: File name too long\n")
    assert os.listdir(tmp_path) == []


def test_a_preview_name_too_long_is_a_warning_and_the_check_status_stays(tmp_path):
    out = tmp_path / _long(300, suffix=".png")
    result = invoke("check", GOOD, "--plot", out)
    assert result.exit_code == 0, result.output
    no_traceback(result.output)
    assert f"warning: preview not written: {out}: cannot write: File name too long" in result.output.splitlines()
    assert "ok: no errors" in result.output  # the check itself, in full
    assert os.listdir(tmp_path) == []


def test_a_preview_path_that_cannot_be_written_is_a_warning(tmp_path):
    (tmp_path / "folder.png").mkdir()
    (tmp_path / "loop.png").symlink_to("loop.png")
    for name, why in (("folder.png", "is a folder, not a file to write"),
                      ("loop.png", "cannot write: Too many levels of symbolic links")):
        result = invoke("check", GOOD, "--plot", tmp_path / name)
        assert result.exit_code == 0, result.output
        assert f"warning: preview not written: {tmp_path / name}: {why}" in result.output.splitlines()
    assert os.readlink(tmp_path / "loop.png") == "loop.png" and os.listdir(tmp_path / "folder.png") == []


@pytest.mark.parametrize("option", ["-o", "--export-tba", "--export-product"])
def test_an_output_link_that_loops_is_refused_and_kept(small, tmp_path, option):
    suffix = {"-o": ".json", "--export-tba": ".tck", "--export-product": ".xml"}[option]
    loop = tmp_path / f"loop{suffix}"
    loop.symlink_to(loop.name)
    extra = [] if option == "-o" else ["-o", tmp_path / "run.json"]
    result = invoke("synth", "-q", small / "wts.json", *extra, option, loop)
    assert (result.exit_code, result.output) == (2, f"error: {loop}: cannot write: Too many levels of symbolic links\n")
    assert loop.is_symlink() and os.readlink(loop) == loop.name
    assert os.listdir(tmp_path) == [loop.name]


def test_an_output_socket_is_refused_before_the_work(small, tmp_path):
    from pathkinds import make_entry

    sock = tmp_path / "run.sock"
    make_entry("socket", sock)
    result = invoke("execute", "-q", GOOD, small / "run.json", "-o", sock)
    assert (result.exit_code, result.output) == (2, f"error: {sock}: is a socket, not a file to write\n")
    assert stat.S_ISSOCK(os.lstat(sock).st_mode)


def test_the_temporary_of_a_long_name_in_a_folder_of_stale_ones_is_cleaned_up(tmp_path):
    """Temporaries with a shortened name are still named after their writer: a dead one's are removed."""
    from tubeplan.core.outputs import write_text_atomic
    from tubeplan.core.tempfiles import remove_stale, temporary_path

    name = _long(255, "é")
    tmp = temporary_path(tmp_path / name)
    assert len(tmp.name.encode()) <= 255 and tmp.name.endswith(".tmp") and "~" in tmp.name
    tmp.write_text("{")  # this process's: alive
    # a writer that ended without removing its temporary
    subprocess.run([sys.executable, "-c", "import sys; from tubeplan.core.tempfiles import temporary_path; "
                    "open(temporary_path(sys.argv[1]), 'x').write('{')", str(tmp_path / name)], check=True)
    assert len(os.listdir(tmp_path)) == 2
    write_text_atomic(tmp_path / name, "text\n")
    assert remove_stale(tmp_path) == 1
    assert sorted(os.listdir(tmp_path)) == sorted([name, tmp.name])


# run --out: the folder's own name, and what holds the names inside it


def test_run_refuses_an_empty_out_and_leaves_the_current_folder_alone(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("run.json").write_text("mine\n")
    result = invoke("run", "-q", GOOD, "--out", "", "--workers", 1)
    assert (result.exit_code, result.output) == (2, "error: --out: an empty folder name (. is the current folder)\n")
    assert sorted(os.listdir(tmp_path)) == ["run.json"] and Path("run.json").read_text() == "mine\n"


@pytest.mark.parametrize("mission", ["missing", "malformed"])
def test_a_run_refused_for_its_mission_makes_no_folder(tmp_path, mission):
    path = tmp_path / f"{mission}.yaml"
    if mission == "malformed":
        path.write_text("tubeplan: 1\nregions: [\n")
    before = sorted(os.listdir(tmp_path))
    result = invoke("run", "-q", path, "--out", tmp_path / "out" / "deeper")
    assert result.exit_code == 2 and result.output.startswith(f"error: {path}")
    assert sorted(os.listdir(tmp_path)) == before
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "mine.txt").write_text("mine\n")
    result = invoke("run", "-q", path, "--out", existing)
    assert result.exit_code == 2
    assert sorted(os.listdir(existing)) == ["mine.txt"]  # kept, and no lock file left in it


def test_a_run_refused_after_making_its_folder_removes_it(tmp_path, monkeypatch):
    import tempfile

    def no_room(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(tempfile, "mkdtemp", no_room)
    out = tmp_path / "new" / "out"
    result = invoke("run", "-q", GOOD, "--out", out, "--workers", 1)
    assert (result.exit_code, result.output) == (2, f"error: {out}: cannot write into the folder: {ENOSPC}\n")
    assert os.listdir(tmp_path) == []


def _infeasible(tmp_path):
    return _mission(tmp_path, name="infeasible", replace=[("center: [3, 0]", "center: [2.1, 0]")])


@pytest.mark.parametrize("kind", ["file", "fifo", "socket", "dangling", "loop"])
def test_run_refuses_an_out_that_is_not_a_folder(tmp_path, kind):
    from pathkinds import make_entry, snapshot

    out = tmp_path / "out"
    make_entry(kind, out)
    before = snapshot(tmp_path)
    result = invoke("run", "-q", _infeasible(tmp_path), "--out", out, "--workers", 1)
    expected = {"file": f"error: {out}: is a file, not a folder\n",
                "fifo": f"error: {out}: is a FIFO, not a folder\n",
                "socket": f"error: {out}: is a socket, not a folder\n",
                "dangling": f"error: {out}: a symbolic link to a folder that does not exist\n",
                "loop": f"error: --out: cannot create {out}: Too many levels of symbolic links\n"}[kind]
    assert (result.exit_code, result.output) == (2, expected)
    assert {k: v for k, v in snapshot(tmp_path).items() if k != "infeasible.yaml"} == \
        {k: v for k, v in before.items() if k != "infeasible.yaml"}


@pytest.mark.parametrize("name", ["check.json", "wts.json", "report.html"])
def test_run_refuses_a_folder_where_one_of_its_files_goes_and_keeps_it(tmp_path, name):
    out = tmp_path / "out"
    (out / name).mkdir(parents=True)
    (out / name / "mine.txt").write_text("mine\n")
    result = invoke("run", "-q", _infeasible(tmp_path), "--out", out, "--workers", 1)
    assert (result.exit_code, result.output) == (2, f"error: {out / name}: is a folder, not a file to write\n")
    assert sorted(os.listdir(out)) == [name] and (out / name / "mine.txt").read_text() == "mine\n"


@pytest.mark.parametrize("kind", ["link-file", "dangling", "loop", "fifo", "socket", "dir"])
def test_run_never_follows_nor_opens_a_lock_file_that_is_not_a_file(tmp_path, kind):
    from pathkinds import make_entry, snapshot

    out = tmp_path / "out"
    out.mkdir()
    make_entry(kind, out / ".tubeplan.lock")
    before = snapshot(out)
    result = invoke("run", "-q", _infeasible(tmp_path), "--out", out, "--workers", 1)
    what = {"link-file": "a symbolic link", "dangling": "a symbolic link", "loop": "a symbolic link", "fifo": "a FIFO",
            "socket": "a socket", "dir": "a folder"}[kind]
    assert (result.exit_code, result.output) == \
        (2, f"error: {out / '.tubeplan.lock'}: is {what}, not the run's lock file; remove it\n")
    assert snapshot(out) == before  # nothing made where a link leads


@pytest.mark.parametrize("kind", ["file", "fifo", "dangling"])
def test_run_refuses_a_pair_cache_that_is_not_a_folder_before_the_check(tmp_path, kind):
    from pathkinds import make_entry

    out = tmp_path / "out"
    out.mkdir()
    make_entry(kind, out / "cache")
    result = invoke("run", "-q", _infeasible(tmp_path), "--out", out, "--workers", 1)
    assert result.exit_code == 2, result.output
    assert result.output.startswith(f"error: {out / 'cache'}: ")
    assert not (out / "check.json").exists()


@pytest.mark.parametrize("kind", ["link-file", "dangling", "loop", "fifo", "socket"])
def test_run_replaces_an_entry_at_the_name_of_one_of_its_files_never_writing_through(tmp_path, kind):
    from pathkinds import OLD, make_entry

    out = tmp_path / "out"
    out.mkdir()
    make_entry(kind, out / "check.json")
    make_entry(kind if kind != "loop" else "fifo", out / "wts.json")  # a file the run does not write: removed
    result = invoke("run", "-q", _infeasible(tmp_path), "--out", out, "--workers", 1)
    assert result.exit_code == 1, result.output
    assert stat.S_ISREG(os.lstat(out / "check.json").st_mode)
    assert json.loads((out / "check.json").read_text())["format"] == "tubeplan-check/1"
    assert not os.path.lexists(out / "wts.json")
    for target in out.glob("*.target"):  # a link's own file is left as it was
        assert target.read_text() == OLD
    assert not list(out.glob("*.missing"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root searches any folder: the refusal is for other users")
def test_an_output_in_a_folder_that_may_not_be_searched_is_one_message(small, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o600)  # listed, not searched
    try:
        for args in (["synth", "-q", small / "wts.json", "-o", locked / "run.json"], ["init", locked / "m.yaml"]):
            result = invoke(*args)
            assert (result.exit_code, result.output) == (2, f"error: {args[-1]}: cannot write: Permission denied\n")
        result = invoke("check", GOOD, "--plot", locked / "preview.png")
        assert result.exit_code == 0
        assert f"warning: preview not written: {locked / 'preview.png'}: cannot write: Permission denied" in \
            result.output.splitlines()
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("kind", ["dir", "loop", "socket"])
def test_an_xml_export_whose_query_file_cannot_be_written_writes_neither(small, tmp_path, kind):
    from pathkinds import make_entry, snapshot

    make_entry(kind, tmp_path / "product.q")
    before = snapshot(tmp_path)
    result = invoke("synth", "-q", small / "wts.json", "--export-product", tmp_path / "product.xml",
                    "-o", tmp_path / "run.json")
    assert result.exit_code == 2 and result.output.startswith(f"error: {tmp_path / 'product.q'}: ")
    assert snapshot(tmp_path) == before  # no .xml without its .q, and no run file


def test_run_into_folders_that_cannot_all_be_made_leaves_none_of_them(tmp_path):
    out = tmp_path / "a" / "b" / ("c" * 256)  # a and b can be made, the last cannot
    result = invoke("run", "-q", GOOD, "--out", out, "--workers", 1)
    assert (result.exit_code, result.output) == (2, f"error: --out: cannot create {out}: File name too long\n")
    assert os.listdir(tmp_path) == []


def _waits_on_the_fifo(pid: int, limit: float = 60.0) -> None:
    """Return once process ``pid`` waits for the other end of a FIFO (or, where the kernel does not say, after 3 s)."""
    import time

    start = time.monotonic()
    while time.monotonic() - start < limit:
        try:
            with open(f"/proc/{pid}/wchan") as fh:
                where = fh.read().strip()
        except OSError:
            where = ""
        if where == "wait_for_partner":
            return
        if where in ("", "0") and time.monotonic() - start > 3:
            return
        time.sleep(0.05)


@pytest.mark.parametrize("end", ["an output with no reader", "an input with no writer"])
def test_a_fifo_waits_as_in_a_shell_and_ctrl_c_ends_the_wait(small, tmp_path, end):
    import signal

    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    args = ["synth", "-q", small / "wts.json", "-o", fifo] if end.startswith("an output") else ["synth", fifo]
    proc = subprocess.Popen([sys.executable, "-m", "tubeplan", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as a terminal's
    try:
        _waits_on_the_fifo(proc.pid)
        assert proc.poll() is None  # waiting, as `cat > fifo` or `cat fifo` would
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert (proc.returncode, out, err) == (130, "", "interrupted\n")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and os.listdir(tmp_path) == ["fifo.json"]
