"""The robustness study of issue 12: how the learning controllers fare on a robot that is not their model.

For the paper's CILC, the feedback alone, the scenario's PID and the norm-optimal ILC, on the
paper's scenario (reference, gains, initial errors, noise, ``T_d``), :func:`run_robustness` runs

1. the paper's model (the rigid RK4 plant of the studies) and the MuJoCo plant with every
   non-ideality off (:meth:`PlantParameters.ideal`);
2. each non-ideality alone, on the ideal MuJoCo plant, at a realistic and a severe level (cable
   stiffness, drum inertia and friction, current limit, measurement delay of 1-4 samples, encoder
   quantisation, the 3D leg, the patient's leg 0.5x and 2x the model's mass, a spasm);
3. all of them together (the scenario's ``[plant]`` table, or the realistic defaults);
4. the boundary (:data:`ConditionGroup.BOUNDARY`): the delay up to 6 samples over 20 trials, the winch
   resonance, the leg's mass from 0.25x to 6x, for the CILC and what restores it -- a lower
   learning gain, a Q-filter (:class:`~tractionlab.QFilteredLearning`), the learning guard
   (:class:`~tractionlab.LearningGuard`), a learning lead of the known delay
   (:class:`~tractionlab.LearningLead`).

Every run of a seed sees the same initial errors and output noise (:func:`tractionlab.trial_draws`
of the seed: common random numbers), on the MuJoCo plant through the engine
(:func:`tractionlab.sim.mujoco_blocks.run_plant_trials`) and on the rigid plant through
:func:`tractionlab.run_trials` (the fast core where it applies). Conditions run in parallel, one
process per run (``jobs``).

What a row reports (:class:`StudyRow`): the true tracking MSE of the hip's ``gamma`` per trial
(rad^2), the final and the first, the trials to converge (the first trial within a factor 2 of the
best, for a run that converged), the stops (trials in which the leg left the range of motion by
more than :data:`STOP_MARGIN`: the supervisor would have stopped there), the :class:`RunOutcome` and,
beside it, what :func:`tractionlab.analyze_convergence` predicts on the *controller's* model (the
paper's Euler model, the only one a controller has) and whether it was right. For the mass rows
of the boundary, also what it predicts on the true leg's model.

RunOutcome (:func:`classify`): ``unstable`` (the last trial stopped, or the simulation diverged),
``diverging`` (the last trial's MSE an order of magnitude above the best trial's, or rising in each
of the last three trials to more than three times the best: the error rose again, beyond the
trial-to-trial scatter of the runs here, a factor 2-5 from the initial errors and the noise; the
best counts as at least the noise floor, the square of the output noise's bound on ``gamma``,
below which a controller learning from noisy errors scatters by orders of magnitude),
``converged`` (the last trial's MSE at most a tenth of the
first's), ``no_learning`` (the last trial's MSE at least half the first's: a controller that does
not learn repeats its first trial), else ``partial`` (it learned, less than a factor 10 in the
trials run). Stops in earlier trials are counted, and shown, but do not decide the outcome.
A prediction is right when it said "converges" and the run converged, "does not learn" and it
repeated its first trial, "does not converge" and it was unstable or diverging.

:meth:`RobustnessResult.write` writes ``robustness.json`` (the data: every run's MSE per trial),
``robustness.md`` (the report section of :func:`tractionlab.paper.report.render_robustness`),
``robustness_mse.png`` (MSE over trials per condition) and ``robustness_boundary.png``, each
atomically. ``tractionlab robustness`` is the command.
"""

from __future__ import annotations

import contextlib
import enum
import json
import math
import multiprocessing
import os
import time
import tomllib
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from tractionlab.control.convergence import analyze_convergence
from tractionlab.control.ilc import CILC, Controller, LearningGuard, LearningLead, NormOptimalILC, QFilteredLearning
from tractionlab.core import toml
from tractionlab.core import validation as v
from tractionlab.core.files import atomic_open, check_output_folder, write_text_atomic
from tractionlab.core.validation import ValidationError
from tractionlab.core.version import __version__
from tractionlab.model.dynamics import LegPlant
from tractionlab.model.mujoco.params import (
    CableParameters,
    DelayParameters,
    EncoderParameters,
    LegParameters,
    PlantParameters,
    RateParameters,
    WinchParameters,
)
from tractionlab.model.robot import AnthropometryWarning, Leg, Robot
from tractionlab.model.systems import Reference, RobotPlant, robot_system, sine_reference
from tractionlab.paper.report import render_robustness
from tractionlab.paper.scenario import Scenario
from tractionlab.paper.studies import variants
from tractionlab.sim.trials import TrialResults, run_trials, trial_draws

__all__ = [
    "STOP_MARGIN",
    "Condition",
    "ConditionGroup",
    "Prediction",
    "RobustnessResult",
    "RunOutcome",
    "StudyController",
    "StudyRow",
    "StudyRun",
    "boundary_conditions",
    "classify",
    "delay_floor",
    "run_robustness",
    "table_conditions",
]

#: A trial is a stop when the hip's true angle leaves the robot's range of motion by more than this, rad.
STOP_MARGIN = math.radians(5.0)
#: The Q-filter's cut-off of the study's remedy, Hz (the reference is 0.1 Hz; the resonances 40-70 Hz).
Q_CUTOFF = 2.0
#: Trials of the delay boundary: the error's growth under a delay shows after the tenth trial.
BOUNDARY_TRIALS = 20


class StudyController(enum.StrEnum):
    """The controllers of the study (the first four are the table's; the others the remedies)."""

    CILC = "cilc"
    FEEDBACK_ONLY = "feedback_only"
    PID = "pid"
    NORM_OPTIMAL = "norm_optimal"
    #: The CILC with its learning gain L halved.
    CILC_HALF_GAIN = "cilc_half_gain"
    #: The CILC with a zero-phase low-pass of Q_CUTOFF on the learned feedforward.
    CILC_Q_FILTER = "cilc_q_filter"
    #: The CILC with the learning guard (patience 2, on the measured gamma's error).
    CILC_GUARD = "cilc_guard"
    #: The CILC learning from the error advanced by the loop's known delay.
    CILC_LEAD = "cilc_lead"


#: The controllers of the table.
TABLE_CONTROLLERS = (
    StudyController.CILC,
    StudyController.FEEDBACK_ONLY,
    StudyController.PID,
    StudyController.NORM_OPTIMAL,
)
#: The CILC and its remedies.
REMEDIES = (
    StudyController.CILC,
    StudyController.CILC_HALF_GAIN,
    StudyController.CILC_Q_FILTER,
    StudyController.CILC_GUARD,
    StudyController.CILC_LEAD,
)


class ConditionGroup(enum.StrEnum):
    """Which part of the study a condition belongs to."""

    PAPER = "paper"
    ALONE = "alone"
    TOGETHER = "together"
    BOUNDARY = "boundary"


class RunOutcome(enum.StrEnum):
    """What a run did (:func:`classify`), from the best to the worst."""

    CONVERGED = "converged"
    NO_LEARNING = "no_learning"
    PARTIAL = "partial"
    DIVERGING = "diverging"
    UNSTABLE = "unstable"


# ---------------------------------------------------------------------------------------------
# Conditions
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Condition:
    """One plant of the study, as validated data.

    Parameters
    ----------
    name : str
        Unique label (``"delay 3"``).
    description : str
        What it is, in words (for the table).
    group : ConditionGroup
    plant : PlantParameters or None
        The MuJoCo plant's parameters; None: the paper's model (the rigid leg integrated by RK4).
    mass_factor : float
        The true leg's mass and inertia over the model's, in (0, 10].
    spasm : float
        A torque of the leg about the hip in every trial (N m; 0: none), from ``spasm_start`` for
        ``spasm_duration`` (s); needs the MuJoCo plant.
    controllers : tuple of StudyController
        The controllers run on it.
    seeds : int
        Runs per controller, with the seeds ``scenario.seed + j`` (1-20).
    trials : int or None
        Trials per run (None: the scenario's).
    """

    name: str
    description: str
    group: ConditionGroup
    plant: PlantParameters | None = None
    mass_factor: float = 1.0
    spasm: float = 0.0
    spasm_start: float = 12.0
    spasm_duration: float = 0.5
    controllers: tuple[StudyController, ...] = TABLE_CONTROLLERS
    seeds: int = 1
    trials: int | None = None

    def __post_init__(self) -> None:
        toml.text(120, "a non-empty name")("condition.name", self.name)
        toml.text(400, "a description")("condition.description", self.description)
        object.__setattr__(self, "group", toml.choice(ConditionGroup)("condition.group", self.group))
        if self.plant is not None and not isinstance(self.plant, PlantParameters):
            raise ValidationError("condition.plant", self.plant, "a PlantParameters or None (the rigid plant)")
        object.__setattr__(self, "mass_factor", toml.number(0.0, 10.0, low_open=True)("condition.mass_factor",
                                                                                        self.mass_factor))  # fmt: skip
        object.__setattr__(self, "spasm", v.real("condition.spasm", self.spasm))
        if self.spasm != 0.0 and self.plant is None:
            raise ValidationError("condition.spasm", self.spasm, "0 on the rigid plant (a spasm needs MuJoCo's)")
        object.__setattr__(self, "spasm_start", v.nonnegative("condition.spasm_start", self.spasm_start))
        object.__setattr__(self, "spasm_duration", v.positive("condition.spasm_duration", self.spasm_duration))
        ctl = tuple(toml.choice(StudyController)(f"condition.controllers[{i}]", c)
                    for i, c in enumerate(self.controllers))  # fmt: skip
        if not ctl:
            raise ValidationError("condition.controllers", self.controllers, "at least one controller")
        object.__setattr__(self, "controllers", ctl)
        object.__setattr__(self, "seeds", toml.whole(1, 20)("condition.seeds", self.seeds))
        if self.trials is not None:
            object.__setattr__(self, "trials", toml.whole(1, 1000)("condition.trials", self.trials))

    @property
    def delay(self) -> int:
        """The loop's transport delay, samples (command plus measurement; 0 on the rigid plant)."""
        return 0 if self.plant is None else self.plant.delay.command + self.plant.delay.measurement


_IDEAL = PlantParameters.ideal()
#: A winch with the default inertia and nothing else: what the cable's stiffness needs to matter.
_DRUM = WinchParameters(viscous_friction=0.0, coulomb_friction=0.0, torque_limit=math.inf, current_time_constant=0.0)


def _alone(name: str, description: str, **changes: Any) -> Condition:
    mass, spasm = changes.pop("mass_factor", 1.0), changes.pop("spasm", 0.0)
    return Condition(name, description, ConditionGroup.ALONE, _IDEAL.replace(**changes), mass_factor=mass, spasm=spasm)


def table_conditions(scenario: Scenario) -> tuple[Condition, ...]:
    """The table's conditions: the paper's model, each non-ideality alone, all together."""
    friction = replace(_DRUM, viscous_friction=0.02, coulomb_friction=0.1)
    heavy = replace(_DRUM, drum_inertia=2e-3, motor_inertia=1.2e-4, viscous_friction=0.08, coulomb_friction=0.4)
    together = PlantParameters() if scenario.plant_parameters is None else scenario.plant_parameters
    return (
        Condition("paper model", "the rigid RK4 plant of the studies", ConditionGroup.PAPER),
        Condition("mujoco ideal", "the MuJoCo plant, every non-ideality off", ConditionGroup.PAPER, _IDEAL),
        _alone("cable realistic", "EA 2e5 N, on drums with inertia (no friction)", winch=_DRUM),
        _alone("cable severe", "EA 3e4 N, on drums with inertia", winch=_DRUM,
               cable=CableParameters(axial_stiffness=3e4)),
        _alone("drum realistic", "drum inertia, 0.02 N m s/rad and 0.1 N m of friction", winch=friction),
        _alone("drum severe", "4 x the drum's inertia and friction", winch=heavy),
        _alone("current realistic", "torque limit 3 N m, 0.2 ms current loop",
               winch=replace(_DRUM, torque_limit=3.0, current_time_constant=2e-4)),
        _alone("current severe", "torque limit 0.45 N m (150 N of cable), 5 ms current loop",
               winch=replace(_DRUM, torque_limit=0.45, current_time_constant=5e-3)),
        *(_alone(f"delay {d}", f"{d} sample(s) ({5 * d} ms) on the measurements", delay=DelayParameters(0, d))
          for d in (1, 2, 3, 4)),
        _alone("quantisation realistic", "10000 counts a motor turn", encoder=EncoderParameters(counts_per_rev=10000)),
        _alone("quantisation severe", "500 counts a motor turn", encoder=EncoderParameters(counts_per_rev=500)),
        _alone("3D leg realistic", "de Leva chain, knee 300 N m/rad", leg=LegParameters()),
        _alone("3D leg severe", "de Leva chain, knee 40 N m/rad", leg=LegParameters(knee_stiffness=40.0,
                                                                                     knee_damping=0.5)),
        _alone("mass 0.5x", "the patient's leg half the model's mass", mass_factor=0.5),
        _alone("mass 2x", "the patient's leg twice the model's mass", mass_factor=2.0),
        _alone("spasm", "the leg pulls 30 N m for 0.5 s at t = 12 s in every trial", spasm=30.0),
        Condition("all together", "every non-ideality at once (the [plant] table)", ConditionGroup.TOGETHER, together),
    )  # fmt: skip


def boundary_conditions(scenario: Scenario) -> tuple[Condition, ...]:
    """Where the CILC stops converging, and what restores it (module docstring).

    * delay of 1, 2, 3, 4, 6 samples over :data:`BOUNDARY_TRIALS` trials, for the CILC (two seeds
      at 3 and 4) and each remedy (the Q-filter only at 1); all the non-idealities together over
      as many trials, for the CILC and with the Q-filter;
    * the winch resonance: drums with inertia and friction under an ideal (unfiltered) rate
      sensor (the CILC's run is the table's "drum realistic"), for the remedies; and with the
      device's filtered rate estimate;
    * the leg's mass from 0.25x to 6x the model's on the rigid plant (three seeds).
    """
    out, boundary = [], ConditionGroup.BOUNDARY
    for d in (1, 2, 3, 4, 6):
        plant = _IDEAL.replace(delay=DelayParameters(0, d))
        text = f"{d} sample(s) ({5 * d} ms) on the measurements, {BOUNDARY_TRIALS} trials"
        out.append(Condition(f"boundary delay {d}", text, boundary, plant, controllers=(StudyController.CILC,),
                             seeds=2 if d in (3, 4) else 1, trials=BOUNDARY_TRIALS))  # fmt: skip
        remedies = (StudyController.CILC_Q_FILTER,) if d == 1 else REMEDIES[1:]
        out.append(Condition(f"boundary delay {d} remedies", text, boundary, plant, controllers=remedies,
                             trials=BOUNDARY_TRIALS))  # fmt: skip
    together = PlantParameters() if scenario.plant_parameters is None else scenario.plant_parameters
    out.append(Condition("all together, 20 trials", f"every non-ideality at once, {BOUNDARY_TRIALS} trials", boundary,
                         together, controllers=(StudyController.CILC, StudyController.CILC_Q_FILTER),
                         trials=BOUNDARY_TRIALS))  # fmt: skip
    drum = replace(_DRUM, viscous_friction=0.02, coulomb_friction=0.1)
    out.append(Condition("resonance", "drums with inertia and friction, an ideal rate sensor", boundary,
                         _IDEAL.replace(winch=drum), controllers=REMEDIES[1:4]))  # fmt: skip
    out.append(Condition("resonance, rate filter", "the same with the device's rate estimate (difference, 20 Hz)",
                         boundary, _IDEAL.replace(winch=drum, rate=RateParameters()),
                         controllers=(StudyController.CILC,)))  # fmt: skip
    for f in (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0):
        out.append(Condition(f"boundary mass {f:g}x", f"the leg {f:g} x the model's mass, rigid plant", boundary,
                             mass_factor=f, controllers=(StudyController.CILC,), seeds=3))  # fmt: skip
    return tuple(out)


#: The conditions of ``--quick``: the paper's model, the ideal plant, two non-idealities, all together.
QUICK = ("paper model", "mujoco ideal", "delay 4", "mass 2x", "all together")


def _scenario_quietly(scenario: Scenario | None) -> Scenario:
    if scenario is not None:
        if not isinstance(scenario, Scenario):
            raise ValidationError("scenario", scenario, "a tractionlab.paper.scenario.Scenario")
        return scenario
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        return Scenario.paper()


def _reference(sc: Scenario) -> Reference:
    return sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)


def _model(sc: Scenario) -> Any:
    """The controller's model: the paper's Euler model (eq. 48) of the scenario's robot."""
    return robot_system(sc.robot, sc.alpha, sc.dt, sc.disturbance)


def study_controller(name: StudyController, sc: Scenario, condition: Condition) -> Controller:
    """The controller ``name`` for the scenario (the remedies' settings: module constants)."""
    name = toml.choice(StudyController)("controller", name)
    table = variants(sc)
    cilc = table["cilc"]
    if name == StudyController.NORM_OPTIMAL:
        return NormOptimalILC.from_model(_model(sc), _reference(sc), cilc.feedback)
    builders: dict[StudyController, Callable[[], Controller]] = {
        StudyController.CILC: lambda: cilc,
        StudyController.FEEDBACK_ONLY: lambda: table["feedback_only"],
        StudyController.PID: lambda: table["pid"],
        StudyController.CILC_HALF_GAIN: lambda: CILC.from_gains(replace(sc.cilc, L=_half(sc.cilc.L)), sc.dt),
        StudyController.CILC_Q_FILTER: lambda: QFilteredLearning(cilc, Q_CUTOFF, sc.dt),
        StudyController.CILC_GUARD: lambda: CILC.from_gains(sc.cilc, sc.dt, guard=LearningGuard(2, (1.0, 0.0))),
        StudyController.CILC_LEAD: lambda: LearningLead(cilc, condition.delay),
    }
    return builders[name]()


def _half(L: tuple[float, float]) -> tuple[float, float]:
    return (0.5 * L[0], 0.5 * L[1])


# ---------------------------------------------------------------------------------------------
# One run
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StudyRun:
    """One run: a condition, a controller and a seed.

    Attributes
    ----------
    condition : str
    controller : StudyController
    seed : int
    mse : tuple of float
        True tracking MSE of the hip's ``gamma`` per trial, rad^2 (NaN for a trial that diverged
        and the ones after it).
    measured_mse : tuple of float
        MSE of the error the controller saw (the sensors' ``gamma`` plus noise), rad^2.
    stopped : tuple of bool
        Per trial: whether the hip left the range of motion by more than :data:`STOP_MARGIN`
        (the supervisor would have stopped there), or the trial diverged.
    learning_stopped : int
        Trials after which the learning guard had stopped learning.
    cpu_time : float
        CPU time of the run in its process, s.
    noise_floor : float
        The MSE below which a rise is not counted as diverging, rad^2: the square of the output
        noise's bound on ``gamma`` (a controller learning from noisy errors scatters below it).
    """

    condition: str
    controller: StudyController
    seed: int
    mse: tuple[float, ...]
    measured_mse: tuple[float, ...]
    stopped: tuple[bool, ...]
    learning_stopped: int
    cpu_time: float
    noise_floor: float = 0.0

    @property
    def stops(self) -> int:
        """Trials that stopped."""
        return sum(self.stopped)

    @property
    def outcome(self) -> RunOutcome:
        """:func:`classify` of the run."""
        return classify(self.mse, self.stopped, self.noise_floor)

    @property
    def final_mse(self) -> float:
        """The last trial's MSE, rad^2."""
        return self.mse[-1]

    @property
    def trials_to_converge(self) -> int | None:
        """The first trial (1-based) within a factor 2 of the best, for a run that converged; else None."""
        if self.outcome != RunOutcome.CONVERGED:
            return None
        mse = np.asarray(self.mse)
        return int(np.argmax(mse <= 2.0 * mse.min())) + 1

    def to_dict(self) -> dict[str, Any]:
        """Plain data (``from_dict`` reads it back); NaN as None."""
        return {
            "condition": self.condition, "controller": str(self.controller), "seed": self.seed,
            "mse": [_number(x) for x in self.mse], "measured_mse": [_number(x) for x in self.measured_mse],
            "stopped": list(self.stopped), "learning_stopped": self.learning_stopped, "cpu_s": self.cpu_time,
            "noise_floor": self.noise_floor,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], noise_floor: float = 0.0) -> StudyRun:
        """The inverse of :meth:`to_dict` (``noise_floor`` where the data has none)."""
        return cls(
            condition=str(d["condition"]), controller=StudyController(d["controller"]), seed=int(d["seed"]),
            mse=tuple(math.nan if x is None else float(x) for x in d["mse"]),
            measured_mse=tuple(math.nan if x is None else float(x) for x in d["measured_mse"]),
            stopped=tuple(bool(x) for x in d["stopped"]), learning_stopped=int(d["learning_stopped"]),
            cpu_time=float(d["cpu_s"]), noise_floor=float(d.get("noise_floor", noise_floor)),
        )  # fmt: skip


def _number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def classify(mse: Sequence[float], stopped: Sequence[bool] = (), noise_floor: float = 0.0) -> RunOutcome:
    """What a run did, from its MSE per trial and which trials stopped (the module docstring's rules).

    ``noise_floor`` (rad^2): a rise is measured from ``max(best, noise_floor)``.
    """
    arr = np.asarray(mse, dtype=float)
    if arr.size == 0:
        raise ValidationError("mse", mse, "the MSE of at least one trial")
    if (len(stopped) and stopped[-1]) or not np.all(np.isfinite(arr)):
        return RunOutcome.UNSTABLE
    first, final, best = arr[0], arr[-1], max(arr.min(), v.nonnegative("noise_floor", noise_floor))
    rising = arr.size >= 4 and bool(np.all(np.diff(arr[-4:]) > 0.0))
    if final > 10.0 * best or (rising and final > 3.0 * best):
        return RunOutcome.DIVERGING
    if final <= 0.1 * first:
        return RunOutcome.CONVERGED
    if final >= 0.5 * first:
        return RunOutcome.NO_LEARNING
    return RunOutcome.PARTIAL


@dataclass(frozen=True)
class _Task:
    """What a worker process needs for one run."""

    scenario: Scenario
    condition: Condition
    controller: StudyController
    seed: int

    @property
    def cost(self) -> float:
        """A rough relative cost, to start the long runs first."""
        trials = self.condition.trials or self.scenario.trials
        rigid_noilc = self.condition.plant is None and self.controller == StudyController.NORM_OPTIMAL
        return trials * (1.0 if self.condition.plant is not None else (3.0 if rigid_noilc else 0.02))


def _true_robot(robot: Robot, factor: float) -> Robot:
    """The robot with its leg's mass and inertia scaled by ``factor`` (same length and centre of mass)."""
    if factor == 1.0:
        return robot
    leg = robot.leg
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        return robot.replace(leg=Leg(leg.mass * factor, leg.length, leg.inertia * factor, leg.com_distance))


def _spasm_table(c: Condition, sc: Scenario) -> np.ndarray | None:
    if c.spasm == 0.0:
        return None
    t = sc.dt * np.arange(sc.n_steps)
    return np.where((t >= c.spasm_start - 1e-12) & (t < c.spasm_start + c.spasm_duration - 1e-12), c.spasm, 0.0)


def _run_results(task: _Task) -> TrialResults:
    """The trials of one task (in a worker: the plant is built here)."""
    sc, c = task.scenario, task.condition
    ref = _reference(sc)
    ctl = study_controller(task.controller, sc, c)
    trials = c.trials or sc.trials
    robot = _true_robot(sc.robot, c.mass_factor)
    if c.plant is None:
        plant = RobotPlant(LegPlant(robot, sc.alpha, sc.disturbance), dt=sc.dt, method="rk4", substeps=4)
        bounds = (np.asarray(sc.initial_error), np.asarray(sc.noise))
        if isinstance(ctl, CILC):
            from tractionlab.sim.fast import run_trials_fast

            return run_trials_fast(plant, ctl, ref, trials, x0_bound=bounds[0], noise_bound=bounds[1], seed=task.seed)
        return run_trials(plant, ctl, ref, trials, x0_bound=bounds[0], noise_bound=bounds[1], seed=task.seed)
    from tractionlab.model.mujoco.plant import MujocoPlant
    from tractionlab.sim.mujoco_blocks import run_plant_trials

    params = c.plant.replace(load_cell=replace(c.plant.load_cell, seed=task.seed))
    mj = MujocoPlant(robot, sc.alpha, params, dt=sc.dt, disturbance=sc.disturbance)
    draws = trial_draws(task.seed, trials, 2, 2, sc.n_steps, np.asarray(sc.initial_error), np.asarray(sc.noise))
    return run_plant_trials(mj, ctl, ref, draws, hip_torque=_spasm_table(c, sc))


def run_task(task: _Task) -> StudyRun:
    """One run (a process pool's worker function)."""
    started = time.process_time()
    res = _run_results(task)
    low, high = task.scenario.robot.gamma_limits
    gamma = res.x[..., 0]
    with np.errstate(invalid="ignore"):
        out = np.any((gamma < low - STOP_MARGIN) | (gamma > high + STOP_MARGIN), axis=-1)
    stopped = out | ~np.all(np.isfinite(gamma), axis=-1)
    return StudyRun(
        condition=task.condition.name, controller=task.controller, seed=task.seed,
        mse=tuple(float(x) for x in res.tracking_mse[:, 0]), measured_mse=tuple(float(x) for x in res.mse[:, 0]),
        stopped=tuple(bool(x) for x in stopped), learning_stopped=int(np.count_nonzero(res.learning_stopped)),
        cpu_time=time.process_time() - started, noise_floor=float(task.scenario.noise[0]) ** 2,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Predictions
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Prediction:
    """What the convergence analysis predicts for a controller, on a model.

    Attributes
    ----------
    controller : StudyController
    model : str
        ``"controller"`` (the paper's Euler model) or a condition's name (its true leg's model).
    code : str
        The :class:`~tractionlab.ConvergenceOutcome` (``"monotonic"``, ``"transient"``,
        ``"diverges"``, ``"no_learning"``), or ``"monotonic (theory)"`` for the norm-optimal ILC.
    verdict : str
        In words.
    rho : float or None
        Eq. (19)'s ``rho`` once the learning gain has ramped in (its value at the last sample; eq.
        49's 0.907 for the paper's numbers), None where it does not apply.
    """

    controller: StudyController
    model: str
    code: str
    verdict: str
    rho: float | None = None

    @property
    def converges(self) -> bool:
        """True for a prediction of convergence."""
        return self.code.startswith(("monotonic", "transient"))

    def right(self, outcome: RunOutcome) -> bool:
        """Whether the run's outcome is what was predicted (module docstring)."""
        if self.converges:
            return outcome == RunOutcome.CONVERGED
        if self.code == "no_learning":
            return outcome == RunOutcome.NO_LEARNING
        return outcome in (RunOutcome.DIVERGING, RunOutcome.UNSTABLE)

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {"controller": str(self.controller), "model": self.model, "code": self.code, "verdict": self.verdict,
                "rho": self.rho}  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Prediction:
        """The inverse of :meth:`to_dict`."""
        return cls(StudyController(d["controller"]), str(d["model"]), str(d["code"]), str(d["verdict"]),
                   None if d.get("rho") is None else float(d["rho"]))  # fmt: skip


#: What the analysis sees of each controller: the CILC it wraps (a remedy's filter, guard or lead are not in it).
_ANALYSED = {
    StudyController.CILC_Q_FILTER: StudyController.CILC,
    StudyController.CILC_GUARD: StudyController.CILC,
    StudyController.CILC_LEAD: StudyController.CILC,
}


def _analyse(sc: Scenario, model: Any, name: StudyController, label: str) -> Prediction:
    if name == StudyController.NORM_OPTIMAL:
        text = "monotone on its own model by construction (Amann, Owens & Rogers 1996); not analysed"
        return Prediction(name, label, "monotonic (theory)", text)
    base = _ANALYSED.get(name, name)
    ctl = study_controller(base, sc, Condition("analysis", "analysis", ConditionGroup.PAPER))
    assert isinstance(ctl, CILC)
    rep = analyze_convergence(model, ctl, _reference(sc))
    note = "" if base == name else f" (of the CILC it wraps: the {name.value.removeprefix('cilc_')} is not in it)"
    rho = float(rep.rho[-1]) if rep.rho.size and math.isfinite(rep.rho[-1]) else None
    return Prediction(name, label, str(rep.code), rep.verdict + note, rho)


@dataclass(frozen=True)
class _Analysis:
    """One prediction to make: a controller on the controller's model or on a condition's true leg."""

    scenario: Scenario
    controller: StudyController
    model: str
    mass_factor: float = 1.0


def _predict(task: _Analysis) -> Prediction:
    """One prediction (a process pool's worker function)."""
    sc = task.scenario
    robot = _true_robot(sc.robot, task.mass_factor)
    return _analyse(sc, robot_system(robot, sc.alpha, sc.dt, sc.disturbance), task.controller, task.model)


def _analyses(sc: Scenario, conditions: Sequence[Condition]) -> list[_Analysis]:
    """The analysis on the controller's model for every controller of ``conditions``, and on the true
    leg's model for the controllers (not the norm-optimal ILC) of the mass conditions of the rigid plant."""
    names = sorted({c for cond in conditions for c in cond.controllers}, key=list(StudyController).index)
    out = [_Analysis(sc, n, "controller") for n in names]
    for cond in conditions:
        if cond.mass_factor != 1.0 and cond.plant is None:
            out += [_Analysis(sc, n, cond.name, cond.mass_factor) for n in cond.controllers
                    if n != StudyController.NORM_OPTIMAL]  # fmt: skip
    return out


def predictions(sc: Scenario, conditions: Iterable[Condition]) -> tuple[Prediction, ...]:
    """:func:`tractionlab.analyze_convergence`'s predictions for the controllers of ``conditions``."""
    return tuple(_predict(a) for a in _analyses(sc, tuple(conditions)))


# ---------------------------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------------------------
def delay_floor(reference: Reference, delay: int) -> float:
    """The true MSE a learning controller reaches under a measurement delay of ``delay`` samples, rad^2.

    It makes the *measured* ``gamma`` track the reference, so the true one leads it by the
    delay: ``mean_k (gamma_d(k) - gamma_d(k + d))^2`` (for a sine ``(A w d dt)^2 / 2``).
    """
    d = toml.whole(0, reference.n_steps - 1)("delay", delay)
    g = reference.y_d[:, 0]
    return float(np.mean((g[: g.shape[0] - d] - g[d:]) ** 2)) if d else 0.0


def _tasks(sc: Scenario, conditions: Sequence[Condition]) -> list[_Task]:
    names = [c.name for c in conditions]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ValidationError("conditions", dup, "conditions with unique names")
    tasks = [_Task(sc, c, ctl, sc.seed + j) for c in conditions for ctl in c.controllers for j in range(c.seeds)]
    return sorted(tasks, key=lambda t: -t.cost)


#: BLAS thread counts of the worker processes: one each (a process per core; threads would contend).
_ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """``jobs`` fresh worker processes (spawned, so that they start with one BLAS thread each).

    The environment of this process carries the thread counts while the pool lives (the children
    read them when they start) and is restored afterwards.
    """
    saved = {k: os.environ.get(k) for k in _ONE_THREAD}
    os.environ.update(_ONE_THREAD)
    try:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            yield pool
    finally:
        for k, value in saved.items():
            if value is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = value


def _run_all(
    tasks: list[_Task], analyses: list[_Analysis], jobs: int, progress: Callable[[StudyRun, int, int], None] | None
) -> tuple[list[StudyRun], list[Prediction]]:
    """The runs of ``tasks`` and the ``analyses`` (in ``jobs`` processes when ``jobs > 1``), in their orders."""
    done: list[StudyRun | None] = [None] * len(tasks)

    def finished(i: int, run: StudyRun) -> None:
        done[i] = run
        if progress is not None:
            progress(run, sum(r is not None for r in done), len(tasks))

    if jobs == 1:
        for i, task in enumerate(tasks):
            finished(i, run_task(task))
        preds = [_predict(a) for a in analyses]
    else:
        with _pool(jobs) as pool:
            futures: dict[Future[StudyRun], int] = {pool.submit(run_task, t): i for i, t in enumerate(tasks)}
            analysed = [pool.submit(_predict, a) for a in analyses]
            for fut in as_completed(futures):
                finished(futures[fut], fut.result())
            preds = [f.result() for f in analysed]
    return [r for r in done if r is not None], preds


def run_robustness(
    scenario: Scenario | None = None,
    *,
    conditions: Sequence[Condition] | None = None,
    quick: bool = False,
    jobs: int = 1,
    progress: Callable[[StudyRun, int, int], None] | None = None,
) -> RobustnessResult:
    """Run the study (module docstring).

    Parameters
    ----------
    scenario : Scenario, optional
        Default the paper's; its ``[plant]`` table (if any) is the "all together" condition.
    conditions : sequence of Condition, optional
        Default :func:`table_conditions` and :func:`boundary_conditions`.
    quick : bool
        Only the conditions of :data:`QUICK` (of the default ones; ignored with ``conditions``).
    jobs : int
        Processes running the conditions in parallel (1: all in this process).
    progress : callable, optional
        ``progress(run, done, total)`` after each run.

    Returns
    -------
    RobustnessResult
    """
    sc = _scenario_quietly(scenario)
    jobs = toml.whole(1, 64)("jobs", jobs)
    if conditions is None:
        conditions = table_conditions(sc) + boundary_conditions(sc)
        if quick:
            conditions = tuple(c for c in conditions if c.name in QUICK)
    conditions = tuple(conditions)
    for i, c in enumerate(conditions):
        if not isinstance(c, Condition):
            raise ValidationError(f"conditions[{i}]", c, "a tractionlab.paper.robustness.Condition")
    wall, cpu = time.perf_counter(), time.process_time()
    runs, preds = _run_all(_tasks(sc, conditions), _analyses(sc, conditions), jobs, progress)
    order = {(c.name, ctl): i for i, c in enumerate(conditions) for ctl in c.controllers}
    runs.sort(key=lambda r: (order[(r.condition, r.controller)], r.seed))
    workers = sum(r.cpu_time for r in runs) if jobs > 1 else 0.0  # with one job the runs are this process's
    return RobustnessResult(
        scenario=sc, conditions=conditions, runs=tuple(runs), predictions=tuple(preds),
        wall_time=time.perf_counter() - wall, cpu_time=workers + time.process_time() - cpu, jobs=jobs,
        load_average=os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# The result
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StudyRow:
    """One row of the table: a condition under a controller, over its seeds.

    Attributes
    ----------
    condition : Condition
    controller : StudyController
    runs : tuple of StudyRun
        One per seed.
    prediction : Prediction
        On the controller's model.
    true_model : Prediction or None
        On the true leg's model (the mass conditions of the rigid plant), else None.
    """

    condition: Condition
    controller: StudyController
    runs: tuple[StudyRun, ...]
    prediction: Prediction
    true_model: Prediction | None = None

    @property
    def final_mse(self) -> float:
        """The median over the seeds of the last trial's MSE, rad^2."""
        return float(np.median([r.final_mse for r in self.runs]))

    @property
    def final_range(self) -> tuple[float, float]:
        """The smallest and largest last-trial MSE over the seeds, rad^2."""
        x = [r.final_mse for r in self.runs]
        return float(np.min(x)), float(np.max(x))

    @property
    def first_mse(self) -> float:
        """The median over the seeds of the first trial's MSE, rad^2."""
        return float(np.median([r.mse[0] for r in self.runs]))

    @property
    def outcomes(self) -> tuple[RunOutcome, ...]:
        """Each seed's outcome."""
        return tuple(r.outcome for r in self.runs)

    @property
    def outcome(self) -> RunOutcome:
        """The outcome of every seed if they agree, else the worst of them (the order of RunOutcome)."""
        return max(self.outcomes, key=list(RunOutcome).index)

    @property
    def trials_to_converge(self) -> float | None:
        """The median over the seeds that converged (None if none did)."""
        n = [r.trials_to_converge for r in self.runs if r.trials_to_converge is not None]
        return float(np.median(n)) if n else None

    @property
    def stops(self) -> int:
        """Stops over all seeds' trials."""
        return sum(r.stops for r in self.runs)

    @property
    def trials(self) -> int:
        """Trials over all seeds."""
        return sum(len(r.mse) for r in self.runs)

    @property
    def right(self) -> bool:
        """Whether the prediction on the controller's model was right for every seed."""
        return all(self.prediction.right(o) for o in self.outcomes)

    def to_dict(self) -> dict[str, Any]:
        """The row as plain data (what the report's table shows)."""
        c = self.condition
        out = {
            "condition": c.name,
            "description": c.description,
            "group": str(c.group),
            "controller": str(self.controller),
            "seeds": len(self.runs),
            "trials": len(self.runs[0].mse),
            "final_mse": _number(self.final_mse),
            "final_range": [_number(x) for x in self.final_range],
            "first_mse": _number(self.first_mse),
            "trials_to_converge": self.trials_to_converge,
            "stops": self.stops,
            "outcome": str(self.outcome),
            "outcomes": [str(o) for o in self.outcomes],
            "predicted": self.prediction.code,
            "right": self.right,
            "delay": c.delay,
            "mass_factor": c.mass_factor,
        }
        if self.true_model is not None:
            out["true_model"] = {"code": self.true_model.code, "rho": self.true_model.rho,
                                 "right": all(self.true_model.right(o) for o in self.outcomes)}  # fmt: skip
        return out


@dataclass(frozen=True, eq=False)
class RobustnessResult:
    """All runs of a study, their predictions, and the table's rows.

    Attributes
    ----------
    scenario : Scenario
    conditions : tuple of Condition
    runs : tuple of StudyRun
    predictions : tuple of Prediction
    wall_time, cpu_time : float
        Of the whole study, s (CPU: the workers' plus this process's).
    jobs : int
        Processes used.
    load_average : float
        The machine's 1-minute load average at the end (a shared machine's timings are not figures).
    """

    scenario: Scenario
    conditions: tuple[Condition, ...]
    runs: tuple[StudyRun, ...]
    predictions: tuple[Prediction, ...]
    wall_time: float = math.nan
    cpu_time: float = math.nan
    jobs: int = 1
    load_average: float = math.nan
    _rows: list[StudyRow] = field(default_factory=list, init=False, repr=False)

    def condition(self, name: str) -> Condition:
        """The condition named ``name`` (a ValidationError lists the known ones)."""
        for c in self.conditions:
            if c.name == name:
                return c
        raise ValidationError("condition", name, "one of " + ", ".join(repr(c.name) for c in self.conditions))

    def prediction(self, controller: StudyController, model: str = "controller") -> Prediction | None:
        """The prediction for ``controller`` on ``model`` (``"controller"`` or a condition's name)."""
        return next((p for p in self.predictions if p.controller == controller and p.model == model), None)

    @property
    def rows(self) -> list[StudyRow]:
        """One :class:`StudyRow` per condition and controller, in the order of the conditions."""
        if not self._rows:
            for c in self.conditions:
                for ctl in c.controllers:
                    runs = tuple(r for r in self.runs if r.condition == c.name and r.controller == ctl)
                    pred = self.prediction(ctl)
                    if runs and pred is not None:
                        self._rows.append(StudyRow(c, ctl, runs, pred, self.prediction(ctl, c.name)))
        return self._rows

    def row(self, condition: str, controller: StudyController | str) -> StudyRow:
        """The row of ``condition`` under ``controller``."""
        ctl = toml.choice(StudyController)("controller", controller)
        for r in self.rows:
            if r.condition.name == condition and r.controller == ctl:
                return r
        raise ValidationError("row", (condition, str(ctl)), "a condition and a controller of the study")

    def delay_floor(self, delay: int) -> float:
        """:func:`delay_floor` of the scenario's reference, rad^2."""
        return delay_floor(_reference(self.scenario), delay)

    def to_dict(self) -> dict[str, Any]:
        """Everything as plain data: ``robustness.json`` (:meth:`from_dict` reads the runs back)."""
        delays = sorted({c.delay for c in self.conditions})
        return {
            "version": __version__, "scenario": self.scenario.to_dict(),
            "conditions": [_condition_dict(c) for c in self.conditions],
            "rows": [r.to_dict() for r in self.rows], "runs": [r.to_dict() for r in self.runs],
            "predictions": [p.to_dict() for p in self.predictions],
            "delay_floor": {str(d): self.delay_floor(d) for d in delays},
            "wall_s": self.wall_time, "cpu_s": self.cpu_time, "jobs": self.jobs, "load_average": self.load_average,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RobustnessResult:
        """Read ``robustness.json`` back (the conditions, the runs, the predictions, the timings)."""
        sc = Scenario.from_dict(data["scenario"])
        return cls(
            scenario=sc, conditions=tuple(_condition_from(c) for c in data["conditions"]),
            runs=tuple(StudyRun.from_dict(r, float(sc.noise[0]) ** 2) for r in data["runs"]),
            predictions=tuple(Prediction.from_dict(p) for p in data["predictions"]),
            wall_time=float(data["wall_s"]), cpu_time=float(data["cpu_s"]), jobs=int(data["jobs"]),
            load_average=float(data["load_average"]),
        )  # fmt: skip

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RobustnessResult:
        """Read a ``robustness.json``."""
        from tractionlab.core.files import read_input

        return cls.from_dict(json.loads(read_input(path, field="robustness.json")))

    def write(self, out: str | os.PathLike[str]) -> list[Path]:
        """Write ``robustness.json``, ``robustness.md`` and the two figures into ``out`` (each atomically)."""
        folder = check_output_folder(out, field="out")
        folder.mkdir(parents=True, exist_ok=True)
        data = self.to_dict()
        paths = [write_text_atomic(folder / "robustness.json", json.dumps(data, indent=1, allow_nan=False) + "\n")]
        figures = {"mse": "robustness_mse.png", "boundary": "robustness_boundary.png"}
        paths.append(plot_mse(self, folder / figures["mse"]))
        boundary = plot_boundary(self, folder / figures["boundary"])
        if boundary is not None:
            paths.append(boundary)
        else:
            del figures["boundary"]
        paths.insert(1, write_text_atomic(folder / "robustness.md", render_robustness(data, figures)))
        return paths


def _condition_dict(c: Condition) -> dict[str, Any]:
    return {
        "name": c.name,
        "description": c.description,
        "group": str(c.group),
        "plant_toml": None if c.plant is None else tomli_w.dumps(c.plant.to_dict()),
        "mass_factor": c.mass_factor,
        "spasm": c.spasm,
        "spasm_start": c.spasm_start,
        "spasm_duration": c.spasm_duration,
        "controllers": [str(x) for x in c.controllers],
        "seeds": c.seeds,
        "trials": c.trials,
    }


def _condition_from(d: Mapping[str, Any]) -> Condition:
    from tractionlab.model.mujoco.params import plant_parameters_from_dict

    plant = None if d["plant_toml"] is None else plant_parameters_from_dict(tomllib.loads(d["plant_toml"]))
    return Condition(
        d["name"], d["description"], ConditionGroup(d["group"]), plant, float(d["mass_factor"]), float(d["spasm"]),
        float(d["spasm_start"]), float(d["spasm_duration"]), tuple(StudyController(x) for x in d["controllers"]),
        int(d["seeds"]), None if d["trials"] is None else int(d["trials"]),
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # files only: no window is ever opened by the library
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    plt = _pyplot()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _semilogy(ax: Any, mse: Sequence[float], **style: Any) -> None:
    y = np.asarray(mse, dtype=float)
    ax.semilogy(np.arange(1, y.shape[0] + 1), np.where(np.isfinite(y), y, np.nan), **style)


def plot_mse(result: RobustnessResult, path: str | os.PathLike[str]) -> Path:
    """MSE over the trials per condition (the table's), one panel per controller; a stop is a cross.

    MSE above 10 rad^2 (a leg far beyond its range: an unstable loop) are off the chart.
    """
    plt = _pyplot()
    table = [c for c in result.conditions if c.group != ConditionGroup.BOUNDARY]
    ctls = [c for c in TABLE_CONTROLLERS if any(c in cond.controllers for cond in table)] or list(TABLE_CONTROLLERS)
    fig, axes = plt.subplots(1, len(ctls), figsize=(4.2 * len(ctls), 4.4), sharey=True, squeeze=False)
    colors = plt.get_cmap("tab20").colors
    for ax, ctl in zip(axes[0], ctls, strict=True):
        for i, cond in enumerate(table):
            runs = [r for r in result.runs if r.condition == cond.name and r.controller == ctl]
            if not runs:
                continue
            style = {"color": colors[i % 20], "linestyle": ("-", "--", ":")[i // 20 % 3], "lw": 1.2}
            _semilogy(ax, runs[0].mse, label=cond.name, marker="x" if runs[0].stops else ".", **style)
        ax.set_title(str(ctl).replace("_", " "))
        ax.set_xlabel("trial")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylim(top=10.0)  # above: the leg far beyond its range (an unstable loop), off the chart
    axes[0][0].set_ylabel("true MSE of gamma (rad$^2$)")
    axes[0][-1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    seed = result.scenario.seed
    fig.suptitle(f"The learning controllers on the MuJoCo plant, one non-ideality at a time (seed {seed})")
    return _save(fig, Path(path))


def _is_delay(c: Condition) -> bool:
    return c.group == ConditionGroup.BOUNDARY and c.name.startswith("boundary delay")


def _boundary_delay(ax: Any, result: RobustnessResult) -> list[int]:
    """Final MSE against the delay for the CILC and each remedy; returns the delays shown."""
    delays = sorted({c.delay for c in result.conditions if _is_delay(c)})
    if not delays:
        return []
    for ctl in REMEDIES:
        rows = [r for r in result.rows if r.controller == ctl and _is_delay(r.condition)]
        if not rows:
            continue
        x = [r.condition.delay for r in rows]
        low = [r.final_mse - r.final_range[0] for r in rows]
        high = [r.final_range[1] - r.final_mse for r in rows]
        ax.errorbar(x, [r.final_mse for r in rows], yerr=[low, high], marker="o", capsize=3,
                    label=str(ctl).replace("_", " "))  # fmt: skip
    d = np.arange(1, max(delays) + 1)
    ax.semilogy(d, [result.delay_floor(int(k)) for k in d], "k:", label="the delay's floor")
    trials = max(len(r.mse) for r in result.runs if _is_delay(result.condition(r.condition)))
    ax.set(xlabel="measurement delay (samples of 5 ms)", ylabel=f"true MSE after {trials} trials (rad$^2$)",
           title="The delay")  # fmt: skip
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    return delays


def _boundary_trials(
    ax: Any, result: RobustnessResult, names: Sequence[str], title: str, *, tag_first: bool = False
) -> None:
    for name in names:
        for r in result.runs:
            if r.condition == name and r.seed == result.scenario.seed and r.controller in REMEDIES:
                label = str(r.controller).replace("_", " ")
                if (tag_first or name != names[0]) and not name.endswith("remedies"):
                    label += f" ({name})"
                _semilogy(ax, r.mse, marker="x" if r.stops else ".", label=label)
    ax.set(xlabel="trial", ylabel="true MSE of gamma (rad$^2$)", title=title)
    ax.legend(fontsize=7)


def _boundary_mass(ax: Any, result: RobustnessResult) -> bool:
    rows = [r for r in result.rows if r.condition.group == ConditionGroup.BOUNDARY and r.condition.plant is None]
    if not rows:
        return False
    rows = sorted(rows, key=lambda r: r.condition.mass_factor)
    x = [r.condition.mass_factor for r in rows]
    for name, values in (("first trial", [r.first_mse for r in rows]), ("last trial", [r.final_mse for r in rows])):
        ax.plot(x, values, marker="o", label=f"CILC, MSE of the {name} (median)")
    ax.set(xscale="log", yscale="log", xlabel="the leg's mass over the model's", ylabel="true MSE (rad$^2$)",
           title="The leg's mass (rigid plant)")  # fmt: skip
    ax.set_xticks(x, [f"{f:g}" for f in x])
    ax.minorticks_off()
    rho = [(r.true_model or r.prediction).rho for r in rows]
    if any(p is not None for p in rho):
        twin = ax.twinx()
        twin.plot(x, [np.nan if p is None else p for p in rho], "k--", marker="s", ms=3)
        twin.set_ylabel("eq. (19) rho on the true leg (dashed)")
    ax.legend(fontsize=7, loc="upper left")
    return True


def plot_boundary(result: RobustnessResult, path: str | os.PathLike[str]) -> Path | None:
    """The boundary: the delay, the MSE over trials at the largest delay, the resonance, the mass (None without)."""
    plt = _pyplot()
    if not any(c.group == ConditionGroup.BOUNDARY for c in result.conditions):
        return None
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), constrained_layout=True)
    delays = _boundary_delay(axes[0][0], result)
    if delays:
        d = 4 if 4 in delays else delays[-1]
        names = [f"boundary delay {d}", f"boundary delay {d} remedies"]
        _boundary_trials(axes[0][1], result, names, f"Delay of {d} samples: the trials")
    names = [c.name for c in result.conditions if c.group == ConditionGroup.BOUNDARY and not _is_delay(c)
             and c.plant is not None]  # fmt: skip
    if names:
        shown = ["drum realistic", *names] if any("resonance" in n for n in names) else names
        _boundary_trials(axes[1][0], result, shown, "The winch resonance; the realistic plant over 20 trials",
                         tag_first=True)  # fmt: skip
    _boundary_mass(axes[1][1], result)
    for ax in axes.flat:
        if not ax.has_data():
            ax.set_axis_off()
    return _save(fig, Path(path))
