"""A prescribed therapy session: check the plan before anything moves, then simulate it.

:func:`check_prescription` judges the whole plan of a :class:`~tractionlab.clinic.prescription.Prescription`
(range of motion, velocity and acceleration, tension feasibility along the trajectory with the
traction profile, traction rate, sensor noise against the supervisor's thresholds, and the
convergence verdict of the CILC, eq. 19) and returns a :class:`CheckReport`.

:func:`run_session` simulates the session and returns a :class:`SessionRecord`
(:meth:`SessionRecord.write` puts it in a folder). Its loop keeps plant, controllers and
supervisor apart; per control period ``k``::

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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tractionlab.clinic.prescription import Prescription
from tractionlab.control.convergence import ConvergenceReport, analyze_convergence
from tractionlab.control.ilc import CILC, LearningMemory
from tractionlab.control.safety import Command, Measurement, SafetyEvent
from tractionlab.core import validation as v
from tractionlab.core.files import atomic_open, write_npz_atomic, write_toml_atomic
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import LegPlant, leg_axial_load
from tractionlab.model.systems import Reference, robot_system

__all__ = [
    "FAULT_KINDS",
    "CheckItem",
    "CheckReport",
    "Fault",
    "SensorNoise",
    "SessionRecord",
    "TrialRecord",
    "check_prescription",
    "run_session",
]

#: Faults :func:`run_session` can inject, each named after the supervisor event it should cause,
#: with its default magnitude and where it enters the loop.
FAULT_KINDS: dict[str, tuple[float, str]] = {
    "non_finite": (math.nan, "the side-bending sensor reads NaN"),
    "stale": (0.0, "the sensor sample stops updating (time stamp and values frozen)"),
    "out_of_range": (-500.0, "the load cell reads this many newtons (a cable cannot push)"),
    "jump": (deg(4.0), "the side-bending sensor jumps by this many radians"),
    "length_mismatch": (0.010, "cable 2's length sensor is off by this many metres (slack cable)"),
    "tension": (2000.0, "the tension distribution adds this many newtons to cable 1's command"),
    "traction": (60.0, "the traction demand drifts up at this many N/s (a faulty force controller)"),
    "traction_rate": (40.0, "the traction demand steps up by this many newtons"),
    "velocity": (150.0, "a spasm: a torque on the leg rising at this many N m/s (+ pushes gamma up)"),
    "acceleration": (60.0, "the controller's torque command steps by this many N m"),
    "side_bending": (20.0, "a spasm: a torque on the leg rising at this many N m/s (+ pushes gamma up)"),
    "tracking_error": (20.0, "a spasm: a torque on the leg rising at this many N m/s (+ pushes gamma up)"),
}


@dataclass(frozen=True)
class Fault:
    """A fault injected into a simulated session (for fault-injection tests and drills).

    Parameters
    ----------
    kind : str
        A key of :data:`FAULT_KINDS`.
    trial : int
        The trial it happens in, 0-based.
    time : float
        Onset, s from the start of that trial.
    magnitude : float or None
        None takes the default of :data:`FAULT_KINDS`.
    """

    kind: str
    trial: int
    time: float
    magnitude: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValidationError("fault.kind", self.kind, f"one of {sorted(FAULT_KINDS)}")
        v.integer("fault.trial", self.trial, minimum=0)
        object.__setattr__(self, "time", v.nonnegative("fault.time", self.time))
        if self.magnitude is not None:
            object.__setattr__(self, "magnitude", v.real("fault.magnitude", self.magnitude))

    @property
    def value(self) -> float:
        """The magnitude in use."""
        return FAULT_KINDS[self.kind][0] if self.magnitude is None else float(self.magnitude)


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
    return SensorNoise(gamma=p.simulation.gamma_noise)


def check_prescription(prescription: Prescription) -> CheckReport:
    """Judge a prescription's plan before anything moves (see the module docstring).

    Tensions are judged along the desired trajectory: the torque the nominal model needs,
    ``u_d = I gamma_ddot_d + G(gamma_d, alpha) + T_d(t, gamma_dot_d)`` (eq. 11), with the
    traction profile's demand, through :meth:`Robot.tensions`.
    """
    p = prescription
    if not isinstance(p, Prescription):
        raise ValidationError("prescription", p, "a tractionlab Prescription")
    supervisor = p.supervisor()  # validates the safety limits together
    lim, robot, dt = p.limits, p.robot, p.session.dt
    ref = p.reference()
    force = p.traction_profile()
    items: list[CheckItem] = []

    worst = float(np.max(np.abs(ref.gamma)))
    k = int(np.argmax(np.abs(ref.gamma)))
    items.append(
        CheckItem(
            "range of motion", worst <= lim.side_bending, to_deg(worst), to_deg(lim.side_bending), "deg",
            f"largest |gamma_d| at t = {ref.t[k]:.3g} s",
        )
    )  # fmt: skip
    items.append(CheckItem("extension", p.alpha <= lim.extension, to_deg(p.alpha), to_deg(lim.extension), "deg"))
    vmax = float(np.max(np.abs(ref.gamma_dot)))
    items.append(CheckItem("velocity", vmax <= lim.velocity, to_deg(vmax), to_deg(lim.velocity), "deg/s"))
    # The leg is at rest before the trial: a plan that starts moving, or whose velocity jumps
    # (a CSV trajectory that ends early), asks for that step in one period.
    steps = np.abs(np.diff(np.concatenate([[0.0], ref.gamma_dot]))) / dt
    amax = float(max(np.max(np.abs(ref.gamma_ddot)), np.max(steps)))
    k_a = int(np.argmax(steps))
    items.append(
        CheckItem(
            "acceleration", amax <= lim.acceleration, to_deg(amax), to_deg(lim.acceleration), "deg/s^2",
            "" if amax <= lim.acceleration or steps[k_a] < amax else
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

    torque = (
        robot.inertia * ref.gamma_ddot
        + robot.gravity_torque(ref.gamma, p.alpha)
        + p.simulation.disturbance.torque(ref.t, ref.gamma_dot)
    )
    # The profile is the spine's traction; the cables also carry the leg's own axial load.
    force = force + leg_axial_load(robot, ref.gamma, p.alpha, ref.gamma_dot)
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
    items.append(
        CheckItem(
            "tensions along the plan", bool(torque_ok and bad.size == 0),
            float(np.max(dist.tensions)), robot.tension_max, "N", detail,
        )
    )  # fmt: skip
    achieved = float(np.max(dist.traction))
    items.append(
        CheckItem(
            "traction", achieved + noise.traction <= p.traction.maximum * (1 + 1e-9), achieved, p.traction.maximum,
            "N", f"plus the load cell's noise ({noise.traction:g} N) must stay below the maximum; floor "
            f"{float(np.min(dist.traction_range[..., 0])):.3g} N with both cables at tension_min",
        )
    )  # fmt: skip
    # From the pre-trial hold (leg load taken up, no spine traction), with the supervisor's own
    # test: within traction_step of a reference that moves at most rate * dt per period.
    start = pre_trial_traction(p)
    series = np.concatenate([[start], dist.traction])
    rate = float(np.max(np.abs(np.diff(series)))) / dt
    ahead, k_r = _rate_excess(series, p.traction.rate_max * dt)
    step = supervisor.limits.traction_step
    items.append(
        CheckItem(
            "traction rate", ahead <= step + 1e-9 * max(1.0, p.traction.maximum), rate, p.traction.rate_max, "N/s",
            f"from the pre-trial {start:.4g} N: at most {ahead:.3g} N from the supervisor's rate-limited reference "
            f"(tolerance {step:g} N)" + ("" if ahead <= step else f", exceeded at t = {max(k_r - 1, 0) * dt:.3g} s"),
        )
    )  # fmt: skip
    ramp_rate = p.traction.maximum / supervisor.limits.stop_ramp
    items.append(
        CheckItem(
            "stop ramp-down rate", ramp_rate <= p.traction.rate_max * (1 + 1e-9), ramp_rate, p.traction.rate_max, "N/s",
            f"max traction over stop_ramp_s = {supervisor.limits.stop_ramp:g} s",
        )
    )  # fmt: skip
    analysis = _convergence(p, ref)
    items.append(
        CheckItem(
            "CILC convergence rho", analysis.condition_19 and analysis.code in ("monotonic", "transient"),
            analysis.rho_band_max, 1.0, "", f"eq. (19) and the lifted map: {analysis.verdict}",
        )
    )  # fmt: skip
    converges = analysis.code in ("monotonic", "transient")
    return CheckReport(items=tuple(items), rho=analysis.rho_band_max, converges=converges, source=p.source)


def pre_trial_traction(prescription: Prescription) -> float:
    """Cable traction of the pre-trial hold, N: the leg at the plan's start pose, ``u = G``, the
    cables carrying the leg's own axial load and no traction on the spine."""
    p = prescription
    g0 = float(p.reference().gamma[0])
    return float(_pre_trial(p, g0).traction)


def _pre_trial(p: Prescription, g0: float) -> Any:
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

    def write(self, out: str | os.PathLike[str]) -> list[Path]:
        """Write the record to folder ``out``: ``events.csv``, ``trials.npz``, ``memory.npz``, then ``summary.toml``.

        Every file is written atomically and the summary last, so a folder with a
        ``summary.toml`` holds a complete record (of this write or an earlier one). Raises
        :class:`ValidationError` when the folder cannot be written.
        """
        folder = Path(out)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            paths = [
                self._write_events(folder / "events.csv"),
                self._write_trials(folder / "trials.npz"),
                self.memory.save(folder / "memory.npz"),
            ]
            paths.append(write_toml_atomic(folder / "summary.toml", self._summary_dict()))
        except OSError as err:
            raise ValidationError("out", str(folder), f"a folder that can be written ({err.strerror or err})") from None
        return paths

    def _summary_dict(self) -> dict[str, Any]:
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
        with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["time_s", "kind", "message", "values"])
            for ev in self.events:
                values = {k: (x if math.isfinite(x) else str(x)) for k, x in ev.values.items()}
                w.writerow([f"{ev.time:.6f}", ev.kind, ev.message, json.dumps(values)])
        return path

    def _write_trials(self, path: Path) -> Path:
        arrays: dict[str, np.ndarray] = {}
        for tr in self.trials:
            for name in ("t", "x", "y", "gamma_d", "u", "u_b", "tensions_command", "tensions", "traction_demand",
                         "traction", "mode"):  # fmt: skip
                arrays[f"trial{tr.index}_{name}"] = np.asarray(getattr(tr, name))
        return write_npz_atomic(path, arrays)


def _controller(p: Prescription) -> CILC:
    g = p.gains
    return CILC.paper(p.session.dt, L=g.L, lam=g.lam, L2=g.L2, L3=g.L3, rate=g.rate)


@dataclass
class _Sensors:
    """The simulated sensors of one trial, with the faults of that trial (loop-local helper)."""

    plant_robot: Any
    noise: SensorNoise
    rng: np.random.Generator
    faults: list[Fault] = field(default_factory=list)
    frozen: Measurement | None = None
    last: Measurement | None = None

    def read(self, ts: float, t: float, x: np.ndarray, tau_prev: np.ndarray) -> Measurement:
        n, rng, robot = self.noise, self.rng, self.plant_robot
        gamma = float(x[0]) + rng.uniform(-n.gamma, n.gamma)
        gdot = float(x[1]) + rng.uniform(-n.gamma_dot, n.gamma_dot)
        lengths = robot.cable_lengths(float(x[0])) + rng.uniform(-n.length, n.length, 2)
        load = float(robot.traction_force(tau_prev, float(x[0]))) + rng.uniform(-n.traction, n.traction)
        for f in self.faults:
            if t < f.time - 1e-12:
                continue
            if f.kind == "non_finite":
                gamma = f.value
            elif f.kind == "out_of_range":
                load = f.value
            elif f.kind == "jump":
                gamma += f.value
            elif f.kind == "length_mismatch":
                lengths = lengths + np.array([0.0, f.value])
            elif f.kind == "stale":
                if self.frozen is None:
                    self.frozen = self.last or Measurement(ts, gamma, gdot, (lengths[0], lengths[1]), load)
                return self.frozen
        m = Measurement(ts, gamma, gdot, (float(lengths[0]), float(lengths[1])), load)
        self.last = m
        return m


def _active(faults: list[Fault], kind: str, t: float) -> Fault | None:
    for f in faults:
        if f.kind == kind and t >= f.time - 1e-12:
            return f
    return None


def run_session(
    prescription: Prescription,
    *,
    faults: tuple[Fault, ...] = (),
    reset_after_stop: bool = False,
    trials: int | None = None,
    memory: LearningMemory | None = None,
    require_check: bool = True,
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
        Start from a saved memory (default: a fresh one, ``u_f = 0``).
    require_check : bool
        Refuse (ValidationError) to run a plan whose :func:`check_prescription` fails.

    Returns
    -------
    SessionRecord
    """
    p = prescription
    check = check_prescription(p)
    if require_check and not check.ok:
        failed = [it.name for it in check.items if not it.ok]
        raise ValidationError(
            "prescription", p.source or "(in memory)", "a plan that passes its check; failed: " + ", ".join(failed)
        )
    faults = tuple(faults)
    for f in faults:
        if not isinstance(f, Fault):
            raise ValidationError("faults", f, "tractionlab Fault objects")
    n_trials = p.session.trials if trials is None else v.integer("trials", trials, minimum=1)
    if n_trials > p.session.trials:
        raise ValidationError("trials", n_trials, f"at most the prescription's {p.session.trials} trials")
    robot, dt, n = p.robot, p.session.dt, p.session.n_steps
    plant = LegPlant(robot, p.alpha, p.simulation.disturbance)
    supervisor = p.supervisor()
    controller = _controller(p)
    if memory is not None and not isinstance(memory, LearningMemory):
        raise ValidationError("memory", memory, "a tractionlab LearningMemory or None")
    mem = controller.init_memory(n, 2, 1) if memory is None else memory
    if mem.n_steps != n or mem.u_f.shape[-1] != 1 or mem.batch_shape != ():
        raise ValidationError("memory", mem.u_f.shape, f"a learning memory of shape ({n}, 1)")
    ref = p.reference()
    demand = p.traction_profile()
    noise = _noise(p)
    n_ramp = math.ceil(supervisor.limits.stop_ramp / dt) + 1

    memories = [mem]
    records: list[TrialRecord] = []
    starts: list[float] = []
    g0 = float(ref.gamma[0])
    pre = _pre_trial(p, g0)  # the pre-trial hold: leg load taken up, no spine traction
    pre_tensions = np.clip(pre.tensions, robot.tension_min, robot.tension_max)
    pre_traction = float(robot.traction_force(pre_tensions, g0))
    state = supervisor.init_state(traction=pre_traction)
    t0 = 0.0
    for i in range(n_trials):
        rng = np.random.default_rng([p.simulation.seed, i])
        trial_faults = [f for f in faults if f.trial == i]
        sensors = _Sensors(robot, noise, rng, trial_faults)
        e0 = rng.uniform(-p.simulation.initial_error, p.simulation.initial_error)
        x = np.array([ref.gamma[0] + e0, 0.0])  # the leg starts at rest (the check requires the plan to)
        ctrl = controller.start_trial(mem)
        n_events = len(state.events)
        tau_prev = pre_tensions.copy()
        xs, ys, us, ubs, tcs, tas, fds, frs, fss, modes = [x.copy()], [], [], [], [], [], [], [], [], []
        errors = np.zeros((n + 1, 2))
        stop_index: int | None = None
        k = 0
        # Run the horizon; after a stop, run until its ramp-down has ended (then the trial ends:
        # a real device brakes the winches there), at most n_ramp periods past the horizon.
        # The sample k = N (e(N)) is checked by the supervisor too, with the last applied tensions
        # as the command: if it passes, the trial ends there; a violation is a stop.
        while (k <= n or state.mode == "stopping") and state.mode != "stopped" and k < n + n_ramp:
            t = k * dt
            kr = min(k, n)
            final = k == n and not state.stopped
            m = sensors.read(t0 + t, t, x, tau_prev)
            y = np.array([m.gamma, m.gamma_dot], dtype=float)
            ys.append(y)
            e_k = np.array([ref.gamma[kr], ref.gamma_dot[kr]]) - y
            if k <= n:
                errors[k] = e_k
            if not state.stopped and k < n and np.all(np.isfinite(e_k)):
                u_k, _, u_b_k, ctrl = controller.step(k, e_k, mem, ctrl)
                u, u_b = float(u_k[0]), float(u_b_k[0])
            else:
                u, u_b = math.nan, math.nan
            f_acc = _active(trial_faults, "acceleration", t)
            if f_acc is not None:
                u += f_acc.value
            f_d = float(demand[kr])  # the spine's traction
            if (fd := _active(trial_faults, "traction", t)) is not None:
                f_d += fd.value * (t - fd.time)
            if (fd := _active(trial_faults, "traction_rate", t)) is not None:
                f_d += fd.value
            pose_ok = math.isfinite(m.gamma) and math.isfinite(m.gamma_dot) and abs(m.gamma) < math.pi / 2
            if final:
                tau_cmd = np.asarray(tau_prev, dtype=float)  # the trial is over: the last tensions stay
            elif math.isfinite(u) and pose_ok:
                f_c = f_d + float(leg_axial_load(robot, m.gamma, p.alpha, m.gamma_dot))  # cable traction
                tau_cmd = robot.tensions(u, f_c, m.gamma).tensions
            else:
                tau_cmd = np.full(2, math.nan)  # nothing sensible to command: the supervisor decides
            if (ft := _active(trial_faults, "tension", t)) is not None:
                tau_cmd = tau_cmd + np.array([ft.value, 0.0])
            out = supervisor.step(
                state, t0 + t, m, Command((float(tau_cmd[0]), float(tau_cmd[1])), float(ref.gamma[kr]))
            )
            state = out.state
            if stop_index is None and state.stopped:
                stop_index = k
            if final and not state.stopped:
                break  # e(N) passed the checks: the trial ends (no period is run after it)
            tau = out.tensions
            # --- actuators (ideal) and plant: only the supervisor's tensions reach the leg
            torque = float(robot.generalized_torque(tau, x[0]))
            spasm = 0.0
            for kind in ("velocity", "side_bending", "tracking_error"):
                if (fs := _active(trial_faults, kind, t)) is not None:
                    spasm += fs.value * (t - fs.time)
            x = plant.rk4_step(t, x, torque + spasm, dt, 2)
            tau_prev = tau
            us.append(u)
            ubs.append(u_b)
            tcs.append(np.asarray(tau_cmd, dtype=float))
            tas.append(tau)
            fds.append(f_d)
            frs.append(float(robot.traction_force(tau, xs[-1][0])))
            fss.append(out.traction)
            modes.append(out.mode)
            xs.append(x.copy())
            k += 1
        if stop_index is not None:
            ys.append(np.full(2, np.nan))
        learned = stop_index is None and out.learning_allowed and bool(np.all(np.isfinite(errors)))
        x_arr = np.asarray(xs)
        true_e = ref.gamma - x_arr[: n + 1, 0] if len(xs) >= n + 1 else None
        mse = float(np.mean(true_e**2)) if (true_e is not None and stop_index is None) else math.nan
        if learned:
            mem = controller.learn(mem, errors, np.asarray(ubs[:n]).reshape(n, 1))
        n_run = k
        records.append(
            TrialRecord(
                index=i,
                t=dt * np.arange(n_run + 1),
                x=x_arr,
                y=np.asarray(ys),
                gamma_d=ref.gamma[np.minimum(np.arange(n_run + 1), n)],
                u=np.asarray(us),
                u_b=np.asarray(ubs),
                tensions_command=np.asarray(tcs),
                tensions=np.asarray(tas),
                traction_demand=np.asarray(fds),
                traction=np.asarray(frs),
                traction_supervisor=np.asarray(fss),
                mode=np.asarray(modes),
                stop_index=stop_index,
                learned=learned,
                mse=mse,
                events=state.events[n_events:],
            )
        )
        starts.append(t0)
        memories.append(mem)
        t0 += (n_run + 1) * dt
        if stop_index is not None:
            if not reset_after_stop or i == n_trials - 1:
                break
            state = supervisor.reset(state, t0)
            # Before the next trial the device takes up the leg's load again (the pre-trial hold).
            state = replace(state, last_traction=pre_traction, traction_reference=pre_traction)
        else:
            # Between trials the device returns to the pre-trial hold; the log is kept.
            state = replace(supervisor.init_state(traction=pre_traction), events=state.events)
    return SessionRecord(
        prescription=p,
        check=check,
        trials=tuple(records),
        memories=tuple(memories),
        events=state.events,
        trial_starts=tuple(starts),
        faults=faults,
        trials_requested=n_trials,
    )
