"""The one exception root of tubeplan and its subclasses.

The CLI catches :class:`TubeplanError` only, prints ``error: <message>`` and exits with the
error's ``exit_status`` (README.md): 2 for malformed input, 1 for infeasible problems.
"""
from __future__ import annotations

import unicodedata

__all__ = [
    "printable",
    "TubeplanError",
    "InputError",
    "OutputError",
    "MissionError",
    "SpecSyntaxError",
    "FormatError",
    "InfeasibleError",
    "NoAcceptingRun",
    "ClusterError",
]


_NAMED = {"\n": "\\n", "\r": "\\r"}
# Not control characters, but they move text on a terminal: bidirectional overrides and isolates,
# and the line and paragraph separators that some terminals and editors break lines at.
_MOVERS = set("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u2028\u2029")


def _escape(char: str) -> str:
    if char in _NAMED:
        return _NAMED[char]
    code = ord(char)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text) -> str:
    """``text`` with its control characters escaped (``\\n``, ``\\x1b``, ``\\u202e``), tabs kept.

    User text (a region id, a mission name, a file name) goes through it on its way into a
    message, so that a newline in an id cannot start a line of its own (a forged ``error:``) and
    an escape sequence cannot repaint the terminal.
    """
    text = str(text)
    if text.isprintable():
        return text
    return "".join(_escape(c) if c != "\t" and (unicodedata.category(c) == "Cc" or c in _MOVERS) else c
                   for c in text)


class TubeplanError(Exception):
    """Root of every error tubeplan reports to a user.

    ``str(err)`` is one message with control characters escaped (see :func:`printable`); the
    subclasses that show several lines (a caret under a column) escape each part themselves.
    """

    exit_status = 2

    def __str__(self):
        return printable(super().__str__())


class InputError(TubeplanError, ValueError):
    """Malformed input of any kind (exit status 2)."""


class OutputError(TubeplanError, OSError):
    """A file or standard stream that cannot be written, or an output folder in use (exit status 2)."""

    exit_status = 2

    def __str__(self):
        return printable(self.args[0] if self.args else "")


class MissionError(InputError):
    """A problem in a mission file, located by key path, line and column.

    ``str(err)`` reads ``FILE:LINE:COL: key.path: message``; ``context`` (optional) is a
    snippet with a caret, printed on the following lines.
    """

    def __init__(self, message, *, file=None, path="", line=None, column=None, context=None):
        self.message = message
        self.file = file
        self.path = path
        self.line = line
        self.column = column
        self.context = context
        super().__init__(str(self))

    def __str__(self):
        where = []
        if self.file is not None:
            where.append(str(self.file))
            if self.line is not None:
                where.append(str(self.line))
                if self.column is not None:
                    where.append(str(self.column))
        head = ":".join(where)
        parts = [p for p in (head, self.path) if p]
        text = printable(": ".join(parts + [str(self.message)]))
        if self.context:
            text += "".join("\n" + printable(line) for line in str(self.context).split("\n"))
        return text


class SpecSyntaxError(InputError):
    """A syntax error in an MITL formula or an expression, with a caret under the column."""

    def __init__(self, message, *, text, column, what="formula"):
        self.message = message
        self.text = text
        self.column = column  # 1-based
        self.what = what
        super().__init__(str(self))

    @property
    def caret(self):
        before = printable(self.text[:max(self.column, 1) - 1])  # the caret stays under its character
        return f"  {printable(self.text)}\n  {' ' * len(before)}^"

    def __str__(self):
        return f"{self.what} syntax error at column {self.column}: {printable(self.message)}\n{self.caret}"


class FormatError(InputError):
    """A WTS, run or report JSON file that does not follow its format (docs/formats.md)."""


class InfeasibleError(TubeplanError):
    """The mission or problem is well formed but cannot be solved (exit status 1)."""

    exit_status = 1


class NoAcceptingRun(InfeasibleError):
    """No run of the WTS satisfies the formula (exit status 1)."""


class ClusterError(TubeplanError, RuntimeError):
    """The Dask cluster stopped doing the work: no workers, lost ones, no progress (exit status 2)."""
