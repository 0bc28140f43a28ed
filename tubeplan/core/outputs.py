"""Output files written whole or not at all: checked before long work, put in place by rename.

:func:`ensure_writable` says early, in one message, why a path could not be written;
:func:`open_output` and :func:`write_text_atomic` write a regular file through a temporary in its
folder (:mod:`tubeplan.core.tempfiles`) renamed over it, so that a failure or an interruption
leaves the old file or none, never a truncated one, and write a device, a FIFO or ``/dev/stdout``
in place. A failed write is an :class:`~tubeplan.core.errors.OutputError` (exit status 2).
"""
from __future__ import annotations

import errno
import os
import stat
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

from tubeplan.core.errors import OutputError
from tubeplan.core.streams import STDOUT, write_stdout
from tubeplan.core.tempfiles import temporary_path

__all__ = ["ensure_writable", "open_output", "write_text_atomic"]


def _into_proc(path) -> bool:
    """Whether ``path`` leads, link by link, into ``/proc``: ``/dev/stdout`` is ``/proc/self/fd/1``,
    an open descriptor to write through (its link text names whatever the descriptor is open on)."""
    p = os.path.abspath(path)
    for _ in range(40):  # the kernel's own limit on links followed
        head, tail = os.path.split(p)
        p = os.path.join(os.path.realpath(head), tail)
        if p == "/proc" or p.startswith("/proc/"):
            return True
        if not os.path.islink(p):
            return False
        p = os.path.join(os.path.dirname(p), os.readlink(p))
    return False


def _cannot_write(path, exc: OSError) -> OutputError:
    return OutputError(f"{path}: cannot write: {exc.strerror or exc}")


def _stat(path, shown) -> Optional[os.stat_result]:
    """The status of ``path`` (links followed), or None when nothing is there (nor is its folder).

    Anything else that stops a look at it (a name too long, links that loop, a folder that may not
    be searched) is an :class:`OutputError` about ``shown``: it could not be written either.
    """
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):  # a folder on the way that is a file: said by the caller
        return None
    except OSError as exc:
        raise _cannot_write(shown, exc) from None


def _target(path: Path) -> tuple:
    """``(file, its stat or None, atomic)``: what writing ``path`` writes, and whether by rename.

    Only a regular file, new or old, is replaced by rename, once the links to it are followed (the
    links stay; a link that leads nowhere gets its file made). A device, a FIFO or a descriptor
    under ``/proc`` is written in place: a rename would put a regular file where it was. Links that
    loop and names too long are an :class:`OutputError`, as for a shell's ``>``.
    """
    st = _stat(path, path)
    if (st is not None and not stat.S_ISREG(st.st_mode)) or _into_proc(path):
        return path, st, False
    if os.path.islink(path):
        return Path(os.path.realpath(path)), st, True
    return path, st, True


def _refuse_kind(path, st: Optional[os.stat_result]) -> None:
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{path}: is a folder, not a file to write")
    if st is not None and stat.S_ISSOCK(st.st_mode):
        raise OutputError(f"{path}: is a socket, not a file to write")


def ensure_writable(path) -> None:
    """Fail early, with one clear message, when ``path`` could not be written (``-``: when stdout is closed).

    Commands call it before long work, so that a mistyped ``-o`` does not waste a whole simulation.
    The folder is created if it is missing, as :func:`write_text_atomic` would.
    """
    if str(path) == "-":
        if sys.stdout is None:
            raise OutputError(f"{STDOUT}: cannot write: it is closed")
        return
    path = Path(path)
    target, st, atomic = _target(path)
    _refuse_kind(path, st)
    if not atomic:
        if st is not None and not os.access(target, os.W_OK):
            raise OutputError(f"{path}: not writable")
        return
    existing = target.parent
    while (found := _stat(existing, path)) is None and existing != existing.parent:
        existing = existing.parent
    if found is not None and not stat.S_ISDIR(found.st_mode):
        raise OutputError(f"{path}: {existing} is a file, not a folder")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot create its folder: {exc.strerror or exc}") from None
    if not os.access(target.parent, os.W_OK) or (st is not None and not os.access(target, os.W_OK)):
        raise OutputError(f"{path}: not writable")


def _temporary(folder: Path, name: str) -> tuple:
    """A new temporary file for ``NAME`` in ``folder``, open for writing: ``(descriptor, path)``.

    Created with mode 0666, which the umask (and a default ACL of the folder) narrows, as for any
    new file; the name is unique, so that concurrent writers of one file never share it, and fits
    whenever ``NAME`` does (:func:`tubeplan.core.tempfiles.temporary_path`).
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):  # a name taken: left by a killed process whose pid is in use again
        tmp = temporary_path(folder / name)
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no unused temporary name", str(folder))


def _put_in_place(tmp: Path, target: Path, exclusive: bool) -> None:
    """Rename ``tmp`` over ``target``; ``exclusive``: link it there instead, so that a file made
    there meanwhile is never replaced (by rename only where the file system has no links)."""
    if not exclusive:
        os.replace(tmp, target)
        return
    try:
        os.link(tmp, target, follow_symlinks=False)
    except FileExistsError:
        raise OutputError(f"{target}: exists") from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
            raise
        if os.path.lexists(target):
            raise OutputError(f"{target}: exists") from None
        os.replace(tmp, target)
        return
    os.unlink(tmp)


@contextmanager
def open_output(path, binary: bool = False, *, exclusive: bool = False):
    """A file object to write ``path`` with, closed and put in place when the block ends.

    A regular file (new, or the one a symlink leads to; the link stays) is written as a temporary
    file in its folder, then renamed over it: a failure or an interruption leaves the old file or
    none, never a truncated one. A new file gets mode ``0666 & ~umask``, a replaced one keeps its
    mode (and, where allowed, its owner). A device, a FIFO or ``/dev/stdout`` is written in place
    (a FIFO waits for a reader, as a shell's ``>`` does). A failed write is an
    :class:`OutputError` naming ``path`` (exit status 2). With ``exclusive`` nothing may be at
    ``path``, not even a link: the file is made there and never replaces one made meanwhile.
    """
    path = Path(path)
    mode, encoding = ("wb", None) if binary else ("w", "utf-8")
    if exclusive:
        if os.path.lexists(path):
            raise OutputError(f"{path}: exists")
        target, st, atomic = path, None, True
    else:
        target, st, atomic = _target(path)
    if not atomic:
        try:
            with open(target, mode, encoding=encoding) as fh:
                yield fh
        except OutputError:
            raise
        except OSError as exc:
            raise _cannot_write(path, exc) from None
        return
    try:
        fd, tmp = _temporary(target.parent, target.name)
    except OSError as exc:
        raise _cannot_write(path, exc) from None
    try:
        if st is not None:  # the file replaced keeps its owner and mode
            if (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
                try:
                    os.fchown(fd, st.st_uid, st.st_gid)
                except OSError:
                    pass  # only root may give a file away; the mode is still kept
            os.fchmod(fd, stat.S_IMODE(st.st_mode))
        with os.fdopen(fd, mode, encoding=encoding) as fh:
            fd = None
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        _put_in_place(tmp, target, exclusive)
    except BaseException as exc:
        if fd is not None:
            os.close(fd)
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise _cannot_write(path, exc) from None
        raise


def write_text_atomic(path, text: str, *, exclusive: bool = False) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`open_output`); ``-`` writes to stdout.

    A failure or interruption never leaves a truncated file behind; a path that cannot be
    written is an :class:`OutputError` (exit status 2), not a traceback. ``exclusive``: only a new
    file is made, nothing at ``path`` is replaced (see :func:`open_output`).
    """
    if str(path) == "-":
        write_stdout(text)
        return
    ensure_writable(path)
    with open_output(path, exclusive=exclusive) as fh:
        fh.write(text)
