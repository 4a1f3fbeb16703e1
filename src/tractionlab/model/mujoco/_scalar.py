"""Scalar kinematics of the paper's robot, for a loop that runs once per sample.

:class:`tractionlab.Robot` works on arrays, which costs tens to hundreds of microseconds per call
on a scalar pose; a plant stepped 6000 times per trial needs the same formulas on plain floats.
Each function here is the scalar twin of one :class:`~tractionlab.Robot` method (the tests check
them against each other), in the same frames and conventions (holder frame, ``R_z(gamma) B0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from tractionlab.model.robot import Robot

__all__ = ["PlanarGeometry"]


@dataclass(frozen=True)
class PlanarGeometry:
    """The planar robot's anchors and brace, with scalar kinematics and the tension distribution.

    Parameters
    ----------
    robot : Robot
        The geometry and tension limits (the leg is not used).
    """

    robot: Robot
    _p: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a, b = self.robot.anchors, self.robot.B0
        object.__setattr__(
            self,
            "_p",
            (float(a[0, 0]), float(a[0, 1]), float(a[1, 0]), float(a[1, 1]), float(b[0]), float(b[1]),
             math.hypot(float(b[0]), float(b[1]))),
        )  # fmt: skip

    def _brace(self, gamma: float) -> tuple[float, float]:
        p = self._p
        c, s = math.cos(gamma), math.sin(gamma)
        return c * p[4] - s * p[5], s * p[4] + c * p[5]

    def lengths(self, gamma: float) -> tuple[float, float]:
        """``L_i(gamma)`` (eq. 3), m; :meth:`Robot.cable_lengths`."""
        bx, by = self._brace(gamma)
        p = self._p
        return math.hypot(bx - p[0], by - p[1]), math.hypot(bx - p[2], by - p[3])

    def jacobian(self, gamma: float) -> tuple[float, float]:
        """``J_i = (b x s_i)_z`` (eq. 10), m; :meth:`Robot.jacobian`."""
        bx, by = self._brace(gamma)
        p = self._p
        d1x, d1y, d2x, d2y = bx - p[0], by - p[1], bx - p[2], by - p[3]
        return (bx * d1y - by * d1x) / math.hypot(d1x, d1y), (bx * d2y - by * d2x) / math.hypot(d2x, d2y)

    def traction_coefficients(self, gamma: float) -> tuple[float, float]:
        """``-S_i . e``: traction along the leg per newton of tension in cable i."""
        bx, by = self._brace(gamma)
        p = self._p
        d1x, d1y, d2x, d2y = bx - p[0], by - p[1], bx - p[2], by - p[3]
        return (
            -(d1x * bx + d1y * by) / (math.hypot(d1x, d1y) * p[6]),
            -(d2x * bx + d2y * by) / (math.hypot(d2x, d2y) * p[6]),
        )

    def traction(self, tensions: tuple[float, float], gamma: float) -> float:
        """The cables' pull along the leg, N; :meth:`Robot.traction_force`."""
        c1, c2 = self.traction_coefficients(gamma)
        return tensions[0] * c1 + tensions[1] * c2

    def tensions(self, torque: float, traction: float, gamma: float) -> tuple[float, float]:
        """Tensions for a torque and a traction, motion first; :meth:`Robot.tensions` (``"motion"``).

        The torque is met exactly where the limits allow (the traction capped at the nearest end of
        its feasible range); where even the torque is out of reach, each cable goes to the limit
        that moves the torque towards the demand.
        """
        j1, j2 = self.jacobian(gamma)
        c1, c2 = self.traction_coefficients(gamma)
        tmin, tmax = self.robot.tension_min, self.robot.tension_max
        j2n = j1 * j1 + j2 * j2
        p1, p2 = -j1 * torque / j2n, -j2 * torque / j2n
        rn = math.sqrt(j2n)
        n1, n2 = j2 / rn, -j1 / rn
        slope = c1 * n1 + c2 * n2
        if slope < 0.0:
            n1, n2, slope = -n1, -n2, -slope
        lo, hi = -math.inf, math.inf
        for ni, pi in ((n1, p1), (n2, p2)):
            if ni > 1e-12:
                lo, hi = max(lo, (tmin - pi) / ni), min(hi, (tmax - pi) / ni)
            elif ni < -1e-12:
                lo, hi = max(lo, (tmax - pi) / ni), min(hi, (tmin - pi) / ni)
            elif not tmin <= pi <= tmax:
                lo, hi = math.inf, -math.inf
        if lo > hi + 1e-12:
            return self._nearest_torque(torque, j1, j2)
        f_p = c1 * p1 + c2 * p2
        if slope < 1e-12:
            mid = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else min(max(0.0, lo), hi)
            t_want = mid if abs(traction - f_p) <= 1e-9 else (math.inf if traction > f_p else -math.inf)
        else:
            t_want = (traction - f_p) / slope
        t = min(max(t_want, lo), hi)
        return min(max(p1 + t * n1, tmin), tmax), min(max(p2 + t * n2, tmin), tmax)

    def _nearest_torque(self, torque: float, j1: float, j2: float) -> tuple[float, float]:
        tmin, tmax = self.robot.tension_min, self.robot.tension_max
        top = max(-j1 * tmin, -j1 * tmax) + max(-j2 * tmin, -j2 * tmax)
        bottom = min(-j1 * tmin, -j1 * tmax) + min(-j2 * tmin, -j2 * tmax)
        direction = 1.0 if torque > 0.5 * (top + bottom) else -1.0  # the nearer end, as tension_distribution
        return (
            tmax if -j1 * direction > 0.0 else tmin,
            tmax if -j2 * direction > 0.0 else tmin,
        )

    def side_bending(self, lengths: tuple[float, float], guess: float = 0.0, iterations: int = 4) -> float:
        """Least-squares ``gamma`` from both cable lengths by Gauss-Newton from ``guess``, rad.

        :meth:`Robot.forward_kinematics` without its range checks: from a guess within a few
        degrees (the last sample's angle) four iterations converge to rounding.
        """
        p = self._p
        g = guess
        for _ in range(iterations):
            c, s = math.cos(g), math.sin(g)
            bx, by = c * p[4] - s * p[5], s * p[4] + c * p[5]
            d1x, d1y, d2x, d2y = bx - p[0], by - p[1], bx - p[2], by - p[3]
            l1, l2 = math.hypot(d1x, d1y), math.hypot(d2x, d2y)
            j1, j2 = (bx * d1y - by * d1x) / l1, (bx * d2y - by * d2x) / l2
            g -= (j1 * (l1 - lengths[0]) + j2 * (l2 - lengths[1])) / (j1 * j1 + j2 * j2)
        return g
