"""The sweep file: a population of patients, controllers with gain grids, the plant, trials and seeds.

A sweep file is TOML (``examples/sweep.toml`` is a commented one). The physics tables have the
layout of the scenario file (``tractionlab scenario``): ``[simulation]``, ``[reference]``,
``[disturbance]``, ``[uncertainty]`` and the top-level ``seed``; every key of them is required,
so that a sweep file records everything that was run. Then:

* ``[population]``: ``kind = "random"`` (``size`` patients drawn with ``seed``) or ``"grid"``
  (every combination of the listed values), and one table per factor: ``sex``, ``body_mass`` (kg),
  ``height`` (m), ``spine_stiffness`` (N/m), ``disturbance_level`` (the factor on the torques of
  ``T_d``: viscous, Coulomb, bias and periodic). A factor is ``{values = [...]}`` (``weights``
  optional, random populations only), ``{distribution = "uniform", low, high}`` or
  ``{distribution = "normal", mean, std, low, high}`` (truncated to ``[low, high]``).
* ``[[controllers]]``: each with a unique ``name`` and a ``kind``: ``"cilc"`` (eq. 17 with the
  feedback of eq. 50; grids ``L = [[l1, l2], ...]`` and ``lam = [...]``; ``rate``, ``L2``,
  ``L3``) or ``"pid"`` (grids ``kp``, ``ki``, ``kd``; ``u_max``). A controller's gain points are
  the product of its grids, in the order written.
* ``[analysis]`` (optional): ``theory`` (default true) runs :func:`tractionlab.analyze_convergence`
  for each patient and CILC gain point, with its ``window`` and ``windows``.
* ``[outcome]`` (optional): ``rms_tolerance_deg`` (default 0.05), the RMS tracking error of
  ``gamma`` at or below which a run counts as converged.
* ``[sweep]`` (optional): ``name``, ``chunk_patients`` (patients per task; default from the work
  per patient, see :func:`tractionlab.sweep.work.chunk_size`).

Angles are degrees in the file and radians in the objects. Every bad field raises one
:class:`~tractionlab.ValidationError` naming it by its full dotted path.
"""

from __future__ import annotations

import enum
import hashlib
import itertools
import json
import math
import os
from dataclasses import dataclass
from typing import Any

from tractionlab.control.ilc import CILC, PID
from tractionlab.core import toml
from tractionlab.core import validation as v
from tractionlab.core.files import read_toml
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import Disturbance

__all__ = [
    "ControllerKind",
    "ControllerSpec",
    "Distribution",
    "Factor",
    "GainPoint",
    "PlantModel",
    "PopulationKind",
    "PopulationSpec",
    "SweepSpec",
    "load_sweep",
    "parse_sweep",
]


class PlantModel(enum.StrEnum):
    """The simulated plant: the paper's leg (eq. 47) by RK4 with substeps, or its Euler model (eq. 48)."""

    RK4 = "rk4"
    EULER = "euler"


class ControllerKind(enum.StrEnum):
    """A controller family of the sweep."""

    CILC = "cilc"
    PID = "pid"


class PopulationKind(enum.StrEnum):
    """How the population is made: drawn at random, or every combination of listed values."""

    RANDOM = "random"
    GRID = "grid"


class Distribution(enum.StrEnum):
    """The law of one patient factor."""

    VALUES = "values"
    UNIFORM = "uniform"
    NORMAL = "normal"


#: The factors of a patient, in the order they are drawn, and the range of each; a population
#: has ``body_mass`` or ``bmi`` (then ``body_mass = bmi * height**2``), not both.
FACTORS: dict[str, tuple[float, float, str]] = {
    "sex": (math.nan, math.nan, ""),
    "body_mass": (20.0, 300.0, "kg"),
    "bmi": (10.0, 80.0, "kg/m^2"),
    "height": (1.0, 2.5, "m"),
    "spine_stiffness": (1.0, 1.0e7, "N/m"),
    "disturbance_level": (0.0, 100.0, ""),
}
SEXES = ("male", "female")


@dataclass(frozen=True)
class Factor:
    """The law of one patient factor (see the module docstring).

    Attributes
    ----------
    distribution : Distribution
    values : tuple
        The listed values (``VALUES``): strings for ``sex``, numbers otherwise, in the factor's unit.
    weights : tuple of float or None
        Probabilities of the values in a random population (normalised; None: equal).
    low, high : float
        Range of ``UNIFORM`` and the truncation of ``NORMAL``.
    mean, std : float
        Of ``NORMAL`` (before truncation).
    """

    distribution: Distribution
    values: tuple[Any, ...] = ()
    weights: tuple[float, ...] | None = None
    low: float = math.nan
    high: float = math.nan
    mean: float = math.nan
    std: float = math.nan


@dataclass(frozen=True)
class PopulationSpec:
    """The patients: ``kind``, their number and seed, and the law of each factor (:data:`FACTORS`)."""

    kind: PopulationKind
    size: int
    seed: int
    factors: dict[str, Factor]


@dataclass(frozen=True)
class GainPoint:
    """One gain point of one controller; the gains of the other family are NaN.

    Attributes
    ----------
    controller : str
        The controller's name.
    kind : ControllerKind
    index : int
        Its place in the controller's grid.
    l1, l2 : float
        CILC learning gain ``L`` (eq. 17), before the ramp.
    lam : float
        CILC weight of the last trial's feedback.
    kp, ki, kd : float
        PID gains on ``gamma``, N m/rad, N m/(rad s), N m s/rad.
    """

    controller: str
    kind: ControllerKind
    index: int
    l1: float = math.nan
    l2: float = math.nan
    lam: float = math.nan
    kp: float = math.nan
    ki: float = math.nan
    kd: float = math.nan

    @property
    def label(self) -> str:
        """``"cilc L=[100,70] lam=0.4"``, ``"pid kp=360 ki=4000 kd=144"``."""
        if self.kind is ControllerKind.CILC:
            return f"{self.controller} L=[{self.l1:g},{self.l2:g}] lam={self.lam:g}"
        return f"{self.controller} kp={self.kp:g} ki={self.ki:g} kd={self.kd:g}"


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the sweep and its gain grid.

    Attributes
    ----------
    name : str
    kind : ControllerKind
    grid : dict of str to tuple
        The grid of each swept gain: ``L`` (pairs) and ``lam`` for CILC; ``kp``, ``ki``, ``kd``
        for PID.
    fixed : dict of str to Any
        ``rate`` (1/s), ``L2``, ``L3`` for CILC; ``u_max`` (N m) for PID.
    """

    name: str
    kind: ControllerKind
    grid: dict[str, tuple[Any, ...]]
    fixed: dict[str, Any]

    def points(self) -> tuple[GainPoint, ...]:
        """The gain points, the product of the grids in the order written.

        Returns
        -------
        tuple of GainPoint
            Every combination of the grids.
        """
        keys = list(self.grid)
        out = []
        for i, combo in enumerate(itertools.product(*(self.grid[k] for k in keys))):
            values = dict(zip(keys, combo, strict=True))
            if self.kind is ControllerKind.CILC:
                L = values["L"]
                out.append(GainPoint(self.name, self.kind, i, l1=L[0], l2=L[1], lam=values["lam"]))
            else:
                out.append(GainPoint(self.name, self.kind, i, kp=values["kp"], ki=values["ki"], kd=values["kd"]))
        return tuple(out)

    def build(self, point: GainPoint, dt: float) -> CILC:
        """The controller of one gain point (sample time ``dt``, s).

        Parameters
        ----------
        point : GainPoint
            One of :meth:`points`.
        dt : float
            The sample time, s.

        Returns
        -------
        CILC
            The controller.
        """
        if self.kind is ControllerKind.CILC:
            f = self.fixed
            return CILC.paper(dt, L=(point.l1, point.l2), lam=point.lam, L2=f["L2"], L3=f["L3"], rate=f["rate"])
        pid = PID.robot(point.kp, point.ki, point.kd, dt, u_max=self.fixed["u_max"])
        return CILC.feedback_only(pid)


@dataclass(frozen=True)
class SweepSpec:
    """A whole sweep (see the module docstring); build it with :func:`load_sweep` or :func:`parse_sweep`.

    Attributes
    ----------
    name : str
    seed : int
        Seed of the trial draws: patient ``i`` runs with seed ``seed + i``, for every controller
        and gain (common random numbers).
    plant : PlantModel
    dt : float
        Sample time, s.
    n_steps : int
        Samples per trial.
    trials : int
    substeps : int
        RK4 steps per sample.
    alpha : float
        Extension held, rad.
    amplitude, period : float
        Reference ``gamma_d = amplitude sin(2 pi t / period)``, rad and s.
    disturbance : Disturbance
        ``T_d`` at disturbance level 1.
    initial_error, noise : tuple of 2 floats
        Bounds of the initial-state error and of the output noise (rad, rad/s).
    population : PopulationSpec
    controllers : tuple of ControllerSpec
    theory : bool
        Run the convergence analysis for each patient and CILC gain point.
    window, windows : int
        Its analysis windows (:func:`tractionlab.analyze_convergence`).
    rms_tolerance : float
        RMS tracking error of gamma at or below which a trial counts as converged, rad.
    chunk_patients : int or None
        Patients per task (None: from the work per patient).
    data : dict
        The file's tables as read (written next to the results; their hash is :attr:`fingerprint`).
    """

    name: str
    seed: int
    plant: PlantModel
    dt: float
    n_steps: int
    trials: int
    substeps: int
    alpha: float
    amplitude: float
    period: float
    disturbance: Disturbance
    initial_error: tuple[float, float]
    noise: tuple[float, float]
    population: PopulationSpec
    controllers: tuple[ControllerSpec, ...]
    theory: bool
    window: int
    windows: int
    rms_tolerance: float
    chunk_patients: int | None
    data: dict[str, Any]

    @property
    def points(self) -> tuple[GainPoint, ...]:
        """Every gain point of every controller, in the file's order."""
        return tuple(p for c in self.controllers for p in c.points())

    @property
    def fingerprint(self) -> str:
        """SHA-256 of the file's tables (canonical JSON): the identity of a sweep for resuming."""
        text = json.dumps(self.data, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def controller(self, name: str) -> ControllerSpec:
        """The controller named ``name``.

        Parameters
        ----------
        name : str
            A name of ``[[controllers]]``.

        Returns
        -------
        ControllerSpec
            That controller.
        """
        for c in self.controllers:
            if c.name == name:
                return c
        raise ValidationError("controller", name, "one of " + ", ".join(c.name for c in self.controllers))


def load_sweep(path: str | os.PathLike[str]) -> SweepSpec:
    """Read a sweep file; any bad field raises one :class:`ValidationError` naming it.

    Parameters
    ----------
    path : str or os.PathLike
        The sweep's TOML file.

    Returns
    -------
    SweepSpec
        The sweep.
    """
    return parse_sweep(read_toml(path))


def parse_sweep(data: dict[str, Any]) -> SweepSpec:
    """Build a :class:`SweepSpec` from the tables of a sweep file.

    Parameters
    ----------
    data : dict
        The parsed TOML document.

    Returns
    -------
    SweepSpec
        The sweep.
    """
    top = toml.Table(data)
    seed = top.get("seed", toml.whole(0, 2**62))
    sim = _simulation(top.required_table("simulation"))
    ref = top.required_table("reference")
    amplitude = ref.get("amplitude_deg", toml.number(0.0, 15.0, "deg", low_open=True))
    period = ref.get("period", toml.number(0.0, math.inf, "s", low_open=True))
    ref.done()
    disturbance = _disturbance(top.required_table("disturbance"))
    unc = top.required_table("uncertainty")
    nonneg = toml.number(0.0)
    initial_error = (deg(unc.get("initial_error_deg", nonneg)), deg(unc.get("initial_rate_error_deg_s", nonneg)))
    noise = (deg(unc.get("noise_deg", nonneg)), deg(unc.get("noise_rate_deg_s", nonneg)))
    unc.done()
    population = _population(top.required_table("population"))
    controllers = _controllers(top.raw("controllers"))
    analysis = top.table("analysis") or toml.Table({}, "analysis")
    theory = analysis.get("theory", _boolean, True)
    window = analysis.get("window", toml.whole(1, 1_000_000), 400)
    windows = analysis.get("windows", toml.whole(1, 1000), 2)
    analysis.done()
    outcome = top.table("outcome") or toml.Table({}, "outcome")
    tolerance = deg(outcome.get("rms_tolerance_deg", toml.number(0.0, 90.0, "deg", low_open=True), 0.05))
    outcome.done()
    run = top.table("sweep") or toml.Table({}, "sweep")
    name = run.get("name", toml.text(200, "a name (non-empty text)"), "sweep")
    chunk = run.get("chunk_patients", toml.whole(1, 1_000_000), None)
    run.done()
    top.done()
    return SweepSpec(
        name=name, seed=seed, disturbance=disturbance, amplitude=deg(amplitude), period=period,
        initial_error=initial_error, noise=noise, population=population, controllers=controllers, theory=theory,
        window=window, windows=windows, rms_tolerance=tolerance, chunk_patients=chunk, data=data, **sim,
    )  # fmt: skip


def _boolean(field: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValidationError(field, value, "true or false")
    return value


def _simulation(sim: toml.Table) -> dict[str, Any]:
    dt = sim.get("dt", toml.number(0.0, 0.1, "s", low_open=True))
    duration = sim.get("duration", toml.number(0.0, math.inf, "s", low_open=True))
    n = round(duration / dt)
    if n < 2 or abs(n * dt - duration) > 1e-9 * duration or n > 2_000_000:
        raise ValidationError(sim.name("duration"), duration, f"a whole number in [2, 2000000] of samples dt = {dt} s")
    out = {
        "dt": dt,
        "n_steps": n,
        "trials": sim.get("trials", toml.whole(1, 10_000)),
        "alpha": deg(sim.get("alpha_deg", toml.number(0.0, 50.0, "deg"))),
        "plant": sim.get("plant", toml.choice(PlantModel)),
        "substeps": sim.get("substeps", toml.whole(1, 1000)),
    }
    sim.done()
    return out


def _disturbance(dist: toml.Table) -> Disturbance:
    keys = ("viscous", "coulomb", "coulomb_velocity", "bias", "amplitude", "frequency", "phase")
    values = {k: dist.get(k, v.real) for k in keys}
    dist.done()
    return Disturbance(**values)  # its checks name the fields disturbance.<key>


def _population(pop: toml.Table) -> PopulationSpec:
    kind = pop.get("kind", toml.choice(PopulationKind))
    seed = pop.get("seed", toml.whole(0, 2**62))
    size = 0
    if kind is PopulationKind.RANDOM:
        size = pop.get("size", toml.whole(1, 100_000_000))
    elif pop.has("size"):
        raise ValidationError(pop.name("size"), pop.raw("size"), "no size: a grid has one patient per combination")
    mass = "bmi" if pop.has("bmi") else "body_mass"
    if mass == "bmi" and pop.has("body_mass"):
        raise ValidationError(pop.name("bmi"), pop.raw("bmi"), "no bmi: body_mass is given (give one of the two)")
    names = [name for name in FACTORS if name in ("sex", mass, "height", "spine_stiffness", "disturbance_level")]
    factors = {name: _factor(pop.required_table(name), name, kind) for name in names}
    pop.done()
    if mass == "bmi":
        _check_bmi(pop.name("bmi"), factors["bmi"], factors["height"])
    if kind is PopulationKind.GRID:
        size = math.prod(len(f.values) for f in factors.values())
        if size > 100_000_000:
            raise ValidationError(pop.name("kind"), "grid", f"at most 100,000,000 combinations, got {size}")
    return PopulationSpec(kind=kind, size=size, seed=seed, factors=factors)


def _extremes(f: Factor) -> tuple[float, float]:
    if f.distribution is Distribution.VALUES:
        return min(f.values), max(f.values)
    return f.low, f.high


def _check_bmi(name: str, bmi: Factor, height: Factor) -> None:
    """Refuse a BMI range that, with the heights, gives body masses outside [20, 300] kg."""
    (b0, b1), (h0, h1) = _extremes(bmi), _extremes(height)
    lo, hi = b0 * h0 * h0, b1 * h1 * h1
    if lo < FACTORS["body_mass"][0] or hi > FACTORS["body_mass"][1]:
        raise ValidationError(
            name,
            (b0, b1),
            f"a BMI range that with the heights gives body masses in [20, 300] kg, not [{lo:.4g}, {hi:.4g}]",
        )


def _factor(tab: toml.Table, name: str, kind: PopulationKind) -> Factor:
    lo, hi, unit = FACTORS[name]
    if name == "sex" or tab.has("values"):
        factor = _values(tab, name, kind)
    elif kind is PopulationKind.GRID:
        raise ValidationError(tab.name("values"), None, 'a list of values (population.kind = "grid")')
    else:
        law = tab.get("distribution", toml.choice(Distribution))
        inside = toml.number(lo, hi, unit)
        low, high = tab.get("low", inside), tab.get("high", inside)
        v.ordered(tab.name("low"), low, high)
        if law is Distribution.NORMAL:
            mean = tab.get("mean", toml.number(-1e12, 1e12, unit))
            std = tab.get("std", toml.number(0.0, 1e12, unit, low_open=True))
            factor = Factor(law, low=low, high=high, mean=mean, std=std)
        elif law is Distribution.UNIFORM:
            factor = Factor(law, low=low, high=high)
        else:
            raise ValidationError(tab.name("distribution"), law.value, '"uniform" or "normal" (or give values)')
    tab.done()
    return factor


def _values(tab: toml.Table, name: str, kind: PopulationKind) -> Factor:
    raw = tab.get("values", lambda f, x: x)
    if not isinstance(raw, list) or not 1 <= len(raw) <= 100_000:
        raise ValidationError(tab.name("values"), raw, "a list of 1 to 100000 values")
    if name == "sex":
        for i, s in enumerate(raw):
            if s not in SEXES:
                raise ValidationError(f"{tab.name('values')}[{i}]", s, '"male" or "female"')
        values: tuple[Any, ...] = tuple(raw)
    else:
        lo, hi, unit = FACTORS[name]
        check = toml.number(lo, hi, unit)
        values = tuple(check(f"{tab.name('values')}[{i}]", x) for i, x in enumerate(raw))
    weights = None
    if tab.has("weights"):
        if kind is PopulationKind.GRID:
            raise ValidationError(tab.name("weights"), tab.raw("weights"), "no weights in a grid (every value is used)")
        w = tab.raw("weights")
        if not isinstance(w, list) or len(w) != len(values):
            raise ValidationError(tab.name("weights"), w, f"a list of {len(values)} weights, one per value")
        weights = tuple(v.nonnegative(f"{tab.name('weights')}[{i}]", x) for i, x in enumerate(w))
        if sum(weights) <= 0.0:
            raise ValidationError(tab.name("weights"), w, "weights with a positive sum")
        weights = tuple(x / sum(weights) for x in weights)
    return Factor(Distribution.VALUES, values=values, weights=weights)


def _controllers(raw: Any) -> tuple[ControllerSpec, ...]:
    if not isinstance(raw, list) or not 1 <= len(raw) <= 64:
        raise ValidationError("controllers", raw, "1 to 64 [[controllers]] tables")
    out: list[ControllerSpec] = []
    for i, item in enumerate(raw):
        spec = _controller(toml.Table(item, f"controllers[{i}]"))
        if any(c.name == spec.name for c in out):
            raise ValidationError(f"controllers[{i}].name", spec.name, "a name no other controller has")
        out.append(spec)
    return tuple(out)


def _controller(tab: toml.Table) -> ControllerSpec:
    name = tab.get("name", toml.text(64, "a name (non-empty text, at most 64 characters)"))
    kind = tab.get("kind", toml.choice(ControllerKind))
    grid: dict[str, tuple[Any, ...]]
    if kind is ControllerKind.CILC:
        grid = {"L": tab.get("L", _grid(_pair)), "lam": tab.get("lam", _grid(v.real))}
        fixed = {
            "rate": tab.get("rate", toml.number(0.0, math.inf, "1/s", low_open=True)),
            "L2": tab.get("L2", _pair),
            "L3": tab.get("L3", _pair),
        }
    else:
        gain = _grid(toml.number(0.0, 1e12))
        grid = {"kp": tab.get("kp", gain), "ki": tab.get("ki", gain), "kd": tab.get("kd", gain)}
        fixed = {"u_max": tab.get("u_max", toml.number(0.0, math.inf, "N m", low_open=True))}
    tab.done()
    if math.prod(len(g) for g in grid.values()) > 10_000:
        raise ValidationError(tab.name("kind"), kind.value, "at most 10,000 gain points per controller")
    return ControllerSpec(name=name, kind=kind, grid=grid, fixed=fixed)


def _pair(field: str, value: Any) -> tuple[float, float]:
    x = v.vector(field, value, 2)
    return (x[0], x[1])


def _grid(check: Any) -> Any:
    def grid(field: str, value: Any) -> tuple[Any, ...]:
        if not isinstance(value, list) or not 1 <= len(value) <= 10_000:
            raise ValidationError(field, value, "a list of 1 to 10000 values (the grid)")
        return tuple(check(f"{field}[{i}]", x) for i, x in enumerate(value))

    return grid
