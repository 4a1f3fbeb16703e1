"""The MuJoCo plant as blocks of the closed-loop engine, and trials and sessions on it.

:class:`~tractionlab.model.mujoco.MujocoPlant` already has the block form (``init_state``, a pure
``step``); here it takes the engine's roles (:mod:`tractionlab.sim.engine`):

* :class:`MujocoStage` -- the plant stage: ``step(state, tick, tensions) -> (reading, state)``,
  the winches' tension set points in, the sensors' :class:`~tractionlab.model.mujoco.SensorReading`
  out, with an optional external hip torque per sample (a spasm).
* :class:`ReadingSensor` -- the sensor stage of a trial: the plant's reading (after its encoders,
  filters and delays) plus the trial's drawn output noise ``v(k)``, ``y = (gamma, gamma_dot) + v``.
* :class:`TensionCommand` -- the command stage: the controller's hip torque ``u`` distributed into
  cable tensions at the *measured* ``gamma`` with a constant traction demand (motion first, the
  device's distribution, :meth:`tractionlab.Robot.tensions`); after the horizon the last tensions stay.
* :class:`MujocoCablePlant` -- the plant of a supervised session (:func:`tractionlab.run_session`):
  the interface of :class:`~tractionlab.sim.blocks.CablePlant` (``init_state(x, tensions)``,
  ``step``, ``period(..., extra_torque)``), its state carrying the true ``x`` and cable forces.

:func:`run_plant_trials` runs the trials of :func:`tractionlab.run_trials` on the MuJoCo plant with
given draws (:func:`tractionlab.trial_draws`): the same initial errors and noise as a run of the
rigid plant with the same seed, so that conditions are compared on common random numbers. One
trial, per sample ``k``::

    reading = plant state's reading             what the device's sensors give at k
    y       = (reading.gamma, reading.gamma_dot) + v(k)
    u       = controller(y_d(k) - y)            the learning controller (LearningBlock)
    tau     = distribution(u, traction, reading.gamma)
    reading, plant state = plant(tau, hip torque(k))

Nothing here imports MuJoCo: building the :class:`~tractionlab.model.mujoco.MujocoPlant` does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from tractionlab.control.ilc import Controller, LearningMemory
from tractionlab.core import validation as v
from tractionlab.core.blocks import SimulatedClock, Tick
from tractionlab.core.validation import ValidationError
from tractionlab.model.mujoco.plant import MujocoPlant, PlantState, SensorReading, TruePose
from tractionlab.model.systems import Reference
from tractionlab.sim.blocks import CableOutput, LearningBlock, LearningOutput
from tractionlab.sim.engine import Decision, Engine, FixedHorizon, LoopState, Period, run_horizon
from tractionlab.sim.trials import TrialDraws, TrialResults

__all__ = [
    "MujocoCablePlant",
    "MujocoCableState",
    "MujocoStage",
    "PlantMeasurement",
    "ReadingSensor",
    "TensionCommand",
    "run_plant_trials",
]

_new = tuple.__new__


def _plant(plant: Any) -> MujocoPlant:
    if not isinstance(plant, MujocoPlant):
        raise ValidationError("plant", plant, "a tractionlab.model.mujoco.MujocoPlant")
    return plant


def _torque_table(value: Any, n_steps: int | None = None) -> np.ndarray | None:
    """An external hip torque per sample, N m, ``(n,)`` read-only (or None)."""
    if value is None:
        return None
    arr = v.finite_array("hip_torque", value)
    if arr.ndim != 1 or (n_steps is not None and arr.shape[0] < n_steps):
        raise ValidationError("hip_torque", arr.shape, f"a torque per sample, N m, ({n_steps or 'N'},)")
    arr = arr.copy()
    arr.flags.writeable = False
    return arr


# ---------------------------------------------------------------------------------------------
# The stages of a trial
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MujocoStage:
    """The MuJoCo plant as the engine's plant stage.

    Input: the winches' tension set points ``(2,)``, N. Output: the reading the controller sees at
    the next sample. State: :class:`~tractionlab.model.mujoco.PlantState`.

    Parameters
    ----------
    plant : MujocoPlant
    hip_torque : array_like, optional
        An external torque about the hip per sample ``k``, N m, ``(N,)`` (on the side of ``u`` in
        eq. 11: a spasm), the same in every trial; samples past its end get none.
    """

    plant: MujocoPlant
    hip_torque: np.ndarray | None = None

    def __post_init__(self) -> None:
        _plant(self.plant)
        object.__setattr__(self, "hip_torque", _torque_table(self.hip_torque))

    def init_state(self, gamma: float, gamma_dot: float, traction: float = 100.0) -> PlantState:
        """At rest on ``(gamma, gamma_dot)``, held by :meth:`MujocoPlant.hold_tensions` with ``traction``."""
        return self.plant.init_state(gamma, gamma_dot, self.plant.hold_tensions(gamma, traction))

    def step(self, state: PlantState, tick: Tick, tensions: Any) -> tuple[SensorReading, PlantState]:
        """One sample under the set points (and the hip torque of sample ``k``)."""
        table = self.hip_torque
        torque = 0.0 if table is None or tick.k >= table.shape[0] else float(table[tick.k])
        return self.plant.step(state, tensions, hip_torque=torque)


class PlantMeasurement(NamedTuple):
    """What :class:`ReadingSensor` gives: the controller's outputs and the reading behind them.

    Attributes
    ----------
    y : numpy.ndarray
        ``(gamma, gamma_dot)`` of the reading plus the trial's noise ``v(k)``, ``(2,)``.
    reading : SensorReading
        The plant's reading (without ``v``): the tension distribution works at its ``gamma``.
    """

    y: np.ndarray
    reading: SensorReading


@dataclass(frozen=True)
class ReadingSensor:
    """The sensor stage of a trial: the plant's reading plus the drawn output noise (state: the noise)."""

    def init_state(self, noise: np.ndarray) -> np.ndarray:
        """The trial's noise ``v(0..N)``, ``(N + 1, 2)`` (read, never written)."""
        return noise

    def step(self, state: np.ndarray, tick: Tick, plant: PlantState) -> tuple[PlantMeasurement, np.ndarray]:
        """``y(k) = (reading.gamma, reading.gamma_dot) + v(k)``."""
        r = plant.readings[0]
        noise = state[tick.k]
        y = np.array((r.gamma + noise[0], r.gamma_dot + noise[1]))
        return _new(PlantMeasurement, (y, r)), state


@dataclass(frozen=True, eq=False)
class TensionCommand:
    """The command stage: the hip torque ``u`` into tensions at the measured ``gamma`` (no state).

    Parameters
    ----------
    plant : MujocoPlant
        Its planar geometry and tension limits (the controller's view of the robot).
    traction : float
        The cable traction demanded at every sample, N (>= 0).
    """

    plant: MujocoPlant
    traction: float = 100.0

    def __post_init__(self) -> None:
        _plant(self.plant)
        object.__setattr__(self, "traction", v.nonnegative("traction", self.traction))

    def step(
        self, state: None, tick: Tick, measurement: PlantMeasurement, control: LearningOutput, enabled: bool,
        actuation: Any,
    ) -> tuple[Any, None]:  # fmt: skip
        """Tensions for ``control.u`` at ``measurement.reading.gamma``; the last ones when there is no ``u``.

        Raises
        ------
        FloatingPointError
            A non-finite torque or measured ``gamma``: the run has diverged.
        """
        if control.u is None:
            return actuation, None
        u, gamma = float(control.u[0]), measurement.reading.gamma
        if not (math.isfinite(u) and math.isfinite(gamma)):
            raise FloatingPointError(f"the run diverged: torque {u} N m at a measured gamma of {gamma} rad")
        return self.plant.geometry.tensions(u, self.traction, gamma), None


# ---------------------------------------------------------------------------------------------
# Trials
# ---------------------------------------------------------------------------------------------
class _Record:
    """The arrays of a run on the plant, filled sample by sample."""

    def __init__(self, trials: int, n: int, hip: tuple[int, int]) -> None:
        self.x = np.full((trials, n + 1, 2), np.nan)
        self.y = np.full((trials, n + 1, 2), np.nan)
        self.e = np.full((trials, n + 1, 2), np.nan)
        self.u = np.full((trials, n, 1), np.nan)
        self.u_f = np.full((trials, n, 1), np.nan)
        self.u_b = np.full((trials, n, 1), np.nan)
        self.hip = hip

    def observer(self, j: int) -> Any:
        xs, ys, es, us, ufs, ubs = self.x[j], self.y[j], self.e[j], self.u[j], self.u_f[j], self.u_b[j]
        q, w = self.hip

        def observe(tick: Tick, before: LoopState, decision: Decision, period: Period | None, after: LoopState) -> None:
            k, s, out = tick.k, before.plant, decision.control
            xs[k, 0], xs[k, 1] = s.qpos[q], s.qvel[w]
            ys[k] = decision.measurement.y
            es[k] = out.e
            if period is not None:
                us[k], ufs[k], ubs[k] = out.u, out.u_f, out.u_b

        return observe

    def diverged(self, j: int) -> None:
        """Trial ``j`` diverged: all of it is NaN (its samples so far are not a trial's result)."""
        for arr in (self.x, self.y, self.e, self.u, self.u_f, self.u_b):
            arr[j] = np.nan


def run_plant_trials(
    plant: MujocoPlant,
    controller: Controller,
    reference: Reference,
    draws: TrialDraws,
    *,
    traction: float = 100.0,
    hip_torque: Any = None,
    memory: LearningMemory | None = None,
) -> TrialResults:
    """The trials of :func:`tractionlab.run_trials` on the MuJoCo plant, with given draws.

    Trial ``j`` starts at rest on ``y_d(0) + draws.x0_error[j]`` (the drums, spine and joints in
    equilibrium under the hold tensions, the encoders homed); the controller sees the plant's
    reading plus ``draws.noise[j]``; its torque becomes tensions at the measured ``gamma`` with the
    ``traction`` demand (:class:`TensionCommand`). A run that diverges (a non-finite reading) ends
    there: that trial and the ones not run are NaN.

    Parameters
    ----------
    plant : MujocoPlant
    controller : Controller
        A learning controller (``CILC``, ``NormOptimalILC``, ...) for ``m = 2`` outputs, ``r = 1`` input.
    reference : Reference
        ``y_d (N + 1, 2)``: ``(gamma_d, gamma_dot_d)``.
    draws : TrialDraws
        Initial errors ``(trials, 2)`` and noise ``(trials, N + 1, 2)``, e.g.
        ``trial_draws(seed, trials, 2, 2, N, x0_bound, noise_bound)`` (those of ``run_trials`` on a
        two-state plant with the same seed).
    traction : float
        The cable traction demanded at every sample, N.
    hip_torque : array_like, optional
        An external hip torque per sample, N m, ``(N,)``, the same in every trial (a spasm).
    memory : LearningMemory, optional
        The memory to start from (default a fresh one).

    Returns
    -------
    TrialResults
        ``x`` is the hip's true ``(gamma, gamma_dot)`` and ``y`` the measured outputs (reading plus
        noise); ``tracking_mse`` the true tracking error's, ``mse`` the measured one's.
    """
    plant = _plant(plant)
    if not isinstance(reference, Reference) or reference.m != 2:
        raise ValidationError("reference", reference, "a tractionlab.Reference of (gamma, gamma_dot)")
    n = reference.n_steps
    if not isinstance(draws, TrialDraws) or draws.noise.shape[1:] != (n + 1, 2) or draws.x0_error.shape[1:] != (2,):
        raise ValidationError("draws", draws, f"TrialDraws of 2 states and outputs over N = {n} samples")
    trials = draws.noise.shape[0]
    learner = LearningBlock(controller, reference.y_d)
    mem = controller.init_memory(n, 2, 1) if memory is None else memory
    stage = MujocoStage(plant, _torque_table(hip_torque, n))
    command = TensionCommand(plant, traction)
    engine = Engine(sensors=ReadingSensor(), controller=learner, command=command, plant=stage)
    rec = _Record(trials, n, (plant._hip_q, plant._hip_v))
    stopped = np.zeros(trials, dtype=bool)
    for j in range(trials):
        g0, w0 = reference.y_d[0] + draws.x0_error[j]
        hold = plant.hold_tensions(float(g0), command.traction)
        s0 = plant.init_state(float(g0), float(w0), hold)
        state = engine.state(sensors=draws.noise[j], controller=learner.init_state(mem), plant=s0, actuation=hold)
        try:
            run_horizon(engine, state, SimulatedClock(reference.dt), FixedHorizon(n), rec.observer(j))
        except FloatingPointError:
            rec.diverged(j)
            break  # the remaining trials stay NaN
        mem = learner.learn(mem, rec.e[j], rec.u_b[j])
        stopped[j] = bool(mem.stopped)
    return _results(reference, rec, draws, mem, stopped)


def _results(
    reference: Reference, rec: _Record, draws: TrialDraws, memory: LearningMemory, stopped: np.ndarray
) -> TrialResults:
    """The :class:`TrialResults` of a run on the plant."""
    y_d = reference.y_d
    errors, tracking = y_d - rec.y, y_d - rec.x
    mse = np.mean(errors**2, axis=-2)
    trials = rec.x.shape[0]
    settings = {"trials": trials, "first_trial": 0, "dt": reference.dt, "n_steps": reference.n_steps}
    return TrialResults(
        t=reference.t.copy(), x=rec.x, y=rec.y, errors=errors, tracking_errors=tracking, u=rec.u, u_f=rec.u_f,
        u_b=rec.u_b, mse=mse, rms=np.sqrt(mse), max_error=np.max(np.abs(errors), axis=-2),
        tracking_mse=np.mean(tracking**2, axis=-2), learning_stopped=stopped, memory=memory, draws=draws,
        x0=y_d[0].copy(), parameters=settings,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Supervised sessions
# ---------------------------------------------------------------------------------------------
class MujocoCableState(NamedTuple):
    """A :class:`MujocoCablePlant`'s state: what a session's sensors and log read, and the plant's.

    Attributes
    ----------
    x : numpy.ndarray
        The leg's true side bending and its rate as the device defines them, the brace's angle
        about the hip, ``(gamma, gamma_dot)``, ``(2,)`` (rad, rad/s): what the cable lengths
        measure. For a rigid leg it is the hip's angle; for the chain the hip's own angle
        (``plant.true_pose(state.plant).gamma``) differs from it by the knee's varus-valgus.
    tensions : numpy.ndarray
        The cables' true forces at the end of the last period, N, ``(2,)``.
    plant : PlantState
        The MuJoCo plant's whole state.
    spine : None
        Unused (the spine is the plant's slide, inside ``plant``); kept for the session's interface.
    """

    x: np.ndarray
    tensions: np.ndarray
    plant: PlantState
    spine: None = None


@dataclass(frozen=True, eq=False)
class MujocoCablePlant:
    """The MuJoCo plant as the plant of a supervised session (the interface of ``CablePlant``).

    Input: the tensions the supervisor let through, N, ``(2,)``: the winches' set points. The
    session's sensors read the state's true ``x`` (the brace's angle, which the device's cable
    lengths measure) and cable forces, with the prescription's noise and faults; the plant's own
    sensor chain (encoder quantisation, load-cell filters, the measurement delay) is in
    ``state.plant`` but not in the session's loop. Its dynamics are: elastic cables, winches with
    inertia, friction, current limits and the command delay, the leg chain and the spine.

    Parameters
    ----------
    plant : MujocoPlant
    """

    plant: MujocoPlant

    def __post_init__(self) -> None:
        _plant(self.plant)

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return self.plant.dt

    def _state(self, s: PlantState) -> tuple[MujocoCableState, TruePose]:
        pose = self.plant.true_pose(s)
        x = np.array((pose.brace_gamma, pose.brace_gamma_dot))
        return MujocoCableState(x, np.array(pose.tensions), s), pose

    def init_state(self, x: np.ndarray, tensions: np.ndarray, spine: None = None) -> MujocoCableState:
        """The hip at ``x = (gamma, gamma_dot)`` held by ``tensions`` (drums, spine, knee, ankle in equilibrium)."""
        x = v.last_axis("x", x, 2)
        return self._state(self.plant.init_state(float(x[0]), float(x[1]), tensions))[0]

    def step(self, state: MujocoCableState, tick: Tick, tensions: np.ndarray) -> tuple[CableOutput, MujocoCableState]:
        """One period under ``tensions``."""
        return self.period(state, tick, tensions, None)

    def period(
        self, state: MujocoCableState, tick: Tick, tensions: np.ndarray, extra_torque: float | None
    ) -> tuple[CableOutput, MujocoCableState]:
        """One period under ``tensions`` and, if not None, ``extra_torque`` about the hip (N m, a spasm).

        The output is what the cables did, at the end of the period: their torque about the hip
        (``-J^T tau`` at the brace's true pose, planar geometry), the cable traction along the leg,
        and the spine's elongation force (stiffness times the slide's stretch; NaN without a spine).
        """
        _, s = self.plant.step(state.plant, tensions, hip_torque=0.0 if extra_torque is None else extra_torque)
        new, pose = self._state(s)
        g, t = pose.brace_gamma, pose.tensions
        geo = self.plant.geometry
        j1, j2 = geo.jacobian(g)
        spine = self.plant.parameters.spine
        force = spine.stiffness * pose.spine if spine.enabled else math.nan
        return CableOutput(-(j1 * t[0] + j2 * t[1]), geo.traction(t, g), force), new
