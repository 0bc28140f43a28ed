"""Running the pairs: local worker processes, Dask clusters, the compiled solver, Ctrl-C, limits.

Every test uses real components: ``tubeplan`` in a subprocess, real worker processes, a real Dask
``LocalCluster`` or ``dask scheduler`` / ``dask worker`` processes, real compiles and solver runs.
"""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli
from tubeplan.control.closedloop import simulate_transition
from tubeplan.control.missioncontext import build_context
from tubeplan.control.tube import compute_tube
from tubeplan.core.errors import TubeplanError
from tubeplan.model.missionfile import load_mission
from tubeplan.stages.abstract import abstract_mission

ROOT = Path(__file__).resolve().parent.parent
FIVE = ROOT / "tests" / "fixtures" / "five.yaml"
PATROL = ROOT / "missions" / "patrol.yaml"
TUBEPLAN = [sys.executable, "-m", "tubeplan"]
HAVE_PROC = Path("/proc/self/stat").exists()


# -- helpers -------------------------------------------------------------------------------


def grid_mission(folder: Path) -> Path:
    """five.yaml's robot on nine regions in a 3 x 3 grid: 72 pairs, a few seconds on two workers."""
    head = FIVE.read_text().split("regions:")[0]
    regions = [f"  - {{id: R{3 * i + j}, center: [{x}, {y}], radius: 0.4, labels: [{'goal' if (i, j) == (1, 1) else ''}]}}"
               for i, x in enumerate((-3.0, 0.0, 3.0)) for j, y in enumerate((-2.0, 0.0, 2.0))]
    path = folder / "grid.yaml"
    path.write_text(head + "regions:\n" + "\n".join(regions) + '\nspecification: "F goal"\n')
    return path


def proc_stat(pid: int):
    """``(state, ppid)`` of a process from /proc, or None when it no longer exists."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], int(fields[1])


def alive(pid: int) -> bool:
    stat = proc_stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")


def children(pid: int) -> list:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        info = proc_stat(int(stat.parent.name))
        if info is not None and info[1] == pid:
            kids.append(int(stat.parent.name))
    return kids


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def dead_pid() -> int:
    """The pid of a process that has exited."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def decided(doc: dict) -> tuple:
    """What a WTS decides: its transitions with their durations and its rejected pairs."""
    return ([(t["source"], t["target"], t["duration"]) for t in doc["transitions"]],
            [(r["source"], r["target"]) for r in doc["rejected"]])


def start_group(args, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(args, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            **kwargs)


def stop_group(proc: subprocess.Popen) -> None:
    """Stop a process this test started (and its own children, which share its session)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            continue
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # leftovers of the group (a nanny's worker)
    except (ProcessLookupError, PermissionError):
        pass


# -- 11: workers die with their parent; temporaries ------------------------------------------


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_PROC, reason="reads /proc")
def test_local_workers_die_within_a_second_of_a_kill_9_of_their_parent(tmp_path):
    mission = grid_mission(tmp_path)
    proc = subprocess.Popen([*TUBEPLAN, "abstract", "-q", str(mission), "-o", str(tmp_path / "w.json"),
                             "--workers", "2", "--cache", str(tmp_path / "pairs")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            workers = [c for c in children(proc.pid) if "abstract" in cmdline(c)]
            if len(workers) >= 2:
                break
            time.sleep(0.02)
        assert len(workers) == 2, f"no workers seen (exit {proc.poll()}): {proc.stderr.read().decode()[-2000:]}"
        time.sleep(0.5)  # in the middle of their pairs
        assert all(alive(w) for w in workers)
        proc.kill()
        proc.wait()
        t0 = time.monotonic()
        while any(alive(w) for w in workers) and time.monotonic() - t0 < 10:
            time.sleep(0.005)
        took = time.monotonic() - t0
        survivors = [w for w in workers if alive(w)]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for w in workers:  # never leave them behind, whatever the assertions below say
            if alive(w) and "abstract" in cmdline(w):
                os.kill(w, signal.SIGKILL)
    assert not survivors, f"workers {survivors} outlived their parent by {took:.1f} s"
    assert took < 1.0, took
    print(f"workers gone {took * 1e3:.0f} ms after kill -9 of their parent")


@pytest.mark.slow
def test_a_clean_run_leaves_no_temporaries_and_removes_stale_ones(tmp_path, monkeypatch):
    solver = tmp_path / "solver"  # fresh: this run compiles
    monkeypatch.setenv("TUBEPLAN_CACHE", str(solver))
    pairs = tmp_path / "pairs"
    pairs.mkdir()
    host, dead = socket.gethostname(), dead_pid()
    # temporaries as writers name them, ".NAME.HOST-PID-N.tmp": of a dead writer, of a live one
    # (this test), and an old one without a pid
    stale = pairs / f".{'0' * 64}.json.{host}-{dead}-0.tmp"
    live = pairs / f".{'1' * 64}.json.{host}-{os.getpid()}-0.tmp"
    old = pairs / ".x.json.k2j3l4.tmp"
    for p in (stale, live, old):
        p.write_text("{")
    os.utime(old, (time.time() - 3 * 86400,) * 2)
    solver_dir = solver / "tubeplan" / f"casadi-{ca.__version__}"
    half_built = solver_dir / "fhocp-fatrop-0123"  # a compile killed before it saved the solver
    half_built.mkdir(parents=True)
    (half_built / "fhocp_jit.c").write_text("")
    stale_solver = half_built.with_name(f".solver.casadi.{host}-{dead}-0.tmp")
    stale_solver.write_text("")
    earlier = solver_dir / "fhocp-fatrop-4567"  # a solver of an earlier version, with its empty leftover
    earlier.mkdir()
    (earlier / "solver.casadi").write_text("")
    (earlier / "jit_tmpAbC123.c").write_text("")
    os.utime(earlier / "jit_tmpAbC123.c", (time.time() - 3 * 86400,) * 2)

    res = subprocess.run([*TUBEPLAN, "abstract", "-q", str(FIVE), "-o", str(tmp_path / "w.json"), "--workers", "2",
                          "--cache", str(pairs)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "w.json").read_text())["stats"]["compiled_solver"] is True
    names = sorted(p.name for p in pairs.iterdir())
    assert live.name in names and stale.name not in names and old.name not in names
    cached = [n for n in names if n != live.name]
    assert len(cached) == 20 and all(re.fullmatch(r"[0-9a-f]{64}\.json", n) for n in cached), names
    left = sorted(str(p.relative_to(solver_dir)) for p in solver_dir.rglob("*") if p.is_file())
    assert all(n.endswith(("/solver.casadi", "/libfhocp.so", ".lock")) for n in left), left
    assert "fhocp-fatrop-4567/solver.casadi" in left and len([n for n in left if n.endswith(".so")]) == 1, left
    assert not half_built.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pairs", "solver", "w.json"]


# -- 12: the solver cache path never reaches a shell ------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["with space", "cache;touch INJ;#", "q'uote\"$(touch INJ)`touch INJ`&x|y"])
def test_the_solver_cache_path_never_reaches_a_shell(tmp_path, monkeypatch, name):
    cache = tmp_path / name
    scratch = tmp_path / "scratch"  # the system's temporary folder, for this test
    scratch.mkdir()
    monkeypatch.setenv("TUBEPLAN_CACHE", str(cache))
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    monkeypatch.chdir(tmp_path)
    mission = load_mission(FIVE)
    ctx = build_context(mission, compile=True)
    assert ctx.solver.compiled
    start = np.array(mission.region("A").center + (0.0, 0.0))
    assert simulate_transition(ctx, start, "A", "B").accepted
    # the library went to a private folder with a plain path, since a shell would split this one
    (library,) = scratch.rglob("libfhocp.so")
    assert (library.parent / "solver.casadi").exists()
    assert library.relative_to(scratch).parts[0] == f"tubeplan-{os.getuid()}"
    assert (scratch / f"tubeplan-{os.getuid()}").stat().st_mode & 0o777 == 0o700
    t0 = time.perf_counter()
    assert build_context(mission, compile=True).solver.compiled  # loaded, not compiled again
    assert time.perf_counter() - t0 < 1.0
    assert not list(tmp_path.rglob("*INJ*"))
    assert {p.name for p in tmp_path.iterdir()} <= {name, "scratch"}


@pytest.mark.slow
def test_a_cache_path_with_metacharacters_through_the_command_line(tmp_path):
    (tmp_path / "tmp").mkdir()
    env = dict(os.environ, TUBEPLAN_CACHE="cache;touch INJ;#", TMPDIR=str(tmp_path / "tmp"))
    res = subprocess.run([*TUBEPLAN, "abstract", "-q", str(FIVE), "--pairs", "A:B", "-o", "w.json"], cwd=tmp_path,
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "w.json").read_text())["stats"]["compiled_solver"] is True
    assert not list(tmp_path.rglob("INJ"))  # what `touch INJ` would have made (the cache folder is named so)


# -- 14: Dask workers with several threads ----------------------------------------------------


@pytest.fixture(scope="module")
def five_local():
    m = load_mission(FIVE)
    tube = compute_tube(m)
    return m, tube, abstract_mission(m, tube, workers=2).to_dict()


@pytest.mark.slow
def test_a_dask_worker_with_two_threads_gives_the_wts_of_local_workers(five_local):
    distributed = pytest.importorskip("distributed")
    m, tube, local = five_local
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None) as lc:
        remote = abstract_mission(m, tube, scheduler=lc.scheduler_address).to_dict()
    assert decided(remote) == decided(local)
    assert len(local["transitions"]) == 20


@pytest.fixture()
def dask_scheduler():
    """A ``dask scheduler`` process on a free localhost port: yields distributed, its address and the process."""
    distributed = pytest.importorskip("distributed")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    proc = start_group(["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"])
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    pytest.fail("dask scheduler did not start")
                time.sleep(0.1)
        yield distributed, address, proc
    finally:
        stop_group(proc)


def wait_for_workers(distributed, address, n):
    with distributed.Client(address, timeout="30s", set_as_default=False) as client:
        client.wait_for_workers(n, timeout=60)


@pytest.mark.slow
def test_a_dask_worker_process_with_two_threads_gives_the_wts_of_local_workers(five_local, dask_scheduler):
    distributed, address, _ = dask_scheduler
    m, tube, local = five_local
    worker = start_group(["dask", "worker", address, "--nthreads", "2", "--nworkers", "1", "--no-dashboard"])
    try:
        wait_for_workers(distributed, address, 1)
        remote = abstract_mission(m, tube, scheduler=address).to_dict()
    finally:
        stop_group(worker)
    assert decided(remote) == decided(local)


# -- 15: a cluster that does not answer, has no workers or loses them ---------------------------


def run_cli(*args):
    return CliRunner().invoke(cli, [*map(str, args)])


@pytest.mark.slow
def test_a_cluster_without_workers_ends_after_the_stall_timeout(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=0, dashboard_address=None) as lc:
        t0 = time.monotonic()
        res = subprocess.run([*TUBEPLAN, "abstract", "-q", str(FIVE), "--pairs", "A:B,B:A", "--scheduler",
                              lc.scheduler_address, "--stall-timeout", "2", "-o", str(tmp_path / "w.json")],
                             capture_output=True, text=True, timeout=120)
        took = time.monotonic() - t0
    assert res.returncode == 2, res.stderr
    assert res.stderr == ("error: --scheduler: no pair finished in 2 s (--stall-timeout); the cluster has no "
                          "workers; 0 of 2 pairs finished\n")
    assert took < 15, took
    assert not (tmp_path / "w.json").exists()


@pytest.mark.slow
def test_workers_that_die_leave_the_finished_pairs_in_the_cache(tmp_path):
    distributed = pytest.importorskip("distributed")
    m = load_mission(FIVE)
    tube = compute_tube(m)
    with distributed.LocalCluster(n_workers=0, dashboard_address=None) as lc:
        worker = start_group(["dask", "worker", lc.scheduler_address, "--nthreads", "1", "--no-nanny",
                              "--no-dashboard"])
        seen = []

        def kill_after_two(outcome):
            seen.append(outcome)
            if len(seen) == 2:
                os.kill(worker.pid, signal.SIGKILL)

        try:
            wait_for_workers(distributed, lc.scheduler_address, 1)
            t0 = time.monotonic()
            with pytest.raises(TubeplanError, match=r"no pair finished in 3 s \(`stall_timeout`\)") as err:
                abstract_mission(m, tube, scheduler=lc.scheduler_address, cache_dir=tmp_path / "pairs",
                                 stall_timeout=3, on_outcome=kill_after_two).to_dict()
            took = time.monotonic() - t0
        finally:
            stop_group(worker)
    assert err.value.exit_status == 2
    assert len(seen) >= 2 and len(list((tmp_path / "pairs").glob("*.json"))) == len(seen)
    assert took < 60


@pytest.mark.slow
def test_a_scheduler_that_dies_ends_the_run_and_keeps_the_finished_pairs(tmp_path, dask_scheduler):
    distributed, address, scheduler = dask_scheduler
    m = load_mission(FIVE)
    tube = compute_tube(m)
    worker = start_group(["dask", "worker", address, "--nthreads", "1", "--no-dashboard"])
    seen = []

    def kill_after_two(outcome):
        seen.append(outcome)
        if len(seen) == 2:
            os.kill(scheduler.pid, signal.SIGKILL)

    try:
        wait_for_workers(distributed, address, 1)
        t0 = time.monotonic()
        with pytest.raises(TubeplanError, match=r"lost the connection to the scheduler; \d+ of 20 pairs finished "
                                                 r"\(kept in the pair cache\)") as err:
            abstract_mission(m, tube, scheduler=address, cache_dir=tmp_path / "pairs", on_outcome=kill_after_two).to_dict()
        took = time.monotonic() - t0
    finally:
        stop_group(worker)
    assert err.value.exit_status == 2
    assert len(seen) >= 2 and len(list((tmp_path / "pairs").glob("*.json"))) == len(seen)
    assert took < 60


@pytest.mark.slow
def test_a_server_that_accepts_and_never_answers_hits_the_connect_timeout(tmp_path):
    pytest.importorskip("distributed")
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(16)  # the kernel completes connections; nobody ever reads or writes
        address = "tcp://127.0.0.1:%d" % server.getsockname()[1]
        t0 = time.monotonic()
        res = subprocess.run([*TUBEPLAN, "abstract", str(FIVE), "--pairs", "A:B", "--scheduler", address,
                              "--connect-timeout", "2", "-o", str(tmp_path / "w.json")],
                             capture_output=True, text=True, timeout=120)
        took = time.monotonic() - t0
    assert res.returncode == 2, res.stderr
    assert res.stderr == f"error: --scheduler: {address} did not answer within 2 s (--connect-timeout)\n"
    assert took < 20, took


def test_an_unknown_address_scheme_is_one_error_at_once(tmp_path):
    pytest.importorskip("distributed")
    t0 = time.monotonic()
    res = subprocess.run([*TUBEPLAN, "abstract", str(FIVE), "--pairs", "A:B", "--scheduler", "bogus://x:1",
                          "-o", str(tmp_path / "w.json")], capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t0
    assert res.returncode == 2
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler: unknown address scheme 'bogus'"), res.stderr
    assert took < 15, took


def test_timeouts_must_be_positive(tmp_path):
    for option in ("--connect-timeout", "--stall-timeout"):
        for command in (["abstract", FIVE, "--scheduler", "tcp://127.0.0.1:1", "-o", tmp_path / "w.json"],
                        ["run", FIVE, "--out", tmp_path / "out"]):
            res = run_cli(*command, option, 0)
            assert res.exit_code == 2 and f"Invalid value for '{option}'" in res.stderr, res.output
    m = load_mission(FIVE)
    with pytest.raises(TubeplanError, match="`stall_timeout` must be positive, got -1"):
        abstract_mission(m, compute_tube(m), scheduler="tcp://127.0.0.1:1", stall_timeout=-1).to_dict()
    assert not (tmp_path / "w.json").exists() and not (tmp_path / "out").exists()


# -- 16: Ctrl-C never escapes from inside a CasADi call ----------------------------------------


PATROL_RUN = {"format": "tubeplan-run/1", "satisfiable": True, "formula": "G !obs & G F a & G F b",
              "prefix": [{"state": "home", "time": 0, "labels": []}],
              "cycle": [{"state": "b", "time": 5, "labels": ["b"]}, {"state": "a", "time": 11, "labels": ["a"]}],
              "period": 12}


def interrupt_at_timings(args, cwd, count=8):
    """Run ``tubeplan ARGS`` to time it (the fastest of two runs, after a first that may compile the
    solver), then ``count`` times with a SIGINT spread over the run."""
    subprocess.run([*TUBEPLAN, *args], cwd=cwd, capture_output=True, timeout=300)
    timings = []
    for _ in range(2):
        t0 = time.monotonic()
        first = subprocess.run([*TUBEPLAN, *args], cwd=cwd, capture_output=True, text=True, timeout=300)
        timings.append(time.monotonic() - t0)
        assert first.returncode == 0, first.stderr
    total = min(timings)
    outcomes = []
    for delay in np.linspace(0.3, 0.95, count) * total:
        proc = subprocess.Popen([*TUBEPLAN, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        _, err = proc.communicate(timeout=300)
        outcomes.append((round(delay, 2), proc.returncode, err, time.monotonic() - sent))
    return outcomes


def check_interrupted(outcomes):
    """Every run ends by the interrupt (status 130, or killed by SIGINT, which a shell also reports as
    130: CPython does that after an interrupt inside an import), or had finished (0); never a traceback,
    and soon (an interrupted Dask client used to wait a minute at exit)."""
    for delay, status, err, after in outcomes:
        assert "SystemError" not in err and "Traceback" not in err, (delay, err)
        assert after < 20, (delay, after, err)
        assert status in (0, 130, -signal.SIGINT), (delay, status, err)
        if status == 130:
            assert err.endswith("interrupted\n"), (delay, err)
    assert sum(status != 0 for _, status, _, _ in outcomes) >= len(outcomes) // 2, outcomes


@pytest.mark.slow
def test_ctrl_c_in_execute_exits_130_at_any_moment(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps(PATROL_RUN))
    check_interrupted(interrupt_at_timings(["execute", "-q", str(PATROL), "run.json", "-o", "r.json"], tmp_path))


@pytest.mark.slow
def test_ctrl_c_in_abstract_exits_130_at_any_moment(tmp_path):
    check_interrupted(interrupt_at_timings(["abstract", "-q", str(FIVE), "--workers", "1", "-o", "w.json"], tmp_path))


@pytest.mark.slow
def test_ctrl_c_in_abstract_on_a_dask_cluster_exits_130_at_any_moment(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as lc:
        check_interrupted(interrupt_at_timings(["abstract", "-q", str(FIVE), "--scheduler", lc.scheduler_address,
                                                "-o", "w.json"], tmp_path, count=12))


# -- 17: the pair count and time before a long abstraction; a limit ------------------------------


@pytest.mark.slow
def test_abstract_says_how_many_pairs_and_about_how_long(tmp_path):
    cache = tmp_path / "pairs"
    res = run_cli("abstract", FIVE, "--pairs", "A:B,B:A", "--cache", cache, "--workers", 1, "-o", tmp_path / "a.json")
    assert res.exit_code == 0, res.output
    res = run_cli("abstract", FIVE, "--cache", cache, "--workers", 2, "-o", tmp_path / "w.json")
    assert res.exit_code == 0, res.output
    assert re.search(r"^abstract: 18 pairs to simulate \(2 from cache\); about \d+(\.\d)? s with 2 workers$",
                     res.stderr, re.M), res.stderr
    res = run_cli("abstract", "-q", FIVE, "--pairs", "C:D,D:C", "--workers", 1, "-o", tmp_path / "q.json")
    assert res.exit_code == 0 and res.stderr == ""


def test_more_pairs_than_max_pairs_are_refused_before_any_simulation(tmp_path):
    res = run_cli("abstract", FIVE, "--max-pairs", 19, "--cache", tmp_path / "pairs", "-o", tmp_path / "w.json")
    assert res.exit_code == 2
    assert res.stderr == ("error: 20 pairs to simulate, more than --max-pairs 19; choose pairs with --pairs "
                          "or raise --max-pairs\n")
    assert not (tmp_path / "w.json").exists() and not list((tmp_path / "pairs").glob("*.json"))
    res = run_cli("run", FIVE, "--out", tmp_path / "out", "--max-pairs", 3)
    assert res.exit_code == 2 and "more than --max-pairs 3" in res.stderr
    res = run_cli("abstract", FIVE, "--max-pairs", 0, "-o", tmp_path / "w.json")
    assert res.exit_code == 2 and "Invalid value for '--max-pairs'" in res.stderr


@pytest.mark.slow
def test_two_hundred_regions_are_refused_at_once(tmp_path):
    head = FIVE.read_text().split("regions:")[0]
    head = head.replace("{lower: [-4.5, -3.5], upper: [4.5, 3.5]}", "{lower: [-21, -11], upper: [21, 11]}")
    head = head.replace("position: [-3.0, -2.0]", "position: [-19.0, -9.0]")
    regions = [f"  - {{id: R{i}_{j}, center: [{2 * i - 19}, {2 * j - 9}], radius: 0.4, "
               f"labels: [{'goal' if (i, j) == (5, 5) else ''}]}}" for i in range(20) for j in range(10)]
    mission = tmp_path / "big.yaml"
    mission.write_text(head + "regions:\n" + "\n".join(regions) + '\nspecification: "F goal"\n')
    t0 = time.monotonic()
    res = subprocess.run([*TUBEPLAN, "abstract", str(mission), "-o", str(tmp_path / "w.json")], capture_output=True,
                         text=True, timeout=300)
    took = time.monotonic() - t0
    assert res.returncode == 2
    assert res.stderr == ("error: 39800 pairs to simulate, more than --max-pairs 10000; choose pairs with --pairs "
                          "or raise --max-pairs\n")
    assert took < 20, took
