"""The paper's simulation studies (section IV): build them from a scenario, run, check, report.

:func:`reproduce` is what ``tractionlab reproduce`` runs: study 1 (Figures 6-7), study 2
(Figure 8), study 3 (Figure 9) and the PID comparison (Figure 10), the convergence analysis, the
claims of the paper checked against the data, ``results.json`` and ``report.md``.

Every variant of every study is one run of the same plant with the same seed, so all variants
see the same initial-state errors, the same disturbance and the same noise draws (the paper: "for
a better comparison, initial condition error and disturbance are the same in all simulations").
The MSE reported per trial (``mse_x1``, ``mse_x2`` of results.json) is that of the tracking error
``y_d - C X`` (the true state, without the measurement noise that the controller sees): the
``tracking_mse`` of a :class:`VariantRun`, whose ``mse`` is, as everywhere in tractionlab, the MSE
of the measured error ``y_d - y`` (``mse_measured_x1``, ``mse_measured_x2``).

Before any simulation, the output folder is checked (:func:`tractionlab.core.files.check_output_folder`)
and the memory the run needs is estimated (:func:`memory_estimate`): a run that would not fit
in this machine's memory is refused with the figure.
"""

from __future__ import annotations

import enum
import json
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tractionlab.control.convergence import ConvergenceReport, analyze_convergence
from tractionlab.control.ilc import CILC, PID
from tractionlab.control.traction import TractionProfile
from tractionlab.core import toml
from tractionlab.core.files import check_output_folder, write_npz_atomic, write_text_atomic
from tractionlab.core.units import to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.core.version import __version__
from tractionlab.model.dynamics import LegPlant
from tractionlab.model.robot import AnthropometryWarning
from tractionlab.model.systems import DiscreteSystem, Reference, RobotPlant, robot_system, sine_reference
from tractionlab.paper.claims import Claim, check_claims
from tractionlab.paper.report import render_report
from tractionlab.paper.scenario import PIDGains, Scenario
from tractionlab.sim.traction import TractionRun, simulate_traction
from tractionlab.sim.trials import TrialResults, run_trials

__all__ = [
    "Backend",
    "Job",
    "PIDTuning",
    "Reproduction",
    "Simulation",
    "StudySetup",
    "VariantRun",
    "analyze",
    "check_memory",
    "memory_estimate",
    "reproduce",
    "run_variants",
    "setup",
    "simulate",
    "simulate_scenario_traction",
    "tune_pid",
    "variants",
]


class Backend(enum.StrEnum):
    """The simulation core: compiled (``fast``), plain numpy (``reference``), or fast where it applies (``auto``)."""

    AUTO = "auto"
    FAST = "fast"
    REFERENCE = "reference"


def _backend(value: Any) -> Backend:
    return toml.choice(Backend)("backend", value)


#: The study each variant of results.json belongs to, in report order.
STUDY_VARIANTS: dict[str, tuple[str, ...]] = {
    "convergence": ("cilc",),
    "structures": ("feedback_only", "paper_L0", "no_lambda", "no_previous_error", "cilc"),
    "learning_gains": (),  # filled from the scenario's learning_gains
    "pid": ("cilc", "pid"),
}


def gain_name(L: tuple[float, float]) -> str:
    """The results.json key of a learning-gain variant: ``"L=[100,70]"``."""
    return f"L=[{L[0]:g},{L[1]:g}]"


@dataclass(frozen=True, eq=False)
class StudySetup:
    """What a scenario builds: the simulated plant, the analysis model and the reference."""

    scenario: Scenario
    plant: RobotPlant
    model: DiscreteSystem
    reference: Reference


def setup(scenario: Scenario) -> StudySetup:
    """Build the plant (``scenario.plant`` integrator), the Euler model (eq. 48) and the reference."""
    leg = LegPlant(scenario.robot, alpha=scenario.alpha, disturbance=scenario.disturbance)
    plant = RobotPlant(leg, dt=scenario.dt, method=scenario.plant_method, substeps=scenario.substeps)
    model = robot_system(scenario.robot, alpha=scenario.alpha, dt=scenario.dt, disturbance=scenario.disturbance)
    reference = sine_reference(scenario.amplitude, scenario.period, dt=scenario.dt, n_steps=scenario.n_steps)
    return StudySetup(scenario=scenario, plant=plant, model=model, reference=reference)


def variants(scenario: Scenario) -> dict[str, CILC]:
    """Every controller of the studies, by its results.json name.

    * ``cilc``: the full CILC with the scenario's gains (eq. 17, 50).
    * ``feedback_only``: the feedback alone with L3 = 0 (no learning: L = 0, lam = 0).
    * ``paper_L0``: the paper's first structure read literally, L(k) = 0 and L3 = 0 with lam as
      before (the feedforward still learns from the last feedback through lam).
    * ``no_lambda``: lam = 0 and L3 = 0.  ``no_previous_error``: L3 = 0.
    * ``L=[l1,l2]``: the learning gains of study 3.  ``pid``: the PID baseline.
    """
    g = scenario.cilc

    def cilc(**changes: Any) -> CILC:
        return CILC.from_gains(replace(g, **changes), scenario.dt)

    out = {
        "cilc": cilc(),
        "feedback_only": cilc(L=(0.0, 0.0), lam=0.0, L3=(0.0, 0.0)),
        "paper_L0": cilc(L=(0.0, 0.0), L3=(0.0, 0.0)),
        "no_lambda": cilc(lam=0.0, L3=(0.0, 0.0)),
        "no_previous_error": cilc(L3=(0.0, 0.0)),
    }
    for L in scenario.learning_gains:
        out[gain_name(L)] = out["cilc"] if tuple(L) == tuple(g.L) else cilc(L=L)
    p = scenario.pid
    out["pid"] = CILC.feedback_only(_pid(p, scenario.dt))
    return out


def _pid(p: Any, dt: float) -> PID:
    """The PID baseline on gamma, with its output limit and conditional anti-windup."""
    return PID.robot(p.kp, p.ki, p.kd, dt, u_max=p.u_max)


@dataclass(frozen=True, eq=False)
class VariantRun:
    """Per-trial results of one variant.

    The names are those of :class:`tractionlab.TrialResults`: ``mse`` is the measured error's,
    ``tracking_mse`` the true state's (what results.json reports as ``mse_x1``, ``mse_x2``).

    Attributes
    ----------
    mse : numpy.ndarray
        MSE of the measured error ``y_d - y`` (noise included) per trial and output, ``(trials, 2)``.
    tracking_mse : numpy.ndarray
        MSE of the tracking error ``y_d - C X`` (without the noise), ``(trials, 2)``.
    max_error : numpy.ndarray
        Largest measured error per trial and output, ``(trials, 2)``.
    tracking_errors : numpy.ndarray or None
        ``y_d - C X`` over time, ``(trials, N + 1, 2)``, where kept.
    """

    mse: np.ndarray
    tracking_mse: np.ndarray
    max_error: np.ndarray
    tracking_errors: np.ndarray | None = None


def _bounds(s: Scenario) -> dict[str, Any]:
    """The scenario's bounds of the initial-state error and of the output noise, as the simulators take them."""
    return {"x0_bound": np.asarray(s.initial_error), "noise_bound": np.asarray(s.noise)}


def run_variants(
    setup_: StudySetup,
    controllers: dict[Any, CILC],
    *,
    backend: Backend | str = Backend.AUTO,
    keep_errors: tuple[Any, ...] = ("cilc",),
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[Any, VariantRun], Backend]:
    """Run every controller for ``scenario.trials`` trials with the scenario's seed.

    ``backend="fast"`` runs the batch on the compiled core (:func:`tractionlab.sim.fast.run_batch`),
    ``"reference"`` on :func:`tractionlab.run_trials`, ``"auto"`` the fast core where it covers
    the configuration and the reference otherwise. A controller given under several names runs
    once. Returns the runs by name and the backend used.
    """
    backend = _backend(backend)
    distinct: dict[int, Any] = {}
    for name in controllers:
        distinct.setdefault(id(controllers[name]), name)
    unique = {name: controllers[name] for name in distinct.values()}
    runs: dict[Any, VariantRun] | None = None
    used = Backend.REFERENCE
    if backend in (Backend.AUTO, Backend.FAST):
        from tractionlab.sim import fast

        try:
            runs, used = _run_fast(setup_, unique, keep_errors), Backend.FAST
        except fast.NotCoveredError:
            if backend == Backend.FAST:
                raise
    if runs is None:
        runs = _run_reference(setup_, unique, keep_errors, progress)
    return {name: runs[distinct[id(ctrl)]] for name, ctrl in controllers.items()}, used


def _run_fast(setup_: StudySetup, controllers: dict[Any, CILC], keep_errors: tuple[Any, ...]) -> dict[Any, VariantRun]:
    """The runs as one batch on the compiled core (raises NotCoveredError where it does not apply)."""
    from tractionlab.sim import fast

    s = setup_.scenario
    batch = fast.run_batch(
        setup_.plant, list(controllers.values()), setup_.reference, s.trials, seeds=s.seed, keep="full", **_bounds(s)
    )
    assert batch.x is not None  # keep="full"
    y_d = setup_.reference.y_d
    return {
        name: VariantRun(
            mse=batch.mse[b],
            tracking_mse=batch.tracking_mse[b],
            max_error=batch.max_error[b],
            tracking_errors=y_d - batch.x[b] if name in keep_errors else None,
        )
        for b, name in enumerate(controllers)
    }


def _run_reference(
    setup_: StudySetup,
    controllers: dict[Any, CILC],
    keep_errors: tuple[Any, ...],
    progress: Callable[[str], None] | None,
) -> dict[Any, VariantRun]:
    """The runs one by one on :func:`tractionlab.run_trials`."""
    s = setup_.scenario
    runs = {}
    for name, ctrl in controllers.items():
        if progress is not None:
            progress(str(name))
        res = run_trials(setup_.plant, ctrl, setup_.reference, s.trials, seed=s.seed, **_bounds(s))
        runs[name] = VariantRun(
            mse=res.mse,
            tracking_mse=res.tracking_mse,
            max_error=res.max_error,
            tracking_errors=res.tracking_errors if name in keep_errors else None,
        )
    return runs


def _run_trials(backend: Backend | str, *args: Any, **kwargs: Any) -> tuple[TrialResults, Backend]:
    """:func:`run_trials` on the fast core where it covers the run (``"auto"``), or as told.

    Returns the :class:`tractionlab.TrialResults` and the backend used (the same numbers either way).
    """
    backend = _backend(backend)
    if backend in (Backend.AUTO, Backend.FAST):
        from tractionlab.sim import fast

        try:
            return fast.run_trials_fast(*args, **kwargs), Backend.FAST
        except fast.NotCoveredError:
            if backend == Backend.FAST:
                raise
    return run_trials(*args, **kwargs), Backend.REFERENCE


def learned_floor(setup_: StudySetup, controller: CILC, *, backend: Backend | str = Backend.AUTO) -> VariantRun:
    """The MSE floor of each trial: the final learned feedforward, frozen, with that trial's draws.

    ``controller`` runs the scenario's trials (learning); then the same trials are run again, with
    the same initial-state errors and noise, by the same feedback and the feedforward learned
    after the last trial kept as it is (L = 0, lam = 0). Trial ``i`` of this second run is what
    trial ``i`` would have been had learning already converged: the part of its MSE that no
    learning removes, because it does not repeat.
    """
    s = setup_.scenario
    kw: dict[str, Any] = {**_bounds(s), "seed": s.seed}
    frozen = CILC(L=0.0, lam=0.0, feedback=controller.feedback)
    learned, used = _run_trials(backend, setup_.plant, controller, setup_.reference, s.trials, **kw)
    memory = replace(learned.memory, trial=0)  # the draws of trials 1, 2, ... again
    held, _ = _run_trials(used, setup_.plant, frozen, setup_.reference, s.trials, memory=memory, **kw)
    return VariantRun(mse=held.mse, tracking_mse=held.tracking_mse, max_error=held.max_error)


def analysis(setup_: StudySetup, controller: CILC) -> ConvergenceReport:
    """The convergence analysis of the scenario's CILC on the Euler model, before any trial."""
    s = setup_.scenario
    band = np.array([max(s.initial_error[0], 1e-3) * 4.0, max(s.initial_error[1], 1e-3) * 4.0])
    return analyze_convergence(setup_.model, controller, setup_.reference, band=band, trials=s.trials, seed=s.seed)


#: The doubling grid of integral gains that :func:`tune_pid` searches, N m/(rad s).
KI_GRID: tuple[float, ...] = (0.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0, 16000.0, 32000.0)


@dataclass(frozen=True)
class PIDTuning:
    """The outcome of :func:`tune_pid`.

    Attributes
    ----------
    ki : float
        The chosen integral gain, N m/(rad s).
    mse : dict
        One trial's MSE of x1 for each candidate ki, rad^2.
    stable : dict
        Whether each candidate kept the tracking error below the reference amplitude.
    """

    ki: float
    mse: dict[float, float]
    stable: dict[float, bool]


def tune_pid(
    scenario: Scenario, ki_grid: tuple[float, ...] = KI_GRID, *, backend: Backend | str = Backend.AUTO
) -> PIDTuning:
    """Pick the PID baseline's integral gain fairly: the best one-trial MSE of x1 with a margin.

    kp and kd stay those of the scenario (the CILC feedback's low-frequency gains, L2 + L3). Over
    a doubling grid, a candidate ki counts only if twice it is still stable (a gain margin of 2 in
    ki: a tuning at the edge of instability is not one a clinic would run), where stable means the
    trial's largest tracking error stays below the reference amplitude. Of those, the one with the
    smallest one-trial MSE of x1 is chosen. This is how the default scenario's ki was chosen (a
    test checks that it still is).
    """
    grid = tuple(sorted(float(k) for k in ki_grid))
    one = scenario.replace(trials=1)
    st = setup(one)
    p = scenario.pid
    ctrls = {ki: CILC.feedback_only(PID.robot(p.kp, ki, p.kd, scenario.dt, u_max=p.u_max)) for ki in grid}
    runs, _ = run_variants(st, ctrls, backend=backend, keep_errors=())
    mse = {ki: float(runs[ki].tracking_mse[0, 0]) for ki in grid}
    stable = {ki: bool(np.isfinite(mse[ki]) and runs[ki].max_error[0, 0] < scenario.amplitude) for ki in grid}
    valid = [ki for ki in grid if stable[ki] and ((2 * ki in stable and stable[2 * ki]) or ki == 0.0)]
    if not valid:
        raise ValidationError("ki_grid", ki_grid, "a grid with at least one stable gain whose double is stable too")
    return PIDTuning(ki=min(valid, key=mse.__getitem__), mse=mse, stable=stable)


@dataclass(frozen=True, eq=False)
class Reproduction:
    """The outcome of :func:`reproduce`.

    Attributes
    ----------
    results : dict
        The ``results.json`` content.
    claims : list of Claim
        The paper's claims checked against the data.
    analysis : ConvergenceReport
        The convergence analysis.
    runs : dict
        The :class:`VariantRun` of each variant.
    files : list of Path
        Every file written.
    backend : Backend
        The core that ran the studies, ``fast`` or ``reference``.
    wall_time : float
        Seconds.
    """

    results: dict[str, Any]
    claims: list[Claim]
    analysis: ConvergenceReport
    runs: dict[str, VariantRun]
    files: list[Path] = field(default_factory=list)
    backend: Backend = Backend.FAST
    wall_time: float = 0.0


def _choices(s: Scenario) -> list[str]:
    """The scenario's values where the paper is silent, each said as what it is."""
    from tractionlab.model.robot import PAPER_ANCHOR_1, PAPER_ANCHOR_2

    r, d, leg = s.robot, s.disturbance, s.robot.leg
    anchors = f"Anchors A1 = {list(r.anchor_1)} m, A2 = {list(r.anchor_2)} m"
    if (r.anchor_1, r.anchor_2) == (PAPER_ANCHOR_1, PAPER_ANCHOR_2):
        anchors += " (the paper gives none; the defaults of the reading notes)"
    rod = abs(leg.inertia - leg.mass * leg.length**2 / 3) < 1e-12 * leg.inertia and leg.com_distance == leg.length / 2
    inertia = (
        f"Leg: {leg.mass:g} kg, {leg.length:g} m, inertia I = {leg.inertia:.4g} kg m^2, centre of mass at "
        f"{leg.com_distance:.4g} m" + (" (a slender rod; the paper gives m and L_L only)" if rod else "")
    )
    g, p = s.cilc, s.pid
    pid = f"PID: kp {p.kp:g} N m/rad, ki {p.ki:g} N m/(rad s), kd {p.kd:g} N m s/rad, output limit {p.u_max:g} N m"
    if (p.kp, p.kd) == (g.L2[0] + g.L3[0], g.L2[1] + g.L3[1]):
        pid += " (kp, kd: the CILC feedback's L2 + L3"
        tuned = "; ki as tractionlab.paper.studies.tune_pid picks it for the paper scenario)"
        pid += tuned if p.ki == PIDGains().ki else ")"
    return [
        anchors + ".",
        inertia + ".",
        f"Extension during the trials alpha = {to_deg(s.alpha):g} deg.",
        f"Reference gamma_d = {to_deg(s.amplitude):g} deg sin(2 pi t / {s.period:g} s).",
        f"Disturbance T_d: viscous {d.viscous:g} N m s/rad, Coulomb {d.coulomb:g} N m (tanh, {d.coulomb_velocity:g} "
        f"rad/s), bias {d.bias:g} N m, {d.amplitude:g} N m at {d.frequency:g} Hz; identical in every trial.",
        f"Initial-state error uniform within +-{to_deg(s.initial_error[0]):g} deg, "
        f"+-{to_deg(s.initial_error[1]):g} deg/s; output noise within +-{to_deg(s.noise[0]):g} deg, "
        f"+-{to_deg(s.noise[1]):g} deg/s; fresh in every trial, seed {s.seed}.",
        f"Simulated plant: {s.plant}"
        + (f" with {s.substeps} substeps per sample" if s.plant == "rk4" else "")
        + "; the analysis uses the paper's Euler model (eq. 48).",
        pid + ".",
        "Study 2's first structure: 'feedback only' here is L = 0, lambda = 0, L3 = 0 (no learning); the paper's "
        "text read literally (L = 0, L3 = 0, lambda as before) is reported as its own variant (paper_L0).",
        "MSE: of the tracking error y_d - x (true state, without the measurement noise). The floor of each trial "
        "(noise_floor): the same trial rerun with the final learned feedforward frozen.",
        "Cable torque sign: u = -J^T tau (cables only pull); the studies command the torque u directly.",
    ]


def _json_number(x: float) -> float | None:
    """JSON has no infinity or NaN: such a value is written as null."""
    return float(x) if np.isfinite(x) else None


def _results(s: Scenario, runs: dict[str, VariantRun], rep: ConvergenceReport, wall: float, backend: Backend) -> dict:
    study_variants = dict(STUDY_VARIANTS)
    study_variants["learning_gains"] = tuple(gain_name(L) for L in s.learning_gains)
    studies: dict[str, dict[str, Any]] = {}
    for study, names in study_variants.items():
        studies[study] = {
            name: {
                "mse_x1": runs[name].tracking_mse[:, 0].tolist(),
                "mse_x2": runs[name].tracking_mse[:, 1].tolist(),
                "mse_measured_x1": runs[name].mse[:, 0].tolist(),
                "mse_measured_x2": runs[name].mse[:, 1].tolist(),
                "max_error_x1": runs[name].max_error[:, 0].tolist(),
            }
            for name in names
        }
    return {
        "version": __version__,
        "backend": backend.value,
        "wall_time_s": wall,
        "scenario": s.to_dict(),
        "studies": studies,
        "convergence_analysis": {
            "rho_max": _json_number(rep.rho_max),
            "rho_band_max": _json_number(rep.rho_band_max),
            "condition_19": bool(rep.condition_19),
            "spectral_radius": _json_number(rep.spectral_radius),
            "norm_2": _json_number(rep.norm_2),
            "max_transient_growth": _json_number(rep.transient_growth),
            "verdict": rep.verdict,
            "code": rep.code,
        },
    }


# ---------------------------------------------------------------------------------------------
# Memory, estimated before any simulation
# ---------------------------------------------------------------------------------------------
class Job(enum.StrEnum):
    """What a memory estimate is for: the whole reproduction, one controller's run, or the analysis alone."""

    REPRODUCE = "reproduce"
    SIMULATE = "simulate"
    ANALYZE = "analyze"


#: Bytes per sample and trial of each controller's run held at once (13 float64 trajectories of
#: the trial results: states, outputs, errors, inputs, draws).
_BYTES_PER_RUN_SAMPLE = 13 * 8
#: Bytes per sample and trial whatever the controllers (the figures' lines, the summaries).
_BYTES_PER_TRIAL_SAMPLE = 4 * 8 * 13
#: Bytes per sample of a run (the reference, the model, the convergence analysis' band, the
#: figures), and of the analysis alone (measured: 12.7 KB and 0.26 KB).
_BYTES_PER_SAMPLE = 16 * 1024
_BYTES_PER_SAMPLE_ANALYSIS = 2 * 1024
#: Bytes of the interpreter, numpy, numba and matplotlib themselves.
_BYTES_BASE = 256 * 2**20


def _runs_held(scenario: Scenario, job: Job) -> int:
    """How many controllers' trials are held at once: every distinct variant and the floor's two runs."""
    if job == Job.REPRODUCE:
        return len({id(c) for c in variants(scenario).values()}) + 2
    return 1


def memory_estimate(scenario: Scenario, job: Job | str = Job.REPRODUCE) -> int:
    """The memory that ``job`` on ``scenario`` needs, bytes: an estimate from above.

    It grows as ``samples x (trials x (runs x 104 + 416) + 16 KiB)`` plus 256 MiB for the
    interpreter and its libraries, with ``runs`` the controllers whose trials are held at once
    (10 for the paper's reproduction, 1 for ``simulate``); the analysis alone needs
    ``samples x 2 KiB``. Measured peaks (resident memory) are 1.8 to 3 times lower: 0.24 GB for
    the paper's reproduction (estimate 0.45 GB), 0.48 GB for 40 trials of 60 s (estimate 1.2 GB),
    0.32 GB for ``simulate`` of 10 trials of 240 s (estimate 1.3 GB).
    """
    job = toml.choice(Job)("job", job)
    n = scenario.n_steps + 1
    if job == Job.ANALYZE:
        return _BYTES_BASE + n * _BYTES_PER_SAMPLE_ANALYSIS
    per_trial = _runs_held(scenario, job) * _BYTES_PER_RUN_SAMPLE + _BYTES_PER_TRIAL_SAMPLE
    return _BYTES_BASE + n * (scenario.trials * per_trial + _BYTES_PER_SAMPLE)


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not a POSIX system
        return None


def check_memory(scenario: Scenario, job: Job | str = Job.REPRODUCE, available: int | None = None) -> int:
    """Refuse a job whose arrays would not fit in memory (``available`` bytes, default this machine's RAM).

    Returns the estimate (bytes, :func:`memory_estimate`).
    """
    need = memory_estimate(scenario, job)
    have = _physical_memory() if available is None else int(available)
    if have is not None and need > have:
        gib = 2.0**30
        raise ValidationError(
            "scenario",
            f"{scenario.trials} trials of {scenario.n_steps} samples",
            f"a run that fits in memory: it needs about {need / gib:.3g} GiB and this machine has "
            f"{have / gib:.3g} GiB (fewer simulation.trials or a shorter simulation.duration)",
        )
    return need


# ---------------------------------------------------------------------------------------------
# The reproduction
# ---------------------------------------------------------------------------------------------
#: Figure 8-10 labels of the variants.
_FIGURE_LABELS = {
    "feedback_only": "feedback only", "paper_L0": "L = 0, L3 = 0", "no_lambda": "lambda = 0, L3 = 0",
    "no_previous_error": "L3 = 0", "cilc": "full CILC", "pid": "PID",
}  # fmt: skip


def _figures(s: Scenario, st: StudySetup, runs: dict[str, VariantRun], out: Path) -> tuple[dict[str, str], list[Path]]:
    """Figures 6-10 into ``out``: the figure keys with their PNG names, and every file written."""
    from tractionlab.viz import plotting

    figs: dict[str, str] = {}
    files: list[Path] = []
    full = runs["cilc"]
    assert full.tracking_errors is not None  # kept for "cilc"
    for key, j, label, unit in (("fig6", 0, "x1 (gamma)", "rad"), ("fig7", 1, "x2 (gamma_dot)", "rad/s")):
        paths = plotting.plot_tracking(
            st.reference.t, full.tracking_errors[..., j], full.tracking_mse[:, j], output=label, unit=unit,
            title=f"Full CILC: tracking error of {label}", stem=out / key,
        )  # fmt: skip
        files += paths
        figs[key] = paths[0].name
    groups = {
        "fig8": ("CILC structures", STUDY_VARIANTS["structures"]),
        "fig9": ("Learning gains L(k)", tuple(gain_name(L) for L in s.learning_gains)),
        "fig10": ("CILC against PID", STUDY_VARIANTS["pid"]),
    }
    for key, (title, names) in groups.items():
        series = {_FIGURE_LABELS.get(n, n): runs[n].tracking_mse[:, 0] for n in names}
        paths = plotting.plot_mse_variants(series, output="x1", unit="rad", title=title, stem=out / key)
        files += paths
        figs[key] = paths[0].name
    return figs, files


def _scenario_and_notes(scenario: Scenario | None) -> tuple[Scenario, list[str]]:
    """The scenario (default the paper's) and its warnings, those raised while reading it included."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", AnthropometryWarning)
        s = Scenario.paper() if scenario is None else scenario
    if not isinstance(s, Scenario):
        raise ValidationError("scenario", s, "a tractionlab.Scenario")
    return s, list(s.warnings) + [str(w.message) for w in caught if str(w.message) not in s.warnings]


def _claims_and_report(
    s: Scenario, results: dict[str, Any], floor: VariantRun, figs: dict[str, str], notes: list[str]
) -> tuple[list[Claim], str]:
    """Complete ``results`` (floor, claims, warnings) and render the report."""
    results["noise_floor"] = {
        "mse_x1": floor.tracking_mse[:, 0].tolist(),
        "mse_x2": floor.tracking_mse[:, 1].tolist(),
    }
    claims = check_claims(results)
    results["claims"] = [
        {"key": c.key, "statement": c.statement, "criterion": c.criterion, "verdict": c.verdict, "evidence": c.evidence}
        for c in claims
    ]
    results["warnings"] = notes
    beyond = [text for _, text in s.device_excess()]
    return claims, render_report(results, claims, figs, choices=_choices(s), warnings=notes, beyond_device=beyond)


def reproduce(
    scenario: Scenario | None = None,
    out: str | Path = "results",
    *,
    backend: Backend | str = Backend.AUTO,
    progress: bool = False,
) -> Reproduction:
    """Run the paper's three studies and the PID comparison; write figures, data and report.

    Parameters
    ----------
    scenario : Scenario, optional
        Default :meth:`Scenario.paper`.
    out : path
        Output folder: ``fig6..fig10`` (PNG and SVG), ``results.json``, ``report.md``. Checked
        (writable, not a file) before anything runs.
    backend : Backend
        Simulation core (see :func:`run_variants`).
    progress : bool
        Show a progress bar on stderr.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    backend = _backend(backend)
    out = check_output_folder(out, field="out")
    s, notes = _scenario_and_notes(scenario)
    check_memory(s, Job.REPRODUCE)
    bar = tqdm(total=4, desc="reproduce", unit="step", disable=not progress, leave=False)
    bar.set_postfix_str("simulating")
    st = setup(s)
    ctrls = variants(s)
    runs, used = run_variants(st, ctrls, backend=backend)
    floor = learned_floor(st, ctrls["cilc"], backend=used)
    bar.update()
    bar.set_postfix_str("convergence analysis")
    rep = analysis(st, ctrls["cilc"])
    bar.update()
    bar.set_postfix_str("figures")
    out.mkdir(parents=True, exist_ok=True)
    figs, files = _figures(s, st, runs, out)
    bar.update()
    bar.set_postfix_str("report")
    results = _results(s, runs, rep, time.perf_counter() - t0, used)
    claims, report = _claims_and_report(s, results, floor, figs, notes)
    files.append(write_text_atomic(out / "results.json", json.dumps(results, indent=1) + "\n"))
    files.append(write_text_atomic(out / "report.md", report))
    bar.update()
    bar.close()
    return Reproduction(
        results=results, claims=claims, analysis=rep, runs=runs, files=files, backend=used,
        wall_time=time.perf_counter() - t0,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# One controller, one run (``tractionlab simulate``) and the analysis alone (``tractionlab analyze``)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Simulation:
    """The outcome of :func:`simulate`.

    Attributes
    ----------
    summary : dict
        Plain numbers written to ``simulation.json``: per-trial MSE (tracking and measured), and
        with a traction profile the traction tracking and tension margins.
    run : object
        The :class:`tractionlab.TrialResults` (motion only) or :class:`tractionlab.TractionRun`.
    files : list of Path
        Every file written.
    """

    summary: dict[str, Any]
    run: Any
    files: list[Path]


def _controller(scenario: Scenario, name: str) -> CILC:
    known = variants(scenario)
    if name not in known:
        raise ValidationError("controller", name, f"one of {sorted(known)}")
    return known[name]


@dataclass(frozen=True, eq=False)
class _RunOutput:
    """What one run of :func:`simulate` gives to the writer: the run, summary numbers, arrays, files."""

    run: Any
    summary: dict[str, Any]
    arrays: dict[str, np.ndarray]
    files: list[Path]


def _motion_run(scenario: Scenario, st: StudySetup, ctrl: CILC) -> _RunOutput:
    run, _ = _run_trials(Backend.AUTO, st.plant, ctrl, st.reference, scenario.trials, seed=scenario.seed,
                         **_bounds(scenario))  # fmt: skip
    summary = {
        "mse_x1": run.tracking_mse[:, 0].tolist(),
        "mse_x2": run.tracking_mse[:, 1].tolist(),
        "mse_measured_x1": run.mse[:, 0].tolist(),
        "mse_measured_x2": run.mse[:, 1].tolist(),
    }
    arrays = {"t": run.t, "x": run.x, "y": run.y, "u": run.u, "u_f": run.u_f, "u_b": run.u_b}
    return _RunOutput(run, summary, arrays, [])


def _traction_run(scenario: Scenario, profile: TractionProfile, ctrl: CILC, out: Path) -> _RunOutput:
    from tractionlab.viz import plotting

    run = simulate_scenario_traction(scenario, profile, controller=ctrl)
    summary = {
        "mse_x1": run.tracking_mse[:, 0].tolist(),
        "mse_x2": run.tracking_mse[:, 1].tolist(),
        "traction": _plain(run.summary()),
    }
    arrays = {
        "t": run.t, "x": run.x, "u": run.u, "u_f": run.u_f, "u_b": run.u_b, "tensions": run.tensions,
        "traction_set": run.traction_set, "traction_spine": run.traction_spine,
        "traction_measured": run.traction_measured, "margin": run.margin,
    }  # fmt: skip
    return _RunOutput(run, summary, arrays, plotting.plot_traction_run(run, out / "traction"))


def simulate(scenario: Scenario, out: str | Path = "results/simulation", *, controller: str = "cilc") -> Simulation:
    """Run one controller of the studies on the scenario: its plots and data.

    With a ``[traction]`` table in the scenario the traction-force loop runs together with the
    motion loop (:func:`tractionlab.simulate_traction`), and the tensions, the traction force
    against its profile and the margins are reported and plotted. The output folder and the
    memory the run needs are checked before it starts.
    """
    from tractionlab.viz import plotting

    out = check_output_folder(out, field="out")
    if not isinstance(scenario, Scenario):
        raise ValidationError("scenario", scenario, "a tractionlab.Scenario")
    ctrl = _controller(scenario, controller)
    check_memory(scenario, Job.SIMULATE)
    st = setup(scenario)
    profile = scenario.traction_profile
    out.mkdir(parents=True, exist_ok=True)
    res = _motion_run(scenario, st, ctrl) if profile is None else _traction_run(scenario, profile, ctrl, out)
    summary: dict[str, Any] = {"version": __version__, "controller": controller, "scenario": scenario.to_dict()}
    summary.update(res.summary)
    if scenario.warnings:
        summary["warnings"] = list(scenario.warnings)
    files = list(res.files)
    tracking, mse = res.run.tracking_errors, res.run.tracking_mse
    for key, j, label, unit in (("tracking_x1", 0, "x1 (gamma)", "rad"), ("tracking_x2", 1, "x2 (gamma_dot)", "rad/s")):
        files += plotting.plot_tracking(
            st.reference.t, tracking[..., j], mse[:, j], output=label, unit=unit,
            title=f"{controller}: tracking error of {label}", stem=out / key,
        )  # fmt: skip
    files.append(write_npz_atomic(out / "trials.npz", res.arrays))
    files.append(write_text_atomic(out / "simulation.json", json.dumps(summary, indent=1) + "\n"))
    return Simulation(summary=summary, run=res.run, files=files)


def _plain(value: Any) -> Any:
    """JSON-ready: numpy scalars and arrays to Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _plain(x) for k, x in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(x) for x in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def analyze(scenario: Scenario, *, controller: str = "cilc") -> ConvergenceReport:
    """The convergence analysis of one of the studies' controllers (default the full CILC).

    A controller that does not learn (feedback only, PID) gets the verdict ``"no_learning"``.
    The memory the analysis needs is checked first.
    """
    if not isinstance(scenario, Scenario):
        raise ValidationError("scenario", scenario, "a tractionlab.Scenario")
    ctrl = _controller(scenario, controller)
    check_memory(scenario, Job.ANALYZE)
    return analysis(setup(scenario), ctrl)


def simulate_scenario_traction(
    scenario: Any, profile: Any = None, *, controller: Any = None, **overrides: Any
) -> TractionRun:
    """:func:`simulate_traction` with everything taken from a :class:`tractionlab.Scenario`.

    The robot, extension, disturbance, reference (``amplitude sin(2 pi t / period)``), the
    paper's CILC with the scenario's gains (or ``controller``, e.g. one of
    :func:`tractionlab.paper.studies.variants`), trials, bounds, integrator and seed; the profile is
    ``profile`` or the scenario's ``[traction]`` table. ``overrides`` go to
    :func:`simulate_traction` (``force_controller=``, ``actuators=``, ``true_robot=``, ...).

    Raises
    ------
    ValidationError
        ``traction`` when neither a profile nor a ``[traction]`` table is given.
    """
    from tractionlab.control.traction import TractionProfile

    if profile is None:
        profile = scenario.traction_profile
    if profile is None:
        raise ValidationError("traction", None, "a [traction] table in the scenario (or a profile)")
    if not isinstance(profile, TractionProfile):
        raise ValidationError("traction", profile, "a traction profile (tractionlab.ConstantTraction, ...)")
    sc = scenario
    if controller is None:
        controller = variants(sc)["cilc"]
    reference = setup(sc).reference
    kwargs: dict[str, Any] = {
        "disturbance": sc.disturbance,
        "x0_bound": sc.initial_error,
        "noise_bound": sc.noise,
        "method": sc.plant_method,
        "substeps": sc.substeps,
        "seed": sc.seed,
    }
    kwargs.update(overrides)
    return simulate_traction(sc.robot, sc.alpha, profile, controller, reference, sc.trials, **kwargs)
