"""``python -m tubeplan.cli.precommit FILE...``: ``tubeplan check`` on each mission file, for pre-commit.

pre-commit passes every staged YAML file at once, and ``tubeplan check`` takes one mission, so
this runs it once per file and exits with the worst status (2 malformed, 1 infeasible, 0 fine).
A YAML file with no top-level ``tubeplan:`` key is not a mission (a CI workflow, the pre-commit
configuration itself) and is skipped; ``--strict`` checks every file given. See docs/ci.md.
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

_MISSION_KEY = re.compile(rb"^tubeplan[ \t]*:", re.MULTILINE)


def is_mission(path: str) -> bool:
    """Whether ``path`` has a top-level ``tubeplan:`` key (unreadable files count as missions)."""
    try:
        return _MISSION_KEY.search(Path(path).read_bytes()) is not None
    except OSError:
        return True  # let tubeplan check report it


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    strict = "--strict" in args
    files = [a for a in args if a != "--strict"]
    worst = 0
    for path in files:
        if not strict and not is_mission(path):
            continue
        status = subprocess.call([sys.executable, "-m", "tubeplan", "check", "-q", path])
        if status:
            print(f"tubeplan check {path}: exit status {status}", file=sys.stderr)
        worst = max(worst, status)
    return worst


if __name__ == "__main__":
    sys.exit(main())
