"""The paper's simulation studies (section IV): build them from a scenario, run, check, report.

:func:`reproduce` is what ``tractionlab reproduce`` runs: study 1 (Figures 6-7), study 2
(Figure 8), study 3 (Figure 9) and the PID comparison (Figure 10), the convergence analysis, the
claims of the paper checked against the data, ``results.json`` and ``report.md``.

Every variant of every study is one run of the same plant with the same seed, so all variants
see the same initial-state errors, the same disturbance and the same noise draws (the paper: "for
a better comparison, initial condition error and disturbance are the same in all simulations").
The MSE reported per trial is that of the tracking error ``y_d - C X`` (the true state, without
the measurement noise that the controller sees), for x1 and x2.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tractionlab.control.convergence import ConvergenceReport, analyze_convergence
from tractionlab.control.ilc import CILC, PID
from tractionlab.core.files import write_npz_atomic, write_text_atomic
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
from tractionlab.sim.trials import run_trials

__all__ = [
    "PIDTuning",
    "Reproduction",
    "Simulation",
    "StudySetup",
    "VariantRun",
    "analyze",
    "reproduce",
    "run_variants",
    "setup",
    "simulate",
    "simulate_scenario_traction",
    "tune_pid",
    "variants",
]

Backend = Literal["auto", "fast", "reference"]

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
    plant = RobotPlant(leg, dt=scenario.dt, method=scenario.plant, substeps=scenario.substeps)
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
        kw = {"L": g.L, "lam": g.lam, "L2": g.L2, "L3": g.L3, "rate": g.rise, **changes}
        return CILC.paper(scenario.dt, **kw)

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

    Attributes
    ----------
    mse : numpy.ndarray
        MSE of the tracking error ``y_d - C X`` per trial and output, ``(trials, 2)``.
    mse_measured : numpy.ndarray
        MSE of the measured error ``y_d - y`` (noise included), ``(trials, 2)``.
    max_error : numpy.ndarray
        Largest measured error per trial and output, ``(trials, 2)``.
    tracking_errors : numpy.ndarray or None
        ``y_d - C X`` over time, ``(trials, N + 1, 2)``, where kept.
    """

    mse: np.ndarray
    mse_measured: np.ndarray
    max_error: np.ndarray
    tracking_errors: np.ndarray | None = None


def run_variants(
    setup_: StudySetup,
    controllers: dict[str, CILC],
    *,
    backend: Backend = "auto",
    keep_errors: tuple[str, ...] = ("cilc",),
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[str, VariantRun], str]:
    """Run every controller for ``scenario.trials`` trials with the scenario's seed.

    ``backend="fast"`` runs the batch on the compiled core (:func:`tractionlab.sim.fast.run_batch`),
    ``"reference"`` on :func:`tractionlab.run_trials`, ``"auto"`` the fast core where it covers
    the configuration and the reference otherwise. Returns the runs and the backend used.
    """
    s = setup_.scenario
    kw = {
        "x0_bound": np.asarray(s.initial_error),
        "noise_bound": np.asarray(s.noise),
    }
    names = list(dict.fromkeys(controllers))
    distinct: dict[int, str] = {}
    for name in names:
        distinct.setdefault(id(controllers[name]), name)
    unique = list(distinct.values())
    runs: dict[str, VariantRun] = {}
    used = backend
    if backend in ("auto", "fast"):
        from tractionlab.sim import fast

        try:
            batch = fast.run_batch(
                setup_.plant, [controllers[n] for n in unique], setup_.reference, s.trials, seeds=s.seed,
                keep="full", **kw,
            )  # fmt: skip
            used = "fast"
            y_d = setup_.reference.y_d
            for b, name in enumerate(unique):
                errors = y_d - batch.x[b]
                runs[name] = VariantRun(
                    mse=batch.tracking_mse[b],
                    mse_measured=batch.mse[b],
                    max_error=batch.max_error[b],
                    tracking_errors=errors if name in keep_errors else None,
                )
        except fast.NotCoveredError:
            if backend == "fast":
                raise
            used = "reference"
    if used == "reference":
        for name in unique:
            if progress is not None:
                progress(name)
            res = run_trials(setup_.plant, controllers[name], setup_.reference, s.trials, seed=s.seed, **kw)
            runs[name] = VariantRun(
                mse=res.tracking_mse,
                mse_measured=res.mse,
                max_error=res.max_error,
                tracking_errors=res.tracking_errors if name in keep_errors else None,
            )
    return {name: runs[distinct[id(controllers[name])]] for name in names}, used


def _run_trials(backend: Backend, *args: Any, **kwargs: Any) -> tuple[Any, str]:
    """:func:`run_trials` on the fast core where it covers the run (``"auto"``), or as told.

    Returns the :class:`tractionlab.TrialResults` and the backend used (the same numbers either way).
    """
    if backend in ("auto", "fast"):
        from tractionlab.sim import fast

        try:
            return fast.run_trials_fast(*args, **kwargs), "fast"
        except fast.NotCoveredError:
            if backend == "fast":
                raise
    return run_trials(*args, **kwargs), "reference"


def learned_floor(setup_: StudySetup, controller: CILC, *, backend: Backend = "auto") -> VariantRun:
    """The MSE floor of each trial: the final learned feedforward, frozen, with that trial's draws.

    ``controller`` runs the scenario's trials (learning); then the same trials are run again, with
    the same initial-state errors and noise, by the same feedback and the feedforward learned
    after the last trial kept as it is (L = 0, lam = 0). Trial ``i`` of this second run is what
    trial ``i`` would have been had learning already converged: the part of its MSE that no
    learning removes, because it does not repeat.
    """
    s = setup_.scenario
    kw = {"x0_bound": np.asarray(s.initial_error), "noise_bound": np.asarray(s.noise), "seed": s.seed}
    frozen = CILC(L=0.0, lam=0.0, feedback=controller.feedback)
    learned, used = _run_trials(backend, setup_.plant, controller, setup_.reference, s.trials, **kw)
    memory = replace(learned.memory, trial=0)  # the draws of trials 1, 2, ... again
    held, _ = _run_trials(used, setup_.plant, frozen, setup_.reference, s.trials, memory=memory, **kw)
    return VariantRun(mse=held.tracking_mse, mse_measured=held.mse, max_error=held.max_error)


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


def tune_pid(scenario: Scenario, ki_grid: tuple[float, ...] = KI_GRID, *, backend: Backend = "auto") -> PIDTuning:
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
    mse = {ki: float(runs[ki].mse[0, 0]) for ki in grid}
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
    backend : str
        ``"fast"`` or ``"reference"``.
    wall_time : float
        Seconds.
    """

    results: dict[str, Any]
    claims: list[Claim]
    analysis: ConvergenceReport
    runs: dict[str, VariantRun]
    files: list[Path] = field(default_factory=list)
    backend: str = "fast"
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


def _results(s: Scenario, runs: dict[str, VariantRun], rep: ConvergenceReport, wall: float, backend: str) -> dict:
    study_variants = dict(STUDY_VARIANTS)
    study_variants["learning_gains"] = tuple(gain_name(L) for L in s.learning_gains)
    studies: dict[str, dict[str, Any]] = {}
    for study, names in study_variants.items():
        studies[study] = {
            name: {
                "mse_x1": runs[name].mse[:, 0].tolist(),
                "mse_x2": runs[name].mse[:, 1].tolist(),
                "mse_measured_x1": runs[name].mse_measured[:, 0].tolist(),
                "mse_measured_x2": runs[name].mse_measured[:, 1].tolist(),
                "max_error_x1": runs[name].max_error[:, 0].tolist(),
            }
            for name in names
        }
    return {
        "version": __version__,
        "backend": backend,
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


def reproduce(
    scenario: Scenario | None = None,
    out: str | Path = "results",
    *,
    backend: Backend = "auto",
    progress: bool = False,
) -> Reproduction:
    """Run the paper's three studies and the PID comparison; write figures, data and report.

    Parameters
    ----------
    scenario : Scenario, optional
        Default :meth:`Scenario.paper`.
    out : path
        Output folder: ``fig6..fig10`` (PNG and SVG), ``results.json``, ``report.md``.
    backend : {"auto", "fast", "reference"}
        Simulation core (see :func:`run_variants`).
    progress : bool
        Show a progress bar on stderr.
    """
    from tqdm import tqdm

    from tractionlab.viz import plotting

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", AnthropometryWarning)
        s = Scenario.paper() if scenario is None else scenario
    if not isinstance(s, Scenario):
        raise ValidationError("scenario", s, "a tractionlab.Scenario")
    notes = list(s.warnings) + [str(w.message) for w in caught if str(w.message) not in s.warnings]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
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
    t = st.reference.t
    figs: dict[str, str] = {}
    files: list[Path] = []
    full = runs["cilc"]
    assert full.tracking_errors is not None
    for key, j, label, unit in (("fig6", 0, "x1 (gamma)", "rad"), ("fig7", 1, "x2 (gamma_dot)", "rad/s")):
        paths = plotting.plot_tracking(
            t, full.tracking_errors[..., j], full.mse[:, j], output=label, unit=unit,
            title=f"Full CILC: tracking error of {label}", stem=out / key,
        )  # fmt: skip
        files += paths
        figs[key] = paths[0].name
    labels = {
        "feedback_only": "feedback only", "paper_L0": "L = 0, L3 = 0", "no_lambda": "lambda = 0, L3 = 0",
        "no_previous_error": "L3 = 0", "cilc": "full CILC", "pid": "PID",
    }  # fmt: skip
    groups = {
        "fig8": ("CILC structures", STUDY_VARIANTS["structures"]),
        "fig9": ("Learning gains L(k)", tuple(gain_name(L) for L in s.learning_gains)),
        "fig10": ("CILC against PID", STUDY_VARIANTS["pid"]),
    }
    for key, (title, names) in groups.items():
        paths = plotting.plot_mse_variants(
            {labels.get(n, n): runs[n].mse[:, 0] for n in names}, output="x1", unit="rad", title=title, stem=out / key
        )
        files += paths
        figs[key] = paths[0].name
    bar.update()
    bar.set_postfix_str("report")
    wall = time.perf_counter() - t0
    results = _results(s, runs, rep, wall, used)
    results["noise_floor"] = {
        "mse_x1": floor.mse[:, 0].tolist(),
        "mse_x2": floor.mse[:, 1].tolist(),
    }
    claims = check_claims(results)
    results["claims"] = [
        {"key": c.key, "statement": c.statement, "criterion": c.criterion, "verdict": c.verdict, "evidence": c.evidence}
        for c in claims
    ]
    results["warnings"] = notes
    files.append(write_text_atomic(out / "results.json", json.dumps(results, indent=1) + "\n"))
    report = render_report(results, claims, figs, choices=_choices(s), warnings=notes)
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


def simulate(scenario: Scenario, out: str | Path = "results/simulation", *, controller: str = "cilc") -> Simulation:
    """Run one controller of the studies on the scenario: its plots and data.

    With a ``[traction]`` table in the scenario the traction-force loop runs together with the
    motion loop (:func:`tractionlab.simulate_traction`), and the tensions, the traction force
    against its profile and the margins are reported and plotted.
    """
    from tractionlab.viz import plotting

    ctrl = _controller(scenario, controller)
    st = setup(scenario)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    kw = {"x0_bound": np.asarray(scenario.initial_error), "noise_bound": np.asarray(scenario.noise)}
    summary: dict[str, Any] = {"version": __version__, "controller": controller, "scenario": scenario.to_dict()}
    profile = scenario.traction_profile
    if profile is None:
        run, _ = _run_trials("auto", st.plant, ctrl, st.reference, scenario.trials, seed=scenario.seed, **kw)
        tracking = run.tracking_errors
        mse = run.tracking_mse
        summary["mse_x1"] = mse[:, 0].tolist()
        summary["mse_x2"] = mse[:, 1].tolist()
        summary["mse_measured_x1"] = run.mse[:, 0].tolist()
        summary["mse_measured_x2"] = run.mse[:, 1].tolist()
        arrays = {"t": run.t, "x": run.x, "y": run.y, "u": run.u, "u_f": run.u_f, "u_b": run.u_b}
    else:
        run = simulate_scenario_traction(scenario, profile, controller=ctrl)
        tracking = run.tracking_errors
        mse = run.tracking_mse
        summary["mse_x1"] = mse[:, 0].tolist()
        summary["mse_x2"] = mse[:, 1].tolist()
        summary["traction"] = _plain(run.summary())
        arrays = {
            "t": run.t, "x": run.x, "u": run.u, "u_f": run.u_f, "u_b": run.u_b, "tensions": run.tensions,
            "traction_set": run.traction_set, "traction_spine": run.traction_spine,
            "traction_measured": run.traction_measured, "margin": run.margin,
        }  # fmt: skip
        files += plotting.plot_traction_run(run, out / "traction")
    for key, j, label, unit in (("tracking_x1", 0, "x1 (gamma)", "rad"), ("tracking_x2", 1, "x2 (gamma_dot)", "rad/s")):
        files += plotting.plot_tracking(
            st.reference.t, tracking[..., j], mse[:, j], output=label, unit=unit,
            title=f"{controller}: tracking error of {label}", stem=out / key,
        )  # fmt: skip
    files.append(write_npz_atomic(out / "trials.npz", arrays))
    files.append(write_text_atomic(out / "simulation.json", json.dumps(summary, indent=1) + "\n"))
    return Simulation(summary=summary, run=run, files=files)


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
    """
    ctrl = _controller(scenario, controller)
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
        "method": sc.plant,
        "substeps": sc.substeps,
        "seed": sc.seed,
    }
    kwargs.update(overrides)
    return simulate_traction(sc.robot, sc.alpha, profile, controller, reference, sc.trials, **kwargs)
