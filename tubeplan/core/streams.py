"""The standard streams as outputs: a write that fails is an :class:`~tubeplan.core.errors.OutputError`.

Standard output full, closed or a broken pipe is then one message and exit status 2, like any
other failed write, rather than a traceback read as "infeasible" (exit status 1).
"""
from __future__ import annotations

import os
import sys
from typing import Union

from tubeplan.core.errors import OutputError

__all__ = ["STDOUT", "STDERR", "stream_error", "write_stream", "write_stdout"]

STDOUT = "standard output"
STDERR = "standard error"


def _reason(exc: Union[OSError, ValueError]) -> str:
    if isinstance(exc, ValueError):  # "I/O operation on closed file"
        return "it is closed"
    return exc.strerror or str(exc)


def stream_error(stream, name: str, exc: Union[OSError, ValueError]) -> OutputError:
    """The :class:`OutputError` for a failed write to the standard ``stream`` called ``name``.

    The stream's descriptor is pointed at the null device: the text left in its buffer would
    otherwise fail again when the interpreter flushes it at exit, as a second, unformatted error.
    """
    try:
        fd = stream.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, fd)
        finally:
            os.close(null)
    except (AttributeError, OSError, ValueError):  # no descriptor (a test's in-memory stream), or closed
        pass
    return OutputError(f"{name}: cannot write: {_reason(exc)}")


def write_stream(stream, text: str, name: str) -> None:
    """Write ``text`` to a standard stream and flush it; a closed or failing stream is an :class:`OutputError`."""
    if stream is None:  # the descriptor was closed before the program started
        raise OutputError(f"{name}: cannot write: it is closed")
    try:
        stream.write(text)
        stream.flush()
    except OutputError:
        raise
    except (OSError, ValueError) as exc:
        raise stream_error(stream, name, exc) from None


def write_stdout(text: str) -> None:
    """Write ``text`` to standard output (see :func:`write_stream`)."""
    write_stream(sys.stdout, text, STDOUT)
