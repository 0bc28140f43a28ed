"""Temporary files named after the process that writes them, so that a later run can remove stale ones.

A temporary next to ``NAME`` is called ``.NAME.HOST-PID-N.tmp``; when that would be longer than a
file name may be (255 bytes), ``NAME`` is cut to fit and followed by ``~`` and 16 hex digits of its
hash, so that a temporary fits whenever the file it is for does. A process killed with ``kill -9``
cannot remove its temporaries; the next run removes those of processes of this host that no longer
exist (and, for names without a pid, those older than a day). Temporaries of live processes and of
other hosts sharing the folder are left alone, except by age.
"""
from __future__ import annotations

import hashlib
import itertools
import os
import re
import shutil
import socket
import time
from pathlib import Path

__all__ = ["temporary_path", "remove_stale", "pid_alive", "write_atomic"]

#: Temporaries without a writer's pid (from older versions) are removed after this many seconds.
UNNAMED_AGE = 86400.0

#: The longest file name, in bytes, when the folder's file system does not say (Linux's NAME_MAX).
NAME_MAX = 255

_HOST = (re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname()) or "host")[:64]
_COUNTER = itertools.count()
_NAMED = re.compile(r"\.(?P<host>[A-Za-z0-9_-]+)-(?P<pid>\d+)-\d+\.tmp$")


def _name_max(folder: Path) -> int:
    try:
        return min(os.pathconf(folder, "PC_NAME_MAX"), NAME_MAX)
    except (OSError, ValueError):  # a folder not made yet, or a system that does not say
        return NAME_MAX


def _shortened(name: str, room: int) -> str:
    """``name`` when it takes at most ``room`` bytes, else its start and ``~`` and 16 hex digits of its hash."""
    encoded = os.fsencode(name)
    if len(encoded) <= room:
        return name
    digest = hashlib.sha256(encoded).hexdigest()[:16]
    keep = max(room - len(digest) - 1, 0)
    while keep and (encoded[keep] & 0xC0) == 0x80:  # not inside a UTF-8 character
        keep -= 1
    return f"{os.fsdecode(encoded[:keep])}~{digest}"


def temporary_path(path) -> Path:
    """A fresh temporary name next to ``path``: ``.NAME.HOST-PID-N.tmp``, ``NAME`` shortened when the
    whole would be longer than a file name may be."""
    path = Path(path)
    tail = f".{_HOST}-{os.getpid()}-{next(_COUNTER)}.tmp"
    room = _name_max(path.parent) - 1 - len(tail)
    return path.with_name(f".{_shortened(path.name, room)}{tail}")


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (a zombie counts as gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return True


def _stale(path: Path, now: float) -> bool:
    match = _NAMED.search(path.name)
    if match is not None and match["host"] == _HOST:
        return not pid_alive(int(match["pid"]))
    try:
        return now - path.lstat().st_mtime > UNNAMED_AGE
    except OSError:
        return False


def remove_stale(folder) -> int:
    """Remove the stale ``*.tmp`` files and folders directly in ``folder``; return how many."""
    removed, now = 0, time.time()
    try:
        candidates = [p for p in Path(folder).iterdir() if p.name.endswith(".tmp")]
    except OSError:
        return 0
    for path in candidates:
        if not _stale(path, now):
            continue
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
            removed += 1
        except OSError:
            pass  # removed meanwhile by another run, or not ours to remove
    return removed


def write_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary in the same folder and a rename.

    Raises ``OSError``; the temporary never outlives a failure or an interruption of this process.
    """
    path = Path(path)
    tmp = temporary_path(path)
    try:
        with open(tmp, "x", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
