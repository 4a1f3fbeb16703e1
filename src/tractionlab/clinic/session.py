"""A prescribed therapy session: check the plan before anything moves, then simulate it.

:func:`check_prescription` judges the whole plan of a :class:`~tractionlab.clinic.prescription.Prescription`
(range of motion, velocity and acceleration between the samples too, tension feasibility along
the trajectory with the traction profile, traction rate, sensor noise against the supervisor's
thresholds and noise bounds, a dry run of the first trial on the model with the prescription's
noise, and the convergence verdict of the CILC, eq. 19) and returns a :class:`CheckReport`.

:func:`run_session` simulates the session and returns a :class:`SessionRecord`
(:meth:`SessionRecord.write` puts it in a folder). Its loop is the engine of
:mod:`tractionlab.sim.engine` with the blocks :class:`SessionSensors`, :class:`SessionMotion`,
:class:`SessionCommand`, the supervisor (:class:`~tractionlab.control.safety.SupervisorBlock`),
ideal actuators and :class:`SpasmPlant`, run under a
:class:`~tractionlab.sim.engine.SupervisedHorizon`; plant, controllers and supervisor stay
apart. Faults enter at the site their kind names (:data:`FAULT_INJECTORS`). Per control period ``k``::

    sensors (true state + bounded noise, faults injected here)
      -> CILC (eq. 17, feedback eq. 50): torque u(k) = u_f(k) + u_b(k)
      -> traction demand: the prescription's profile F(k) is the traction on the spine; the cables
         are asked for F(k) + leg_axial_load at the measured pose (tractionlab.sim.traction, as its
         traction loop does): the leg's own load along its axis comes first
      -> tension distribution (Robot.tensions at the measured pose)
      -> supervisor (tractionlab.control.safety): checks, and the tensions the actuators get
      -> actuators (ideal) -> plant (LegPlant, RK4) with the torque -J^T tau at the true pose

The supervisor's ``traction_max`` (the prescription's ``traction.max_n``) limits the **cable
traction at the brace** (what the load cell measures): the spine gets that less the leg's load,
so the limit on the cable traction bounds the spine's too, without trusting a leg model in the
loop. :func:`check_prescription` judges the same cable traction (spine demand + leg load). Before
every trial the device holds the leg at the plan's start pose with the leg's load taken up and
no traction on the spine (``u = G``, cable traction = leg load): the supervisor starts from that
traction, and the check differences the profile from it.

The sample at the end of the horizon, ``e(N)``, goes through the supervisor's checks like every
other (with the last applied tensions as the command): a violation there is a protective stop
and the trial does not learn.

Nothing reaches the plant around the supervisor. A trial that ends in a protective stop never
updates the learned feedforward; the session then ends, unless ``reset_after_stop`` asks for an
explicit reset (logged) and the next trial starts from the memory before the faulty trial.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tractionlab.clinic.prescription import Prescription, SampledTrajectory
from tractionlab.control.convergence import ConvergenceReport, analyze_convergence
from tractionlab.control.ilc import CILC, LearningMemory
from tractionlab.control.safety import (
    Command,
    Measurement,
    Mode,
    Request,
    SafetyEvent,
    SafetyLimits,
    SupervisorBlock,
    SupervisorOutput,
    SupervisorState,
)
from tractionlab.core import validation as v
from tractionlab.core.blocks import Clock, SimulatedClock, Tick
from tractionlab.core.files import atomic_open, write_npz_atomic, write_toml_atomic
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import LegPlant, leg_axial_load
from tractionlab.model.mujoco.plant import MujocoPlant, import_mujoco
from tractionlab.model.robot import Robot
from tractionlab.model.systems import Reference, robot_system
from tractionlab.sim.blocks import CableOutput, CablePlant, CableState, IdealActuators, LearningBlock, LearningState
from tractionlab.sim.engine import Decision, Engine, LoopState, Period, SupervisedHorizon, run_horizon
from tractionlab.sim.mujoco_blocks import MujocoCablePlant

__all__ = [
    "FAULT_INJECTORS",
    "FAULT_KINDS",
    "PLOT_FILES",
    "RECORD_FILES",
    "CheckItem",
    "CheckReport",
    "Fault",
    "FaultInjector",
    "FaultKind",
    "FaultSite",
    "LiveHooks",
    "PreparedSession",
    "RequestHook",
    "SampleHook",
    "SensorNoise",
    "SessionCommand",
    "SessionControl",
    "SessionDemand",
    "SessionMotion",
    "SessionRecord",
    "SessionSensorState",
    "SessionSensors",
    "SpasmPlant",
    "TrialFaults",
    "TrialLog",
    "TrialRecord",
    "check_prescription",
    "check_record_folder",
    "fault_injector",
    "prepare_session",
    "run_session",
    "session_plant",
]


class FaultKind(StrEnum):
    """The faults :func:`run_session` can inject, each named after the supervisor event it should cause.

    Where each enters the loop and its default magnitude: :data:`FAULT_INJECTORS`.
    """

    NON_FINITE = "non_finite"
    STALE = "stale"
    OUT_OF_RANGE = "out_of_range"
    JUMP = "jump"
    LENGTH_MISMATCH = "length_mismatch"
    TENSION = "tension"
    TRACTION = "traction"
    TRACTION_RATE = "traction_rate"
    VELOCITY = "velocity"
    ACCELERATION = "acceleration"
    SIDE_BENDING = "side_bending"
    TRACKING_ERROR = "tracking_error"


class FaultSite(StrEnum):
    """Where a fault enters the loop of :func:`run_session`."""

    SENSORS = "sensors"  # what the sensors report
    TORQUE = "torque"  # the motion controller's torque command
    DEMAND = "demand"  # the spine traction demanded of the tension distribution
    TENSIONS = "tensions"  # the tensions the distribution commands
    LEG = "leg"  # a torque on the leg itself (a spasm)


class _Reading(NamedTuple):
    """A sensor sample before its time stamp: what the sensor faults change."""

    gamma: float
    gamma_dot: float
    lengths: np.ndarray
    traction: float


@dataclass(frozen=True)
class FaultInjector:
    """How one kind of fault enters the loop.

    Parameters
    ----------
    site : FaultSite
        Where it enters.
    default : float
        Its default magnitude (the unit of the quantity it changes; see ``description``).
    description : str
        What it does, for a person.
    inject : callable
        ``inject(value, magnitude, elapsed) -> value``: the quantity at ``site`` with the fault,
        ``elapsed`` seconds after its onset (a :class:`_Reading` for the sensors). ``stale`` leaves
        the reading as it is: the sensors then repeat their last sample (:class:`SessionSensors`).
    """

    site: FaultSite
    default: float
    description: str
    inject: Callable[[Any, float, float], Any]


_SPASM = "a spasm: a torque on the leg rising at this many N m/s (+ pushes gamma up)"

#: Every fault kind and its injector (an explicit mapping; :class:`Fault` refuses other kinds).
FAULT_INJECTORS: dict[FaultKind, FaultInjector] = {
    FaultKind.NON_FINITE: FaultInjector(
        FaultSite.SENSORS, math.nan, "the side-bending sensor reads NaN", lambda r, m, s: r._replace(gamma=m)
    ),
    FaultKind.STALE: FaultInjector(
        FaultSite.SENSORS, 0.0, "the sensor sample stops updating (time stamp and values frozen)", lambda r, m, s: r
    ),
    FaultKind.OUT_OF_RANGE: FaultInjector(
        FaultSite.SENSORS,
        -500.0,
        "the load cell reads this many newtons (a cable cannot push)",
        lambda r, m, s: r._replace(traction=m),
    ),
    FaultKind.JUMP: FaultInjector(
        FaultSite.SENSORS,
        deg(4.0),
        "the side-bending sensor jumps by this many radians",
        lambda r, m, s: r._replace(gamma=r.gamma + m),
    ),
    FaultKind.LENGTH_MISMATCH: FaultInjector(
        FaultSite.SENSORS,
        0.010,
        "cable 2's length sensor is off by this many metres (slack cable)",
        lambda r, m, s: r._replace(lengths=r.lengths + np.array([0.0, m])),
    ),
    FaultKind.TENSION: FaultInjector(
        FaultSite.TENSIONS,
        2000.0,
        "the tension distribution adds this many newtons to cable 1's command",
        lambda tau, m, s: tau + np.array([m, 0.0]),
    ),
    FaultKind.TRACTION: FaultInjector(
        FaultSite.DEMAND,
        60.0,
        "the traction demand drifts up at this many N/s (a faulty force controller)",
        lambda f, m, s: f + m * s,
    ),
    FaultKind.TRACTION_RATE: FaultInjector(
        FaultSite.DEMAND, 40.0, "the traction demand steps up by this many newtons", lambda f, m, s: f + m
    ),
    FaultKind.VELOCITY: FaultInjector(FaultSite.LEG, 150.0, _SPASM, lambda u, m, s: u + m * s),
    FaultKind.ACCELERATION: FaultInjector(
        FaultSite.TORQUE, 60.0, "the controller's torque command steps by this many N m", lambda u, m, s: u + m
    ),
    FaultKind.SIDE_BENDING: FaultInjector(FaultSite.LEG, 20.0, _SPASM, lambda u, m, s: u + m * s),
    FaultKind.TRACKING_ERROR: FaultInjector(FaultSite.LEG, 20.0, _SPASM, lambda u, m, s: u + m * s),
}

#: Faults :func:`run_session` can inject: kind -> (default magnitude, what it does) (from :data:`FAULT_INJECTORS`).
FAULT_KINDS: dict[str, tuple[float, str]] = {k: (f.default, f.description) for k, f in FAULT_INJECTORS.items()}


def fault_injector(kind: Any) -> FaultInjector:
    """The injector of ``kind``; a ValidationError that lists the known kinds for any other."""
    try:
        return FAULT_INJECTORS[FaultKind(kind)]
    except (ValueError, TypeError):
        raise ValidationError("fault.kind", kind, f"one of {sorted(FAULT_INJECTORS)}") from None


@dataclass(frozen=True)
class Fault:
    """A fault injected into a simulated session (for fault-injection tests and drills).

    Parameters
    ----------
    kind : FaultKind or str
        One of :class:`FaultKind` (:data:`FAULT_INJECTORS` says where it enters the loop).
    trial : int
        The trial it happens in, 0-based.
    time : float
        Onset, s from the start of that trial.
    magnitude : float or None
        None takes the default of :data:`FAULT_INJECTORS`.
    """

    kind: FaultKind
    trial: int
    time: float
    magnitude: float | None = None

    def __post_init__(self) -> None:
        fault_injector(self.kind)
        object.__setattr__(self, "kind", FaultKind(self.kind))
        v.integer("fault.trial", self.trial, minimum=0)
        object.__setattr__(self, "time", v.nonnegative("fault.time", self.time))
        if self.magnitude is not None:
            object.__setattr__(self, "magnitude", v.real("fault.magnitude", self.magnitude))

    @property
    def value(self) -> float:
        """The magnitude in use."""
        return FAULT_INJECTORS[self.kind].default if self.magnitude is None else float(self.magnitude)

    @property
    def injector(self) -> FaultInjector:
        """Where and how it enters the loop."""
        return FAULT_INJECTORS[self.kind]


@dataclass(frozen=True)
class SensorNoise:
    """Bounds of the uniform sensor noise of the simulated session (fresh in every trial).

    Parameters
    ----------
    gamma : float
        rad (the prescription's ``simulation.gamma_noise_deg``).
    gamma_dot : float
        rad/s; default 0.05 deg/s.
    length : float
        m; default 0.1 mm.
    traction : float
        N (load cell); default 1 N.
    """

    gamma: float
    gamma_dot: float = deg(0.05)
    length: float = 1e-4
    traction: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gamma", "gamma_dot", "length", "traction"):
            object.__setattr__(self, name, v.nonnegative(f"noise.{name}", getattr(self, name)))


# ---------------------------------------------------------------------------- the check
@dataclass(frozen=True)
class CheckItem:
    """One line of a :class:`CheckReport`.

    Attributes
    ----------
    name : str
        What was checked.
    ok : bool
        Whether it passed.
    value : float
        The plan's worst value (in the unit shown).
    limit : float
        The limit it was held against.
    unit : str
        Unit of ``value`` and ``limit`` (degrees for angles, as a person reads them).
    detail : str
        Where, or what to do about it.
    """

    name: str
    ok: bool
    value: float
    limit: float
    unit: str
    detail: str = ""


@dataclass(frozen=True)
class CheckReport:
    """Feasibility of a whole prescription, before anything moves.

    Attributes
    ----------
    items : tuple of CheckItem
    rho : float
        The largest ``||I - L(k) C B||`` of eq. (19) along the trajectory and a band around it
        (:func:`tractionlab.analyze_convergence` on the Euler model, eq. 48).
    converges : bool
        The analysis' verdict is "converges" (monotonically or after a transient growth).
    source : str
        The prescription's file.
    """

    items: tuple[CheckItem, ...]
    rho: float
    converges: bool
    source: str = ""

    @property
    def ok(self) -> bool:
        """True when every item passed: the plan may run."""
        return all(item.ok for item in self.items)

    def text(self) -> str:
        """The report as lines for a terminal."""
        rows = [f"prescription {self.source or '(in memory)'}"]
        for it in self.items:
            mark = "ok  " if it.ok else "FAIL"
            rows.append(
                f"  {mark} {it.name:<26} {it.value:>10.4g} {it.unit:<7} (limit {it.limit:.4g})"
                + (f"  {it.detail}" if it.detail else "")
            )
        rows.append(f"verdict: {'feasible: the plan may run' if self.ok else 'NOT feasible: fix the prescription'}")
        return "\n".join(rows)


def _noise(p: Prescription) -> SensorNoise:
    """The sensor noise of the prescription's simulation."""
    return SensorNoise(gamma=p.simulation.gamma_noise)


def check_prescription(prescription: Prescription) -> CheckReport:
    """Judge a prescription's plan before anything moves (see the module docstring).

    Tensions are judged along the desired trajectory: the torque the nominal model needs,
    ``u_d = I gamma_ddot_d + G(gamma_d, alpha) + T_d(t, gamma_dot_d)`` (eq. 11), with the
    traction profile's demand, through :meth:`Robot.tensions`. The range of motion, velocity
    and acceleration are judged between the samples too (the trajectory's own derivatives on a
    grid :data:`CHECK_SUBSTEPS` times finer). The simulated sensor noise is held against the
    supervisor's noise bounds and the cable-length cross-check, and the first trial is run on
    the model with the prescription's noise (what :func:`run_session` runs first): its item
    reports the largest measured tracking error, the supervisor's margins and any stop.
    """
    p = prescription
    if not isinstance(p, Prescription):
        raise ValidationError("prescription", p, "a tractionlab Prescription")
    supervisor = p.supervisor()  # validates the safety limits together
    ref = p.reference()
    items = _motion_items(p, ref) + _force_items(p, ref, supervisor.limits) + _noise_items(p, supervisor.limits)
    items.append(_dry_run(p))
    analysis = _convergence(p, ref)
    items.append(
        CheckItem(
            "CILC convergence rho", analysis.condition_19 and analysis.code in ("monotonic", "transient"),
            analysis.rho_band_max, 1.0, "", f"eq. (19) and the lifted map: {analysis.verdict}",
        )
    )  # fmt: skip
    converges = analysis.code in ("monotonic", "transient")
    return CheckReport(items=tuple(items), rho=analysis.rho_band_max, converges=converges, source=p.source)


def _motion_items(p: Prescription, ref: Any) -> list[CheckItem]:
    """Range of motion, extension, velocity and acceleration (with the noise the supervisor sees)."""
    lim, dt = p.limits, p.session.dt
    fine = p.motion.reference(dt / CHECK_SUBSTEPS * np.arange(p.session.n_steps * CHECK_SUBSTEPS + 1))
    items: list[CheckItem] = []
    worst = float(np.max(np.abs(fine.gamma)))
    k = int(np.argmax(np.abs(fine.gamma)))
    items.append(
        CheckItem(
            "range of motion", worst <= lim.side_bending, to_deg(worst), to_deg(lim.side_bending), "deg",
            f"largest |gamma_d| at t = {fine.t[k]:.3g} s",
        )
    )  # fmt: skip
    items.append(CheckItem("extension", p.alpha <= lim.extension, to_deg(p.alpha), to_deg(lim.extension), "deg"))
    vmax = float(np.max(np.abs(fine.gamma_dot)))
    items.append(
        CheckItem(
            "velocity", vmax <= lim.velocity, to_deg(vmax), to_deg(lim.velocity), "deg/s",
            _between(vmax, float(np.max(np.abs(ref.gamma_dot))), fine.t[int(np.argmax(np.abs(fine.gamma_dot)))]),
        )
    )  # fmt: skip
    # The leg is at rest before the trial: a plan that starts moving, or whose velocity jumps
    # (a CSV trajectory that ends early), asks for that step in one period.
    steps = np.abs(np.diff(np.concatenate([[0.0], ref.gamma_dot]))) / dt
    amax = float(max(np.max(np.abs(fine.gamma_ddot)), np.max(steps)))
    k_a = int(np.argmax(steps))
    k_f = int(np.argmax(np.abs(fine.gamma_ddot)))
    items.append(
        CheckItem(
            "acceleration", amax <= lim.acceleration, to_deg(amax), to_deg(lim.acceleration), "deg/s^2",
            _between(amax, float(np.max(np.abs(ref.gamma_ddot))), fine.t[k_f])
            if amax <= lim.acceleration or steps[k_a] < amax else
            f"a velocity step of {to_deg(float(steps[k_a] * dt)):.3g} deg/s at t = {max(ref.t[k_a] - dt, 0.0):.3g} s "
            "(the leg starts at rest: fade in or start at rest)",
        )
    )  # fmt: skip
    noise = _noise(p)
    seen = amax + 2.0 * noise.gamma_dot / dt
    items.append(
        CheckItem(
            "acceleration with noise", seen <= lim.acceleration, to_deg(seen), to_deg(lim.acceleration), "deg/s^2",
            "planned acceleration plus the velocity noise the supervisor's estimate sees",
        )
    )  # fmt: skip
    return items


#: How much finer than the control grid :func:`check_prescription` evaluates the trajectory.
CHECK_SUBSTEPS = 16


def _between(worst: float, on_grid: float, t: float) -> str:
    """A note when the largest value lies between the control samples (more than 1 % above the grid's)."""
    if worst <= on_grid * 1.01 + 1e-12:
        return ""
    return f"between the control samples, at t = {t:.4g} s (the samples alone show {to_deg(on_grid):.4g})"


def _noise_items(p: Prescription, limits: SafetyLimits) -> list[CheckItem]:
    """The simulated sensor noise against the supervisor's noise bounds and its cable-length cross-check."""
    noise, robot = _noise(p), p.robot
    ratio = max(noise.gamma / limits.gamma_noise, noise.gamma_dot / limits.velocity_noise,
                noise.length / limits.length_noise)  # fmt: skip
    grid = np.linspace(-limits.side_bending, limits.side_bending, 201)
    arm = float(np.max(np.abs(robot.jacobian(grid))))
    residual = arm * noise.gamma + noise.length  # |L_m - L(gamma_m)| <= |J| n_gamma + n_L
    return [
        CheckItem(
            "sensor noise", ratio <= 1.0, ratio, 1.0, "x bound",
            f"gamma {to_deg(noise.gamma):.3g} deg, rate {to_deg(noise.gamma_dot):.3g} deg/s, lengths "
            f"{noise.length * 1e3:.3g} mm against the supervisor's bounds {to_deg(limits.gamma_noise):.3g} deg, "
            f"{to_deg(limits.velocity_noise):.3g} deg/s, {limits.length_noise * 1e3:.3g} mm (the velocity check's "
            "tolerance)",
        ),
        CheckItem(
            "length cross-check noise", residual <= limits.length_tolerance, residual * 1e3,
            limits.length_tolerance * 1e3, "mm",
            f"the pose noise moves the cable lengths by up to {arm * noise.gamma * 1e3:.3g} mm (moment arm "
            f"{arm:.3g} m) plus the encoders' {noise.length * 1e3:.3g} mm",
        ),
    ]  # fmt: skip


def _dry_run(p: Prescription) -> CheckItem:
    """The first trial on the model with the prescription's noise: largest measured tracking error, margins, stop."""
    s = prepare_session(p, (), 1, None, None)  # the dry run is part of the check: it has no report of its own
    state = s.supervisor.init_state(traction=s.pre_traction)
    record = _trial(s, 0, s.memory, state, 0.0)[0]
    lim, dt = s.supervisor.supervisor.limits, p.session.dt
    end = record.y.shape[0] if record.stop_index is None else record.stop_index + 1
    y = record.y[:end]
    e = record.gamma_d[:end] - y[:, 0]
    worst = float(np.nanmax(np.abs(e))) if np.any(np.isfinite(e)) else math.inf
    if record.stopped:
        first = record.events[0]
        at = float(record.t[record.stop_index])
        detail = f"STOP at t = {at:.3f} s ({first.kind}: {first.message}): the plan would stop in trial 1"
    else:
        accel = float(np.max(np.abs(np.diff(y[:, 1])))) / dt
        jump = float(np.max(np.abs(np.diff(y[:, 0]))))
        detail = (
            f"no stop; margins: acceleration estimate {to_deg(accel):.3g} of {to_deg(lim.acceleration):.3g} deg/s^2, "
            f"change per period {to_deg(jump):.3g} of {to_deg(lim.jump):.3g} deg"
        )
    ok = not record.stopped and worst <= lim.tracking_error
    return CheckItem("dry run of trial 1", ok, to_deg(worst), to_deg(lim.tracking_error), "deg", detail)


def _force_items(p: Prescription, ref: Any, limits: SafetyLimits) -> list[CheckItem]:
    """Tensions along the plan, traction (with the load cell's noise), traction rate, stop ramp-down rate."""
    robot, dt, noise = p.robot, p.session.dt, _noise(p)
    torque = (
        robot.inertia * ref.gamma_ddot
        + robot.gravity_torque(ref.gamma, p.alpha)
        + p.simulation.disturbance.torque(ref.t, ref.gamma_dot)
    )
    # The profile is the spine's traction; the cables also carry the leg's own axial load.
    force = p.traction_profile() + leg_axial_load(robot, ref.gamma, p.alpha, ref.gamma_dot)
    dist = robot.tensions(torque, force, ref.gamma, p.alpha)
    torque_ok = bool(np.all(dist.torque_feasible))
    floor_only = dist.feasible | (dist.torque_feasible & (force < dist.traction_range[..., 0]))
    bad = np.flatnonzero(~floor_only)
    floor = int(np.count_nonzero(~dist.feasible))
    detail = (
        f"torque feasible everywhere; demand below the traction floor at {floor} of {force.size} samples"
        if bad.size == 0
        else f"first infeasible at t = {ref.t[bad[0]]:.3g} s ({dist.binding[bad[0]]})"
    )
    achieved = float(np.max(dist.traction))
    items = [
        CheckItem(
            "tensions along the plan", bool(torque_ok and bad.size == 0),
            float(np.max(dist.tensions)), robot.tension_max, "N", detail,
        ),
        CheckItem(
            "traction", achieved + noise.traction <= p.traction.maximum * (1 + 1e-9), achieved, p.traction.maximum,
            "N", f"plus the load cell's noise ({noise.traction:g} N) must stay below the maximum; floor "
            f"{float(np.min(dist.traction_range[..., 0])):.3g} N with both cables at tension_min",
        ),
    ]  # fmt: skip
    # From the pre-trial hold (leg load taken up, no spine traction), with the supervisor's own
    # test: within traction_step of a reference that moves at most rate * dt per period.
    start = pre_trial_traction(p)
    series = np.concatenate([[start], dist.traction])
    rate = float(np.max(np.abs(np.diff(series)))) / dt
    ahead, k_r = _rate_excess(series, p.traction.rate_max * dt)
    step = limits.traction_step
    ramp_rate = p.traction.maximum / limits.stop_ramp
    return [
        *items,
        CheckItem(
            "traction rate", ahead <= step + 1e-9 * max(1.0, p.traction.maximum), rate, p.traction.rate_max, "N/s",
            f"from the pre-trial {start:.4g} N: at most {ahead:.3g} N from the supervisor's rate-limited reference "
            f"(tolerance {step:g} N)" + ("" if ahead <= step else f", exceeded at t = {max(k_r - 1, 0) * dt:.3g} s"),
        ),
        CheckItem(
            "stop ramp-down rate", ramp_rate <= p.traction.rate_max * (1 + 1e-9), ramp_rate, p.traction.rate_max,
            "N/s", f"max traction over stop_ramp_s = {limits.stop_ramp:g} s",
        ),
    ]  # fmt: skip


def pre_trial_traction(prescription: Prescription) -> float:
    """Cable traction of the pre-trial hold, N: the leg at the plan's start pose, ``u = G``, the
    cables carrying the leg's own axial load and no traction on the spine."""
    p = prescription
    g0 = float(p.reference().gamma[0])
    return float(_pre_trial(p, g0).traction)


def _pre_trial(p: Prescription, g0: float) -> Any:
    """The tension distribution of the pre-trial hold at ``g0``: ``u = G``, the leg's axial load."""
    robot = p.robot
    return robot.tensions(float(robot.gravity_torque(g0, p.alpha)), float(leg_axial_load(robot, g0, p.alpha)), g0)


def _rate_excess(traction: np.ndarray, max_step: float) -> tuple[float, int]:
    """Largest ``|F - F_ref|`` and its index, ``F_ref`` following ``F`` by at most ``max_step`` a
    sample from ``F[0]`` (the supervisor's traction-rate test, :class:`tractionlab.SafetyLimits`)."""
    ref = float(traction[0])
    worst, where = 0.0, 0
    for k in range(1, traction.size):
        f = float(traction[k])
        ref += min(max(f - ref, -max_step), max_step)
        if abs(f - ref) > worst:
            worst, where = abs(f - ref), k
    return worst, where


def _convergence(p: Prescription, ref: Any) -> ConvergenceReport:
    """:func:`tractionlab.analyze_convergence` of the session's CILC on the Euler model (eq. 48)
    along the prescribed trajectory."""
    model = robot_system(p.robot, alpha=p.alpha, dt=p.session.dt, disturbance=p.simulation.disturbance)
    reference = Reference.from_array(np.stack([ref.gamma, ref.gamma_dot], axis=-1), p.session.dt)
    band = np.array([max(p.simulation.initial_error, 1e-3), 0.02])
    return analyze_convergence(model, _controller(p), reference, band=band, seed=p.simulation.seed)


# ---------------------------------------------------------------------------- the run
@dataclass(frozen=True)
class TrialRecord:
    """One simulated trial. Arrays are time-leading; ``n`` is the number of periods run.

    Attributes
    ----------
    index : int
        0-based trial number.
    t : numpy.ndarray
        Control times from the trial's start, s, ``(n + 1,)``.
    x : numpy.ndarray
        True state ``(gamma, gamma_dot)``, ``(n + 1, 2)``.
    y : numpy.ndarray
        Measured ``(gamma, gamma_dot)``, ``(n + 1, 2)`` (NaN where a sensor gave NaN).
    gamma_d : numpy.ndarray
        Desired side bending, rad, ``(n + 1,)`` (held at the last value after the horizon).
    u : numpy.ndarray
        Controller torque ``u_f + u_b``, N m, ``(n,)`` (NaN after a stop: not computed).
    u_b : numpy.ndarray
        Its feedback part, ``(n,)``.
    tensions_command : numpy.ndarray
        Tensions that reached the supervisor, N, ``(n, 2)``.
    tensions : numpy.ndarray
        Tensions the supervisor gave the actuators, N, ``(n, 2)``.
    traction_demand : numpy.ndarray
        The spine traction demanded (the profile, faults included), N, ``(n,)``; the distribution
        is asked for this plus the leg's axial load at the measured pose.
    traction : numpy.ndarray
        Traction the applied tensions give at the true pose, N, ``(n,)``.
    traction_supervisor : numpy.ndarray
        Traction of the applied tensions at the pose the supervisor used, N, ``(n,)``.
    mode : numpy.ndarray
        Supervisor mode after each period (strings), ``(n,)``.
    stop_index : int or None
        Period at which a protective stop started.
    learned : bool
        Whether this trial updated the feedforward.
    mse : float
        Mean squared side-bending error ``gamma_d - gamma`` (true) over the trial's horizon, rad^2
        (NaN if the trial stopped).
    events : tuple of SafetyEvent
        Events logged during the trial.
    """

    index: int
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    gamma_d: np.ndarray
    u: np.ndarray
    u_b: np.ndarray
    tensions_command: np.ndarray
    tensions: np.ndarray
    traction_demand: np.ndarray
    traction: np.ndarray
    traction_supervisor: np.ndarray
    mode: np.ndarray
    stop_index: int | None
    learned: bool
    mse: float
    events: tuple[SafetyEvent, ...]

    @property
    def stopped(self) -> bool:
        """True when the trial ended in a protective stop."""
        return self.stop_index is not None


@dataclass(frozen=True)
class SessionRecord:
    """A simulated session.

    Attributes
    ----------
    prescription : Prescription
    check : CheckReport
    trials : tuple of TrialRecord
        The trials run (fewer than prescribed when a stop ended the session).
    memories : tuple of LearningMemory
        The learning memory before each trial and after the last (``len(trials) + 1``).
    events : tuple of SafetyEvent
        The whole event log, in session time (trial ``i`` starts at ``trial_starts[i]``).
    trial_starts : tuple of float
        Session time at which each trial started, s.
    faults : tuple of Fault
        The faults injected.
    trials_requested : int
        How many trials were asked for.
    """

    prescription: Prescription
    check: CheckReport
    trials: tuple[TrialRecord, ...]
    memories: tuple[LearningMemory, ...]
    events: tuple[SafetyEvent, ...]
    trial_starts: tuple[float, ...]
    faults: tuple[Fault, ...] = ()
    trials_requested: int = 0

    @property
    def memory(self) -> LearningMemory:
        """The learning memory at the end of the session."""
        return self.memories[-1]

    @property
    def stopped(self) -> bool:
        """True when any trial ended in a protective stop."""
        return any(tr.stopped for tr in self.trials)

    def summary(self) -> str:
        """One line per trial, for a terminal (errors of a stopped trial: up to the stop)."""
        rows = [f"{'trial':>5} {'RMS error [deg]':>16} {'max |e| [deg]':>14} {'max tension [N]':>16} "
                f"{'max traction [N]':>17}  outcome"]  # fmt: skip
        n = self.prescription.session.n_steps
        for tr in self.trials:
            end = n + 1 if tr.stop_index is None else tr.stop_index + 1  # up to the stop: then the leg is held
            e = tr.gamma_d[:end] - tr.x[:end, 0]
            rms = to_deg(math.sqrt(float(np.mean(e**2))))
            outcome = "learned" if tr.learned else "no learning"
            if tr.stopped:
                first = [ev for ev in tr.events if ev.kind not in ("reset",)]
                kinds = ", ".join(sorted({ev.kind for ev in first if ev.time == first[0].time})) if first else "?"
                outcome = f"STOP at t = {tr.t[tr.stop_index]:.3f} s ({kinds}); learning frozen"
            rows.append(
                f"{tr.index + 1:>5} {rms:>16.4f} {to_deg(float(np.nanmax(np.abs(e)))):>14.4f} "
                f"{float(np.max(tr.tensions)):>16.1f} {float(np.max(tr.traction)):>17.1f}  {outcome}"
            )
        planned = self.trials_requested or self.prescription.session.trials
        if len(self.trials) < planned:
            rows.append(f"session ended after {len(self.trials)} of {planned} trials (protective stop; reset required)")
        return "\n".join(rows)

    def write(
        self,
        out: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        extra: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> list[Path]:
        """Write the record to folder ``out``: ``events.csv``, ``trials.npz``, ``memory.npz``, ``summary.toml``.

        The record is written into a fresh sibling folder (``.NAME.partial-*``), each file synced,
        which is then renamed to ``out`` (atomic): at any moment of a crash ``out`` holds either
        nothing new (no folder, or the old record untouched) or the whole new record, never a mix.
        A folder that already holds a record is refused unless ``overwrite``; then the old folder
        is first renamed aside (``.NAME.replaced-*``), the new one renamed into place, and only
        then the old one deleted (its ``summary.toml`` first). A crash between those two renames
        leaves no ``out`` folder, with both complete records in the hidden siblings. A folder
        holding anything but a record's files (:data:`RECORD_FILES`, :data:`PLOT_FILES`) is
        refused. Raises :class:`ValidationError` when the folder is refused or cannot be written.

        ``extra`` maps the names of TOML files that a runtime adds to the record (for example the
        drives' ``device.toml``: timing and bus events) to their tables; they are written first,
        inside the same atomic folder, and belong to the record from then on.

        Returns
        -------
        list of Path
            The files written, ``summary.toml`` (the mark of a whole record) last.
        """
        extra = dict(extra or {})
        for name in extra:
            if not name.endswith(".toml") or Path(name).name != name or name in RECORD_FILES + PLOT_FILES:
                raise ValidationError("extra", name, "the name of a TOML file of its own (NAME.toml, no folder)")
        folder = check_record_folder(out, overwrite=overwrite, also=tuple(extra))
        try:
            folder.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.partial-", dir=folder.parent))
            try:
                os.chmod(tmp, 0o777 & ~_umask())
                names = [write_toml_atomic(tmp / name, dict(table)).name for name, table in extra.items()]
                names += [
                    self._write_events(tmp / "events.csv").name,
                    self._write_trials(tmp / "trials.npz").name,
                    self.memory.save(tmp / "memory.npz").name,
                    write_toml_atomic(tmp / "summary.toml", self._summary_dict()).name,
                ]
                _fsync_folder(tmp)
                _move_into_place(tmp, folder)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        except OSError as err:
            raise ValidationError("out", str(folder), f"a folder that can be written ({err.strerror or err})") from None
        return [folder / name for name in names]

    def _summary_dict(self) -> dict[str, Any]:
        """The contents of ``summary.toml``."""
        p = self.prescription
        return {
            "prescription": p.source,
            "check_ok": self.check.ok,
            "rho": self.check.rho,
            "trials_planned": p.session.trials,
            "trials_run": len(self.trials),
            "stopped": self.stopped,
            "dt_s": p.session.dt,
            "alpha_deg": to_deg(p.alpha),
            "faults": [{"kind": f.kind, "trial": f.trial, "time_s": f.time, "magnitude": f.value} for f in self.faults],
            "trial": [
                {
                    "index": tr.index,
                    "start_s": self.trial_starts[tr.index],
                    "rms_error_deg": to_deg(math.sqrt(tr.mse)) if math.isfinite(tr.mse) else -1.0,
                    "stopped": tr.stopped,
                    "stop_time_s": float(tr.t[tr.stop_index]) if tr.stopped else -1.0,
                    "learned": tr.learned,
                    "max_tension_n": float(np.max(tr.tensions)),
                    "max_traction_n": float(np.max(tr.traction)),
                }
                for tr in self.trials
            ],
        }

    def _write_events(self, path: Path) -> Path:
        """Write the event log as CSV (atomically)."""
        with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["time_s", "kind", "message", "values"])
            for ev in self.events:
                values = {k: (x if math.isfinite(x) else str(x)) for k, x in ev.values.items()}
                w.writerow([f"{ev.time:.6f}", ev.kind, ev.message, json.dumps(values)])
        return path

    def _write_trials(self, path: Path) -> Path:
        """Write every trial's arrays as ``.npz`` (atomically)."""
        arrays: dict[str, np.ndarray] = {}
        for tr in self.trials:
            for name in ("t", "x", "y", "gamma_d", "u", "u_b", "tensions_command", "tensions", "traction_demand",
                         "traction", "mode"):  # fmt: skip
                arrays[f"trial{tr.index}_{name}"] = np.asarray(getattr(tr, name))
        return write_npz_atomic(path, arrays)


#: The files of a record folder, in the order they are written (:meth:`SessionRecord.write`).
RECORD_FILES = ("events.csv", "trials.npz", "memory.npz", "summary.toml")
#: The plots ``tractionlab run`` adds to a record folder after the record.
PLOT_FILES = ("session.png", "session.svg")


def check_record_folder(
    out: str | os.PathLike[str], *, overwrite: bool = False, field: str = "out", also: tuple[str, ...] = ()
) -> Path:
    """Refuse a record folder before anything is simulated: a file, a folder holding a record (unless
    ``overwrite``) or holding files that are not a record's (never replaced: they are someone's).

    Parameters
    ----------
    out : path-like
        The record's folder.
    overwrite : bool
        Accept a folder that holds a record (it will be replaced).
    field : str
        The name the error gives the folder (a flag or a key).
    also : tuple of str
        Names of files a runtime adds to its records (e.g. ``device.toml``), a record's too.

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    ValidationError
        The folder is a file, cannot be read, holds a record (without ``overwrite``) or holds
        files that are not a record's.
    """
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise ValidationError(field, str(folder), "a folder for the record (it is a file)")
    if not folder.is_dir():
        return folder
    try:
        names = sorted(p.name for p in folder.iterdir())
    except OSError as err:
        raise ValidationError(field, str(folder), f"a folder that can be read ({err.strerror or err})") from None
    foreign = [n for n in names if n not in RECORD_FILES + PLOT_FILES + also]
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise ValidationError(field, str(folder), f"a new or empty folder, or a record's (it holds {shown})")
    if names and not overwrite:
        raise ValidationError(field, str(folder), "a folder without a record (it holds one; --force replaces it)")
    return folder


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_folder(folder: Path) -> None:
    """Make a folder's entries durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _move_into_place(tmp: Path, folder: Path) -> None:
    """Rename the complete record ``tmp`` to ``folder`` (an old record renamed aside first, deleted last)."""
    if not folder.exists() or not any(folder.iterdir()):
        os.rename(tmp, folder)  # atomic; onto an empty folder too (POSIX)
        _fsync_folder(folder.parent)
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{folder.name}.replaced-", dir=folder.parent))
    os.rename(folder, aside)  # onto the empty folder just made
    try:
        os.rename(tmp, folder)
    except OSError:
        os.rename(aside, folder)
        raise
    _fsync_folder(folder.parent)
    (aside / "summary.toml").unlink(missing_ok=True)  # a half-deleted old record never looks complete
    shutil.rmtree(aside, ignore_errors=True)


def _controller(p: Prescription) -> CILC:
    """The prescription's CILC (eq. 17, 50)."""
    g = p.gains
    return CILC.paper(p.session.dt, L=g.L, lam=g.lam, L2=g.L2, L3=g.L3, rate=g.rate)


# ---------------------------------------------------------------------------- the loop's blocks
@dataclass(frozen=True)
class TrialFaults:
    """The faults of one trial, and how they change the loop at a time ``t`` of the trial.

    A fault acts from its onset (``t >= time``, to 1e-12 s) to the end of the trial. At the
    sensors every active fault acts, in the order given; at the other sites the first active
    fault of each kind acts, the kinds in the order of :class:`FaultKind`.

    Parameters
    ----------
    faults : tuple of Fault
    """

    faults: tuple[Fault, ...] = ()

    def active(self, kind: FaultKind, t: float) -> Fault | None:
        """The first fault of ``kind`` active at ``t``."""
        for f in self.faults:
            if f.kind == kind and t >= f.time - 1e-12:
                return f
        return None

    def inject(self, site: FaultSite, value: Any, t: float) -> Any:
        """``value`` at ``site`` (not the sensors) with the faults active at ``t``."""
        for kind in _SITE_KINDS[site]:
            if (f := self.active(kind, t)) is not None:
                value = f.injector.inject(value, f.value, t - f.time)
        return value

    def sensors(self, reading: _Reading, t: float) -> tuple[_Reading, bool]:
        """The reading with the sensor faults active at ``t``, and whether the sample is stale."""
        for f in self.faults:
            if t < f.time - 1e-12 or f.injector.site != FaultSite.SENSORS:
                continue
            if f.kind == FaultKind.STALE:
                return reading, True
            reading = f.injector.inject(reading, f.value, t - f.time)
        return reading, False


#: The fault kinds of each site, in the order they act.
_SITE_KINDS = {site: tuple(k for k in FaultKind if FAULT_INJECTORS[k].site == site) for site in FaultSite}


class SessionSensorState(NamedTuple):
    """The state of :class:`SessionSensors`.

    Attributes
    ----------
    noise : numpy.ndarray
        The trial's sensor noise, drawn beforehand: ``(gamma, gamma_dot, L_1, L_2, traction)``
        per sample, ``(samples, 5)``.
    last : Measurement or None
        The last sample reported.
    frozen : Measurement or None
        The sample a stale sensor repeats.
    """

    noise: np.ndarray
    last: Measurement | None = None
    frozen: Measurement | None = None


@dataclass(frozen=True, eq=False)
class SessionSensors:
    """The session's sensors: side bending and its rate, cable lengths, load cell, with faults.

    Input: the plant's :class:`~tractionlab.sim.blocks.CableState`. Output: the
    :class:`~tractionlab.control.safety.Measurement` time-stamped ``tick.now``.

    Parameters
    ----------
    robot : Robot
        The true robot (cable lengths, cable traction).
    noise : SensorNoise
    faults : TrialFaults
    """

    robot: Robot
    noise: SensorNoise
    faults: TrialFaults = TrialFaults()

    def init_state(self, rng: np.random.Generator, samples: int) -> SessionSensorState:
        """Draw the noise of ``samples`` samples from ``rng`` (five uniform draws a sample, in order)."""
        n = self.noise
        bound = np.array([n.gamma, n.gamma_dot, n.length, n.length, n.traction])
        table = rng.uniform(-bound, bound, size=(samples, 5))
        table.flags.writeable = False
        return SessionSensorState(table)

    def step(self, state: SessionSensorState, tick: Tick, plant: CableState) -> tuple[Measurement, SessionSensorState]:
        """The sample of this period (a stale sensor repeats the last one it gave)."""
        g, row = float(plant.x[0]), state.noise[tick.k]
        reading = _Reading(
            g + float(row[0]),
            float(plant.x[1]) + float(row[1]),
            self.robot.cable_lengths(g) + row[2:4],
            float(self.robot.traction_force(plant.tensions, g)) + float(row[4]),
        )
        reading, stale = self.faults.sensors(reading, tick.t)
        if stale:
            frozen = state.frozen
            if frozen is None:
                lengths = reading.lengths
                frozen = state.last or Measurement(
                    tick.now, reading.gamma, reading.gamma_dot, (lengths[0], lengths[1]), reading.traction
                )
            return frozen, SessionSensorState(state.noise, state.last, frozen)
        lengths = reading.lengths
        m = Measurement(
            tick.now, reading.gamma, reading.gamma_dot, (float(lengths[0]), float(lengths[1])), reading.traction
        )
        return m, SessionSensorState(state.noise, m, state.frozen)


class SessionControl(NamedTuple):
    """One sample of the session's motion controller: measured ``y``, error ``e``, ``u`` and ``u_b`` (NaN if none)."""

    y: np.ndarray
    e: np.ndarray
    u: float
    u_b: float


@dataclass(frozen=True, eq=False)
class SessionMotion:
    """The session's CILC: no command after the horizon, during a stop, or from a non-finite error.

    Parameters
    ----------
    learner : LearningBlock
        The CILC and the reference ``(gamma_d, gamma_dot_d)``.
    """

    learner: LearningBlock

    def init_state(self, memory: LearningMemory) -> LearningState:
        """:meth:`LearningBlock.init_state`."""
        return self.learner.init_state(memory)

    def step(
        self, state: LearningState, tick: Tick, measurement: Measurement, enabled: bool
    ) -> tuple[SessionControl, LearningState]:
        """``e(k)`` against the reference (held at ``y_d(N)`` after the horizon) and ``u(k)``."""
        k, n = tick.k, self.learner.n_steps
        y = measurement.y
        e = self.learner.error(min(k, n), y)
        if enabled and k < n and np.all(np.isfinite(e)):
            out, state = self.learner.command(state, k, e)
            return SessionControl(y, e, float(out.u[0]), float(out.u_b[0])), state
        return SessionControl(y, e, math.nan, math.nan), state


class SessionDemand(NamedTuple):
    """One sample of :class:`SessionCommand`.

    Attributes
    ----------
    u : float
        The torque asked of the distribution, N m (faults included).
    demand : float
        The spine traction demanded, N (faults included).
    tensions : numpy.ndarray
        The tensions commanded, N, ``(2,)`` (NaN when nothing sensible could be commanded).
    command : Command
        What the supervisor checks: those tensions and ``gamma_d``.
    """

    u: float
    demand: float
    tensions: np.ndarray
    command: Command


@dataclass(frozen=True, eq=False)
class SessionCommand:
    """The traction demand and the tension distribution of a session (no state).

    The cables are asked for the profile's spine traction plus the leg's axial load at the
    measured pose; the distribution (:meth:`Robot.tensions`) works at the measured pose. At the
    end of the horizon (``k = N``, no stop) the last tensions stay. Faults at the torque, the
    demand and the tensions enter here.

    Parameters
    ----------
    robot : Robot
        The controller's model.
    alpha : float
        Extension, rad.
    demand : numpy.ndarray
        The spine traction ``F(k)``, N, ``(N + 1,)``.
    gamma_d : numpy.ndarray
        ``gamma_d(k)``, rad, ``(N + 1,)``.
    faults : TrialFaults
    """

    robot: Robot
    alpha: float
    demand: np.ndarray
    gamma_d: np.ndarray
    faults: TrialFaults = TrialFaults()

    def step(
        self, state: None, tick: Tick, m: Measurement, control: SessionControl, enabled: bool, actuation: np.ndarray
    ) -> tuple[SessionDemand, None]:
        """The command of this sample (``actuation``: the tensions of the last period)."""
        k, t, faults = tick.k, tick.t, self.faults
        kr = min(k, self.demand.shape[0] - 1)
        u = faults.inject(FaultSite.TORQUE, control.u, t)
        f_d = faults.inject(FaultSite.DEMAND, float(self.demand[kr]), t)  # the spine's traction
        pose_ok = math.isfinite(m.gamma) and math.isfinite(m.gamma_dot) and abs(m.gamma) < math.pi / 2
        if k == self.demand.shape[0] - 1 and enabled:
            tau = np.asarray(actuation, dtype=float)  # the trial is over: the last tensions stay
        elif math.isfinite(u) and pose_ok:
            f_c = f_d + float(leg_axial_load(self.robot, m.gamma, self.alpha, m.gamma_dot))  # cable traction
            tau = self.robot.tensions(u, f_c, m.gamma).tensions
        else:
            tau = np.full(2, math.nan)  # nothing sensible to command: the supervisor decides
        tau = faults.inject(FaultSite.TENSIONS, tau, t)
        command = Command((float(tau[0]), float(tau[1])), float(self.gamma_d[kr]))
        return SessionDemand(u, f_d, tau, command), None


@dataclass(frozen=True, eq=False)
class SpasmPlant:
    """A :class:`~tractionlab.sim.blocks.CablePlant` with the leg faults (a spasm's torque) of a trial.

    Parameters
    ----------
    cables : CablePlant or MujocoCablePlant
    faults : TrialFaults
    """

    cables: CablePlant | MujocoCablePlant
    faults: TrialFaults = TrialFaults()

    def step(self, state: Any, tick: Tick, tensions: np.ndarray) -> tuple[CableOutput, Any]:
        """One period under ``tensions`` and the spasm torque active now (``state``: the cables' state)."""
        spasm = self.faults.inject(FaultSite.LEG, 0.0, tick.t)
        return self.cables.period(state, tick, tensions, spasm)


# ---------------------------------------------------------------------------- the run
@dataclass(frozen=True, eq=False)
class PreparedSession:
    """What :func:`run_session` validated and built before the first trial (:func:`prepare_session`):
    the plan of a session that a runtime runs trial by trial (the simulator's, or the drives').

    Attributes
    ----------
    prescription : Prescription
    check : CheckReport or None
        The plan's check (None when it was not run).
    faults : tuple of Fault
    n_trials : int
    memory : LearningMemory
        The learning memory the first trial starts from.
    reference : SampledTrajectory
    demand : numpy.ndarray
        The traction demand per sample, N.
    learner, supervisor, cables
        The session's blocks: learning controller, safety supervisor, cable plant (the rigid leg's
        :class:`~tractionlab.sim.blocks.CablePlant`, or the MuJoCo plant of a ``[plant]`` table,
        :func:`session_plant`).
    pre_tensions : numpy.ndarray
        The pre-trial hold's tensions, N.
    pre_traction : float
        Their traction, N.
    extra : int
        Periods a protective stop may add to a trial (its ramp).
    """

    prescription: Prescription
    check: CheckReport | None
    faults: tuple[Fault, ...]
    n_trials: int
    memory: LearningMemory
    reference: SampledTrajectory
    demand: np.ndarray
    learner: LearningBlock
    supervisor: SupervisorBlock
    cables: CablePlant | MujocoCablePlant
    pre_tensions: np.ndarray
    pre_traction: float
    extra: int

    def engine(self, faults: TrialFaults) -> Engine:
        """The session's loop for a trial with ``faults``."""
        p = self.prescription
        command = SessionCommand(p.robot, p.alpha, self.demand, self.reference.gamma, faults)
        return Engine(
            sensors=SessionSensors(p.robot, _noise(p), faults),
            controller=SessionMotion(self.learner),
            command=command,
            supervisor=self.supervisor,
            actuators=IdealActuators(),
            plant=SpasmPlant(self.cables, faults),
        )


def session_plant(p: Prescription) -> CablePlant | MujocoCablePlant:
    """The plant a session runs on: the rigid leg (RK4, two substeps), or the MuJoCo plant of ``[plant]``.

    Raises
    ------
    ValidationError
        A ``[plant]`` table without the ``mujoco`` extra installed (the message names it).
    """
    if p.plant_parameters is None:
        return CablePlant(LegPlant(p.robot, p.alpha, p.simulation.disturbance), p.session.dt, "rk4", 2)
    import_mujoco("plant", "a [plant] table, but the mujoco package is not installed")
    plant = MujocoPlant(p.robot, p.alpha, p.plant_parameters, dt=p.session.dt, disturbance=p.simulation.disturbance)
    return MujocoCablePlant(plant)


def prepare_session(
    p: Prescription, faults: Any, trials: int | None, memory: LearningMemory | None, check: CheckReport | None
) -> PreparedSession:
    """Validate the arguments of :func:`run_session` and build what every trial shares.

    Parameters
    ----------
    p : Prescription
    faults : iterable of Fault
        Faults to inject (the simulator's; a runtime on drives passes none).
    trials : int or None
        Trials to run, at most the prescription's (None: all of them).
    memory : LearningMemory or None
        Learning memory to start from (None: zero feedforward).
    check : CheckReport or None
        The plan's check report, None for the check's own dry run.

    Returns
    -------
    PreparedSession

    Raises
    ------
    ValidationError
        A fault, the trials or the memory that does not fit the prescription (named).
    """
    faults = tuple(faults)
    for f in faults:
        if not isinstance(f, Fault):
            raise ValidationError("faults", f, "tractionlab Fault objects")
    n_trials = p.session.trials if trials is None else v.integer("trials", trials, minimum=1)
    if n_trials > p.session.trials:
        raise ValidationError("trials", n_trials, f"at most the prescription's {p.session.trials} trials")
    robot, dt, n = p.robot, p.session.dt, p.session.n_steps
    supervisor = p.supervisor()
    controller = _controller(p)
    if memory is not None and not isinstance(memory, LearningMemory):
        raise ValidationError("memory", memory, "a tractionlab LearningMemory or None")
    mem = controller.init_memory(n, 2, 1) if memory is None else memory
    if mem.n_steps != n or mem.u_f.shape[-1] != 1 or mem.batch_shape != ():
        raise ValidationError("memory", mem.u_f.shape, f"a learning memory of shape ({n}, 1)")
    ref = p.reference()
    g0 = float(ref.gamma[0])
    pre = _pre_trial(p, g0)  # the pre-trial hold: leg load taken up, no spine traction
    pre_tensions = np.clip(pre.tensions, robot.tension_min, robot.tension_max)
    return PreparedSession(
        prescription=p, check=check, faults=faults, n_trials=n_trials, memory=mem, reference=ref,
        demand=p.traction_profile(), learner=LearningBlock(controller, np.stack([ref.gamma, ref.gamma_dot], axis=-1)),
        supervisor=SupervisorBlock(supervisor),
        cables=session_plant(p),
        pre_tensions=pre_tensions, pre_traction=float(robot.traction_force(pre_tensions, g0)),
        extra=math.ceil(supervisor.limits.stop_ramp / dt) + 1,
    )  # fmt: skip


class TrialLog:
    """What one supervised trial records, sample by sample: the observer of
    :func:`~tractionlab.sim.engine.run_horizon` that the simulator and the drives' runtime share.

    Parameters
    ----------
    x0 : numpy.ndarray
        The leg's state at the trial's start, ``(gamma, gamma_dot)``.
    n : int
        Samples of the trial.
    dt : float
        Sample period, s.
    on_sample : callable, optional
        ``on_sample(tick, decision, period, after)`` at every sample, after it is recorded (a live
        session's view: :meth:`LiveHooks.observer`).
    """

    def __init__(self, x0: np.ndarray, n: int, dt: float, on_sample: Callable[..., None] | None = None) -> None:
        self.n, self.dt = n, dt
        self.on_sample = on_sample
        self.xs: list[np.ndarray] = [x0.copy()]
        self.ys: list[np.ndarray] = []
        self.us: list[float] = []
        self.ubs: list[float] = []
        self.tcs: list[np.ndarray] = []
        self.tas: list[np.ndarray] = []
        self.fds: list[float] = []
        self.frs: list[float] = []
        self.fss: list[float] = []
        self.modes: list[str] = []
        self.errors = np.zeros((n + 1, 2))
        self.stop_index: int | None = None
        self.last: SupervisorOutput | None = None

    def __call__(
        self, tick: Tick, before: LoopState, decision: Decision, period: Period | None, after: LoopState
    ) -> None:
        k = tick.k
        ctl, cmd, out = decision.control, decision.command, decision.applied
        self.ys.append(ctl.y)
        if k <= self.n:
            self.errors[k] = ctl.e
        self.last = out
        if self.stop_index is None and after.supervisor.stopped:
            self.stop_index = k
        if self.on_sample is not None:
            self.on_sample(tick, decision, period, after)
        if period is None:
            return  # e(N) passed the checks: the trial ends (no period is run after it)
        self.us.append(cmd.u)
        self.ubs.append(ctl.u_b)
        self.tcs.append(np.asarray(cmd.tensions, dtype=float))
        self.tas.append(period.actuation)
        self.fds.append(cmd.demand)
        self.frs.append(period.plant.traction)
        self.fss.append(out.traction)
        self.modes.append(out.mode)
        self.xs.append(after.plant.x.copy())

    @property
    def paused(self) -> bool:
        """True when the operator paused the trial at any sample (a paused trial must not learn)."""
        return Mode.PAUSE in self.modes or (self.last is not None and self.last.mode == Mode.PAUSE)

    def record(
        self, index: int, n_run: int, ref: SampledTrajectory, learned: bool, events: tuple[SafetyEvent, ...]
    ) -> TrialRecord:
        """The :class:`TrialRecord` of the trial, ``n_run`` periods long."""
        n = self.n
        if self.stop_index is not None:
            self.ys.append(np.full(2, np.nan))
        x_arr = np.asarray(self.xs)
        true_e = ref.gamma - x_arr[: n + 1, 0] if len(self.xs) >= n + 1 else None
        mse = float(np.mean(true_e**2)) if (true_e is not None and self.stop_index is None) else math.nan
        return TrialRecord(
            index=index, t=self.dt * np.arange(n_run + 1), x=x_arr, y=np.asarray(self.ys),
            gamma_d=ref.gamma[np.minimum(np.arange(n_run + 1), n)],
            u=np.asarray(self.us), u_b=np.asarray(self.ubs), tensions_command=np.asarray(self.tcs),
            tensions=np.asarray(self.tas), traction_demand=np.asarray(self.fds), traction=np.asarray(self.frs),
            traction_supervisor=np.asarray(self.fss), mode=np.asarray(self.modes), stop_index=self.stop_index,
            learned=learned, mse=mse, events=events,
        )  # fmt: skip


#: ``on_sample(trial, tick, decision, period, after)``: a sample of a live session (``trial`` 0-based;
#: ``period`` None for the sample that ends a trial without a period); see :class:`LiveHooks`.
SampleHook = Callable[[int, Tick, Decision, Period | None, LoopState], None]
#: ``request(tick)``: the operator's request to the supervisor at this sample (None for none).
RequestHook = Callable[[Tick], Request | None]


@dataclass(frozen=True)
class LiveHooks:
    """What a live session (the therapist's screen, :mod:`tractionlab.ui`) adds to a session's loop.

    None of them changes a number of a session that has no request: the same blocks run, the
    observer only reads, and the wall clock only waits.

    Parameters
    ----------
    on_sample : callable, optional
        ``on_sample(trial, tick, decision, period, after)`` at every sample (:data:`SampleHook`),
        from the loop's thread: it must be quick and must not raise.
    request : callable, optional
        ``request(tick) -> Request or None`` (:data:`RequestHook`): the operator's request, passed
        to the supervisor at that sample (:class:`~tractionlab.control.safety.SupervisorBlock`'s ``request``).
    clock : callable, optional
        ``clock(dt, start) -> Clock`` for each trial of the simulator (a wall clock paces it in real
        time); default :class:`~tractionlab.core.blocks.SimulatedClock`. The drives' runtime keeps
        its deadline clock.
    """

    on_sample: SampleHook | None = None
    request: RequestHook | None = None
    clock: Callable[[float, float], Clock] | None = None

    def engine(self, engine: Engine) -> Engine:
        """``engine`` with the operator's requests at its supervisor (unchanged without a ``request``).

        Parameters
        ----------
        engine : Engine

        Returns
        -------
        Engine
        """
        if self.request is None or not isinstance(engine.supervisor, SupervisorBlock):
            return engine
        return replace(engine, supervisor=SupervisorBlock(engine.supervisor.supervisor, self.request))

    def observer(self, trial: int) -> Callable[[Tick, Decision, Period | None, LoopState], None] | None:
        """The per-sample callback of trial ``trial`` for :class:`TrialLog`.

        Parameters
        ----------
        trial : int
            0-based.

        Returns
        -------
        callable or None
            ``observe(tick, decision, period, after)``; None without ``on_sample``.
        """
        hook = self.on_sample
        if hook is None:
            return None

        def observe(tick: Tick, decision: Decision, period: Period | None, after: LoopState) -> None:
            hook(trial, tick, decision, period, after)

        return observe

    def clock_of(self, dt: float, start: float) -> Clock:
        """The clock of a simulated trial that starts at session time ``start``.

        Parameters
        ----------
        dt : float
            Sample period, s.
        start : float
            Session time of the trial's first sample, s.

        Returns
        -------
        Clock
        """
        return SimulatedClock(dt, start) if self.clock is None else self.clock(dt, start)


def _trial(
    s: PreparedSession, i: int, memory: LearningMemory, state: SupervisorState, t0: float, live: LiveHooks | None = None
) -> tuple[TrialRecord, LearningMemory, SupervisorState, int]:
    """Trial ``i`` from session time ``t0``: its record, the memory after it, the supervisor's state, its periods."""
    p, ref = s.prescription, s.reference
    n, dt = p.session.n_steps, p.session.dt
    faults = TrialFaults(tuple(f for f in s.faults if f.trial == i))
    live = live or LiveHooks()
    engine = live.engine(s.engine(faults))
    rng = np.random.default_rng([p.simulation.seed, i])
    e0 = rng.uniform(-p.simulation.initial_error, p.simulation.initial_error)
    x = np.array([ref.gamma[0] + e0, 0.0])  # the leg starts at rest (the check requires the plan to)
    assert isinstance(engine.sensors, SessionSensors) and isinstance(engine.controller, SessionMotion)
    tau = s.pre_tensions.copy()
    loop = engine.state(
        sensors=engine.sensors.init_state(rng, n + s.extra),
        controller=engine.controller.init_state(memory),
        supervisor=state,
        plant=s.cables.init_state(x, tau),
        actuation=tau,
    )
    log = TrialLog(x, n, dt, live.observer(i))
    n_events = len(state.events)
    end = run_horizon(engine, loop, live.clock_of(dt, t0), SupervisedHorizon(n, s.extra), log)
    state = end.state.supervisor
    assert log.last is not None
    learned = log.stop_index is None and log.last.learning_allowed and bool(np.all(np.isfinite(log.errors)))
    learned = learned and not log.paused  # a held leg's errors are not the plant's answer to the feedforward
    if learned:
        memory = s.learner.learn(memory, log.errors, np.asarray(log.ubs[:n]).reshape(n, 1))
    return log.record(i, end.periods, ref, learned, state.events[n_events:]), memory, state, end.periods


def run_session(
    prescription: Prescription,
    *,
    faults: tuple[Fault, ...] = (),
    reset_after_stop: bool = False,
    trials: int | None = None,
    memory: LearningMemory | None = None,
    require_check: bool = True,
    on_trial: Callable[[TrialRecord, LearningMemory], None] | None = None,
    live: LiveHooks | None = None,
) -> SessionRecord:
    """Simulate a prescribed session (see the module docstring for the loop).

    Parameters
    ----------
    prescription : Prescription
    faults : tuple of Fault
        Faults to inject (none in a normal run).
    reset_after_stop : bool
        After a trial that ended in a stop: False ends the session (a stop is latched); True
        performs the explicit :meth:`Supervisor.reset` (logged) and runs the next trial from
        the memory before the faulty trial.
    trials : int, optional
        Run only this many trials, in ``[1, prescription.session.trials]`` (default: all).
    memory : LearningMemory, optional
        The learned feedforward to start from, e.g. the last session's ``record.memory`` (or a
        :meth:`LearningMemory.load`-ed file) for the same patient and plan: ``(N, 1)`` for this
        prescription's ``N``. Default: a fresh memory, ``u_f = 0``.
    require_check : bool
        Refuse (ValidationError) to run a plan whose :func:`check_prescription` fails.
    on_trial : callable, optional
        ``on_trial(record, memory)`` after each trial, with the trial's :class:`TrialRecord` and
        the learning memory after it (the next trial's, unchanged by a trial that stopped): for
        example to persist the trial and its memory together, in one transaction, as the
        session goes. An exception it raises ends the session and propagates.
    live : LiveHooks, optional
        A live session's hooks (the therapist's screen): every sample shown to an observer,
        the operator's requests passed to the supervisor, the trials paced by a wall clock.

    Returns
    -------
    SessionRecord
    """
    check = check_prescription(prescription)
    if require_check and not check.ok:
        failed = [it.name for it in check.items if not it.ok]
        raise ValidationError(
            "prescription", prescription.source or "(in memory)",
            "a plan that passes its check; failed: " + ", ".join(failed),
        )  # fmt: skip
    s = prepare_session(prescription, faults, trials, memory, check)
    mem = s.memory
    memories, records, starts = [mem], [], []
    pre = s.pre_traction
    state = s.supervisor.init_state(traction=pre)
    t0 = 0.0
    for i in range(s.n_trials):
        record, mem, state, n_run = _trial(s, i, mem, state, t0, live)
        records.append(record)
        starts.append(t0)
        memories.append(mem)
        if on_trial is not None:
            on_trial(record, mem)
        t0 += (n_run + 1) * prescription.session.dt
        if record.stopped:
            if not reset_after_stop or i == s.n_trials - 1:
                break
            state = s.supervisor.supervisor.reset(state, t0)
            # Before the next trial the device takes up the leg's load again (the pre-trial hold).
            state = replace(state, last_traction=pre, traction_reference=pre)
        else:
            # Between trials the device returns to the pre-trial hold; the log is kept.
            state = replace(s.supervisor.init_state(traction=pre), events=state.events)
    return SessionRecord(
        prescription=prescription, check=check, trials=tuple(records), memories=tuple(memories),
        events=state.events, trial_starts=tuple(starts), faults=s.faults, trials_requested=s.n_trials,
    )  # fmt: skip
