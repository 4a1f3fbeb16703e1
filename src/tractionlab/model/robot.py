"""The robot of the paper: geometry, kinematics, Jacobian and the terms of its dynamics.

Frames and conventions (paper section II.B, NOTES.md):

* Origin at the hip, the spherical joint of the combined legs. In the holder frame the leg
  lies along +y and the brace is at ``B0`` (``(0, L_L, 0)`` for the paper's robot).
* The holder frame is rotated by ``alpha`` about x (extension), the leg by ``gamma`` about the
  holder's z axis (side bending): ``R_B = Rot_x(alpha) Rot_z(gamma)``, ``R_A = Rot_x(alpha)``
  (eq. 3). Gravity acts along world -z.
* Cable ``i`` runs from anchor ``A_i`` to the brace; ``S_i`` is the unit vector from ``A_i``
  to ``B`` (eq. 4). Cables only pull: cable ``i`` pulls the brace with force
  ``-tau_i S_i``, ``tau_i >= 0``.
* ``J_i = dL_i/dgamma = (b x s_i)_z`` (eq. 9-10, with omega = (0, 0, gamma_dot)), so the
  generalised torque of the tensions about the hip is ``u = -J^T tau`` (the paper writes
  ``J^T tau``; NOTES.md).

Arrays are time- or batch-leading: ``gamma`` of any shape ``S`` gives lengths ``S + (2,)``,
directions ``S + (2, 3)``. SI units and radians throughout.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.files import read_toml, write_toml_atomic
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.device import (
    DEVICE_EXTENSION,
    DEVICE_SIDE_BENDING,
    DEVICE_TENSION_MAX,
    DEVICE_TENSION_MIN,
)
from tractionlab.model.kinematics import ForwardKinematics, forward_kinematics, side_bending
from tractionlab.model.tensions import TensionDistribution, TensionPriority, tension_distribution

__all__ = [
    "AnthropometryWarning",
    "ForwardKinematics",
    "Leg",
    "Pose",
    "Robot",
    "SingularityReport",
    "TensionDistribution",
]

#: Gravitational acceleration used by default, m/s^2.
STANDARD_GRAVITY = 9.81
#: The default anchors of NOTES.md, m: beyond the feet, both cables keep a moment arm.
PAPER_ANCHOR_1 = (-0.6, 1.3, 0.0)
PAPER_ANCHOR_2 = (0.6, 1.3, 0.0)


class AnthropometryWarning(UserWarning):
    """A leg model far from what anthropometric tables give for a human body."""


# Two-leg mass fraction of body mass and hip-to-ankle length fraction of stature, from the
# de Leva (1996) tables (see tractionlab.model.patient); used to judge a leg model's plausibility.
_TWO_LEG_MASS_FRACTION = {"male": 2 * (0.1416 + 0.0433 + 0.0137), "female": 2 * (0.1478 + 0.0481 + 0.0129)}
_LEG_LENGTH_FRACTION = {"male": (422.2 + 434.0) / 1741.0, "female": (368.5 + 432.3) / 1735.0}
_PLAUSIBLE_BMI = (14.0, 60.0)


@dataclass(frozen=True)
class Leg:
    """The moving body: the patient's two legs combined into one segment (paper, Fig. 3-4).

    Parameters
    ----------
    mass : float
        Combined mass of both legs, kg (> 0). The paper uses 14 kg.
    length : float
        Hip-joint centre to ankle brace, m (> 0). The paper's ``L_L`` = 0.9 m.
    inertia : float
        Rotational inertia about the hip's z axis (the side-bending axis), kg m^2 (> 0).
        ``M(x) = I`` in eq. (12).
    com_distance : float
        Hip to the centre of mass along the leg, m, in (0, length]. Eq. (14) assumes
        ``L_L / 2``.

    Notes
    -----
    A leg whose mass is outside what the de Leva tables give for a body with a body-mass
    index of 14-60 at the stature implied by ``length`` raises an :class:`AnthropometryWarning`
    (the paper's 14 kg for a 0.9 m leg does). It is a warning, not an error.
    """

    mass: float
    length: float
    inertia: float
    com_distance: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", v.positive("leg.mass", self.mass))
        object.__setattr__(self, "length", v.positive("leg.length", self.length))
        object.__setattr__(self, "inertia", v.positive("leg.inertia", self.inertia))
        d = v.positive("leg.com_distance", self.com_distance)
        if d > self.length:
            raise ValidationError("leg.com_distance", d, f"a distance in (0, leg.length = {self.length}] m")
        object.__setattr__(self, "com_distance", d)
        # The inertia about the hip is at least that of the point mass at the centre of mass
        # would be if all of it were there; anything below m d^2 is not a physical body.
        if self.inertia < self.mass * d * d * (1.0 - 1e-9):
            raise ValidationError(
                "leg.inertia",
                self.inertia,
                f">= mass * com_distance^2 = {self.mass * d * d:.4g} kg m^2 (parallel-axis bound)",
            )
        self._check_anthropometry()

    @classmethod
    def slender_rod(cls, mass: float, length: float) -> Leg:
        """A uniform slender rod about its end: ``I = m L^2 / 3``, centre of mass at ``L / 2``.

        Parameters
        ----------
        mass : float
            Mass of the leg, kg (> 0).
        length : float
            Hip to brace, m (> 0).

        Returns
        -------
        Leg
            ``inertia = m L^2 / 3`` (kg m^2), ``com_distance = L / 2`` (m).
        """
        mass = v.positive("leg.mass", mass)
        length = v.positive("leg.length", length)
        return cls(mass=mass, length=length, inertia=mass * length**2 / 3.0, com_distance=length / 2.0)

    def anthropometry_warning(self) -> str | None:
        """Why this leg is far from the de Leva (1996) tables, or None when it is plausible.

        The two-leg mass must lie in what the tables give for a body-mass index of 14-60 at the
        stature that ``length`` implies (either sex).

        Returns
        -------
        str or None
            The message of the :class:`AnthropometryWarning` (masses in kg, the length in m), or None.
        """
        lows, highs = [], []
        for sex in ("male", "female"):
            stature = self.length / _LEG_LENGTH_FRACTION[sex]
            lows.append(_PLAUSIBLE_BMI[0] * stature**2 * _TWO_LEG_MASS_FRACTION[sex])
            highs.append(_PLAUSIBLE_BMI[1] * stature**2 * _TWO_LEG_MASS_FRACTION[sex])
        low, high = min(lows), max(highs)
        if low <= self.mass <= high:
            return None
        return (
            f"leg.mass = {self.mass:g} kg is outside {low:.1f}-{high:.1f} kg, the two-leg mass "
            f"that the de Leva (1996) tables give for a body mass index of "
            f"{_PLAUSIBLE_BMI[0]:g}-{_PLAUSIBLE_BMI[1]:g} at the stature implied by "
            f"leg.length = {self.length:g} m; consider tractionlab.Patient for a patient-specific leg"
        )

    def _check_anthropometry(self) -> None:
        message = self.anthropometry_warning()
        if message is not None:
            warnings.warn(message, AnthropometryWarning, stacklevel=4)


@dataclass(frozen=True)
class SingularityReport:
    """Jacobian analysis over a range of side bending (:meth:`Robot.singularity_report`).

    Attributes
    ----------
    gamma : numpy.ndarray
        The side-bending angles analysed, rad, shape ``(n,)``.
    singular_values : numpy.ndarray
        The one singular value of the 2 x 1 Jacobian, ``||J||``, m, shape ``(n,)``.
    rank : numpy.ndarray
        Numerical rank of J (1, or 0 at a singularity), shape ``(n,)``.
    moment_arms : numpy.ndarray
        Each cable's moment arm about the hip, ``|J_i|``, m, shape ``(n, 2)``.
    min_moment_arm : float
        The smallest moment arm over the range, m.
    gamma_at_min : float
        Where it occurs, rad.
    cable_at_min : int
        Which cable (0 or 1) it belongs to.
    opposite_sides : numpy.ndarray
        True where the cables pull on opposite sides of the hip (``J_1 J_2 < 0``), the
        condition for positive tensions to produce torque of either sign.
    """

    gamma: np.ndarray
    singular_values: np.ndarray
    rank: np.ndarray
    moment_arms: np.ndarray
    min_moment_arm: float
    gamma_at_min: float
    cable_at_min: int
    opposite_sides: np.ndarray

    @property
    def singular(self) -> bool:
        """True when the Jacobian loses rank somewhere in the range."""
        return bool(np.any(self.rank < 1))


class Pose(NamedTuple):
    """The robot's kinematics at one side bending, on Python floats (:meth:`Robot.pose`).

    The numbers of the array methods to the bit (:meth:`Robot.cable_lengths`,
    :meth:`Robot.jacobian`, :meth:`Robot.traction_coefficients`, :meth:`Robot.leg_axis`,
    :meth:`Robot.traction_force`, :meth:`Robot.generalized_torque`), for the code that works one
    sample at a time (the supervisor's checks, one demand's tension distribution, the leg's axial
    load): a tenth of their time, without arrays or validation.

    Attributes
    ----------
    gamma : float
        Side bending, rad.
    lengths : tuple of 2 floats
        ``(L_1, L_2)`` (eq. 3), m.
    jacobian : tuple of 2 floats
        ``(J_1, J_2)`` (eq. 10), m.
    coefficients : tuple of 2 floats
        ``-S_i . e``, N of traction per N of tension.
    axis : tuple of 2 floats
        The holder-frame x and y of the leg's unit axis ``e`` (its z is 0).
    """

    gamma: float
    lengths: tuple[float, float]
    jacobian: tuple[float, float]
    coefficients: tuple[float, float]
    axis: tuple[float, float]

    def traction(self, tau_1: float, tau_2: float) -> float:
        """:meth:`Robot.traction_force` of the tensions ``tau_1, tau_2`` (N) at this pose, N."""
        return 0.0 + tau_1 * self.coefficients[0] + tau_2 * self.coefficients[1]  # np.sum's order

    def torque(self, tau_1: float, tau_2: float) -> float:
        """:meth:`Robot.generalized_torque` ``-J^T tau`` of the tensions at this pose, N m."""
        return -(0.0 + tau_1 * self.jacobian[0] + tau_2 * self.jacobian[1])

    def axis_z(self, alpha: float) -> float:
        """The world-vertical component of the leg's axis at extension ``alpha`` (rad), as
        ``Robot.leg_axis(gamma, alpha)[2]``."""
        return float(np.sin(alpha)) * self.axis[1]  # numpy's sine, as the robot's


@dataclass(frozen=True)
class Robot:
    """A two-cable traction robot as validated data (paper section II, NOTES.md).

    Parameters
    ----------
    anchor_1, anchor_2 : tuple of 3 floats
        Actuator anchor points ``A1``, ``A2`` in the holder frame, m. Planar model: z = 0.
    leg : Leg
        The moving legs.
    brace : tuple of 3 floats, optional
        Brace point ``B0`` in the holder frame at gamma = 0, m, on the leg's axis ``(0, y, 0)``;
        default None: ``(0, leg.length, 0)``, which follows the leg when it is replaced.
    gravity : float
        Gravitational acceleration, m/s^2 (> 0).
    tension_min, tension_max : float
        Cable tension limits, N, ``0 <= tension_min < tension_max``. A small positive minimum
        keeps the cables taut.
    gamma_limits : tuple of 2 floats
        Side-bending range of motion, rad, inside (-pi/2, pi/2). The paper: +-15 deg.
    alpha_limits : tuple of 2 floats
        Extension range (frame tilt), rad, inside [0, pi/2]. The paper: 0 to 50 deg.
    """

    anchor_1: tuple[float, float, float]
    anchor_2: tuple[float, float, float]
    leg: Leg
    brace: tuple[float, float, float] | None = None
    gravity: float = STANDARD_GRAVITY
    tension_min: float = DEVICE_TENSION_MIN
    tension_max: float = DEVICE_TENSION_MAX
    gamma_limits: tuple[float, float] = (-DEVICE_SIDE_BENDING, DEVICE_SIDE_BENDING)
    alpha_limits: tuple[float, float] = (0.0, DEVICE_EXTENSION)
    _anchors: np.ndarray = field(init=False, repr=False, compare=False)
    _b0: np.ndarray = field(init=False, repr=False, compare=False)
    _floats: tuple[float, float, float, tuple[tuple[float, float, float], ...]] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if not isinstance(self.leg, Leg):
            raise ValidationError("robot.leg", self.leg, "a tractionlab.Leg")
        self._set_points()
        self._set_limits()
        self._check_anchors()

    def _set_points(self) -> None:
        """Validate and store the anchors and the brace (planar, brace on the leg's axis)."""
        a1 = v.vector("robot.anchor_1", self.anchor_1, 3)
        a2 = v.vector("robot.anchor_2", self.anchor_2, 3)
        b0 = (0.0, self.leg.length, 0.0) if self.brace is None else v.vector("robot.brace", self.brace, 3)
        if self.brace is not None:
            object.__setattr__(self, "brace", b0)  # as given (None: follows the leg's length)
        for name, p in (("robot.anchor_1", a1), ("robot.anchor_2", a2), ("robot.brace", b0)):
            if p[2] != 0.0:
                raise ValidationError(name, p, "a point in the holder's plane (z = 0): the model is planar")
        if b0[0] != 0.0 or b0[1] < 1e-3:
            raise ValidationError(
                "robot.brace", b0, "a brace on the leg's axis, (0, y, 0) with y >= 1 mm (the leg lies along +y)"
            )
        object.__setattr__(self, "anchor_1", a1)
        object.__setattr__(self, "anchor_2", a2)
        anchors = np.array([a1, a2], dtype=float)
        anchors.flags.writeable = False
        b0_arr = np.array(b0, dtype=float)
        b0_arr.flags.writeable = False
        object.__setattr__(self, "_anchors", anchors)
        object.__setattr__(self, "_b0", b0_arr)
        norm = float(np.linalg.norm(b0_arr))  # as the array methods divide by it
        floats = tuple((float(a[0]), float(a[1]), float(a[2])) for a in anchors)
        object.__setattr__(self, "_floats", (float(b0_arr[0]), float(b0_arr[1]), norm, floats))

    def _set_limits(self) -> None:
        """Validate and store the ranges of motion, gravity and the tension limits."""
        gl = v.vector("robot.gamma_limits", self.gamma_limits, 2)
        v.ordered("robot.gamma_limits", *gl)
        if not (-math.pi / 2 < gl[0] and gl[1] < math.pi / 2):
            raise ValidationError("robot.gamma_limits", gl, "limits inside (-pi/2, pi/2) rad")
        al = v.vector("robot.alpha_limits", self.alpha_limits, 2)
        v.ordered("robot.alpha_limits", *al)
        if not (0.0 <= al[0] and al[1] <= math.pi / 2):
            raise ValidationError("robot.alpha_limits", al, "limits inside [0, pi/2] rad")
        g = v.positive("robot.gravity", self.gravity)
        tmin = v.nonnegative("robot.tension_min", self.tension_min)
        tmax = v.positive("robot.tension_max", self.tension_max)
        if not tmin < tmax:
            raise ValidationError("robot.tension_max", tmax, f"> tension_min = {tmin} N")
        for name, value in (
            ("gravity", g), ("tension_min", tmin), ("tension_max", tmax), ("gamma_limits", gl), ("alpha_limits", al),
        ):  # fmt: skip
            object.__setattr__(self, name, value)

    def _check_anchors(self) -> None:
        """Anchors apart from each other, away from the hip and off the brace's path."""
        a1, a2 = self.anchor_1, self.anchor_2
        if math.dist(a1, a2) < 1e-3:
            raise ValidationError("robot.anchor_2", a2, f"an anchor apart from anchor_1 = {a1} (>= 1 mm)")
        for i, name in enumerate(("robot.anchor_1", "robot.anchor_2")):
            if math.hypot(*self._anchors[i]) < 1e-3:
                raise ValidationError(name, tuple(self._anchors[i]), "an anchor away from the hip (>= 1 mm)")
            shortest = self._shortest_cable(i)
            if shortest < 1e-3:
                raise ValidationError(
                    name,
                    tuple(self._anchors[i]),
                    "an anchor off the brace's path (cable length >= 1 mm over the side-bending "
                    f"range; it comes to {shortest * 1e3:.3g} mm)",
                )

    def _shortest_cable(self, i: int) -> float:
        grid = np.linspace(self.gamma_limits[0], self.gamma_limits[1], 2001)
        aligned = math.atan2(self._anchors[i, 1], self._anchors[i, 0]) - math.atan2(self._b0[1], self._b0[0])
        aligned = (aligned + math.pi) % (2 * math.pi) - math.pi
        if self.gamma_limits[0] <= aligned <= self.gamma_limits[1]:
            grid = np.append(grid, aligned)
        return float(np.min(self.cable_lengths(grid)[..., i]))

    # ------------------------------------------------------------------ construction
    @classmethod
    def paper(cls, **overrides: Any) -> Robot:
        """The paper's robot: 14 kg, 0.9 m slender-rod leg, anchors of NOTES.md.

        ``A1 = (-0.6, 1.3, 0)`` m, ``A2 = (0.6, 1.3, 0)`` m, ``I = m L^2 / 3 = 3.78 kg m^2``,
        side bending +-15 deg, extension 0-50 deg. Keyword arguments replace fields. The leg
        is lighter than anthropometric tables give (an :class:`AnthropometryWarning`).

        Parameters
        ----------
        **overrides : Any
            Fields of :class:`Robot` to replace (validated as usual).

        Returns
        -------
        Robot
            The paper's robot.
        """
        base: dict[str, Any] = {
            "anchor_1": PAPER_ANCHOR_1,
            "anchor_2": PAPER_ANCHOR_2,
            "leg": Leg.slender_rod(14.0, 0.9),
        }
        base.update(overrides)
        return cls(**base)

    def replace(self, **changes: Any) -> Robot:
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes : Any
            Fields of :class:`Robot` and their new values.

        Returns
        -------
        Robot
            The new robot (the original is unchanged).
        """
        return replace(self, **changes)

    # ------------------------------------------------------------------ read-only views
    @property
    def anchors(self) -> np.ndarray:
        """Both anchor points, ``(2, 3)``, m (read-only)."""
        return self._anchors

    @property
    def A1(self) -> np.ndarray:
        """Anchor point A1 in the holder frame, m."""
        return self._anchors[0]

    @property
    def A2(self) -> np.ndarray:
        """Anchor point A2 in the holder frame, m."""
        return self._anchors[1]

    @property
    def B0(self) -> np.ndarray:
        """Brace point at gamma = 0 in the holder frame, m."""
        return self._b0

    @property
    def inertia(self) -> float:
        """``M(x) = I``, the leg's inertia about the hip z axis, kg m^2 (eq. 12)."""
        return self.leg.inertia

    # ------------------------------------------------------------------ kinematics
    def brace_position(self, gamma: Any) -> np.ndarray:
        """``R_z(gamma) B0``: the brace in the holder frame, ``S + (3,)``, m.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.

        Returns
        -------
        numpy.ndarray
            The brace point, m, ``S + (3,)`` (z = 0).
        """
        g = v.finite_array("gamma", gamma)
        c, s = np.cos(g), np.sin(g)
        bx, by = self._b0[0], self._b0[1]
        return np.stack([c * bx - s * by, s * bx + c * by, np.zeros_like(g)], axis=-1)

    def pose(self, gamma: float) -> Pose:
        """The kinematics at one side bending on Python floats (:class:`Pose`): the array
        methods' operations in their order, so their numbers to the bit.

        Parameters
        ----------
        gamma : float
            Side bending, rad, finite (not checked: the caller's is a validated sample).

        Returns
        -------
        Pose
        """
        c, s = float(np.cos(gamma)), float(np.sin(gamma))  # numpy's, as brace_position's
        bx, by, norm, anchors = self._floats
        x, y = c * bx - s * by, s * bx + c * by  # the brace R_z(gamma) B0, z = 0
        ex, ey, ez = x / norm, y / norm, 0.0 / norm
        lengths, jac, coef = [], [], []
        for ax, ay, az in anchors:
            vx, vy, vz = x - ax, y - ay, 0.0 - az
            length = math.sqrt(0.0 + vx * vx + vy * vy + vz * vz)
            lengths.append(length)
            jac.append((x * vy - y * vx) / length)
            coef.append(-(0.0 + vx / length * ex + vy / length * ey + vz / length * ez))
        return Pose(float(gamma), (lengths[0], lengths[1]), (jac[0], jac[1]), (coef[0], coef[1]), (ex, ey))

    def _cable_vectors(self, gamma: np.ndarray) -> np.ndarray:
        """``L_i s_i = R_z(gamma) B0 - A_i`` in the holder frame, ``S + (2, 3)``."""
        return self.brace_position(gamma)[..., None, :] - self._anchors

    def cable_lengths(self, gamma: Any, alpha: Any = 0.0) -> np.ndarray:
        """Cable lengths ``L_i`` (eq. 3), ``S + (2,)``, m.

        ``alpha`` rotates anchors and brace together, so it does not change the lengths; it is
        accepted (and broadcast) so that a pose is always given the same way.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.
        alpha : array_like
            Extension, rad, broadcast with ``gamma``.

        Returns
        -------
        numpy.ndarray
            ``(L_1, L_2)``, m, ``S + (2,)``.
        """
        g, _a = np.broadcast_arrays(v.finite_array("gamma", gamma), v.finite_array("alpha", alpha))
        return np.linalg.norm(self._cable_vectors(g), axis=-1)

    def cable_directions(self, gamma: Any, alpha: Any = 0.0) -> np.ndarray:
        """Unit vectors ``S_i`` from ``A_i`` to the brace in the world frame (eq. 4), ``S + (2, 3)``.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.
        alpha : array_like
            Extension, rad, broadcast with ``gamma``.

        Returns
        -------
        numpy.ndarray
            ``(S_1, S_2)``, unit vectors, ``S + (2, 3)``.
        """
        g, a = np.broadcast_arrays(v.finite_array("gamma", gamma), v.finite_array("alpha", alpha))
        vec = self._cable_vectors(g)
        s = vec / np.linalg.norm(vec, axis=-1, keepdims=True)
        ca, sa = np.cos(a)[..., None], np.sin(a)[..., None]
        # Rot_x(alpha) applied to each holder-frame direction.
        return np.stack([s[..., 0], ca * s[..., 1] - sa * s[..., 2], sa * s[..., 1] + ca * s[..., 2]], axis=-1)

    def jacobian(self, gamma: Any) -> np.ndarray:
        """``J_i = dL_i/dgamma = (R_B B0 x S_i)_z`` (eq. 9-10), ``S + (2,)``, m.

        The holder-frame z component of eq. (10): with omega = (0, 0, gamma_dot) the other two
        components multiply zero. ``|J_i|`` is cable i's moment arm about the hip.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.

        Returns
        -------
        numpy.ndarray
            ``(J_1, J_2)``, m (m/rad), ``S + (2,)``.
        """
        g = v.finite_array("gamma", gamma)
        b = self.brace_position(g)
        vec = b[..., None, :] - self._anchors
        length = np.linalg.norm(vec, axis=-1)
        cross_z = b[..., None, 0] * vec[..., 1] - b[..., None, 1] * vec[..., 0]
        return cross_z / length

    def leg_axis(self, gamma: Any, alpha: Any = 0.0) -> np.ndarray:
        """Unit vector from the hip to the brace in the world frame, ``S + (3,)``.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.
        alpha : array_like
            Extension, rad, broadcast with ``gamma``.

        Returns
        -------
        numpy.ndarray
            The unit vector, ``S + (3,)``.
        """
        g, a = np.broadcast_arrays(v.finite_array("gamma", gamma), v.finite_array("alpha", alpha))
        b = self.brace_position(g) / np.linalg.norm(self._b0)
        ca, sa = np.cos(a), np.sin(a)
        return np.stack([b[..., 0], ca * b[..., 1], sa * b[..., 1]], axis=-1)

    def side_bending(self, lengths: Any, cable: int | None = None, *, margin: float = 1e-6) -> np.ndarray:
        """Side bending ``gamma`` from cable lengths (forward kinematics, eq. 5-6), rad, shape ``S``.

        :func:`tractionlab.model.kinematics.side_bending` of this robot: from both lengths
        ``S + (2,)`` (least squares) when ``cable`` is None, from one cable's lengths ``S`` when
        it is 0 or 1. Raises :class:`KinematicsError` when a length fits no pose in the range
        of motion (``margin`` rad beyond ``gamma_limits`` accepted).

        Parameters
        ----------
        lengths : array_like
            Cable lengths, m: ``S + (2,)`` for both cables, ``S`` for one.
        cable : int or None
            None for both cables, 0 or 1 for that cable alone.
        margin : float
            How far beyond ``gamma_limits`` a pose is still accepted, rad.

        Returns
        -------
        numpy.ndarray
            ``gamma``, rad, shape ``S``.
        """
        return side_bending(self, lengths, cable, margin=margin)

    def forward_kinematics(self, lengths: Any, *, margin: float = 1e-6, iterations: int = 8) -> ForwardKinematics:
        """Side bending from both cable lengths ``S + (2,)``, with the residual (over-determined pose).

        :func:`tractionlab.model.kinematics.forward_kinematics` of this robot (Gauss-Newton from
        the single-cable solutions, ``iterations`` steps).

        Parameters
        ----------
        lengths : array_like
            Both cable lengths, m, ``S + (2,)``.
        margin : float
            How far beyond ``gamma_limits`` a pose is still accepted, rad.
        iterations : int
            Gauss-Newton steps.

        Returns
        -------
        ForwardKinematics
            The side bending (rad) and the residual of the lengths (m).
        """
        return forward_kinematics(self, lengths, margin=margin, iterations=iterations)

    def singularity_report(self, gamma: Any = None, *, n: int = 301, tol: float = 1e-9) -> SingularityReport:
        """Singular values and moment arms of J over a range of side bending.

        Parameters
        ----------
        gamma : array_like, optional
            Angles to analyse, rad; default ``n`` points over ``gamma_limits``.
        n : int
            Number of angles when ``gamma`` is not given (>= 1).
        tol : float
            A singular value below ``tol`` (m) counts as rank loss.

        Returns
        -------
        SingularityReport
            The singular values and moment arms (m) at each angle and the smallest arm.
        """
        if gamma is None:
            g = np.linspace(*self.gamma_limits, v.integer("n", n, minimum=1))
        else:
            g = np.atleast_1d(v.finite_array("gamma", gamma))
            if g.ndim != 1 or g.size == 0:
                raise ValidationError("gamma", g, "a non-empty 1-D array of side-bending angles")
        jac = self.jacobian(g)
        sv = np.linalg.norm(jac, axis=-1)
        arms = np.abs(jac)
        k = int(np.argmin(arms))
        row, col = divmod(k, 2)
        return SingularityReport(
            gamma=g,
            singular_values=sv,
            rank=(sv > tol).astype(int),
            moment_arms=arms,
            min_moment_arm=float(arms[row, col]),
            gamma_at_min=float(g[row]),
            cable_at_min=int(col),
            opposite_sides=jac[:, 0] * jac[:, 1] < 0.0,
        )

    # ------------------------------------------------------------------ dynamics terms
    def potential_energy(self, gamma: Any, alpha: Any) -> np.ndarray:
        """``p = m g d sin(alpha) cos(gamma)``: the leg's potential energy, J.

        The centre of mass ``R_x(alpha) R_z(gamma) (0, d, 0)`` is at height
        ``d cos(gamma) sin(alpha)``.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.
        alpha : array_like
            Extension, rad, broadcast with ``gamma``.

        Returns
        -------
        numpy.ndarray
            ``p``, J, of the broadcast shape of ``gamma`` and ``alpha``.
        """
        g, a = np.broadcast_arrays(v.finite_array("gamma", gamma), v.finite_array("alpha", alpha))
        return self.leg.mass * self.gravity * self.leg.com_distance * np.sin(a) * np.cos(g)

    def gravity_torque(self, gamma: Any, alpha: Any) -> np.ndarray:
        """``G = dp/dgamma = -m g d sin(alpha) sin(gamma)`` (eq. 14), N m.

        G is on the left of ``I gamma_ddot + G + T_d = u``: with alpha > 0 it pushes the leg
        away from gamma = 0, an inverted pendulum on a tilted plane.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.
        alpha : array_like
            Extension, rad, broadcast with ``gamma``.

        Returns
        -------
        numpy.ndarray
            ``G``, N m, of the broadcast shape of ``gamma`` and ``alpha``.
        """
        g, a = np.broadcast_arrays(v.finite_array("gamma", gamma), v.finite_array("alpha", alpha))
        return -self.leg.mass * self.gravity * self.leg.com_distance * np.sin(a) * np.sin(g)

    def _tensions_array(self, tensions: Any) -> np.ndarray:
        tau = v.last_axis("tensions", tensions, 2)
        if np.any(tau < 0.0):
            raise ValidationError("tensions", tau, "tensions >= 0 N (cables only pull)")
        return tau

    def generalized_torque(self, tensions: Any, gamma: Any) -> np.ndarray:
        """``u = -J^T tau``: the torque about the hip of cable tensions ``tau >= 0`` (N m).

        Cable i pulls the brace with ``-tau_i S_i``; its moment about the hip z axis is
        ``-tau_i J_i`` (NOTES.md on the paper's sign).

        Parameters
        ----------
        tensions : array_like
            Cable tensions ``(tau_1, tau_2)``, N (>= 0), ``S + (2,)``.
        gamma : array_like
            Side bending, rad, any shape ``S``.

        Returns
        -------
        numpy.ndarray
            ``u``, N m, shape ``S``.
        """
        tau = self._tensions_array(tensions)
        return -np.sum(tau * self.jacobian(gamma), axis=-1)

    def traction_coefficients(self, gamma: Any) -> np.ndarray:
        """``-S_i . e``: the traction along the leg per newton of tension in cable i, ``S + (2,)``.

        ``e`` is the unit vector from the hip to the brace (holder frame).

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, any shape ``S``.

        Returns
        -------
        numpy.ndarray
            ``-S_i . e`` per cable (N of traction per N of tension), ``S + (2,)``.
        """
        b = self.brace_position(gamma)
        e = b / np.linalg.norm(self._b0)
        vec = b[..., None, :] - self._anchors
        s = vec / np.linalg.norm(vec, axis=-1, keepdims=True)
        return -np.sum(s * e[..., None, :], axis=-1)

    def traction_force(self, tensions: Any, gamma: Any) -> np.ndarray:
        """The pull of the cables along the leg, away from the hip: ``F = -sum tau_i S_i . e``, N.

        This force, reacted at the hip, is the traction on the lumbar spine.

        Parameters
        ----------
        tensions : array_like
            Cable tensions ``(tau_1, tau_2)``, N (>= 0), ``S + (2,)``.
        gamma : array_like
            Side bending, rad, any shape ``S``.

        Returns
        -------
        numpy.ndarray
            ``F``, N, shape ``S``.
        """
        tau = self._tensions_array(tensions)
        return np.sum(tau * self.traction_coefficients(gamma), axis=-1)

    def tensions(
        self,
        torque: Any,
        traction: Any,
        gamma: Any,
        alpha: Any = 0.0,
        *,
        priority: TensionPriority | str = TensionPriority.MOTION,
    ) -> TensionDistribution:
        """Cable tensions giving a generalised torque and a traction force, inside the limits.

        :func:`tractionlab.model.tensions.tension_distribution` of this robot (its docstring
        gives the method and the parameters).

        Parameters
        ----------
        torque, traction : array_like
            Demanded generalised torque ``u``, N m, and traction force, N.
        gamma, alpha : array_like
            The pose, rad.
        priority : TensionPriority or {"motion", "refuse"}
            Keep the torque and cap the traction where a demand cannot be met, or refuse
            (:class:`InfeasibleError`).

        Returns
        -------
        TensionDistribution
            The tensions (N), the torque and traction they give, and whether the demand was met.
        """
        return tension_distribution(self, torque, traction, gamma, alpha, priority=priority)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """The robot as plain TOML-ready data (degrees for the angle limits).

        Returns
        -------
        dict
            The ``[robot]`` table: anchors, brace (or None), gravity and tension limits in SI units,
            ``gamma_limits_deg``, ``alpha_limits_deg`` and the ``leg`` table.
        """
        return {
            "anchor_1": list(self.anchor_1),
            "anchor_2": list(self.anchor_2),
            "brace": list(self.brace) if self.brace is not None else None,
            "gravity": self.gravity,
            "tension_min": self.tension_min,
            "tension_max": self.tension_max,
            "gamma_limits_deg": [to_deg(x) for x in self.gamma_limits],
            "alpha_limits_deg": [to_deg(x) for x in self.alpha_limits],
            "leg": {f.name: getattr(self.leg, f.name) for f in fields(Leg)},
        }

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "robot") -> Robot:
        """Build a robot from :meth:`to_dict`'s layout; unknown keys are refused.

        Parameters
        ----------
        data : dict
            The ``[robot]`` table: anchors, brace, gravity and tension limits in SI units, the
            ranges of motion in degrees (``gamma_limits_deg``, ``alpha_limits_deg``) and a
            ``leg`` table (mass and length; inertia and centre of mass default to a slender rod).
        where : str
            The table's name in error messages.

        Raises
        ------
        ValidationError
            Naming the field (``robot.leg.mass``, ...) for an unknown or missing key or an
            impossible value.
        """
        if not isinstance(data, dict):
            raise ValidationError(where, data, "a table of robot fields")
        unknown = sorted(set(data) - _ROBOT_KEYS)
        if unknown:
            raise ValidationError(f"{where}.{unknown[0]}", data[unknown[0]], f"one of the keys {sorted(_ROBOT_KEYS)}")
        for key in ("anchor_1", "anchor_2", "leg"):
            if key not in data:
                raise ValidationError(f"{where}.{key}", None, "a value (the field is required)")
        _check_leg_table(data["leg"], where)
        try:
            kwargs: dict[str, Any] = {key: data[key] for key in _ROBOT_SI_KEYS if key in data}
            kwargs["leg"] = _leg_from_table(data["leg"])
            kwargs.update(_limits_from_table(data))
            return cls(**kwargs)
        except ValidationError as err:
            name = err.field.removeprefix("robot.")
            raise ValidationError(f"{where}.{name}", err.value, err.expected) from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the robot to a TOML file, atomically (a crash never leaves half a file).

        Parameters
        ----------
        path : str or os.PathLike
            The TOML file.

        Returns
        -------
        pathlib.Path
            The file written.
        """
        data = self.to_dict()
        if data["brace"] is None:
            del data["brace"]
        return write_toml_atomic(path, {"robot": data})

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Robot:
        """Read a robot from a TOML file written by :meth:`save` (or by hand).

        Parameters
        ----------
        path : str or os.PathLike
            The TOML file.
        """
        data = read_toml(path)
        if "robot" not in data:
            raise ValidationError("robot", None, f"a [robot] table in {path}")
        return cls.from_dict(data["robot"])


#: The keys of a ``[robot]`` table, and those of them given in SI units as the fields are.
_ROBOT_KEYS = frozenset({"anchor_1", "anchor_2", "brace", "gravity", "tension_min", "tension_max",
                         "gamma_limits_deg", "alpha_limits_deg", "leg"})  # fmt: skip
_ROBOT_SI_KEYS = ("anchor_1", "anchor_2", "brace", "gravity", "tension_min", "tension_max")
#: The ranges of motion of a ``[robot]`` table in degrees: key, field, bounds (open for
#: side bending, closed for extension).
_ROBOT_LIMIT_KEYS = (("gamma_limits_deg", "gamma_limits", -90.0, 90.0), ("alpha_limits_deg", "alpha_limits", 0.0, 90.0))


def _check_leg_table(leg: Any, where: str) -> None:
    """Refuse a ``leg`` table that is not one, has an unknown key, or lacks mass or length."""
    if not isinstance(leg, dict):
        raise ValidationError(f"{where}.leg", leg, "a table with mass, length, inertia, com_distance")
    leg_known = {f.name for f in fields(Leg)}
    for key in leg:
        if key not in leg_known:
            raise ValidationError(f"{where}.leg.{key}", leg[key], f"one of the keys {sorted(leg_known)}")
    if "mass" not in leg or "length" not in leg:
        raise ValidationError(f"{where}.leg", leg, "a table with at least mass and length")


def _leg_from_table(leg: dict[str, Any]) -> Leg:
    """The leg of a checked ``leg`` table: a slender rod unless inertia or com_distance is given."""
    rod = Leg.slender_rod(leg["mass"], leg["length"])
    if "inertia" not in leg and "com_distance" not in leg:
        return rod
    return Leg(
        mass=leg["mass"],
        length=leg["length"],
        inertia=leg.get("inertia", rod.inertia),
        com_distance=leg.get("com_distance", rod.com_distance),
    )


def _limits_from_table(data: dict[str, Any]) -> dict[str, tuple[float, ...]]:
    """The ranges of motion of a ``[robot]`` table, degrees to radians, checked against their bounds."""
    out = {}
    for key, target, lo, hi in _ROBOT_LIMIT_KEYS:
        if key in data:
            pair = v.vector(f"robot.{key}", data[key], 2)
            v.ordered(f"robot.{key}", *pair)
            inside = (lo < pair[0] if lo < 0 else lo <= pair[0]) and (pair[1] < hi if lo < 0 else pair[1] <= hi)
            if not inside:
                bounds = f"({lo:g}, {hi:g})" if lo < 0 else f"[{lo:g}, {hi:g}]"
                raise ValidationError(f"robot.{key}", pair, f"limits inside {bounds} deg")
            out[target] = tuple(deg(x) for x in pair)
    return out
