"""The fast core's compiled kernel (numba): every formula written once, for ``L`` runs side by side.

:func:`run_lanes` runs all trials of ``L`` independent runs ("lanes") in one loop, sample by
sample: at every sample it observes and controls each lane, then integrates each lane, one
Runge-Kutta stage at a time across the lanes. With ``L = 4`` (a batch) the CPU overlaps the
lanes' independent chains of ``sin``, ``tanh`` and divisions, which one run alone leaves
latency-bound; ``L = 1`` is the single run. The lane count is a run-time value (one compiled
kernel serves both), and each lane does exactly the arithmetic it does alone: a run gives the
same bits in a batch as alone.

Each formula is one inlined helper (``inline="always"``: compiled into the loop, no call):

* :func:`_random`, :func:`_uniform` -- ``numpy.random.default_rng(seed).uniform(-b, b)``, number
  by number: numpy's PCG64 step and its conversion to a double, so the kernel draws what
  :func:`tractionlab.trial_draws` draws, in its order (per trial the initial-state error, then
  the noise of samples ``0..N``);
* :func:`_accel` -- ``LegPlant.acceleration`` (eq. 47 with ``T_d``);
* :func:`_euler_step` -- eq. (48); :func:`_rk4_stage`, :func:`_rk4_combine` -- one substep of
  ``LegPlant.rk4_step``;
* :func:`_measure` -- the output ``y = C X + v`` and the errors (``C = I``);
* :func:`_feedback` -- the feedback of eq. (50), the PID (actuator limit, anti-windup) or none;
* :func:`_learn` -- the learning update of eq. (17) (``L(k)``, with its ramp, is a table);
* :func:`_guard_score`, :func:`_guard_step` -- the :class:`~tractionlab.LearningGuard`.

The parameters come as records (:mod:`tractionlab.sim._fast_records`). Nothing compiles at
import: :func:`run_lanes` and :func:`control_step` compile on their first call and are cached
on disk (``cache=True``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir  # type: ignore[import-untyped]
from numba import njit, types
from numba.extending import intrinsic

from tractionlab.sim._fast_records import FeedbackKind, Integrator, Record

__all__ = ["control_step", "run_lanes"]

# Annotations are for the reader (numba ignores them): records (numpy structured scalars in
# numba) are typed Any, as are the uint64 words of the generator.


# =============================================================================================
# The formulas
# =============================================================================================
# numpy's PCG64 (pcg64.h: 128-bit LCG, XSL-RR output), in 64-bit halves: state = state * MULT + inc.
_MULT_HI = np.uint64(0x2360ED051FC65DA4)
_MULT_LO = np.uint64(0x4385DF649FCCF645)
_U0, _U1, _U11, _U58, _U63, _U64 = (np.uint64(b) for b in (0, 1, 11, 58, 63, 64))
_TWO_M53 = 1.0 / 9007199254740992.0  # next_double: (next64 >> 11) * 2**-53


def _mulhi_typing(typingctx: Any, a: Any, b: Any) -> tuple:  # pragma: no cover - compiled
    """The high 64 bits of the 128-bit product of two uint64 (one multiply instruction)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        i128 = ir.IntType(128)
        product = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        return builder.trunc(builder.lshr(product, ir.Constant(i128, 64)), ir.IntType(64))

    return types.uint64(types.uint64, types.uint64), codegen


_mulhi: Any = intrinsic(_mulhi_typing)  # called as _mulhi(a, b) in compiled code


@njit(inline="always")
def _random(streams: np.ndarray, j: int) -> float:  # pragma: no cover - compiled
    """Lane ``j``'s next ``Generator.random()``: one PCG64 step of ``streams[j] = (hi, lo, inc_hi, inc_lo)``."""
    hi, lo, inc_hi, inc_lo = streams[j, 0], streams[j, 1], streams[j, 2], streams[j, 3]
    s_lo = lo * _MULT_LO + inc_lo
    s_hi = _mulhi(lo, _MULT_LO) + hi * _MULT_LO + lo * _MULT_HI + inc_hi + (_U1 if s_lo < inc_lo else _U0)
    streams[j, 0], streams[j, 1] = s_hi, s_lo
    x, rot = s_hi ^ s_lo, s_hi >> _U58
    return (((x >> rot) | (x << ((_U64 - rot) & _U63))) >> _U11) * _TWO_M53


@njit(inline="always")
def _uniform(bound: float, r: float) -> float:  # pragma: no cover - compiled
    """``Generator.uniform(-bound, bound)`` from ``r = Generator.random()``, as numpy: ``low + (high - low) r``."""
    low = -bound
    return low + (bound - low) * r


@njit(inline="always")
def _accel(td_t: float, g: float, w: float, u: float, p: Any) -> float:  # pragma: no cover - compiled
    """``(u - G(gamma) - T_d) / I`` (LegPlant.acceleration), with the time term of ``T_d`` given."""
    gravity = -p.mgd_sin_alpha * math.sin(g)
    td = p.viscous * w + p.coulomb * math.tanh(w / p.coulomb_velocity) + p.bias + td_t
    return (u - gravity - td) / p.inertia


@njit(inline="always")
def _euler_step(td_t: float, g: float, w: float, u: float, p: Any, dt: float) -> tuple:  # pragma: no cover
    """Eq. (48): ``(gamma + dt gamma_dot, gamma_dot + dt gamma_ddot)``."""
    a = _accel(td_t, g, w, u, p)
    return g + dt * w, w + dt * a


@njit(inline="always")
def _rk4_stage(td_t: float, g: float, w: float, kg: float, kw: float, c: float, u: float, p: Any) -> tuple:
    """A later RK4 stage from the previous one ``(kg, kw)``: ``(w + c kw, accel(g + c kg, w + c kw))``."""
    kg_next = w + c * kw
    return kg_next, _accel(td_t, g + c * kg, kg_next, u, p)  # pragma: no cover - compiled


@njit(inline="always")
def _rk4_combine(h: float, x: float, k1: float, k2: float, k3: float, k4: float) -> float:  # pragma: no cover
    """``x + h/6 (k1 + 2 k2 + 2 k3 + k4)``."""
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(inline="always")
def _feedback(f: Any, e0: float, e1: float, z0: float, z1: float, z2: float) -> tuple:  # pragma: no cover
    """``(u_b(k), Z(k+1))`` from ``e(k)`` and ``Z(k)``: eq. (50) ``u_b = Z + L2 e, Z(k+1) = L3 e``; the PID; none."""
    if f.kind == FeedbackKind.LINEAR:
        return z0 + (e0 * f.l2_0 + e1 * f.l2_1), e0 * f.l3_0 + e1 * f.l3_1, z1, z2
    if f.kind == FeedbackKind.PID:  # Z = (integral, last error)
        raw = (e0 * f.kp_0 + e1 * f.kp_1) + z0 + ((e0 - z1) * f.kd_0 + (e1 - z2) * f.kd_1) / f.dt
        u_b = min(max(raw, -f.u_max), f.u_max)
        d_int = f.dt * (e0 * f.ki_0 + e1 * f.ki_1)
        if not ((raw > f.u_max and d_int > 0.0) or (raw < -f.u_max and d_int < 0.0)):
            z0 = z0 + d_int
        return u_b, z0, e0, e1
    return 0.0, z0, z1, z2


@njit(inline="always")
def _learn(
    L: np.ndarray, lam: np.ndarray, e: np.ndarray, u_b: np.ndarray, u_f: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Eq. (17), in place: ``u_f(k) += L(k) e(k+1) + lam(k) u_b(k)``, ``k = 0..N-1``."""
    for k in range(u_f.shape[0]):
        u_f[k] = u_f[k] + (L[k, 0] * e[k + 1, 0] + L[k, 1] * e[k + 1, 1]) + lam[k] * u_b[k]


@njit(inline="always")
def _guard_score(e: np.ndarray, w0: float, w1: float) -> float:  # pragma: no cover - compiled
    """LearningGuard.score: the RMS of the weighted errors ``e(1..N)`` over samples and outputs."""
    n = e.shape[0] - 1
    acc = 0.0
    for k in range(1, n + 1):
        a0 = e[k, 0] * w0
        a1 = e[k, 1] * w1
        acc += a0 * a0 + a1 * a1
    return math.sqrt(acc / (2.0 * n))


@njit(inline="always")
def _guard_step(score: float, best: float, last: float, growth: int, patience: int, stopped: bool) -> tuple:
    """The guard after a trial: ``(improved, best, last, growth, stopped)``; it fires after ``patience`` rises."""
    improved = score < best  # pragma: no cover - compiled
    growth = growth + 1 if score > last else 0
    return improved, score if improved else best, score, growth, stopped or growth >= patience


@njit(inline="always")
def _copy(src: np.ndarray, dst: np.ndarray) -> None:  # pragma: no cover - compiled
    """``dst[:] = src`` (a loop: numba's slice assignment compiles ten times slower)."""
    for k in range(src.shape[0]):
        dst[k] = src[k]


@njit(inline="always")
def _outside(lo0: float, hi0: float, lo1: float, hi1: float, g: float, w: float) -> bool:  # pragma: no cover
    """The state outside its bounds (low, high per state)."""
    return g < lo0 or g > hi0 or w < lo1 or w > hi1


# =============================================================================================
# One trial of every lane; the kernels
# =============================================================================================
@njit(inline="always")
def _measure(yd0: float, yd1: float, g: float, w: float, v0: float, v1: float) -> tuple:  # pragma: no cover
    """``(y_d - X, X + v, y_d - (X + v))``: tracking error, measured output and the error ``e`` of eq. (17)."""
    y0 = g + v0
    y1 = w + v1
    return yd0 - g, yd1 - w, y0, y1, yd0 - y0, yd1 - y1


@njit(inline="always")
def _initial_states(i: int, streams: np.ndarray, plan: Any, runs: Any, out: Any) -> np.ndarray:  # pragma: no cover
    """``X(0) = x0 + U(-b_x0, b_x0)`` of trial ``i`` per lane ``(L, 2)``; the trial's sums and bounds reset."""
    x = np.zeros((streams.shape[0], 2))
    for j in range(streams.shape[0]):
        d0 = _uniform(plan.x0_bound[0], _random(streams, j))
        d1 = _uniform(plan.x0_bound[1], _random(streams, j))
        if plan.record >= Record.RESULT:
            out.x0_error[j, i, 0], out.x0_error[j, i, 1] = d0, d1
        x[j, 0] = runs.x_nom[j, 0] + (d0 if plan.initial_error else 0.0)
        x[j, 1] = runs.x_nom[j, 1] + (d1 if plan.initial_error else 0.0)
        out.tracking_mse[j, i, 0], out.tracking_mse[j, i, 1], out.first_violation[j, i] = 0.0, 0.0, -1
        out.mse[j, i, 0], out.mse[j, i, 1], out.max_error[j, i, 0], out.max_error[j, i, 1] = 0.0, 0.0, 0.0, 0.0
    return x


@njit(nogil=True)
def _trial(i: int, x: np.ndarray, streams: np.ndarray, plan: Any, runs: Any, memory: Any, out: Any) -> None:
    """Trial ``i`` of every lane from ``X(0) = x (L, 2)``, sample by sample: ``e``, ``u_b``, outputs, records.

    Every array is bound to a local name before the sample loop and the helpers called in it take
    numbers and records only, so numba counts no references inside the loop. The tracking
    errors' and the errors' sums of squares accumulate in ``out.tracking_mse`` and ``out.mse``
    (:func:`_finish` divides them), the largest ``|e|`` in ``out.max_error``.
    """
    lanes, n, dt, substeps = x.shape[0], plan.y_d.shape[0] - 1, plan.dt, plan.substeps  # pragma: no cover
    y_d, tt, add, bv, bnd = plan.y_d, plan.time_terms, plan.additive, plan.noise_bound, plan.state_bounds
    td, wi, plant, feedback = runs.time_term, runs.additive, runs.plant, runs.feedback
    e, u_f, u_b, o_track, o_first = memory.e, memory.u_f, memory.u_b, out.tracking_mse, out.first_violation
    o_mse, o_max = out.mse, out.max_error  # sums of e^2, max |e| (samples added in order, as numpy's mean)
    o_x, o_u, o_uf, o_ub = out.x, out.u, out.u_f, out.u_b
    o_v, o_y, o_e, o_c = out.noise, out.y, out.errors, out.tracking
    traj, res = plan.record >= Record.TRAJECTORIES, plan.record >= Record.RESULT
    euler = plan.integrator == Integrator.EULER
    u, z, st, h = np.zeros(lanes), np.zeros((lanes, 3)), np.zeros((lanes, 7)), dt / substeps  # u(k), Z(k), RK4 stages
    for k in range(n + 1):
        for j in range(lanes):  # observe: v(k), e(k) = y_d(k) - (X(k) + v(k)); control: u(k) = u_f(k) + u_b(k)
            g, w = x[j, 0], x[j, 1]
            v0, v1 = _uniform(bv[0], _random(streams, j)), _uniform(bv[1], _random(streams, j))
            c0, c1, y0, y1, e0, e1 = _measure(y_d[k, 0], y_d[k, 1], g, w, v0 if plan.noise else 0.0,
                                              v1 if plan.noise else 0.0)  # fmt: skip
            o_track[j, i, 0] += c0 * c0
            o_track[j, i, 1] += c1 * c1
            o_mse[j, i, 0] += e0 * e0
            o_mse[j, i, 1] += e1 * e1
            o_max[j, i, 0], o_max[j, i, 1] = max(o_max[j, i, 0], abs(e0)), max(o_max[j, i, 1], abs(e1))
            if o_first[j, i] < 0 and _outside(bnd[0, 0], bnd[0, 1], bnd[1, 0], bnd[1, 1], g, w):
                o_first[j, i] = k
            e[j, k, 0], e[j, k, 1] = e0, e1
            if traj:
                o_x[j, i, k, 0], o_x[j, i, k, 1] = g, w
            if res:
                o_v[j, i, k, 0], o_v[j, i, k, 1], o_y[j, i, k, 0], o_y[j, i, k, 1] = v0, v1, y0, y1
                o_e[j, i, k, 0], o_e[j, i, k, 1], o_c[j, i, k, 0], o_c[j, i, k, 1] = e0, e1, c0, c1
            if k < n:
                ub, z[j, 0], z[j, 1], z[j, 2] = _feedback(feedback[j], e0, e1, z[j, 0], z[j, 1], z[j, 2])
                u[j] = u_f[j, k] + ub
                u_b[j, k] = ub
                if traj:
                    o_u[j, i, k], o_uf[j, i, k], o_ub[j, i, k] = u[j], u_f[j, k], ub
        if k == n:
            break
        if euler:  # X(k+1) = RobotPlant.step(k, X(k), u(k)): eq. (48) ...
            for j in range(lanes):
                x[j, 0], x[j, 1] = _euler_step(tt[td[j], k, 0, 0], x[j, 0], x[j, 1], u[j], plant[j], dt)
        for sub in range(0 if euler else substeps):  # ... or RK4, a stage at a time across the lanes
            for j in range(lanes):  # k1 (k1g = w)
                st[j, 0] = _accel(tt[td[j], k, sub, 0], x[j, 0], x[j, 1], u[j], plant[j])
            for j in range(lanes):  # k2, from k1 at t + h/2
                st[j, 1], st[j, 2] = _rk4_stage(tt[td[j], k, sub, 1], x[j, 0], x[j, 1], x[j, 1], st[j, 0],
                                                0.5 * h, u[j], plant[j])  # fmt: skip
            for j in range(lanes):  # k3, from k2 at t + h/2
                st[j, 3], st[j, 4] = _rk4_stage(tt[td[j], k, sub, 1], x[j, 0], x[j, 1], st[j, 1], st[j, 2],
                                                0.5 * h, u[j], plant[j])  # fmt: skip
            for j in range(lanes):  # k4, from k3 at t + h
                st[j, 5], st[j, 6] = _rk4_stage(tt[td[j], k, sub, 2], x[j, 0], x[j, 1], st[j, 3], st[j, 4], h,
                                                u[j], plant[j])  # fmt: skip
            for j in range(lanes):
                g, w = x[j, 0], x[j, 1]
                x[j, 0] = _rk4_combine(h, g, w, st[j, 1], st[j, 3], st[j, 5])
                x[j, 1] = _rk4_combine(h, w, st[j, 0], st[j, 2], st[j, 4], st[j, 6])
        for j in range(lanes):  # + w(k)
            if wi[j] >= 0:
                x[j, 0], x[j, 1] = x[j, 0] + add[wi[j], k, 0], x[j, 1] + add[wi[j], k, 1]


@njit(inline="always")
def _finish(i: int, j: int, runs: Any, gains: Any, memory: Any, out: Any) -> None:  # pragma: no cover
    """Lane ``j`` after trial ``i``: the mean squares, then the guard's bookkeeping and learning (eq. 17)."""
    e = memory.e[j]
    n1 = e.shape[0]
    out.mse[j, i, 0] = out.mse[j, i, 0] / n1  # the sums of e^2 of _trial
    out.mse[j, i, 1] = out.mse[j, i, 1] / n1
    out.tracking_mse[j, i, 0] = out.tracking_mse[j, i, 0] / n1  # the sums of (y_d - X)^2 of _trial
    out.tracking_mse[j, i, 1] = out.tracking_mse[j, i, 1] / n1
    guard = runs.guard[j]
    u_f = memory.u_f[j]
    learn = True
    if guard.on:
        improved, memory.best_score[j], memory.last_score[j], memory.growth[j], memory.stopped[j] = _guard_step(
            _guard_score(e, guard.weight_0, guard.weight_1), memory.best_score[j], memory.last_score[j],
            memory.growth[j], guard.patience, memory.stopped[j],
        )  # fmt: skip
        if improved:
            _copy(u_f, memory.best_u_f[j])
        if memory.stopped[j]:
            _copy(memory.best_u_f[j], u_f)
            learn = False
    if learn:
        _learn(gains.L[runs.gains[j]], gains.lam[runs.gains[j]], e, memory.u_b[j], u_f)
    out.learning_stopped[j, i] = memory.stopped[j]


@njit(cache=True, nogil=True)
def run_lanes(streams: np.ndarray, plan: Any, runs: Any, gains: Any, memory: Any, out: Any) -> None:  # pragma: no cover
    """All trials of ``L`` runs side by side; lane ``j`` is row ``j`` of ``streams``, ``runs``, ``memory``, ``out``.

    ``streams (L, 4)`` uint64 is each lane's random generator (the PCG64 state of
    ``numpy.random.default_rng(seed)``), advanced in place. ``memory`` is updated in place;
    ``out`` receives what ``plan.record`` says (see :class:`~tractionlab.sim._fast_records.Outputs`).

    Parameters
    ----------
    streams : numpy.ndarray
        ``(L, 4)`` uint64, each lane's PCG64 state (advanced in place).
    plan : Plan
        What every lane shares: the reference, the draws' bounds, the state bounds, what to record.
    runs : Runs
        Each lane's plant, controller and gain records (row ``j``: lane ``j``).
    gains : Gains
        The gain tables ``L(k)``, ``lam(k)`` the lanes index.
    memory : Memory
        The lanes' learning memories, updated in place.
    out : Outputs
        Filled in place with what ``plan.record`` asks for.
    """
    lanes = streams.shape[0]
    n = plan.y_d.shape[0] - 1
    if runs.plant.shape[0] != lanes or memory.u_f.shape != (lanes, n) or out.mse.shape != (lanes, plan.trials, 2):
        raise ValueError("run_lanes: runs, memory and outputs must have one row per lane")
    if (plan.record >= Record.TRAJECTORIES and out.x.shape[1] != plan.trials) or (
        plan.record >= Record.RESULT and out.y.shape[1] != plan.trials
    ):
        raise ValueError("run_lanes: the outputs do not hold what plan.record asks for")
    for i in range(plan.trials):
        _trial(i, _initial_states(i, streams, plan, runs, out), streams, plan, runs, memory, out)
        for j in range(lanes):
            _finish(i, j, runs, gains, memory, out)


@njit(cache=True)
def control_step(feedback: np.ndarray, u_f_k: float, e0: float, e1: float, z: np.ndarray) -> tuple:  # pragma: no cover
    """One controller step: ``(u(k), u_b(k), Z(k+1))`` from ``u_f(k)``, ``e(k)``, ``Z(k) (3,)``; ``feedback (1,)``.

    Parameters
    ----------
    feedback : numpy.ndarray
        The feedback's record, ``(1,)``.
    u_f_k : float
        The feedforward ``u_f(k)``, N m.
    e0, e1 : float
        The current error ``e(k)``: rad and rad/s.
    z : numpy.ndarray
        The feedback state ``Z(k)``, ``(3,)``.

    Returns
    -------
    u : float
        ``u(k) = u_f(k) + u_b(k)``, N m.
    u_b : float
        The feedback ``u_b(k)``, N m.
    z : numpy.ndarray
        ``Z(k+1)``, ``(3,)``.
    """
    u_b, z0, z1, z2 = _feedback(feedback[0], e0, e1, z[0], z[1], z[2])
    return u_f_k + u_b, u_b, np.array([z0, z1, z2])
