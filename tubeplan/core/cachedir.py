"""The user's cache folder: ``TUBEPLAN_CACHE``, else ``XDG_CACHE_HOME``, else ``~/.cache``; tubeplan's part of it."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_root"]


def cache_root() -> Path:
    """``<base>/tubeplan``, the folder under which tubeplan keeps what it can compute again.

    ``<base>`` is ``TUBEPLAN_CACHE`` when set, else ``XDG_CACHE_HOME``, else ``~/.cache``; the path
    is absolute. Nothing is created.
    """
    base = os.environ.get("TUBEPLAN_CACHE") or os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    return Path(os.path.abspath(base)) / "tubeplan"
