"""Errors of the package and the checks that raise them at the public boundary.

Every check names the field, the value that came and the value that was expected, so
that a message read in a terminal (or in a prescription check) tells the user what to fix.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "InfeasibleError",
    "KinematicsError",
    "ValidationError",
]


class ValidationError(ValueError):
    """A value given to tractionlab is impossible or malformed.

    Attributes
    ----------
    field : str
        Dotted name of the offending field (``"leg.mass"``, ``"scenario.dt"``).
    value : Any
        The value that was given.
    expected : str
        What was expected, in words.
    """

    def __init__(self, field: str, value: Any, expected: str) -> None:
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field}: expected {expected}, got {_show(value)}")


class KinematicsError(ValueError):
    """Cable lengths that no pose inside the range of motion can produce."""


class InfeasibleError(ValueError):
    """A force demand the cable tension limits cannot meet (with ``priority="refuse"``)."""


def _show(value: Any) -> str:
    if isinstance(value, np.ndarray):
        if value.size > 6:
            return f"array of shape {value.shape}"
        return np.array2string(value, precision=6)
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def real(field: str, value: Any) -> float:
    """A finite real number (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValidationError(field, value, "a finite real number")
    out = float(value)
    if not math.isfinite(out):
        raise ValidationError(field, value, "a finite real number")
    return out


def positive(field: str, value: Any) -> float:
    """A finite number > 0."""
    out = real(field, value)
    if out <= 0.0:
        raise ValidationError(field, value, "a number > 0")
    return out


def nonnegative(field: str, value: Any) -> float:
    """A finite number >= 0."""
    out = real(field, value)
    if out < 0.0:
        raise ValidationError(field, value, "a number >= 0")
    return out + 0.0  # -0.0 becomes 0.0 (numpy's uniform(-b, b) refuses b = -0.0)


def integer(field: str, value: Any, minimum: int | None = None) -> int:
    """A whole number, optionally at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValidationError(field, value, "a whole number")
    out = int(value)
    if minimum is not None and out < minimum:
        raise ValidationError(field, value, f"a whole number >= {minimum}")
    return out


def vector(field: str, value: Any, size: int) -> tuple[float, ...]:
    """A sequence of ``size`` finite numbers, returned as a tuple of floats."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ValidationError(field, value, f"a sequence of {size} finite numbers")
    if len(value) != size:
        raise ValidationError(field, value, f"a sequence of {size} finite numbers")
    return tuple(real(f"{field}[{i}]", v) for i, v in enumerate(value))


def ordered(field: str, low: float, high: float) -> None:
    """Refuse a range whose lower end is not below its upper end."""
    if not low < high:
        raise ValidationError(field, (low, high), "a range (low, high) with low < high")


def finite_array(field: str, value: Any) -> np.ndarray:
    """An array of finite floats (any shape).

    Called on every sample of a control loop (each pose of the robot's kinematics): a finite
    Python or NumPy float is accepted without the array-wide check, the same array comes out.
    """
    if (type(value) is float or type(value) is np.float64) and math.isfinite(value):
        return np.asarray(value, dtype=float)
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(field, value, "an array of finite numbers") from None
    if not np.isfinite(out).all():
        raise ValidationError(field, value, "finite numbers (no NaN or infinity)")
    return out


def last_axis(field: str, value: Any, size: int) -> np.ndarray:
    """A finite array whose last axis has length ``size``."""
    out = finite_array(field, value)
    if out.ndim == 0 or out.shape[-1] != size:
        raise ValidationError(field, out, f"an array of shape (..., {size})")
    return out
