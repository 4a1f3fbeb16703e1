"""Scenarios: every parameter of a simulation study, as validated data read from TOML.

The paper's scenario ships as ``tractionlab/paper/data/paper.toml`` (with each open choice of the
paper documented in a comment); :meth:`Scenario.paper` reads it, so the file is the single
source of the defaults. ``tractionlab scenario --out FILE`` writes a copy to edit.

Angles are degrees in the file and radians in the object (converted by the strict reader,
:mod:`tractionlab.core.toml`). A study may explore gains, noise and references a prescription
would refuse, but not the device's physical bounds (:mod:`tractionlab.model.device`) unless the
file says so with ``beyond_device_bounds = true``; then every warning and the report say so too.

A ``[plant]`` table (the MuJoCo plant's parameters, :func:`tractionlab.model.mujoco.plant_parameters_from_dict`)
is the plant of ``tractionlab robustness``'s "all together" condition; the studies of ``reproduce``,
``simulate`` and ``analyze`` run on the paper's rigid plant whatever it says (:attr:`Scenario.warnings`
says so when the table is given).
"""

from __future__ import annotations

import os
import tomllib
import warnings
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from tractionlab.control.ilc import CILCGains
from tractionlab.control.traction import TractionProfile, traction_profile_from_dict
from tractionlab.core import toml
from tractionlab.core import validation as v
from tractionlab.core.files import read_toml, write_toml_atomic
from tractionlab.core.toml import Table
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.device import DEVICE_EXTENSION, DEVICE_SIDE_BENDING, DEVICE_TENSION_MAX
from tractionlab.model.dynamics import Disturbance, Integrator
from tractionlab.model.mujoco.params import PlantParameters, plant_parameters_from_dict
from tractionlab.model.robot import AnthropometryWarning, Robot

__all__ = ["PIDGains", "Scenario", "default_scenario_text"]


_DEFAULT_INITIAL_ERROR = (deg(0.5), deg(1.0))  # rad, rad/s
_DEFAULT_NOISE = (deg(0.02), deg(0.2))  # rad, rad/s
_DEFAULT_LEARNING_GAINS = ((50.0, 25.0), (100.0, 70.0), (200.0, 140.0))
_DISTURBANCE_KEYS = ("viscous", "coulomb", "coulomb_velocity", "bias", "amplitude", "frequency", "phase")
#: Keys of scenario files that were renamed (old -> new), per table; the old ones are still read.
RENAMED_KEYS: dict[str, dict[str, str]] = {"cilc": {"rise": "rate"}}
#: Relative slack on the device's bounds (a bound written in degrees survives the round trip).
_SLACK = 1.0 + 1e-12

#: What :attr:`Scenario.warnings` says of a ``[plant]`` table.
PLANT_TABLE_NOTE = (
    "the [plant] table is the MuJoCo plant of tractionlab robustness only; reproduce, simulate and analyze "
    "run on the paper's rigid plant"
)
#: The paper scenario's disturbance T_d (``paper.toml``): friction and a smooth uncertainty.
DEFAULT_DISTURBANCE = Disturbance(
    viscous=0.5, coulomb=0.3, coulomb_velocity=0.05, bias=0.2, amplitude=0.5, frequency=0.15, phase=0.0
)


def default_scenario_text() -> str:
    """The text (with comments) of the paper's scenario file."""
    return resources.files("tractionlab.paper").joinpath("data/paper.toml").read_text(encoding="utf-8")


@dataclass(frozen=True)
class PIDGains:
    """A PID law on the side-bending error, ``u = kp e1 + ki int e1 + kd e2`` (N m).

    ``u_max`` (N m) limits the PID's output; integration stops while the output is saturated
    (conditional anti-windup, :class:`tractionlab.PID`).
    """

    kp: float = 360.0
    ki: float = 4000.0
    kd: float = 144.0
    u_max: float = 100.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            object.__setattr__(self, name, v.nonnegative(f"pid.{name}", getattr(self, name)))
        object.__setattr__(self, "u_max", v.positive("pid.u_max", self.u_max))


@dataclass(frozen=True)
class Scenario:
    """Every parameter of the paper's studies (or a user's variant of them).

    Parameters
    ----------
    robot : Robot
        The robot (geometry, leg, limits).
    alpha : float
        Extension held during the trials, rad.
    dt : float
        Sample time, s.
    duration : float
        Trial duration, s; ``n_steps = round(duration / dt)``.
    trials : int
        Trials per run.
    plant : Integrator
        The simulated ("true") plant: accurate RK4 with ``substeps`` per sample, or eq. (48).
    substeps : int
        RK4 steps per sample.
    amplitude, period : float
        Reference ``gamma_d(t) = amplitude sin(2 pi t / period)``, rad and s.
    disturbance : Disturbance
        ``T_d``, identical in every trial.
    initial_error : tuple of 2 floats
        Bounds of the uniform initial-state error (rad, rad/s), fresh each trial.
    noise : tuple of 2 floats
        Bounds of the uniform output noise (rad, rad/s), fresh each trial.
    cilc : CILCGains
        The CILC's gains.
    learning_gains : tuple of pairs
        The L vectors compared in study 3.
    pid : PIDGains
        The PID baseline's gains.
    seed : int
        Seed of every random draw.
    traction : dict or None
        A ``[traction]`` table (a traction profile), kept as given for the traction loop.
    beyond_device_bounds : bool
        True to study a robot beyond the device's physical bounds (side bending, extension,
        cable tension); refused otherwise. Every warning says so.
    plant_parameters : PlantParameters or None
        The ``[plant]`` table: the MuJoCo plant of the robustness study's "all together"
        condition (None: its realistic defaults). Its time step must divide ``dt``.
    """

    robot: Robot
    alpha: float = deg(30.0)
    dt: float = 0.005
    duration: float = 30.0
    trials: int = 10
    plant: Integrator = Integrator.RK4
    substeps: int = 2
    amplitude: float = deg(15.0)
    period: float = 10.0
    disturbance: Disturbance = DEFAULT_DISTURBANCE
    initial_error: tuple[float, float] = _DEFAULT_INITIAL_ERROR
    noise: tuple[float, float] = _DEFAULT_NOISE
    cilc: CILCGains = field(default_factory=CILCGains)
    learning_gains: tuple[tuple[float, float], ...] = _DEFAULT_LEARNING_GAINS
    pid: PIDGains = field(default_factory=PIDGains)
    seed: int = 2024
    traction: dict[str, Any] | None = None
    beyond_device_bounds: bool = False
    plant_parameters: PlantParameters | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.robot, Robot):
            raise ValidationError("robot", self.robot, "a tractionlab.Robot")
        for name, value in (*self._checked_simulation(), *self._checked_reference(), *self._checked_parts()):
            object.__setattr__(self, name, value)
        if not isinstance(self.beyond_device_bounds, bool):
            raise ValidationError("beyond_device_bounds", self.beyond_device_bounds, "true or false")
        self._check_plant()
        excess = self.device_excess()
        if excess and not self.beyond_device_bounds:
            key, text = excess[0]
            raise ValidationError(
                key, text, "values inside the device's bounds (or beyond_device_bounds = true to study them anyway)"
            )

    def _checked_simulation(self) -> list[tuple[str, Any]]:
        a = v.real("simulation.alpha_deg", self.alpha)
        lo, hi = self.robot.alpha_limits
        if not lo <= a <= hi:
            raise ValidationError(
                "simulation.alpha_deg", to_deg(a), f"an extension inside [{to_deg(lo):g}, {to_deg(hi):g}] deg"
            )
        dt = v.positive("simulation.dt", self.dt)
        if dt > 0.1:
            raise ValidationError("simulation.dt", dt, "a sample time in (0, 0.1] s")
        duration = v.positive("simulation.duration", self.duration)
        n = round(duration / dt)
        if n < 2 or abs(n * dt - duration) > 1e-9 * duration:
            raise ValidationError("simulation.duration", duration, f"a whole number (>= 2) of samples dt = {dt} s")
        if n > 2_000_000:
            raise ValidationError("simulation.duration", duration, "at most 2,000,000 samples per trial")
        trials = toml.whole(1, 10_000)("simulation.trials", self.trials)
        plant = toml.choice(Integrator)("simulation.plant", self.plant)
        substeps = v.integer("simulation.substeps", self.substeps, minimum=1)
        return [("alpha", a), ("dt", dt), ("duration", duration), ("trials", trials), ("plant", plant),
                ("substeps", substeps)]  # fmt: skip

    def _checked_reference(self) -> list[tuple[str, Any]]:
        amplitude = v.positive("reference.amplitude_deg", self.amplitude)
        low, high = self.robot.gamma_limits
        if not (low <= -amplitude and amplitude <= high):
            raise ValidationError(
                "reference.amplitude_deg",
                to_deg(amplitude),
                f"an amplitude inside the side-bending range [{to_deg(low):g}, {to_deg(high):g}] deg",
            )
        return [("amplitude", amplitude), ("period", v.positive("reference.period", self.period))]

    def _checked_parts(self) -> list[tuple[str, Any]]:
        if not isinstance(self.disturbance, Disturbance):
            raise ValidationError("disturbance", self.disturbance, "a tractionlab.Disturbance")
        if len(self.initial_error) != 2 or len(self.noise) != 2:
            raise ValidationError("uncertainty", (self.initial_error, self.noise), "two bounds each (gamma, gamma_dot)")
        ie = tuple(v.nonnegative(f"uncertainty.initial_error[{i}]", x) for i, x in enumerate(self.initial_error))
        noise = tuple(v.nonnegative(f"uncertainty.noise[{i}]", x) for i, x in enumerate(self.noise))
        if not isinstance(self.cilc, CILCGains):
            raise ValidationError("cilc", self.cilc, "a tractionlab.CILCGains")
        gains = toml.pairs(what="[l1, l2]")("studies.learning_gains", list(self.learning_gains))
        if not isinstance(self.pid, PIDGains):
            raise ValidationError("pid", self.pid, "a tractionlab.paper.scenario.PIDGains")
        seed = toml.whole(0, toml.INT64_MAX)("seed", self.seed)
        if self.traction is not None:
            traction_profile_from_dict(self.traction, where="traction")  # validates, names the field
        return [("initial_error", ie), ("noise", noise), ("learning_gains", gains), ("seed", seed)]

    def _check_plant(self) -> None:
        p = self.plant_parameters
        if p is None:
            return
        if not isinstance(p, PlantParameters):
            raise ValidationError("plant", p, "a tractionlab.model.mujoco.PlantParameters or None")
        n = round(self.dt / p.timestep)
        if n < 1 or abs(n * p.timestep - self.dt) > 1e-9 * self.dt:
            raise ValidationError("plant.timestep", p.timestep, f"a whole fraction of simulation.dt = {self.dt:g} s")

    def device_excess(self) -> tuple[tuple[str, str], ...]:
        """Each value beyond the device's physical bounds, as ``(file key, what and by how much)``.

        (A ``[traction]`` force beyond the device's 900 N is refused by the traction profile itself.)
        """
        r, out = self.robot, []
        lo, hi = r.gamma_limits
        if max(-lo, hi) > DEVICE_SIDE_BENDING * _SLACK:
            out.append(("robot.gamma_limits_deg", f"side bending to [{to_deg(lo):g}, {to_deg(hi):g}] deg, beyond "
                        f"the device's +-{to_deg(DEVICE_SIDE_BENDING):g} deg"))  # fmt: skip
        if r.alpha_limits[1] > DEVICE_EXTENSION * _SLACK:
            out.append(("robot.alpha_limits_deg", f"extension to {to_deg(r.alpha_limits[1]):g} deg, beyond the "
                        f"device's {to_deg(DEVICE_EXTENSION):g} deg"))  # fmt: skip
        if r.tension_max > DEVICE_TENSION_MAX * _SLACK:
            out.append(("robot.tension_max", f"cable tensions to {r.tension_max:g} N, beyond the device's "
                        f"{DEVICE_TENSION_MAX:g} N"))  # fmt: skip
        return tuple(out)

    @property
    def warnings(self) -> tuple[str, ...]:
        """What is implausible in the scenario: a leg far from anthropometric values, values beyond the device."""
        beyond = tuple(
            f"BEYOND THE DEVICE'S BOUNDS (beyond_device_bounds = true): {key}: {text}; these results are not "
            "those of the device"
            for key, text in self.device_excess()
        )
        message = self.robot.leg.anthropometry_warning()
        plant = () if self.plant_parameters is None else (PLANT_TABLE_NOTE,)
        return beyond + (() if message is None else (message,)) + plant

    @property
    def traction_profile(self) -> TractionProfile | None:
        """The ``[traction]`` table as a :class:`tractionlab.TractionProfile`, or None."""
        if self.traction is None:
            return None
        return traction_profile_from_dict(self.traction, where="traction")

    @property
    def n_steps(self) -> int:
        """Samples per trial, ``N = duration / dt`` (inputs ``u(0 .. N-1)``, states ``X(0 .. N)``)."""
        return round(self.duration / self.dt)

    @property
    def plant_method(self) -> Integrator:
        """The integration method of the simulated plant, as :class:`tractionlab.RobotPlant` takes it."""
        return self.plant

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    # ------------------------------------------------------------------ files
    @classmethod
    def paper(cls) -> Scenario:
        """The paper's scenario, read from the shipped ``paper.toml``."""
        return cls.from_dict(tomllib.loads(default_scenario_text()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Scenario:
        """Read a scenario file; any bad field (or file) raises one :class:`ValidationError` naming it."""
        return cls.from_dict(read_toml(path))

    @classmethod
    def from_dict(cls, data: Any) -> Scenario:
        """Build from the TOML layout of ``paper.toml`` (strictly: unknown keys are refused)."""
        toml.check_integers(data)
        top = Table(data)
        kwargs: dict[str, Any] = {
            "seed": top.get("seed", toml.whole(0, toml.INT64_MAX), 2024),
            "beyond_device_bounds": top.get("beyond_device_bounds", _boolean, False),
            "robot": _read_robot(top),
            **_read_simulation(top.required_table("simulation")),
            **_read_reference(top.required_table("reference")),
        }
        for key, read in _OPTIONAL_TABLES.items():
            tab = top.table(key, renamed=RENAMED_KEYS.get(key))
            if tab is not None:
                kwargs.update(read(tab))
                tab.done()
        if top.has("plant"):
            kwargs["plant_parameters"] = plant_parameters_from_dict(top.raw("plant"), where="plant")
        if top.has("traction"):
            traction = top.raw("traction")
            if not isinstance(traction, dict):
                raise ValidationError("traction", traction, "a table describing a traction profile")
            kwargs["traction"] = dict(traction)
        top.done()
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The scenario in the TOML layout (degrees where the file has degrees)."""
        robot = self.robot.to_dict()
        if robot["brace"] is None:
            del robot["brace"]
        out: dict[str, Any] = {"seed": self.seed}
        if self.beyond_device_bounds:
            out["beyond_device_bounds"] = True
        out["robot"] = robot
        out.update(self._tables())
        if self.traction is not None:
            out["traction"] = dict(self.traction)
        if self.plant_parameters is not None:
            out["plant"] = self.plant_parameters.to_dict()
        return out

    def _tables(self) -> dict[str, Any]:
        d, g, p = self.disturbance, self.cilc, self.pid
        return {
            "simulation": {
                "dt": self.dt, "duration": self.duration, "trials": self.trials, "alpha_deg": to_deg(self.alpha),
                "plant": self.plant.value, "substeps": self.substeps,
            },
            "reference": {"amplitude_deg": to_deg(self.amplitude), "period": self.period},
            "disturbance": {k: getattr(d, k) for k in _DISTURBANCE_KEYS},
            "uncertainty": {
                "initial_error_deg": to_deg(self.initial_error[0]),
                "initial_rate_error_deg_s": to_deg(self.initial_error[1]),
                "noise_deg": to_deg(self.noise[0]),
                "noise_rate_deg_s": to_deg(self.noise[1]),
            },
            "cilc": {"L": list(g.L), "lam": g.lam, "rate": g.rate, "L2": list(g.L2), "L3": list(g.L3)},
            "studies": {"learning_gains": [list(x) for x in self.learning_gains]},
            "pid": {"kp": p.kp, "ki": p.ki, "kd": p.kd, "u_max": p.u_max},
        }  # fmt: skip

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the scenario to TOML atomically (comments are not kept; see default_scenario_text)."""
        return write_toml_atomic(path, self.to_dict())


# ---------------------------------------------------------------------------------------------
# Reading the tables of a scenario file
# ---------------------------------------------------------------------------------------------
def _boolean(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValidationError(name, value, "true or false")
    return value


def _read_robot(top: Table) -> Robot:
    if not top.has("robot"):
        raise ValidationError("robot", None, "a [robot] table")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)  # Scenario.warnings carries it
        return Robot.from_dict(top.raw("robot"), where="robot")


def _read_simulation(sim: Table) -> dict[str, Any]:
    out = {
        "alpha": sim.angle("alpha_deg", v.real, 30.0),
        "dt": sim.get("dt", v.positive, 0.005),
        "duration": sim.get("duration", v.positive, 30.0),
        "trials": sim.get("trials", toml.whole(1), 10),
        "plant": sim.get("plant", toml.choice(Integrator), Integrator.RK4),
        "substeps": sim.get("substeps", toml.whole(1), 2),
    }
    sim.done()
    return out


def _read_reference(ref: Table) -> dict[str, Any]:
    out = {"amplitude": ref.angle("amplitude_deg", v.positive, 15.0), "period": ref.get("period", v.positive, 10.0)}
    ref.done()
    return out


def _read_disturbance(tab: Table) -> dict[str, Any]:
    return {
        "disturbance": Disturbance(
            **{k: tab.get(k, v.real, getattr(DEFAULT_DISTURBANCE, k)) for k in _DISTURBANCE_KEYS}
        )
    }


def _read_uncertainty(tab: Table) -> dict[str, Any]:
    ie, nz = _DEFAULT_INITIAL_ERROR, _DEFAULT_NOISE
    return {
        "initial_error": (
            tab.angle("initial_error_deg", v.nonnegative, to_deg(ie[0])),
            tab.angle("initial_rate_error_deg_s", v.nonnegative, to_deg(ie[1])),
        ),
        "noise": (
            tab.angle("noise_deg", v.nonnegative, to_deg(nz[0])),
            tab.angle("noise_rate_deg_s", v.nonnegative, to_deg(nz[1])),
        ),
    }


def _read_cilc(tab: Table) -> dict[str, Any]:
    base = CILCGains()
    return {
        "cilc": CILCGains(
            L=tab.get("L", toml.pair(), base.L),
            lam=tab.get("lam", v.real, base.lam),
            rate=tab.get("rate", v.positive, base.rate),
            L2=tab.get("L2", toml.pair(), base.L2),
            L3=tab.get("L3", toml.pair(), base.L3),
        )
    }


def _read_studies(tab: Table) -> dict[str, Any]:
    return {"learning_gains": tab.get("learning_gains", toml.pairs(what="[l1, l2]"), _DEFAULT_LEARNING_GAINS)}


def _read_pid(tab: Table) -> dict[str, Any]:
    base = PIDGains()
    return {"pid": PIDGains(**{k: tab.get(k, v.real, getattr(base, k)) for k in ("kp", "ki", "kd", "u_max")})}


#: The optional tables of a scenario file and their readers.
_OPTIONAL_TABLES = {
    "disturbance": _read_disturbance,
    "uncertainty": _read_uncertainty,
    "cilc": _read_cilc,
    "studies": _read_studies,
    "pid": _read_pid,
}
