"""The fast core (tractionlab.sim.fast) against the reference implementation (tractionlab.run_trials).

Every comparison runs the plain reference on the same inputs and asks for the same numbers to
1e-12 (relative to the size of the quantity). Short horizons keep the suite fast where they do
not weaken the check; one test runs the full paper scenario (6000 steps, 10 trials).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import pytest

from tractionlab import ValidationError
from tractionlab.control.ilc import CILC, PID, GeneralFeedback, LearningGuard, LinearFeedback, RampGain
from tractionlab.model.dynamics import Disturbance, LegPlant
from tractionlab.model.robot import AnthropometryWarning, Leg, Robot
from tractionlab.model.systems import Reference, RobotPlant, robot_system, sine_reference
from tractionlab.paper.scenario import Scenario
from tractionlab.sim import fast
from tractionlab.sim.trials import run_trials, trial_draws

TOL = 1e-12
FIELDS = ("x", "y", "errors", "tracking_errors", "u", "u_f", "u_b", "mse", "max_error", "tracking_mse")


def assert_same(fast_value: np.ndarray, ref_value: np.ndarray, name: str = "") -> None:
    """Equal to 1e-12 relative to the largest magnitude of the reference quantity."""
    fast_value = np.asarray(fast_value)
    ref_value = np.asarray(ref_value)
    assert fast_value.shape == ref_value.shape, name
    scale = max(1.0, float(np.max(np.abs(ref_value)))) if ref_value.size else 1.0
    err = float(np.max(np.abs(fast_value - ref_value))) if ref_value.size else 0.0
    assert err <= TOL * scale, f"{name}: max difference {err:.3e} > {TOL:g} * {scale:.3g}"


def assert_results_equal(a, b) -> None:
    for name in FIELDS:
        assert_same(getattr(a, name), getattr(b, name), name)
    np.testing.assert_array_equal(a.learning_stopped, b.learning_stopped)
    np.testing.assert_array_equal(a.bounds_exceeded, b.bounds_exceeded)
    np.testing.assert_array_equal(a.first_violation, b.first_violation)
    assert_same(a.memory.u_f, b.memory.u_f, "memory.u_f")
    assert_same(a.memory.e_prev, b.memory.e_prev, "memory.e_prev")
    assert_same(a.memory.u_b_prev, b.memory.u_b_prev, "memory.u_b_prev")
    assert a.memory.trial == b.memory.trial


@dataclass(frozen=True)
class Setup:
    """The paper scenario as the objects run_trials takes."""

    scenario: Scenario
    plant: RobotPlant
    ctrl: CILC
    ref: Reference
    bounds: dict  # x0_bound, noise_bound, seed


def paper_setup(n_steps: int | None = None) -> Setup:
    """The paper scenario's plant, controller, reference and bounds (from data/paper.toml)."""
    sc = Scenario.paper()
    plant = RobotPlant(
        LegPlant(sc.robot, alpha=sc.alpha, disturbance=sc.disturbance), dt=sc.dt, method=sc.plant, substeps=sc.substeps
    )
    g = sc.cilc
    ctrl = CILC.paper(sc.dt, L=g.L, lam=g.lam, L2=g.L2, L3=g.L3, rate=g.rate)
    ref = sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps if n_steps is None else n_steps)
    bounds = dict(x0_bound=np.array(sc.initial_error), noise_bound=np.array(sc.noise), seed=sc.seed)
    return Setup(sc, plant, ctrl, ref, bounds)


def random_case(rng: np.random.Generator, method: str = "rk4", substeps: int = 2):
    """A random patient, disturbance and CILC gain set (a stable neighbourhood of the paper's)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        mass, length = rng.uniform(10.0, 30.0), rng.uniform(0.8, 1.0)
        robot = Robot.paper(leg=Leg.slender_rod(mass, length))
    dist = Disturbance(
        viscous=rng.uniform(0, 1), coulomb=rng.uniform(0, 0.5), coulomb_velocity=rng.uniform(0.02, 0.1),
        bias=rng.uniform(-0.3, 0.3), amplitude=rng.uniform(0, 1), frequency=rng.uniform(0, 0.5),
        phase=rng.uniform(0, math.pi),
    )  # fmt: skip
    plant = RobotPlant(LegPlant(robot, alpha=rng.uniform(0.0, 0.8), disturbance=dist), method=method, substeps=substeps)
    ctrl = CILC.paper(
        L=rng.uniform([20.0, 10.0], [200.0, 140.0]), lam=rng.uniform(0.0, 0.6),
        L2=rng.uniform([100.0, 50.0], [400.0, 160.0]), L3=rng.uniform([0.0, 0.0], [80.0, 30.0]),
        rate=rng.uniform(0.2, 2.0),
    )  # fmt: skip
    return plant, ctrl


def test_paper_scenario_full_size_equals_reference():
    """The paper's scenario, 6000 steps x 10 trials, RK4 plant, noise and initial errors on."""
    s = paper_setup()
    sc, plant, ctrl, ref, bounds = s.scenario, s.plant, s.ctrl, s.ref, s.bounds
    assert sc.plant == "rk4" and ref.n_steps == 6000 and sc.trials == 10
    assert np.all(bounds["x0_bound"] > 0) and np.all(bounds["noise_bound"] > 0)
    a = fast.run_trials_fast(plant, ctrl, ref, sc.trials, **bounds)
    b = run_trials(plant, ctrl, ref, sc.trials, **bounds)
    assert_results_equal(a, b)
    np.testing.assert_array_equal(a.draws.noise, b.draws.noise)
    # the learning does something: the MSE of x1 falls over the trials
    assert a.mse[-1, 0] < 0.5 * a.mse[0, 0]


@pytest.mark.parametrize(
    "controller",
    [
        CILC.paper(L3=(0.0, 0.0)),
        CILC.paper(lam=0.0, L3=(0.0, 0.0)),
        CILC.feedback_only(LinearFeedback((300.0, 120.0), (60.0, 24.0))),
        CILC.feedback_only(PID.robot(360.0, 600.0, 144.0, 0.005, u_max=6.0)),
        CILC(L=RampGain(np.array([[100.0, 70.0]])), lam=0.4, feedback=PID.robot(300.0, 100.0, 120.0, 0.005)),
        CILC(L=[[100.0, 70.0]], lam=0.0, feedback=None),
        CILC(L=lambda k: np.array([[50.0, 30.0 + 0.01 * k]]), lam=0.2, feedback=LinearFeedback((300.0, 120.0), (0, 0))),
        CILC.paper(guard=LearningGuard(patience=1, weights=(1.0, 0.1))),
        CILC.p_type([[200.0, 140.0]], guard=LearningGuard(patience=1)),
    ],
    ids=[
        "L3=0",
        "lam=0,L3=0",
        "feedback-only",
        "pid-saturating",
        "cilc+pid",
        "p-type",
        "L(k)-function",
        "guard",
        "guard-fires",
    ],
)
def test_controllers_equal_reference(controller):
    """Each covered controller (the paper's variants, PID with saturation, the guard) on a short horizon."""
    s = paper_setup(n_steps=300)
    plant, ref, bounds = s.plant, s.ref, s.bounds
    a = fast.run_trials_fast(plant, controller, ref, 4, **bounds)
    b = run_trials(plant, controller, ref, 4, **bounds)
    assert_results_equal(a, b)


def test_pid_saturates_and_guard_fires_in_these_cases():
    """The cases above exercise the branches they name (else the comparison proves little)."""
    s = paper_setup(n_steps=300)
    plant, ref, bounds = s.plant, s.ref, s.bounds
    pid = CILC.feedback_only(PID.robot(360.0, 600.0, 144.0, 0.005, u_max=6.0))
    a = fast.run_trials_fast(plant, pid, ref, 2, **bounds)
    assert np.max(np.abs(a.u_b)) == pytest.approx(6.0)
    guarded = CILC.p_type([[200.0, 140.0]], guard=LearningGuard(patience=1))
    b = fast.run_trials_fast(plant, guarded, ref, 4, **bounds)
    assert b.learning_stopped.any() and not b.learning_stopped.all()


def test_euler_plant_additive_disturbance_and_switches():
    """Eq. (48) plant, an additive w(k), the noise switched off, a non-default x0."""
    s = paper_setup(n_steps=250)
    sc, ctrl, ref, bounds = s.scenario, s.ctrl, s.ref, s.bounds
    plant = RobotPlant(LegPlant(sc.robot, alpha=sc.alpha, disturbance=sc.disturbance), method="euler")
    w = np.random.default_rng(7).uniform(-1e-4, 1e-4, size=(ref.n_steps, 2))
    kw = dict(bounds, disturbance=w, noise=False, x0=np.array([0.02, -0.01]))
    a = fast.run_trials_fast(plant, ctrl, ref, 3, **kw)
    b = run_trials(plant, ctrl, ref, 3, **kw)
    assert_results_equal(a, b)
    assert np.all(a.y == a.x)  # noise off


def test_state_bounds_flag_the_same_trials_and_samples():
    """state_bounds: the trials and first samples outside them, as run_trials finds them (also batched)."""
    s = paper_setup(n_steps=400)
    plant, ctrl, ref = s.plant, s.ctrl, s.ref
    bounds = dict(x0_bound=s.bounds["x0_bound"], noise_bound=s.bounds["noise_bound"])
    limits = np.array([[-0.2625, 0.2625], [-np.inf, np.inf]])  # just outside +-15 deg: the first trials overshoot
    a = fast.run_trials_fast(plant, ctrl, ref, 4, seed=11, state_bounds=limits, **bounds)
    b = run_trials(plant, ctrl, ref, 4, seed=11, state_bounds=limits, **bounds)
    assert_results_equal(a, b)
    assert a.bounds_exceeded.any() and not a.bounds_exceeded.all()
    batch = fast.run_batch(plant, [ctrl] * 5, ref, 4, seeds=[11, 12, 13, 14, 11], state_bounds=limits, **bounds)
    np.testing.assert_array_equal(batch.first_violation[0], b.first_violation)
    np.testing.assert_array_equal(batch.first_violation[4], b.first_violation)
    for i, seed in enumerate((12, 13, 14)):
        r = run_trials(plant, ctrl, ref, 4, seed=seed, state_bounds=limits, **bounds)
        np.testing.assert_array_equal(batch.first_violation[i + 1], r.first_violation)
    with pytest.raises(ValidationError, match="state_bounds"):
        fast.run_trials_fast(plant, ctrl, ref, 1, state_bounds=[[1.0, -1.0], [0.0, 1.0]])


def test_resume_from_memory_equals_reference_and_one_long_run():
    """Run 2 trials, resume for 2 more: equals the reference's resume and one 4-trial run."""
    s = paper_setup(n_steps=200)
    plant, ctrl, ref, bounds = s.plant, s.ctrl, s.ref, s.bounds
    first = fast.run_trials_fast(plant, ctrl, ref, 2, **bounds)
    a = fast.run_trials_fast(plant, ctrl, ref, 2, memory=first.memory, **bounds)
    b = run_trials(plant, ctrl, ref, 2, memory=first.memory, **bounds)
    assert_results_equal(a, b)
    whole = fast.run_trials_fast(plant, ctrl, ref, 4, **bounds)
    assert_same(a.x, whole.x[2:], "x of trials 3-4")


def test_random_batch_equals_reference_runs():
    """Random patients, disturbances, gains and seeds: run_batch(keep="full") == run_trials per run."""
    rng = np.random.default_rng(12345)
    ref = sine_reference(n_steps=150)
    cases = [random_case(rng) for _ in range(6)]
    plants = [c[0] for c in cases]
    ctrls = [c[1] for c in cases]
    seeds = [int(s) for s in rng.integers(0, 2**31, size=6)]
    bounds = dict(x0_bound=[0.01, 0.02], noise_bound=[3e-4, 3e-3])
    batch = fast.run_batch(plants, ctrls, ref, 3, seeds=seeds, keep="full", chunk=4, **bounds)
    for b in range(6):
        r = run_trials(plants[b], ctrls[b], ref, 3, seed=seeds[b], **bounds)
        assert_same(batch.x[b], r.x, f"x[{b}]")
        assert_same(batch.u[b], r.u, f"u[{b}]")
        assert_same(batch.u_f[b], r.u_f, f"u_f[{b}]")
        assert_same(batch.u_b[b], r.u_b, f"u_b[{b}]")
        assert_same(batch.mse[b], r.mse, f"mse[{b}]")
        assert_same(batch.tracking_mse[b], r.tracking_mse, f"tracking_mse[{b}]")
        assert_same(batch.max_error[b], r.max_error, f"max_error[{b}]")


def test_batched_equals_single_and_summary_equals_full():
    """A batch equals its runs done one by one, bit for bit, in both modes.

    A batch runs four runs interleaved in one loop (the kernel's lanes, the last group padded),
    a single run is one lane: the same arithmetic, so the same bits. The batch mixes the
    feedbacks (eq. 50, PID with saturation, the learning guard) and has an additive w(k).
    """
    rng = np.random.default_rng(99)
    ref = sine_reference(n_steps=200, dt=0.005)
    plant, _ = random_case(rng, method="rk4", substeps=3)
    ctrls = [
        random_case(rng)[1],
        CILC.feedback_only(PID.robot(360.0, 600.0, 144.0, 0.005, u_max=2.0)),
        CILC.paper(guard=LearningGuard(patience=1)),
        random_case(rng)[1],
        random_case(rng)[1],
    ]
    seeds = [3, 1, 4, 1, 5]  # a repeated seed: shared draws
    w = rng.uniform(-1e-5, 1e-5, size=(ref.n_steps, 2))
    bounds = dict(x0_bound=0.01, noise_bound=[3e-4, 3e-3], disturbance=w)
    full = fast.run_batch(plant, ctrls, ref, 3, seeds=seeds, keep="full", chunk=2, **bounds)
    summ = fast.run_batch(plant, ctrls, ref, 3, seeds=seeds, keep="summary", chunk=5, **bounds)
    assert summ.x is None and summ.u is None
    for b in range(5):
        single = fast.run_trials_fast(plant, ctrls[b], ref, 3, seed=seeds[b], **bounds)
        np.testing.assert_array_equal(full.x[b], single.x)
        np.testing.assert_array_equal(full.u_f[b], single.u_f)
        np.testing.assert_array_equal(full.mse[b], single.mse)
        np.testing.assert_array_equal(summ.mse[b], single.mse)
        np.testing.assert_array_equal(summ.tracking_mse[b], single.tracking_mse)
        np.testing.assert_array_equal(summ.max_error[b], single.max_error)
        np.testing.assert_array_equal(summ.learning_stopped[b], single.learning_stopped)
        reference = run_trials(plant, ctrls[b], ref, 3, seed=seeds[b], **bounds)
        assert_same(summ.mse[b], reference.mse, f"mse[{b}]")
        assert_same(summ.tracking_mse[b], reference.tracking_mse, f"tracking_mse[{b}]")
    assert summ.peak_memory == -1 and summ.max_rss > 0


def test_summary_memory_stays_small():
    """keep="summary" holds one chunk of draws, whatever the number of runs; keep="full" grows with it."""
    s = paper_setup(n_steps=400)
    plant, ctrl, ref, bounds = s.plant, s.ctrl, s.ref, s.bounds
    bounds = {"x0_bound": bounds["x0_bound"], "noise_bound": bounds["noise_bound"]}
    import gc

    def batch(runs: int, **kw):
        gc.collect()  # garbage of earlier tests must not be freed (or made) inside the traced window
        return fast.run_batch(plant, ctrl, ref, 2, seeds=list(range(runs)), chunk=4, trace_memory=True, **bounds, **kw)

    small = batch(8)
    large = batch(32)
    full = batch(32, keep="full")
    per_run_draws = 2 * (ref.n_steps + 1) * 2 * 8
    assert large.peak_memory < small.peak_memory + 8 * per_run_draws
    assert full.peak_memory > large.peak_memory + 32 * per_run_draws
    assert_same(large.mse[:8], small.mse, "mse")


def test_fast_stepper_equals_controller_step():
    """The compiled controller step gives controller.step's u, u_b and next state along a trial."""
    rng = np.random.default_rng(5)
    for ctrl in (CILC.paper(), CILC.feedback_only(PID.robot(360.0, 600.0, 144.0, 0.005, u_max=2.0))):
        memory = ctrl.learn(ctrl.init_memory(100, 2, 1), rng.normal(size=(101, 2)), rng.normal(size=(100, 1)))
        stepper = fast.fast_stepper(ctrl)
        state, z = ctrl.start_trial(memory), stepper.start()
        for k in range(100):
            e = rng.normal(scale=0.05, size=2)
            out = ctrl.step(k, e, memory, state)
            got = stepper.step(memory.u_f[k, 0], e, z)
            assert got.u == pytest.approx(float(out.u[0]), rel=TOL, abs=TOL)
            assert got.u_b == pytest.approx(float(out.u_b[0]), rel=TOL, abs=TOL)
            np.testing.assert_allclose(got.z[: out.state.z.size], out.state.z, rtol=TOL, atol=TOL)
            state, z = out.state, got.z


def test_not_covered_configurations_raise():
    """A plant or feedback outside the fast core's cover raises NotCoveredError (a ValidationError)."""
    s = paper_setup(n_steps=20)
    plant, ctrl, ref = s.plant, s.ctrl, s.ref
    with pytest.raises(fast.NotCoveredError, match="system"):
        fast.run_trials_fast(robot_system(), ctrl, ref, 1)
    general = GeneralFeedback(
        p=lambda z: 0 * z, q=lambda z: np.zeros((1, 2)), r=lambda z: z, s=lambda z: np.ones((1, 2)), nz=1
    )
    with pytest.raises(fast.NotCoveredError, match="feedback"):
        fast.run_trials_fast(plant, CILC(L=[[1.0, 1.0]], feedback=general), ref, 1)
    with pytest.raises(fast.NotCoveredError, match="x0"):
        fast.run_trials_fast(plant, ctrl, ref, 1, x0=np.zeros((2, 2)))
    euler = RobotPlant(plant.plant, method="euler")
    with pytest.raises(fast.NotCoveredError, match="integrator"):
        fast.run_batch([plant, euler], ctrl, ref, 1)
    with pytest.raises(ValidationError, match="controllers"):
        fast.run_batch([plant, plant, plant], [ctrl, ctrl], ref, 1)


@pytest.mark.filterwarnings("ignore::tractionlab.AnthropometryWarning")
def test_resume_without_a_guard_ignores_a_stopped_flag():
    """A memory saved by a guarded run (stopped) resumed by a controller without a guard: the
    reference keeps learning and flags nothing; so must the fast core."""
    import dataclasses

    from tractionlab import CILC, LegPlant, Robot, RobotPlant, run_trials, sine_reference
    from tractionlab.sim.fast import run_trials_fast

    plant = RobotPlant(LegPlant(Robot.paper(), alpha=0.5), method="euler")
    ref = sine_reference(n_steps=400)
    ctrl = CILC.paper()
    first = run_trials(plant, ctrl, ref, 1, seed=3)
    memory = dataclasses.replace(first.memory, stopped=np.array(True))
    slow = run_trials(plant, ctrl, ref, 2, seed=3, memory=memory)
    quick = run_trials_fast(plant, ctrl, ref, 2, seed=3, memory=memory)
    np.testing.assert_array_equal(quick.learning_stopped, slow.learning_stopped)
    np.testing.assert_allclose(quick.x, slow.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quick.memory.u_f, slow.memory.u_f, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# The core written once (issue 10): the old core's numbers, the draws, the options, compilation
# ---------------------------------------------------------------------------------------------
def _fixtures():
    """tests/data/make_fast_fixtures.py as a module (the cases and how their outputs are gathered)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parent / "data" / "make_fast_fixtures.py"
    spec = importlib.util.spec_from_file_location("make_fast_fixtures", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_core_matches_the_old_core_bit_for_bit():
    """25 configurations (both integrators, every feedback, the guard, w(k), bounds, a resumed memory,
    the switches, batches in both keep modes, the paper scenario) give the very bits the core of
    commit 241d6c9 gave (tests/data/fast_core_241d6c9.npz, written by make_fast_fixtures.py)."""
    fixtures = _fixtures()
    with np.load(fixtures.FIXTURE) as old:
        expected = {name: old[name] for name in old.files}
    new = fixtures.outputs()
    assert sorted(new) == sorted(expected)
    assert len(new) > 200
    for name, value in new.items():
        assert value.dtype == expected[name].dtype and value.shape == expected[name].shape, name
        assert np.array_equal(value, expected[name], equal_nan=True), f"{name} differs from the old core"
    # the cases exercise what they name: the guard fires, bounds are crossed, PID saturates
    assert new["single_rk4_5/learning_stopped"].any() and (new["batch_rk4_summary/first_violation"] >= 0).any()
    assert np.max(np.abs(new["single_rk4_1/u_b"])) == pytest.approx(2.0)


@pytest.mark.parametrize("x0_bound, noise_bound", [(0.01, [3e-4, 3e-3]), ([0.0087, 0.0175], 0.0), (0.0, 0.0)])
def test_kernel_draws_are_trial_draws(x0_bound, noise_bound):
    """The kernel draws inside the loop what trial_draws draws (bit for bit), also for a resumed run."""
    s = paper_setup(n_steps=120)
    for seed in (0, 7, 2**31 + 5):
        a = fast.run_trials_fast(s.plant, s.ctrl, s.ref, 3, seed=seed, x0_bound=x0_bound, noise_bound=noise_bound)
        d = trial_draws(seed, 3, 2, 2, 120, x0_bound, noise_bound)
        np.testing.assert_array_equal(a.draws.x0_error, d.x0_error)
        np.testing.assert_array_equal(a.draws.noise, d.noise)
        resumed = fast.run_trials_fast(s.plant, s.ctrl, s.ref, 2, seed=seed, memory=a.memory, x0_bound=x0_bound,
                                       noise_bound=noise_bound)  # fmt: skip
        later = trial_draws(seed, 2, 2, 2, 120, x0_bound, noise_bound, start=3)
        np.testing.assert_array_equal(resumed.draws.noise, later.noise)
        np.testing.assert_array_equal(resumed.draws.x0_error, later.x0_error)


def test_kernel_generator_is_numpys_pcg64():
    """The kernel's generator step, run alone over 100 000 numbers, is numpy's Generator.random()."""
    from numba import njit

    from tractionlab.sim import _fast_kernels, _fast_records

    @njit
    def draws(streams, count):
        out = np.empty(count)
        for i in range(count):
            out[i] = _fast_kernels._random(streams, 0)
        return out

    for seed in (1, 2024):
        got = draws(_fast_records.streams([seed]), 100_000)
        np.testing.assert_array_equal(got, np.random.default_rng(seed).random(100_000))
    skipped = draws(_fast_records.streams([3], skip=10), 5)
    np.testing.assert_array_equal(skipped, np.random.default_rng(3).random(15)[10:])


def test_keep_is_an_enum_with_its_old_strings():
    """keep= takes fast.Keep or its string; an unknown name is refused with the known ones."""
    s = paper_setup(n_steps=50)
    bounds = {"x0_bound": s.bounds["x0_bound"], "noise_bound": s.bounds["noise_bound"]}
    assert fast.Keep("full") is fast.Keep.FULL and fast.Keep.SUMMARY == "summary"
    by_enum = fast.run_batch(s.plant, s.ctrl, s.ref, 2, seeds=[1, 2], keep=fast.Keep.FULL, **bounds)
    by_name = fast.run_batch(s.plant, s.ctrl, s.ref, 2, seeds=[1, 2], keep="full", **bounds)
    np.testing.assert_array_equal(by_enum.x, by_name.x)
    assert by_name.parameters["keep"] == "full"
    with pytest.raises(ValidationError, match=r"keep.*'summary', 'full'"):
        fast.run_batch(s.plant, s.ctrl, s.ref, 1, keep="everything")


def test_one_and_two_runs_and_odd_batches_equal_single_runs():
    """Batches of 1, 2 and 7 runs (a padded group of lanes) equal the single runs bit for bit."""
    s = paper_setup(n_steps=80)
    bounds = {"x0_bound": s.bounds["x0_bound"], "noise_bound": s.bounds["noise_bound"]}
    for runs in (1, 2, 7):
        seeds = list(range(10, 10 + runs))
        batch = fast.run_batch(s.plant, s.ctrl, s.ref, 2, seeds=seeds, **bounds)
        assert batch.mse.shape == (runs, 2, 2)
        for b, seed in enumerate(seeds):
            single = fast.run_trials_fast(s.plant, s.ctrl, s.ref, 2, seed=seed, **bounds)
            np.testing.assert_array_equal(batch.mse[b], single.mse)
            np.testing.assert_array_equal(batch.max_error[b], single.max_error)


def test_import_compiles_nothing_and_a_run_compiles_one_kernel():
    """Importing the fast core imports no kernel; single runs and batches share one compiled kernel."""
    import subprocess
    import sys

    code = (
        "import sys, warnings; warnings.simplefilter('ignore')\n"
        "import tractionlab.sim.fast as fast\n"
        "assert 'tractionlab.sim._fast_kernels' not in sys.modules\n"
        "from tractionlab import CILC, LegPlant, Robot, RobotPlant, sine_reference\n"
        "plant, ref = RobotPlant(LegPlant(Robot.paper(), alpha=0.5), method='euler'), sine_reference(n_steps=5)\n"
        "fast.run_trials_fast(plant, CILC.paper(), ref, 1)\n"
        "fast.run_batch(plant, CILC.paper(), ref, 1, seeds=[0, 1, 2])\n"
        "from tractionlab.sim import _fast_kernels as k\n"
        "print(len(k.run_lanes.signatures), len(k.control_step.signatures))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["1", "0"]
