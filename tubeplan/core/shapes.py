"""The type checks every file reader shares: mapping, list, string, number, boolean and required key.

A reader subclasses :class:`Shapes` with its file's vocabulary (YAML says ``a mapping (key: value)``
where JSON says ``an object``; YAML numbers are ints and floats, JSON ones Fractions; YAML messages
show the value they got) and with :meth:`Shapes.fail`, which raises the reader's own located error.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar, Generic, NoReturn, TypeVar

__all__ = ["Shapes"]

N = TypeVar("N")


class Shapes(ABC, Generic[N]):
    """Checks that a parsed value has a shape, returning it, or :meth:`fail` at its key path; ``N``: its numbers."""

    #: what a value of each type is called in messages (``got a string``), by its exact type
    KINDS: ClassVar[dict[type, str]]
    #: what a mapping is asked to be (``must be an object``)
    MAPPING: ClassVar[str]
    #: the types a number is read as (a boolean never is one)
    NUMBERS: ClassVar[tuple[type, ...]]
    #: what a boolean is asked to be (``must be a boolean``)
    BOOLEAN: ClassVar[str] = "a boolean"
    #: how a missing key of the document itself is called (``missing required top-level key``)
    TOP_LEVEL: ClassVar[str] = ""

    @abstractmethod
    def fail(self, path: str, message: str) -> NoReturn:
        """Raise the reader's error: ``message`` about the value at key ``path``, located in the file."""

    def fail_key(self, path: str, message: str) -> NoReturn:
        """Raise :meth:`fail` about a key of the mapping at ``path`` (a missing or unknown one)."""
        self.fail(path, message)

    @classmethod
    def kind(cls, value: Any) -> str:
        """What ``value`` is, in the file's words (``a string``); a type it cannot hold by its Python name."""
        return cls.KINDS.get(type(value), type(value).__name__)

    def got(self, value: Any) -> str:
        """What a message says it got instead: :meth:`kind`, which a reader may follow by the value."""
        return self.kind(value)

    @classmethod
    def is_number(cls, value: Any) -> bool:
        return isinstance(value, cls.NUMBERS) and not isinstance(value, bool)

    def mapping(self, value: Any, path: str) -> dict:
        if not isinstance(value, dict):
            self.fail(path, f"must be {self.MAPPING}, got {self.kind(value)}")
        return value

    def sequence(self, value: Any, path: str, what: str = "a list", *, nonempty: bool = False) -> list:
        """A list (``nonempty``: with an entry); ``what`` says what it must be (``a list of labels``)."""
        if not isinstance(value, list) or (nonempty and not value):
            self.fail(path, f"must be {what}, got {self.got(value)}")
        return value

    def string(self, value: Any, path: str) -> str:
        if not isinstance(value, str):
            self.fail(path, f"must be a string, got {self.got(value)}")
        return value

    def number(self, value: Any, path: str) -> N:
        if not self.is_number(value):
            self.fail(path, f"must be a number, got {self.got(value)}")
        return value

    def boolean(self, value: Any, path: str) -> bool:
        if not isinstance(value, bool):
            self.fail(path, f"must be {self.BOOLEAN}, got {self.got(value)}")
        return value

    def require(self, data: dict, key: str, path: str) -> Any:
        """``data[key]`` of the mapping ``data`` at ``path``."""
        if key not in data:
            self.fail_key(path, f"missing required {'' if path else self.TOP_LEVEL}key {key!r}")
        return data[key]
