"""run_trials: the paper's claim, draws from one seed, resuming, batching, the learning guard."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.control.ilc import CILC, PID, LearningGuard, LearningMemory, NormOptimalILC
from tractionlab.model.systems import DiscreteSystem, RobotPlant, robot_system, sine_reference
from tractionlab.sim.trials import run_trials, trial_draws

DT = 0.005
DIST = tl.Disturbance(viscous=0.5, coulomb=0.3, bias=0.2, amplitude=0.5, frequency=0.3)


def paper_robot() -> tl.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        return tl.Robot.paper()


def test_paper_claim_mse_of_x1_falls_100_times_in_10_trials() -> None:
    """Section IV: the paper's gains, no noise, the same disturbance every trial (Figures 6-7)."""
    ref = sine_reference()  # 15 deg, 10 s period, dt = 5 ms, N = 6000
    model = robot_system(paper_robot(), disturbance=DIST)
    res = run_trials(model, CILC.paper(DT), ref, 10)
    assert res.errors.shape == (10, 6001, 2)
    assert res.mse.shape == (10, 2)
    assert res.mse_reduction(0) >= 100.0
    # Monotone fall of the MSE of x1 over the 10 trials (Figure 6).
    assert np.all(np.diff(res.mse[:, 0]) < 0)
    # The first trial is the feedback alone: it equals a feedback-only run.
    fb_only = run_trials(model, CILC.feedback_only(CILC.paper(DT).feedback), ref, 1)
    np.testing.assert_allclose(fb_only.errors[0], res.errors[0], rtol=0, atol=1e-15)


def test_trial_draws_follow_the_documented_order() -> None:
    d = trial_draws(7, 3, p=2, m=2, n_steps=10, x0_bound=[0.1, 0.2], noise_bound=0.01)
    rng = np.random.default_rng(7)
    for j in range(3):
        np.testing.assert_array_equal(d.x0_error[j], rng.uniform(-np.array([0.1, 0.2]), [0.1, 0.2], size=2))
        np.testing.assert_array_equal(d.noise[j], rng.uniform(-0.01, 0.01, size=(11, 2)))
    later = trial_draws(7, 2, p=2, m=2, n_steps=10, x0_bound=[0.1, 0.2], noise_bound=0.01, start=1)
    np.testing.assert_array_equal(later.noise, d.noise[1:])
    # A zero bound still draws (zeros), so the other source keeps its numbers.
    no_x0 = trial_draws(7, 3, p=2, m=2, n_steps=10, x0_bound=0.0, noise_bound=0.01)
    np.testing.assert_array_equal(no_x0.noise, d.noise)
    assert np.all(no_x0.x0_error == 0.0)


def small_setup(n: int = 400):
    robot = paper_robot()
    alpha = math.radians(30.0)
    plant = RobotPlant(tl.LegPlant(robot, alpha=alpha, disturbance=DIST), DT, method="rk4", substeps=2)
    ref = sine_reference(dt=DT, n_steps=n, period=2.0)
    return plant, ref


def test_results_are_consistent_with_noise_and_states() -> None:
    plant, ref = small_setup(200)
    res = run_trials(plant, CILC.paper(DT), ref, 3, x0_bound=0.01, noise_bound=[1e-3, 1e-2], seed=4)
    np.testing.assert_allclose(res.y, res.x @ np.eye(2) + res.draws.noise, rtol=1e-15)
    np.testing.assert_allclose(res.errors - res.tracking_errors, -res.draws.noise, atol=1e-15)
    np.testing.assert_allclose(res.x[:, 0, :], ref.y_d[0] + res.draws.x0_error, rtol=1e-15)
    np.testing.assert_allclose(res.u, res.u_f + res.u_b, rtol=1e-15)
    np.testing.assert_allclose(res.mse, np.mean(res.errors**2, axis=1))
    np.testing.assert_allclose(res.max_error, np.max(np.abs(res.errors), axis=1))
    # The feedforward of trial j + 1 is eq. (17) applied to trial j.
    L, lam = CILC.paper(DT).gains(200, 2, 1)
    expected = res.u_f[0] + np.einsum("krm,km->kr", L, res.errors[0, 1:]) + lam[:, :, 0] * res.u_b[0]
    np.testing.assert_allclose(res.u_f[1], expected, rtol=1e-13, atol=1e-13)


def test_switches_turn_sources_off() -> None:
    plant, ref = small_setup(150)
    w = np.tile([0.0, 0.002], (150, 1))
    base = dict(x0_bound=0.01, noise_bound=0.01, disturbance=w, seed=2)
    quiet = run_trials(plant, CILC.feedback_only(PID.robot(360.0, 500.0, 144.0, DT)), ref, 2,
                       initial_error=False, noise=False, disturb=False, **base)  # fmt: skip
    plain = run_trials(plant, CILC.feedback_only(PID.robot(360.0, 500.0, 144.0, DT)), ref, 2)
    np.testing.assert_array_equal(quiet.x, plain.x)
    # Without learning and without randomness every trial is the same, disturbance included.
    det = run_trials(plant, CILC.feedback_only(PID.robot(360.0, 500.0, 144.0, DT)), ref, 3, disturbance=w)
    np.testing.assert_array_equal(det.x[0], det.x[2])
    assert np.max(np.abs(det.x[0] - plain.x[0])) > 1e-6


def test_resume_from_saved_memory_gives_identical_results(tmp_path) -> None:
    plant, ref = small_setup(300)
    ctrl = CILC.paper(DT, guard=LearningGuard(patience=3))
    kw = dict(x0_bound=[0.01, 0.02], noise_bound=[1e-3, 1e-2], seed=11)
    whole = run_trials(plant, ctrl, ref, 4, **kw)
    first = run_trials(plant, ctrl, ref, 2, **kw)
    path = first.memory.save(tmp_path / "mem.npz")
    rest = run_trials(plant, ctrl, ref, 2, memory=LearningMemory.load(path), **kw)
    np.testing.assert_array_equal(rest.x, whole.x[2:])
    np.testing.assert_array_equal(rest.u_f, whole.u_f[2:])
    np.testing.assert_array_equal(rest.memory.u_f, whole.memory.u_f)
    assert rest.parameters["first_trial"] == 2
    # Two runs never share memory: running again from the same saved memory changes nothing in it.
    again = run_trials(plant, ctrl, ref, 2, memory=LearningMemory.load(path), **kw)
    np.testing.assert_array_equal(again.x, rest.x)


def test_batched_run_equals_single_runs() -> None:
    plant, ref = small_setup(200)
    x0 = np.array([[0.0, 0.0], [0.02, -0.05], [-0.03, 0.1]])
    kw = dict(noise_bound=1e-3, seed=5)
    batched = run_trials(plant, CILC.paper(DT), ref, 3, x0=x0, **kw)
    assert batched.x.shape == (3, 3, 201, 2)
    for b in range(3):
        single = run_trials(plant, CILC.paper(DT), ref, 3, x0=x0[b], **kw)
        np.testing.assert_allclose(batched.x[b], single.x, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(batched.mse[b], single.mse, rtol=1e-11)


def test_guard_fires_on_a_diverging_gain_and_falls_back_to_the_best() -> None:
    model = robot_system(paper_robot())
    ref = sine_reference(dt=DT, n_steps=300, period=2.0)
    # l2 dt / I = 3000 * 0.005 / 3.78 ~ 4: rho ~ 3, violates eq. (19).
    bad = CILC.paper(DT, L=(100.0, 3000.0), guard=LearningGuard(patience=2))
    res = run_trials(model, bad, ref, 7)
    score = np.sqrt(np.mean(res.errors[:, 1:, :] ** 2, axis=(1, 2)))
    best = int(np.argmin(score[:3]))
    assert score[1] > score[0] and score[2] > score[1]  # it diverges
    assert not res.learning_stopped[1] and res.learning_stopped[2]
    assert np.all(res.learning_stopped[2:])
    # After it fires, every trial runs the best feedforward so far: the best trial again, exactly.
    for j in range(3, 7):
        np.testing.assert_array_equal(res.u_f[j], res.u_f[best])
        np.testing.assert_allclose(res.errors[j], res.errors[best], rtol=0, atol=1e-15)
    # Without the guard the same gain keeps diverging.
    free = run_trials(model, CILC.paper(DT, L=(100.0, 3000.0)), ref, 7)
    assert free.mse[-1, 0] > 100.0 * free.mse[0, 0]


def test_norm_optimal_ilc_and_pid_baselines_on_the_robot() -> None:
    model = robot_system(paper_robot(), disturbance=DIST)
    ref = sine_reference(dt=DT, n_steps=1000, period=5.0)
    noilc = NormOptimalILC.from_model(model, ref, CILC.paper(DT).feedback, R=1e-6)
    res = run_trials(model, noilc, ref, 4)
    assert res.mse_reduction(0) > 100.0
    pid = run_trials(model, CILC.feedback_only(PID.robot(360.0, 700.0, 144.0, DT, u_max=200.0)), ref, 3)
    np.testing.assert_array_equal(pid.errors[0], pid.errors[2])  # PID does not learn


def test_run_trials_on_a_user_system_validates_inputs() -> None:
    sysm = DiscreteSystem.linear(np.eye(2), np.array([[0.0], [0.01]]), np.eye(2))
    ref = sine_reference(n_steps=20)
    with pytest.raises(tl.ValidationError, match="x0"):
        run_trials(sysm, CILC.paper(DT), ref, 2, x0=[0.0, 0.0, 0.0])
    with pytest.raises(tl.ValidationError, match="disturbance"):
        run_trials(sysm, CILC.paper(DT), ref, 2, disturbance=np.zeros((5, 2)))
    with pytest.raises(tl.ValidationError, match="noise_bound"):
        run_trials(sysm, CILC.paper(DT), ref, 2, noise_bound=-1.0)
    with pytest.raises(tl.ValidationError, match="trials"):
        run_trials(sysm, CILC.paper(DT), ref, 0)


#: The example of the CILC section of the README of 0.1.0 (the README is now a front page).
CILC_EXAMPLE = """
import tractionlab as tl

model = tl.robot_system(alpha=tl.deg(30), disturbance=tl.Disturbance(viscous=0.5, coulomb=0.3))
reference = tl.sine_reference()              # 15 deg, 10 s period, dt = 5 ms, N = 6000
controller = tl.CILC.paper()                 # L(k), lam(k), L2, L3 of section IV

print(tl.analyze_convergence(model, controller, reference).verdict)
result = tl.run_trials(model, controller, reference, trials=10, seed=1)
print(result.mse[:, 0], result.mse_reduction(0))   # MSE of x1 per trial; falls about 9000 times
print(tl.analyze_convergence(model, tl.CILC.paper(L=(100, 3000)), reference).verdict)
"""


def test_the_cilc_example_says_what_it_said() -> None:
    code = CILC_EXAMPLE
    printed: list[str] = []
    namespace = {"print": lambda *a: printed.append(" ".join(str(x) for x in a))}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        exec(compile(code, "CILC_EXAMPLE", "exec"), namespace)
    assert printed[0].startswith("converges but may first grow by a factor 1.001")
    assert "rho(k) from 0.9074 to 0.9998" in printed[0]
    assert 5000 < namespace["result"].mse_reduction(0) < 20000  # "falls about 9000 times"
    assert printed[2].startswith("does not converge: the lifted trial-to-trial map has spectral radius 2.968")


def test_state_bounds_flag_a_leg_that_falls_over() -> None:
    """P-type ILC without feedback on the tilted leg (an inverted pendulum): it falls in trial 1."""
    model = robot_system(paper_robot())
    ref = sine_reference(dt=DT, n_steps=600, period=2.0)
    limit = math.radians(15.0) * 1.2
    bounds = [[-limit, limit], [-np.inf, np.inf]]
    ptype = run_trials(model, CILC.p_type([[100.0, 70.0]]), ref, 1, state_bounds=bounds)
    assert ptype.bounds_exceeded[0]
    k = ptype.first_violation[0]
    assert abs(ptype.x[0, k, 0]) > limit and np.all(np.abs(ptype.x[0, :k, 0]) <= limit)
    cilc = run_trials(model, CILC.paper(DT), ref, 2, state_bounds=bounds)
    assert not np.any(cilc.bounds_exceeded) and np.all(cilc.first_violation == -1)
    with pytest.raises(tl.ValidationError, match="state_bounds"):
        run_trials(model, CILC.paper(DT), ref, 1, state_bounds=[[1.0, 0.0], [0.0, 1.0]])


def test_model_mismatch_plant_heavier_than_the_model_still_converges() -> None:
    """CASPR-style mismatch: the plant (RK4, 30 % heavier leg, friction) is not the model."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        heavy = tl.Robot.paper(leg=tl.Leg.slender_rod(14.0 * 1.3, 0.9))
    plant = RobotPlant(tl.LegPlant(heavy, alpha=math.radians(30.0), disturbance=DIST), DT, method="rk4", substeps=2)
    ref = sine_reference(dt=DT, n_steps=1000, period=5.0)
    res = run_trials(plant, CILC.paper(DT), ref, 10)
    assert res.mse_reduction(0) > 100.0
    assert np.all(np.diff(res.mse[:, 0]) < 0)
    with pytest.raises(tl.ValidationError, match="controller"):
        run_trials(plant, object(), ref, 1)  # type: ignore[arg-type]
    with pytest.raises(tl.ValidationError, match="system"):
        run_trials(object(), CILC.paper(DT), ref, 1)  # type: ignore[arg-type]


@pytest.mark.parametrize("bounds", [[[np.nan, np.nan], [-1.0, 1.0]], "ab", [[1.0, -1.0], [0.0, 1.0]], [0.0, 1.0]])
def test_bad_state_bounds_are_refused_by_both_cores(bounds):
    from tractionlab.sim.fast import run_trials_fast

    plant = tl.robot_system(alpha=0.3)
    ref = tl.sine_reference(n_steps=20)
    with pytest.raises(tl.ValidationError, match="state_bounds"):
        tl.run_trials(plant, tl.CILC.paper(), ref, 1, state_bounds=bounds)
    rplant = tl.RobotPlant(tl.LegPlant(plant_robot(), alpha=0.3), method="euler")
    with pytest.raises(tl.ValidationError, match="state_bounds"):
        run_trials_fast(rplant, tl.CILC.paper(), ref, 1, state_bounds=bounds)


def plant_robot():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        return tl.Robot.paper()
