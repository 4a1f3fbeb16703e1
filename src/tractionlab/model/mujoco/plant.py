"""The high-fidelity plant: the robot and the leg in MuJoCo, with winches, sensors and delays.

:class:`MujocoPlant` is a block with an explicit state (STYLE.md, diffrax's ``init``/``step``)::

    state = plant.init_state(gamma, gamma_dot)          # PlantState, at rest on the pose
    reading = state.reading                             # what the controller sees at k = 0
    reading, state = plant.step(state, tensions)        # one sample under commanded tensions

It is commanded at the actuator level, in cable tensions (N, each winch's set point), and it
answers with its sensors' :class:`SensorReading`, never the true state (:meth:`true_pose` gives
that, for analysis). ``step`` depends only on its arguments: the MuJoCo ``MjData`` the plant owns
is scratch, loaded from the state at the start of every step and read back at its end (with the
constraint solver's warm start, so that a restarted state reproduces a run bit for bit). Two runs
never share a state, and a trial can be restarted from any saved one. One plant object must not
be stepped from two threads at once (run conditions in processes).

What happens in one sample of ``dt`` (``timestep`` MuJoCo steps of ``h``; the integrator is
RK4 by default):

1. **Command delay.** The set point enters a queue of ``delay.command`` samples; the drive acts on
   the one that comes out.
2. **Drive.** The set point, clipped to the torque limit's pull ``N T_max / r``, is the reference
   of a first-order current loop (time constant ``T_c``); over each MuJoCo step the winch applies
   the exact mean of the loop's exponential response (the impulse over the sample is exact).
3. **Winch and cable** (a winch with inertia): the pull acts on the drum slider (reflected
   inertia, viscous and dry friction); the cable is MuJoCo's tendon spring with the dead band
   ``[0, L_rest]`` (elastic ``k = EA / l`` above its rest length, with ``l`` the free length
   updated every sample; slack, exactly no force, below it) plus the pull-only damper, switched on
   for a cable taut at the start of the sample. The cable never pushes, at any instant: the spring
   pulls or is zero, and the damper's force is clamped to pulling. With an ideal winch the current
   is the cable's tension (clipped at 0: a cable cannot push).
4. **Leg**: the hip hinge (with the disturbance's friction), the spine's slide, the chain's knee
   and ankle; the disturbance's bias and periodic torque are applied at the sample's midpoint, and
   an external ``hip_torque`` (a spasm) over the sample.
5. **Sensors** at the end of the sample: each drum's angle, quantised by the encoder (its count is
   zeroed when the trial starts, the device's homing), gives the paid-out cable, hence the cable
   length, to which the device adds the stretch its load cell implies; ``gamma`` is the least
   squares fit of the planar model to both lengths (so a stretched spine or a sagging knee shows as
   a measurement error, as on the device); ``gamma_dot`` is the difference of ``gamma`` over one
   sample, low-pass filtered (or the brace's true rate); each load cell reads its cable's force with a
   bounded uniform noise through a first-order low-pass, and the traction is their pull along the
   leg at the measured ``gamma``.
6. **Measurement delay.** The reading enters a queue of ``delay.measurement`` samples.

With :meth:`PlantParameters.ideal` the plant is the paper's rigid leg under exact tensions, and
agrees with :class:`tractionlab.RobotPlant` (RK4) up to the integrators' errors and the tensions
being held over a sample instead of the torque (``tests/test_mujoco_plant.py`` derives the bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import Disturbance
from tractionlab.model.mujoco._scalar import PlanarGeometry
from tractionlab.model.mujoco.mjcf import MjcfModel, build_mjcf, without_visuals
from tractionlab.model.mujoco.params import PlantParameters, RateEstimate
from tractionlab.model.patient import Patient
from tractionlab.model.robot import Robot
from tractionlab.model.systems import PAPER_ALPHA

__all__ = ["Home", "MujocoPlant", "PlantState", "SensorReading", "TruePose", "import_mujoco"]


def import_mujoco(field: str = "mujoco", value: Any = "not installed") -> Any:
    """The ``mujoco`` module, or a clear error naming the extra that installs it.

    Parameters
    ----------
    field, value : str, Any
        What the :class:`~tractionlab.ValidationError` names (e.g. ``"plant"`` for a ``[plant]`` table).
    """
    try:
        import mujoco
    except ImportError:
        expected = 'the MuJoCo package: pip install "tractionlab[mujoco]" (mujoco 3.3)'
        raise ValidationError(field, value, expected) from None
    return mujoco


@dataclass(frozen=True)
class SensorReading:
    """One sample of the device's sensors, as the controller receives it (after the delay).

    Attributes
    ----------
    time : float
        When the sensors sampled, s (``(k - delay) dt``: a delayed reading is older).
    gamma, gamma_dot : float
        Measured side bending (rad) and its rate (rad/s).
    lengths : tuple of 2 floats
        Cable lengths the device reads (encoders, stretch-compensated if so configured), m.
    tensions : tuple of 2 floats
        Load-cell readings of the cable forces, N.
    traction : float
        Traction along the leg the device computes from them at the measured ``gamma``, N.

    The fields of :class:`tractionlab.Measurement` (the supervisor's input) are among these.
    """

    time: float
    gamma: float
    gamma_dot: float
    lengths: tuple[float, float]
    tensions: tuple[float, float]
    traction: float

    def as_tuple(self) -> tuple[float, ...]:
        """``(time, gamma, gamma_dot, L1, L2, T1, T2, traction)``."""
        return (self.time, self.gamma, self.gamma_dot, *self.lengths, *self.tensions, self.traction)

    @classmethod
    def from_tuple(cls, x: Any) -> SensorReading:
        """The inverse of :meth:`as_tuple`."""
        t, g, gd, l1, l2, t1, t2, f = (float(e) for e in x)
        return cls(time=t, gamma=g, gamma_dot=gd, lengths=(l1, l2), tensions=(t1, t2), traction=f)


@dataclass(frozen=True)
class Home:
    """The device's calibration at the start of a trial (homing): constant during the trial.

    Attributes
    ----------
    lengths : tuple of 2 floats
        True cable lengths (anchor to brace) at homing, m.
    drum_angles : tuple of 2 floats
        Drum angles at homing, rad (the encoders count from here).
    stretch : tuple of 2 floats
        Each cable's stretch at homing, tension over stiffness, m.
    """

    lengths: tuple[float, float]
    drum_angles: tuple[float, float]
    stretch: tuple[float, float]


@dataclass(frozen=True, eq=False)
class PlantState:
    """Everything :meth:`MujocoPlant.step` needs, as values (arrays are read-only copies).

    Attributes
    ----------
    k : int
        Sample index (time ``k dt``).
    qpos, qvel : numpy.ndarray
        MuJoCo's generalised positions and velocities (``plant.joint_names`` gives their order).
    warmstart : numpy.ndarray
        MuJoCo's ``qacc_warmstart`` (the constraint solver's warm start).
    current : tuple of 2 floats
        Each current loop's output, as cable pull, N.
    gamma_prev : float
        The last measured ``gamma`` (before the delay), rad: the difference's previous value and
        the forward kinematics' starting guess.
    rate : float
        The rate filter's state, rad/s.
    load : tuple of 2 floats
        The load-cell filters' states, N.
    commands : tuple
        Set points waiting in the command delay, oldest first (``delay.command`` pairs).
    readings : tuple of SensorReading
        Readings in the measurement delay, oldest first (``delay.measurement + 1``); the oldest is
        what the controller sees now (:attr:`reading`).
    home : Home
        The trial's homing.
    stiffness : tuple of 2 floats
        Each cable's stiffness ``EA / l`` for the next sample, N/m (a function of the drum
        positions, kept with them).
    taut : tuple of 2 bools
        Whether each cable is taut (its damper is on for the next sample).
    """

    k: int
    qpos: np.ndarray
    qvel: np.ndarray
    warmstart: np.ndarray
    current: tuple[float, float]
    gamma_prev: float
    rate: float
    load: tuple[float, float]
    commands: tuple[tuple[float, float], ...]
    readings: tuple[SensorReading, ...]
    home: Home
    stiffness: tuple[float, float]
    taut: tuple[bool, bool]

    @property
    def reading(self) -> SensorReading:
        """The reading available to the controller at this sample."""
        return self.readings[0]


@dataclass(frozen=True)
class TruePose:
    """The true state behind a reading (for analysis; a controller never sees it).

    Attributes
    ----------
    gamma, gamma_dot : float
        The hip's side bending and rate, rad and rad/s.
    brace_gamma : float
        The brace's angle about the hip in the holder plane, rad (differs from ``gamma`` by the
        knee's varus-valgus): what the device's cable lengths measure.
    brace_gamma_dot : float
        Its rate, rad/s.
    spine : float
        The spine's elongation along the leg, m (0 without the spine slide).
    lengths : tuple of 2 floats
        Cable lengths, anchor to brace, m.
    tensions : tuple of 2 floats
        Cable forces, N (>= 0).
    stretch : tuple of 2 floats
        Each cable's length over its rest length, m (negative: slack; 0 with an ideal winch,
        whose cable is inextensible).
    """

    gamma: float
    gamma_dot: float
    brace_gamma: float
    brace_gamma_dot: float
    spine: float
    lengths: tuple[float, float]
    tensions: tuple[float, float]
    stretch: tuple[float, float]


def _unit(seed: int, k: int, i: int) -> float:
    """A uniform number in [-1, 1) from (seed, sample, channel): splitmix64, no generator state."""
    mask = (1 << 64) - 1
    x = (seed * 0x9E3779B97F4A7C15 + (k & mask) * 0xD1B54A32D192ED03 + i * 0x8CB92BA72F3D8DD7) & mask
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & mask
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & mask
    x ^= x >> 31
    return (x >> 11) * 2.0**-52 - 1.0


def _pole(cutoff: float, dt: float) -> float:
    """``exp(-2 pi f_c dt)`` of a first-order low-pass (0: no filter)."""
    return 0.0 if cutoff == 0.0 else math.exp(-2.0 * math.pi * cutoff * dt)


def _frozen(x: np.ndarray) -> np.ndarray:
    out = np.array(x, dtype=float)
    out.flags.writeable = False
    return out


class MujocoPlant:
    """The robot and the leg in MuJoCo, with winches, sensors and delays (see the module docstring).

    Parameters
    ----------
    robot : Robot
        Geometry, tension limits and (for a rigid leg) the leg.
    alpha : float
        Extension (frame tilt), rad, inside ``robot.alpha_limits``; fixed for the plant's life.
    parameters : PlantParameters, optional
        Every non-ideality (default: the realistic defaults; :meth:`PlantParameters.ideal` for none).
    patient : Patient, optional
        The leg chain's segments (default: de Leva's proportions scaled to ``robot.leg``).
    dt : float
        Sample time, s; a whole multiple of ``parameters.timestep``.
    disturbance : Disturbance, optional
        ``T_d`` on the hip: its viscous friction as the joint's damping, its Coulomb friction as a
        clipped-linear dry friction with the same velocity scale (instead of the tanh law), its
        bias and periodic torque applied at each sample's midpoint.
    """

    def __init__(
        self,
        robot: Robot,
        alpha: float = PAPER_ALPHA,
        parameters: PlantParameters | None = None,
        *,
        patient: Patient | None = None,
        dt: float = 0.005,
        disturbance: Disturbance | None = None,
    ) -> None:
        params = PlantParameters() if parameters is None else parameters
        if not isinstance(robot, Robot):
            raise ValidationError("robot", robot, "a tractionlab.Robot")
        a = v.real("alpha", alpha)
        if not robot.alpha_limits[0] <= a <= robot.alpha_limits[1]:
            raise ValidationError("alpha", a, f"an extension inside robot.alpha_limits {robot.alpha_limits} rad")
        dt = v.positive("dt", dt)
        n = round(dt / params.timestep)
        if n < 1 or abs(n * params.timestep - dt) > 1e-9 * dt:
            raise ValidationError("plant.timestep", params.timestep, f"a whole fraction of the sample time dt = {dt} s")
        mujoco = import_mujoco()
        self._mj = mujoco
        self.robot, self.alpha, self.parameters, self.patient = robot, a, params, patient
        self.dt, self.substeps, self.disturbance = dt, n, disturbance
        self.mjcf: MjcfModel = build_mjcf(robot, a, params, patient, disturbance)
        self.model = mujoco.MjModel.from_xml_string(without_visuals(self.mjcf.xml))
        self._data = mujoco.MjData(self.model)
        self.geometry = PlanarGeometry(robot)
        self._index()

    def _index(self) -> None:
        m, mj = self.model, self._mj
        jnt = {m.joint(i).name: i for i in range(m.njnt)}
        #: Names of the joints, in the order of ``PlantState.qpos`` (every joint has one coordinate).
        self.joint_names: tuple[str, ...] = tuple(jnt)
        self._hip_q, self._hip_v = int(m.jnt_qposadr[jnt["hip"]]), int(m.jnt_dofadr[jnt["hip"]])
        self._spine_q = int(m.jnt_qposadr[jnt["spine"]]) if "spine" in jnt else None
        self._winch = self.mjcf.winch
        self._drum_q = tuple(int(m.jnt_qposadr[jnt[f"drum_{i}"]]) for i in (1, 2)) if self._winch else ()
        self._tendon = tuple(mj.mj_name2id(m, mj.mjtObj.mjOBJ_TENDON, f"cable_{i}") for i in (1, 2))
        self._cable_act = tuple(mj.mj_name2id(m, mj.mjtObj.mjOBJ_ACTUATOR, f"cable_{i}") for i in (1, 2))
        self._winch_act = (
            tuple(mj.mj_name2id(m, mj.mjtObj.mjOBJ_ACTUATOR, f"winch_{i}") for i in (1, 2)) if self._winch else ()
        )
        self._brace_site = mj.mj_name2id(m, mj.mjtObj.mjOBJ_SITE, "brace")
        self._frame_body = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "frame")
        p = self.parameters
        w = p.winch
        self._limit = w.tension_limit
        counts = p.encoder.counts_per_rev
        self._count = 0.0 if counts == 0 else 2.0 * math.pi / (counts * w.gear_ratio)
        self._rate_pole = _pole(p.rate.cutoff, self.dt)
        self._load_pole = _pole(p.load_cell.cutoff, self.dt)
        # constants of the hot loop, as plain floats
        self._ea, self._span, self._tau = p.cable.axial_stiffness, p.cable.drum_span, p.cable.damping_time
        # the rest lengths and the slider offset as MuJoCo compiled them (the spring uses those)
        self._d0 = self.mjcf.slider_offset
        self._rest = (
            (float(m.tendon_lengthspring[self._tendon[0], 1]), float(m.tendon_lengthspring[self._tendon[1], 1]))
            if self._winch
            else (0.0, 0.0)
        )
        self._radius = w.drum_radius
        #: MuJoCo's warnings of an unstable simulation: after a bad position, velocity or acceleration
        #: mj_step resets the data, after a bad command it zeroes the controls, both silently.
        warn = mj.mjtWarning
        self._unstable = tuple(int(x) for x in (warn.mjWARN_BADQPOS, warn.mjWARN_BADQVEL, warn.mjWARN_BADQACC,
                                                warn.mjWARN_BADCTRL))  # fmt: skip

    # ------------------------------------------------------------------ MuJoCo scratch
    def _load(self, state: PlantState) -> None:
        d = self._data
        d.qpos[:] = state.qpos
        d.qvel[:] = state.qvel
        d.qacc_warmstart[:] = state.warmstart
        d.time = state.k * self.dt
        d.ctrl[:] = 0.0
        d.qfrc_applied[:] = 0.0

    def _cables(self) -> tuple[list[float], list[float], list[float]]:
        """After a position pass: geometric lengths, stretches and stiffnesses ``EA / l`` of both cables."""
        d, ea, span = self._data, self._ea, self._span
        ten = d.ten_length
        if not self._winch:
            lengths = [float(ten[self._tendon[0]]), float(ten[self._tendon[1]])]
            return lengths, [0.0, 0.0], [ea / (span + lengths[0]), ea / (span + lengths[1])]
        lengths, stretch, stiff = [], [], []
        for i in (0, 1):
            lt, q = float(ten[self._tendon[i]]), float(d.qpos[self._drum_q[i]])
            lengths.append(lt - self._d0 - q)
            stretch.append(lt - self._rest[i])
            stiff.append(ea / (span + self._rest[i] - self._d0 - q))
        return lengths, stretch, stiff

    def _tensions_now(self, stretch: list[float], stiff: list[float], current: tuple[float, float]) -> list[float]:
        """True cable forces after a velocity pass (spring plus the damper of a taut, lengthening cable)."""
        if not self._winch:
            return [max(current[0], 0.0), max(current[1], 0.0)]
        rate = self._data.ten_velocity
        out = []
        for i in (0, 1):
            if stretch[i] <= 0.0:
                out.append(0.0)
            else:
                out.append(stiff[i] * stretch[i] + max(0.0, self._tau * stiff[i] * float(rate[self._tendon[i]])))
        return out

    def _drum_angles(self, lengths: list[float]) -> list[float]:
        """Drum angles, rad: cable reeled in over the drum radius (ideal winch: from the lengths)."""
        r = self._radius
        if self._winch:
            return [float(self._data.qpos[self._drum_q[0]]) / r, float(self._data.qpos[self._drum_q[1]]) / r]
        return [-lengths[0] / r, -lengths[1] / r]

    def _set_actuation(self, pull: tuple[float, float], taut: tuple[bool, bool]) -> None:
        ctrl = self._data.ctrl
        if self._winch:
            w, c = self._winch_act, self._cable_act
            ctrl[w[0]], ctrl[w[1]] = pull
            ctrl[c[0]], ctrl[c[1]] = float(taut[0]), float(taut[1])
        else:
            c = self._cable_act
            ctrl[c[0]], ctrl[c[1]] = max(pull[0], 0.0), max(pull[1], 0.0)

    # ------------------------------------------------------------------ the block
    def hold_tensions(self, gamma: float, traction: float = 100.0) -> tuple[float, float]:
        """Tensions that hold the robot's model leg at ``gamma`` against gravity with a traction, N."""
        u = float(self.robot.gravity_torque(gamma, self.alpha))
        return self.geometry.tensions(u, traction, gamma)

    def init_state(
        self, gamma: float = 0.0, gamma_dot: float = 0.0, tensions: Any = None, *, traction: float = 100.0
    ) -> PlantState:
        """The state at the start of a trial: the hip at ``(gamma, gamma_dot)``, everything else at rest.

        The drums, the spine's slide and the chain's joints are put in static equilibrium under the
        cable ``tensions`` (default :meth:`hold_tensions` with ``traction``), the current loops and
        the command queue hold those tensions, the encoders are homed (the first reading is exact),
        and the measurement queue holds that reading.
        """
        g0, w0 = v.real("gamma", gamma), v.real("gamma_dot", gamma_dot)
        t = self.hold_tensions(g0, traction) if tensions is None else v.vector("tensions", tensions, 2)
        t = (min(max(t[0], 0.0), self._limit), min(max(t[1], 0.0), self._limit))
        d = self._data
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self._hip_q], d.qvel[self._hip_v] = g0, w0
        d.qacc_warmstart[:] = 0.0
        d.time = 0.0
        d.qfrc_applied[:] = 0.0
        self._set_actuation(t, (False, False))
        self._settle(t)
        self._mj.mj_forward(self.model, d)
        lengths, stretch, stiff = self._cables()
        angles = self._drum_angles(lengths)
        home = Home(lengths=(lengths[0], lengths[1]), drum_angles=(angles[0], angles[1]),
                    stretch=(max(stretch[0], 0.0), max(stretch[1], 0.0)))  # fmt: skip
        true_t = self._tensions_now(stretch, stiff, t)
        gamma_m = self.geometry.side_bending((lengths[0], lengths[1]), g0)
        traction_m = self.geometry.traction((true_t[0], true_t[1]), gamma_m)
        readings = tuple(
            SensorReading(-j * self.dt, gamma_m, w0, home.lengths, (true_t[0], true_t[1]), traction_m)
            for j in range(self.parameters.delay.measurement, -1, -1)
        )
        return PlantState(
            k=0,
            qpos=_frozen(d.qpos),
            qvel=_frozen(d.qvel),
            warmstart=_frozen(d.qacc_warmstart),
            current=t,
            gamma_prev=gamma_m,
            rate=w0,
            load=(true_t[0], true_t[1]),
            commands=(t,) * self.parameters.delay.command,
            readings=readings,
            home=home,
            stiffness=(stiff[0], stiff[1]),
            taut=(stretch[0] > 0.0, stretch[1] > 0.0),
        )

    def _settle(self, tensions: tuple[float, float]) -> None:
        """The static equilibrium of every degree of freedom but the hip, in place on MjData.

        Newton with a finite-difference Jacobian; with winches, repeated until the cables'
        stiffnesses ``EA / l`` (which depend on the drums' positions) agree with the positions.
        """
        m, d, mj = self.model, self._data, self._mj
        mj.mj_fwdPosition(m, d)
        slack: list[int] = []
        if self._winch:  # start each taut drum at the stretch of its tension, a slack one 1 mm slack
            lengths, _, stiff = self._cables()
            for i in (0, 1):
                delta = tensions[i] / stiff[i] if tensions[i] > 0.0 else -1e-3
                d.qpos[self._drum_q[i]] = self._rest[i] + delta - self._d0 - lengths[i]
                if tensions[i] <= 0.0:
                    slack.append(self._drum_q[i])
        # every joint has one coordinate: position and velocity indices coincide
        free = [j for j in range(m.nv) if j != self._hip_v and j not in slack]
        for _ in range(20):
            if self._winch:
                mj.mj_fwdPosition(m, d)
                stiff = self._cables()[2]
                change = max(abs(stiff[i] - m.tendon_stiffness[self._tendon[i]]) / stiff[i] for i in (0, 1))
                for i in (0, 1):
                    m.tendon_stiffness[self._tendon[i]] = stiff[i]
            self._newton(free, tensions)
            if not self._winch or change < 1e-13:
                return

    def _newton(self, free: list[int], tensions: tuple[float, float]) -> None:
        m, d, mj = self.model, self._data, self._mj

        def residual() -> np.ndarray:
            mj.mj_forward(m, d)
            f = d.qfrc_passive + d.qfrc_actuator + d.qfrc_applied - d.qfrc_bias
            return np.array([f[j] for j in free])

        for _ in range(30):
            r0 = residual()
            if not free or np.max(np.abs(r0)) < 1e-9:
                return
            jac = np.empty((len(free), len(free)))
            for c, j in enumerate(free):
                d.qpos[j] += 1e-7
                jac[:, c] = (residual() - r0) / 1e-7
                d.qpos[j] -= 1e-7
            step = np.linalg.solve(jac, -r0)
            for c, j in enumerate(free):
                d.qpos[j] += step[c]
        raise ValidationError("init_state", tensions, "tensions under which the leg has a static equilibrium")

    def step(self, state: PlantState, tensions: Any, *, hip_torque: float = 0.0) -> tuple[SensorReading, PlantState]:
        """One sample under the commanded cable ``tensions`` (N, the winches' set points).

        ``hip_torque`` is an external torque about the hip over the sample (N m, on the side of
        ``u`` in eq. 11: a spasm, a therapist's hand), an input of the plant, not a command.
        Returns the reading the controller sees at the next sample and the next state.

        Raises
        ------
        ValidationError
            Set points that are not two finite numbers.
        FloatingPointError
            The simulation diverged within the sample (MuJoCo found a non-finite or huge state or
            command; it would reset the state silently, so the step refuses to return one).
        """
        if not isinstance(state, PlantState):
            raise ValidationError("state", state, "a PlantState from init_state or step")
        t1, t2 = float(tensions[0]), float(tensions[1])
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise ValidationError("tensions", tensions, "two finite tension set points, N")
        queue = (*state.commands, (t1, t2))
        applied, commands = queue[0], queue[1:]
        lim = self._limit
        low = -lim if self._winch else 0.0
        target = (min(max(applied[0], low), lim), min(max(applied[1], low), lim))
        m, d, mj = self.model, self._data, self._mj
        self._load(state)
        if self._winch:
            for i in (0, 1):
                m.tendon_stiffness[self._tendon[i]] = state.stiffness[i]
                m.actuator_gainprm[self._cable_act[i], 2] = -self._tau * state.stiffness[i]
        dist = self.disturbance
        d.qfrc_applied[self._hip_v] = float(hip_torque)
        if dist is not None:
            t_mid = (state.k + 0.5) * self.dt
            d.qfrc_applied[self._hip_v] -= dist.bias + dist.amplitude * math.sin(
                2.0 * math.pi * dist.frequency * t_mid + dist.phase
            )
        warned = d.warning
        for i in self._unstable:
            warned[i].number = 0
        current = self._integrate(state.current, target, state.taut)
        if warned[self._unstable[0]].number or warned[self._unstable[1]].number or \
                warned[self._unstable[2]].number or warned[self._unstable[3]].number:  # fmt: skip
            raise FloatingPointError(
                f"the MuJoCo simulation diverged in the sample from t = {state.k * self.dt:.6g} s (a non-finite or "
                f"huge position, velocity, acceleration or command; set points {applied})"
            )
        mj.mj_fwdPosition(m, d)
        mj.mj_fwdVelocity(m, d)
        return self._sense(state, current, commands)

    def _integrate(
        self, current: tuple[float, float], target: tuple[float, float], taut: tuple[bool, bool]
    ) -> tuple[float, float]:
        """The sample's MuJoCo steps under the current loops' output.

        Over each step the winch applies the exact mean of the first-order loop's response; once one
        step leaves less than 1 % of the difference to the set point, that step carries the exact
        integral of the whole remaining response and the rest of the sample runs at the set point
        (the impulse over the sample stays exact).
        """
        m, d, mj = self.model, self._data, self._mj
        n, h, tc = self.substeps, self.parameters.timestep, self.parameters.winch.current_time_constant
        if tc == 0.0 or (current[0] == target[0] and current[1] == target[1]):
            self._set_actuation(target, taut)
            mj.mj_step(m, d, n)
            return target
        e = math.exp(-h / tc)
        i1, i2 = current[0] - target[0], current[1] - target[1]
        for j in range(n):
            if e < 0.01 or j == n - 1:
                rest = n - j
                g = tc / h * (1.0 - math.exp(-rest * h / tc))
                self._set_actuation((target[0] + i1 * g, target[1] + i2 * g), taut)
                mj.mj_step(m, d)
                if rest > 1:
                    self._set_actuation(target, taut)
                    mj.mj_step(m, d, rest - 1)
                f = math.exp(-rest * h / tc)
                return target[0] + i1 * f, target[1] + i2 * f
            g = tc / h * (1.0 - e)
            self._set_actuation((target[0] + i1 * g, target[1] + i2 * g), taut)
            mj.mj_step(m, d)
            i1, i2 = i1 * e, i2 * e
        return target[0] + i1, target[1] + i2  # pragma: no cover - the loop returns at j = n - 1

    def _sense(
        self, state: PlantState, current: tuple[float, float], commands: tuple[tuple[float, float], ...]
    ) -> tuple[SensorReading, PlantState]:
        """The sensors after a position and velocity pass at the end of the sample, and the next state."""
        d, p, k = self._data, self.parameters, state.k + 1
        lengths, stretch, stiff = self._cables()
        true_t = self._tensions_now(stretch, stiff, current)
        angles = self._drum_angles(lengths)
        home, r, ea, span = state.home, self._radius, self._ea, self._span
        noise, lp, seed = p.load_cell.noise, self._load_pole, p.load_cell.seed
        v1, v2 = (noise * _unit(seed, k, 0), noise * _unit(seed, k, 1)) if noise else (0.0, 0.0)
        load = (lp * state.load[0] + (1.0 - lp) * (true_t[0] + v1), lp * state.load[1] + (1.0 - lp) * (true_t[1] + v2))
        compensate = self._winch and p.encoder.stretch_compensation
        read = []
        for i in (0, 1):
            rel = angles[i] - home.drum_angles[i]
            if self._count > 0.0:
                rel = self._count * math.floor(rel / self._count)
            ell = home.lengths[i] - r * rel
            if compensate:
                ell += load[i] * (span + ell) / ea - home.stretch[i]
            read.append(ell)
        gamma_m = self.geometry.side_bending((read[0], read[1]), state.gamma_prev, 3)
        if p.rate.estimate == RateEstimate.IDEAL:
            rate = self._brace_rate()
        else:
            rate = self._rate_pole * state.rate + (1.0 - self._rate_pole) * (gamma_m - state.gamma_prev) / self.dt
        reading = SensorReading(
            k * self.dt, gamma_m, rate, (read[0], read[1]), load, self.geometry.traction(load, gamma_m)
        )
        readings = (*state.readings[1:], reading)
        new = PlantState(
            k=k,
            qpos=_frozen(d.qpos),
            qvel=_frozen(d.qvel),
            warmstart=_frozen(d.qacc_warmstart),
            current=current,
            gamma_prev=gamma_m,
            rate=rate,
            load=load,
            commands=commands,
            readings=readings,
            home=home,
            stiffness=(stiff[0], stiff[1]),
            taut=(stretch[0] > 0.0, stretch[1] > 0.0),
        )
        return readings[0], new

    def _brace_rate(self) -> float:
        """After a velocity pass: the true rate of the brace's angle about the hip in the holder plane, rad/s.

        The quantity the measured ``gamma`` estimates; for a rigid leg it is the hip's rate.
        """
        m, d, mj = self.model, self._data, self._mj
        vel = np.empty(6)
        mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_SITE, self._brace_site, vel, 0)
        frame = d.xmat[self._frame_body].reshape(3, 3)
        b = frame.T @ (d.site_xpos[self._brace_site] - d.xpos[self._frame_body])
        w = frame.T @ vel[3:]
        return float((b[0] * w[1] - b[1] * w[0]) / (b[0] * b[0] + b[1] * b[1]))

    # ------------------------------------------------------------------ analysis
    def true_pose(self, state: PlantState) -> TruePose:
        """The true state behind ``state`` (hip, brace, spine, cables)."""
        m, d, mj = self.model, self._data, self._mj
        self._load(state)
        mj.mj_fwdPosition(m, d)
        mj.mj_fwdVelocity(m, d)
        lengths, stretch, stiff = self._cables()
        tensions = self._tensions_now(stretch, stiff, state.current)
        frame = d.xmat[self._frame_body].reshape(3, 3)
        b = frame.T @ (d.site_xpos[self._brace_site] - d.xpos[self._frame_body])
        return TruePose(
            gamma=float(d.qpos[self._hip_q]),
            gamma_dot=float(d.qvel[self._hip_v]),
            brace_gamma=float(math.atan2(-b[0], b[1])),
            brace_gamma_dot=self._brace_rate(),
            spine=0.0 if self._spine_q is None else float(d.qpos[self._spine_q]),
            lengths=(lengths[0], lengths[1]),
            tensions=(tensions[0], tensions[1]),
            stretch=(stretch[0], stretch[1]),
        )

    def energy(self, state: PlantState) -> float:
        """Kinetic plus potential energy (gravity, joint springs, cable springs at ``state.stiffness``), J.

        The motors' work and the losses are not in it: with the losses off and constant pulls
        ``F_i`` on the drum sliders, ``energy - sum F_i q_i`` is conserved, up to the change of
        each cable's stiffness with its free length between samples.
        """
        m, d, mj = self.model, self._data, self._mj
        self._load(state)
        if self._winch:
            for i in (0, 1):
                m.tendon_stiffness[self._tendon[i]] = state.stiffness[i]
        mj.mj_fwdPosition(m, d)
        mj.mj_fwdVelocity(m, d)
        mj.mj_energyPos(m, d)
        mj.mj_energyVel(m, d)
        return float(d.energy[0] + d.energy[1])
