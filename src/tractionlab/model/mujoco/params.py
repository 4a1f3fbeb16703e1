"""The MuJoCo plant's parameters, and the strict reader of the ``[plant]`` TOML table.

Every non-ideality of the plant is one field here, with a realistic default and, in its
docstring, where the value comes from; :meth:`PlantParameters.ideal` switches all of them off
(the plant then agrees with the rigid-leg RK4 plant, see :mod:`tractionlab.model.mujoco.plant`).
SI units and radians inside; the TOML table uses the same units (no angles appear in it).

The TOML layout (every key optional; an unknown key is refused, naming the known ones)::

    [plant]
    timestep = 0.001           # s, MuJoCo's step (a whole fraction of the sample time)
    integrator = "rk4"         # "rk4" | "implicitfast"
    [plant.leg]       model, sex, knee_stiffness, knee_damping, ankle_stiffness, ankle_damping
    [plant.spine]     enabled, stiffness, damping
    [plant.cable]     axial_stiffness, damping_time, drum_span
    [plant.winch]     drum_radius, gear_ratio, drum_inertia, motor_inertia, viscous_friction,
                      coulomb_friction, friction_velocity, torque_limit, current_time_constant
    [plant.encoder]   counts_per_rev, stretch_compensation
    [plant.rate]      estimate, cutoff
    [plant.load_cell] noise, cutoff, seed
    [plant.delay]     command, measurement

The table is read by the package's one strict TOML reader (:class:`tractionlab.core.toml.Table`),
which names every field by its dotted path; the dataclasses validate the values again.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

from tractionlab.core import validation as v
from tractionlab.core.toml import Table, choice
from tractionlab.core.validation import ValidationError

__all__ = [
    "CableParameters",
    "DelayParameters",
    "EncoderParameters",
    "Integrator",
    "LegModel",
    "LegParameters",
    "LoadCellParameters",
    "PlantParameters",
    "RateEstimate",
    "RateParameters",
    "SpineParameters",
    "WinchParameters",
    "plant_parameters_from_dict",
]


class LegModel(enum.StrEnum):
    """How the leg is built: one rigid body (the paper's rod) or a chain of de Leva segments."""

    RIGID = "rigid"
    SEGMENTS = "segments"


class RateEstimate(enum.StrEnum):
    """Where the measured ``gamma_dot`` comes from."""

    #: The true rate of the brace's angle about the hip (a perfect rate sensor of what ``gamma``
    #: measures; the hip's rate for a rigid leg).
    IDEAL = "ideal"
    #: The backward difference of the measured ``gamma``, low-pass filtered (what a device does).
    DIFFERENCE = "difference"


class Integrator(enum.StrEnum):
    """MuJoCo's integrator (``mjtIntegrator``)."""

    RK4 = "rk4"
    IMPLICITFAST = "implicitfast"


def _nonneg(name: str, value: Any) -> float:
    return v.nonnegative(name, value)


def _limit(name: str, value: Any) -> float:
    """A number > 0, or infinity (no limit)."""
    if isinstance(value, int | float) and not isinstance(value, bool) and value == math.inf:
        return math.inf
    return v.positive(name, value)


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValidationError(name, value, "true or false")
    return value


def _samples(name: str, value: Any) -> int:
    n = v.integer(name, value, minimum=0)
    if n > 100:
        raise ValidationError(name, n, "a delay of 0 to 100 whole samples")
    return n


@dataclass(frozen=True)
class LegParameters:
    """The leg as MuJoCo bodies.

    Parameters
    ----------
    model : LegModel
        ``"segments"`` (default): thigh, shank and foot of both legs combined, with de Leva's
        (1996) masses, centres of mass and radii of gyration (from the :class:`~tractionlab.Patient`
        if one is given, else de Leva's proportions scaled to the robot's leg mass and length);
        ``"rigid"``: one body with the robot's :class:`~tractionlab.Leg` (the paper's model).
    sex : {"male", "female"}
        Which de Leva table gives the segment proportions when no patient is given.
    knee_stiffness : float
        Rotational stiffness of the knee in flexion and in varus-valgus, N m/rad (> 0). The
        brace (a knee-ankle-foot orthosis) holds the knee; default 300 N m/rad, the order of the
        passive varus-valgus stiffness of the extended knee (several N m per degree, Markolf et
        al. 1976, J Bone Joint Surg 58-A: 583) and well below a rigid orthosis. A plausible value
        to vary, not a measured one.
    knee_damping : float
        Knee damping, N m s/rad (>= 0). Default 3 N m s/rad (damping ratio of order 0.1 for the
        shank on that stiffness).
    ankle_stiffness : float
        Ankle stiffness (plantar/dorsiflexion) inside the brace, N m/rad (> 0). Default 50 N m/rad:
        the foot is strapped to the brace; the passive ankle alone is about 10-30 N m/rad near
        neutral.
    ankle_damping : float
        Ankle damping, N m s/rad (>= 0). Default 0.5.
    """

    model: LegModel = LegModel.SEGMENTS
    sex: str = "male"
    knee_stiffness: float = 300.0
    knee_damping: float = 3.0
    ankle_stiffness: float = 50.0
    ankle_damping: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "model", choice(LegModel)("plant.leg.model", self.model))
        if self.sex not in ("male", "female"):
            raise ValidationError("plant.leg.sex", self.sex, '"male" or "female"')
        for name in ("knee_stiffness", "ankle_stiffness"):
            object.__setattr__(self, name, v.positive(f"plant.leg.{name}", getattr(self, name)))
        for name in ("knee_damping", "ankle_damping"):
            object.__setattr__(self, name, _nonneg(f"plant.leg.{name}", getattr(self, name)))


@dataclass(frozen=True)
class SpineParameters:
    """The traction slide along the leg's axis: the spine's Kelvin-Voigt element.

    Parameters
    ----------
    enabled : bool
        True (default): the leg slides along its axis against the spine; False: a rigid hip.
    stiffness : float
        N/m (> 0); default 20 kN/m, :class:`tractionlab.model.spine.SpineModel`'s (and its source).
    damping : float
        N s/m (>= 0); default 1 kN s/m, SpineModel's.
    """

    enabled: bool = True
    stiffness: float = 2.0e4
    damping: float = 1.0e3

    def __post_init__(self) -> None:
        object.__setattr__(self, "enabled", _flag("plant.spine.enabled", self.enabled))
        object.__setattr__(self, "stiffness", v.positive("plant.spine.stiffness", self.stiffness))
        object.__setattr__(self, "damping", _nonneg("plant.spine.damping", self.damping))


@dataclass(frozen=True)
class CableParameters:
    """Each cable: elastic when taut, slack below its rest length, never pushing.

    Parameters
    ----------
    axial_stiffness : float
        ``EA``, N (> 0). The cable's stiffness is ``k = EA / l`` with ``l`` its current free
        length (drum to anchor pulley plus anchor to brace), updated every sample. Default
        2e5 N: a 3 mm braided UHMWPE (Dyneema) line, about 8-9 kN breaking load at 3-4 %
        elongation (manufacturers' data), whose secant ``EA`` is their ratio; a steel wire rope
        of the same size is 2-3 times stiffer. Only matters with a winch that has inertia (a
        tension source in series with a spring is still a tension source).
    damping_time : float
        Material damping ``c = damping_time * k``, s (>= 0), acting only while the cable is taut
        and lengthening (the loading branch of a rope's hysteresis loop: it pulls harder while the
        cable stretches and never pushes). Default 2e-4 s: per cycle it dissipates what a loss
        factor of about 0.05 does at the cable's 50-70 Hz modes, typical of polymer ropes.
    drum_span : float
        Free cable from the drum to the anchor pulley, m (> 0; part of ``l``). Default 0.3 m.
    """

    axial_stiffness: float = 2.0e5
    damping_time: float = 2.0e-4
    drum_span: float = 0.3

    def __post_init__(self) -> None:
        object.__setattr__(self, "axial_stiffness", v.positive("plant.cable.axial_stiffness", self.axial_stiffness))
        object.__setattr__(self, "damping_time", _nonneg("plant.cable.damping_time", self.damping_time))
        object.__setattr__(self, "drum_span", v.positive("plant.cable.drum_span", self.drum_span))


@dataclass(frozen=True)
class WinchParameters:
    """Each winch: motor, gear and drum, commanded in tension through the motor's current.

    Parameters
    ----------
    drum_radius : float
        m (> 0). Default 30 mm.
    gear_ratio : float
        Motor turns per drum turn (>= 1). Default 10 (a one-stage planetary gear).
    drum_inertia : float
        Drum and pulley, kg m^2 (>= 0). Default 5e-4 (an aluminium drum of 60 mm x 80 mm).
    motor_inertia : float
        Motor rotor (and gear input), kg m^2 (>= 0), reflected as ``gear_ratio^2`` times this.
        Default 3e-5: a 400 W AC servo's rotor (catalogue values 2-4e-5 kg m^2). With both
        inertias 0 the winch is an ideal tension source (no drum degree of freedom).
    viscous_friction : float
        At the drum, N m s/rad (>= 0). Default 0.02.
    coulomb_friction : float
        Dry friction at the drum, N m (>= 0). Default 0.1 N m, about 3 N of cable tension through
        a 30 mm drum (gear and bearing losses of a few percent of the rated torque). Needs a winch
        with inertia.
    friction_velocity : float
        Drum speed below which the dry friction is regularised (proportional to the speed),
        rad/s (> 0). Default 0.1 rad/s (3 mm/s of cable at the defaults): the friction law is
        ``coulomb_friction * clip(omega / friction_velocity, -1, 1)``, the clipped-linear twin of
        :class:`tractionlab.Disturbance`'s tanh law, evaluated by MuJoCo at every integration
        stage without its constraint solver.
    torque_limit : float
        Motor torque limit (the drive's current limit times the torque constant), N m at the
        motor, > 0 or ``inf``. Default 3.0 N m, which is 1000 N of cable pull at the defaults (a
        400 W servo's peak torque is about 3.8 N m).
    current_time_constant : float
        First-order current (torque) loop, s (>= 0; 0: the torque follows the command at once).
        Default 2e-4 s: a current-loop bandwidth of about 800 Hz (servo drives: 1-3 kHz).
    """

    drum_radius: float = 0.03
    gear_ratio: float = 10.0
    drum_inertia: float = 5.0e-4
    motor_inertia: float = 3.0e-5
    viscous_friction: float = 0.02
    coulomb_friction: float = 0.1
    friction_velocity: float = 0.1
    torque_limit: float = 3.0
    current_time_constant: float = 2.0e-4

    def __post_init__(self) -> None:
        object.__setattr__(self, "drum_radius", v.positive("plant.winch.drum_radius", self.drum_radius))
        ratio = v.positive("plant.winch.gear_ratio", self.gear_ratio)
        if ratio < 1.0:
            raise ValidationError("plant.winch.gear_ratio", ratio, "a gear ratio >= 1 (motor turns per drum turn)")
        object.__setattr__(self, "gear_ratio", ratio)
        for name in ("drum_inertia", "motor_inertia", "viscous_friction", "coulomb_friction", "current_time_constant"):
            object.__setattr__(self, name, _nonneg(f"plant.winch.{name}", getattr(self, name)))
        object.__setattr__(self, "torque_limit", _limit("plant.winch.torque_limit", self.torque_limit))
        object.__setattr__(
            self, "friction_velocity", v.positive("plant.winch.friction_velocity", self.friction_velocity)
        )
        if self.ideal and (self.viscous_friction > 0.0 or self.coulomb_friction > 0.0):
            name = "viscous_friction" if self.viscous_friction > 0.0 else "coulomb_friction"
            raise ValidationError(
                f"plant.winch.{name}",
                getattr(self, name),
                "0 for a winch without inertia (drum_inertia = motor_inertia = 0: an ideal tension "
                "source); give the drum an inertia to model its friction",
            )

    @property
    def ideal(self) -> bool:
        """True when the winch has no inertia: an ideal tension source, no drum degree of freedom."""
        return self.drum_inertia == 0.0 and self.motor_inertia == 0.0

    @property
    def reflected_inertia(self) -> float:
        """Drum plus reflected rotor inertia at the drum, kg m^2."""
        return self.drum_inertia + self.gear_ratio**2 * self.motor_inertia

    @property
    def tension_limit(self) -> float:
        """The largest cable pull the motor's torque limit allows, ``N T_max / r``, N."""
        return self.gear_ratio * self.torque_limit / self.drum_radius


@dataclass(frozen=True)
class EncoderParameters:
    """The motor encoders, from which the cable lengths are read (and ``gamma`` from them).

    Parameters
    ----------
    counts_per_rev : int
        Counts per motor revolution (>= 0; 0: no quantisation). Default 10000: a 2500-line
        incremental encoder read in quadrature (AC servos often have 17-bit or finer absolute
        encoders). One count is ``2 pi / (counts_per_rev * gear_ratio)`` of drum angle.
    stretch_compensation : bool
        True (default): the device adds each cable's stretch, its load-cell tension over the
        cable's stiffness, to the length its encoder reads.
    """

    counts_per_rev: int = 10000
    stretch_compensation: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "counts_per_rev", v.integer("plant.encoder.counts_per_rev", self.counts_per_rev, 0))
        object.__setattr__(
            self, "stretch_compensation", _flag("plant.encoder.stretch_compensation", self.stretch_compensation)
        )


@dataclass(frozen=True)
class RateParameters:
    """The measured side-bending rate.

    Parameters
    ----------
    estimate : RateEstimate
        ``"difference"`` (default): backward difference of the measured ``gamma`` over one
        sample, then a first-order low-pass; ``"ideal"``: the brace's true rate.
    cutoff : float
        Cut-off of the low-pass, Hz (>= 0; 0: no filter). Default 20 Hz.
    """

    estimate: RateEstimate = RateEstimate.DIFFERENCE
    cutoff: float = 20.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "estimate", choice(RateEstimate)("plant.rate.estimate", self.estimate))
        object.__setattr__(self, "cutoff", _nonneg("plant.rate.cutoff", self.cutoff))


@dataclass(frozen=True)
class LoadCellParameters:
    """One load cell in each cable, at the brace.

    Parameters
    ----------
    noise : float
        Bound of the uniform noise on each reading, N (>= 0). Default 2 N (a 1 kN cell at 0.1 %
        of full scale plus electrical noise, as :class:`tractionlab.LoadCell`).
    cutoff : float
        First-order low-pass of the amplifier, Hz (>= 0; 0: none). Default 50 Hz.
    seed : int
        Seed of the noise (a counter-based hash of seed and sample: restartable, no hidden state).
    """

    noise: float = 2.0
    cutoff: float = 50.0
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise", _nonneg("plant.load_cell.noise", self.noise))
        object.__setattr__(self, "cutoff", _nonneg("plant.load_cell.cutoff", self.cutoff))
        object.__setattr__(self, "seed", v.integer("plant.load_cell.seed", self.seed, minimum=0))


@dataclass(frozen=True)
class DelayParameters:
    """Transport delays in whole samples (a field bus and the drive's cycle).

    Parameters
    ----------
    command : int
        Samples between a tension command and the drive acting on it (0-100). Default 1.
    measurement : int
        Samples between a sensor reading and the controller seeing it (0-100). Default 1.
    """

    command: int = 1
    measurement: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "command", _samples("plant.delay.command", self.command))
        object.__setattr__(self, "measurement", _samples("plant.delay.measurement", self.measurement))


@dataclass(frozen=True)
class PlantParameters:
    """Every parameter of the MuJoCo plant (the ``[plant]`` table).

    Parameters
    ----------
    timestep : float
        MuJoCo's time step, s (> 0, at most 10 ms); the sample time must be a whole multiple.
        Default 1 ms: five RK4 steps per 5 ms sample, about ten steps per period of the fastest
        cable mode at the defaults (50-70 Hz).
    integrator : Integrator
        ``"rk4"`` (default, fourth order) or ``"implicitfast"``.
    leg, spine, cable, winch, encoder, rate, load_cell, delay
        The sections (each a dataclass with its own defaults and sources).
    """

    timestep: float = 0.001
    integrator: Integrator = Integrator.RK4
    leg: LegParameters = field(default_factory=LegParameters)
    spine: SpineParameters = field(default_factory=SpineParameters)
    cable: CableParameters = field(default_factory=CableParameters)
    winch: WinchParameters = field(default_factory=WinchParameters)
    encoder: EncoderParameters = field(default_factory=EncoderParameters)
    rate: RateParameters = field(default_factory=RateParameters)
    load_cell: LoadCellParameters = field(default_factory=LoadCellParameters)
    delay: DelayParameters = field(default_factory=DelayParameters)

    def __post_init__(self) -> None:
        h = v.positive("plant.timestep", self.timestep)
        if h > 0.01:
            raise ValidationError("plant.timestep", h, "a MuJoCo time step in (0, 0.01] s")
        object.__setattr__(self, "timestep", h)
        object.__setattr__(self, "integrator", choice(Integrator)("plant.integrator", self.integrator))
        for f in fields(self):
            if f.name in _SECTIONS and not isinstance(getattr(self, f.name), _SECTIONS[f.name]):
                raise ValidationError(f"plant.{f.name}", getattr(self, f.name), f"a {_SECTIONS[f.name].__name__}")

    @classmethod
    def ideal(cls) -> PlantParameters:
        """Every non-ideality off: the rigid-leg plant of the paper, simulated by MuJoCo.

        A rigid leg, a rigid hip (no spine slide), ideal tension sources (no winch inertia,
        friction, torque limit or current lag), exact sensors (no quantisation, the true rate,
        noiseless unfiltered load cells) and no delays.
        """
        return cls(
            leg=LegParameters(model=LegModel.RIGID),
            spine=SpineParameters(enabled=False),
            winch=WinchParameters(
                drum_inertia=0.0,
                motor_inertia=0.0,
                viscous_friction=0.0,
                coulomb_friction=0.0,
                torque_limit=math.inf,
                current_time_constant=0.0,
            ),
            encoder=EncoderParameters(counts_per_rev=0),
            rate=RateParameters(estimate=RateEstimate.IDEAL, cutoff=0.0),
            load_cell=LoadCellParameters(noise=0.0, cutoff=0.0),
            delay=DelayParameters(command=0, measurement=0),
        )

    def replace(self, **changes: Any) -> PlantParameters:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The ``[plant]`` table as plain TOML-ready data (``from_dict`` reads it back)."""
        out: dict[str, Any] = {"timestep": self.timestep, "integrator": str(self.integrator)}
        for name in _SECTIONS:
            section = getattr(self, name)
            out[name] = {f.name: _plain(getattr(section, f.name)) for f in fields(section)}
        return out

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "plant") -> PlantParameters:
        """Read a ``[plant]`` table strictly (see :func:`plant_parameters_from_dict`)."""
        return plant_parameters_from_dict(data, where=where)


_SECTIONS: dict[str, type] = {
    "leg": LegParameters,
    "spine": SpineParameters,
    "cable": CableParameters,
    "winch": WinchParameters,
    "encoder": EncoderParameters,
    "rate": RateParameters,
    "load_cell": LoadCellParameters,
    "delay": DelayParameters,
}

#: How each field of each section is read from TOML (the dataclass validates the value again).
_READERS: dict[str, Callable[[str, Any], Any]] = {
    "model": choice(LegModel),
    "sex": lambda n, x: x if isinstance(x, str) else v.real(n, x),
    "estimate": choice(RateEstimate),
    "enabled": _flag,
    "stretch_compensation": _flag,
    "counts_per_rev": lambda n, x: v.integer(n, x, minimum=0),
    "seed": lambda n, x: v.integer(n, x, minimum=0),
    "command": _samples,
    "measurement": _samples,
    "torque_limit": _limit,
}


def _plain(value: Any) -> Any:
    return str(value) if isinstance(value, enum.Enum) else value


#: The value of a key that is not given (its dataclass default applies).
_ABSENT = object()


def _section(kind: type, table: Table) -> Any:
    """One section's dataclass from its table: every field optional, unknown keys refused."""
    kwargs: dict[str, Any] = {}
    for f in fields(kind):
        value = table.get(f.name, _READERS.get(f.name, v.real), _ABSENT)
        if value is not _ABSENT:
            kwargs[f.name] = value
    table.done()
    return kind(**kwargs)


def plant_parameters_from_dict(data: Any, *, where: str = "plant") -> PlantParameters:
    """Build :class:`PlantParameters` from a ``[plant]`` table (parsed TOML), strictly.

    Every key is optional (the defaults are realistic); an unknown key, a value of the wrong
    type or out of range raises one :class:`~tractionlab.ValidationError` naming the field by its
    dotted path under ``where`` (``"plant.winch.drum_radius"``) and what was expected.
    """
    top = Table(data, where)
    kwargs: dict[str, Any] = {}
    for key, check in (("timestep", v.positive), ("integrator", choice(Integrator))):
        value = top.get(key, check, _ABSENT)
        if value is not _ABSENT:
            kwargs[key] = value
    try:
        for name, kind in _SECTIONS.items():
            section = top.table(name)
            if section is not None:
                kwargs[name] = _section(kind, section)
        top.done()
        return PlantParameters(**kwargs)
    except ValidationError as err:
        if where == "plant" or not err.field.startswith("plant"):
            raise
        raise ValidationError(where + err.field.removeprefix("plant"), err.value, err.expected) from None
