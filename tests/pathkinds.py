"""Directory entries of every kind, made where a test names an output, and what became of them.

The kinds: a regular file, a symlink to a file, to a folder, one that leads nowhere, one that leads
to itself, a FIFO, a socket, a null device and a folder. Device nodes need privileges: without them
:func:`make_entry` returns False (the caller skips, or leaves that kind out).
"""
from __future__ import annotations

import os
import socket
import stat
import threading
from pathlib import Path

KINDS = ("file", "link-file", "link-dir", "dangling", "loop", "fifo", "socket", "device", "dir")
NULL_DEVICE = os.makedev(1, 3)
OLD = "old content\n"


def make_entry(kind: str, path: Path) -> bool:
    """Make an entry of ``kind`` at ``path`` (a link's file or folder beside it, named after it)."""
    if kind == "file":
        path.write_text(OLD)
    elif kind == "link-file":
        target = path.with_name(path.name[:40] + ".target")
        target.write_text(OLD)
        path.symlink_to(target.name)
    elif kind == "link-dir":
        target = path.with_name(path.name[:40] + ".folder")
        target.mkdir()
        (target / "kept").write_text(OLD)
        path.symlink_to(target.name)
    elif kind == "dangling":
        path.symlink_to(path.name[:40] + ".missing")
    elif kind == "loop":
        path.symlink_to(path.name)
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "socket":
        here = os.getcwd()
        sock = socket.socket(socket.AF_UNIX)
        try:
            os.chdir(path.parent)  # a socket's address is at most 108 bytes: bind the bare name
            sock.bind(path.name)
        finally:
            os.chdir(here)
            sock.close()
    elif kind == "device":
        try:
            os.mknod(path, 0o666 | stat.S_IFCHR, NULL_DEVICE)
        except PermissionError:
            return False
    elif kind == "dir":
        path.mkdir()
        (path / "kept").write_text(OLD)
    else:
        raise ValueError(kind)
    return True


def snapshot(folder: Path) -> dict:
    """Every entry under ``folder`` (links not followed): relative name -> (kind letter, link text or content)."""
    found = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            st = os.lstat(p)
            mode = stat.filemode(st.st_mode)[0]
            if stat.S_ISLNK(st.st_mode):
                detail = os.readlink(p)
            elif stat.S_ISREG(st.st_mode):
                detail = p.read_bytes()
            else:
                detail = None
            found[str(p.relative_to(folder))] = (mode, detail)
    return found


class FifoReader:
    """Drains a FIFO in a thread (so that a write into it does not wait forever); ``data`` is what came."""

    def __init__(self, path: Path):
        self.path, self.data = path, b""
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        with open(self.path, "rb") as fh:
            self.data = fh.read()

    def close(self):
        """Wait for the reader; one that no writer ever opened is released (and ``data`` stays empty)."""
        self.thread.join(timeout=0.2)
        if self.thread.is_alive():
            try:
                os.close(os.open(self.path, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
            self.thread.join(timeout=10)
