"""A seeded fuzzer over the values inside inputs, with an expected exit status for every case.

Four generators, each with its oracle:

- **hostile terms in expressions**: a term that is not finite somewhere (``log(t)``, ``1/(x+3)``,
  ``0/0``, ``1e999``, ``exp(t)`` ...) added to the disturbance must make ``check`` exit 1 with
  ``disturbance-not-finite``; added to ``f``, exit 1. A huge but finite term (``1e300``,
  ``1e200*x``) in the disturbance is a warning (exit 0); in ``f`` it may leave no tube (0 or 1);
  never 2, never a traceback.
- **flat associative chains**: sums of 50 to 2,000 terms in the disturbance, and chains of 101 to
  400 operands of ``&`` or ``|`` in a formula, are legal whatever their length (exit 0 from
  ``check``, ``synth`` and ``evaluate``).
- **JSON duplicate keys**: a key of a WTS or run file repeated in its object, with another value:
  exit 2, located at the second one.
- **--debug beside every error case**: each case above and of the mutation fuzzer
  (:mod:`test_fuzz`) that ends in an error is run again with ``--debug``: the same status, and
  a traceback only where there is an error to trace.

A case fails on a traceback without ``--debug``, a hang, an exit 2 whose message is not located
(``error: FILE:LINE:COL:``) or a status other than the oracle's. The default slice runs with
every ``pytest``; ``pytest -m fuzz`` runs the large one, as CI does.
"""
from __future__ import annotations

import json
import random
import re
import signal
import warnings
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_fuzz import LOCATED, TIME_LIMIT, _cases

from tubeplan.cli.commands import cli

FIXTURES = Path(__file__).parent / "fixtures"
SMALL_CASES = 3
LARGE_CASES = 40
LARGE_CHAIN_CASES = 12  # a check of a sum of 600 terms takes seconds

MISSION = """\
tubeplan: 1
workspace: {lower: [-3, -3], upper: [3, 3]}
robot: {radius: 0.1, initial: {position: [-2, -2]}}
dynamics: {position: [x, y], velocity: [vx, vy], input: [ux, uy],
  f: ["F0", "F1"], disturbance: ["D0", "D1"], disturbance_bound: 0.075}
constraints: {velocity: {lower: [-2, -2], upper: [2, 2]}, input: {lower: [-1.5, -1.5], upper: [1.5, 1.5]}}
nmpc: {sampling_time: 0.1, horizon: 1.0}
regions: [{id: home, center: [-2, -2], radius: 0.5}, {id: a, center: [-2, 0], radius: 0.5, labels: [a]}]
specification: "G F a"
"""
F = ["ux - 0.5*vx", "uy - 0.5*vy"]
D = ["0.03*sin(2*t)", "0.03*cos(t)"]

#: Terms not finite somewhere over the mission's boxes (x, y in [-3, 3], ...), without the time...
NOT_FINITE = ["1/0", "0/0", "sqrt(-1)", "exp(1000)", "1e999", "10^400", "1/(x+3)", "log(y+3)", "sqrt(vx)",
              "(-1)^0.5", "0^(-1)", "log(0)", "1e308*1e308", "x/(vy-vy)", "1/(ux+1.5)"]
#: ... and with it, on 0 <= t <= 1e5 s (only the disturbance may use t).
NOT_FINITE_IN_TIME = ["log(t)", "1/t", "sqrt(t-1)", "exp(t)", "1/(t-5)", "exp(exp(t))", "log(t - 3*x - 9)"]
#: Terms that are finite everywhere there, but huge.
HUGE = ["1e300", "1e200*x", "-1e250", "1e150*ux"]
HUGE_IN_TIME = ["1e300*sin(t)", "tan(t)"]  # tan: huge near its poles, which no double hits


def mission_text(f=F, d=D) -> str:
    text = MISSION
    for i, e in enumerate(f):
        text = text.replace(f'"F{i}"', json.dumps(e))
    for i, e in enumerate(d):
        text = text.replace(f'"D{i}"', json.dumps(e))
    return text


class _Hang(BaseException):
    pass


def _alarm(signum, frame):
    raise _Hang()


def status_and_output(args: list) -> tuple:
    """``(status, output, exception)`` of one CLI case in this process, within TIME_LIMIT (status None: hung)."""
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT)
    try:
        with warnings.catch_warnings(record=True) as caught:  # what a user's stderr would show
            warnings.simplefilter("always")
            result = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)
    except _Hang:
        return None, "", None
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    shown = "".join(f"\n{w.category.__name__}: {w.message}" for w in caught if issubclass(w.category, RuntimeWarning))
    return result.exit_code, result.output + shown, result.exception


def judged(args: list, label: str, expected: set) -> tuple:
    """Run one case: ``(why, output)``, ``why`` '' when it behaved and ended with a status in ``expected``."""
    status, output, exc = status_and_output(args)
    if status is None:
        return f"{label}: hang (over {TIME_LIMIT} s)", output
    if exc is not None and not isinstance(exc, SystemExit):
        return f"{label}: traceback {type(exc).__name__}: {exc}", output
    if "Traceback" in output:
        return f"{label}: traceback in the output", output
    if "RuntimeWarning" in output:
        return f"{label}: a raw numpy warning: {output.split('RuntimeWarning', 1)[1][:80]}", output
    if status == 2 and not LOCATED.search(output):
        return f"{label}: unlocated: {output.strip().splitlines()[:1]}", output
    if status not in expected:
        return f"{label}: exit status {status}, expected {sorted(expected)}", output
    return "", output


# -- the generators -----------------------------------------------------------------------------


def expression_cases(count: int, tmp: Path, rng: random.Random) -> list:
    """``(args, label, expected statuses, finding code or None)`` of hostile terms in f and d."""
    out = []
    for k in range(count):
        where_ = rng.choice(["disturbance", "f"])
        kind = rng.choice(["not finite", "not finite", "huge"])
        timed = where_ == "disturbance"  # f is time-invariant: a t in it is a malformed mission
        pool = {"not finite": NOT_FINITE + (NOT_FINITE_IN_TIME if timed else []),
                "huge": HUGE + (HUGE_IN_TIME if timed else [])}[kind]
        term = rng.choice(pool)
        i = rng.randrange(2)
        f, d = list(F), list(D)
        target = d if where_ == "disturbance" else f
        target[i] = rng.choice([f"{target[i]} + {term}", f"{term} + {target[i]}", f"{target[i]} - 0.001*{term}"])
        path = tmp / f"expr-{k}.yaml"
        path.write_text(mission_text(f, d))
        if kind == "not finite":
            expected, code = {1}, "disturbance-not-finite" if where_ == "disturbance" else None
        else:
            expected, code = ({0} if where_ == "disturbance" else {0, 1}), None
        out.append((["check", "--json", path], f"{where_}[{i}] with {term}", expected, code))
    return out


def chain_cases(count: int, tmp: Path, rng: random.Random, run: Path, wts: Path) -> list:
    out = []
    for k in range(count):
        n = rng.choice([50, 98, 101, 300, 600])
        terms = " + ".join(f"{rng.choice(['', '-'])}{0.03 / n:.3g}*sin({j}*t)" for j in range(1, n + 1))
        terms = terms.replace("+ -", "- ")
        path = tmp / f"chain-{k}.yaml"
        path.write_text(mission_text(F, [terms, D[1]]))
        out.append((["check", path], f"a sum of {n} terms", {0}, None))
        m = rng.choice([101, 150, 400])
        op = rng.choice([" & ", " | "])
        formula = op.join([rng.choice(["F a", "G F a", "F[0,20] a", "!a | F a"])] * m)
        command = rng.choice([["evaluate", run], ["synth", wts, "-o", tmp / "chain.run.json"]])
        out.append(([*command, "--formula", formula, "--max-formula-size", "5000"],
                    f"{command[0]}: a chain of {m} operands of {op.strip()}", {0}, None))
    return out


def _json_keys(text: str) -> list:
    return list(re.finditer(r'^(\s*)"([A-Za-z_]+)": ([^\[{\n]+?),?$', text, re.M))


def duplicate_key_cases(count: int, tmp: Path, rng: random.Random, files: dict) -> list:
    out = []
    for k in range(count):
        kind = rng.choice(["wts", "run"])
        text = json.dumps(json.loads(files[kind].read_text()), indent=1)
        m = rng.choice(_json_keys(text))
        copy = f'{m.group(1)}"{m.group(2)}": {rng.choice(["-1", "null", "true", json.dumps("x"), m.group(3)])},\n'
        start = text.rfind("\n", 0, m.start(2)) + 1
        mutated = text[:start] + copy + text[start:]
        path = tmp / f"dup-{k}.json"
        path.write_text(mutated)
        second = mutated[:m.start(2) + len(copy)].count("\n") + 1
        args = ["evaluate", path] if kind == "run" else ["synth", path, "-o", tmp / "dup.run.json"]
        out.append((args, f"{kind}: {m.group(2)} twice (line {second})", {2}, f":{second}:"))
    return out


# -- running them -------------------------------------------------------------------------------


def check_debug(args: list, label: str) -> str:
    """The case once more with ``--debug``: the same status; a traceback only with an error."""
    plain, _, _ = status_and_output(args)
    debug_args = [str(args[0]), "--debug", *map(str, args[1:])]
    status, output, exc = status_and_output(debug_args)
    if exc is not None and not isinstance(exc, SystemExit):
        return f"{label}: --debug: uncaught {type(exc).__name__}: {exc}"
    if status != plain:
        return f"{label}: --debug changes the exit status from {plain} to {status}"
    if status == 2 and "Traceback" not in output:
        return f"{label}: --debug shows no traceback of the error"
    return ""


def run_all(cases: list) -> list:
    failures = []
    for args, label, expected, extra in cases:
        why, output = judged(args, label, expected)
        if not why and extra is not None:
            if extra.startswith(":"):  # the line a duplicate key is reported at
                if not (LOCATED.search(output) and extra in output.split("error: ", 1)[-1].split(" ")[0]):
                    why = f"{label}: not located at the second key: {output.strip()[:160]}"
            elif extra not in output:
                why = f"{label}: no {extra} finding"
        if not why and expected != {0}:
            why = check_debug(args, label)
        if why:
            failures.append(why)
    return failures


@pytest.fixture(scope="module")
def produced(tmp_path_factory):
    """A WTS and a run of the fuzzer's mission, made by tubeplan."""
    folder = tmp_path_factory.mktemp("values")
    path = folder / "m.yaml"
    path.write_text(mission_text())
    assert CliRunner().invoke(cli, ["abstract", "-q", str(path), "--workers", "1", "-o",
                                    str(folder / "wts.json")]).exit_code == 0
    assert CliRunner().invoke(cli, ["synth", "-q", str(folder / "wts.json"), "-o",
                                    str(folder / "run.json")]).exit_code == 0
    return {"mission": path, "wts": folder / "wts.json", "run": folder / "run.json"}


def _generated(kind: str, count: int, produced: dict, tmp: Path) -> list:
    rng = random.Random(f"values-{kind}")
    if kind == "expressions":
        return expression_cases(count, tmp, rng)
    if kind == "chains":
        return chain_cases(count, tmp, rng, produced["run"], produced["wts"])
    return duplicate_key_cases(count, tmp, rng, produced)


@pytest.mark.parametrize("kind", ["expressions", "chains", "duplicate keys"])
def test_fuzz_values_slice(kind, produced, tmp_path):
    failures = run_all(_generated(kind, SMALL_CASES, produced, tmp_path))
    assert failures == [], "\n".join(failures)


@pytest.mark.fuzz
@pytest.mark.parametrize("kind", ["expressions", "chains", "duplicate keys"])
def test_fuzz_values_large(kind, produced, tmp_path):
    failures = run_all(_generated(kind, LARGE_CHAIN_CASES if kind == "chains" else LARGE_CASES, produced, tmp_path))
    assert failures == [], "\n".join(failures)


@pytest.mark.fuzz
@pytest.mark.parametrize("kind", ["mission", "wts", "run"])
def test_debug_beside_every_error_of_the_mutation_fuzzer(kind, produced, tmp_path):
    """Every case of the mutation fuzzer that ends in an error keeps its status with --debug."""
    from test_fuzz import produced as _unused  # noqa: F401  (the other module's fixture is not shared)

    folder = tmp_path / "made"
    folder.mkdir()
    mutated = {"mission": FIXTURES / "five.yaml", "wts": produced["wts"], "run": produced["run"],
               "report": produced["run"]}
    failures = []
    for args, label in _cases(kind, 60, mutated, folder, 2):
        status, _, _ = status_and_output(args)
        if status in (1, 2):
            failures.extend(why for why in [check_debug(args, label)] if why)
    assert failures == [], "\n".join(failures[:20])


def test_the_oracles_can_fail(tmp_path):
    """A disturbance that is not finite, judged as if it were fine, is reported: the oracle bites."""
    path = tmp_path / "m.yaml"
    path.write_text(mission_text(F, ["log(t)", "0"]))
    assert judged(["check", path], "log(t)", {0})[0].endswith("exit status 1, expected [0]")
    assert judged(["check", path], "log(t)", {1})[0] == ""
