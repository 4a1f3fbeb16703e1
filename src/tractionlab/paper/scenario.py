"""Scenarios: every parameter of a simulation study, as validated data read from TOML.

The paper's scenario ships as ``tractionlab/paper/data/paper.toml`` (with each open choice of the
paper documented in a comment); :meth:`Scenario.paper` reads it, so the file is the single
source of the defaults. ``tractionlab scenario --out FILE`` writes a copy to edit.

Angles are degrees in the file and radians in the object (converted here, in one place).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.files import read_toml, write_toml_atomic
from tractionlab.core.units import deg, to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import Disturbance
from tractionlab.model.robot import Robot

__all__ = ["CILCGains", "PIDGains", "Scenario", "default_scenario_text"]


_DEFAULT_INITIAL_ERROR = (deg(0.5), deg(1.0))  # rad, rad/s
_DEFAULT_NOISE = (deg(0.02), deg(0.2))  # rad, rad/s

#: The paper scenario's disturbance T_d (``paper.toml``): friction and a smooth uncertainty.
DEFAULT_DISTURBANCE = Disturbance(
    viscous=0.5, coulomb=0.3, coulomb_velocity=0.05, bias=0.2, amplitude=0.5, frequency=0.15, phase=0.0
)


def default_scenario_text() -> str:
    """The text (with comments) of the paper's scenario file."""
    return resources.files("tractionlab.paper").joinpath("data/paper.toml").read_text(encoding="utf-8")


class _Table:
    """Read one TOML table strictly: every key is taken once, unknown keys are refused."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, dict):
            raise ValidationError(where, data, "a table")
        self.data, self.where, self.taken = data, where, set()

    def get(self, key: str, check: Callable[[str, Any], Any], default: Any = ...) -> Any:
        self.taken.add(key)
        name = f"{self.where}.{key}" if self.where else key
        if key not in self.data:
            if default is ...:
                raise ValidationError(name, None, "a value (the field is required)")
            return default
        return check(name, self.data[key])

    def table(self, key: str, required: bool = True) -> _Table | None:
        self.taken.add(key)
        name = f"{self.where}.{key}" if self.where else key
        if key not in self.data:
            if required:
                raise ValidationError(name, None, "a table (the table is required)")
            return None
        return _Table(self.data[key], name)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.taken)
        if unknown:
            name = f"{self.where}.{unknown[0]}" if self.where else unknown[0]
            raise ValidationError(name, self.data[unknown[0]], f"one of the keys {sorted(self.taken)}")


def _pair(name: str, value: Any) -> tuple[float, float]:
    return v.vector(name, value, 2)  # type: ignore[return-value]


@dataclass(frozen=True)
class CILCGains:
    """The CILC gains of section IV (eq. 17, 50).

    Parameters
    ----------
    L : tuple of 2 floats
        Learning gain vector ``[l1, l2]``: ``L(k) = (1 - exp(-rise k dt)) L``.
    lam : float
        ``lam(k) = lam (1 - exp(-rise k dt))``, the weight of the last trial's feedback signal.
    rise : float
        Rate of the gains' rise from zero, 1/s (the paper's 0.5).
    L2, L3 : tuple of 2 floats
        Feedback (eq. 50): ``Z(k+1) = L3 e(k)``, ``u_b(k) = Z(k) + L2 e(k)``.
    """

    L: tuple[float, float] = (100.0, 70.0)
    lam: float = 0.4
    rise: float = 0.5
    L2: tuple[float, float] = (300.0, 120.0)
    L3: tuple[float, float] = (60.0, 24.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "L", _pair("cilc.L", self.L))
        object.__setattr__(self, "lam", v.real("cilc.lam", self.lam))
        object.__setattr__(self, "rise", v.positive("cilc.rise", self.rise))
        object.__setattr__(self, "L2", _pair("cilc.L2", self.L2))
        object.__setattr__(self, "L3", _pair("cilc.L3", self.L3))

    def ramp(self, n_steps: int, dt: float) -> np.ndarray:
        """``1 - exp(-rise k dt)`` for ``k = 0 .. n_steps - 1``."""
        return 1.0 - np.exp(-self.rise * dt * np.arange(n_steps))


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
    plant : {"rk4", "euler"}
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
    """

    robot: Robot
    alpha: float = deg(30.0)
    dt: float = 0.005
    duration: float = 30.0
    trials: int = 10
    plant: Literal["rk4", "euler"] = "rk4"
    substeps: int = 2
    amplitude: float = deg(15.0)
    period: float = 10.0
    disturbance: Disturbance = DEFAULT_DISTURBANCE
    initial_error: tuple[float, float] = _DEFAULT_INITIAL_ERROR
    noise: tuple[float, float] = _DEFAULT_NOISE
    cilc: CILCGains = field(default_factory=CILCGains)
    learning_gains: tuple[tuple[float, float], ...] = ((50.0, 25.0), (100.0, 70.0), (200.0, 140.0))
    pid: PIDGains = field(default_factory=PIDGains)
    seed: int = 2024
    traction: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.robot, Robot):
            raise ValidationError("robot", self.robot, "a tractionlab.Robot")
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
        trials = v.integer("simulation.trials", self.trials, minimum=1)
        if trials > 10_000:
            raise ValidationError("simulation.trials", trials, "at most 10,000 trials")
        if self.plant not in ("rk4", "euler"):
            raise ValidationError("simulation.plant", self.plant, '"rk4" or "euler"')
        substeps = v.integer("simulation.substeps", self.substeps, minimum=1)
        amplitude = v.positive("reference.amplitude_deg", self.amplitude)
        if not (self.robot.gamma_limits[0] <= -amplitude and amplitude <= self.robot.gamma_limits[1]):
            raise ValidationError(
                "reference.amplitude_deg",
                to_deg(amplitude),
                "an amplitude inside the side-bending range "
                f"[{to_deg(self.robot.gamma_limits[0]):g}, {to_deg(self.robot.gamma_limits[1]):g}] deg",
            )
        period = v.positive("reference.period", self.period)
        if not isinstance(self.disturbance, Disturbance):
            raise ValidationError("disturbance", self.disturbance, "a tractionlab.Disturbance")
        ie = tuple(v.nonnegative(f"uncertainty.initial_error[{i}]", x) for i, x in enumerate(self.initial_error))
        noise = tuple(v.nonnegative(f"uncertainty.noise[{i}]", x) for i, x in enumerate(self.noise))
        if len(ie) != 2 or len(noise) != 2:
            raise ValidationError("uncertainty", (ie, noise), "two bounds each (gamma, gamma_dot)")
        if not isinstance(self.cilc, CILCGains):
            raise ValidationError("cilc", self.cilc, "a tractionlab.paper.scenario.CILCGains")
        gains = tuple(_pair(f"studies.learning_gains[{i}]", g) for i, g in enumerate(self.learning_gains))
        if not gains:
            raise ValidationError("studies.learning_gains", self.learning_gains, "at least one [l1, l2] pair")
        if not isinstance(self.pid, PIDGains):
            raise ValidationError("pid", self.pid, "a tractionlab.paper.scenario.PIDGains")
        seed = v.integer("seed", self.seed, minimum=0)
        if self.traction is not None:
            from tractionlab.control.traction import traction_profile_from_dict

            traction_profile_from_dict(self.traction, where="traction")  # validates, names the field
        for name, value in (
            ("alpha", a), ("dt", dt), ("duration", duration), ("trials", trials), ("substeps", substeps),
            ("amplitude", amplitude), ("period", period), ("initial_error", ie), ("noise", noise),
            ("learning_gains", gains), ("seed", seed),
        ):  # fmt: skip
            object.__setattr__(self, name, value)

    @property
    def warnings(self) -> tuple[str, ...]:
        """What is implausible in the scenario (e.g. a leg far from anthropometric values)."""
        message = self.robot.leg.anthropometry_warning()
        return () if message is None else (message,)

    @property
    def traction_profile(self) -> Any:
        """The ``[traction]`` table as a :class:`tractionlab.TractionProfile`, or None."""
        if self.traction is None:
            return None
        from tractionlab.control.traction import traction_profile_from_dict

        return traction_profile_from_dict(self.traction, where="traction")

    @property
    def n_steps(self) -> int:
        """Samples per trial, ``N = duration / dt`` (inputs ``u(0 .. N-1)``, states ``X(0 .. N)``)."""
        return round(self.duration / self.dt)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    # ------------------------------------------------------------------ files
    @classmethod
    def paper(cls) -> Scenario:
        """The paper's scenario, read from the shipped ``paper.toml``."""
        import tomllib

        return cls.from_dict(tomllib.loads(default_scenario_text()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Scenario:
        """Read a scenario file; any bad field raises one :class:`ValidationError` naming it."""
        return cls.from_dict(read_toml(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        """Build from the TOML layout of ``paper.toml``."""
        import warnings

        from tractionlab.model.robot import AnthropometryWarning

        top = _Table(data, "")
        seed = top.get("seed", v.integer, 2024)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AnthropometryWarning)  # Scenario.warnings carries it
            robot = Robot.from_dict(data.get("robot"), where="robot") if "robot" in data else None
        top.taken.add("robot")
        if robot is None:
            raise ValidationError("robot", None, "a [robot] table")
        sim = top.table("simulation")
        kwargs: dict[str, Any] = {
            "robot": robot,
            "seed": seed,
            "alpha": deg(sim.get("alpha_deg", v.real, 30.0)),
            "dt": sim.get("dt", v.positive, 0.005),
            "duration": sim.get("duration", v.positive, 30.0),
            "trials": sim.get("trials", lambda n, x: v.integer(n, x, minimum=1), 10),
            "plant": sim.get("plant", _choice("rk4", "euler"), "rk4"),
            "substeps": sim.get("substeps", lambda n, x: v.integer(n, x, minimum=1), 2),
        }
        sim.done()
        ref = top.table("reference")
        kwargs["amplitude"] = deg(ref.get("amplitude_deg", v.positive, 15.0))
        kwargs["period"] = ref.get("period", v.positive, 10.0)
        ref.done()
        dist = top.table("disturbance", required=False)
        if dist is not None:
            keys = ("viscous", "coulomb", "coulomb_velocity", "bias", "amplitude", "frequency", "phase")
            d = {k: dist.get(k, v.real, getattr(DEFAULT_DISTURBANCE, k)) for k in keys}
            dist.done()
            kwargs["disturbance"] = Disturbance(**d)
        unc = top.table("uncertainty", required=False)
        if unc is not None:
            ie, nz = _DEFAULT_INITIAL_ERROR, _DEFAULT_NOISE
            kwargs["initial_error"] = (
                deg(unc.get("initial_error_deg", v.nonnegative, to_deg(ie[0]))),
                deg(unc.get("initial_rate_error_deg_s", v.nonnegative, to_deg(ie[1]))),
            )
            kwargs["noise"] = (
                deg(unc.get("noise_deg", v.nonnegative, to_deg(nz[0]))),
                deg(unc.get("noise_rate_deg_s", v.nonnegative, to_deg(nz[1]))),
            )
            unc.done()
        cilc = top.table("cilc", required=False)
        if cilc is not None:
            base = CILCGains()
            kwargs["cilc"] = CILCGains(
                L=cilc.get("L", _pair, base.L),
                lam=cilc.get("lam", v.real, base.lam),
                rise=cilc.get("rise", v.positive, base.rise),
                L2=cilc.get("L2", _pair, base.L2),
                L3=cilc.get("L3", _pair, base.L3),
            )
            cilc.done()
        studies = top.table("studies", required=False)
        if studies is not None:
            kwargs["learning_gains"] = studies.get(
                "learning_gains", _pairs, ((50.0, 25.0), (100.0, 70.0), (200.0, 140.0))
            )
            studies.done()
        pid = top.table("pid", required=False)
        if pid is not None:
            base_pid = PIDGains()
            kwargs["pid"] = PIDGains(
                **{k: pid.get(k, v.real, getattr(base_pid, k)) for k in ("kp", "ki", "kd", "u_max")}
            )
            pid.done()
        if "traction" in data:
            top.taken.add("traction")
            if not isinstance(data["traction"], dict):
                raise ValidationError("traction", data["traction"], "a table describing a traction profile")
            kwargs["traction"] = dict(data["traction"])
        top.done()
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The scenario in the TOML layout (degrees where the file has degrees)."""
        robot = self.robot.to_dict()
        if robot["brace"] is None:
            del robot["brace"]
        d = self.disturbance
        out: dict[str, Any] = {
            "seed": self.seed,
            "robot": robot,
            "simulation": {
                "dt": self.dt,
                "duration": self.duration,
                "trials": self.trials,
                "alpha_deg": to_deg(self.alpha),
                "plant": self.plant,
                "substeps": self.substeps,
            },
            "reference": {"amplitude_deg": to_deg(self.amplitude), "period": self.period},
            "disturbance": {
                "viscous": d.viscous, "coulomb": d.coulomb, "coulomb_velocity": d.coulomb_velocity,
                "bias": d.bias, "amplitude": d.amplitude, "frequency": d.frequency, "phase": d.phase,
            },
            "uncertainty": {
                "initial_error_deg": to_deg(self.initial_error[0]),
                "initial_rate_error_deg_s": to_deg(self.initial_error[1]),
                "noise_deg": to_deg(self.noise[0]),
                "noise_rate_deg_s": to_deg(self.noise[1]),
            },
            "cilc": {
                "L": list(self.cilc.L), "lam": self.cilc.lam, "rise": self.cilc.rise,
                "L2": list(self.cilc.L2), "L3": list(self.cilc.L3),
            },
            "studies": {"learning_gains": [list(g) for g in self.learning_gains]},
            "pid": {
                "kp": self.pid.kp, "ki": self.pid.ki, "kd": self.pid.kd, "u_max": self.pid.u_max,
            },
        }  # fmt: skip
        if self.traction is not None:
            out["traction"] = dict(self.traction)
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the scenario to TOML atomically (comments are not kept; see default_scenario_text)."""
        return write_toml_atomic(path, self.to_dict())


def _choice(*options: str) -> Callable[[str, Any], str]:
    def check(name: str, value: Any) -> str:
        if value not in options:
            raise ValidationError(name, value, " or ".join(f'"{o}"' for o in options))
        return value

    return check


def _pairs(name: str, value: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list) or not value:
        raise ValidationError(name, value, "a list of [l1, l2] pairs")
    return tuple(_pair(f"{name}[{i}]", g) for i, g in enumerate(value))
