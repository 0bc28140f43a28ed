"""A seeded fuzzer over the paths tubeplan writes: long names, and entries of every kind at every output.

Every output path of every command is a *slot*: init's FILE (with and without ``--force``), ``-o``
of synth, execute and abstract, ``--export-tba``, ``--export-product`` (and the ``.q`` file beside
an ``.xml``), ``check --plot``, ``execute --html``, ``--plots`` and a figure in it, ``run --out``
and each name ``run`` writes inside its folder (its files, ``plots``, the pair cache and the lock
file). Two generators fill the slots:

- entries: a regular file, a symlink to a file, to a folder, one that leads nowhere, one that
  loops, a FIFO (with a reader), a socket, a null device (when this user may make one), a folder,
  or nothing;
- names: ``a``, ``é``, ``€``, ``🤖`` or a mix of them, from 200 bytes to past 255 (the longest file
  name), and a folder on the way whose name is too long.

Each case runs in this process (:data:`tests.test_fuzz.TIME_LIMIT` at most) and fails when the command
raises (a traceback), hangs, exits with a status the documented behaviour does not give (docs/formats.md:
what an output path may hold), exits 2 without a message naming the path, leaves a temporary or a
staging folder behind, changes the kind of an entry it must write into (a FIFO, a device), or
changes anything it refused or must not follow (a folder's files, a link's text, where a lock
file's link leads). The default slice is a seeded sample of the fast slots; ``pytest -m fuzz``
runs every entry in every slot and :data:`LARGE_NAMES` names.
"""
from __future__ import annotations

import os
import random
import re
import signal
import stat
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner
from pathkinds import KINDS, OLD, FifoReader, make_entry, snapshot
from test_fuzz import TIME_LIMIT, produced  # noqa: F401  (a fixture, used by the tests below)

from tubeplan.cli.commands import cli

FIXTURES = Path(__file__).parent / "fixtures"
NAME_MAX = 255
CHARS = ["a", "é", "€", "\U0001F916", "mix"]
LENGTHS = [200, 240, 250, 254, 255, 256, 300, 1000]
RUN_NAMES = ["check.json", "wts.json", "run.json", "report.json", "report.html", "plots", "cache", ".tubeplan.lock"]
FAST_SLOTS = ["init", "init --force", "synth -o", "synth --export-tba .tck", "synth --export-tba .dot",
              "synth --export-tba .json", "synth --export-product .tck", "synth --export-product .xml",
              "synth --export-product .xml's .q"]
SLICE_ENTRIES = 40
SLICE_NAMES = 30
SLICE_SLOW = 6  # of the other slots but the figures' and the page's (seconds each), in the default slice
LARGE_NAMES = 300
LOCATED = re.compile(r"^error: .+?:\d+:\d+: ", re.M)
CLICK_USAGE = re.compile(r"^Error: Invalid value for '[^']+': (File|Directory) '(?P<path>.*)' is a", re.M)


@dataclass
class Slot:
    """An output path of a command: ``args(path, scratch)`` its command line, ``policy`` what it does with an entry."""

    name: str
    suffix: str
    policy: str  # output, exclusive, preview, folder, run-folder, run-entry
    seconds: float  # about how long a case takes


def _slots() -> dict:
    slots = [Slot("init", ".yaml", "exclusive", 0.05), Slot("init --force", ".yaml", "output", 0.05),
             Slot("synth -o", ".json", "output", 0.1)]
    slots += [Slot(f"synth --export-tba {s}", s, "output", 0.2) for s in (".tck", ".dot", ".json")]
    slots += [Slot(f"synth --export-product {s}", s, "output", 0.2) for s in (".tck", ".xml")]
    slots += [Slot("synth --export-product .xml's .q", ".q", "output", 0.2)]  # the query file beside it
    slots += [Slot(f"check --plot {s}", s, "preview", 2.5) for s in (".png", ".svg")]
    slots += [Slot("execute -o", ".json", "output", 2), Slot("execute --html", ".html", "output", 3),
              Slot("execute --plots", "", "folder", 5), Slot("execute --plots/workspace.png", ".png", "preview", 8),
              Slot("abstract -o", ".json", "output", 2),
              Slot("run --out", "", "run-folder", 1.5)]
    slots += [Slot(f"run --out/{n}", "", "run-entry", 1.5) for n in RUN_NAMES]
    return {s.name: s for s in slots}


SLOTS = _slots()


def _args(slot: Slot, path: Path, files: dict, scratch: Path) -> list:
    """The command line of ``slot`` writing ``path``; other outputs go to ``scratch``."""
    mission, wts, run = files["mission"], files["wts"], files["run"]
    name = slot.name
    if name == "init":
        return ["init", path]
    if name == "init --force":
        return ["init", "--force", path]
    if name == "synth -o":
        return ["synth", "-q", wts, "-o", path]
    if name == "synth --export-product .xml's .q":
        return ["synth", "-q", wts, "-o", scratch / "run.json", "--export-product", path.with_suffix(".xml")]
    if name.startswith("synth --export"):
        return ["synth", "-q", wts, "-o", scratch / "run.json", name.split()[1], path]
    if name.startswith("check --plot"):
        return ["check", mission, "--plot", path]  # not -q: its warnings are what is looked at
    if name == "execute -o":
        return ["execute", "-q", mission, run, "-o", path]
    if name == "execute --html":
        return ["execute", "-q", mission, run, "-o", scratch / "report.json", "--html", path]
    if name == "execute --plots":
        return ["execute", "-q", mission, run, "-o", scratch / "report.json", "--plots", path]
    if name == "execute --plots/workspace.png":  # not -q: a figure not written is a warning
        return ["execute", mission, run, "-o", scratch / "report.json", "--plots", path.parent]
    if name == "abstract -o":
        return ["abstract", "-q", mission, "--pairs", "A:C", "--workers", "1", "-o", path]
    if name.startswith("run --out"):
        return ["run", "-q", files["infeasible"], "--out", path if name == "run --out" else path.parent,
                "--workers", "1"]
    raise ValueError(name)


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def _invoke(args: list):
    """``(status, output, what went wrong or '')``: one command in this process, within TIME_LIMIT."""
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT)
    try:
        result = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)
    except _Hang:
        return None, "", "hang"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    if isinstance(result.exception, _Hang):
        return None, result.output, "hang"
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        return result.exit_code, result.output, f"traceback {type(result.exception).__name__}: {result.exception}"
    if "Traceback" in result.output:
        return result.exit_code, result.output, "traceback"
    return result.exit_code, result.output, ""


def _names_the_path(output: str, path: Path) -> bool:
    """Whether the exit-2 message is ``error: PATH: ...`` about ``path`` (or a folder on its way, or a file it
    names with a line), or click's usage message about it."""
    for line in output.splitlines():
        if line.startswith("error: ") and (str(path) in line or str(path.parent) in line or LOCATED.match(line)):
            return True
        usage = CLICK_USAGE.match(line)
        if usage and usage["path"] == str(path):
            return True
    return False


# ---------------------------------------------------------------------------------------------
# the cases and what each slot should do


@dataclass
class Case:
    slot: Slot
    kind: str  # an entry kind, "none", or "name"
    name: str  # the file name at the slot
    label: str


def _long_name(length: int, char: str, suffix: str, rng: random.Random) -> str:
    pool = ["a", "é", "€", "\U0001F916"] if char == "mix" else [char]
    room = length - len(suffix.encode())
    out, used = [], 0
    while True:
        c = rng.choice(pool)
        if used + len(c.encode()) > room:
            break
        out.append(c)
        used += len(c.encode())
    return "".join(out) + "x" * (room - used) + suffix


def entry_cases(slots, rng: random.Random, count=None) -> list:
    cases = [Case(s, k, f"out{s.suffix}", f"{s.name} at {k}") for s in slots for k in (*KINDS, "none")]
    return cases if count is None else rng.sample(cases, min(count, len(cases)))


def name_cases(slots, rng: random.Random, count: int) -> list:
    cases = []
    for i in range(count):
        slot = rng.choice(slots)
        length, char = rng.choice(LENGTHS + [NAME_MAX] * 2), rng.choice(CHARS)
        if slot.policy == "run-entry":  # the folder's name is the long one
            slot = SLOTS["run --out"]
        elif slot.name == "execute --plots/workspace.png":
            slot = SLOTS["execute --plots"]
        name = _long_name(length, char, slot.suffix, rng)
        deep = i % 7 == 6  # now and then a folder on the way has the long name
        cases.append(Case(slot, "deep" if deep else "name", name, f"{slot.name} named {len(name.encode())} bytes "
                          f"of {char!r}{' (a folder on the way)' if deep else ''}"))
    return cases


def _expected(case: Case, too_long: bool) -> set:
    """The statuses the documented behaviour allows."""
    policy, kind = case.slot.policy, case.kind
    if kind in ("name", "deep"):
        if policy == "preview":
            return {0}
        if policy == "folder":
            return {0}  # the figures, or a warning that they are not written
        if policy == "run-folder":
            return {2} if too_long else {1}
        return {2} if too_long else {0}
    refused = kind in ("link-dir", "dir", "socket", "loop")
    if policy == "exclusive":
        return {0} if kind == "none" else {2}
    if policy == "output":
        return {2} if refused else {0}
    if policy == "preview":
        return {0}
    if policy == "folder":
        return {0} if kind in ("none", "dir", "link-dir") else {0, 2}  # click refuses a file as usage
    if policy == "run-folder":
        return {1} if kind in ("none", "dir", "link-dir") else {2}
    name = case.slot.name.split("/", 1)[1]
    if name == "cache":
        return {1} if kind in ("none", "dir", "link-dir") else {2}
    if name == ".tubeplan.lock":
        return {1} if kind in ("none", "file") else {2}
    return {2} if kind == "dir" and name != "plots" else {1}


def run_cases(cases: list, files: dict, tmp: Path) -> tuple:
    """Run ``cases``; return ``(Counter of outcomes, failures)``."""
    counts: Counter = Counter()
    failures = []
    for k, case in enumerate(cases):
        folder = tmp / f"case{k}"
        scratch = tmp / f"scratch{k}"
        folder.mkdir()
        scratch.mkdir()
        slot = case.slot
        if case.kind == "deep":
            path = folder / ("d" * (NAME_MAX + 1)) / case.name
        elif slot.policy == "run-entry":
            path = folder / "out" / slot.name.split("/", 1)[1]
            path.parent.mkdir()
        elif slot.name == "execute --plots/workspace.png":
            path = folder / "plots" / "workspace.png"
            path.parent.mkdir()
        else:
            path = folder / case.name
        if case.kind in KINDS and not make_entry(case.kind, path):
            counts["skipped (no device nodes for this user)"] += 1
            continue
        before = snapshot(folder)
        reader = FifoReader(path) if case.kind == "fifo" and slot.policy in ("output", "preview") else None
        status, output, wrong = _invoke(_args(slot, path, files, scratch))
        if reader is not None:
            reader.close()
        counts["cases"] += 1
        why = _judge(case, path, folder, before, status, output, wrong, reader)
        if why:
            counts[why.split(":")[0]] += 1
            failures.append(f"{case.label}: {why}")
    return counts, failures


def _judge(case, path, folder, before, status, output, wrong, reader) -> str:
    """'' when the case behaved, else 'CATEGORY: details'."""
    if wrong == "hang":
        return "hangs: over the time limit"
    if wrong:
        return f"tracebacks: {wrong}"
    written = [path, path.with_suffix(".xml")] if case.slot.suffix == ".q" else [path]  # the .q's .xml too
    too_long = any(len(os.fsencode(part)) > NAME_MAX for p in written for part in p.parts)
    if status not in _expected(case, too_long):
        return f"wrong statuses: {status}, expected {sorted(_expected(case, too_long))}: {output.strip()[-300:]}"
    if status == 2 and not _names_the_path(output, path):
        return f"unlocated messages: {output.strip().splitlines()[-1:] if output.strip() else output!r}"
    after = snapshot(folder)
    left = [n for n in after if Path(n).name.endswith(".tmp") or ".tubeplan-staging." in n]
    if left:
        return f"wrong effects: left behind {left}"
    return _effect(case, path, folder, before, after, status, output, reader)


def _is_file(path: Path) -> bool:
    """Whether a regular file is at ``path`` itself (not a link to one)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def _effect(case, path, folder, before, after, status, output, reader) -> str:
    policy, kind = case.slot.policy, case.kind
    rel = str(path.relative_to(folder))
    if case.slot.name == "execute --plots/workspace.png":  # the other figures are written beside it
        before, after = ({k: v for k, v in d.items() if k.startswith(rel)} for d in (before, after))
    if status == 2 or re.search(r"^warning: (preview|figures|figure workspace) not written", output, re.M):
        if after != before:  # refused: everything as it was
            changed = sorted(set(after.items()) ^ set(before.items()), key=str)
            return f"wrong effects: refused but changed {[c[0] for c in changed][:4]}"
        return ""
    if kind in ("name", "deep"):
        if policy in ("output", "exclusive", "preview") and not _is_file(path):
            return "wrong effects: not written"
        return ""
    if policy in ("output", "exclusive", "preview"):
        if kind in ("fifo", "device", "socket", "dir", "link-dir", "loop"):
            if after.get(rel) != before.get(rel):
                return f"wrong effects: the {kind} became {after.get(rel, ('missing',))[0]}"
            if kind == "fifo" and reader is not None and not reader.data:
                return "wrong effects: nothing came down the FIFO"
        elif kind in ("link-file", "dangling"):
            if after.get(rel) != before.get(rel):
                return "wrong effects: the link itself was replaced"
            target = path.parent / os.readlink(path)
            if not target.is_file() or target.read_text(errors="replace") == OLD:
                return "wrong effects: the link's file was not written"
        elif not _is_file(path) or path.read_text(errors="replace") == OLD:
            return "wrong effects: the file was not written"
        return ""
    if policy == "folder" and kind in ("dir", "link-dir"):
        if not (path / "kept").is_file():
            return "wrong effects: a file in the figures folder went"
        return ""
    if policy in ("run-entry", "run-folder"):
        out = path if policy == "run-folder" else path.parent
        if not _is_file(out / "check.json"):
            return "wrong effects: no check.json"
        for name, (mode, detail) in before.items():  # a link's file or folder, beside the entry: untouched
            if Path(name).name.endswith((".target", ".folder")) and after.get(name) != (mode, detail):
                return f"wrong effects: {name} changed through a link"
            if name.endswith(".folder/kept") and after.get(name) != (mode, detail):
                return f"wrong effects: {name} changed through a link"
    return ""


# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def files(produced, tmp_path_factory):  # noqa: F811
    folder = tmp_path_factory.mktemp("paths")
    text = (FIXTURES / "five.yaml").read_text()
    assert "center: [-3.0, 2.0]" in text
    infeasible = folder / "infeasible.yaml"  # regions A and B too close: run stops at check, exit 1
    infeasible.write_text(text.replace("center: [-3.0, 2.0]", "center: [-3.0, -0.9]"))
    return dict(produced, infeasible=infeasible)


def _report(counts: Counter, failures: list, label: str) -> None:
    kinds = ("tracebacks", "hangs", "unlocated messages", "wrong statuses", "wrong effects")
    print(f"\n{label}: {counts['cases']} cases, " + ", ".join(f"{counts[k]} {k}" for k in kinds)
          + "".join(f", {v} {k}" for k, v in counts.items() if k.startswith("skipped")))
    assert failures == [], "\n".join(failures[:25])


def test_fuzz_paths_slice(files, tmp_path):
    rng = random.Random("paths-1")
    fast = [SLOTS[n] for n in FAST_SLOTS]
    slow = [s for s in SLOTS.values() if s.name not in FAST_SLOTS and s.seconds < 5 and s.name != "execute --html"]
    cases = entry_cases(fast, rng, SLICE_ENTRIES) + name_cases(fast, rng, SLICE_NAMES) \
        + entry_cases(slow, rng, SLICE_SLOW)
    counts, failures = run_cases(cases, files, tmp_path)
    _report(counts, failures, "paths fuzz (slice)")


#: The large run's cases in this many shards, each a test, so that ``pytest -n`` spreads them.
LARGE_SHARDS = 4


@pytest.mark.fuzz
@pytest.mark.parametrize("shard", range(LARGE_SHARDS))
def test_fuzz_paths_large(files, tmp_path, shard):
    rng = random.Random("paths-2")
    slots = list(SLOTS.values())
    cases = entry_cases(slots, rng) + name_cases(slots, rng, LARGE_NAMES)
    counts, failures = run_cases(cases[shard::LARGE_SHARDS], files, tmp_path)
    _report(counts, failures, f"paths fuzz (large, shard {shard + 1} of {LARGE_SHARDS})")


def test_the_generators_reach_every_slot_and_kind():
    rng = random.Random(0)
    slots = list(SLOTS.values())
    cases = entry_cases(slots, rng)
    assert {(c.slot.name, c.kind) for c in cases} == {(s.name, k) for s in slots for k in (*KINDS, "none")}
    names = name_cases(slots, rng, LARGE_NAMES)
    lengths = Counter(len(c.name.encode()) > NAME_MAX for c in names)
    assert lengths[True] > 50 and lengths[False] > 50
    assert any(ord(ch) > 0xFFFF for c in names for ch in c.name) and any(c.kind == "deep" for c in names)
    assert all(len(c.name.encode()) in LENGTHS for c in names)
