"""The traction-force loop with the CILC motion loop: tracking, anti-windup, consistency.

Error bound (stated in the README): over the hold phase of a profile, with load-cell noise
of +-3 N, actuator gain errors of -3 % / +3 % and a 10 ms actuator lag, the spine traction
stays within RMS 1.5 % and max 4 % of the profile's peak set force. Clinical tables are set
in steps of about 1 kgf (10 N) and quote accuracies of a few percent: at 300 N, 4 % is 12 N.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from tractionlab import Disturbance, LegPlant, Robot, ValidationError, deg
from tractionlab.control.force import ForceController
from tractionlab.control.ilc import CILC
from tractionlab.control.traction import ConstantTraction, HarmonicTraction, IntermittentTraction
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.model.hardware import Actuators, LoadCell
from tractionlab.model.spine import SpineModel
from tractionlab.model.systems import RobotPlant, sine_reference
from tractionlab.sim.traction import simulate_traction
from tractionlab.sim.trials import run_trials

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    ROBOT = Robot.paper()

DT = 0.005
N = 2000  # 10 s trials keep the tests fast; the README's figures use the paper's 30 s
REF = sine_reference(deg(15.0), 10.0, DT, N)
N_SHORT = 800  # 4 s trials for the tests that do not need the whole swing
REF_SHORT = sine_reference(deg(15.0), 10.0, DT, N_SHORT)
ALPHA = deg(30.0)
DIST = Disturbance(viscous=0.5, coulomb=0.3, bias=0.2, amplitude=0.5, frequency=0.15)
BOUNDS = {"x0_bound": (deg(0.5), deg(1.0)), "noise_bound": (deg(0.02), deg(0.2))}
RMS_BOUND, MAX_BOUND = 0.015, 0.04

PROFILES = {
    "step": ConstantTraction(ramp_up=0.5, hold=8.5, ramp_down=0.5, set_force=250.0),
    "intermittent": IntermittentTraction(
        ramp_up=1.0, hold=8.0, ramp_down=0.5, hold_force=300.0, rest_force=150.0, hold_time=2.0, rest_time=1.5,
        transition=0.5,
    ),
    "harmonic": HarmonicTraction(ramp_up=1.0, hold=8.0, ramp_down=0.5, mean=250.0, amplitude=80.0, frequency=0.5),
}  # fmt: skip


def _run(profile, trials=3, ref=REF, **kw):
    return simulate_traction(
        ROBOT, ALPHA, profile, CILC.paper(DT), ref, trials, disturbance=DIST, seed=3, **BOUNDS, **kw
    )


@pytest.mark.parametrize("name", list(PROFILES))
def test_traction_tracks_the_profile_while_the_motion_loop_converges(name):
    p = PROFILES[name]
    run = _run(p)
    peak = p.peak
    rms, mx = run.traction_rms(), run.traction_max()
    assert np.all(rms <= RMS_BOUND * peak), rms
    assert np.all(mx <= MAX_BOUND * peak), mx
    # The motion loop learns at the same time: MSE of gamma falls trial by trial.
    mse = run.tracking_mse[:, 0]
    assert np.all(np.diff(mse) < 0.0) and mse[-1] < 0.1 * mse[0], mse
    # Tensions never leave the limits and every demand was met.
    assert np.all(run.tensions_cmd >= ROBOT.tension_min - 1e-9) and np.all(run.tensions_cmd <= ROBOT.tension_max + 1e-9)
    assert np.all(run.feasible[:, run.hold])
    # The load cell really is noisy: its signal differs from the true cable traction by up to the bound.
    seen = ROBOT.traction_force(run.tensions[:, :-1], run.x[:, 1:N, 0])  # the cell reads before each update
    dev = np.abs(run.traction_measured[:, 1:] - seen)
    assert 2.0 < dev.max() <= 3.0 + 1e-9
    s = run.summary()
    assert s["traction_rms_error_hold_N"] == pytest.approx(list(rms))
    assert s["trials"] == 3 and s["profile_mode"] == p.mode


def test_feedback_beats_feedforward_alone_under_actuator_errors():
    p = HarmonicTraction(ramp_up=0.5, hold=3.0, ramp_down=0.5, mean=250.0, amplitude=80.0, frequency=0.5)
    pi = _run(p, trials=1, ref=REF_SHORT)
    ff = _run(p, trials=1, ref=REF_SHORT, force_controller=ForceController(kp=0.0, ki=0.0))
    assert ff.traction_rms()[0] > RMS_BOUND * p.peak  # the bound is not met without feedback ...
    assert pi.traction_rms()[0] < ff.traction_rms()[0] / 3.0  # ... and the loop removes most of the error


def test_no_windup_when_the_limits_cap_the_traction():
    """Hold demands above what 300 N cables give; the rest force right after must be met at once."""
    robot = ROBOT.replace(tension_max=300.0)
    p = IntermittentTraction(
        ramp_up=1.0, hold=8.0, ramp_down=0.5, hold_force=320.0, rest_force=120.0, hold_time=2.0, rest_time=1.5,
        transition=0.5,
    )  # fmt: skip
    run = simulate_traction(robot, ALPHA, p, CILC.paper(DT), REF, 1, disturbance=DIST, seed=3, **BOUNDS)
    capped = run.torque_feasible[0] & ~run.feasible[0]
    assert capped.sum() > 200  # the holds were capped ...
    assert all(b.endswith("max") for b in run.binding[0][capped])
    assert np.all(run.tensions_cmd <= 300.0 + 1e-9)
    # ... and where the profile rests, the spine traction follows within the bound: no wind-up.
    rest = run.hold & (p.force(run.t) == 120.0)
    rest &= np.roll(rest, 40)  # skip the first 0.2 s of each rest (the transition ends there)
    assert rest.sum() > 200
    assert np.max(np.abs(run.traction_error[0, rest])) <= MAX_BOUND * 320.0


def test_motion_feedforward_is_clipped_to_what_the_tensions_allow():
    """Cables too weak for the motion: the learned u_f stays inside the torque box (no trial-domain wind-up)."""
    robot = ROBOT.replace(tension_max=18.0)
    p = ConstantTraction(ramp_up=1.0, hold=2.5, ramp_down=0.5, set_force=20.0)
    run = simulate_traction(robot, deg(50.0), p, CILC.paper(DT), REF_SHORT, 2, disturbance=DIST, seed=3, **BOUNDS)
    assert np.count_nonzero(~run.torque_feasible) > 0
    assert run.u_f_clipped[-1] > 0
    measured = run.reference[:N_SHORT, 0] - run.errors[-1, :N_SHORT, 0]
    per = -robot.jacobian(measured)[..., None] * np.array([robot.tension_min, robot.tension_max])
    lo, hi = per.min(axis=-1).sum(axis=-1), per.max(axis=-1).sum(axis=-1)
    u_f = run.memory.u_f[:, 0]
    assert np.all(u_f >= lo - 1e-9) and np.all(u_f <= hi + 1e-9)
    assert np.all(np.isfinite(run.x))


def test_ideal_actuators_reduce_to_the_motion_only_simulation():
    """With exact actuators, exact pose and feasible demands the torque is u: the states equal run_trials'.

    (With output noise they differ: the tensions are computed at the measured pose, the torque
    acts at the true one.)
    """
    p = ConstantTraction(ramp_up=0.5, hold=3.0, ramp_down=0.5, set_force=250.0)
    ideal = {"actuators": Actuators(time_constant=0.0, gain=(1.0, 1.0)), "load_cell": LoadCell(noise=0.0)}
    run = simulate_traction(
        ROBOT, ALPHA, p, CILC.paper(DT), REF_SHORT, 2, disturbance=DIST, seed=3, x0_bound=BOUNDS["x0_bound"], **ideal
    )
    assert np.all(run.torque_feasible)
    np.testing.assert_allclose(run.torque, run.u, atol=1e-9)
    plant = RobotPlant(LegPlant(ROBOT, ALPHA, DIST), DT, "rk4", 2)
    ref = run_trials(plant, CILC.paper(DT), REF_SHORT, 2, seed=3, x0_bound=BOUNDS["x0_bound"])
    np.testing.assert_allclose(run.x, ref.x, atol=1e-9)
    np.testing.assert_allclose(run.tracking_mse, ref.tracking_mse, rtol=1e-7)
    # Without noise or actuator errors the loop holds the set force to the spine dynamics' small transient.
    assert run.traction_rms()[-1] < 0.5


def test_spine_discretisation_is_exact_against_fine_integration():
    spine = SpineModel()
    m, dt = 14.0, 0.005
    ad, bd = spine.discrete(m, dt)
    z = np.array([0.002, -0.01])
    w = 150.0
    zf = z.copy()
    h = dt / 2000
    for _ in range(2000):  # RK4 of m s'' = w - k s - c s'

        def f(q):
            return np.array([q[1], (w - spine.stiffness * q[0] - spine.damping * q[1]) / m])

        k1 = f(zf)
        k2 = f(zf + h / 2 * k1)
        k3 = f(zf + h / 2 * k2)
        k4 = f(zf + h * k3)
        zf = zf + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(ad @ z + bd * w, zf, rtol=1e-9, atol=1e-12)
    # Static: s = w / k.
    zs = np.zeros(2)
    for _ in range(4000):
        zs = ad @ zs + bd * w
    assert spine.force(*zs) == pytest.approx(w, rel=1e-6)


def test_steady_spine_traction_is_cable_traction_less_the_leg_load():
    p = ConstantTraction(ramp_up=1.0, hold=3.0, ramp_down=0.0, set_force=200.0)
    run = _run(p, trials=1, ref=REF_SHORT, load_cell=LoadCell(noise=0.0))
    g = run.x[0, :N_SHORT, 0]
    w = run.x[0, :N_SHORT, 1]
    static = run.traction_cable - leg_axial_load(ROBOT, g, ALPHA, w)
    late = run.hold & (run.t > 2.0) & (run.t < 3.8)
    np.testing.assert_allclose(run.traction_spine[0, late], static[0, late], atol=3.0)
    assert np.mean(run.traction_cable[0, late] - run.traction_spine[0, late]) == pytest.approx(
        ROBOT.leg.mass * ROBOT.gravity * np.sin(ALPHA) * np.mean(np.cos(g[late])), rel=0.05
    )


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (SpineModel, {"stiffness": 0.0}, "spine.stiffness"),
        (SpineModel, {"damping": -1.0}, "spine.damping"),
        (Actuators, {"time_constant": -0.1}, "actuators.time_constant"),
        (Actuators, {"gain": (1.0, 0.0)}, "actuators.gain[1]"),
        (LoadCell, {"noise": -1.0}, "load_cell.noise"),
        (ForceController, {"kp": -1.0}, "force.kp"),
        (ForceController, {"feedback_limit": 0.0}, "force.feedback_limit"),
        (ForceController, {"cutoff": 0.0}, "force.cutoff"),
    ],
)
def test_parameter_validation(cls, kwargs, field):
    with pytest.raises(ValidationError) as info:
        cls(**kwargs)
    assert info.value.field == field


def test_profile_longer_than_a_trial_is_refused():
    p = ConstantTraction(hold=20.0, set_force=100.0)
    with pytest.raises(ValidationError, match=r"traction\.hold"):
        simulate_traction(ROBOT, ALPHA, p, CILC.paper(DT), REF, 1)


def test_plot_traction_run_writes_files(tmp_path):
    from tractionlab.viz.plotting import plot_traction_run

    short = sine_reference(deg(15.0), 10.0, DT, 200)
    p = ConstantTraction(ramp_up=0.2, hold=0.6, ramp_down=0.2, set_force=100.0)
    run = simulate_traction(ROBOT, ALPHA, p, CILC.paper(DT), short, 2, seed=1)
    paths = plot_traction_run(run, tmp_path / "run")
    assert all(q.exists() and q.stat().st_size > 1000 for q in paths)


def test_scenario_entry_point_equals_the_explicit_call():
    from tractionlab.paper.scenario import Scenario
    from tractionlab.paper.studies import simulate_scenario_traction

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = Scenario.paper().replace(duration=2.0, trials=2)
    table = {"mode": "constant", "set_force": 150.0, "ramp_up": 0.5, "hold": 1.0, "ramp_down": 0.5}
    run = simulate_scenario_traction(sc.replace(traction=table))
    ref = sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    g = sc.cilc
    direct = simulate_traction(
        sc.robot, sc.alpha, ConstantTraction(**{k: v for k, v in table.items() if k != "mode"}),
        CILC.paper(sc.dt, L=g.L, lam=g.lam, L2=g.L2, L3=g.L3, rate=g.rate), ref, 2, disturbance=sc.disturbance,
        x0_bound=sc.initial_error, noise_bound=sc.noise, method=sc.plant, substeps=sc.substeps, seed=sc.seed,
    )  # fmt: skip
    np.testing.assert_array_equal(run.x, direct.x)
    np.testing.assert_array_equal(run.traction_spine, direct.traction_spine)
    with pytest.raises(ValidationError, match="traction"):
        simulate_scenario_traction(sc)


def test_anchor_error_is_corrected_but_a_load_cell_bias_is_not():
    """Feedback removes a 1 cm anchor error of the model; a load-cell bias shifts the spine traction by -bias."""
    p = ConstantTraction(ramp_up=0.5, hold=3.0, ramp_down=0.5, set_force=250.0)
    true = ROBOT.replace(anchor_1=(-0.61, 1.29, 0.0), anchor_2=(0.605, 1.31, 0.0))
    run = _run(p, trials=1, ref=REF_SHORT, true_robot=true)
    assert run.parameters["model_mismatch"]
    assert run.traction_rms()[0] <= RMS_BOUND * p.peak
    ff = _run(p, trials=1, ref=REF_SHORT, true_robot=true, force_controller=ForceController(kp=0.0, ki=0.0))
    assert ff.traction_rms()[0] > 2.0 * run.traction_rms()[0]
    biased = _run(p, trials=1, ref=REF_SHORT, load_cell=LoadCell(noise=3.0, bias=10.0))
    late = biased.hold & (biased.t > 1.5) & (biased.t < 3.4)
    assert np.mean(biased.traction_error[0, late]) == pytest.approx(-10.0, abs=1.0)
