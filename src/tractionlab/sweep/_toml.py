"""Strict reading of the sweep file's tables (a stand-in for the project's one TOML reader).

The names and signatures are those of ``tractionlab.core.toml`` (``Table``, ``REQUIRED``,
``number``, ``whole``, ``choice``, ``text``), which another part of the project is writing: when
it lands, :mod:`tractionlab.sweep.spec` switches by importing it instead of this module, and this
file goes. Every error is one :class:`~tractionlab.ValidationError` naming the field by its full
dotted path (``population.body_mass.low``, ``controllers[1].kp[0]``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from typing import Any, Final, TypeVar

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError

__all__ = ["REQUIRED", "Table", "choice", "number", "text", "whole"]

T = TypeVar("T")
E = TypeVar("E", bound=enum.StrEnum)
Check = Callable[[str, Any], T]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: The default of a key that must be given.
REQUIRED: Final = _Required()


def _dotted(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


class Table:
    """One TOML table read strictly: each key asked for once, :meth:`done` refuses the others."""

    def __init__(self, data: Any, where: str = "") -> None:
        if not isinstance(data, dict):
            raise ValidationError(where or "document", data, "a TOML table")
        self.where = where
        self._data: dict[str, Any] = data
        self._known: list[str] = []

    def name(self, key: str) -> str:
        """The dotted path of ``key`` in this table."""
        return _dotted(self.where, key)

    def has(self, key: str) -> bool:
        """Whether ``key`` is given; the key becomes known."""
        self._known.append(key)
        return key in self._data

    def raw(self, key: str, default: Any = None) -> Any:
        """The unchecked value of ``key`` (or ``default``); the key becomes known."""
        self._known.append(key)
        return self._data.get(key, default)

    def get(self, key: str, check: Check[T], default: Any = REQUIRED) -> T:
        """The value of ``key`` checked by ``check``, or ``default`` when absent (REQUIRED: refused)."""
        self._known.append(key)
        if key not in self._data:
            if default is REQUIRED:
                raise ValidationError(self.name(key), None, "a value (the key is required)")
            return default
        try:
            return check(self.name(key), self._data[key])
        except OverflowError:
            raise ValidationError(self.name(key), self._data[key], "numbers within the range of a float") from None

    def table(self, key: str) -> Table | None:
        """The sub-table ``key`` as a :class:`Table`, or None when absent."""
        self._known.append(key)
        return None if key not in self._data else Table(self._data[key], self.name(key))

    def required_table(self, key: str) -> Table:
        """The sub-table ``key``; its absence is refused."""
        tab = self.table(key)
        if tab is None:
            raise ValidationError(self.name(key), None, "a table (the table is required)")
        return tab

    def done(self) -> None:
        """Refuse the first unknown key (sorted), listing the known ones."""
        unknown = sorted(k for k in self._data if k not in self._known)
        if unknown:
            key = unknown[0]
            raise ValidationError(self.name(key), self._data[key], f"one of the keys {sorted(set(self._known))}")


def number(
    low: float = -math.inf, high: float = math.inf, unit: str = "", *, low_open: bool = False, high_open: bool = False
) -> Check[float]:
    """A finite real number in ``[low, high]`` (ends open where told), in ``unit``."""
    where = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"

    def check(field: str, value: Any) -> float:
        x = v.real(field, value)
        above = low < x if low_open else low <= x
        below = x < high if high_open else x <= high
        if not (above and below):
            raise ValidationError(field, value, f"a number in {where} {unit}".rstrip())
        return x

    return check


def whole(low: int | None = None, high: int | None = None) -> Check[int]:
    """A whole number in ``[low, high]`` (either end may be None)."""

    def check(field: str, value: Any) -> int:
        n = v.integer(field, value)
        if (low is not None and n < low) or (high is not None and n > high):
            lo = "-inf" if low is None else str(low)
            hi = "inf" if high is None else str(high)
            raise ValidationError(field, value, f"a whole number in [{lo}, {hi}]")
        return n

    return check


def choice(options: type[E]) -> Check[E]:
    """One of the values of the StrEnum ``options``, returned as its member."""

    def check(field: str, value: Any) -> E:
        if isinstance(value, str):
            for member in options:
                if member.value == value:
                    return member
        raise ValidationError(field, value, "one of " + ", ".join(f'"{m.value}"' for m in options))

    return check


def text(max_len: int = 4096, what: str = "a non-empty text") -> Check[str]:
    """A non-empty string without NUL, at most ``max_len`` characters."""

    def check(field: str, value: Any) -> str:
        if not isinstance(value, str) or not value.strip() or len(value) > max_len or "\x00" in value:
            raise ValidationError(field, value, what)
        return value

    return check
