"""The traction-force controller: feedforward through the tension distribution plus PI feedback.

:class:`ForceController` holds the gains; :meth:`ForceController.discretize` gives the block a
loop steps (:class:`ForceLoop`, protocol :mod:`tractionlab.core.blocks`). See
:mod:`tractionlab.sim.traction` for the loop it runs in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tractionlab.control.traction import TractionProfile
from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.model.robot import Robot

__all__ = ["ForceController", "ForceDemand", "ForceLoop", "ForceLoopState"]


@dataclass(frozen=True)
class ForceController:
    """Traction-force controller: feedforward through the tension distribution plus PI feedback.

    Demanded cable traction ``F_c,cmd(k) = F_set(t_k + preview) + load_hat + clip(kp e + I,
    +-feedback_limit)`` with ``e = filt(F_set) - (filt(F_meas) - load_hat)``: the load-cell
    signal and the set force pass through the same first-order low-pass filter, so the
    filter's lag is not mistaken for an error; ``load_hat`` is the modelled
    :func:`leg_axial_load` at the measured pose. The feedforward looks ``preview`` seconds
    ahead in the prescribed profile to make up for the actuator lag and the one-sample delay.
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
    preview : float
        How far ahead the feedforward reads the profile, s (>= 0); about the actuator time
        constant plus one sample.
    """

    kp: float = 0.3
    ki: float = 6.0
    cutoff: float = 8.0
    feedback_limit: float = 60.0
    preview: float = 0.015

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", v.nonnegative("force.kp", self.kp))
        object.__setattr__(self, "ki", v.nonnegative("force.ki", self.ki))
        object.__setattr__(self, "cutoff", v.positive("force.cutoff", self.cutoff))
        object.__setattr__(self, "feedback_limit", v.positive("force.feedback_limit", self.feedback_limit))
        object.__setattr__(self, "preview", v.nonnegative("force.preview", self.preview))

    def filter_pole(self, dt: float) -> float:
        """Discrete pole of the load-cell filter, ``exp(-2 pi cutoff dt)``.

        Parameters
        ----------
        dt : float
            The sample period, s.

        Returns
        -------
        float
            The pole, in (0, 1).
        """
        return math.exp(-2.0 * math.pi * self.cutoff * dt)

    def discretize(self, robot: Robot, alpha: float, profile: TractionProfile, dt: float, n_steps: int) -> ForceLoop:
        """The block of this controller for trials of ``n_steps`` samples of ``dt`` (s) on ``profile``.

        ``robot`` is the controller's model (its :func:`leg_axial_load` at the measured pose) at
        the extension ``alpha`` (rad); the set force is ``profile.force(k dt)``, the
        feedforward reads it ``preview`` seconds ahead.

        Parameters
        ----------
        robot : Robot
            The controller's model.
        alpha : float
            Extension, rad.
        profile : TractionProfile
            The set traction force.
        dt : float
            The sample period, s (> 0).
        n_steps : int
            Samples per trial (>= 1).

        Returns
        -------
        ForceLoop
            The block, with the set force and its preview sampled at ``k dt``.
        """
        if not isinstance(robot, Robot):
            raise ValidationError("robot", robot, "a tractionlab.Robot")
        if not isinstance(profile, TractionProfile):
            raise ValidationError("profile", profile, "a traction profile (tractionlab.ConstantTraction, ...)")
        dt = v.positive("dt", dt)
        t = dt * np.arange(v.integer("n_steps", n_steps, minimum=1))
        return ForceLoop(
            robot=robot, alpha=v.real("alpha", alpha), kp=self.kp, ki_dt=self.ki * dt, pole=self.filter_pole(dt),
            limit=self.feedback_limit, set_force=profile.force(t), feedforward=profile.force(t + self.preview),
        )  # fmt: skip


class ForceLoopState(NamedTuple):
    """A :class:`ForceLoop`'s state.

    Attributes
    ----------
    filtered : float or None
        The filtered load-cell signal, N (None before the first sample: the filter then starts
        at the first reading).
    reference : float
        The filtered set force, N.
    integral : float
        The integrator ``I``, N.
    error : float
        The last sample's error, N (its integration waits for the traction the distribution
        achieved, the next sample's input).
    demand : float
        The last sample's demanded cable traction, N.
    """

    filtered: float | None = None
    reference: float = 0.0
    integral: float = 0.0
    error: float = 0.0
    demand: float = 0.0


class ForceDemand(NamedTuple):
    """One sample of a :class:`ForceLoop`: the demanded cable traction and its parts, N."""

    demand: float
    load: float
    error: float


@dataclass(frozen=True, eq=False)
class ForceLoop:
    """The force controller of :class:`ForceController` as a block (build it with :meth:`ForceController.discretize`).

    ``step(state, tick, measured, y, achieved)``: ``measured`` is the load-cell reading (N),
    ``y`` the measured ``(gamma, gamma_dot)``, ``achieved`` the cable traction the tension
    distribution gave for the last sample's demand (None at the first sample). The last
    sample's integration is completed with ``achieved`` first (conditional integration: not
    while the limits capped the traction in the direction of the error), then the demand of
    this sample is formed.

    Parameters
    ----------
    robot : Robot
        The controller's model.
    alpha : float
        Extension, rad.
    kp : float
        Proportional gain.
    ki_dt : float
        ``ki dt``.
    pole : float
        The load-cell filter's pole.
    limit : float
        Authority bound of the feedback, N.
    set_force, feedforward : numpy.ndarray
        The profile at ``k dt`` and ``k dt + preview``, N, ``(N,)``.
    """

    robot: Robot
    alpha: float
    kp: float
    ki_dt: float
    pole: float
    limit: float
    set_force: np.ndarray
    feedforward: np.ndarray

    def init_state(self) -> ForceLoopState:
        """The state at the start of a trial (filters empty, no integral).

        Returns
        -------
        ForceLoopState
            The initial state.
        """
        return ForceLoopState()

    def _integrate(self, state: ForceLoopState, achieved: float | None) -> float:
        """The integral after the last sample, given the traction ``achieved`` for its demand."""
        if achieved is None:
            return state.integral
        err, demand, lim = state.error, state.demand, self.limit
        capped = (err > 0.0 and achieved < demand - 1e-6) or (err < 0.0 and achieved > demand + 1e-6)
        if capped:
            return state.integral
        return min(max(state.integral + self.ki_dt * err, -lim), lim)

    def step(
        self, state: ForceLoopState, tick: Tick, measured: float, y: np.ndarray, achieved: float | None
    ) -> tuple[ForceDemand, ForceLoopState]:
        """The demanded cable traction of sample ``tick.k`` (see the class docstring).

        Parameters
        ----------
        state : ForceLoopState
            The loop's state.
        tick : Tick
            The sample (its index ``k``).
        measured : float
            The load cell's reading, N.
        y : numpy.ndarray
            The measured ``(gamma, gamma_dot)``, rad and rad/s.
        achieved : float or None
            The cable traction the distribution gave for the last demand, N (None at the first sample).

        Returns
        -------
        ForceDemand
            The demanded cable traction, the leg's axial load and the error, N.
        ForceLoopState
            The next state.
        """
        k, a, lim = tick.k, self.pole, self.limit
        integ = self._integrate(state, achieved)
        load = float(leg_axial_load(self.robot, y[0], self.alpha, y[1]))
        if state.filtered is None:
            f_filt, ref_filt = measured, measured - load
        else:
            f_filt, ref_filt = state.filtered, state.reference
        f_filt = a * f_filt + (1.0 - a) * measured
        ref_filt = a * ref_filt + (1.0 - a) * self.set_force[k]
        err = ref_filt - (f_filt - load)
        fb = min(max(self.kp * err + integ, -lim), lim)
        demand = self.feedforward[k] + load + fb
        return ForceDemand(demand, load, err), ForceLoopState(f_filt, ref_filt, integ, err, demand)
