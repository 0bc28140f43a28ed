"""Access to the grammars shipped with the package."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["grammar_text"]


def grammar_text(name: str) -> str:
    """Return the text of ``grammar/<name>``.

    An installed wheel carries the grammars inside the package (``tubeplan/grammar``); a source
    checkout or an editable install reads them from the top-level ``grammar/`` folder.
    """
    packaged = resources.files("tubeplan").joinpath("grammar", name)
    if packaged.is_file():
        return packaged.read_text(encoding="utf-8")
    source = Path(__file__).resolve().parents[2] / "grammar" / name
    if source.is_file():
        return source.read_text(encoding="utf-8")
    raise FileNotFoundError(f"grammar {name!r} is neither in the package nor beside it")
