"""The exercise a learned feedforward belongs to, and when one may start another session.

A feedforward ``u_f`` learned by the CILC (eq. 17) is a torque per sample of one trial: it is
worth reusing only for the same motion on the same device. :class:`Exercise` names that
motion by a fingerprint of three parts:

- the **reference**: the desired trajectory ``gamma_d(k), gamma_dot_d(k)``, ``k = 0..N``, as
  the prescription samples it (so its length ``N + 1`` too);
- the **robot geometry**: the anchors ``A1``, ``A2``, the brace point, the leg's length and
  the extension ``alpha`` of the session (they set the moment arms and the gravity torque);
- the **sample time** ``dt``.

Each part is hashed (SHA-256) from numbers rounded to 12 decimals (so that the last bits of a
``sin`` on another machine do not make two identical plans differ) and the key hashes the
three. Everything else of a prescription (the traction profile, the gains, the limits, the
patient's mass, the number of trials) may change between sessions without making the
feedforward a wrong start: the learning guard judges it trial by trial.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tractionlab.clinic.prescription import Prescription
from tractionlab.core.validation import ValidationError

__all__ = ["EXERCISE_FORMAT", "Exercise", "exercise_of"]

#: Version of the fingerprint's definition (part of every hash: a change of definition is a new key).
EXERCISE_FORMAT = 1
_DECIMALS = 12


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _rounded(values: Any) -> list[float]:
    arr = np.round(np.asarray(values, dtype=float).ravel(), _DECIMALS) + 0.0  # + 0.0: no -0.0
    return [float(x) for x in arr]


@dataclass(frozen=True)
class Exercise:
    """The fingerprint of an exercise (see the module docstring).

    Attributes
    ----------
    key : str
        SHA-256 (hex) of the format, ``dt``, the reference hash and the geometry hash.
    dt : float
        Sample time, s.
    n_steps : int
        ``N``, the number of control periods of a trial.
    reference_sha256 : str
        Hash of the sampled desired trajectory.
    geometry_sha256 : str
        Hash of :attr:`geometry`.
    geometry : dict
        ``anchor_1``, ``anchor_2``, ``brace`` (m), ``leg_length`` (m), ``alpha`` (rad), rounded.
    """

    key: str
    dt: float
    n_steps: int
    reference_sha256: str
    geometry_sha256: str
    geometry: dict[str, Any]

    def differences(self, other: Exercise) -> tuple[str, ...]:
        """What differs from ``other``, in words (empty when the keys agree).

        Parameters
        ----------
        other : Exercise
            The exercise to compare with (e.g. the one a stored feedforward was learned for).

        Returns
        -------
        tuple of str
            One phrase per difference (sample time, reference trajectory, robot geometry).
        """
        if not isinstance(other, Exercise):
            raise ValidationError("exercise", other, "a tractionlab Exercise")
        if self.key == other.key:
            return ()
        found = []
        if not math.isclose(self.dt, other.dt, rel_tol=0.0, abs_tol=10.0**-_DECIMALS):
            found.append(f"sample time ({other.dt:g} s there, {self.dt:g} s here)")
        if self.reference_sha256 != other.reference_sha256:
            detail = (
                f"{other.n_steps} steps there, {self.n_steps} here" if other.n_steps != self.n_steps else "same length"
            )
            found.append(f"reference trajectory ({detail})")
        if self.geometry_sha256 != other.geometry_sha256:
            names = sorted(k for k in self.geometry if self.geometry.get(k) != other.geometry.get(k))
            found.append("robot geometry (" + ", ".join(names or ["?"]) + ")")
        return tuple(found) or ("fingerprint format",)


def exercise_of(prescription: Prescription) -> Exercise:
    """The :class:`Exercise` of a prescription's session.

    Parameters
    ----------
    prescription : Prescription
        The prescription.

    Returns
    -------
    Exercise
        Its fingerprint.
    """
    if not isinstance(prescription, Prescription):
        raise ValidationError("prescription", prescription, "a tractionlab Prescription")
    p = prescription
    ref = p.reference()
    dt = float(p.session.dt)
    reference = _digest({"format": EXERCISE_FORMAT, "gamma": _rounded(ref.gamma), "gamma_dot": _rounded(ref.gamma_dot)})
    robot = p.robot
    brace = robot.brace if robot.brace is not None else (0.0, robot.leg.length, 0.0)
    geometry = {
        "anchor_1": _rounded(robot.anchor_1),
        "anchor_2": _rounded(robot.anchor_2),
        "brace": _rounded(brace),
        "leg_length": _rounded(robot.leg.length)[0],
        "alpha": _rounded(p.alpha)[0],
    }
    geometry_hash = _digest({"format": EXERCISE_FORMAT, **geometry})
    key = _digest({"format": EXERCISE_FORMAT, "dt": _rounded(dt)[0], "reference": reference, "geometry": geometry_hash})
    return Exercise(
        key=key,
        dt=dt,
        n_steps=int(p.session.n_steps),
        reference_sha256=reference,
        geometry_sha256=geometry_hash,
        geometry=geometry,
    )
