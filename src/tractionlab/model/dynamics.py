"""The leg's dynamics: the continuous model (eq. 11-14, 47), the paper's Euler model (eq. 48)
and an accurate integrator of the continuous model to serve as the "true" plant.

State ``x = (gamma, gamma_dot)`` (the paper's ``x1, x2``), input ``u`` the generalised torque
about the hip (N m, ``u = -J^T tau``), so that

    I gamma_ddot + G(gamma, alpha) + T_d(t, gamma_dot) = u.        (eq. 11 with M = I, C = 0)

Arrays are time- or batch-leading: ``x`` is ``(..., 2)``, ``u`` is ``(...)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.robot import Robot

__all__ = ["Disturbance", "Integrator", "LegPlant", "PlantTrajectory", "integrator", "leg_axial_load"]


class Integrator(StrEnum):
    """How :meth:`LegPlant.step` integrates over one sample period."""

    #: One explicit Euler step: the paper's discrete model (eq. 48).
    EULER = "euler"
    #: Classical fourth-order Runge-Kutta in substeps, the input held.
    RK4 = "rk4"


def integrator(field: str, value: Any) -> Integrator:
    """``value`` as an :class:`Integrator`, or a :class:`ValidationError` naming ``field``.

    Parameters
    ----------
    field : str
        The field named in the error.
    value : Any
        ``"euler"``, ``"rk4"`` or an :class:`Integrator`.

    Returns
    -------
    Integrator
        The member.
    """
    try:
        return Integrator(value)
    except (ValueError, TypeError):
        raise ValidationError(field, value, '"euler" or "rk4"') from None


@dataclass(frozen=True)
class Disturbance:
    """The disturbance torque ``T_d`` of eq. (11): friction and a smooth model uncertainty.

    ``T_d(t, gamma_dot) = viscous * gamma_dot + coulomb * tanh(gamma_dot / coulomb_velocity)
    + bias + amplitude * sin(2 pi frequency t + phase)``, N m. It sits on the left of eq. (11),
    so friction opposes the motion.

    Parameters
    ----------
    viscous : float
        Viscous friction coefficient, N m s/rad (>= 0).
    coulomb : float
        Coulomb friction torque, N m (>= 0).
    coulomb_velocity : float
        Velocity scale of the smooth (tanh) Coulomb law, rad/s (> 0).
    bias : float
        Constant model-uncertainty torque, N m.
    amplitude : float
        Amplitude of the periodic model-uncertainty torque, N m (>= 0).
    frequency : float
        Its frequency, Hz (>= 0).
    phase : float
        Its phase, rad.
    """

    viscous: float = 0.0
    coulomb: float = 0.0
    coulomb_velocity: float = 0.05
    bias: float = 0.0
    amplitude: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "viscous", v.nonnegative("disturbance.viscous", self.viscous))
        object.__setattr__(self, "coulomb", v.nonnegative("disturbance.coulomb", self.coulomb))
        object.__setattr__(self, "coulomb_velocity", v.positive("disturbance.coulomb_velocity", self.coulomb_velocity))
        object.__setattr__(self, "bias", v.real("disturbance.bias", self.bias))
        object.__setattr__(self, "amplitude", v.nonnegative("disturbance.amplitude", self.amplitude))
        object.__setattr__(self, "frequency", v.nonnegative("disturbance.frequency", self.frequency))
        object.__setattr__(self, "phase", v.real("disturbance.phase", self.phase))

    @classmethod
    def none(cls) -> Disturbance:
        """No disturbance at all."""
        return cls()

    def torque(self, t: Any, gamma_dot: Any) -> np.ndarray:
        """``T_d`` at time ``t`` (s) and velocity ``gamma_dot`` (rad/s), N m.

        Parameters
        ----------
        t : float or array_like
            Time, s.
        gamma_dot : array_like
            Side-bending velocity, rad/s.

        Returns
        -------
        numpy.ndarray
            ``T_d``, N m, of the broadcast shape.
        """
        t = np.asarray(t, dtype=float)
        w = np.asarray(gamma_dot, dtype=float)
        return (
            self.viscous * w
            + self.coulomb * np.tanh(w / self.coulomb_velocity)
            + self.bias
            + self.amplitude * np.sin(2.0 * math.pi * self.frequency * t + self.phase)
        )


@dataclass(frozen=True)
class PlantTrajectory:
    """A simulated trajectory of :class:`LegPlant`.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times, s, ``(n + 1,)``.
    x : numpy.ndarray
        States ``(gamma, gamma_dot)`` at the samples, ``(..., n + 1, 2)``.
    u : numpy.ndarray
        The torques applied over each interval (zero-order hold), N m, ``(..., n)``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray


@dataclass(frozen=True)
class LegPlant:
    """The leg of a :class:`~tractionlab.Robot` at a fixed extension, as a dynamical system.

    Parameters
    ----------
    robot : Robot
        Geometry and leg.
    alpha : float
        Extension (frame tilt), rad, inside ``robot.alpha_limits``.
    disturbance : Disturbance
        ``T_d``; default none.
    """

    robot: Robot
    alpha: float = 0.0
    disturbance: Disturbance = Disturbance()

    def __post_init__(self) -> None:
        if not isinstance(self.robot, Robot):
            raise ValidationError("plant.robot", self.robot, "a tractionlab.Robot")
        a = v.real("plant.alpha", self.alpha)
        lo, hi = self.robot.alpha_limits
        if not lo <= a <= hi:
            raise ValidationError("plant.alpha", a, f"an extension inside robot.alpha_limits [{lo:.6g}, {hi:.6g}] rad")
        object.__setattr__(self, "alpha", a)
        if not isinstance(self.disturbance, Disturbance):
            raise ValidationError("plant.disturbance", self.disturbance, "a tractionlab.Disturbance")

    @property
    def _mgd_sin_alpha(self) -> float:
        leg = self.robot.leg
        return leg.mass * self.robot.gravity * leg.com_distance * math.sin(self.alpha)

    def acceleration(self, t: Any, x: Any, u: Any) -> np.ndarray:
        """``gamma_ddot = (u - G(gamma) - T_d(t, gamma_dot)) / I``, rad/s^2.

        Parameters
        ----------
        t : float or array_like
            Time, s.
        x : array_like
            State ``(gamma, gamma_dot)``, rad and rad/s, ``(..., 2)``.
        u : array_like
            Generalised torque, N m, ``(...)``.

        Returns
        -------
        numpy.ndarray
            ``gamma_ddot``, rad/s^2, ``(...)``.
        """
        x = np.asarray(x, dtype=float)
        gamma, gamma_dot = x[..., 0], x[..., 1]
        gravity = -self._mgd_sin_alpha * np.sin(gamma)
        return (np.asarray(u, dtype=float) - gravity - self.disturbance.torque(t, gamma_dot)) / self.robot.inertia

    def derivative(self, t: Any, x: Any, u: Any) -> np.ndarray:
        """The continuous model ``dX/dt`` of eq. (47), ``(..., 2)``.

        Parameters
        ----------
        t : float or array_like
            Time, s.
        x : array_like
            State ``(gamma, gamma_dot)``, rad and rad/s, ``(..., 2)``.
        u : array_like
            Generalised torque, N m, ``(...)``.

        Returns
        -------
        numpy.ndarray
            ``(gamma_dot, gamma_ddot)``, rad/s and rad/s^2, ``(..., 2)``.
        """
        x = np.asarray(x, dtype=float)
        return np.stack([x[..., 1], self.acceleration(t, x, u)], axis=-1)

    def energy(self, x: Any) -> np.ndarray:
        """Kinetic plus potential energy ``I gamma_dot^2 / 2 + m g d sin(alpha) cos(gamma)``, J.

        Parameters
        ----------
        x : array_like
            State ``(gamma, gamma_dot)``, rad and rad/s, ``(..., 2)``.

        Returns
        -------
        numpy.ndarray
            The energy, J, ``(...)``.
        """
        x = np.asarray(x, dtype=float)
        return 0.5 * self.robot.inertia * x[..., 1] ** 2 + self._mgd_sin_alpha * np.cos(x[..., 0])

    def euler_step(self, t: Any, x: Any, u: Any, dt: float) -> np.ndarray:
        """The paper's discrete model (eq. 48): one explicit Euler step of length ``dt``.

        Parameters
        ----------
        t : float or array_like
            Time, s.
        x : array_like
            State ``(gamma, gamma_dot)``, rad and rad/s, ``(..., 2)``.
        u : array_like
            Generalised torque, N m, ``(...)``.
        dt : float
            The step, s.

        Returns
        -------
        numpy.ndarray
            The state after ``dt``, ``(..., 2)``.
        """
        x = np.asarray(x, dtype=float)
        return x + dt * self.derivative(t, x, u)

    def rk4_step(self, t: Any, x: Any, u: Any, dt: float, substeps: int = 1) -> np.ndarray:
        """Classical fourth-order Runge-Kutta over ``dt`` in ``substeps`` steps, ``u`` held.

        Parameters
        ----------
        t : float or array_like
            Time, s.
        x : array_like
            State ``(gamma, gamma_dot)``, rad and rad/s, ``(..., 2)``.
        u : array_like
            Generalised torque, N m, ``(...)``.
        dt : float
            The step, s.
        substeps : int
            Runge-Kutta steps within ``dt`` (>= 1).

        Returns
        -------
        numpy.ndarray
            The state after ``dt``, ``(..., 2)``.
        """
        x = np.asarray(x, dtype=float)
        h = dt / substeps
        for j in range(substeps):
            tj = t + j * h
            k1 = self.derivative(tj, x, u)
            k2 = self.derivative(tj + 0.5 * h, x + 0.5 * h * k1, u)
            k3 = self.derivative(tj + 0.5 * h, x + 0.5 * h * k2, u)
            k4 = self.derivative(tj + h, x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def step(
        self, t: Any, x: Any, u: Any, dt: float, method: Integrator | str = Integrator.RK4, substeps: int = 4
    ) -> np.ndarray:
        """One sample period with the named integrator (``"euler"``: eq. 48).

        Parameters
        ----------
        t : float
            Time at the start of the period, s.
        x : array_like
            State ``(..., 2)``.
        u : array_like
            Torque held over the period, N m, ``(...)``.
        dt : float
            The period, s.
        method : Integrator or {"euler", "rk4"}
            The integrator.
        substeps : int
            RK4 substeps (ignored by Euler).

        Returns
        -------
        numpy.ndarray
            The state at the end of the period, ``(..., 2)``.
        """
        if integrator("method", method) is Integrator.EULER:
            return self.euler_step(t, x, u, dt)
        return self.rk4_step(t, x, u, dt, substeps)

    def simulate(
        self,
        x0: Any,
        u: Any,
        dt: float,
        *,
        method: Integrator | str = Integrator.RK4,
        substeps: int = 4,
    ) -> PlantTrajectory:
        """Simulate from ``x0`` (``(..., 2)``) under torques ``u`` (``(..., n)``, held over each ``dt``).

        Parameters
        ----------
        x0 : array_like
            Initial state ``(gamma, gamma_dot)``, rad and rad/s, ``(..., 2)``.
        u : array_like
            Torques, N m, ``(..., n)``: ``u[..., k]`` held over ``[k dt, (k + 1) dt)``.
        dt : float
            The sample period, s (> 0).
        method : Integrator or {"euler", "rk4"}
            The integrator.
        substeps : int
            RK4 substeps per period (>= 1).

        Returns
        -------
        PlantTrajectory
            The sample times, the states ``(..., n + 1, 2)`` and the torques.
        """
        dt = v.positive("dt", dt)
        method = integrator("method", method)
        substeps = v.integer("substeps", substeps, minimum=1)
        x0 = v.last_axis("x0", x0, 2)
        u = v.finite_array("u", u)
        if u.ndim == 0:
            raise ValidationError("u", u, "an array of torques of shape (..., n_steps)")
        n = u.shape[-1]
        xs = np.empty((*np.broadcast_shapes(x0.shape[:-1], u.shape[:-1]), n + 1, 2))
        xs[..., 0, :] = x0
        for k in range(n):
            xs[..., k + 1, :] = self.step(k * dt, xs[..., k, :], u[..., k], dt, method, substeps)
        return PlantTrajectory(t=dt * np.arange(n + 1), x=xs, u=u)


def leg_axial_load(robot: Robot, gamma: Any, alpha: Any, gamma_dot: Any = 0.0) -> np.ndarray:
    """The leg's own load along its axis towards the hip, ``m g e_z - m d gamma_dot^2``, N.

    ``e_z`` is the world-vertical component of the leg axis (``sin(alpha) cos(gamma)`` for a
    brace on the leg's y axis): the leg's weight pushes it into the hip when the frame is
    tilted. The centripetal term is what the hip must pull to keep the swinging leg's centre
    of mass (at ``d``) on its circle. The cables must supply this load before any traction
    reaches the spine: in steady state ``F_spine = F_c - leg_axial_load``.

    Parameters
    ----------
    robot : Robot
        The robot (its leg and gravity).
    gamma : array_like
        Side bending, rad.
    alpha : array_like
        Extension, rad.
    gamma_dot : array_like
        Side-bending velocity, rad/s.

    Returns
    -------
    numpy.ndarray
        The load, N, of the broadcast shape.
    """
    leg = robot.leg
    e_z: Any
    w: Any
    one = type(gamma) is float and type(alpha) is float and type(gamma_dot) is float  # one sample (the loop's)
    if one and math.isfinite(gamma) and math.isfinite(alpha) and math.isfinite(gamma_dot):
        e_z, w = robot.pose(gamma).axis_z(alpha), gamma_dot  # Robot.leg_axis's numbers, on floats
    else:
        g, a, w = np.broadcast_arrays(
            v.finite_array("gamma", gamma), v.finite_array("alpha", alpha), v.finite_array("gamma_dot", gamma_dot)
        )
        e_z = robot.leg_axis(g, a)[..., 2]
    return np.asarray(leg.mass * robot.gravity * e_z - leg.mass * leg.com_distance * w * w)[()]
