"""Forward kinematics of the two-cable robot: side bending from measured cable lengths (eq. 5-6).

One cable's length gives two poses: ``|R_z(gamma) B0 - A_i| = L`` has two roots, and the one
inside the range of motion is taken (an error if both or neither are). Both lengths
over-determine the pose: a Gauss-Newton least-squares fit from the single-cable solutions, and
its residual says how far the two lengths disagree (millimetres of residual mean a slack or
stretched cable, or a sensor fault). NOTES.md corrects the paper's eq. (5)-(6): the
denominator of eq. (6) is ``-2 L_L``, and the sign of x in eq. (5) follows the ``Rot_z``
convention of eq. (3).

The functions work on anything with the robot's anchors, brace, range of motion, cable
lengths and Jacobian (:class:`CableKinematics`; a :class:`tractionlab.Robot` is one):
:meth:`tractionlab.Robot.side_bending` and :meth:`tractionlab.Robot.forward_kinematics` call
them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.units import to_deg
from tractionlab.core.validation import KinematicsError, ValidationError

__all__ = ["CableKinematics", "ForwardKinematics", "forward_kinematics", "side_bending"]


class CableKinematics(Protocol):
    """What forward kinematics needs of a robot (a :class:`tractionlab.Robot` has it)."""

    @property
    def anchors(self) -> np.ndarray:
        """Both anchor points in the holder frame, ``(2, 3)``, m."""
        ...

    @property
    def B0(self) -> np.ndarray:
        """The brace point at gamma = 0 in the holder frame, ``(3,)``, m."""
        ...

    @property
    def gamma_limits(self) -> tuple[float, float]:
        """The side-bending range of motion, rad."""
        ...

    def cable_lengths(self, gamma: Any, alpha: Any = 0.0) -> np.ndarray:
        """Cable lengths ``L_i``, ``S + (2,)``, m.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, shape ``S``.
        alpha : array_like
            Extension, rad (it does not change the lengths).

        Returns
        -------
        numpy.ndarray
            The lengths, m, ``S + (2,)``.
        """
        ...

    def jacobian(self, gamma: Any) -> np.ndarray:
        """``J_i = dL_i/dgamma``, ``S + (2,)``, m.

        Parameters
        ----------
        gamma : array_like
            Side bending, rad, shape ``S``.

        Returns
        -------
        numpy.ndarray
            ``J``, m, ``S + (2,)``.
        """
        ...


@dataclass(frozen=True)
class ForwardKinematics:
    """Side bending from measured cable lengths (:func:`forward_kinematics`).

    Attributes
    ----------
    gamma : numpy.ndarray
        Least-squares side-bending angle from both lengths, rad, shape ``S``.
    gamma_per_cable : numpy.ndarray
        The angle each cable alone gives (root inside the range of motion), ``S + (2,)``;
        NaN where that cable's length fits no pose. Where both roots of a cable lie in the
        range (an anchor near the leg's axis), the one nearer mid-range is given: use
        ``gamma``, which both lengths decide.
    residual : numpy.ndarray
        Measured minus modelled length of each cable at ``gamma``, m, ``S + (2,)``. A residual
        of millimetres means a slack or stretched cable, or a sensor fault.
    max_residual : numpy.ndarray
        ``max |residual|`` over the two cables, m, shape ``S``.
    """

    gamma: np.ndarray
    gamma_per_cable: np.ndarray
    residual: np.ndarray
    max_residual: np.ndarray


def _roots(robot: CableKinematics, lengths: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both roots of ``|R_z(gamma) B0 - A_i| = L`` and a mask of lengths no pose gives.

    ``(R_z B0) . A_i = P cos(gamma) + Q sin(gamma) = R cos(gamma - psi)``, and
    ``L^2 = |B0|^2 + |A_i|^2 - 2 (R_z B0) . A_i`` (eq. 5-6 with NOTES.md's corrections).
    """
    a, b = robot.anchors[i], robot.B0
    p = b[0] * a[0] + b[1] * a[1]
    q = b[0] * a[1] - b[1] * a[0]
    r = math.hypot(p, q)
    psi = math.atan2(q, p)
    c = (b @ b + a @ a - lengths**2) / (2.0 * r)
    impossible = np.abs(c) > 1.0
    theta = np.arccos(np.clip(c, -1.0, 1.0))
    roots = np.stack([psi + theta, psi - theta], axis=-1)
    roots = (roots + np.pi) % (2 * np.pi) - np.pi
    return roots[..., 0], roots[..., 1], impossible


def _range_text(robot: CableKinematics) -> str:
    return f"[{to_deg(robot.gamma_limits[0]):.3g}, {to_deg(robot.gamma_limits[1]):.3g}] deg"


def _length_span(robot: CableKinematics, i: int) -> str:
    grid = robot.cable_lengths(np.linspace(*robot.gamma_limits, 201))[:, i]
    return f"{grid.min():.6g} to {grid.max():.6g} m"


def _one_cable(robot: CableKinematics, ell: np.ndarray, cable: int, margin: float) -> np.ndarray:
    """The root inside the range of motion of cable ``cable``'s length equation."""
    lo, hi = robot.gamma_limits[0] - margin, robot.gamma_limits[1] + margin
    r1, r2, impossible = _roots(robot, ell, cable)
    in1 = (r1 >= lo) & (r1 <= hi) & ~impossible
    in2 = (r2 >= lo) & (r2 <= hi) & ~impossible
    if np.any(in1 & in2 & (np.abs(r1 - r2) > 1e-9)):
        raise KinematicsError(
            f"cable {cable + 1}: both roots of the length equation lie inside the range of "
            "motion, so one length cannot tell them apart; use both cables (cable=None)"
        )
    bad = ~(in1 | in2)
    if np.any(bad):
        worst = ell[bad].flat[0] if ell.ndim else float(ell)
        raise KinematicsError(
            f"cable {cable + 1}: length {worst:.6g} m fits no pose inside the side-bending "
            f"range {_range_text(robot)} (lengths over the range: {_length_span(robot, cable)})"
        )
    return np.where(in1, r1, r2)


def side_bending(robot: CableKinematics, lengths: Any, cable: int | None = None, *, margin: float = 1e-6) -> np.ndarray:
    """Side bending ``gamma`` from cable lengths (forward kinematics, eq. 5-6).

    Parameters
    ----------
    robot : CableKinematics
        The robot (a :class:`tractionlab.Robot`).
    lengths : array_like
        Both lengths, ``S + (2,)`` m, when ``cable`` is None; one cable's lengths, ``S``,
        when ``cable`` is 0 or 1.
    cable : {None, 0, 1}
        None: least squares over both cables (see :func:`forward_kinematics` for the
        residual). 0 or 1: that cable alone; of its two roots the one inside the range of
        motion is returned.
    margin : float
        How far outside ``gamma_limits`` (rad) a solution may lie and still be accepted.

    Returns
    -------
    numpy.ndarray
        The side bending ``gamma``, rad, shape ``S``.

    Raises
    ------
    KinematicsError
        When a length fits no pose inside the range of motion, or (one cable) when both
        roots are inside it.
    """
    if cable is None:
        return forward_kinematics(robot, lengths, margin=margin).gamma
    if cable not in (0, 1):
        raise ValidationError("cable", cable, "None, 0 or 1")
    return _one_cable(robot, v.finite_array("lengths", lengths), cable, margin)


def _per_cable(robot: CableKinematics, ell: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Each cable's root in ``[lo, hi]`` (the one nearer mid-range if both are), NaN if none."""
    mid = 0.5 * (robot.gamma_limits[0] + robot.gamma_limits[1])
    per_cable = []
    for i in (0, 1):
        r1, r2, impossible = _roots(robot, ell[..., i], i)
        in1 = (r1 >= lo) & (r1 <= hi)
        in2 = (r2 >= lo) & (r2 <= hi)
        pick = np.where(in1 & ~in2, r1, np.where(in2 & ~in1, r2, np.where(abs(r1 - mid) <= abs(r2 - mid), r1, r2)))
        per_cable.append(np.where(impossible | ~(in1 | in2), np.nan, pick))
    return np.stack(per_cable, axis=-1)


def forward_kinematics(
    robot: CableKinematics, lengths: Any, *, margin: float = 1e-6, iterations: int = 8
) -> ForwardKinematics:
    """Side bending from both cable lengths, with the residual (over-determined pose).

    Starts from the single-cable solutions and refines by Gauss-Newton on
    ``sum_i (L_i(gamma) - lengths_i)^2``.

    Parameters
    ----------
    robot : CableKinematics
        The robot (a :class:`tractionlab.Robot`).
    lengths : array_like
        Both cables' lengths, m, ``S + (2,)``.
    margin : float
        How far outside ``gamma_limits`` (rad) the fit may lie and still be accepted.
    iterations : int
        Gauss-Newton steps.

    Returns
    -------
    ForwardKinematics
        The fitted side bending (rad), each cable's own solution and the residual of the
        lengths (m).

    Raises
    ------
    KinematicsError
        When neither cable's length fits a pose in range, or the fitted angle lies
        outside the range of motion by more than ``margin``.
    """
    ell = v.last_axis("lengths", lengths, 2)
    lo, hi = robot.gamma_limits[0] - margin, robot.gamma_limits[1] + margin
    per = _per_cable(robot, ell, lo, hi)
    if np.any(np.all(np.isnan(per), axis=-1)):
        raise KinematicsError(
            f"cable lengths fit no pose inside the side-bending range {_range_text(robot)} "
            f"(cable 1 spans {_length_span(robot, 0)}, cable 2 {_length_span(robot, 1)})"
        )
    gamma = np.nanmean(per, axis=-1)
    for _ in range(iterations):
        res = robot.cable_lengths(gamma) - ell
        jac = robot.jacobian(gamma)
        gamma = gamma - np.sum(jac * res, axis=-1) / np.sum(jac * jac, axis=-1)
    if np.any((gamma < lo) | (gamma > hi)):
        raise KinematicsError(
            f"the cable lengths fit best a side bending outside the range of motion {_range_text(robot)}"
        )
    residual = ell - robot.cable_lengths(gamma)
    return ForwardKinematics(
        gamma=gamma,
        gamma_per_cable=per,
        residual=residual,
        max_residual=np.max(np.abs(residual), axis=-1),
    )
