"""The one way tubeplan's file readers check a parsed value's type and range and say where in the file it is.

A reader checks every value it takes from a parsed document with a :class:`Validator`, giving the
value's key path (``regions[3].radius``; list indices start at 0). The validator speaks the file's
:class:`Vocabulary` (:data:`YAML` for mission files, :data:`JSON` for the WTS and run files: what a
mapping is called, what a number is read as, whether a message shows the value it got, which
error it raises) and asks a :class:`Locator` where a key path is: from the marks the YAML composer
leaves on every node, or from the offsets of a JSON text's values and keys. Every message reads
``FILE:LINE:COL: key.path: message``.
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Callable, Generic, NoReturn, Optional, Protocol, TypeVar

from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import FormatError, InputError, MissionError
from tubeplan.model.mitl import is_proposition

__all__ = ["Position", "Locator", "Positions", "Vocabulary", "YAML", "JSON", "Validator", "parent", "join",
           "line_column"]

#: ``(line, column)``, 1-based; ``(None, None)`` where a file has nothing to point at
Position = tuple[Optional[int], Optional[int]]


def parent(path: str) -> str:
    """The key path of the value that holds the one at ``path`` (``""``: the document)."""
    cut = max(path.rfind("."), path.rfind("["))
    return path[:cut] if cut > 0 else ""


def join(path: str, key) -> str:
    """The key path of the entry ``key`` (a key, or a list index) of the value at ``path``."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def line_column(text: str, offset: int) -> tuple[int, int]:
    """1-based line and column of the character at ``offset`` of ``text``."""
    return text.count("\n", 0, offset) + 1, offset - text.rfind("\n", 0, offset)


def _head(file: Optional[str], line: Optional[int], column: Optional[int]) -> str:
    """``FILE:LINE:COL``, as far as it is known."""
    if file is None:
        return ""
    if line is None:
        return str(file)
    return f"{file}:{line}" if column is None else f"{file}:{line}:{column}"


class Locator(Protocol):
    """Where a key path is in a file: the value at it, or the key that names that value."""

    #: the file's name in messages; None for a document that was not read from a file
    file: Optional[str]

    def position(self, path: str, *, key: bool = False) -> Position:
        """The position of the value at ``path`` (``key``: of the key naming it, when it has one).

        A path the file does not hold (a key it leaves out) is located at the nearest enclosing
        value it does hold: a missing key at the mapping that lacks it.
        """
        ...

    def where(self, path: str, *, key: bool = False) -> str:
        """``FILE:LINE:COL`` of :meth:`position` (``FILE`` alone when the file has no positions)."""
        return _head(self.file, *self.position(path, key=key))


class Positions(Locator):
    """A :class:`Locator` reading two tables by key path: the position of each value, and of each key."""

    def __init__(self, file: Optional[str]):
        self.file = file
        self.values: dict[str, Any] = {}
        self.keys: dict[str, Any] = {}

    def position(self, path: str, *, key: bool = False) -> Position:
        probe = path
        while True:
            if key and probe in self.keys:
                return self.line_column(self.keys[probe])
            if probe in self.values:
                return self.line_column(self.values[probe])
            if not probe:
                return (None, None)
            probe = parent(probe)

    def line_column(self, mark) -> Position:
        """The position an entry of the tables stands for: the entry itself, ``(line, column)``."""
        return mark


def _format_error(message: str, *, file=None, path: str = "", line=None, column=None) -> FormatError:
    """A :class:`FormatError` reading as a :class:`MissionError` does: ``FILE:LINE:COL: key.path: message``."""
    return FormatError(": ".join([p for p in (_head(file, line, column), path) if p] + [message]))


@dataclass(frozen=True)
class Vocabulary:
    """How the messages about one kind of file speak of its values, and the error they are raised as."""

    #: what a value of each type is called (``got a string``), by its exact type
    kinds: dict
    #: what a mapping must be (``must be an object``)
    mapping: str
    #: the types a number is read as (a boolean never is one)
    numbers: tuple
    #: what a boolean must be (``must be true or false``)
    boolean: str
    #: what a message calls the document's own keys (``missing required top-level key``)
    top_level: str
    #: whether a message shows the value it got after its kind (``got a string 'fast'``)
    shows_value: bool
    #: the error a problem is raised as: ``error(message, file=, path=, line=, column=)``
    error: Callable[..., InputError]
    #: the strings a user means as numbers, read as floats; None: none
    number_text: Optional[re.Pattern] = None

    def decode(self, data: bytes, file: str) -> str:
        """``data`` decoded as UTF-8; the error at the first byte that is not."""
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = data.count(b"\n", 0, exc.start) + 1
            column = len(data[data.rfind(b"\n", 0, exc.start) + 1:exc.start].decode("utf-8", "replace")) + 1
            raise self.error(f"not UTF-8 text ({exc.reason} at byte {exc.start})", file=file, line=line,
                             column=column) from None


#: Mission files: YAML's ints and floats, messages that show the value they got, :class:`MissionError`.
YAML = Vocabulary(
    kinds={bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
           dict: "a mapping", type(None): "null"},
    mapping="a mapping (key: value)",
    numbers=(int, float),
    boolean="true or false",
    top_level="top-level ",
    shows_value=True,
    error=MissionError,
    # YAML 1.1 reads 1e-3 (an exponent, no dot) as a string; the user means the number
    number_text=re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$"),
)

#: WTS and run files: JSON's exact numbers (:class:`~fractions.Fraction`), :class:`FormatError`.
JSON = Vocabulary(
    kinds={bool: "a boolean", Fraction: "a number", type(None): "null", dict: "an object", list: "a list",
           str: "a string"},
    mapping="an object",
    numbers=(Fraction,),
    boolean="a boolean",
    top_level="",
    shows_value=False,
    error=_format_error,
)

N = TypeVar("N")


class Validator(Generic[N]):
    """Checks that a parsed value has a shape and returns it, or raises the vocabulary's located error.

    Every check takes the value and its key path; ``N`` is the type the file's numbers are read as.
    """

    def __init__(self, vocabulary: Vocabulary, locator: Locator):
        self.vocabulary = vocabulary
        self.locator = locator

    # -- errors
    def error(self, path: str, message: str, *, key: bool = False) -> InputError:
        """The error ``message`` about the value at ``path`` (``key``: about the key naming it), located."""
        line, column = self.locator.position(path, key=key)
        return self.vocabulary.error(message, file=self.locator.file, path=path, line=line, column=column)

    def fail(self, path: str, message: str) -> NoReturn:
        raise self.error(path, message)

    def fail_key(self, path: str, message: str) -> NoReturn:
        """:meth:`fail` at the key of ``path`` (``radius:``) rather than its value: a key unknown or misplaced,
        or one missing from the mapping at ``path``."""
        raise self.error(path, message, key=True)

    # -- words
    def kind(self, value: Any) -> str:
        """What ``value`` is, in the file's words (``a string``); a type it cannot hold by its Python name."""
        return self.vocabulary.kinds.get(type(value), type(value).__name__)

    def show(self, value: Any) -> str:
        """``value`` as a message shows it: a string quoted, a number as written, a list or mapping by its kind."""
        if isinstance(value, str):
            return repr(value)
        if isinstance(value, bool):
            return "true" if value else "false"
        if value is None:
            return "null"
        if isinstance(value, (list, dict)):
            return self.kind(value)
        if isinstance(value, float):
            return f"{value:.12g}"
        if isinstance(value, Fraction):
            return str(decimal_number(value))
        return str(value)

    def got(self, value: Any) -> str:
        """What a message says it got instead: :meth:`kind`, then a scalar value when the vocabulary shows it."""
        if self.vocabulary.shows_value and not isinstance(value, (list, dict)):
            return f"{self.kind(value)} {self.show(value)}"
        return self.kind(value)

    def is_number(self, value: Any) -> bool:
        return isinstance(value, self.vocabulary.numbers) and not isinstance(value, bool)

    # -- shapes
    def mapping(self, value: Any, path: str, required=(), optional=(), *, closed: bool = True) -> dict:
        """A mapping with every ``required`` key; ``closed``: and no key outside ``required`` and ``optional``."""
        if not isinstance(value, dict):
            self.fail(path, f"must be {self.vocabulary.mapping}, got {self.kind(value)}")
        if closed:
            allowed = list(required) + list(optional)
            for key in value:
                if key not in allowed:
                    close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
                    hint = f"; did you mean {close[0]!r}?" if close else ""
                    where = f"in {path}" if path else "at the top level"
                    self.fail_key(join(path, key), f"unknown key {key!r} {where} (allowed: {', '.join(allowed)}){hint}")
        for key in required:
            self.require(value, key, path)
        return value

    def require(self, data: dict, key: str, path: str) -> Any:
        """``data[key]`` of the mapping ``data`` at ``path``."""
        if key not in data:
            self.fail_key(path, f"missing required {'' if path else self.vocabulary.top_level}key {key!r}")
        return data[key]

    def sequence(self, value: Any, path: str, what: str = "a list", *, nonempty: bool = False) -> list:
        """A list (``nonempty``: with an entry); ``what`` says what it must be (``a list of labels``)."""
        if not isinstance(value, list) or (nonempty and not value):
            self.fail(path, f"must be {what}, got {self.got(value)}")
        return value

    def string(self, value: Any, path: str) -> str:
        if not isinstance(value, str):
            self.fail(path, f"must be a string, got {self.got(value)}")
        return value

    def boolean(self, value: Any, path: str) -> bool:
        if not isinstance(value, bool):
            self.fail(path, f"must be {self.vocabulary.boolean}, got {self.got(value)}")
        return value

    def choice(self, value: Any, path: str, choices) -> str:
        if value not in choices:
            self.fail(path, f"must be one of {', '.join(choices)}, got {self.show(value)}")
        return value

    def identifier(self, value: Any, path: str, *, integer: bool = False) -> str:
        """A name: a string that is not empty (``integer``: or an integer, read as its digits, ``id: 3``)."""
        if integer and isinstance(value, int) and not isinstance(value, bool):
            return str(value)
        text = self.string(value, path)
        if not text:
            self.fail(path, "must not be empty")
        return text

    def labels(self, value: Any, path: str) -> frozenset:
        """A list of propositions (``[a-z_][a-z0-9_]*``, no formula keyword): the labels of a region or state."""
        out = []
        for i, label in enumerate(self.sequence(value, path, "a list of propositions")):
            if not isinstance(label, str) or not is_proposition(label):
                self.fail(join(path, i), "must be a proposition: lower-case letters, digits and _, not starting "
                          f"with a digit, not a formula keyword; got {self.show(label)}")
            out.append(label)
        return frozenset(out)

    def _numeric(self, value: Any, path: str) -> Any:
        """``value`` if it is a number the file may hold (a finite one)."""
        pattern = self.vocabulary.number_text
        if pattern is not None and isinstance(value, str) and pattern.match(value.strip()):
            value = float(value)
        if not self.is_number(value):
            self.fail(path, f"must be a number, got {self.got(value)}")
        if isinstance(value, float) and not math.isfinite(value):
            self.fail(path, f"must be a finite number, got {self.show(value)}")
        return value

    def _within(self, value, path: str, positive: bool, nonnegative: bool) -> None:
        if positive and value <= 0:
            self.fail(path, f"must be positive, got {self.show(value)}")
        if nonnegative and value < 0:
            self.fail(path, f"must not be negative, got {self.show(value)}")

    def number(self, value: Any, path: str, *, positive: bool = False, nonnegative: bool = False) -> N:
        """A number as the file holds it (exact, in JSON); ``positive``: above 0, ``nonnegative``: not below."""
        value = self._numeric(value, path)
        self._within(value, path, positive, nonnegative)
        return value

    def real(self, value: Any, path: str, *, positive: bool = False, nonnegative: bool = False) -> float:
        """A :meth:`number` as a float; one beyond the largest float is refused."""
        exact = self._numeric(value, path)
        try:
            real = float(exact)
        except OverflowError:
            digits = f"an integer of {len(str(abs(exact)))} digits " if isinstance(exact, int) else ""
            self.fail(path, f"{digits}is out of range (beyond the largest number, about 1.8e308)")
        self._within(real, path, positive, nonnegative)
        return real

    def vector(self, value: Any, path: str, n: Optional[int] = None) -> tuple:
        """A list of numbers (of ``n``, one per coordinate, when ``n`` is given) as a tuple of floats."""
        self.sequence(value, path, f"a list of {n} numbers" if n else "a list of numbers")
        if n is not None and len(value) != n:
            self.fail(path, f"must have {n} entries (one per coordinate), got {len(value)}")
        return tuple(self.real(x, join(path, i)) for i, x in enumerate(value))
