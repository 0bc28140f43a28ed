"""Every example output in the documentation is what the tool prints: the documented commands are run
and their output compared with the page.

How a page marks what is checked (README.md and docs/*.md):

- A fenced block whose info string is ``console`` is a terminal session. A line that starts with
  ``$ `` is a command, run by bash; lines that start with ``> `` continue it (a here-document, say);
  the lines after it, up to the next command or the end of the block, are what it prints on stdout
  (a command shows its stderr by ending in ``2>&1``). ``...`` stands for any text within a line,
  and a line that is only ``...`` for any number of lines (timings, hashes, long listings). The exit
  status is not checked unless the block shows it (``echo $?``); each block runs in one shell.
- A fenced ``json`` block right after the comment ``<!-- doctest: FILE [KEY.PATH] -->`` is an
  excerpt of FILE (written by the commands above it on the page), or of the value at KEY.PATH in
  it. ``…`` shortens it: a key ``…`` in an object stands for the keys left out, a last item ``…``
  of a list for the items left out, a value ``…`` for any value, and a string ending in ``…`` for
  any string that starts with what precedes it. A number written with fewer decimals than the file
  holds matches the file's value rounded to that many decimals.
- The comment ``<!-- doctest: slow -->`` marks the rest of the page as slow (whole runs of the
  pipeline): the default test runs the page only up to it, ``pytest -m slow`` the whole page.

The blocks of a page run in order in one scratch folder, in which the repository's ``missions/`` and
``benchmarks/`` are visible, with this environment's ``tubeplan`` and ``python`` first on the path.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SEPARATOR = "\x1edoctest-command-end\x1e"
ELLIPSIS = "…"


@dataclass
class Command:
    text: str
    expected: list = field(default_factory=list)
    line: int = 0


@dataclass
class Block:
    kind: str  # "console" or "json"
    line: int
    commands: list = field(default_factory=list)  # console
    text: str = ""  # json
    source: str = ""  # json: FILE [KEY.PATH]
    slow: bool = False


FENCE = re.compile(r"^(\s*)```(\S*)")
MARKER = re.compile(r"^\s*<!--\s*doctest:\s*(.*?)\s*-->\s*$")


def blocks(page: Path) -> list:
    """The checked blocks of ``page``, in order."""
    lines = page.read_text(encoding="utf-8").splitlines()
    out, slow, marker, i = [], False, None, 0
    while i < len(lines):
        m, fence = MARKER.match(lines[i]), FENCE.match(lines[i])
        if m and m.group(1) == "slow":
            slow = True
        elif m:
            marker = m.group(1)
        elif fence:
            indent, kind = fence.group(1), fence.group(2)
            end = next(j for j in range(i + 1, len(lines)) if lines[j].strip().startswith("```"))
            body = [line[len(indent):] if line.startswith(indent) else line.lstrip() for line in lines[i + 1:end]]
            if kind == "console":
                out.append(Block("console", i + 1, commands=_commands(body, i + 2), slow=slow))
            elif kind == "json" and marker is not None:
                out.append(Block("json", i + 1, text="\n".join(body), source=marker, slow=slow))
            marker, i = None, end
        elif lines[i].strip():
            marker = None  # a marker belongs to the block right below it
        i += 1
    return out


def _commands(body: list, first_line: int) -> list:
    commands: list = []
    for k, line in enumerate(body):
        if line.startswith("$ "):
            commands.append(Command(line[2:], line=first_line + k))
        elif line.startswith("> ") or line == ">":
            assert commands and not commands[-1].expected, f"line {first_line + k}: '>' continues no command"
            commands[-1].text += "\n" + line[2:]
        else:
            assert commands, f"line {first_line + k}: output before the first command"
            commands[-1].expected.append(line)
    return commands


def _pattern(expected: list) -> re.Pattern:
    parts = []
    for line in expected:
        if line.strip() == "...":
            parts.append(r"(?:[^\n]*\n)*?")
        else:
            parts.append(".*?".join(re.escape(piece) for piece in line.rstrip().split("...")) + r"[ \t]*\n")
    return re.compile("".join(parts), re.S)


def _normal(output: str) -> str:
    text = "\n".join(line.rstrip() for line in output.strip("\n").splitlines())
    return text + "\n" if text else ""


def run_console(block: Block, cwd: Path, where: str) -> None:
    script = ["set +e"]
    for c in block.commands:
        # the status survives the separator, so that a following `echo $?` shows the command's
        script += [c.text, "__doctest_status=$?", f"printf '\\n{SEPARATOR}\\n'", "(exit $__doctest_status)"]
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
               COLUMNS="100", NO_COLOR="1")
    done = subprocess.run(["bash", "-c", "\n".join(script)], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=1800)
    outputs = done.stdout.split(f"\n{SEPARATOR}\n")
    for c, got in zip(block.commands, outputs):
        got = _normal(got)
        want = _pattern([line for line in "\n".join(c.expected).strip("\n").splitlines()])
        assert want.fullmatch(got), (f"{where}:{c.line}: `{c.text}` printed\n{got}\ninstead of\n"
                                     + "\n".join(c.expected) + f"\n(stderr of the block: {done.stderr[-3000:]})")


# -- JSON excerpts ------------------------------------------------------------------------------


def _excerpt(text: str):
    """The excerpt's JSON, each bare ``…`` made a string (a key ``…`` where an object expects a key)."""
    out, stack, last, i = [], [], "", 0
    while i < len(text):
        ch = text[i]
        if ch == '"':
            j = i + 1
            while text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append(text[i:j + 1])
            last, i = '"', j + 1
            continue
        if ch == ELLIPSIS:
            key_place = stack and stack[-1] == "{" and last in "{,"
            out.append(f'"{ELLIPSIS}": "{ELLIPSIS}"' if key_place else f'"{ELLIPSIS}"')
            last = '"'
        else:
            if ch in "{[":
                stack.append(ch)
            elif ch in "}]":
                stack.pop()
            out.append(ch)
            if not ch.isspace():
                last = ch
        i += 1
    return json.loads("".join(out), parse_float=_Written, parse_int=_Written)


class _Written(str):
    """A number as the page writes it."""


def matches(doc, real, path="") -> list:
    """Where the excerpt ``doc`` differs from ``real`` (an empty list when it matches)."""
    if doc == ELLIPSIS:
        return []
    if isinstance(doc, _Written):
        if isinstance(real, bool) or not isinstance(real, (int, float)):
            return [f"{path}: {doc} against {real!r}"]
        decimals = len(doc.split(".")[1]) if "." in doc and "e" not in doc.lower() else None
        value = float(doc)
        ok = real == value if decimals is None else round(real, decimals) == round(value, decimals)
        return [] if ok else [f"{path}: {doc} against {real!r}"]
    if isinstance(doc, str):
        if doc.endswith(ELLIPSIS) and isinstance(real, str):
            return [] if real.startswith(doc[:-1]) else [f"{path}: {doc!r} against {real!r}"]
        return [] if doc == real else [f"{path}: {doc!r} against {real!r}"]
    if isinstance(doc, dict):
        if not isinstance(real, dict):
            return [f"{path}: an object against {real!r}"]
        keys = [k for k in doc if k != ELLIPSIS]
        problems = [f"{path}.{k}: missing" for k in keys if k not in real]
        if ELLIPSIS not in doc:
            problems += [f"{path}.{k}: in the file, not on the page" for k in real if k not in doc]
        for k in keys:
            if k in real:
                problems += matches(doc[k], real[k], f"{path}.{k}")
        return problems
    if isinstance(doc, list):
        if not isinstance(real, list):
            return [f"{path}: a list against {real!r}"]
        shortened = bool(doc) and doc[-1] == ELLIPSIS
        items = doc[:-1] if shortened else doc
        if len(real) < len(items) or (not shortened and len(real) != len(items)):
            return [f"{path}: {len(items)} items{' or more' if shortened else ''} against {len(real)}"]
        return [p for k, item in enumerate(items) for p in matches(item, real[k], f"{path}[{k}]")]
    return [] if doc == real else [f"{path}: {doc!r} against {real!r}"]


def check_json(block: Block, cwd: Path, where: str) -> None:
    file, *key = block.source.split()
    value = json.loads((cwd / file).read_text(encoding="utf-8"))
    for part in key[0].split(".") if key else []:
        value = value[part]
    problems = matches(_excerpt(block.text), value, key[0] if key else "")
    assert not problems, f"{where}:{block.line}: the excerpt of {block.source} differs:\n" + "\n".join(problems)


# -- the tests ----------------------------------------------------------------------------------


def run_page(page: Path, tmp_path: Path, slow: bool) -> int:
    for name in ("missions", "benchmarks"):
        (tmp_path / name).symlink_to(ROOT / name)
    ran = 0
    for block in blocks(page):
        if block.slow and not slow:
            break
        where = page.relative_to(ROOT)
        run_console(block, tmp_path, str(where)) if block.kind == "console" else check_json(block, tmp_path, str(where))
        ran += 1
    return ran


FAST = [p for p in PAGES if any(not b.slow for b in blocks(p))]
SLOW = [p for p in PAGES if any(b.slow for b in blocks(p))]


def test_the_docs_carry_checked_examples():
    assert {p.name for p in FAST} >= {"mitl.md", "ci.md"}
    assert {p.name for p in SLOW} >= {"formats.md"}
    assert sum(len(blocks(p)) for p in PAGES) >= 10


@pytest.mark.parametrize("page", FAST, ids=lambda p: p.name)
def test_the_quick_examples_of_a_page_print_what_it_shows(page, tmp_path):
    assert run_page(page, tmp_path, slow=False) >= 1


@pytest.mark.slow
@pytest.mark.parametrize("page", SLOW, ids=lambda p: p.name)
def test_every_example_of_a_page_prints_what_it_shows(page, tmp_path):
    assert run_page(page, tmp_path, slow=True) >= 1


# -- the checker itself -------------------------------------------------------------------------


def test_an_excerpt_matches_only_what_it_shows():
    real = {"a": 1, "b": [1, 2, 3], "c": "31a15c05", "d": 0.019218, "e": {"x": True, "y": None}}
    assert not matches(_excerpt('{"a": 1, "b": [1, …], "c": "31a1…", "d": 0.019, "e": …}'), real)
    assert not matches(_excerpt('{"b": [1, 2, 3], …}'), real)
    assert matches(_excerpt('{"a": 1, …}'), {"a": 2})
    assert matches(_excerpt('{"a": 1}'), {"a": 1, "z": 0})  # a key left out needs the "…"
    assert matches(_excerpt('{"b": [1, 2], …}'), real)  # a list left short needs the "…"
    assert matches(_excerpt('{"c": "31b…", …}'), real)
    assert matches(_excerpt('{"d": 0.018, …}'), real)
    assert matches(_excerpt('{"d": 0.0193, …}'), real)
    assert matches(_excerpt('{"a": 1.0, …}'), {"a": True})


def test_console_output_patterns():
    assert _pattern(["satisfied"]).fullmatch("satisfied\n")
    assert not _pattern(["satisfied"]).fullmatch("violated: F a: why\n")
    assert _pattern(["check: ok in ... s", "...", "done"]).fullmatch("check: ok in 0.7 s\nx\ny\ndone\n")
    assert _pattern(["a", "...", "b"]).fullmatch("a\nb\n")
    assert not _pattern(["a", "b"]).fullmatch("a\nb\nc\n")


def test_the_markers_are_read_as_documented(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("text\n\n```console\n$ cat > f.json <<'EOF'\n> {\"a\": 1}\n> EOF\n$ echo $?\n0\n```\n\n"
                    "<!-- doctest: f.json -->\n```json\n{\"a\": 1}\n```\n\n<!-- doctest: slow -->\n\n"
                    "```console\n$ false\n$ echo $?\n1\n```\n\n```json\n{\"not\": \"checked\"}\n```\n")
    found = blocks(page)
    assert [(b.kind, b.slow) for b in found] == [("console", False), ("json", False), ("console", True)]
    assert found[0].commands[0].text == "cat > f.json <<'EOF'\n{\"a\": 1}\nEOF"
    assert found[0].commands[1].expected == ["0"]
    work = tmp_path / "work"
    work.mkdir()
    for b in found:
        run_console(b, work, "page.md") if b.kind == "console" else check_json(b, work, "page.md")
