"""Ctrl-C lands anywhere: inside a solver, inside a compiled call, inside a callback Python ignores.

Whatever it lands in, the command ends with status 130 and the one line "interrupted", and a
solver is never stopped half-way by it (a stopped solve would look like a failed transition).
"""
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tubeplan.core.casadi_calls import deferred_sigint

N = 20


class CtrlCAtIteration(ca.Callback):
    """An IPOPT iteration callback that sends this process a SIGINT at iteration ``at``."""

    def __init__(self, at: int):
        ca.Callback.__init__(self)
        self.at, self.calls = at, 0
        self.construct("ctrl_c", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(N)
        return ca.Sparsity(0, 0) if name in ("lam_p", "p") else ca.Sparsity.dense(0)

    def eval(self, arg):
        self.calls += 1
        if self.calls == self.at:
            signal.raise_signal(signal.SIGINT)
        return [0]


def rosenbrock_solver(callback):
    x = ca.SX.sym("x", N)
    f = ca.sum1(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)
    return ca.nlpsol("rosenbrock", "ipopt", {"x": x, "f": f},
                     {"print_time": False, "iteration_callback": callback, "ipopt": {"print_level": 0, "sb": "yes"}})


def test_a_ctrl_c_inside_a_solve_lets_it_finish_and_is_raised_after():
    # without holding it, the Ctrl-C stops IPOPT at once and is lost: a failed solve, no interrupt
    plain = CtrlCAtIteration(3)
    solver = rosenbrock_solver(plain)
    solver(x0=np.full(N, -1.0))
    assert solver.stats()["return_status"] == "User_Requested_Stop" and plain.calls == 3

    held = CtrlCAtIteration(3)
    solver = rosenbrock_solver(held)
    finished = None
    try:
        with deferred_sigint():
            sol = solver(x0=np.full(N, -1.0))
            finished = solver.stats()["return_status"]
        raised = False
    except KeyboardInterrupt:
        raised = True
    assert raised and finished == "Solve_Succeeded" and held.calls > 3
    assert np.allclose(np.array(sol["x"]).ravel(), 1.0, atol=1e-6)  # the minimiser of Rosenbrock's function
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def run_schema_command_with(body: str, prelude: str = "") -> subprocess.CompletedProcess:
    """``tubeplan schema mission`` in a fresh interpreter, with the library's ``schema_text`` replaced by
    ``def schema_text(name): BODY``: a command whose library call does what BODY does. PRELUDE runs
    first."""
    script = "\n".join([
        "import sys, time, weakref",
        "import tubeplan.model.schema",
        "from tubeplan.cli.commands import main",
        textwrap.dedent(prelude),
        "def schema_text(name):",
        textwrap.indent(textwrap.dedent(body), "    "),
        "tubeplan.model.schema.schema_text = schema_text",
        "sys.argv = ['tubeplan', 'schema', 'mission']",
        "main()",
    ])
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)


def test_a_ctrl_c_that_python_turns_into_a_system_error_is_an_interrupt():
    # CPython's report of an interrupt raised inside a compiled call that then returned a value
    res = run_schema_command_with("""
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("<function DM.__array__> returned a result with an exception set") from exc
    """)
    assert (res.returncode, res.stdout, res.stderr) == (130, "", "interrupted\n")


def test_a_ctrl_c_while_click_reads_the_command_line_is_an_interrupt_too():
    # without the group's own handling, click prints "Aborted!" and exits 1
    res = run_schema_command_with("return 'finished\\n'", prelude="""
        import click
        def interrupted(self, ctx, value):
            raise KeyboardInterrupt
        click.Argument.process_value = interrupted
    """)
    assert (res.returncode, res.stdout, res.stderr) == (130, "", "interrupted\n")


def test_a_system_error_of_another_cause_is_not_taken_for_an_interrupt():
    res = run_schema_command_with("raise SystemError('a genuine bug')")
    assert res.returncode == 1 and "Traceback" in res.stderr and "SystemError: a genuine bug" in res.stderr
    assert "interrupted" not in res.stderr


def test_a_ctrl_c_in_a_callback_whose_exceptions_python_ignores_still_interrupts():
    # e.g. the import system's clean-up of a module lock, run when the lock is collected
    res = run_schema_command_with("""
        class Lock:
            pass
        def cleanup(_):
            raise KeyboardInterrupt
        lock = Lock()
        ref = weakref.ref(lock, cleanup)
        del lock
        for _ in range(200):  # the command goes on; the interrupt must reach it
            time.sleep(0.01)
        return "finished\\n"
    """)
    assert (res.returncode, res.stdout, res.stderr) == (130, "", "interrupted\n")


def test_other_ignored_exceptions_are_still_reported_as_python_does():
    res = run_schema_command_with("""
        class Lock:
            pass
        def cleanup(_):
            raise ValueError("in a callback")
        lock = Lock()
        ref = weakref.ref(lock, cleanup)
        del lock
        return "finished\\n"
    """)
    assert res.returncode == 0 and res.stdout == "finished\n"
    assert "Exception ignored in" in res.stderr and "ValueError: in a callback" in res.stderr


@pytest.mark.slow
def test_a_ctrl_c_while_the_command_line_is_imported_ends_without_a_traceback(tmp_path):
    """From the moment the ``tubeplan`` command's entry point runs (the interpreter's own start-up
    before it is Python's business): SIGINT at 25 moments spread over the imports and the start of
    ``tubeplan check``; every run ends by the signal, by status 130 with "interrupted", or finished."""
    mission = Path(__file__).parent.parent / "missions" / "paper-feasible.yaml"
    script = ("import sys; from tubeplan.__main__ import run; sys.argv = ['tubeplan', 'check', %r]; "
              "sys.stdout.write('ready\\n'); sys.stdout.flush(); run()" % str(mission))
    outcomes = []
    for delay in np.linspace(0.002, 0.3, 25):
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, cwd=tmp_path)
        assert proc.stdout.readline() == "ready\n"
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        outcomes.append((round(delay, 3), proc.returncode, err))
    for delay, status, err in outcomes:
        assert "Traceback" not in err and "Exception ignored" not in err, (delay, err)
        assert status in (0, 130, -signal.SIGINT), (delay, status, err)
        if status == 130:
            assert err.endswith("interrupted\n"), (delay, err)
    assert sum(status != 0 for _, status, _ in outcomes) >= 20, outcomes


def test_blocks_nest_and_a_decorated_function_holds_back_every_call_of_its_own():
    done, ctrl_c = [], [True]

    @deferred_sigint()
    def build(depth):
        if depth > 0:
            build(depth - 1)
        elif ctrl_c.pop():
            signal.raise_signal(signal.SIGINT)  # deep inside: held back by every enclosing call
        done.append(depth)

    try:
        build(3)
        raised = False
    except KeyboardInterrupt:
        raised = True
    assert raised and done == [0, 1, 2, 3]  # every level finished, then the interrupt came
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    ctrl_c.append(False)
    build(2)  # nothing stale is left pending: a call without a Ctrl-C raises nothing
    assert done[-3:] == [0, 1, 2]


@pytest.mark.slow
def test_every_casadi_call_of_a_whole_run_holds_ctrl_c_back(tmp_path, monkeypatch):
    """``tubeplan run --workers 1 --trials 4`` in this process with CasADi's entry points watched:
    none is called from the main thread while a Ctrl-C would be raised inside it."""
    import threading

    from click.testing import CliRunner

    from tubeplan.cli.commands import cli
    from tubeplan.control import dynamics, lemma1
    from tubeplan.model import mission

    unheld = []

    def watched(owner, name):
        original = getattr(owner, name)

        def call(*args, **kwargs):
            handler = signal.getsignal(signal.SIGINT)
            if threading.current_thread() is threading.main_thread() and not isinstance(
                    getattr(handler, "__self__", None), deferred_sigint):
                unheld.append(f"{getattr(owner, '__name__', owner)}.{name}")
            return original(*args, **kwargs)

        monkeypatch.setattr(owner, name, call)

    for owner, name in [(ca.Function, "__call__"), (ca.Function, "__init__"), (ca.Function, "map"),
                        (ca.DM, "__init__"), (ca.DM, "__array__"), (ca.DM, "full"), (ca, "nlpsol")]:
        watched(owner, name)
    for cached in (mission._dynamics_functions, dynamics._hold_solver, lemma1._jacobian_map):
        cached.cache_clear()  # built again here, not taken from an earlier test
    patrol = Path(__file__).parent.parent / "missions" / "patrol.yaml"
    res = CliRunner().invoke(cli, ["run", "-q", str(patrol), "--out", str(tmp_path / "out"), "--workers", "1",
                                   "--trials", "4"])
    assert res.exit_code == 0, res.output
    assert not unheld, sorted(set(unheld))
