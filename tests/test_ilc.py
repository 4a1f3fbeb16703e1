"""Controllers: the CILC law (eq. 17), feedbacks of form (18), PID, norm-optimal ILC, the memory."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.control.convergence import lifted_maps
from tractionlab.control.ilc import (
    CILC,
    PID,
    GeneralFeedback,
    LearningGuard,
    LearningMemory,
    LinearFeedback,
    NormOptimalILC,
    RampGain,
    gain_table,
)
from tractionlab.model.systems import linearize, robot_system, sine_reference

DT = 0.005
RNG = np.random.default_rng(20261213)


def run_feedback(ctrl: CILC, errors: np.ndarray, memory: LearningMemory) -> tuple[np.ndarray, np.ndarray]:
    state = ctrl.start_trial(memory)
    us, ubs = [], []
    for k in range(memory.n_steps):
        u, u_f, u_b, state = ctrl.step(k, errors[..., k, :], memory, state)
        np.testing.assert_array_equal(u, u_f + u_b)
        np.testing.assert_array_equal(u_f, memory.u_f[..., k, :])
        us.append(u)
        ubs.append(u_b)
    return np.stack(us, axis=-2), np.stack(ubs, axis=-2)


def test_paper_gains_are_the_papers() -> None:
    c = CILC.paper(DT)
    L, lam = c.gains(6000, 2, 1)
    k = np.arange(6000)
    env = 1.0 - np.exp(-0.5 * k * DT)
    np.testing.assert_allclose(L[:, 0, 0], 100.0 * env, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(L[:, 0, 1], 70.0 * env, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(lam[:, 0, 0], 0.4 * env, rtol=1e-13, atol=1e-300)
    np.testing.assert_array_equal(c.feedback.L2, [[300.0, 120.0]])
    np.testing.assert_array_equal(c.feedback.L3, [[60.0, 24.0]])
    assert L[0, 0, 0] == 0.0


def test_learn_is_eq_17_written_out() -> None:
    n, m, r = 40, 2, 1
    c = CILC(L=lambda k: np.array([[1.0 + 0.1 * k, -0.5]]), lam=RampGain(0.3, rate=2.0, dt=0.1), feedback=None)
    mem = c.init_memory(n, m, r)
    mem = LearningMemory(u_f=RNG.normal(size=(n, r)), e_prev=mem.e_prev, u_b_prev=mem.u_b_prev)
    e = RNG.normal(size=(n + 1, m))
    ub = RNG.normal(size=(n, r))
    nxt = c.learn(mem, e, ub)
    for k in range(n):
        lam_k = 0.3 * (1.0 - math.exp(-2.0 * k * 0.1))
        expected = mem.u_f[k, 0] + (1.0 + 0.1 * k) * e[k + 1, 0] - 0.5 * e[k + 1, 1] + lam_k * ub[k, 0]
        assert nxt.u_f[k, 0] == pytest.approx(expected, rel=1e-13, abs=1e-13)
    assert nxt.trial == 1
    np.testing.assert_array_equal(nxt.e_prev, e)
    np.testing.assert_array_equal(nxt.u_b_prev, ub)


def test_linear_feedback_is_eq_50() -> None:
    n = 30
    c = CILC(L=0.0, lam=0.0, feedback=LinearFeedback([300.0, 120.0], [60.0, 24.0]))
    mem = c.init_memory(n, 2, 1)
    e = RNG.normal(size=(n + 1, 2))
    u, ub = run_feedback(c, e, mem)
    prev = np.vstack([np.zeros((1, 2)), e[: n - 1]])  # Z(0) = 0, Z(k) = L3 e(k - 1)
    expected = e[:n] @ np.array([300.0, 120.0]) + prev @ np.array([60.0, 24.0])
    np.testing.assert_allclose(ub[:, 0], expected, rtol=1e-14)
    np.testing.assert_array_equal(u, ub)  # u_f = 0 in a fresh memory


def test_general_feedback_with_linear_maps_equals_linear_feedback() -> None:
    L2 = np.array([[3.0, 1.0]])
    L3 = np.array([[0.5, -0.2]])
    gen = GeneralFeedback(
        p=lambda z: 0.0 * z,
        q=lambda z: np.broadcast_to(L3, (*np.shape(z)[:-1], 1, 2)),
        r=lambda z: z,
        s=lambda z: np.broadcast_to(L2, (*np.shape(z)[:-1], 1, 2)),
        nz=1,
    )
    e = RNG.normal(size=(21, 2))
    a = CILC(0.0, 0.0, gen)
    b = CILC(0.0, 0.0, LinearFeedback(L2, L3))
    _, ub_a = run_feedback(a, e, a.init_memory(20, 2, 1))
    _, ub_b = run_feedback(b, e, b.init_memory(20, 2, 1))
    np.testing.assert_allclose(ub_a, ub_b, rtol=1e-14)
    la, lb = gen.linearization(2, 1), b.feedback.linearization(2, 1)
    for x, y in ((la.P, lb.P), (la.Q, lb.Q), (la.R, lb.R), (la.S, lb.S)):
        np.testing.assert_allclose(x, y, atol=1e-9)


def test_pid_unsaturated_equals_its_formula_and_its_linearisation() -> None:
    pid = PID(kp=[[2.0, 0.5]], ki=[[4.0, 1.0]], kd=[[0.1, 0.0]], dt=0.01)
    e = RNG.normal(size=(50, 2))
    z = np.zeros(3)
    integ = 0.0
    last = np.zeros(2)
    lin = pid.linearization(2, 1)
    zl = np.zeros(3)
    for k in range(50):
        out = pid.step(k, e[k], z)
        expected = 2.0 * e[k, 0] + 0.5 * e[k, 1] + integ + 0.1 * (e[k, 0] - last[0]) / 0.01
        assert out.u_b[0] == pytest.approx(expected, rel=1e-12)
        ul = lin.R @ zl + lin.S @ e[k]
        assert ul[0] == pytest.approx(expected, rel=1e-12)
        zl = lin.P @ zl + lin.Q @ e[k]
        integ += 0.01 * (4.0 * e[k, 0] + 1.0 * e[k, 1])
        last = e[k]
        z = out.z


def test_pid_anti_windup_freezes_the_integrator_while_saturated() -> None:
    pid = PID.robot(Kp=100.0, Ki=50.0, Kd=0.0, dt=0.01, u_max=5.0)
    z = np.zeros(3)
    for k in range(200):  # a large constant error: saturated throughout
        out = pid.step(k, np.array([1.0, 0.0]), z)
        z = out.z
        assert out.u_b[0] == 5.0
    assert z[0] == 0.0  # without anti-windup it would be 200 * 0.01 * 50 = 100
    free = PID.robot(Kp=100.0, Ki=50.0, Kd=0.0, dt=0.01)
    z = np.zeros(3)
    for k in range(200):
        z = free.step(k, np.array([1.0, 0.0]), z).z
    assert z[0] == pytest.approx(100.0)
    # Back out of saturation: an error of the other sign integrates at once.
    out = pid.step(0, np.array([-0.01, 0.0]), np.array([4.0, 0.0, 0.0]))
    assert out.z[0] == pytest.approx(4.0 - 0.01 * 50.0 * 0.01)


def test_batched_step_and_learn_equal_single() -> None:
    n = 25
    c = CILC.paper(DT)
    batch = (3, 2)
    mem = c.init_memory(n, 2, 1, batch)
    mem = LearningMemory(u_f=RNG.normal(size=(*batch, n, 1)), e_prev=mem.e_prev, u_b_prev=mem.u_b_prev)
    e = RNG.normal(size=(*batch, n + 1, 2))
    u_b, ub_b = run_feedback(c, e, mem)
    learned = c.learn(mem, e, ub_b)
    for i in range(3):
        for j in range(2):
            single = mem.index((i, j))
            u_s, ub_s = run_feedback(c, e[i, j], single)
            # equal to rounding (a batched matrix product may sum in another order)
            np.testing.assert_allclose(u_b[i, j], u_s, rtol=1e-14, atol=1e-12)
            np.testing.assert_allclose(learned.u_f[i, j], c.learn(single, e[i, j], ub_s).u_f, rtol=1e-14, atol=1e-12)


def test_memory_round_trip_and_isolation(tmp_path) -> None:
    c = CILC.paper(DT, guard=LearningGuard(patience=2))
    mem = c.init_memory(12, 2, 1)
    mem = c.learn(mem, RNG.normal(size=(13, 2)), RNG.normal(size=(12, 1)))
    path = mem.save(tmp_path / "memory.npz")
    back = LearningMemory.load(path)
    for name in ("u_f", "e_prev", "u_b_prev", "best_u_f", "best_score", "last_score", "growth", "stopped"):
        np.testing.assert_array_equal(getattr(back, name), getattr(mem, name))
    assert back.trial == mem.trial == 1
    with pytest.raises(ValueError):
        mem.u_f[0, 0] = 1.0  # read-only: nobody can change a memory in place
    source = np.zeros((12, 1))
    m2 = LearningMemory(u_f=source, e_prev=np.zeros((13, 2)), u_b_prev=np.zeros((12, 1)))
    source[0, 0] = 5.0
    assert m2.u_f[0, 0] == 0.0  # copied on construction
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temporary file


def test_memory_validation_names_the_field(tmp_path) -> None:
    with pytest.raises(tl.ValidationError, match=r"memory\.e_prev"):
        LearningMemory(u_f=np.zeros((10, 1)), e_prev=np.zeros((10, 2)), u_b_prev=np.zeros((10, 1)))
    with pytest.raises(tl.ValidationError, match=r"memory\.u_b_prev"):
        LearningMemory(u_f=np.zeros((10, 1)), e_prev=np.zeros((11, 2)), u_b_prev=np.zeros((9, 1)))
    with pytest.raises(tl.ValidationError, match="file"):
        LearningMemory.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(2))
    with pytest.raises(tl.ValidationError, match="file"):
        LearningMemory.load(tmp_path / "other.npz")


def test_gain_table_forms_agree() -> None:
    const = np.array([[2.0, 3.0]])
    by_array = gain_table("L", const, 5, (1, 2))
    by_func = gain_table("L", lambda k: const, 5, (1, 2))
    by_table = gain_table("L", np.broadcast_to(const, (5, 1, 2)), 5, (1, 2))
    np.testing.assert_array_equal(by_array, by_func)
    np.testing.assert_array_equal(by_array, by_table)
    np.testing.assert_array_equal(gain_table("lam", 0.5, 3, (2, 2)), np.broadcast_to(0.5 * np.eye(2), (3, 2, 2)))
    with pytest.raises(tl.ValidationError, match="L"):
        gain_table("L", np.ones((1, 3)), 5, (1, 2))


def test_norm_optimal_update_equals_the_dense_lifted_solution() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        model = robot_system(disturbance=tl.Disturbance(viscous=0.5))
    n = 60
    ref = sine_reference(n_steps=n)
    fb = LinearFeedback([300.0, 120.0], [60.0, 24.0])
    q = np.array([1.0, 0.1])
    noilc = NormOptimalILC.from_model(model, ref, fb, Q=q, R=1e-5)
    # Independent: the dense closed-loop lifted response R_e and the normal equations.
    maps = lifted_maps(linearize(model, ref), CILC(0.0, 0.0, fb), responses=True)
    R_e = maps.R_e
    Qb = np.kron(np.eye(n), np.diag(q))
    e = RNG.normal(size=(n + 1, 2))
    du_dense = -np.linalg.solve(R_e.T @ Qb @ R_e + 1e-5 * np.eye(n), R_e.T @ Qb @ e[1:].ravel())
    np.testing.assert_allclose(noilc.update(e)[:, 0], du_dense, rtol=1e-8, atol=1e-10 * np.max(np.abs(du_dense)))
    # Batched update equals single.
    e2 = RNG.normal(size=(2, n + 1, 2))
    both = noilc.update(e2)
    np.testing.assert_allclose(both[1], noilc.update(e2[1]), rtol=1e-14)


def test_scalar_gains_and_weights() -> None:
    c = CILC(L=2.0, lam=0.0)  # r = m = 1: a scalar is the 1 x 1 gain
    mem = c.init_memory(5, 1, 1)
    e = np.arange(6.0)[:, None]
    np.testing.assert_allclose(c.learn(mem, e, np.zeros((5, 1))).u_f[:, 0], 2.0 * e[1:, 0])
    with pytest.raises(tl.ValidationError, match="L"):
        CILC(L=2.0).gains(5, 2, 1)  # a nonzero scalar cannot be a 1 x 2 gain
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        model = robot_system()
    ref = sine_reference(n_steps=20)
    a = NormOptimalILC.from_model(model, ref, None, Q=1.0, R=1e-6)
    b = NormOptimalILC.from_model(model, ref, None, Q=[1.0, 1.0], R=[1e-6])
    e2 = RNG.normal(size=(21, 2))
    np.testing.assert_allclose(a.update(e2), b.update(e2), rtol=1e-14)
    with pytest.raises(tl.ValidationError, match="Q"):
        NormOptimalILC.from_model(model, ref, None, Q=[1.0, 1.0, 1.0])
    with pytest.raises(tl.ValidationError, match="R"):
        NormOptimalILC.from_model(model, ref, None, R=0.0)


def test_a_user_feedback_with_only_the_protocol_methods_works() -> None:
    class Proportional:
        def state_size(self, m: int, r: int) -> int:
            return 0

        def step(self, k, e, z):
            from tractionlab.control.ilc import FeedbackStep

            return FeedbackStep(u_b=2.0 * e[..., :1], z=z)

        def linearization(self, m: int, r: int):
            from tractionlab.control.ilc import FeedbackLinearization

            return FeedbackLinearization(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((r, 0)), np.array([[2.0, 0.0]]))

    c = CILC(L=[[1.0, 0.0]], lam=0.5, feedback=Proportional())
    mem = c.init_memory(10, 2, 1)
    e = RNG.normal(size=(11, 2))
    _, ub = run_feedback(c, e, mem)
    np.testing.assert_allclose(ub[:, 0], 2.0 * e[:10, 0])
    nxt = c.learn(mem, e, ub)
    np.testing.assert_allclose(nxt.u_f[:, 0], e[1:, 0] + 0.5 * ub[:, 0])


def test_a_damaged_memory_file_is_a_clear_error(tmp_path):
    from tractionlab.control.ilc import LearningMemory

    path = LearningMemory.zeros(10, 2, 1).save(tmp_path / "memory.npz")
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])  # a copy interrupted half way
    with pytest.raises(tl.ValidationError, match="readable"):
        LearningMemory.load(tmp_path / "cut.npz")
    arrays = dict(np.load(path))
    arrays["format"] = np.array([1, 2])
    np.savez(tmp_path / "odd.npz", **arrays)
    with pytest.raises(tl.ValidationError, match="whole number"):
        LearningMemory.load(tmp_path / "odd.npz")


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: tl.PID(kp=[[1.0, 0.0]], ki=[[0.0, 0.0]], kd=[[0.0, 0.0]], dt=0.005, u_max=[1, 2, 3]), "pid.u_max"),
        (lambda: tl.RampGain([[1.0, 1.0]], rate="fast"), "gain.rate"),
        (lambda: tl.LearningGuard(weights=1.0), "guard.weights"),
        (lambda: tl.sine_reference(phase="late"), "phase"),
    ],
)
def test_more_bad_inputs_name_their_field(make, field):
    with pytest.raises(tl.ValidationError) as info:
        make()
    assert info.value.field == field


# ---------------------------------------------------------------- hostile memory files
def _memory_arrays() -> dict[str, np.ndarray]:
    from tractionlab.control.ilc import LearningMemory

    mem = LearningMemory.zeros(10, 2, 1)
    return {
        "format": np.array(1), "u_f": mem.u_f, "e_prev": mem.e_prev, "u_b_prev": mem.u_b_prev,
        "trial": np.array(3), "best_u_f": mem.best_u_f, "best_score": mem.best_score,
        "last_score": mem.last_score, "growth": mem.growth, "stopped": mem.stopped,
    }  # fmt: skip


def _crafted_header(tmp_path, name: str, shapes: dict[str, tuple[int, ...]]):
    """A memory file whose headers claim ``shapes`` (of any size) over a few bytes of data each."""
    import io
    import zipfile

    good = tmp_path / "good.npz"
    np.savez(good, **_memory_arrays())
    out = tmp_path / name
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            key = info.filename.removesuffix(".npy")
            if key in shapes:
                head = io.BytesIO()
                np.lib.format.write_array_header_1_0(
                    head, {"descr": "<f8", "fortran_order": False, "shape": shapes[key]}
                )
                data = head.getvalue() + b"\0" * 64
            dst.writestr(info.filename, data)
    return out


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda a: a.update(u_f=np.full((10, 1), 1e300)), "memory.u_f"),
        (lambda a: a.update(u_f=np.zeros((10, 1)) + 1j), "memory.u_f"),
        (lambda a: a.update(e_prev=np.full((11, 2), np.nan)), "memory.e_prev"),
        (lambda a: a.update(u_b_prev=np.full((10, 1), -np.inf)), "memory.u_b_prev"),
        (lambda a: a.update(trial=np.array(2**62)), "memory.trial"),
        (lambda a: a.update(trial=np.array(-1)), "memory.trial"),
        (lambda a: a.update(trial=np.array(2.5)), "memory.trial"),
        (lambda a: a.update(stopped=np.array("yes")), "memory.stopped"),
        (lambda a: a.update(stopped=np.array(1)), "memory.stopped"),
        (lambda a: a.update(growth=np.array(7)), "memory.growth"),  # more growing trials than trials
        (lambda a: a.update(growth=np.array(-1)), "memory.growth"),
        (lambda a: a.update(best_score=np.array(-1.0)), "memory.best_score"),
        (lambda a: a.update(last_score=np.array(np.nan)), "memory.last_score"),
        (lambda a: a.update(format=np.array(2)), "memory.format"),
        (lambda a: a.update(u_f=np.zeros((10,))), "memory.u_f"),
        (lambda a: a.update(u_f=np.zeros((10, 0))), "memory.u_f"),
        (lambda a: a.update(e_prev=np.zeros((10, 2))), "memory.e_prev"),
        (lambda a: a.update(best_u_f=np.zeros((9, 1))), "memory.best_u_f"),
        (lambda a: a.update(best_score=np.zeros(3)), "memory.best_score"),
        (lambda a: a.update(u_f=np.zeros((10, 1), dtype=np.float32)), "memory.u_f"),
        (lambda a: a.pop("growth"), "file"),
        (lambda a: a.update(extra=np.zeros(1)), "file"),
    ],
)
def test_a_hostile_memory_file_is_refused_naming_the_field(tmp_path, change, field):
    from tractionlab.control.ilc import LearningMemory

    arrays = _memory_arrays()
    change(arrays)
    path = tmp_path / "memory.npz"
    np.savez(path, **arrays)
    with pytest.raises(tl.ValidationError) as info:
        LearningMemory.load(path)
    assert info.value.field == field, str(info.value)
    assert "\n" not in str(info.value) and len(str(info.value)) < 400


def test_a_memory_file_that_is_empty_crafted_or_not_a_file_is_refused(tmp_path):
    import os

    from tractionlab.control.ilc import LearningMemory

    (tmp_path / "empty.npz").write_bytes(b"")
    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    cases = {
        tmp_path / "empty.npz": "readable",
        # Consistent headers claiming N = 2^40 samples (tens of TB): refused before any allocation.
        _crafted_header(
            tmp_path,
            "huge.npz",
            {"u_f": (2**40, 1), "e_prev": (2**40 + 1, 2), "u_b_prev": (2**40, 1), "best_u_f": (2**40, 1)},
        ): "at most",
        _crafted_header(tmp_path, "odd.npz", {"u_f": (10, 1, 3)}): "an array of shape",
        # Headers that promise more data than the file holds.
        _crafted_header(
            tmp_path, "short.npz", {"u_f": (20, 1), "e_prev": (21, 2), "u_b_prev": (20, 1), "best_u_f": (20, 1)}
        ): "bytes of data",
        fifo: "regular",
        "/dev/zero": "regular",
        tmp_path: "not a folder",
        tmp_path / "missing.npz": "an existing",
    }
    for path, words in cases.items():
        with pytest.raises(tl.ValidationError) as info:
            LearningMemory.load(path)
        assert words in str(info.value), (path, str(info.value))


def test_a_saved_memory_loads_equal_and_a_fortran_ordered_one_too(tmp_path):
    from tractionlab.control.ilc import LearningMemory

    rng = np.random.default_rng(5)
    mem = LearningMemory(
        u_f=rng.normal(size=(2, 10, 1)), e_prev=rng.normal(size=(2, 11, 2)), u_b_prev=rng.normal(size=(2, 10, 1)),
        trial=4, best_score=np.array([0.5, np.inf]), last_score=np.array([0.7, 0.1]), growth=np.array([1, 0]),
        stopped=np.array([True, False]),
    )  # fmt: skip
    back = LearningMemory.load(mem.save(tmp_path / "m.npz"))
    for name in ("u_f", "e_prev", "u_b_prev", "best_u_f", "best_score", "last_score", "growth", "stopped"):
        np.testing.assert_array_equal(getattr(back, name), getattr(mem, name))
    assert back.trial == 4
    arrays = {k: np.asfortranarray(v) if v.ndim >= 2 else v for k, v in _memory_arrays().items()}
    arrays["e_prev"] = np.asfortranarray(rng.normal(size=(11, 2)))
    assert arrays["e_prev"].flags.f_contiguous and not arrays["e_prev"].flags.c_contiguous
    np.savez_compressed(tmp_path / "f.npz", **arrays)
    np.testing.assert_array_equal(LearningMemory.load(tmp_path / "f.npz").e_prev, arrays["e_prev"])
