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
:mod:`tractionlab.control.ilc` over repeated trials: the engine of :mod:`tractionlab.sim.engine`
with the blocks :class:`TractionSensors` (motion sensors and load cell), the CILC
(:class:`~tractionlab.sim.blocks.LearningBlock`), :class:`TractionCommand` (force loop and tension
distribution), the actuators (:class:`~tractionlab.model.hardware.DiscreteActuators`) and the
true leg with the spine (:class:`~tractionlab.sim.blocks.CablePlant`); no supervisor.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from tractionlab.control.force import ForceController, ForceLoop, ForceLoopState
from tractionlab.control.ilc import LearningMemory
from tractionlab.control.traction import TractionProfile
from tractionlab.core import validation as v
from tractionlab.core.blocks import SimulatedClock, Tick
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import Disturbance, LegPlant, leg_axial_load
from tractionlab.model.hardware import Actuators, DiscreteActuators, LoadCell
from tractionlab.model.robot import Robot, TensionDistribution
from tractionlab.model.spine import SpineModel
from tractionlab.model.systems import Reference
from tractionlab.sim.blocks import CablePlant, CableState, LearningBlock, LearningOutput
from tractionlab.sim.engine import Decision, Engine, FixedHorizon, LoopState, Observer, Period, run_horizon
from tractionlab.sim.trials import trial_draws

__all__ = [
    "TractionCommand",
    "TractionCommandOutput",
    "TractionCommandState",
    "TractionMeasurement",
    "TractionRun",
    "TractionSensorState",
    "TractionSensors",
    "simulate_traction",
]


# ---------------------------------------------------------------------------------------------
# The combined simulation: traction-force loop and CILC motion loop
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TractionRun:
    """All trials of :func:`simulate_traction`. ``T`` trials, ``N`` samples per trial.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times ``k dt`` of the inputs, s, ``(N,)``.
    reference : numpy.ndarray
        ``y_d = (gamma_d, gamma_dot_d)``, ``(N + 1, 2)``.
    x : numpy.ndarray
        True states ``(gamma, gamma_dot)``, ``(T, N + 1, 2)``.
    errors : numpy.ndarray
        ``y_d - y`` as the motion controller saw it (with noise), ``(T, N + 1, 2)``.
    tracking_errors : numpy.ndarray
        ``y_d - x`` (without noise), ``(T, N + 1, 2)``.
    mse, tracking_mse : numpy.ndarray
        Mean square of ``errors`` / ``tracking_errors`` per trial and output, ``(T, 2)``.
    u : numpy.ndarray
        Torque the motion controller asked for, ``u_f + u_b``, N m, ``(T, N)``.
    u_f, u_b : numpy.ndarray
        Its feedforward and feedback parts, N m, ``(T, N)``.
    torque : numpy.ndarray
        Torque the actual tensions gave, ``-J^T tau`` on the true robot, N m, ``(T, N)``.
    tensions : numpy.ndarray
        Actual cable tensions, N, ``(T, N, 2)``.
    tensions_cmd : numpy.ndarray
        Tensions the distribution commanded, N, ``(T, N, 2)``, inside the limits.
    traction_set : numpy.ndarray
        The profile's force, N, ``(N,)``.
    traction_spine : numpy.ndarray
        True traction on the spine ``k s + c s_dot``, N, ``(T, N)``.
    traction_cable : numpy.ndarray
        True cable traction at the brace, N, ``(T, N)``.
    traction_measured : numpy.ndarray
        Load-cell signal, N, ``(T, N)``.
    traction_cmd : numpy.ndarray
        Cable traction demanded of the distribution (feedforward + feedback), N, ``(T, N)``.
    traction_error : numpy.ndarray
        ``traction_spine - traction_set``, N, ``(T, N)``.
    hold : numpy.ndarray
        True at the samples of the profile's hold phase, ``(N,)``.
    feasible, torque_feasible : numpy.ndarray
        The distribution met both demands / the torque demand, ``(T, N)``.
    binding : numpy.ndarray
        The binding limit where a demand was not met (``""`` elsewhere), ``(T, N)``.
    margin : numpy.ndarray
        Tension margin of the commanded tensions, N, ``(T, N)``.
    u_f_clipped : numpy.ndarray
        Samples of the learned feedforward clipped to the torque the tension limits allow
        after each trial (the motion loop's anti-windup), ``(T,)``.
    memory : LearningMemory
        The CILC memory after the last trial (to resume).
    parameters : dict
        Every setting of the run, as plain data.
    """

    t: np.ndarray
    reference: np.ndarray
    x: np.ndarray
    errors: np.ndarray
    tracking_errors: np.ndarray
    mse: np.ndarray
    tracking_mse: np.ndarray
    u: np.ndarray
    u_f: np.ndarray
    u_b: np.ndarray
    torque: np.ndarray
    tensions: np.ndarray
    tensions_cmd: np.ndarray
    traction_set: np.ndarray
    traction_spine: np.ndarray
    traction_cable: np.ndarray
    traction_measured: np.ndarray
    traction_cmd: np.ndarray
    traction_error: np.ndarray
    hold: np.ndarray
    feasible: np.ndarray
    torque_feasible: np.ndarray
    binding: np.ndarray
    margin: np.ndarray
    u_f_clipped: np.ndarray
    memory: Any
    parameters: dict[str, Any]

    @property
    def trials(self) -> int:
        """Number of trials."""
        return self.x.shape[0]

    def traction_rms(self, phase: str = "hold") -> np.ndarray:
        """RMS of ``traction_error`` per trial over the hold phase (or ``"all"`` samples), N.

        Parameters
        ----------
        phase : str
            ``"hold"`` (the hold phase of the profile) or ``"all"`` samples.

        Returns
        -------
        numpy.ndarray
            One RMS per trial, N, ``(trials,)``.
        """
        sel = self._phase(phase)
        return np.sqrt(np.mean(self.traction_error[:, sel] ** 2, axis=-1))

    def traction_max(self, phase: str = "hold") -> np.ndarray:
        """Largest ``|traction_error|`` per trial over the hold phase (or ``"all"``), N.

        Parameters
        ----------
        phase : str
            ``"hold"`` (the hold phase of the profile) or ``"all"`` samples.

        Returns
        -------
        numpy.ndarray
            One maximum per trial, N, ``(trials,)``.
        """
        sel = self._phase(phase)
        return np.max(np.abs(self.traction_error[:, sel]), axis=-1)

    def _phase(self, phase: str) -> np.ndarray:
        """The samples of ``phase`` (``"hold"`` or ``"all"``)."""
        if phase == "hold":
            return self.hold
        if phase == "all":
            return np.ones_like(self.hold)
        raise ValidationError("phase", phase, '"hold" or "all"')

    def summary(self) -> dict[str, Any]:
        """Plain numbers for a report: motion MSE per trial, traction errors, margins, limits.

        Returns
        -------
        dict
            Plain numbers (floats, ints, lists) by name, the unit in the name (``_N``, ``_rad2``,
            ``_percent_of_peak``).
        """
        peak = float(np.max(self.traction_set))
        rms, mx = self.traction_rms(), self.traction_max()
        return {
            "trials": self.trials,
            "profile_mode": self.parameters["profile"]["mode"],
            "set_force_peak_N": peak,
            "motion_mse_gamma_rad2": [float(x) for x in self.tracking_mse[:, 0]],
            "motion_mse_gamma_first_last_ratio": float(self.tracking_mse[-1, 0] / self.tracking_mse[0, 0]),
            "traction_rms_error_hold_N": [float(x) for x in rms],
            "traction_max_error_hold_N": [float(x) for x in mx],
            "traction_rms_error_hold_percent_of_peak": float(100.0 * rms[-1] / peak) if peak > 0 else float("nan"),
            "traction_max_error_hold_percent_of_peak": float(100.0 * mx[-1] / peak) if peak > 0 else float("nan"),
            "traction_rms_error_all_N": float(self.traction_rms("all")[-1]),
            "min_tension_margin_N": float(np.min(self.margin)),
            "max_tension_N": float(np.max(self.tensions)),
            "min_tension_N": float(np.min(self.tensions)),
            "traction_capped_fraction": float(np.mean(self.torque_feasible & ~self.feasible)),
            "torque_infeasible_samples": int(np.count_nonzero(~self.torque_feasible)),
            "u_f_clipped_samples": [int(x) for x in self.u_f_clipped],
        }


def _torque_box(robot: Robot, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest torque any tensions in the limits give at ``gamma``, N m."""
    per = -robot.jacobian(gamma)[..., None] * np.array([robot.tension_min, robot.tension_max])
    return per.min(axis=-1).sum(axis=-1), per.max(axis=-1).sum(axis=-1)


# ---------------------------------------------------------------------------------------------
# The blocks of the traction loop
# ---------------------------------------------------------------------------------------------
class TractionMeasurement(NamedTuple):
    """What the sensors of the traction loop read at one sample.

    Attributes
    ----------
    y : numpy.ndarray
        Measured ``(gamma, gamma_dot)`` (true state plus the motion noise), ``(2,)``.
    traction : float
        The load cell's reading of the cable traction, N (NaN at ``k = N``: the force loop has
        stopped).
    """

    y: np.ndarray
    traction: float


class TractionSensorState(NamedTuple):
    """The noise of one trial: motion ``v(0..N)`` ``(N + 1, 2)``, load cell ``(N,)``."""

    noise: np.ndarray
    load_cell: np.ndarray


@dataclass(frozen=True, eq=False)
class TractionSensors:
    """The motion sensors (``y = x + v``) and the load cell in series with the brace.

    Input: the plant's :class:`~tractionlab.sim.blocks.CableState` (true pose and the tensions in
    the cables). Output: a :class:`TractionMeasurement`.

    Parameters
    ----------
    robot : Robot
        The true robot (the load cell measures the cable traction its tensions give).
    load_cell : LoadCell
        The load cell's noise and bias.
    """

    robot: Robot
    load_cell: LoadCell

    def init_state(self, noise: np.ndarray, load_cell: np.ndarray) -> TractionSensorState:
        """The trial's motion noise ``(N + 1, 2)`` and load-cell noise (:meth:`LoadCell.init_state`).

        Parameters
        ----------
        noise : numpy.ndarray
            The motion noise ``v(0..N)``, rad and rad/s, ``(N + 1, 2)``.
        load_cell : numpy.ndarray
            The load cell's noise of the trial, N (:meth:`LoadCell.init_state`).

        Returns
        -------
        TractionSensorState
            The two noise tables.
        """
        return TractionSensorState(noise, load_cell)

    def step(self, state: TractionSensorState, tick: Tick, plant: CableState) -> tuple[TractionMeasurement, Any]:
        """Read the pose and the load cell.

        Parameters
        ----------
        state : TractionSensorState
            The trial's noise.
        tick : Tick
            The sample (its index ``k``).
        plant : CableState
            The true pose and the tensions in the cables.

        Returns
        -------
        TractionMeasurement
            The measured pose and the load cell's reading (N).
        TractionSensorState
            ``state``, unchanged.
        """
        x = plant.x
        y = x + state.noise[tick.k]
        traction = float(self.robot.traction_force(plant.tensions, x[0]))
        reading, _ = self.load_cell.step(state.load_cell, tick, traction)
        return TractionMeasurement(y, reading), state


class TractionCommandState(NamedTuple):
    """The force loop's state and the cable traction the distribution achieved at the last sample (N)."""

    force: ForceLoopState
    achieved: float | None = None


class TractionCommandOutput(NamedTuple):
    """One sample of :class:`TractionCommand`.

    Attributes
    ----------
    u : float
        The motion controller's torque, N m.
    demand : float
        The cable traction demanded of the distribution (feedforward + feedback), N.
    distribution : TensionDistribution
        What :meth:`Robot.tensions` gave for both demands (motion first).
    """

    u: float
    demand: float
    distribution: TensionDistribution

    @property
    def tensions(self) -> np.ndarray:
        """The commanded tensions, N, ``(2,)``."""
        return self.distribution.tensions


@dataclass(frozen=True, eq=False)
class TractionCommand:
    """The force loop and the tension distribution: from the torque ``u`` to the tension command.

    The demanded cable traction comes from the :class:`~tractionlab.control.force.ForceLoop`; the
    tension distribution of ``robot`` (the controller's model, at the measured pose) meets the
    torque first. The traction the distribution achieved goes back to the force loop at the
    next sample (its conditional integration).

    Parameters
    ----------
    robot : Robot
        The controller's model.
    force : ForceLoop
        The force controller, discretised along the traction profile (:meth:`ForceController.discretize`).
    """

    robot: Robot
    force: ForceLoop

    def init_state(self) -> TractionCommandState:
        """At the start of a trial.

        Returns
        -------
        TractionCommandState
            The force loop's initial state, no traction achieved yet.
        """
        return TractionCommandState(self.force.init_state())

    def step(
        self,
        state: TractionCommandState,
        tick: Tick,
        measurement: TractionMeasurement,
        control: LearningOutput,
        enabled: bool,
        actuation: Any,
    ) -> tuple[TractionCommandOutput | None, TractionCommandState]:
        """The tension command of this sample (None when the motion controller gave no torque).

        Parameters
        ----------
        state : TractionCommandState
            The force loop's state and the traction achieved at the last sample.
        tick : Tick
            The sample (its index ``k``).
        measurement : TractionMeasurement
            The measured pose and load-cell traction.
        control : LearningOutput
            The motion controller's output (its torque ``u``, N m).
        enabled : bool
            Not used: the supervisor-free loop always commands.
        actuation : Any
            Not used.

        Returns
        -------
        TractionCommandOutput or None
            The torque, the traction demand and the tension distribution.
        TractionCommandState
            The next state.
        """
        if control.u is None:
            return None, state
        u = float(np.asarray(control.u).reshape(-1)[0])
        y = measurement.y
        demand, force = self.force.step(state.force, tick, measurement.traction, y, state.achieved)
        d = self.robot.tensions(u, demand.demand, y[0])
        return TractionCommandOutput(u, demand.demand, d), TractionCommandState(force, float(d.traction))


# ---------------------------------------------------------------------------------------------
# The combined simulation
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _Setup:
    """Everything :func:`simulate_traction` validated and built before the first trial."""

    robot: Robot
    true_robot: Robot
    plant: LegPlant
    profile: TractionProfile
    reference: Reference
    trials: int
    fc: ForceController
    spine: SpineModel
    actuators: Actuators
    load_cell: LoadCell
    method: str
    substeps: int
    seed: int
    engine: Engine
    learner: LearningBlock
    command: TractionCommand
    actuator_block: DiscreteActuators
    cable: CablePlant
    memory: LearningMemory
    hold: np.ndarray
    settings: dict[str, Any]


def _parts(
    force_controller: Any, spine: Any, actuators: Any, load_cell: Any
) -> tuple[ForceController, SpineModel, Actuators, LoadCell]:
    """The force controller, spine, actuators and load cell (their defaults for None), validated."""
    fc = ForceController() if force_controller is None else force_controller
    spine = SpineModel() if spine is None else spine
    act = Actuators() if actuators is None else actuators
    cell = LoadCell() if load_cell is None else load_cell
    for name, obj, cls in (
        ("force_controller", fc, ForceController), ("spine", spine, SpineModel),
        ("actuators", act, Actuators), ("load_cell", cell, LoadCell),
    ):  # fmt: skip
        if not isinstance(obj, cls):
            raise ValidationError(name, obj, f"a tractionlab.{cls.__name__}")
    return fc, spine, act, cell


def _validated(robot: Any, profile: Any, reference: Any, true_robot: Any, method: Any) -> Robot:
    """Check the models, the profile (it must fit in a trial) and the integrator; the true robot."""
    if not isinstance(robot, Robot):
        raise ValidationError("robot", robot, "a tractionlab.Robot")
    true_robot = robot if true_robot is None else true_robot
    if not isinstance(true_robot, Robot):
        raise ValidationError("true_robot", true_robot, "a tractionlab.Robot")
    if not isinstance(profile, TractionProfile):
        raise ValidationError("profile", profile, "a traction profile (tractionlab.ConstantTraction, ...)")
    if not isinstance(reference, Reference) or reference.m != 2:
        raise ValidationError("reference", reference, "a tractionlab.Reference of (gamma, gamma_dot)")
    n, dt = reference.n_steps, reference.dt
    if profile.duration > n * dt + 1e-9:
        raise ValidationError(
            "traction.hold",
            profile.hold,
            f"a profile that fits in one trial ({n * dt:g} s; it lasts {profile.duration:g} s)",
        )
    if method not in ("rk4", "euler"):
        raise ValidationError("method", method, '"rk4" or "euler"')
    return true_robot


def _setup(robot: Robot, alpha: Any, profile: Any, controller: Any, reference: Any, trials: Any, **kw: Any) -> _Setup:
    """Validate the arguments of :func:`simulate_traction` and build the engine."""
    true_robot = _validated(robot, profile, reference, kw["true_robot"], kw["method"])
    trials = v.integer("trials", trials, minimum=1)
    fc, spine, act, cell = _parts(kw["force_controller"], kw["spine"], kw["actuators"], kw["load_cell"])
    dist_model = Disturbance() if kw["disturbance"] is None else kw["disturbance"]
    plant = LegPlant(true_robot, v.real("alpha", alpha), dist_model)
    alpha = plant.alpha
    dt, n = reference.dt, reference.n_steps
    substeps = v.integer("substeps", kw["substeps"], minimum=1)
    learner = LearningBlock(controller, reference.y_d)
    memory = kw["memory"]
    if memory is None:
        memory = controller.init_memory(n, 2, 1)
    elif not isinstance(memory, LearningMemory):
        raise ValidationError("memory", memory, "a tractionlab.LearningMemory or None")
    force = fc.discretize(robot, alpha, profile, dt, n)
    command, actuators = TractionCommand(robot, force), act.discretize(dt)
    cable = CablePlant(plant, dt, kw["method"], substeps, spine.discretize(true_robot.leg.mass, dt))
    engine = Engine(TractionSensors(true_robot, cell), learner, cable, command=command, actuators=actuators)
    # The device holds the leg at the start pose with the profile's first force before each trial
    # (steady tensions and spine): the tensions the distribution gives for that hold.
    g0 = reference.y_d[0, 0]
    hold = robot.tensions(
        robot.gravity_torque(g0, alpha), force.set_force[0] + leg_axial_load(robot, g0, alpha), g0
    ).tensions
    settings = {"x0_bound": kw["x0_bound"], "noise_bound": kw["noise_bound"]}
    return _Setup(
        robot, true_robot, plant, profile, reference, trials, fc, spine, act, cell, kw["method"], substeps,
        kw["seed"], engine, learner, command, actuators, cable, memory, hold, settings,
    )  # fmt: skip


class _Record:
    """The arrays of a :class:`TractionRun`, filled sample by sample."""

    def __init__(self, trials: int, n: int) -> None:
        shape = (trials, n)
        self.x = np.empty((trials, n + 1, 2))
        self.errors = np.empty((trials, n + 1, 2))
        self.rec = {
            k: np.empty(shape) for k in ("u", "u_f", "u_b", "torque", "spine", "cable", "meas", "cmd", "margin")
        }
        self.tensions = np.empty((*shape, 2))
        self.tensions_cmd = np.empty((*shape, 2))
        self.feasible = np.empty(shape, dtype=bool)
        self.torque_feasible = np.empty(shape, dtype=bool)
        self.binding = np.empty(shape, dtype=object)
        self.clipped = np.zeros(trials, dtype=int)

    def observer(self, j: int) -> Observer:
        """What records trial ``j``."""
        rec = self.rec

        def observe(tick: Tick, before: LoopState, decision: Decision, period: Period | None, after: LoopState) -> None:
            """Record sample ``k`` of trial ``j``."""
            k = tick.k
            self.x[j, k] = before.plant.x
            self.errors[j, k] = decision.control.e
            if period is None:
                return
            ctl, cmd, out = decision.control, decision.command, period.plant
            d = cmd.distribution
            rec["u"][j, k], rec["u_f"][j, k], rec["u_b"][j, k] = cmd.u, float(ctl.u_f[0]), float(ctl.u_b[0])
            rec["torque"][j, k], rec["cable"][j, k], rec["spine"][j, k] = out.torque, out.traction, out.spine
            rec["meas"][j, k], rec["cmd"][j, k] = decision.measurement.traction, cmd.demand
            rec["margin"][j, k] = float(d.margin)
            self.tensions[j, k], self.tensions_cmd[j, k] = period.actuation, d.tensions
            self.feasible[j, k], self.torque_feasible[j, k] = bool(d.feasible), bool(d.torque_feasible)
            self.binding[j, k] = str(d.binding)

        return observe


def _trial(
    s: _Setup, j: int, memory: LearningMemory, draws: Any, cell_rng: np.random.Generator, rec: _Record
) -> LearningMemory:
    """Trial ``j``: from the pre-trial hold through the horizon, then the learning update and its clip."""
    n, y_d = s.reference.n_steps, s.reference.y_d
    x = y_d[0] + draws.x0_error[j]
    tau = s.actuator_block.init_state(s.hold)
    w0 = float(s.true_robot.traction_force(tau, x[0]) - leg_axial_load(s.true_robot, x[0], s.plant.alpha, x[1]))
    assert s.cable.spine is not None
    state = s.engine.state(
        sensors=TractionSensorState(draws.noise[j], s.load_cell.init_state(cell_rng, n)),
        controller=s.learner.init_state(memory),
        command=s.command.init_state(),
        actuators=tau,
        plant=s.cable.init_state(x, tau, s.cable.spine.init_state(w0)),
    )
    run_horizon(s.engine, state, SimulatedClock(s.reference.dt), FixedHorizon(n), rec.observer(j))
    memory = s.learner.learn(memory, rec.errors[j], rec.rec["u_b"][j][:, None])
    # Anti-windup across trials: the learned feedforward never asks for more torque than the
    # tension limits can give at the poses measured in this trial.
    lo, hi = _torque_box(s.robot, y_d[:n, 0] - rec.errors[j, :n, 0])
    u_f = memory.u_f[..., 0]
    over = (u_f < lo) | (u_f > hi)
    rec.clipped[j] = int(np.count_nonzero(over))
    if rec.clipped[j]:
        memory = replace(memory, u_f=np.clip(u_f, lo, hi)[:, None])
    return memory


def simulate_traction(
    robot: Robot, alpha: float, profile: Any, controller: Any, reference: Any, trials: int, *,
    disturbance: Any = None, true_robot: Robot | None = None, force_controller: ForceController | None = None,
    spine: SpineModel | None = None, actuators: Actuators | None = None, load_cell: LoadCell | None = None,
    x0_bound: Any = 0.0, noise_bound: Any = 0.0, method: str = "rk4", substeps: int = 2, seed: int = 0,
    memory: Any = None,
) -> TractionRun:  # fmt: skip
    """Run the traction-force loop and the CILC motion loop together, trial after trial.

    Before each trial the device holds the leg at ``y_d(0)`` with the profile's first force (steady
    tensions and spine); the trial then starts from ``y_d(0)`` plus the initial-state error. Each
    sample ``k``: the motion controller gives ``u(k)`` from the measured error (eq. 17-18); the force
    controller gives the demanded cable traction; the tension distribution of ``robot`` (the
    controller's model, motion first) turns both into tensions inside the limits; the actuators, the
    true robot's leg (eq. 47, ``method``) and the spine respond. After the trial the motion
    controller learns (eq. 17) and its feedforward is clipped to the torque the tension limits allow
    at the trial's poses (anti-windup across trials). The profile runs from ``t = 0`` of every trial
    (a repeated exercise, as ILC needs).

    Parameters
    ----------
    robot : Robot
        The controller's model: geometry, leg and tension limits.
    alpha : float
        Extension held during the trials, rad.
    profile : TractionProfile
        The traction on the spine to track; its duration must fit in a trial.
    controller : tractionlab.control.ilc.Controller
        The motion controller (``CILC.paper(dt)`` for the paper's), outputs ``(gamma, gamma_dot)``,
        one input.
    reference : tractionlab.model.systems.Reference
        ``y_d (N + 1, 2)`` and ``dt``.
    trials : int
        Number of trials (>= 1).
    disturbance : Disturbance, optional
        ``T_d`` of the true leg (eq. 11), identical in every trial.
    true_robot : Robot, optional
        The simulated robot (default ``robot``): model mismatch as a parameter.
    force_controller, spine, actuators, load_cell : optional
        Defaults :class:`ForceController`, :class:`SpineModel`, :class:`Actuators`, :class:`LoadCell`.
    x0_bound, noise_bound : float or array_like
        Bounds of the initial-state error and of the motion output noise, as in
        :func:`tractionlab.run_trials` (the same draws from ``seed``).
    method, substeps : str, int
        Integrator of the true leg (``"rk4"`` or ``"euler"``) and its substeps.
    seed : int
        Seed of every random draw (load-cell noise from ``default_rng((seed, 1))``).
    memory : LearningMemory, optional
        Resume the motion controller from this memory.

    Returns
    -------
    TractionRun
        Every trial's motion (rad, rad/s), tensions and tractions (N), and the learning memory.
    """
    s = _setup(
        robot, alpha, profile, controller, reference, trials, disturbance=disturbance, true_robot=true_robot,
        force_controller=force_controller, spine=spine, actuators=actuators, load_cell=load_cell, x0_bound=x0_bound,
        noise_bound=noise_bound, method=method, substeps=substeps, seed=seed, memory=memory,
    )  # fmt: skip
    return _run(s)


def _run(s: _Setup) -> TractionRun:
    """Every trial of a :func:`simulate_traction` run, from the first memory."""
    n, seed = s.reference.n_steps, s.seed
    draws = trial_draws(
        seed, s.trials, 2, 2, n, s.settings["x0_bound"], s.settings["noise_bound"], start=s.memory.trial
    )
    cell_rng = np.random.default_rng((v.integer("seed", seed, minimum=0), 1))
    rec = _Record(s.trials, n)
    memory = s.memory
    for j in range(s.trials):
        memory = _trial(s, j, memory, draws, cell_rng, rec)
    return _result(s, rec, memory)


def _result(s: _Setup, rec: _Record, memory: LearningMemory) -> TractionRun:
    """The :class:`TractionRun` of the recorded trials."""
    y_d, xs, e_all, r = s.reference.y_d, rec.x, rec.errors, rec.rec
    force = s.command.force
    t = s.reference.dt * np.arange(s.reference.n_steps)
    tracking = y_d - xs
    return TractionRun(
        t=t, reference=np.array(y_d), x=xs, errors=e_all, tracking_errors=tracking,
        mse=np.mean(e_all**2, axis=-2), tracking_mse=np.mean(tracking**2, axis=-2),
        u=r["u"], u_f=r["u_f"], u_b=r["u_b"], torque=r["torque"], tensions=rec.tensions,
        tensions_cmd=rec.tensions_cmd, traction_set=force.set_force, traction_spine=r["spine"],
        traction_cable=r["cable"], traction_measured=r["meas"], traction_cmd=r["cmd"],
        traction_error=r["spine"] - force.set_force, hold=s.profile.phase(t) == "hold", feasible=rec.feasible,
        torque_feasible=rec.torque_feasible, binding=rec.binding.astype(str), margin=r["margin"],
        u_f_clipped=rec.clipped, memory=memory, parameters=_parameters(s),
    )  # fmt: skip


def _parameters(s: _Setup) -> dict[str, Any]:
    """:attr:`TractionRun.parameters`: every setting of the run, as plain data."""
    fc, spine, act, cell = s.fc, s.spine, s.actuators, s.load_cell
    return {
        "alpha": s.plant.alpha,
        "dt": s.reference.dt,
        "n_steps": s.reference.n_steps,
        "trials": s.trials,
        "seed": s.seed,
        "method": s.method,
        "substeps": s.substeps,
        "profile": s.profile.to_dict(),
        "force_controller": {
            "kp": fc.kp,
            "ki": fc.ki,
            "cutoff": fc.cutoff,
            "feedback_limit": fc.feedback_limit,
            "preview": fc.preview,
        },
        "spine": {"stiffness": spine.stiffness, "damping": spine.damping},
        "actuators": {"time_constant": act.time_constant, "gain": list(act.gain)},
        "load_cell": {"noise": cell.noise, "bias": cell.bias},
        "x0_bound": np.broadcast_to(np.asarray(s.settings["x0_bound"], dtype=float), (2,)).tolist(),
        "noise_bound": np.broadcast_to(np.asarray(s.settings["noise_bound"], dtype=float), (2,)).tolist(),
        "model_mismatch": s.true_robot != s.robot,
    }
