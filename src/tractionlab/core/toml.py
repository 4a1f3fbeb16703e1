"""One strict reader for every TOML file format of tractionlab (scenarios, prescriptions).

A document is read table by table with :class:`Table`: each key is asked for once, with a check
of its type and range, and :meth:`Table.done` refuses every key nobody asked for, listing the
known ones. Every error is one :class:`~tractionlab.ValidationError` that names the field by its
full dotted path (``traction.max_n``, ``robot.leg.mass``), the value that came and what was
expected.

* Degrees appear only in files: :meth:`Table.angle` checks a ``*_deg`` value in degrees and
  returns radians (converted by :mod:`tractionlab.core.units`, the one place that does).
* A renamed key is still read under its old name, with the same meaning
  (``Table(data, "gains", renamed={"decay": "rate"})``); a table that gives both names is refused
  with a message that names the new key, so a saved file never silently changes meaning.
* TOML integers are 64-bit (the TOML specification); Python's parser accepts any size, so
  :func:`check_integers` refuses larger ones, and a check that meets a number too large for a
  float raises a :class:`ValidationError`, not an ``OverflowError``.

A check is a function ``check(field, value) -> value`` that raises :class:`ValidationError`;
:func:`number`, :func:`whole`, :func:`choice`, :func:`vector`, :func:`pair`, :func:`pairs` and
:func:`text` build the usual ones (the plain checks of :mod:`tractionlab.core.validation`, such
as ``real`` and ``positive``, are checks too).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
from typing import Any, Final, TypeVar

from tractionlab.core import validation as v
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError

__all__ = [
    "INT64_MAX",
    "INT64_MIN",
    "REQUIRED",
    "Check",
    "Table",
    "check_integers",
    "choice",
    "number",
    "pair",
    "pairs",
    "text",
    "vector",
    "whole",
]

T = TypeVar("T")
E = TypeVar("E", bound=enum.StrEnum)
#: A check: ``check(field, value)`` returns the value (converted) or raises ValidationError.
Check = Callable[[str, Any], T]

#: The smallest integer a TOML file may hold (64-bit signed, the TOML specification; tomllib's are unbounded).
INT64_MIN: Final = -(2**63)
#: The largest integer a TOML file may hold.
INT64_MAX: Final = 2**63 - 1


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: The default of a key that must be given.
REQUIRED: Final = _Required()


def _dotted(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def check_integers(data: Any, where: str = "") -> None:
    """Refuse integers outside the 64-bit range of TOML anywhere in ``data`` (naming the field).

    Iterative, so that a deeply nested document cannot exhaust the stack.

    Parameters
    ----------
    data : Any
        A parsed TOML document or part of one (dicts, lists, values).
    where : str
        Its dotted path, the prefix of the field in the error.

    Raises
    ------
    ValidationError
        At the first integer outside ``[INT64_MIN, INT64_MAX]``.
    """
    stack: list[tuple[str, Any]] = [(where, data)]
    while stack:
        name, value = stack.pop()
        if isinstance(value, dict):
            stack.extend((_dotted(name, str(k)), x) for k, x in reversed(list(value.items())))
        elif isinstance(value, list):
            stack.extend((f"{name}[{i}]", x) for i, x in reversed(list(enumerate(value))))
        elif isinstance(value, int) and not isinstance(value, bool) and not INT64_MIN <= value <= INT64_MAX:
            digits = len(str(abs(value))) if value.bit_length() < 14000 else "thousands of"
            raise ValidationError(name or "document", f"an integer of {digits} digits", "a 64-bit integer (TOML)")


class Table:
    """One TOML table read strictly: each key asked for once, :meth:`done` refuses the others.

    Parameters
    ----------
    data : dict
        The table (anything else is refused as "a TOML table").
    where : str
        Its dotted path in the document (``""`` for the document itself).
    renamed : mapping, optional
        Old key -> new key, for keys read under an old name with the same meaning.
    """

    def __init__(self, data: Any, where: str = "", *, renamed: Mapping[str, str] | None = None) -> None:
        if not isinstance(data, dict):
            raise ValidationError(where or "document", data, "a TOML table")
        self.where = where
        self._data: dict[str, Any] = data
        self._known: list[str] = []
        self._old = {new: old for old, new in (renamed or {}).items()}
        for new, old in self._old.items():
            if old in data and new in data:
                raise ValidationError(
                    self.name(old),
                    data[old],
                    f"no value: {old} is the old name of {new}, which is given too (keep {new})",
                )

    @property
    def data(self) -> Mapping[str, Any]:
        """The table as read (not a copy: do not change it)."""
        return self._data

    def name(self, key: str) -> str:
        """The dotted path of ``key`` in this table.

        Parameters
        ----------
        key : str
            The key in this table.

        Returns
        -------
        str
            ``where.key`` (``key`` for the document itself).
        """
        return _dotted(self.where, key)

    def _present(self, key: str) -> str | None:
        """The key under which ``key`` is given (itself or its old name), or None; marks both known."""
        self._known.append(key)
        old = self._old.get(key)
        if old is not None:
            self._known.append(old)
            if old in self._data:
                return old
        return key if key in self._data else None

    def has(self, key: str) -> bool:
        """Whether ``key`` (or its old name) is given; the key becomes known.

        Parameters
        ----------
        key : str
            The key in this table.

        Returns
        -------
        bool
            True when the key or its old name is given.
        """
        return self._present(key) is not None

    def raw(self, key: str, default: Any = None) -> Any:
        """The unchecked value of ``key`` (or ``default``); the key becomes known.

        Parameters
        ----------
        key : str
            The key in this table.
        default : Any
            The value when the key is absent.

        Returns
        -------
        Any
            The value as parsed, unchecked.
        """
        present = self._present(key)
        return default if present is None else self._data[present]

    def get(self, key: str, check: Check[T], default: Any = REQUIRED) -> T:
        """The value of ``key`` checked by ``check``, or ``default`` when absent (REQUIRED: refused).

        Parameters
        ----------
        key : str
            The key in this table.
        check : Check
            ``check(field, value) -> value``: raises :class:`ValidationError` for a bad value.
        default : Any
            The value when the key is absent; :data:`REQUIRED` refuses the absence.

        Returns
        -------
        Any
            The checked (converted) value, or ``default``.
        """
        present = self._present(key)
        if present is None:
            if default is REQUIRED:
                raise ValidationError(self.name(key), None, "a value (the key is required)")
            return default
        value = self._data[present]
        try:
            return check(self.name(present), value)
        except OverflowError:
            raise ValidationError(self.name(present), value, "numbers within the range of a float") from None

    def angle(self, key: str, check: Check[float], default: Any = REQUIRED) -> float:
        """A ``*_deg`` value (``default`` in degrees too) checked in degrees, returned in radians.

        Parameters
        ----------
        key : str
            The key in this table (a ``*_deg`` name).
        check : Check
            The check of the value in degrees.
        default : Any
            The value in degrees when the key is absent; :data:`REQUIRED` refuses the absence.

        Returns
        -------
        float
            The angle, rad (``default`` converted too).
        """
        return deg(self.get(key, check, default))

    def table(self, key: str, *, renamed: Mapping[str, str] | None = None) -> Table | None:
        """The sub-table ``key`` as a :class:`Table`, or None when absent.

        Parameters
        ----------
        key : str
            The key in this table.
        renamed : mapping, optional
            Old key -> new key in the sub-table.

        Returns
        -------
        Table or None
            The sub-table, its path ``where.key``.
        """
        present = self._present(key)
        if present is None:
            return None
        return Table(self._data[present], self.name(present), renamed=renamed)

    def required_table(self, key: str, *, renamed: Mapping[str, str] | None = None) -> Table:
        """The sub-table ``key``; its absence is refused.

        Parameters
        ----------
        key : str
            The key in this table.
        renamed : mapping, optional
            Old key -> new key in the sub-table.

        Returns
        -------
        Table
            The sub-table, its path ``where.key``.
        """
        tab = self.table(key, renamed=renamed)
        if tab is None:
            raise ValidationError(self.name(key), None, "a table (the table is required)")
        return tab

    def done(self) -> None:
        """Refuse the first unknown key (sorted), listing the known ones."""
        unknown = sorted(k for k in self._data if k not in self._known)
        if unknown:
            key = unknown[0]
            raise ValidationError(self.name(key), self._data[key], f"one of the keys {sorted(set(self._known))}")


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------
def _interval(low: float, high: float, low_open: bool, high_open: bool) -> str:
    return f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def number(
    low: float = -math.inf, high: float = math.inf, unit: str = "", *, low_open: bool = False, high_open: bool = False
) -> Check[float]:
    """A finite real number in ``[low, high]`` (ends open where told), in ``unit``.

    Parameters
    ----------
    low, high : float
        The bounds, in ``unit``.
    unit : str
        The unit named in the error message (``"N"``, ``"deg"``).
    low_open, high_open : bool
        Whether each bound is excluded.

    Returns
    -------
    Check
        ``check(field, value)``: the value converted, or a :class:`ValidationError` naming ``field``.
    """
    where = _interval(low, high, low_open, high_open)

    def check(field: str, value: Any) -> float:
        x = v.real(field, value)
        above = low < x if low_open else low <= x
        below = x < high if high_open else x <= high
        if not (above and below):
            raise ValidationError(field, value, f"a number in {where} {unit}".rstrip())
        return x

    return check


def whole(low: int | None = None, high: int | None = None) -> Check[int]:
    """A whole number in ``[low, high]`` (either end may be None).

    Parameters
    ----------
    low, high : int or None
        The bounds (None: unbounded).

    Returns
    -------
    Check
        ``check(field, value)``: the value converted, or a :class:`ValidationError` naming ``field``.
    """

    def check(field: str, value: Any) -> int:
        n = v.integer(field, value)
        if (low is not None and n < low) or (high is not None and n > high):
            lo = "-inf" if low is None else str(low)
            hi = "inf" if high is None else str(high)
            raise ValidationError(field, value, f"a whole number in [{lo}, {hi}]")
        return n

    return check


def choice(options: type[E]) -> Check[E]:
    """One of the values of the StrEnum ``options``, returned as its member.

    Parameters
    ----------
    options : type of enum.StrEnum
        The enumeration whose values are accepted.

    Returns
    -------
    Check
        ``check(field, value)``: the value converted, or a :class:`ValidationError` naming ``field``.
    """

    def check(field: str, value: Any) -> E:
        if isinstance(value, str):
            for member in options:
                if member.value == value:
                    return member
        raise ValidationError(field, value, "one of " + ", ".join(f'"{m.value}"' for m in options))

    return check


def vector(size: int, low: float = -math.inf, high: float = math.inf, unit: str = "") -> Check[tuple[float, ...]]:
    """A list of ``size`` finite numbers, each in ``[low, high]``.

    Parameters
    ----------
    size : int
        The number of elements.
    low, high : float
        The bounds of each element, in ``unit``.
    unit : str
        The unit named in the error message.

    Returns
    -------
    Check
        ``check(field, value)``: a tuple of ``size`` floats.
    """
    element = number(low, high, unit)

    def check(field: str, value: Any) -> tuple[float, ...]:
        x = v.vector(field, value, size)
        return tuple(element(f"{field}[{i}]", xi) for i, xi in enumerate(x))

    return check


def pair(low: float = -math.inf, high: float = math.inf, unit: str = "") -> Check[tuple[float, float]]:
    """A list of 2 finite numbers, each in ``[low, high]``.

    Parameters
    ----------
    low, high : float
        The bounds of each element, in ``unit``.
    unit : str
        The unit named in the error message.

    Returns
    -------
    Check
        ``check(field, value)``: a tuple of 2 floats.
    """
    two = vector(2, low, high, unit)

    def check(field: str, value: Any) -> tuple[float, float]:
        x = two(field, value)
        return (x[0], x[1])

    return check


def pairs(
    low: float = -math.inf, high: float = math.inf, *, min_len: int = 1, max_len: int = 10_000, what: str = "[a, b]"
) -> Check[tuple[tuple[float, float], ...]]:
    """A list of ``min_len`` to ``max_len`` pairs (``what`` says what one pair is).

    Parameters
    ----------
    low, high : float
        The bounds of each number.
    min_len, max_len : int
        The bounds of the number of pairs.
    what : str
        What one pair is, in the error message (``"[t, deg]"``).

    Returns
    -------
    Check
        ``check(field, value)``: a tuple of pairs of floats.
    """
    one = pair(low, high)

    def check(field: str, value: Any) -> tuple[tuple[float, float], ...]:
        if not isinstance(value, list) or not min_len <= len(value) <= max_len:
            raise ValidationError(field, value, f"a list of {min_len} to {max_len} pairs {what}")
        return tuple(one(f"{field}[{i}]", p) for i, p in enumerate(value))

    return check


def text(max_len: int = 4096, what: str = "a non-empty text") -> Check[str]:
    """A non-empty string without NUL, at most ``max_len`` characters.

    Parameters
    ----------
    max_len : int
        The most characters.
    what : str
        What is expected, in the error message.

    Returns
    -------
    Check
        ``check(field, value)``: the string.
    """

    def check(field: str, value: Any) -> str:
        if not isinstance(value, str) or not value.strip() or len(value) > max_len or "\x00" in value:
            raise ValidationError(field, value, what)
        return value

    return check
