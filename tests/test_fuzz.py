"""A seeded mutation fuzzer over every input tubeplan reads: no traceback, no hang, every error located.

Mission files (the example missions and the good fixtures) go to ``check``; WTS files to ``synth``;
run files to ``evaluate`` and ``execute``; report files, which no command reads, to ``synth`` and
``evaluate`` as the wrong kind of file. Each case is one mutation of one file: a line deleted,
duplicated or reindented; a number made huge, negative, NaN or a string; a key renamed; unicode or
control characters inserted; the text truncated; a random token put into a formula or an
expression; or a value nested deep. A case fails when the command raises (a traceback), takes
longer than :data:`TIME_LIMIT`, exits with a status other than 0, 1 or 2, or exits 2 with a message
that does not start ``error: FILE:LINE:COL:``.

The default slice (``FUZZ_CASES`` cases per kind of file, a fixed seed) runs with every ``pytest``;
``pytest -m fuzz`` runs :data:`LARGE_CASES` per kind, as CI does.
"""
from __future__ import annotations

import json
import random
import re
import signal
from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = Path(__file__).parent / "fixtures"
MISSION_FILES = sorted((ROOT / "missions").glob("*.yaml")) + sorted((FIXTURES / "missions" / "good").glob("*.yaml")) \
    + [FIXTURES / "five.yaml", FIXTURES / "corridor.yaml"]
FUZZ_CASES = 40
LARGE_CASES = 350
TIME_LIMIT = 60  # seconds per case: far more than any legitimate case here needs
LOCATED = re.compile(r"^error: .+?:\d+:\d+: ", re.M)

NUMBERS = ["1e308", "1e400", "-1e400", "-5", "0", "-0.0", ".nan", "NaN", ".inf", "'abc'", "\"12\"", "true", "null",
           "99999999999999999999999999999999999999", "1" * 400, "0x1F", "1_000", "[]", "{}", "2.5.1"]
UNICODE = ["\u00e9", "\u202e", "\x00", "\x1b[31m", "\ud7ff", "\u2028", "\t", "\r", "\ufeff", "\U0001F916", "\\",
           "\x7f", "ß"]
TOKENS = ["&", "|", "U[", "(", "))", "F[1,", "G[3,2]", "X", "!", "->", "<->", "x^^2", "/0", "exp(", ",", "inf",
          "[0,inf]", "1e999", "pi(", "t", "until", "\u25c7", "F[0.1.2]"]


def _numbers(text):
    return list(re.finditer(r"(?<![\w.])-?\d+(\.\d+)?([eE][+-]?\d+)?(?![\w.])", text))


def mutate(text: str, rng: random.Random) -> str:
    lines = text.split("\n")
    kind = rng.choice(["delete", "duplicate", "reindent", "number", "rename", "unicode", "truncate", "token",
                       "nest", "number", "token", "swap"])
    i = rng.randrange(len(lines))
    if kind == "delete":
        del lines[i]
    elif kind == "duplicate":
        lines.insert(i, lines[i])
    elif kind == "reindent":
        lines[i] = " " * rng.choice([0, 1, 3, 5, 8]) + lines[i].lstrip()
    elif kind == "swap" and len(lines) > 1:
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "number":
        found = _numbers(text)
        if found:
            m = rng.choice(found)
            return text[:m.start()] + rng.choice(NUMBERS) + text[m.end():]
    elif kind == "rename":
        keys = list(re.finditer(r"([A-Za-z_]+)(\"?\s*:)", text))
        if keys:
            m = rng.choice(keys)
            return text[:m.start(1)] + m.group(1) + rng.choice(["_x", "X", "", "2"]) + text[m.end(1):]
    elif kind == "unicode":
        pos = rng.randrange(len(text) + 1)
        return text[:pos] + rng.choice(UNICODE) + text[pos:]
    elif kind == "truncate":
        return text[:rng.randrange(len(text) + 1)]
    elif kind == "token":
        quoted = list(re.finditer(r"\"([^\"\n]*)\"", text))
        if quoted:
            m = rng.choice(quoted)
            inner = m.group(1)
            pos = rng.randrange(len(inner) + 1)
            return text[:m.start(1)] + inner[:pos] + rng.choice(TOKENS) + inner[pos:] + text[m.end(1):]
    elif kind == "nest":
        depth = rng.choice([50, 150, 600, 3000])
        found = _numbers(text)
        if found:
            m = rng.choice(found)
            return text[:m.start()] + "[" * depth + m.group(0) + "]" * depth + text[m.end():]
    return "\n".join(lines)


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def run_case(args: list, label: str) -> str:
    """Run one CLI case in this process; return '' when it behaved, else what went wrong."""
    runner = CliRunner()
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT)
    try:
        result = runner.invoke(cli, args, catch_exceptions=True)
    except _Hang:
        return f"{label}: hang (over {TIME_LIMIT} s)"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    output = result.output
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        if isinstance(result.exception, _Hang):
            return f"{label}: hang (over {TIME_LIMIT} s)"
        return f"{label}: traceback {type(result.exception).__name__}: {result.exception}"
    if "Traceback" in output:
        return f"{label}: traceback in the output"
    if result.exit_code not in (0, 1, 2):
        return f"{label}: exit status {result.exit_code}"
    if result.exit_code == 2 and not LOCATED.search(output):
        return f"{label}: unlocated: {output.strip().splitlines()[:1]}"
    return ""


@pytest.fixture(scope="module")
def produced(tmp_path_factory):
    """WTS, run and report files made by tubeplan itself on a small mission."""
    folder = tmp_path_factory.mktemp("produced")
    mission = folder / "five.yaml"
    mission.write_text((FIXTURES / "five.yaml").read_text())
    wts = folder / "wts.json"
    assert CliRunner().invoke(cli, ["abstract", "-q", str(mission), "--pairs", "A:C,C:A", "--workers", "1",
                                    "-o", str(wts)]).exit_code == 0
    run = folder / "run.json"
    assert CliRunner().invoke(cli, ["synth", "-q", str(wts), "-o", str(run)]).exit_code == 0
    report = folder / "report.json"
    assert CliRunner().invoke(cli, ["execute", "-q", str(mission), str(run), "-o", str(report)]).exit_code == 0
    return {"mission": mission, "wts": wts, "run": run, "report": report}


def _cases(kind: str, count: int, produced: dict, tmp: Path, seed: int) -> list:
    rng = random.Random(f"{kind}-{seed}")
    out = []
    for k in range(count):
        if kind == "mission":
            source = rng.choice(MISSION_FILES)
        else:
            source = produced[kind]
        text = mutate(source.read_text(encoding="utf-8"), rng)
        path = tmp / f"{kind}-{k}{source.suffix}"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        if kind == "mission":
            out.append((["check", "-q", str(path)], f"check {source.name} #{k}"))
        elif kind == "wts":
            out.append((["synth", "-q", str(path), "-o", str(tmp / "out.json")], f"synth wts #{k}"))
        elif kind == "run":
            out.append((["evaluate", str(path)], f"evaluate run #{k}"))
            if k % 3 == 0:  # execute replays: the slowest of the commands
                out.append((["execute", "-q", str(produced["mission"]), str(path), "-o", str(tmp / "rep.json")],
                            f"execute run #{k}"))
        else:
            out.append((["synth", "-q", str(path), "-o", str(tmp / "out.json")], f"synth report #{k}"))
            out.append((["evaluate", str(path)], f"evaluate report #{k}"))
    return out


def _fuzz(kind, count, produced, tmp_path):
    failures = [why for args, label in _cases(kind, count, produced, tmp_path, 1) if (why := run_case(args, label))]
    assert failures == [], "\n".join(failures[:20])


@pytest.mark.parametrize("kind", ["mission", "wts", "run", "report"])
def test_fuzz_slice(kind, produced, tmp_path):
    _fuzz(kind, FUZZ_CASES, produced, tmp_path)


@pytest.mark.fuzz
@pytest.mark.parametrize("kind", ["mission", "wts", "run", "report"])
def test_fuzz_large(kind, produced, tmp_path):
    _fuzz(kind, LARGE_CASES, produced, tmp_path)


def test_the_mutator_changes_every_kind_of_file(produced):
    rng = random.Random(0)
    for source in [MISSION_FILES[0], produced["wts"], produced["run"], produced["report"]]:
        text = source.read_text()
        changed = sum(mutate(text, rng) != text for _ in range(50))
        assert changed >= 40
    json.loads(produced["run"].read_text())  # the produced files themselves are valid JSON
