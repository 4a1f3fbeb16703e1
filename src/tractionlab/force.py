"""The traction-force loop: spine model, load cell, force controller, and the combined simulation.

The paper's device "can control the traction force" with a force feedback signal (Figure 1)
but models only side bending. This module models the other half (NOTES.md: the one degree of
redundancy of the two cables is the traction force on the lumbar spine).

Along the leg axis (modelling choices, each a parameter):

* **The leg's axial load.** With the frame tilted by ``alpha`` the leg's weight has a
  component ``m g e_z`` (``e_z`` the vertical component of the leg axis,
  ``sin(alpha) cos(gamma)`` for the paper's brace) pushing the leg towards the hip, and a leg
  swinging at ``gamma_dot`` needs the centripetal pull ``m d gamma_dot^2`` from the hip. In
  steady state the spine carries ``F_spine = F_c - (m g e_z - m d gamma_dot^2)``, ``F_c`` the
  cable traction at the brace (:func:`leg_axial_load`).
* **The spine** (:class:`SpineModel`): the lumbar spine, hip and soft tissue in series as a
  Kelvin-Voigt spring-damper, ``F_spine = k s + c s_dot`` (``s`` the axial elongation, m),
  loaded through the leg's axial mass ``m``: ``m s_ddot = F_c - load - F_spine``. Integrated
  exactly (zero-order hold) at the sample time.
* **The actuators** (:class:`Actuators`): each cable's tension follows its command through a
  first-order lag and a gain error (motor torque constant, pulley friction); the controller
  does not know either.
* **The load cell** (:class:`LoadCell`): in series with the brace, it measures ``F_c`` with a
  bounded uniform noise (and an optional bias).
* **The force controller** (:class:`ForceController`): feedforward of the set force plus the
  modelled leg load through the tension distribution (:meth:`Robot.tensions`, motion first),
  plus a PI correction on the filtered load-cell estimate of the spine force. Its authority
  is bounded (``feedback_limit``) so that a sensor fault cannot drive the traction far from
  the prescription, and its integrator stops while the tension limits cap the traction
  (conditional integration: no wind-up).

:func:`simulate_traction` runs this loop together with the CILC motion loop (eq. 17, 50) of
:mod:`tractionlab.ilc` over repeated trials.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from tractionlab import _validation as v
from tractionlab._validation import ValidationError
from tractionlab.robot import Robot

__all__ = [
    "Actuators",
    "ForceController",
    "LoadCell",
    "SpineModel",
    "leg_axial_load",
]


def leg_axial_load(robot: Robot, gamma: Any, alpha: Any, gamma_dot: Any = 0.0) -> np.ndarray:
    """The leg's own load along its axis towards the hip, ``m g e_z - m d gamma_dot^2``, N.

    ``e_z`` is the world-vertical component of the leg axis (``sin(alpha) cos(gamma)`` for a
    brace on the leg's y axis): the leg's weight pushes it into the hip when the frame is
    tilted. The centripetal term is what the hip must pull to keep the swinging leg's centre
    of mass (at ``d``) on its circle. The cables must supply this load before any traction
    reaches the spine: in steady state ``F_spine = F_c - leg_axial_load``.
    """
    g, a, w = np.broadcast_arrays(
        v.finite_array("gamma", gamma), v.finite_array("alpha", alpha), v.finite_array("gamma_dot", gamma_dot)
    )
    leg = robot.leg
    e_z = robot.leg_axis(g, a)[..., 2]
    return leg.mass * robot.gravity * e_z - leg.mass * leg.com_distance * w * w


@dataclass(frozen=True)
class SpineModel:
    """Lumbar spine, hip and soft tissue along the leg axis: a Kelvin-Voigt element.

    ``F_spine = stiffness * s + damping * s_dot``, driven through the leg's axial mass.

    Parameters
    ----------
    stiffness : float
        Axial stiffness of the whole chain (lumbar spine, hip capsule, soft tissue under the
        brace and the pelvic harness), N/m (> 0). Default 20 kN/m: about 15 mm of total
        elongation at 300 N (40 % of a 75 kg body weight), the order of magnitude that
        lumbar traction studies report for segmental separation (a few mm over the lumbar
        segments) plus the soft tissue and harness slack in series. A plausible value, not a
        measured one: a parameter to vary.
    damping : float
        Axial damping, N s/m (> 0). Default 1 kN s/m: about critical damping with a 14 kg leg.
        Creep (the slow elongation over minutes of sustained traction) is not modelled.
    """

    stiffness: float = 2.0e4
    damping: float = 1.0e3

    def __post_init__(self) -> None:
        object.__setattr__(self, "stiffness", v.positive("spine.stiffness", self.stiffness))
        object.__setattr__(self, "damping", v.positive("spine.damping", self.damping))

    def force(self, s: Any, s_dot: Any) -> np.ndarray:
        """Spine traction ``k s + c s_dot``, N (positive: the spine is pulled)."""
        return self.stiffness * np.asarray(s, dtype=float) + self.damping * np.asarray(s_dot, dtype=float)

    def discrete(self, mass: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold model of ``m s_ddot = w - k s - c s_dot``: ``z+ = Ad z + Bd w``.

        ``z = (s, s_dot)``; returns ``(Ad (2, 2), Bd (2,))``.
        """
        m = v.positive("leg.mass", mass)
        dt = v.positive("dt", dt)
        a = np.array([[0.0, 1.0], [-self.stiffness / m, -self.damping / m]])
        aug = np.zeros((3, 3))
        aug[:2, :2] = a
        aug[1, 2] = 1.0 / m
        e = expm(aug * dt)
        return e[:2, :2], e[:2, 2]


@dataclass(frozen=True)
class Actuators:
    """Cable actuators: tension follows the command through a lag and a gain error.

    ``tau(k) = a tau(k-1) + (1 - a) clip(gain * tau_cmd(k), 0, ∞)``, ``a = exp(-dt / time_constant)``
    (a discrete first-order lag; the tension of sample ``k`` is held over that sample).

    Parameters
    ----------
    time_constant : float
        Tension time constant, s (>= 0; 0 means the tension follows at once). Default 10 ms.
    gain : tuple of 2 floats
        Actual over commanded tension of each cable (> 0). Default (0.97, 1.03): a few percent
        of torque-constant and pulley-friction error, unknown to the controller.
    """

    time_constant: float = 0.01
    gain: tuple[float, float] = (0.97, 1.03)

    def __post_init__(self) -> None:
        object.__setattr__(self, "time_constant", v.nonnegative("actuators.time_constant", self.time_constant))
        g = v.vector("actuators.gain", self.gain, 2)
        for i, x in enumerate(g):
            if x <= 0.0:
                raise ValidationError(f"actuators.gain[{i}]", x, "a gain > 0")
        object.__setattr__(self, "gain", g)

    def pole(self, dt: float) -> float:
        """``a = exp(-dt / time_constant)`` (0 for an instantaneous actuator)."""
        return 0.0 if self.time_constant == 0.0 else math.exp(-dt / self.time_constant)


@dataclass(frozen=True)
class LoadCell:
    """The load cell in series with the ankle brace: ``F_meas = F_c + bias + noise``.

    Parameters
    ----------
    noise : float
        Bound of the uniform measurement noise, N (>= 0), fresh every sample and trial.
        Default 3 N: a 1 kN cell at 0.1 % of full scale plus electrical noise.
    bias : float
        Constant offset (a calibration error), N. The loop cannot see it: it shifts the spine
        traction by ``-bias``.
    """

    noise: float = 3.0
    bias: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise", v.nonnegative("load_cell.noise", self.noise))
        object.__setattr__(self, "bias", v.real("load_cell.bias", self.bias))


@dataclass(frozen=True)
class ForceController:
    """Traction-force controller: feedforward through the tension distribution plus PI feedback.

    Demanded cable traction ``F_c,cmd = F_set + load_hat + clip(kp e + I, +-feedback_limit)``,
    ``e = F_set - (F_filt - load_hat)``, ``F_filt`` the load-cell signal through a first-order
    low-pass filter, ``load_hat`` the modelled :func:`leg_axial_load` at the measured pose.
    ``I`` integrates ``ki e`` except while the tension limits cap the traction in the
    direction of ``e`` (no wind-up), and stays inside ``+-feedback_limit``.

    Parameters
    ----------
    kp : float
        Proportional gain (N/N, >= 0).
    ki : float
        Integral gain, 1/s (>= 0).
    cutoff : float
        Low-pass cutoff of the load-cell signal, Hz (> 0).
    feedback_limit : float
        Bound of the feedback correction, N (> 0): the loop's authority over the feedforward.
    """

    kp: float = 0.3
    ki: float = 6.0
    cutoff: float = 8.0
    feedback_limit: float = 60.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", v.nonnegative("force.kp", self.kp))
        object.__setattr__(self, "ki", v.nonnegative("force.ki", self.ki))
        object.__setattr__(self, "cutoff", v.positive("force.cutoff", self.cutoff))
        object.__setattr__(self, "feedback_limit", v.positive("force.feedback_limit", self.feedback_limit))

    def filter_pole(self, dt: float) -> float:
        """Discrete pole of the load-cell filter, ``exp(-2 pi cutoff dt)``."""
        return math.exp(-2.0 * math.pi * self.cutoff * dt)
