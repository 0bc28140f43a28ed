"""The user documentation and the pre-commit hook: links resolve, formulas parse, the hook works."""
from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import yaml
from helpers import FIXTURES, GOOD

from tubeplan.model import mitl

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
HOOKS = ROOT / ".pre-commit-hooks.yaml"
BAD = FIXTURES / "bad" / "unknown_key.yaml"

#: The folders and files whose text may refer to the docs.
SCANNED = ["tubeplan", "tests", "missions", "grammar", "benchmarks", "docs", ".ci", "README.md",
           ".pre-commit-hooks.yaml"]
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".lark", ".txt", ".toml", ".json", ".cfg", ""}


def scanned_files():
    for name in SCANNED:
        path = ROOT / name
        candidates = [path] if path.is_file() else sorted(path.rglob("*")) if path.is_dir() else []
        for f in candidates:
            if f.is_file() and f.suffix in TEXT_SUFFIXES and "__pycache__" not in f.parts:
                yield f, f.read_text(encoding="utf-8", errors="ignore")


def test_the_docs_exist():
    for name in ("mission.md", "mitl.md", "formats.md", "method.md", "performance.md", "ci.md"):
        assert (DOCS / name).is_file(), name


def test_no_reference_to_an_internal_contract():
    # built from pieces so that this file does not match itself
    banned = ["SPEC" + ".md", "SPEC" + " section"]
    hits = [f"{f.relative_to(ROOT)}: {b}" for f, text in scanned_files() for b in banned if b in text]
    assert not hits, hits


def test_every_docs_path_mentioned_exists():
    missing = sorted({f"{f.relative_to(ROOT)}: {m}" for f, text in scanned_files()
                      for m in re.findall(r"docs/[\w.-]+\.md", text) if not (ROOT / m).is_file()})
    assert not missing, missing


def test_relative_links_in_the_docs_resolve():
    broken = []
    for page in [*sorted(DOCS.glob("*.md")), ROOT / "README.md"]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            if not (page.parent / target.split("#")[0]).exists():
                broken.append(f"{page.name}: {target}")
    assert not broken, broken


def test_the_cookbook_formulas_parse():
    text = (DOCS / "mitl.md").read_text(encoding="utf-8")
    section = text[text.index("## Cookbook"):text.index("## Pitfalls")]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "`" in line]
    formulas = [re.findall(r"`([^`]+)`", row.rsplit("|", 2)[1])[0] for row in rows]
    assert len(formulas) >= 8
    for formula in formulas:
        mitl.parse(formula)


# -- the pre-commit hook --------------------------------------------------------------------------

#: pre-commit's manifest: the keys a hook must and may have.
REQUIRED = {"id", "name", "entry", "language"}
OPTIONAL = {"alias", "files", "exclude", "types", "types_or", "exclude_types", "additional_dependencies",
            "args", "always_run", "fail_fast", "pass_filenames", "description", "language_version",
            "log_file", "minimum_pre_commit_version", "require_serial", "stages", "verbose"}
LANGUAGES = {"conda", "coursier", "dart", "docker", "docker_image", "dotnet", "fail", "golang", "haskell",
             "julia", "lua", "node", "perl", "pygrep", "python", "r", "ruby", "rust", "script", "swift",
             "system", "unsupported", "unsupported_script"}


def hooks():
    data = yaml.safe_load(HOOKS.read_text(encoding="utf-8"))
    assert isinstance(data, list) and data
    return data


def test_the_hook_manifest_follows_the_pre_commit_format():
    ids = [h["id"] for h in hooks()]
    assert len(ids) == len(set(ids))
    for hook in hooks():
        assert isinstance(hook, dict)
        assert REQUIRED <= set(hook), REQUIRED - set(hook)
        assert set(hook) <= REQUIRED | OPTIONAL, set(hook) - REQUIRED - OPTIONAL
        assert all(isinstance(hook[k], str) and hook[k] for k in REQUIRED)
        assert hook["language"] in LANGUAGES
        for key in ("files", "exclude"):
            if key in hook:
                re.compile(hook[key])
        for key in ("types", "types_or", "exclude_types", "args", "additional_dependencies"):
            if key in hook:
                assert isinstance(hook[key], list) and all(isinstance(x, str) for x in hook[key])
        for key in ("pass_filenames", "require_serial", "always_run", "verbose", "fail_fast"):
            if key in hook:
                assert isinstance(hook[key], bool)
    check = next(h for h in hooks() if h["id"] == "tubeplan-check")
    assert check["language"] == "python" and check.get("pass_filenames", True)
    assert "yaml" in check.get("types", []) or re.search(check.get("files", ""), "m.yaml")


def run_hook(*files):
    hook = next(h for h in hooks() if h["id"] == "tubeplan-check")
    command = shlex.split(hook["entry"]) + list(hook.get("args", []))
    if command[0] == "python":
        command[0] = sys.executable  # pre-commit runs it in its own environment with tubeplan installed
    return subprocess.run(command + [str(f) for f in files], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_the_hook_passes_a_good_mission():
    result = run_hook(GOOD)
    assert result.returncode == 0, result.stderr


def test_the_hook_fails_a_bad_mission_with_the_worst_status():
    result = run_hook(GOOD, BAD)
    assert result.returncode == 2
    assert "radus" in result.stderr


def test_the_hook_skips_yaml_that_is_not_a_mission():
    assert run_hook(HOOKS).returncode == 0
    from tubeplan.cli.precommit import main
    assert main(["--strict", str(HOOKS)]) == 2


def test_every_module_path_named_in_the_text_exists():
    """A doc, docstring or message that names ``tubeplan/.../x.py`` or ``tubeplan.layer.module`` names a real one."""
    missing = set()
    for f, text in scanned_files():
        for path in re.findall(r"\btubeplan/(?:[a-z_]+/)*[a-z_][a-z0-9_]*\.py\b", text):
            if not (ROOT / path).is_file():
                missing.add(f"{f.relative_to(ROOT)}: {path}")
        for dotted in re.findall(r"(?<![\w./-])tubeplan\.(?:core|model|logic|control|stages|report|cli)\.[a-z_][a-z0-9_]*", text):
            parts = dotted.split(".")
            if not ((ROOT / "/".join(parts)).with_suffix(".py").is_file() or (ROOT / "/".join(parts)).is_dir()):
                missing.add(f"{f.relative_to(ROOT)}: {dotted}")
    assert sorted(missing) == []
