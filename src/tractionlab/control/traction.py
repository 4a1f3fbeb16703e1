"""Traction profiles as a therapist sets them on a clinical traction table.

The paper says the device "can control the traction force" and names three classes of
mechanical traction by force duration: constant, intermittent and harmonic (section I). Clinical
tables (Saunders, Triton; NOTES.md) add progressive and regressive steps and frame every
treatment with a ramp-up, a hold and a ramp-down phase. Each mode is a frozen, validated
dataclass with a vectorised :meth:`TractionProfile.force`:

* :class:`ConstantTraction` -- one force for the whole hold phase (static traction).
* :class:`IntermittentTraction` -- ``hold_force`` for ``hold_time``, then ``rest_force`` for
  ``rest_time``, repeated, with linear transitions of ``transition`` seconds between them.
* :class:`HarmonicTraction` -- ``mean + amplitude sin(2 pi frequency t)`` (cyclic traction).
* :class:`StepTraction` -- ``steps`` equal steps from ``start_force`` to ``end_force``:
  progressive when the force rises, regressive when it falls.

The phases of every mode, from the start of the profile (t = 0):

* ramp-up, ``ramp_up`` s: linear from 0 N to the mode's force at the start of the hold;
* hold, ``hold`` s: the mode's pattern, its clock starting at 0;
* ramp-down, ``ramp_down`` s: linear from the pattern's last force to 0 N;
* before 0 and after the ramp-down the force is 0 N.

Forces are the traction on the lumbar spine, in newtons, never negative and never above
:data:`DEVICE_TRACTION_MAX`. In a TOML ``[traction]`` table any force may instead be written as a
percentage of body weight, ``<field>_percent_bw``, with ``body_mass`` (kg) in the table or
given to :func:`traction_profile_from_dict`.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from enum import StrEnum
from typing import Any, ClassVar

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.device import DEVICE_TRACTION_MAX
from tractionlab.model.robot import STANDARD_GRAVITY

__all__ = [
    "TRACTION_MODES",
    "ConstantTraction",
    "HarmonicTraction",
    "IntermittentTraction",
    "StepTraction",
    "TractionPhase",
    "TractionProfile",
    "traction_profile_from_dict",
]

#: Highest frequency of harmonic traction, Hz. Cyclic clinical traction runs at periods of
#: seconds; anything faster is a vibration, not a traction.
MAX_HARMONIC_FREQUENCY = 1.0


class TractionPhase(StrEnum):
    """The phases of a traction profile (:meth:`TractionProfile.phase`)."""

    OFF = "off"
    RAMP_UP = "ramp-up"
    HOLD = "hold"
    RAMP_DOWN = "ramp-down"


def _force(field: str, value: Any) -> float:
    out = v.nonnegative(field, value)
    if out > DEVICE_TRACTION_MAX:
        raise ValidationError(field, value, f"a traction force in [0, {DEVICE_TRACTION_MAX:g}] N (about 90 kgf)")
    return out


@dataclass(frozen=True, kw_only=True)
class TractionProfile:
    """The phases shared by every traction mode (a base class; use one of the modes).

    Parameters
    ----------
    ramp_up : float
        Duration of the ramp from 0 N to the start of the hold, s (>= 0).
    hold : float
        Duration of the treatment (hold) phase, s (> 0).
    ramp_down : float
        Duration of the ramp from the end of the hold back to 0 N, s (>= 0).
    """

    #: The ``mode`` key of the TOML table.
    mode: ClassVar[str] = ""

    ramp_up: float = 0.0
    hold: float = 30.0
    ramp_down: float = 0.0

    def __post_init__(self) -> None:
        if type(self) is TractionProfile:
            raise ValidationError("traction.mode", None, f"one of the modes {sorted(TRACTION_MODES)}")
        object.__setattr__(self, "ramp_up", v.nonnegative("traction.ramp_up", self.ramp_up))
        object.__setattr__(self, "hold", v.positive("traction.hold", self.hold))
        object.__setattr__(self, "ramp_down", v.nonnegative("traction.ramp_down", self.ramp_down))
        self._validate()

    def _validate(self) -> None:  # pragma: no cover - every mode overrides it
        raise NotImplementedError

    def _pattern(self, tau: np.ndarray) -> np.ndarray:  # pragma: no cover - every mode overrides it
        raise NotImplementedError

    @property
    def duration(self) -> float:
        """``ramp_up + hold + ramp_down``, s."""
        return self.ramp_up + self.hold + self.ramp_down

    @property
    def peak(self) -> float:
        """The largest force of the profile, N, in closed form per mode.

        The ramps go from 0 to the pattern's first value and from its last value to 0, so the
        peak is the pattern's maximum over the hold ``[0, hold]``.
        """
        return float(self._peak())

    def _peak(self) -> float:  # pragma: no cover - every mode overrides it
        raise NotImplementedError

    def force(self, t: Any) -> np.ndarray:
        """The set traction force at times ``t`` (s, any shape), N, same shape as ``t``.

        Parameters
        ----------
        t : array_like
            Times from the start of the trial, s, any shape.

        Returns
        -------
        numpy.ndarray
            The set force, N, of the shape of ``t`` (0 outside the profile).
        """
        t = v.finite_array("t", t)
        tau = np.clip(t - self.ramp_up, 0.0, self.hold)
        pattern = self._pattern(tau)
        start = self._pattern(np.zeros(()))
        end = self._pattern(np.full((), self.hold))
        t_end = self.ramp_up + self.hold
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            up = start * np.where(self.ramp_up > 0.0, np.clip(t / self.ramp_up, 0.0, 1.0), 1.0)
            down = end * np.where(self.ramp_down > 0.0, np.clip(1.0 - (t - t_end) / self.ramp_down, 0.0, 1.0), 0.0)
        out = np.where(t < self.ramp_up, up, np.where(t <= t_end, pattern, down))
        return np.where((t < 0.0) | (t > self.duration), 0.0, out)

    def phase(self, t: Any) -> np.ndarray:
        """The phase at times ``t`` (s, any shape): the values of :class:`TractionPhase`.

        A string array of the shape of ``t`` (``"off"``, ``"ramp-up"``, ``"hold"`` or
        ``"ramp-down"``), so that ``profile.phase(t) == TractionPhase.HOLD`` is a mask.

        Parameters
        ----------
        t : array_like
            Times from the start of the trial, s, any shape.

        Returns
        -------
        numpy.ndarray
            The phase names, a string array of the shape of ``t``.
        """
        t = v.finite_array("t", t)
        t_end = self.ramp_up + self.hold
        out = np.where(
            t < self.ramp_up,
            TractionPhase.RAMP_UP.value,
            np.where(t <= t_end, TractionPhase.HOLD.value, TractionPhase.RAMP_DOWN.value),
        )
        return np.where((t < 0.0) | (t > self.duration), TractionPhase.OFF.value, out)

    def to_dict(self) -> dict[str, Any]:
        """The profile as a TOML ``[traction]`` table: ``mode`` and every field (SI units).

        Returns
        -------
        dict
            ``mode`` and the fields, in SI units.
        """
        out: dict[str, Any] = {"mode": self.mode}
        for f in fields(self):
            out[f.name] = getattr(self, f.name)
        return out

    @classmethod
    def from_dict(cls, data: Any, *, body_mass: float | None = None, where: str = "traction") -> TractionProfile:
        """A profile from a ``[traction]`` table (see :func:`traction_profile_from_dict`).

        Parameters
        ----------
        data : dict
            The ``[traction]`` table.
        body_mass : float, optional
            Body mass, kg, for forces given in percent of body weight.
        where : str
            The table's name in error messages.

        Returns
        -------
        TractionProfile
            The profile of the table's ``mode``.
        """
        return traction_profile_from_dict(data, body_mass=body_mass, where=where)


@dataclass(frozen=True, kw_only=True)
class ConstantTraction(TractionProfile):
    """Static traction: ``set_force`` during the whole hold phase.

    Parameters
    ----------
    ramp_up, hold, ramp_down : float
        The durations of the ramp-up, the hold and the ramp-down, s (see :class:`TractionProfile`).
    set_force : float
        The set traction force, N, in [0, DEVICE_TRACTION_MAX].
    """

    mode: ClassVar[str] = "constant"

    set_force: float

    def _validate(self) -> None:
        object.__setattr__(self, "set_force", _force("traction.set_force", self.set_force))

    def _pattern(self, tau: np.ndarray) -> np.ndarray:
        return np.full(np.shape(tau), self.set_force)

    def _peak(self) -> float:
        return self.set_force


@dataclass(frozen=True, kw_only=True)
class IntermittentTraction(TractionProfile):
    """Intermittent traction: hold at ``hold_force``, rest at ``rest_force``, repeated.

    One cycle is ``hold_time`` at ``hold_force``, a linear ``transition`` down to
    ``rest_force``, ``rest_time`` there and a ``transition`` back up; the hold phase starts
    at the top of a cycle.

    Parameters
    ----------
    ramp_up, hold, ramp_down : float
        The durations of the ramp-up, the hold and the ramp-down, s (see :class:`TractionProfile`).
    hold_force, rest_force : float
        Forces of the hold and the rest part of a cycle, N, ``0 <= rest_force <= hold_force``.
    hold_time, rest_time : float
        Their durations, s (> 0).
    transition : float
        Duration of each change between the two forces, s (>= 0).
    """

    mode: ClassVar[str] = "intermittent"

    hold_force: float
    rest_force: float
    hold_time: float
    rest_time: float
    transition: float = 1.0

    def _validate(self) -> None:
        hf = _force("traction.hold_force", self.hold_force)
        rf = _force("traction.rest_force", self.rest_force)
        if rf > hf:
            raise ValidationError("traction.rest_force", rf, f"a rest force <= hold_force = {hf:g} N")
        object.__setattr__(self, "hold_force", hf)
        object.__setattr__(self, "rest_force", rf)
        object.__setattr__(self, "hold_time", v.positive("traction.hold_time", self.hold_time))
        object.__setattr__(self, "rest_time", v.positive("traction.rest_time", self.rest_time))
        object.__setattr__(self, "transition", v.nonnegative("traction.transition", self.transition))

    def _peak(self) -> float:
        return self.hold_force  # the hold phase starts at the top of a cycle

    @property
    def period(self) -> float:
        """One cycle, s: ``hold_time + rest_time + 2 transition``."""
        return self.hold_time + self.rest_time + 2.0 * self.transition

    def _pattern(self, tau: np.ndarray) -> np.ndarray:
        c = np.mod(tau, self.period)
        hf, rf, tr = self.hold_force, self.rest_force, self.transition
        t1 = self.hold_time
        t2 = t1 + tr
        t3 = t2 + self.rest_time
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            down = hf + (rf - hf) * np.where(tr > 0.0, np.clip((c - t1) / tr, 0.0, 1.0), 1.0)
            up = rf + (hf - rf) * np.where(tr > 0.0, np.clip((c - t3) / tr, 0.0, 1.0), 1.0)
        return np.where(c < t1, hf, np.where(c < t2, down, np.where(c < t3, rf, up)))


@dataclass(frozen=True, kw_only=True)
class HarmonicTraction(TractionProfile):
    """Harmonic (cyclic) traction: ``mean + amplitude sin(2 pi frequency tau)`` during the hold.

    Parameters
    ----------
    ramp_up, hold, ramp_down : float
        The durations of the ramp-up, the hold and the ramp-down, s (see :class:`TractionProfile`).
    mean : float
        Mean force, N.
    amplitude : float
        Amplitude, N, ``0 <= amplitude <= mean`` (the force never pushes) and
        ``mean + amplitude <= DEVICE_TRACTION_MAX``.
    frequency : float
        Frequency, Hz, in (0, MAX_HARMONIC_FREQUENCY].
    """

    mode: ClassVar[str] = "harmonic"

    mean: float
    amplitude: float
    frequency: float

    def _validate(self) -> None:
        m = _force("traction.mean", self.mean)
        a = v.nonnegative("traction.amplitude", self.amplitude)
        if a > m:
            raise ValidationError("traction.amplitude", a, f"an amplitude <= mean = {m:g} N (a cable cannot push)")
        if m + a > DEVICE_TRACTION_MAX:
            raise ValidationError("traction.amplitude", a, f"mean + amplitude <= {DEVICE_TRACTION_MAX:g} N")
        f = v.positive("traction.frequency", self.frequency)
        if f > MAX_HARMONIC_FREQUENCY:
            raise ValidationError("traction.frequency", f, f"a frequency in (0, {MAX_HARMONIC_FREQUENCY:g}] Hz")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "amplitude", a)
        object.__setattr__(self, "frequency", f)

    def _pattern(self, tau: np.ndarray) -> np.ndarray:
        return self.mean + self.amplitude * np.sin(2.0 * math.pi * self.frequency * np.asarray(tau))

    def _peak(self) -> float:
        # sin(2 pi f tau) reaches 1 at tau = 1 / (4 f); a shorter hold peaks at its end.
        if self.frequency * self.hold >= 0.25:
            return self.mean + self.amplitude
        return self.mean + self.amplitude * math.sin(2.0 * math.pi * self.frequency * self.hold)


@dataclass(frozen=True, kw_only=True)
class StepTraction(TractionProfile):
    """Progressive (rising) or regressive (falling) traction in equal steps.

    The hold phase is cut into ``steps`` equal parts; part ``j`` (0-based) holds
    ``start_force + j (end_force - start_force) / (steps - 1)``, reached by a linear
    ``transition`` of ``transition`` seconds from the previous step.

    Parameters
    ----------
    ramp_up, hold, ramp_down : float
        The durations of the ramp-up, the hold and the ramp-down, s (see :class:`TractionProfile`).
    start_force, end_force : float
        First and last step, N. ``end_force > start_force``: progressive; ``<``: regressive.
    steps : int
        Number of steps, >= 2.
    transition : float
        Duration of the change between two steps, s, ``>= 0`` and shorter than a step.
    """

    mode: ClassVar[str] = "steps"

    start_force: float
    end_force: float
    steps: int
    transition: float = 1.0

    def _validate(self) -> None:
        object.__setattr__(self, "start_force", _force("traction.start_force", self.start_force))
        object.__setattr__(self, "end_force", _force("traction.end_force", self.end_force))
        object.__setattr__(self, "steps", v.integer("traction.steps", self.steps, minimum=2))
        tr = v.nonnegative("traction.transition", self.transition)
        if tr >= self.step_time:
            raise ValidationError(
                "traction.transition", tr, f"a transition shorter than one step ({self.step_time:g} s)"
            )
        object.__setattr__(self, "transition", tr)

    def _peak(self) -> float:
        return max(self.start_force, self.end_force)  # monotone steps: the first or the last

    @property
    def step_time(self) -> float:
        """Duration of one step, s: ``hold / steps``."""
        return self.hold / self.steps

    @property
    def progressive(self) -> bool:
        """True when the steps rise."""
        return self.end_force > self.start_force

    def _pattern(self, tau: np.ndarray) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        delta = (self.end_force - self.start_force) / (self.steps - 1)
        j = np.minimum(np.floor(tau / self.step_time), self.steps - 1)
        into = tau - j * self.step_time
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            blend = np.where(self.transition > 0.0, np.clip(into / self.transition, 0.0, 1.0), 1.0)
        blend = np.where(j > 0, blend, 1.0)
        return self.start_force + delta * (j - 1.0 + blend)


#: The mode names of a ``[traction]`` table and their classes (an explicit mapping).
TRACTION_MODES: dict[str, type[TractionProfile]] = {
    "constant": ConstantTraction,
    "intermittent": IntermittentTraction,
    "harmonic": HarmonicTraction,
    "steps": StepTraction,
}

_FORCE_FIELDS = {"set_force", "hold_force", "rest_force", "mean", "amplitude", "start_force", "end_force"}


def traction_profile_from_dict(
    data: Any, *, body_mass: float | None = None, where: str = "traction"
) -> TractionProfile:
    """Build a traction profile from a TOML ``[traction]`` table.

    Parameters
    ----------
    data : dict
        ``mode`` (``"constant"``, ``"intermittent"``, ``"harmonic"`` or ``"steps"``) and the
        mode's fields in SI units (forces in N, times in s, frequency in Hz). Any force
        ``X`` may be given as ``X_percent_bw`` (percent of body weight) instead.
        ``body_mass`` (kg) may be in the table.
    body_mass : float, optional
        Body mass, kg, for the percent-of-body-weight form when the table has none.
    where : str
        The table's name in error messages.

    Returns
    -------
    TractionProfile
        The profile of the table's ``mode`` (forces in N).

    Raises
    ------
    ValidationError
        Naming the field (``traction.hold_force``, ...) for an unknown mode or key, a
        missing field or an impossible value.

    Examples
    --------
    >>> traction_profile_from_dict({"mode": "constant", "set_force": 250.0, "ramp_up": 5.0, "hold": 20.0})
    ConstantTraction(ramp_up=5.0, hold=20.0, ramp_down=0.0, set_force=250.0)
    """
    if not isinstance(data, dict):
        raise ValidationError(where, data, "a table with a mode key and the mode's fields")
    data = dict(data)
    mode = data.pop("mode", None)
    if not isinstance(mode, str) or mode not in TRACTION_MODES:
        raise ValidationError(f"{where}.mode", mode, f"one of {sorted(TRACTION_MODES)}")
    cls = TRACTION_MODES[mode]
    if "body_mass" in data:
        body_mass = data.pop("body_mass")
    kwargs = _profile_fields(cls, data, body_mass, where)
    required = [f.name for f in fields(cls) if f.default is MISSING and f.name not in kwargs]
    if required:
        raise ValidationError(f"{where}.{required[0]}", None, f"a value (mode {mode!r} needs it)")
    try:
        return cls(**kwargs)
    except ValidationError as err:
        name = err.field.removeprefix("traction.")
        raise ValidationError(f"{where}.{name}", err.value, err.expected) from None


def _profile_fields(cls: type[TractionProfile], data: dict[str, Any], body_mass: Any, where: str) -> dict[str, Any]:
    """The fields of mode ``cls`` from a table without ``mode`` and ``body_mass``, forces in N.

    A force ``X`` may come as ``X_percent_bw``, converted with ``body_mass`` (kg); any other key
    is refused with the list of the mode's keys.
    """
    known = {f.name for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        name = key.removesuffix("_percent_bw")
        if key.endswith("_percent_bw") and name in known & _FORCE_FIELDS:
            if name in data:
                raise ValidationError(f"{where}.{key}", value, f"either {name} or {key}, not both")
            if body_mass is None:
                raise ValidationError(f"{where}.body_mass", None, f"a body mass in kg to convert {key}")
            bm = v.positive(f"{where}.body_mass", body_mass)
            pct = v.nonnegative(f"{where}.{key}", value)
            kwargs[name] = pct / 100.0 * bm * STANDARD_GRAVITY
        elif key in known:
            kwargs[key] = value
        else:
            allowed = sorted(known | {f"{k}_percent_bw" for k in known & _FORCE_FIELDS} | {"body_mass"})
            raise ValidationError(f"{where}.{key}", value, f"one of the keys of mode {cls.mode!r}: {allowed}")
    return kwargs
