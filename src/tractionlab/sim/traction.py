"""The traction-force loop: spine model, load cell, force controller, and the combined simulation.

The paper's device "can control the traction force" with a force feedback signal (Figure 1)
but models only side bending. This module models the other half (NOTES.md: the one degree of
redundancy of the two cables is the traction force on the lumbar spine).

Along the leg axis (modelling choices, each a parameter):

* **The leg's axial load.** With the frame tilted by ``alpha`` the leg's weight has a
  component ``m g e_z`` (``e_z`` the vertical component of the leg axis,
  ``sin(alpha) cos(gamma)`` for the paper's brace) pushing the leg towards the hip, and a leg
  swinging at ``gamma_dot`` needs the centripetal pull ``m d gamma_dot^2`` from the hip. In
  steady state the spine carries ``F_spine = F_c - (m g e_z - m d gamma_dot^2)``, ``F_c`` the
  cable traction at the brace (:func:`leg_axial_load`).
* **The spine** (:class:`SpineModel`): the lumbar spine, hip and soft tissue in series as a
  Kelvin-Voigt spring-damper, ``F_spine = k s + c s_dot`` (``s`` the axial elongation, m),
  loaded through the leg's axial mass ``m``: ``m s_ddot = F_c - load - F_spine``. Integrated
  exactly (zero-order hold) at the sample time.
* **The actuators** (:class:`Actuators`): each cable's tension follows its command through a
  first-order lag and a gain error (motor torque constant, pulley friction); the controller
  does not know either.
* **The load cell** (:class:`LoadCell`): in series with the brace, it measures ``F_c`` with a
  bounded uniform noise (and an optional bias).
* **The force controller** (:class:`ForceController`): feedforward of the set force plus the
  modelled leg load through the tension distribution (:meth:`Robot.tensions`, motion first),
  plus a PI correction on the filtered load-cell estimate of the spine force. Its authority
  is bounded (``feedback_limit``) so that a sensor fault cannot drive the traction far from
  the prescription, and its integrator stops while the tension limits cap the traction
  (conditional integration: no wind-up).

:func:`simulate_traction` runs this loop together with the CILC motion loop (eq. 17, 50) of
:mod:`tractionlab.control.ilc` over repeated trials.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tractionlab.control.force import ForceController
from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.model.hardware import Actuators, LoadCell
from tractionlab.model.robot import Robot
from tractionlab.model.spine import SpineModel

__all__ = ["TractionRun", "simulate_traction"]


# ---------------------------------------------------------------------------------------------
# The combined simulation: traction-force loop and CILC motion loop
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TractionRun:
    """All trials of :func:`simulate_traction`. ``T`` trials, ``N`` samples per trial.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times ``k dt`` of the inputs, s, ``(N,)``.
    reference : numpy.ndarray
        ``y_d = (gamma_d, gamma_dot_d)``, ``(N + 1, 2)``.
    x : numpy.ndarray
        True states ``(gamma, gamma_dot)``, ``(T, N + 1, 2)``.
    errors : numpy.ndarray
        ``y_d - y`` as the motion controller saw it (with noise), ``(T, N + 1, 2)``.
    tracking_errors : numpy.ndarray
        ``y_d - x`` (without noise), ``(T, N + 1, 2)``.
    mse, tracking_mse : numpy.ndarray
        Mean square of ``errors`` / ``tracking_errors`` per trial and output, ``(T, 2)``.
    u : numpy.ndarray
        Torque the motion controller asked for, ``u_f + u_b``, N m, ``(T, N)``.
    u_f, u_b : numpy.ndarray
        Its feedforward and feedback parts, N m, ``(T, N)``.
    torque : numpy.ndarray
        Torque the actual tensions gave, ``-J^T tau`` on the true robot, N m, ``(T, N)``.
    tensions : numpy.ndarray
        Actual cable tensions, N, ``(T, N, 2)``.
    tensions_cmd : numpy.ndarray
        Tensions the distribution commanded, N, ``(T, N, 2)``, inside the limits.
    traction_set : numpy.ndarray
        The profile's force, N, ``(N,)``.
    traction_spine : numpy.ndarray
        True traction on the spine ``k s + c s_dot``, N, ``(T, N)``.
    traction_cable : numpy.ndarray
        True cable traction at the brace, N, ``(T, N)``.
    traction_measured : numpy.ndarray
        Load-cell signal, N, ``(T, N)``.
    traction_cmd : numpy.ndarray
        Cable traction demanded of the distribution (feedforward + feedback), N, ``(T, N)``.
    traction_error : numpy.ndarray
        ``traction_spine - traction_set``, N, ``(T, N)``.
    hold : numpy.ndarray
        True at the samples of the profile's hold phase, ``(N,)``.
    feasible, torque_feasible : numpy.ndarray
        The distribution met both demands / the torque demand, ``(T, N)``.
    binding : numpy.ndarray
        The binding limit where a demand was not met (``""`` elsewhere), ``(T, N)``.
    margin : numpy.ndarray
        Tension margin of the commanded tensions, N, ``(T, N)``.
    u_f_clipped : numpy.ndarray
        Samples of the learned feedforward clipped to the torque the tension limits allow
        after each trial (the motion loop's anti-windup), ``(T,)``.
    memory : LearningMemory
        The CILC memory after the last trial (to resume).
    parameters : dict
        Every setting of the run, as plain data.
    """

    t: np.ndarray
    reference: np.ndarray
    x: np.ndarray
    errors: np.ndarray
    tracking_errors: np.ndarray
    mse: np.ndarray
    tracking_mse: np.ndarray
    u: np.ndarray
    u_f: np.ndarray
    u_b: np.ndarray
    torque: np.ndarray
    tensions: np.ndarray
    tensions_cmd: np.ndarray
    traction_set: np.ndarray
    traction_spine: np.ndarray
    traction_cable: np.ndarray
    traction_measured: np.ndarray
    traction_cmd: np.ndarray
    traction_error: np.ndarray
    hold: np.ndarray
    feasible: np.ndarray
    torque_feasible: np.ndarray
    binding: np.ndarray
    margin: np.ndarray
    u_f_clipped: np.ndarray
    memory: Any
    parameters: dict[str, Any]

    @property
    def trials(self) -> int:
        """Number of trials."""
        return self.x.shape[0]

    def traction_rms(self, phase: str = "hold") -> np.ndarray:
        """RMS of ``traction_error`` per trial over the hold phase (or ``"all"`` samples), N."""
        sel = self._phase(phase)
        return np.sqrt(np.mean(self.traction_error[:, sel] ** 2, axis=-1))

    def traction_max(self, phase: str = "hold") -> np.ndarray:
        """Largest ``|traction_error|`` per trial over the hold phase (or ``"all"``), N."""
        sel = self._phase(phase)
        return np.max(np.abs(self.traction_error[:, sel]), axis=-1)

    def _phase(self, phase: str) -> np.ndarray:
        if phase == "hold":
            return self.hold
        if phase == "all":
            return np.ones_like(self.hold)
        raise ValidationError("phase", phase, '"hold" or "all"')

    def summary(self) -> dict[str, Any]:
        """Plain numbers for a report: motion MSE per trial, traction errors, margins, limits."""
        peak = float(np.max(self.traction_set))
        rms, mx = self.traction_rms(), self.traction_max()
        return {
            "trials": self.trials,
            "profile_mode": self.parameters["profile"]["mode"],
            "set_force_peak_N": peak,
            "motion_mse_gamma_rad2": [float(x) for x in self.tracking_mse[:, 0]],
            "motion_mse_gamma_first_last_ratio": float(self.tracking_mse[-1, 0] / self.tracking_mse[0, 0]),
            "traction_rms_error_hold_N": [float(x) for x in rms],
            "traction_max_error_hold_N": [float(x) for x in mx],
            "traction_rms_error_hold_percent_of_peak": float(100.0 * rms[-1] / peak) if peak > 0 else float("nan"),
            "traction_max_error_hold_percent_of_peak": float(100.0 * mx[-1] / peak) if peak > 0 else float("nan"),
            "traction_rms_error_all_N": float(self.traction_rms("all")[-1]),
            "min_tension_margin_N": float(np.min(self.margin)),
            "max_tension_N": float(np.max(self.tensions)),
            "min_tension_N": float(np.min(self.tensions)),
            "traction_capped_fraction": float(np.mean(self.torque_feasible & ~self.feasible)),
            "torque_infeasible_samples": int(np.count_nonzero(~self.torque_feasible)),
            "u_f_clipped_samples": [int(x) for x in self.u_f_clipped],
        }


def _torque_box(robot: Robot, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest torque any tensions in the limits give at ``gamma``, N m."""
    per = -robot.jacobian(gamma)[..., None] * np.array([robot.tension_min, robot.tension_max])
    return per.min(axis=-1).sum(axis=-1), per.max(axis=-1).sum(axis=-1)


def simulate_traction(
    robot: Robot,
    alpha: float,
    profile: Any,
    controller: Any,
    reference: Any,
    trials: int,
    *,
    disturbance: Any = None,
    true_robot: Robot | None = None,
    force_controller: ForceController | None = None,
    spine: SpineModel | None = None,
    actuators: Actuators | None = None,
    load_cell: LoadCell | None = None,
    x0_bound: Any = 0.0,
    noise_bound: Any = 0.0,
    method: str = "rk4",
    substeps: int = 2,
    seed: int = 0,
    memory: Any = None,
) -> TractionRun:
    """Run the traction-force loop and the CILC motion loop together, trial after trial.

    Before each trial the device holds the leg at ``y_d(0)`` with the profile's first force
    (steady tensions and spine); the trial then starts from ``y_d(0)`` plus the initial-state error.

    Each sample ``k`` of a trial: the motion controller gives ``u(k)`` from the measured error
    (eq. 17-18); the force controller gives the demanded cable traction; the tension
    distribution of ``robot`` (the controller's model, motion first) turns both into tensions
    inside the limits; the actuators, the true robot's leg (eq. 47, ``method``) and the spine
    respond. After the trial the motion controller learns (eq. 17) and its feedforward is
    clipped to the torque the tension limits allow at the trial's poses (anti-windup across
    trials). The profile runs from ``t = 0`` of every trial (a repeated exercise, as ILC needs).

    Parameters
    ----------
    robot : Robot
        The controller's model: geometry, leg and tension limits.
    alpha : float
        Extension held during the trials, rad.
    profile : TractionProfile
        The traction on the spine to track; its duration must fit in a trial.
    controller : tractionlab.control.ilc.Controller
        The motion controller (``CILC.paper(dt)`` for the paper's), outputs ``(gamma,
        gamma_dot)``, one input.
    reference : tractionlab.model.systems.Reference
        ``y_d (N + 1, 2)`` and ``dt``.
    trials : int
        Number of trials (>= 1).
    disturbance : Disturbance, optional
        ``T_d`` of the true leg (eq. 11), identical in every trial.
    true_robot : Robot, optional
        The simulated robot (default ``robot``): model mismatch as a parameter.
    force_controller, spine, actuators, load_cell : optional
        Defaults :class:`ForceController`, :class:`SpineModel`, :class:`Actuators`,
        :class:`LoadCell`.
    x0_bound, noise_bound : float or array_like
        Bounds of the initial-state error and of the motion output noise, as in
        :func:`tractionlab.run_trials` (the same draws from ``seed``).
    method, substeps : str, int
        Integrator of the true leg (``"rk4"`` or ``"euler"``) and its substeps.
    seed : int
        Seed of every random draw (load-cell noise from ``default_rng((seed, 1))``).
    memory : LearningMemory, optional
        Resume the motion controller from this memory.

    Returns
    -------
    TractionRun
    """
    from tractionlab.control.ilc import LearningMemory
    from tractionlab.control.traction import TractionProfile
    from tractionlab.model.dynamics import Disturbance, LegPlant
    from tractionlab.model.systems import Reference
    from tractionlab.sim.trials import trial_draws

    if not isinstance(robot, Robot):
        raise ValidationError("robot", robot, "a tractionlab.Robot")
    true_robot = robot if true_robot is None else true_robot
    if not isinstance(true_robot, Robot):
        raise ValidationError("true_robot", true_robot, "a tractionlab.Robot")
    if not isinstance(profile, TractionProfile):
        raise ValidationError("profile", profile, "a traction profile (tractionlab.ConstantTraction, ...)")
    if not isinstance(reference, Reference) or reference.m != 2:
        raise ValidationError("reference", reference, "a tractionlab.Reference of (gamma, gamma_dot)")
    trials = v.integer("trials", trials, minimum=1)
    fc = ForceController() if force_controller is None else force_controller
    spine = SpineModel() if spine is None else spine
    act = Actuators() if actuators is None else actuators
    cell = LoadCell() if load_cell is None else load_cell
    for name, obj, cls in (
        ("force_controller", fc, ForceController), ("spine", spine, SpineModel),
        ("actuators", act, Actuators), ("load_cell", cell, LoadCell),
    ):  # fmt: skip
        if not isinstance(obj, cls):
            raise ValidationError(name, obj, f"a tractionlab.{cls.__name__}")
    dist_model = Disturbance() if disturbance is None else disturbance
    plant = LegPlant(true_robot, v.real("alpha", alpha), dist_model)
    alpha = plant.alpha
    dt, n = reference.dt, reference.n_steps
    if profile.duration > n * dt + 1e-9:
        raise ValidationError(
            "traction.hold",
            profile.hold,
            f"a profile that fits in one trial ({n * dt:g} s; it lasts {profile.duration:g} s)",
        )
    if method not in ("rk4", "euler"):
        raise ValidationError("method", method, '"rk4" or "euler"')
    substeps = v.integer("substeps", substeps, minimum=1)
    if memory is None:
        memory = controller.init_memory(n, 2, 1)
    elif not isinstance(memory, LearningMemory):
        raise ValidationError("memory", memory, "a tractionlab.LearningMemory or None")
    draws = trial_draws(seed, trials, 2, 2, n, x0_bound, noise_bound, start=memory.trial)
    cell_rng = np.random.default_rng((v.integer("seed", seed, minimum=0), 1))

    t = dt * np.arange(n)
    f_set = profile.force(t)
    f_ff = profile.force(t + fc.preview)
    hold = profile.phase(t) == "hold"
    y_d = reference.y_d
    ad, bd = spine.discrete(true_robot.leg.mass, dt)
    a_act = act.pole(dt)
    gain = np.array(act.gain)
    a_f = fc.filter_pole(dt)
    lim = fc.feedback_limit

    shape = (trials, n)
    xs = np.empty((trials, n + 1, 2))
    e_all = np.empty((trials, n + 1, 2))
    rec = {k: np.empty(shape) for k in ("u", "u_f", "u_b", "torque", "spine", "cable", "meas", "cmd", "margin")}
    tens = np.empty((*shape, 2))
    tens_cmd = np.empty((*shape, 2))
    feas = np.empty(shape, dtype=bool)
    tfeas = np.empty(shape, dtype=bool)
    binding = np.empty(shape, dtype=object)
    clipped = np.zeros(trials, dtype=int)

    for j in range(trials):
        noise_j = draws.noise[j]
        meas_noise = cell_rng.uniform(-cell.noise, cell.noise, size=n)
        x = y_d[0] + draws.x0_error[j]
        # The device holds the leg at the start pose with the profile's first force before the
        # trial begins (steady tensions and spine); the initial-state error is the only offset.
        hold0 = robot.tensions(
            robot.gravity_torque(y_d[0, 0], alpha), f_set[0] + leg_axial_load(robot, y_d[0, 0], alpha), y_d[0, 0]
        )
        tau = np.clip(gain * hold0.tensions, 0.0, None)
        w0 = float(true_robot.traction_force(tau, x[0]) - leg_axial_load(true_robot, x[0], alpha, x[1]))
        z = np.array([w0 / spine.stiffness, 0.0])
        f_filt: float | None = None
        ref_filt = 0.0
        integ = 0.0
        state = controller.start_trial(memory)
        for k in range(n):
            xs[j, k] = x
            y = x + noise_j[k]
            e = y_d[k] - y
            e_all[j, k] = e
            out = controller.step(k, e, memory, state)
            state = out.state
            u_cmd = float(np.asarray(out.u).reshape(-1)[0])
            # Force loop: filtered load cell, estimate of the spine traction, PI with bounded authority.
            f_meas = float(true_robot.traction_force(tau, x[0])) + cell.bias + meas_noise[k]
            load_hat = float(leg_axial_load(robot, y[0], alpha, y[1]))
            if f_filt is None:
                f_filt, ref_filt = f_meas, f_meas - load_hat
            f_filt = a_f * f_filt + (1.0 - a_f) * f_meas
            ref_filt = a_f * ref_filt + (1.0 - a_f) * f_set[k]
            err_f = ref_filt - (f_filt - load_hat)
            fb = min(max(fc.kp * err_f + integ, -lim), lim)
            f_cmd = f_ff[k] + load_hat + fb
            d = robot.tensions(u_cmd, f_cmd, y[0])
            # Conditional integration: no integration while the limits cap the traction in the
            # direction the error pushes (anti-windup), and never beyond the authority bound.
            got = float(d.traction)
            capped = (err_f > 0.0 and got < f_cmd - 1e-6) or (err_f < 0.0 and got > f_cmd + 1e-6)
            if not capped:
                integ = min(max(integ + fc.ki * dt * err_f, -lim), lim)
            # Actuators, leg, spine.
            tau = a_act * tau + (1.0 - a_act) * np.maximum(gain * d.tensions, 0.0)
            torque = float(true_robot.generalized_torque(tau, x[0]))
            cable = float(true_robot.traction_force(tau, x[0]))
            rec["spine"][j, k] = spine.stiffness * z[0] + spine.damping * z[1]
            z = ad @ z + bd * (cable - float(leg_axial_load(true_robot, x[0], alpha, x[1])))
            x = plant.step(k * dt, x, torque, dt, method, substeps)
            rec["u"][j, k], rec["u_f"][j, k], rec["u_b"][j, k] = u_cmd, float(out.u_f[0]), float(out.u_b[0])
            rec["torque"][j, k], rec["cable"][j, k], rec["meas"][j, k], rec["cmd"][j, k] = torque, cable, f_meas, f_cmd
            rec["margin"][j, k] = float(d.margin)
            tens[j, k], tens_cmd[j, k] = tau, d.tensions
            feas[j, k], tfeas[j, k], binding[j, k] = bool(d.feasible), bool(d.torque_feasible), str(d.binding)
        xs[j, n] = x
        e_all[j, n] = y_d[n] - (x + noise_j[n])
        memory = controller.learn(memory, e_all[j], rec["u_b"][j][:, None])
        # Anti-windup across trials: the learned feedforward never asks for more torque than
        # the tension limits can give at the poses measured in this trial.
        lo, hi = _torque_box(robot, y_d[:n, 0] - e_all[j, :n, 0])
        u_f = memory.u_f[..., 0]
        over = (u_f < lo) | (u_f > hi)
        clipped[j] = int(np.count_nonzero(over))
        if clipped[j]:
            memory = replace(memory, u_f=np.clip(u_f, lo, hi)[:, None])

    tracking = y_d - xs
    return TractionRun(
        t=t,
        reference=np.array(y_d),
        x=xs,
        errors=e_all,
        tracking_errors=tracking,
        mse=np.mean(e_all**2, axis=-2),
        tracking_mse=np.mean(tracking**2, axis=-2),
        u=rec["u"],
        u_f=rec["u_f"],
        u_b=rec["u_b"],
        torque=rec["torque"],
        tensions=tens,
        tensions_cmd=tens_cmd,
        traction_set=f_set,
        traction_spine=rec["spine"],
        traction_cable=rec["cable"],
        traction_measured=rec["meas"],
        traction_cmd=rec["cmd"],
        traction_error=rec["spine"] - f_set,
        hold=hold,
        feasible=feas,
        torque_feasible=tfeas,
        binding=binding.astype(str),
        margin=rec["margin"],
        u_f_clipped=clipped,
        memory=memory,
        parameters={
            "alpha": alpha,
            "dt": dt,
            "n_steps": n,
            "trials": trials,
            "seed": seed,
            "method": method,
            "substeps": substeps,
            "profile": profile.to_dict(),
            "force_controller": {
                "kp": fc.kp,
                "ki": fc.ki,
                "cutoff": fc.cutoff,
                "feedback_limit": fc.feedback_limit,
                "preview": fc.preview,
            },
            "spine": {"stiffness": spine.stiffness, "damping": spine.damping},
            "actuators": {"time_constant": act.time_constant, "gain": list(act.gain)},
            "load_cell": {"noise": cell.noise, "bias": cell.bias},
            "x0_bound": np.broadcast_to(np.asarray(x0_bound, dtype=float), (2,)).tolist(),
            "noise_bound": np.broadcast_to(np.asarray(noise_bound, dtype=float), (2,)).tolist(),
            "model_mismatch": true_robot != robot,
        },
    )
