"""Blocks of the simulated loops that wrap the lower layers (protocol: :mod:`tractionlab.core.blocks`).

* :class:`LearningBlock` -- any learning controller of :mod:`tractionlab.control.ilc`
  (``CILC``, ``NormOptimalILC``, ...) as the engine's controller; its state is the learning
  memory of the trial and the controller's run-time state (the feedback state ``Z``, eq. 18).
* :class:`FeedbackBlock` -- a feedback of form (18) alone (``LinearFeedback``, ``PID``, ...).
* :class:`OutputSensor` -- ``y = C X + v`` with the noise of the trial drawn beforehand.
* :class:`SystemPlant` -- any plant with ``step(k, X, u)`` (a ``DiscreteSystem``, a
  ``RobotPlant``) plus the disturbance ``w(k)``.
* :class:`CablePlant` -- the true robot's leg pulled by the cable tensions (eq. 47 with
  ``u = -J^T tau``), optionally with the spine along the leg's axis.
* :class:`IdealActuators` -- the applied tensions act at once and exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np

from tractionlab.control.ilc import Controller, ControlStep, LearningMemory, NoFeedback, TrialState
from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import LegPlant, leg_axial_load
from tractionlab.model.spine import DiscreteSpine
from tractionlab.model.systems import Plant

#: Builds a NamedTuple from a tuple of all its fields, without its generated ``__new__`` (for the
#: values made every sample).
_new = tuple.__new__

__all__ = [
    "CableOutput",
    "CablePlant",
    "CableState",
    "FeedbackBlock",
    "IdealActuators",
    "LearningBlock",
    "LearningOutput",
    "LearningState",
    "OutputMeasurement",
    "OutputSensor",
    "SystemPlant",
]


# ---------------------------------------------------------------------------------------------
# The learning controller
# ---------------------------------------------------------------------------------------------
class LearningState(NamedTuple):
    """A :class:`LearningBlock`'s state: the memory the trial runs with and the controller's run-time state."""

    memory: LearningMemory
    trial: TrialState


class LearningOutput(NamedTuple):
    """One sample of a :class:`LearningBlock`.

    Attributes
    ----------
    e : numpy.ndarray
        ``e(k) = y_d(k) - y(k)``, ``(..., m)``.
    u, u_f, u_b : numpy.ndarray or None
        ``u(k) = u_f(k) + u_b(k)``, ``(..., r)``; None at ``k = N`` (the horizon is over) and
        while the supervisor holds the device.
    """

    e: np.ndarray
    u: np.ndarray | None = None
    u_f: np.ndarray | None = None
    u_b: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class LearningBlock:
    """A learning controller (``init_memory``, ``start_trial``, ``step``, ``learn``) as a block.

    Its input is a measurement with the measured outputs ``y`` (``measurement.y``, ``(..., m)``);
    its output a :class:`LearningOutput`. The learning memory is fixed during a trial and
    :meth:`learn` makes the next one (eq. 17).

    Parameters
    ----------
    controller : Controller
        E.g. ``CILC.paper(dt)``.
    y_d : array_like
        The reference ``y_d(0..N)``, ``(N + 1, m)``.

    Attributes
    ----------
    n_steps : int
        ``N``.
    """

    controller: Controller
    y_d: np.ndarray
    n_steps: int = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.controller, Controller):
            raise ValidationError(
                "controller", self.controller, "a controller with init_memory, start_trial, step and learn"
            )
        y_d = np.asarray(self.y_d, dtype=float)
        if y_d.ndim != 2 or y_d.shape[0] < 2:
            raise ValidationError("y_d", y_d, "a reference of shape (N + 1, m)")
        object.__setattr__(self, "y_d", y_d)
        object.__setattr__(self, "n_steps", y_d.shape[0] - 1)

    def init_state(self, memory: LearningMemory) -> LearningState:
        """The state at ``k = 0`` of a trial run with ``memory`` (``controller.start_trial``)."""
        return LearningState(memory, self.controller.start_trial(memory))

    def error(self, k: int, y: np.ndarray) -> np.ndarray:
        """``e(k) = y_d(k) - y``."""
        return self.y_d[k] - y

    def command(self, state: LearningState, k: int, e: np.ndarray) -> tuple[ControlStep, LearningState]:
        """``u(k)`` from the current error (``controller.step``), ``k < N``."""
        out = self.controller.step(k, e, state.memory, state.trial)
        return out, LearningState(state.memory, out.state)

    def step(
        self, state: LearningState, tick: Tick, measurement: Any, enabled: bool
    ) -> tuple[LearningOutput, LearningState]:
        """The error of sample ``k`` and, for ``k < N`` while enabled, the input ``u(k)``."""
        k = tick.k
        e = self.y_d[k] - measurement.y
        if k >= self.n_steps or not enabled:
            return _new(LearningOutput, (e, None, None, None)), state
        out = self.controller.step(k, e, state.memory, state.trial)
        return _new(LearningOutput, (e, out.u, out.u_f, out.u_b)), _new(LearningState, (state.memory, out.state))

    def learn(self, memory: LearningMemory, errors: Any, u_b: Any) -> LearningMemory:
        """The next trial's memory (eq. 17): ``controller.learn(memory, errors, u_b)``."""
        return self.controller.learn(memory, errors, u_b)


@dataclass(frozen=True, eq=False)
class FeedbackBlock:
    """A feedback of form (18) alone as a block: ``u_b(k)`` from the current error, state ``Z``.

    Parameters
    ----------
    feedback : Feedback
        ``LinearFeedback``, ``PID``, ``GeneralFeedback`` (not ``NoFeedback``: it has no output).
    m, r : int
        Outputs and inputs.
    """

    feedback: Any
    m: int
    r: int

    def __post_init__(self) -> None:
        if isinstance(self.feedback, NoFeedback) or not hasattr(self.feedback, "state_size"):
            raise ValidationError(
                "feedback", self.feedback, "a feedback of form (18) with an output (LinearFeedback, PID, ...)"
            )
        object.__setattr__(self, "m", v.integer("m", self.m, minimum=1))
        object.__setattr__(self, "r", v.integer("r", self.r, minimum=1))
        self.feedback.state_size(self.m, self.r)

    def init_state(self, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """``Z(0) = 0``, ``batch_shape + (nz,)``."""
        return np.zeros((*batch_shape, self.feedback.state_size(self.m, self.r)))

    def step(self, state: np.ndarray, tick: Tick, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``u_b(k)`` and ``Z(k + 1)`` from ``e(k)``."""
        out = self.feedback.step(tick.k, np.asarray(e, dtype=float), state)
        return out.u_b, out.z


# ---------------------------------------------------------------------------------------------
# The sampled system of run_trials
# ---------------------------------------------------------------------------------------------
class OutputMeasurement(NamedTuple):
    """The measured outputs ``y = C X + v``, ``(..., m)``."""

    y: np.ndarray


@dataclass(frozen=True, eq=False)
class OutputSensor:
    """``y(k) = C X(k) + v(k)``; the state is the trial's noise ``v(0..N)`` (drawn beforehand).

    Parameters
    ----------
    C : array_like
        Output matrix ``(m, p)``.
    """

    C: np.ndarray
    _Ct: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        C = np.asarray(self.C, dtype=float)
        if C.ndim != 2:
            raise ValidationError("C", C, "an output matrix (m, p)")
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "_Ct", C.T)

    def init_state(self, noise: np.ndarray) -> np.ndarray:
        """The noise of the trial, ``(N + 1, m)`` (read, never written)."""
        return noise

    def step(self, state: np.ndarray, tick: Tick, X: np.ndarray) -> tuple[OutputMeasurement, np.ndarray]:
        """``C X + v(k)``."""
        return _new(OutputMeasurement, (X @ self._Ct + state[tick.k],)), state


@dataclass(frozen=True, eq=False)
class SystemPlant:
    """``X(k+1) = system.step(k, X, u) + w(k)``: the state is ``X``, the input a command with ``.u``.

    Parameters
    ----------
    system : Plant
        Anything with ``step(k, X, u)`` (a ``DiscreteSystem``, a ``RobotPlant``).
    disturbance : numpy.ndarray, optional
        ``w(0..N-1)``, ``(N, p)``, the same in every trial.
    """

    system: Plant
    disturbance: np.ndarray | None = None

    def init_state(self, X0: np.ndarray) -> np.ndarray:
        """The initial state ``X(0)``."""
        return X0

    def step(self, state: np.ndarray, tick: Tick, command: Any) -> tuple[np.ndarray, np.ndarray]:
        """One sample under ``command.u``; the output is ``X(k+1)``."""
        X = self.system.step(tick.k, state, command.u)
        if self.disturbance is not None:
            X = X + self.disturbance[tick.k]
        return X, X


# ---------------------------------------------------------------------------------------------
# The leg pulled by cables
# ---------------------------------------------------------------------------------------------
class CableState(NamedTuple):
    """A :class:`CablePlant`'s state.

    Attributes
    ----------
    x : numpy.ndarray
        True ``(gamma, gamma_dot)``, ``(2,)``.
    tensions : numpy.ndarray
        The tensions in the cables (what acted over the last period), N, ``(2,)``.
    spine : numpy.ndarray or None
        The spine's state ``(s, s_dot)`` (:class:`~tractionlab.model.spine.DiscreteSpine`), or None.
    """

    x: np.ndarray
    tensions: np.ndarray
    spine: np.ndarray | None = None


class CableOutput(NamedTuple):
    """What the cables did over one period of a :class:`CablePlant`.

    Attributes
    ----------
    torque : float
        ``-J^T tau`` at the true pose, N m.
    traction : float
        Cable traction at the brace, N.
    spine : float
        Traction on the spine at the start of the period, N (NaN without a spine).
    """

    torque: float
    traction: float
    spine: float = math.nan


@dataclass(frozen=True, eq=False)
class CablePlant:
    """The true robot's leg (eq. 47) under the torque of the cable tensions, and the spine.

    Input: the tensions acting over the period (``(2,)``, N). The leg integrates the torque
    ``-J^T tau`` at its true pose; the spine (if any) is loaded by the cable traction less the
    leg's own axial load (:func:`~tractionlab.model.dynamics.leg_axial_load`).

    Parameters
    ----------
    leg : LegPlant
        The true robot's leg at its extension, with its disturbance ``T_d``.
    dt : float
        Sample period, s.
    method : {"rk4", "euler"}
        Integrator over each period.
    substeps : int
        Its substeps.
    spine : DiscreteSpine, optional
        The spine along the leg's axis.
    """

    leg: LegPlant
    dt: float
    method: Literal["rk4", "euler"] = "rk4"
    substeps: int = 2
    spine: DiscreteSpine | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.leg, LegPlant):
            raise ValidationError("plant.leg", self.leg, "a tractionlab.LegPlant")
        object.__setattr__(self, "dt", v.positive("plant.dt", self.dt))
        if self.method not in ("rk4", "euler"):
            raise ValidationError("method", self.method, '"rk4" or "euler"')
        object.__setattr__(self, "substeps", v.integer("substeps", self.substeps, minimum=1))

    def init_state(self, x: np.ndarray, tensions: np.ndarray, spine: np.ndarray | None = None) -> CableState:
        """The leg at ``x`` held by ``tensions``, the spine (if any) at ``spine``."""
        return CableState(x, tensions, spine)

    def step(self, state: CableState, tick: Tick, tensions: np.ndarray) -> tuple[CableOutput, CableState]:
        """One period under ``tensions``."""
        return self.period(state, tick, tensions, None)

    def period(
        self, state: CableState, tick: Tick, tensions: np.ndarray, extra_torque: float | None
    ) -> tuple[CableOutput, CableState]:
        """One period under ``tensions`` and, if not None, ``extra_torque`` on the leg (N m, e.g. a spasm)."""
        robot, x = self.leg.robot, state.x
        torque = float(robot.generalized_torque(tensions, x[0]))
        traction = float(robot.traction_force(tensions, x[0]))
        spine_force, spine = math.nan, state.spine
        if self.spine is not None:
            if spine is None:
                raise ValidationError("plant.spine", spine, "a spine state (init_state(x, tensions, spine))")
            load = traction - float(leg_axial_load(robot, x[0], self.leg.alpha, x[1]))
            spine_force, spine = self.spine.step(spine, tick, load)
        u = torque if extra_torque is None else torque + extra_torque
        x_next = self.leg.step(tick.t, x, u, self.dt, self.method, self.substeps)
        return CableOutput(torque, traction, spine_force), CableState(x_next, tensions, spine)


@dataclass(frozen=True)
class IdealActuators:
    """Actuators that apply the tensions they are given at once and exactly (no state)."""

    def init_state(self) -> None:
        """No state."""
        return None

    def step(self, state: None, tick: Tick, applied: Any) -> tuple[np.ndarray, None]:
        """``applied.tensions``."""
        return applied.tensions, None
