"""Convergence analysis: eq. (19) against closed forms, the lifted map against simulation."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tractionlab as tl
from tractionlab.control.convergence import (
    ConvergenceOutcome,
    analyze_convergence,
    convergence_verdict,
    lifted_maps,
    lifted_norm,
)
from tractionlab.control.ilc import CILC, PID, LinearFeedback, RampGain
from tractionlab.model.systems import DiscreteSystem, linearize, robot_system, sine_reference
from tractionlab.sim.trials import run_trials

DT = 0.005


def paper_model(**kw) -> DiscreteSystem:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        return robot_system(tl.Robot.paper(), **kw)


def linear_system() -> DiscreteSystem:
    """A damped oscillator sampled at 10 ms: p = 2, r = 1, m = 2 (like the robot)."""
    A = np.array([[1.0, 0.01], [-0.04, 0.995]])
    B = np.array([[0.0], [0.01]])
    return DiscreteSystem.linear(A, B, np.eye(2))


def test_rho_is_the_closed_form_of_eq_49() -> None:
    ref = sine_reference()
    rep = analyze_convergence(paper_model(), CILC.paper(DT), ref, trials=2, window=50, windows=1)
    inertia = 14.0 * 0.9**2 / 3.0  # 3.78 kg m^2
    k = np.arange(6000)
    expected = np.abs(1.0 - (1.0 - np.exp(-0.5 * k * DT)) * 70.0 * DT / inertia)
    np.testing.assert_allclose(rep.rho, expected, rtol=1e-12)
    assert abs(1.0 - 70.0 * DT / inertia - 0.907) < 5e-4  # the paper's 0.907 once L(k) has ramped in
    assert rep.rho[-1] == pytest.approx(1.0 - 70.0 * DT / inertia, abs=1e-6)
    assert rep.condition_19
    np.testing.assert_array_equal(rep.unlearned, [0])  # L(0) = lam(0) = 0


def test_rho_for_two_inputs_worked_by_hand() -> None:
    # B = dt diag(1, 2), C = I, L = diag(a, b): I - L C B = diag(1 - a dt, 1 - 2 b dt). With A = 0
    # the state forgets: X(k+1) = B u(k), so the lifted plant and map are block diagonal.
    dt = 0.01
    sysm = DiscreteSystem.linear(np.zeros((2, 2)), dt * np.diag([1.0, 2.0]), np.eye(2))
    ref = tl.Reference.from_array(np.zeros((21, 2)), dt)
    a, b = 150.0, 30.0
    rep = analyze_convergence(sysm, CILC(L=np.diag([a, b]), lam=0.0), ref, trials=3)
    assert rep.rho_max == pytest.approx(max(abs(1 - a * dt), abs(1 - 2 * b * dt)), rel=1e-12)  # 0.5
    # Without feedback the lifted map is block diagonal: monotonic, ||T|| = spectral radius = 0.5.
    assert rep.spectral_radius == pytest.approx(0.5, rel=1e-12)
    assert rep.norm_2 == pytest.approx(0.5, rel=1e-12)
    assert rep.code == "monotonic"
    # With memory in the state (A = I) the same rho no longer makes the map block diagonal.
    integ = DiscreteSystem.linear(np.eye(2), dt * np.diag([1.0, 2.0]), np.eye(2))
    rep_i = analyze_convergence(integ, CILC(L=np.diag([a, b]), lam=0.0), ref, trials=3)
    assert rep_i.rho_max == pytest.approx(rep.rho_max, rel=1e-12) and rep_i.norm_2 > 0.5
    # A band changes nothing when B is constant.
    assert analyze_convergence(sysm, CILC(L=np.diag([a, b])), ref, band=0.3, trials=1).rho_band_max == rep.rho_max


def test_outcome_is_an_enum_and_the_verdict_is_built_from_the_numbers() -> None:
    """The report holds numbers and a ConvergenceOutcome; the sentence is made from them alone."""
    dt = 0.01
    sysm = DiscreteSystem.linear(np.zeros((2, 2)), dt * np.diag([1.0, 2.0]), np.eye(2))
    ref = tl.Reference.from_array(np.zeros((21, 2)), dt)
    rep = analyze_convergence(sysm, CILC(L=np.diag([150.0, 30.0]), lam=0.0), ref, trials=3)
    assert rep.code is ConvergenceOutcome.MONOTONIC and rep.code == "monotonic" and rep.converges
    assert rep.dt == dt and rep.window == 20 and np.array_equal(rep.learned, np.ones(20, dtype=bool))
    assert (
        rep.verdict
        == str(rep)
        == convergence_verdict(rep)
        == (
            "converges monotonically in the feedforward: spectral radius 0.5, ||T_u||_2 = 0.5 <= 1, so the "
            "feedforward's distance to its limit never grows from trial to trial (the tracking error is a filtered "
            "image of it and need not fall in every trial) (eq. 19: rho(k) from 0.5 to 0.5)"
        )
    )
    # Other numbers, other words: each outcome's sentence quotes the report's fields.
    grown = dataclasses.replace(
        rep, code=ConvergenceOutcome.TRANSIENT, norm_2=1.25, growth=np.array([1.25, 2.5, 3.0]), transient_growth=3.0
    )
    assert grown.verdict.startswith("converges but may first grow by a factor 3 or more (a lower bound, exact on ")
    assert (
        "windows of 0.2 s over 3 trials; at most ||T||_2^3" in grown.verdict and "||T||_2 = 1.25 > 1" in grown.verdict
    )
    assert not grown.verdict.endswith("per trial)")  # spectral radius 0.5: not slow
    slow = dataclasses.replace(grown, spectral_radius=0.9995)
    assert slow.verdict.endswith(
        "; slowly where the gain is small (the slowest sample contracts by only 0.9995 per trial)"
    )
    diverges = dataclasses.replace(rep, code=ConvergenceOutcome.DIVERGES, spectral_radius=1.5)
    assert diverges.verdict == (
        "does not converge: the lifted trial-to-trial map has spectral radius 1.5 >= 1 (eq. 19: rho(k) from 0.5 to "
        "0.5); rho < 1 but the map is not contracting"
    )
    assert not diverges.converges
    assert dataclasses.replace(rep, code=ConvergenceOutcome.NO_LEARNING, spectral_radius=0.0).verdict.startswith(
        "does not learn: L(k) and lam(k) are zero at every sample"
    )
    assert [o.converges for o in ConvergenceOutcome] == [True, True, False, False]


def test_rho_band_covers_a_state_dependent_input_matrix() -> None:
    def B(X, k):
        X = np.asarray(X)
        out = np.zeros((*X.shape[:-1], 2, 1))
        out[..., 1, 0] = 0.01 * (1.0 + X[..., 0] ** 2)
        return out

    sysm = DiscreteSystem(f=lambda X, k: np.asarray(X, dtype=float), B=B, C=np.eye(2))
    ref = tl.Reference.from_array(np.zeros((11, 2)), 0.01)
    rep = analyze_convergence(sysm, CILC(L=[[0.0, 150.0]]), ref, band=[0.5, 0.0], band_samples=0, trials=1)
    # Along X_d = 0: |1 - 1.5| = 0.5; at the band's edge x1 = 0.5: |1 - 1.5 * 1.25| = 0.875.
    assert rep.rho_max == pytest.approx(0.5, rel=1e-12)
    assert rep.rho_band_max == pytest.approx(0.875, rel=1e-12)


def test_simulated_errors_equal_the_lifted_prediction_on_a_linear_system() -> None:
    sysm = linear_system()
    n = 80
    ref = sine_reference(amplitude=0.2, period=0.5, dt=0.01, n_steps=n)
    ctrl = CILC(L=RampGain([[20.0, 5.0]], rate=5.0, dt=0.01), lam=0.3, feedback=LinearFeedback([30.0, 6.0], [8.0, 2.0]))
    w = np.tile([0.0, 0.001], (n, 1))
    res = run_trials(sysm, ctrl, ref, 5, x0=[0.05, -0.1], disturbance=w)
    maps = lifted_maps(linearize(sysm, ref), ctrl, error_map=True)
    e = res.errors[:, 1:, :].reshape(5, -1)
    de = np.diff(e, axis=0)
    for i in range(1, 4):
        np.testing.assert_allclose(de[i], maps.T_e @ de[i - 1], rtol=0, atol=1e-9 * np.max(np.abs(de[i - 1])))
    du = np.diff(res.u_f[:, :, 0], axis=0)
    for i in range(1, 4):
        np.testing.assert_allclose(du[i], maps.T_u @ du[i - 1], rtol=0, atol=1e-9 * np.max(np.abs(du[i - 1])))
    # The error change is the closed-loop response to the feedforward change.
    np.testing.assert_allclose(de[0], maps.R_e @ du[0] if maps.R_e is not None else None, atol=1e-12)
    # T_e and T_u share their nonzero spectrum; T_e adds unit eigenvalues (m - r = 1 per sample).
    ev_u = np.sort(np.abs(np.linalg.eigvals(maps.T_u)))
    ev_e = np.sort(np.abs(np.linalg.eigvals(maps.T_e)))
    np.testing.assert_allclose(ev_e[:n], ev_u, atol=1e-6)
    np.testing.assert_allclose(ev_e[n:], 1.0, atol=1e-6)


def test_analysis_numbers_equal_dense_computations() -> None:
    sysm = linear_system()
    n = 120
    ref = sine_reference(amplitude=0.2, period=0.6, dt=0.01, n_steps=n)
    ctrl = CILC(L=[[60.0, 10.0]], lam=0.2, feedback=LinearFeedback([30.0, 6.0], [8.0, 2.0]))
    rep = analyze_convergence(sysm, ctrl, ref, trials=6, window=n, windows=1)
    T = lifted_maps(linearize(sysm, ref), ctrl).T_u
    assert rep.spectral_radius == pytest.approx(np.max(np.abs(np.linalg.eigvals(T))), rel=1e-9)
    assert rep.norm_2 == pytest.approx(np.linalg.norm(T, 2), rel=2e-9)  # bisection to 1e-9
    dense = [np.linalg.norm(np.linalg.matrix_power(T, j), 2) for j in range(1, 7)]
    np.testing.assert_allclose(rep.growth, dense, rtol=1e-9)
    # A window of consecutive samples is an exact sub-dynamics of the lower-triangular map.
    block = lifted_maps(linearize(sysm, ref), ctrl, 50, start=40).T_u
    np.testing.assert_allclose(block, T[40:90, 40:90], atol=1e-13)
    np.testing.assert_allclose(np.linalg.matrix_power(block, 3), np.linalg.matrix_power(T, 3)[40:90, 40:90],
                               atol=1e-10)  # fmt: skip


def test_verdicts_agree_with_simulation_on_the_robot() -> None:
    model = paper_model()
    ref = sine_reference(dt=DT, n_steps=400, period=2.0)
    good = CILC.paper(DT)
    bad = CILC.paper(DT, L=(100.0, 3000.0))  # l2 dt / I ~ 4: rho ~ 3
    rep_good = analyze_convergence(model, good, ref, trials=5, window=200, windows=2)
    rep_bad = analyze_convergence(model, bad, ref, trials=5, window=200, windows=2)
    assert rep_good.code in ("monotonic", "transient") and rep_good.verdict.startswith("converges")
    assert rep_bad.code == "diverges" and rep_bad.verdict.startswith("does not converge")
    assert not rep_bad.condition_19 and rep_bad.spectral_radius == pytest.approx(
        abs(1.0 - (1.0 - math.exp(-0.5 * 399 * DT)) * 3000.0 * DT / 3.78), rel=1e-9
    )
    sim_good = run_trials(model, good, ref, 6)
    sim_bad = run_trials(model, bad, ref, 6)
    assert np.all(np.diff(sim_good.mse[:, 0]) < 0)
    assert sim_bad.mse[-1, 0] > 100.0 * sim_bad.mse[0, 0]


def test_unstable_plant_without_feedback_warns_of_growth_and_lam_only_does_not_converge() -> None:
    model = paper_model()
    ref = sine_reference(dt=DT, n_steps=300, period=2.0)
    ptype = CILC.p_type(RampGain([[100.0, 70.0]], rate=0.5, dt=DT))
    rep = analyze_convergence(model, ptype, ref, trials=5, window=150, windows=2)
    assert rep.code == "transient" and rep.transient_growth > 10.0
    assert "may first grow by a factor" in rep.verdict
    # L = 0 with lam != 0 (the paper's study 2, first variant): diagonal blocks equal 1.
    lam_only = CILC.paper(DT, L=(0.0, 0.0), L3=(0.0, 0.0))
    rep2 = analyze_convergence(model, lam_only, ref, trials=2, window=100, windows=1)
    assert rep2.spectral_radius == pytest.approx(1.0, abs=1e-15) and rep2.code == "diverges"
    rep3 = analyze_convergence(model, CILC.feedback_only(PID.robot(360.0, 700.0, 144.0, DT)), ref, trials=1)
    assert rep3.code == "no_learning"


def test_analysis_refuses_wrong_inputs() -> None:
    ref = sine_reference(n_steps=20)
    with pytest.raises(tl.ValidationError, match="model"):
        analyze_convergence("robot", CILC.paper(DT), ref)  # type: ignore[arg-type]
    with pytest.raises(tl.ValidationError, match="controller"):
        analyze_convergence(paper_model(), object(), ref)  # type: ignore[arg-type]
    with pytest.raises(tl.ValidationError, match="horizon"):
        lifted_maps(linearize(paper_model(), ref), CILC.paper(DT), 30)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    p=st.integers(1, 3),
    m=st.integers(1, 2),
    r=st.integers(1, 2),
)
def test_lifted_prediction_holds_for_random_linear_systems(seed: int, p: int, m: int, r: int) -> None:
    """Any linear system of class (15), any gains: the trial errors follow the lifted map exactly."""
    rng = np.random.default_rng(seed)
    r = min(r, m)
    A = rng.normal(size=(p, p))
    A *= 0.95 / max(1e-9, np.max(np.abs(np.linalg.eigvals(A))))
    sysm = DiscreteSystem.linear(A, rng.normal(size=(p, r)), rng.normal(size=(m, p)))
    n = 25
    ref = tl.Reference.from_array(rng.normal(size=(n + 1, m)), 0.01)
    fb = LinearFeedback(0.3 * rng.normal(size=(r, m)), 0.3 * rng.normal(size=(r, m)))
    ctrl = CILC(L=0.5 * rng.normal(size=(r, m)), lam=0.3 * rng.normal(size=(r, r)), feedback=fb)
    res = run_trials(sysm, ctrl, ref, 4, x0=rng.normal(size=p), disturbance=0.1 * rng.normal(size=(n, p)))
    maps = lifted_maps(linearize(sysm, ref, X_d=np.zeros((n + 1, p))), ctrl, error_map=True)
    de = np.diff(res.errors[:, 1:, :].reshape(4, -1), axis=0)
    du = np.diff(res.u_f.reshape(4, -1), axis=0)
    for i in (1, 2):
        scale = max(1.0, np.max(np.abs(de[i - 1])), np.max(np.abs(de[i])))
        np.testing.assert_allclose(de[i], maps.T_e @ de[i - 1], rtol=0, atol=1e-9 * scale)
        scale_u = max(1.0, np.max(np.abs(du[i - 1])), np.max(np.abs(du[i])))
        np.testing.assert_allclose(du[i], maps.T_u @ du[i - 1], rtol=0, atol=1e-9 * scale_u)


def test_whole_trial_norm_by_riccati_equals_the_dense_norm() -> None:
    """The bounded-real recursion gives ||T_u||_2 of the whole trial without forming T_u."""
    model = paper_model(disturbance=tl.Disturbance(viscous=0.5, coulomb=0.3))
    ref = sine_reference(dt=DT, n_steps=250, period=2.0)
    lin = linearize(model, ref)
    for ctrl in (
        CILC.paper(DT),  # k = 0 unlearned: left out
        CILC.paper(DT, L=(100.0, 3000.0)),
        CILC(L=[[50.0, 20.0]], lam=0.3, feedback=PID.robot(360.0, 700.0, 144.0, DT)),
    ):
        maps = lifted_maps(lin, ctrl)
        idx = np.flatnonzero(maps.learned)
        dense = np.linalg.norm(maps.T_u[np.ix_(idx, idx)], 2)
        assert lifted_norm(lin, ctrl) == pytest.approx(dense, rel=2e-9)
    # An unstable loop over a long trial: the norm exceeds what the recursion can represent.
    long_ref = sine_reference(dt=DT, n_steps=6000)
    assert lifted_norm(linearize(model, long_ref), CILC.p_type([[100.0, 70.0]])) == float("inf")


def _random_realization(rng: np.random.Generator, N: int, n: int, r: int) -> tuple[np.ndarray, ...]:
    """A random LTV system ``(A_k, B_k, C_k, D_k)`` of ``N`` steps, ``n`` states, ``r`` inputs and outputs."""
    A = rng.normal(size=(N, n, n)) * rng.uniform(0.2, 1.2)
    return A, rng.normal(size=(N, n, r)), rng.normal(size=(N, r, n)), rng.normal(size=(N, r, r))


def _threshold(kernel, system: tuple[np.ndarray, ...]) -> float:
    """The smallest ``gamma`` (to the last bit) that ``kernel`` accepts: the norm as that kernel sees it."""
    lo, hi = 0.0, 1e-3
    while not kernel(*system, hi * hi):
        lo, hi = hi, 2.0 * hi
    while (mid := 0.5 * (lo + hi)) not in (lo, hi):
        lo, hi = (lo, mid) if kernel(*system, mid * mid) else (mid, hi)
    return hi


def test_the_scalar_riccati_kernel_is_the_matrix_kernel_for_one_input() -> None:
    """r = 1 (the robot) has a kernel of its own, quick to compile: it must give the same norms."""
    from tractionlab.control._riccati import bounded_real_matrix, bounded_real_scalar

    rng = np.random.default_rng(7)
    for _ in range(40):
        system = _random_realization(rng, int(rng.integers(1, 40)), int(rng.integers(1, 5)), 1)
        gamma = _threshold(bounded_real_matrix, system)
        # The same norm up to the rounding of the recursion (the matrix kernel's products are BLAS's).
        assert _threshold(bounded_real_scalar, system) == pytest.approx(gamma, rel=1e-12)
        for factor in (0.5, 0.999, 1.001, 3.0):  # and the same answer on both sides of it
            g2 = (factor * gamma) ** 2
            assert bounded_real_scalar(*system, g2) == bounded_real_matrix(*system, g2) == (factor > 1.0)
    # A static gain (A = 0, B = 0): the map is diagonal, its norm max_k |D_k| = 2, exactly (the test
    # is strict: gamma = 2 is refused, the next number up accepted).
    D = np.array([[[0.5]], [[-2.0]], [[1.5]]])
    static = (np.zeros((3, 2, 2)), np.zeros((3, 2, 1)), np.ones((3, 1, 2)), D)
    above = np.nextafter(2.0, 3.0)
    assert _threshold(bounded_real_scalar, static) == _threshold(bounded_real_matrix, static) == above
    assert not bounded_real_scalar(*static, 4.0) and bounded_real_scalar(*static, np.nextafter(4.0, 5.0))
    assert not bounded_real_scalar(*static, np.nan)


def test_lifted_norm_uses_the_scalar_kernel_for_one_input_and_the_matrix_one_for_two(monkeypatch) -> None:
    """Both kernels against the dense ``||T_u||_2``; the robot's r = 1 never compiles the matrix kernel."""
    from tractionlab.control import _riccati

    rng = np.random.default_rng(3)
    for r in (1, 2):
        A = rng.normal(size=(3, 3))
        A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
        sysm = DiscreteSystem.linear(A, rng.normal(size=(3, r)), rng.normal(size=(2, 3)))
        n = 30
        ref = tl.Reference.from_array(rng.normal(size=(n + 1, 2)), 0.01)
        fb = LinearFeedback(0.3 * rng.normal(size=(r, 2)), 0.3 * rng.normal(size=(r, 2)))
        ctrl = CILC(L=0.5 * rng.normal(size=(r, 2)), lam=0.2 * rng.normal(size=(r, r)), feedback=fb)
        lin = linearize(sysm, ref, X_d=np.zeros((n + 1, 3)))
        other = "bounded_real_matrix" if r == 1 else "bounded_real_scalar"
        with monkeypatch.context() as mp:
            message = f"{other} called for r = {r}"
            mp.setattr(_riccati, other, lambda *a, why=message: pytest.fail(why))
            norm = lifted_norm(lin, ctrl)
        maps = lifted_maps(lin, ctrl)
        idx = np.flatnonzero(np.repeat(maps.learned, r))
        assert norm == pytest.approx(np.linalg.norm(maps.T_u[np.ix_(idx, idx)], 2), rel=2e-9)
