"""The fast simulation core: :func:`run_trials` compiled with numba, for one run or a batch of runs.

:func:`tractionlab.run_trials` is the reference: plain, readable numpy, one call of the plant and
the controller per sample. This module runs *the same arithmetic* in a compiled loop (numba,
``@njit(cache=True)``), so that gain sweeps, Monte-Carlo studies over patients and seeds, and long
sessions are limited by arithmetic, not by the interpreter. The tests check that it gives the
reference's numbers (to 1e-12) on the paper's scenario and on random batches.

What it covers (anything else raises :class:`NotCoveredError`, so a caller can fall back to the
reference):

* plant: :class:`tractionlab.RobotPlant` (the leg of eq. 47 with its :class:`~tractionlab.Disturbance`
  ``T_d``, integrated by Euler, eq. 48, or RK4 with substeps), plus an additive disturbance
  ``w(k)`` as in :func:`run_trials`;
* controller: :class:`tractionlab.CILC` (eq. 17: any gain tables ``L(k)`` ``(1, 2)`` and
  ``lam(k)``) with the feedback of eq. (50) (:class:`~tractionlab.LinearFeedback`), a
  :class:`~tractionlab.PID` (with its actuator limit and anti-windup) or none, and with or
  without a :class:`~tractionlab.LearningGuard`.

Entry points
------------
* :func:`run_trials_fast` -- the signature and result (:class:`tractionlab.TrialResults`) of
  :func:`tractionlab.run_trials`, for one run.
* :func:`run_batch` -- many independent runs at once (each with its own plant, controller and
  seed), spread over the CPU cores; ``keep="summary"`` keeps only per-trial summaries (MSE per
  output and trial) so memory stays small for large batches; the result reports peak memory.
* :func:`fast_stepper` -- one compiled controller step, for a real-time loop (u(k) from e(k)).

Randomness follows :func:`tractionlab.trial_draws` exactly (the draws of each run come from
``numpy.random.default_rng(seed)`` in the documented order).

Why numba and not batch vectorisation: a trial is a recursion over 6000 samples with two states;
numpy on a batch axis pays an interpreter round trip per sample and operation (about 1 us), which
only amortises over thousands of runs and never reaches a single run's needs. A compiled loop
runs one sample in tens of nanoseconds (what compiled C does, see ``benchmarks/run.py``) and the
batch is split over cores with ``prange``. Inside the loop every parameter is a scalar in a
register and the time term of ``T_d`` (``amplitude sin(2 pi f t + phase)``, the same for every
trial and run) is read from a table computed once with the reference's expressions; what
remains is the dependency chain of each sample (sin, tanh and two divisions per evaluation of
the dynamics), as in the C floor. That chain is latency-bound, so in a batch (summaries only)
four runs are interleaved in one loop (:func:`_trial4`): the CPU overlaps their independent
chains and a run in a batch costs about half the CPU time of a run alone. The arithmetic of each
run is the same in both loops, so a run gives the same bits alone or in a batch.

Also covered: ``state_bounds`` (trials whose states leave them are flagged, as in
:func:`tractionlab.run_trials`), resuming from a :class:`~tractionlab.LearningMemory`, the
switches ``initial_error``, ``noise``, ``disturb``.

Compilation: the kernels are compiled on first use and cached on disk (numba's ``cache=True``,
in ``__pycache__`` next to this file, or in ``NUMBA_CACHE_DIR`` if that is set, e.g. on a
read-only install or in CI). :func:`warm_up` compiles everything ahead and returns the time taken.
"""

from __future__ import annotations

import functools
import math
import resource
import time
import tracemalloc
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numba import njit, prange

from tractionlab.control.ilc import CILC, PID, LearningGuard, LearningMemory, LinearFeedback, NoFeedback
from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.systems import Reference, RobotPlant
from tractionlab.sim.trials import TrialResults, trial_draws

__all__ = [
    "BatchResult",
    "FastStep",
    "FastStepper",
    "NotCoveredError",
    "fast_stepper",
    "run_batch",
    "run_trials_fast",
    "warm_up",
]

# Feedback kinds of the kernel.
_FB_NONE, _FB_LINEAR, _FB_PID = 0, 1, 2
# Integrators of the kernel.
_EULER, _RK4 = 0, 1
# Columns of the per-run plant parameter row: inertia I, m g d sin(alpha), viscous, coulomb,
# coulomb_velocity, bias (the time term of T_d is a table shared by the runs).
_N_PLANT = 6
# Columns of the per-run feedback row: linear (L2[0], L2[1], L3[0], L3[1]),
# PID (kp0, kp1, ki0, ki1, kd0, kd1, dt, u_max).
_N_FB = 8
# Columns of the per-run guard row: (on, patience, weight0, weight1).
_N_GUARD = 4


class NotCoveredError(ValidationError):
    """A configuration the fast core does not cover; use :func:`tractionlab.run_trials` for it."""


# =============================================================================================
# The compiled kernel
# =============================================================================================
@njit(cache=True, inline="always")
def _accel(td_t, g, w, u, inertia, mgs, visc, coul, cv, bias):  # pragma: no cover - compiled
    """``(u - G(gamma) - T_d) / I`` (LegPlant.acceleration), with the time term of T_d given."""
    gravity = -mgs * math.sin(g)
    td = visc * w + coul * math.tanh(w / cv) + bias + td_t
    return (u - gravity - td) / inertia


@njit(cache=True)
def _trial(
    method,
    substeps,
    dt,
    y_d,
    g,
    w,
    noise,
    td,
    w_add,
    has_w,
    prm,
    kind,
    fb,
    u_f,
    e,
    ub,
    keep_full,
    xs,
    us,
    ufs,
    ubs,
    track,
    bnd,
):  # pragma: no cover - compiled
    """One trial of one run (run_trials' inner loop), in place: ``e (N+1, 2)``, ``ub (N,)``, trajectories.

    ``track (3,)`` receives the sums of squares of the tracking errors ``y_d - X`` (no noise) and
    the first sample whose state is outside ``bnd`` (``(2, 2)``, low and high per state), or -1.

    ``noise (N+1, 2)``, ``td (N, substeps, 3)`` the time term of ``T_d``, ``w_add (N, 2)`` the
    additive disturbance (if ``has_w``), ``prm`` the plant row, ``fb`` the feedback row,
    ``u_f (N,)`` the feedforward of this trial. Every parameter is read into a scalar once, so
    that the loop over the samples runs on registers, as compiled C would.
    """
    N = y_d.shape[0] - 1
    h = dt / substeps
    inertia, mgs, visc, coul, cv, bias = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5]
    f0, f1, f2, f3, f4, f5, f6, f7 = fb[0], fb[1], fb[2], fb[3], fb[4], fb[5], fb[6], fb[7]
    z0 = 0.0
    z1 = 0.0
    z2 = 0.0
    tr0 = 0.0
    tr1 = 0.0
    lo0, hi0, lo1, hi1 = bnd[0, 0], bnd[0, 1], bnd[1, 0], bnd[1, 1]
    first = -1
    for k in range(N):
        if keep_full:
            xs[k, 0] = g
            xs[k, 1] = w
        if first < 0 and (g < lo0 or g > hi0 or w < lo1 or w > hi1):
            first = k
        c0 = y_d[k, 0] - g
        c1 = y_d[k, 1] - w
        tr0 += c0 * c0
        tr1 += c1 * c1
        e0 = y_d[k, 0] - (g + noise[k, 0])
        e1 = y_d[k, 1] - (w + noise[k, 1])
        e[k, 0] = e0
        e[k, 1] = e1
        # feedback u_b: eq. (50) Z(k+1) = L3 e(k), u_b = Z + L2 e; or the PID of tractionlab.PID
        if kind == 1:
            u_b = z0 + (e0 * f0 + e1 * f1)
            z0 = e0 * f2 + e1 * f3
        elif kind == 2:
            raw = (e0 * f0 + e1 * f1) + z0 + ((e0 - z1) * f4 + (e1 - z2) * f5) / f6
            u_b = min(max(raw, -f7), f7)
            d_int = f6 * (e0 * f2 + e1 * f3)
            if not ((raw > f7 and d_int > 0.0) or (raw < -f7 and d_int < 0.0)):
                z0 = z0 + d_int
            z1 = e0
            z2 = e1
        else:
            u_b = 0.0
        uf = u_f[k]
        u = uf + u_b
        ub[k] = u_b
        if keep_full:
            us[k] = u
            ufs[k] = uf
            ubs[k] = u_b
        # plant: RobotPlant.step (LegPlant.euler_step, eq. 48, or LegPlant.rk4_step)
        if method == 0:
            a = _accel(td[k, 0, 0], g, w, u, inertia, mgs, visc, coul, cv, bias)
            g, w = g + dt * w, w + dt * a
        else:
            for s in range(substeps):
                r0 = td[k, s, 0]
                r1 = td[k, s, 1]
                r2 = td[k, s, 2]
                k1g = w
                k1w = _accel(r0, g, w, u, inertia, mgs, visc, coul, cv, bias)
                k2g = w + 0.5 * h * k1w
                k2w = _accel(r1, g + 0.5 * h * k1g, k2g, u, inertia, mgs, visc, coul, cv, bias)
                k3g = w + 0.5 * h * k2w
                k3w = _accel(r1, g + 0.5 * h * k2g, k3g, u, inertia, mgs, visc, coul, cv, bias)
                k4g = w + h * k3w
                k4w = _accel(r2, g + h * k3g, k4g, u, inertia, mgs, visc, coul, cv, bias)
                g = g + (h / 6.0) * (k1g + 2.0 * k2g + 2.0 * k3g + k4g)
                w = w + (h / 6.0) * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
        if has_w:
            g = g + w_add[k, 0]
            w = w + w_add[k, 1]
    if keep_full:
        xs[N, 0] = g
        xs[N, 1] = w
    e[N, 0] = y_d[N, 0] - (g + noise[N, 0])
    e[N, 1] = y_d[N, 1] - (w + noise[N, 1])
    c0 = y_d[N, 0] - g
    c1 = y_d[N, 1] - w
    track[0] = tr0 + c0 * c0
    track[1] = tr1 + c1 * c1
    if first < 0 and (g < lo0 or g > hi0 or w < lo1 or w > hi1):
        first = N
    track[2] = first


@njit(cache=True)
def _trial4(
    method,
    substeps,
    dt,
    y_d,
    g0,
    w0,
    noise0,
    td0,
    wadd0,
    hasw0,
    prm0,
    kind0,
    fb0,
    uf0,
    e0,
    ub0,
    track0,
    g1,
    w1,
    noise1,
    td1,
    wadd1,
    hasw1,
    prm1,
    kind1,
    fb1,
    uf1,
    e1,
    ub1,
    track1,
    g2,
    w2,
    noise2,
    td2,
    wadd2,
    hasw2,
    prm2,
    kind2,
    fb2,
    uf2,
    e2,
    ub2,
    track2,
    g3,
    w3,
    noise3,
    td3,
    wadd3,
    hasw3,
    prm3,
    kind3,
    fb3,
    uf3,
    e3,
    ub3,
    track3,
    bnd,
):  # pragma: no cover - compiled
    """:func:`_trial` for four independent runs at once (summaries only), interleaved sample by sample.

    Generated code (one block per run, suffixes 0-3), the arithmetic of :func:`_trial` exactly: each
    run gets the very numbers it gets alone (the tests check batched == single bit for bit). The
    four dependency chains are independent, so the CPU overlaps their sin/tanh/division latencies.
    """
    N = y_d.shape[0] - 1
    lo0, hi0, lo1, hi1 = bnd[0, 0], bnd[0, 1], bnd[1, 0], bnd[1, 1]
    h = dt / substeps
    I0, m0, v0, c0, q0, s0 = prm0[0], prm0[1], prm0[2], prm0[3], prm0[4], prm0[5]
    a00, a01, a02, a03, a04, a05, a06, a07 = (fb0[0], fb0[1], fb0[2], fb0[3], fb0[4], fb0[5], fb0[6], fb0[7])
    z00 = z01 = z02 = 0.0
    t00 = t01 = 0.0
    first0 = -1
    I1, m1, v1, c1, q1, s1 = prm1[0], prm1[1], prm1[2], prm1[3], prm1[4], prm1[5]
    a10, a11, a12, a13, a14, a15, a16, a17 = (fb1[0], fb1[1], fb1[2], fb1[3], fb1[4], fb1[5], fb1[6], fb1[7])
    z10 = z11 = z12 = 0.0
    t10 = t11 = 0.0
    first1 = -1
    I2, m2, v2, c2, q2, s2 = prm2[0], prm2[1], prm2[2], prm2[3], prm2[4], prm2[5]
    a20, a21, a22, a23, a24, a25, a26, a27 = (fb2[0], fb2[1], fb2[2], fb2[3], fb2[4], fb2[5], fb2[6], fb2[7])
    z20 = z21 = z22 = 0.0
    t20 = t21 = 0.0
    first2 = -1
    I3, m3, v3, c3, q3, s3 = prm3[0], prm3[1], prm3[2], prm3[3], prm3[4], prm3[5]
    a30, a31, a32, a33, a34, a35, a36, a37 = (fb3[0], fb3[1], fb3[2], fb3[3], fb3[4], fb3[5], fb3[6], fb3[7])
    z30 = z31 = z32 = 0.0
    t30 = t31 = 0.0
    first3 = -1
    for k in range(N):
        if first0 < 0 and (g0 < lo0 or g0 > hi0 or w0 < lo1 or w0 > hi1):
            first0 = k
        c0a = y_d[k, 0] - g0
        c0b = y_d[k, 1] - w0
        t00 += c0a * c0a
        t01 += c0b * c0b
        e00 = y_d[k, 0] - (g0 + noise0[k, 0])
        e01 = y_d[k, 1] - (w0 + noise0[k, 1])
        e0[k, 0] = e00
        e0[k, 1] = e01
        if kind0 == 1:
            b0 = z00 + (e00 * a00 + e01 * a01)
            z00 = e00 * a02 + e01 * a03
        elif kind0 == 2:
            raw0 = (e00 * a00 + e01 * a01) + z00 + ((e00 - z01) * a04 + (e01 - z02) * a05) / a06
            b0 = min(max(raw0, -a07), a07)
            d0 = a06 * (e00 * a02 + e01 * a03)
            if not ((raw0 > a07 and d0 > 0.0) or (raw0 < -a07 and d0 < 0.0)):
                z00 = z00 + d0
            z01 = e00
            z02 = e01
        else:
            b0 = 0.0
        u0 = uf0[k] + b0
        ub0[k] = b0
        if first1 < 0 and (g1 < lo0 or g1 > hi0 or w1 < lo1 or w1 > hi1):
            first1 = k
        c1a = y_d[k, 0] - g1
        c1b = y_d[k, 1] - w1
        t10 += c1a * c1a
        t11 += c1b * c1b
        e10 = y_d[k, 0] - (g1 + noise1[k, 0])
        e11 = y_d[k, 1] - (w1 + noise1[k, 1])
        e1[k, 0] = e10
        e1[k, 1] = e11
        if kind1 == 1:
            b1 = z10 + (e10 * a10 + e11 * a11)
            z10 = e10 * a12 + e11 * a13
        elif kind1 == 2:
            raw1 = (e10 * a10 + e11 * a11) + z10 + ((e10 - z11) * a14 + (e11 - z12) * a15) / a16
            b1 = min(max(raw1, -a17), a17)
            d1 = a16 * (e10 * a12 + e11 * a13)
            if not ((raw1 > a17 and d1 > 0.0) or (raw1 < -a17 and d1 < 0.0)):
                z10 = z10 + d1
            z11 = e10
            z12 = e11
        else:
            b1 = 0.0
        u1 = uf1[k] + b1
        ub1[k] = b1
        if first2 < 0 and (g2 < lo0 or g2 > hi0 or w2 < lo1 or w2 > hi1):
            first2 = k
        c2a = y_d[k, 0] - g2
        c2b = y_d[k, 1] - w2
        t20 += c2a * c2a
        t21 += c2b * c2b
        e20 = y_d[k, 0] - (g2 + noise2[k, 0])
        e21 = y_d[k, 1] - (w2 + noise2[k, 1])
        e2[k, 0] = e20
        e2[k, 1] = e21
        if kind2 == 1:
            b2 = z20 + (e20 * a20 + e21 * a21)
            z20 = e20 * a22 + e21 * a23
        elif kind2 == 2:
            raw2 = (e20 * a20 + e21 * a21) + z20 + ((e20 - z21) * a24 + (e21 - z22) * a25) / a26
            b2 = min(max(raw2, -a27), a27)
            d2 = a26 * (e20 * a22 + e21 * a23)
            if not ((raw2 > a27 and d2 > 0.0) or (raw2 < -a27 and d2 < 0.0)):
                z20 = z20 + d2
            z21 = e20
            z22 = e21
        else:
            b2 = 0.0
        u2 = uf2[k] + b2
        ub2[k] = b2
        if first3 < 0 and (g3 < lo0 or g3 > hi0 or w3 < lo1 or w3 > hi1):
            first3 = k
        c3a = y_d[k, 0] - g3
        c3b = y_d[k, 1] - w3
        t30 += c3a * c3a
        t31 += c3b * c3b
        e30 = y_d[k, 0] - (g3 + noise3[k, 0])
        e31 = y_d[k, 1] - (w3 + noise3[k, 1])
        e3[k, 0] = e30
        e3[k, 1] = e31
        if kind3 == 1:
            b3 = z30 + (e30 * a30 + e31 * a31)
            z30 = e30 * a32 + e31 * a33
        elif kind3 == 2:
            raw3 = (e30 * a30 + e31 * a31) + z30 + ((e30 - z31) * a34 + (e31 - z32) * a35) / a36
            b3 = min(max(raw3, -a37), a37)
            d3 = a36 * (e30 * a32 + e31 * a33)
            if not ((raw3 > a37 and d3 > 0.0) or (raw3 < -a37 and d3 < 0.0)):
                z30 = z30 + d3
            z31 = e30
            z32 = e31
        else:
            b3 = 0.0
        u3 = uf3[k] + b3
        ub3[k] = b3
        if method == 0:
            x0 = _accel(td0[k, 0, 0], g0, w0, u0, I0, m0, v0, c0, q0, s0)
            x1 = _accel(td1[k, 0, 0], g1, w1, u1, I1, m1, v1, c1, q1, s1)
            x2 = _accel(td2[k, 0, 0], g2, w2, u2, I2, m2, v2, c2, q2, s2)
            x3 = _accel(td3[k, 0, 0], g3, w3, u3, I3, m3, v3, c3, q3, s3)
            g0, w0 = g0 + dt * w0, w0 + dt * x0
            g1, w1 = g1 + dt * w1, w1 + dt * x1
            g2, w2 = g2 + dt * w2, w2 + dt * x2
            g3, w3 = g3 + dt * w3, w3 + dt * x3
        else:
            for r in range(substeps):
                k1g0 = w0
                k1w0 = _accel(td0[k, r, 0], g0, w0, u0, I0, m0, v0, c0, q0, s0)
                k1g1 = w1
                k1w1 = _accel(td1[k, r, 0], g1, w1, u1, I1, m1, v1, c1, q1, s1)
                k1g2 = w2
                k1w2 = _accel(td2[k, r, 0], g2, w2, u2, I2, m2, v2, c2, q2, s2)
                k1g3 = w3
                k1w3 = _accel(td3[k, r, 0], g3, w3, u3, I3, m3, v3, c3, q3, s3)
                k2g0 = w0 + 0.5 * h * k1w0
                k2w0 = _accel(td0[k, r, 1], g0 + 0.5 * h * k1g0, k2g0, u0, I0, m0, v0, c0, q0, s0)
                k2g1 = w1 + 0.5 * h * k1w1
                k2w1 = _accel(td1[k, r, 1], g1 + 0.5 * h * k1g1, k2g1, u1, I1, m1, v1, c1, q1, s1)
                k2g2 = w2 + 0.5 * h * k1w2
                k2w2 = _accel(td2[k, r, 1], g2 + 0.5 * h * k1g2, k2g2, u2, I2, m2, v2, c2, q2, s2)
                k2g3 = w3 + 0.5 * h * k1w3
                k2w3 = _accel(td3[k, r, 1], g3 + 0.5 * h * k1g3, k2g3, u3, I3, m3, v3, c3, q3, s3)
                k3g0 = w0 + 0.5 * h * k2w0
                k3w0 = _accel(td0[k, r, 1], g0 + 0.5 * h * k2g0, k3g0, u0, I0, m0, v0, c0, q0, s0)
                k3g1 = w1 + 0.5 * h * k2w1
                k3w1 = _accel(td1[k, r, 1], g1 + 0.5 * h * k2g1, k3g1, u1, I1, m1, v1, c1, q1, s1)
                k3g2 = w2 + 0.5 * h * k2w2
                k3w2 = _accel(td2[k, r, 1], g2 + 0.5 * h * k2g2, k3g2, u2, I2, m2, v2, c2, q2, s2)
                k3g3 = w3 + 0.5 * h * k2w3
                k3w3 = _accel(td3[k, r, 1], g3 + 0.5 * h * k2g3, k3g3, u3, I3, m3, v3, c3, q3, s3)
                k4g0 = w0 + h * k3w0
                k4w0 = _accel(td0[k, r, 2], g0 + h * k3g0, k4g0, u0, I0, m0, v0, c0, q0, s0)
                k4g1 = w1 + h * k3w1
                k4w1 = _accel(td1[k, r, 2], g1 + h * k3g1, k4g1, u1, I1, m1, v1, c1, q1, s1)
                k4g2 = w2 + h * k3w2
                k4w2 = _accel(td2[k, r, 2], g2 + h * k3g2, k4g2, u2, I2, m2, v2, c2, q2, s2)
                k4g3 = w3 + h * k3w3
                k4w3 = _accel(td3[k, r, 2], g3 + h * k3g3, k4g3, u3, I3, m3, v3, c3, q3, s3)
                g0 = g0 + (h / 6.0) * (k1g0 + 2.0 * k2g0 + 2.0 * k3g0 + k4g0)
                w0 = w0 + (h / 6.0) * (k1w0 + 2.0 * k2w0 + 2.0 * k3w0 + k4w0)
                g1 = g1 + (h / 6.0) * (k1g1 + 2.0 * k2g1 + 2.0 * k3g1 + k4g1)
                w1 = w1 + (h / 6.0) * (k1w1 + 2.0 * k2w1 + 2.0 * k3w1 + k4w1)
                g2 = g2 + (h / 6.0) * (k1g2 + 2.0 * k2g2 + 2.0 * k3g2 + k4g2)
                w2 = w2 + (h / 6.0) * (k1w2 + 2.0 * k2w2 + 2.0 * k3w2 + k4w2)
                g3 = g3 + (h / 6.0) * (k1g3 + 2.0 * k2g3 + 2.0 * k3g3 + k4g3)
                w3 = w3 + (h / 6.0) * (k1w3 + 2.0 * k2w3 + 2.0 * k3w3 + k4w3)
        if hasw0:
            g0 = g0 + wadd0[k, 0]
            w0 = w0 + wadd0[k, 1]
        if hasw1:
            g1 = g1 + wadd1[k, 0]
            w1 = w1 + wadd1[k, 1]
        if hasw2:
            g2 = g2 + wadd2[k, 0]
            w2 = w2 + wadd2[k, 1]
        if hasw3:
            g3 = g3 + wadd3[k, 0]
            w3 = w3 + wadd3[k, 1]
    e0[N, 0] = y_d[N, 0] - (g0 + noise0[N, 0])
    e0[N, 1] = y_d[N, 1] - (w0 + noise0[N, 1])
    c0a = y_d[N, 0] - g0
    c0b = y_d[N, 1] - w0
    track0[0] = t00 + c0a * c0a
    track0[1] = t01 + c0b * c0b
    if first0 < 0 and (g0 < lo0 or g0 > hi0 or w0 < lo1 or w0 > hi1):
        first0 = N
    track0[2] = first0
    e1[N, 0] = y_d[N, 0] - (g1 + noise1[N, 0])
    e1[N, 1] = y_d[N, 1] - (w1 + noise1[N, 1])
    c1a = y_d[N, 0] - g1
    c1b = y_d[N, 1] - w1
    track1[0] = t10 + c1a * c1a
    track1[1] = t11 + c1b * c1b
    if first1 < 0 and (g1 < lo0 or g1 > hi0 or w1 < lo1 or w1 > hi1):
        first1 = N
    track1[2] = first1
    e2[N, 0] = y_d[N, 0] - (g2 + noise2[N, 0])
    e2[N, 1] = y_d[N, 1] - (w2 + noise2[N, 1])
    c2a = y_d[N, 0] - g2
    c2b = y_d[N, 1] - w2
    track2[0] = t20 + c2a * c2a
    track2[1] = t21 + c2b * c2b
    if first2 < 0 and (g2 < lo0 or g2 > hi0 or w2 < lo1 or w2 > hi1):
        first2 = N
    track2[2] = first2
    e3[N, 0] = y_d[N, 0] - (g3 + noise3[N, 0])
    e3[N, 1] = y_d[N, 1] - (w3 + noise3[N, 1])
    c3a = y_d[N, 0] - g3
    c3b = y_d[N, 1] - w3
    track3[0] = t30 + c3a * c3a
    track3[1] = t31 + c3b * c3b
    if first3 < 0 and (g3 < lo0 or g3 > hi0 or w3 < lo1 or w3 > hi1):
        first3 = N
    track3[2] = first3


@njit(cache=True)
def _finish_trial(
    b,
    i,
    e,
    ub,
    track,
    L_tab,
    lam_tab,
    gain_idx,
    guard,
    u_f,
    best_u_f,
    best_score,
    last_score,
    growth,
    stopped,
    stop_out,
    mse,
    tmse,
    maxe,
    bnd,
    first_out,
):  # pragma: no cover - compiled
    """After trial ``i`` of run ``b``: summaries, the learning update (eq. 17) and the guard, in place."""
    N = ub.shape[0]
    # summaries (numpy's mean over the sample axis adds the samples in order, as here)
    s0 = 0.0
    s1 = 0.0
    m0 = 0.0
    m1 = 0.0
    for k in range(N + 1):
        a0 = e[k, 0]
        a1 = e[k, 1]
        s0 += a0 * a0
        s1 += a1 * a1
        m0 = max(m0, abs(a0))
        m1 = max(m1, abs(a1))
    mse[b, i, 0] = s0 / (N + 1)
    mse[b, i, 1] = s1 / (N + 1)
    tmse[b, i, 0] = track[0] / (N + 1)
    tmse[b, i, 1] = track[1] / (N + 1)
    maxe[b, i, 0] = m0
    maxe[b, i, 1] = m1
    # learning, eq. (17): u_f,i+1(k) = u_f,i(k) + L(k) e_i(k+1) + lam(k) u_b,i(k); the guard (LearningGuard)
    Lb = L_tab[gain_idx[b]]
    lb = lam_tab[gain_idx[b]]
    gd = guard[b]
    ufb = u_f[b]
    if gd[0] == 0.0:
        for k in range(N):
            ufb[k] = ufb[k] + (Lb[k, 0] * e[k + 1, 0] + Lb[k, 1] * e[k + 1, 1]) + lb[k] * ub[k]
    else:
        acc = 0.0
        for k in range(1, N + 1):
            a0 = e[k, 0] * gd[2]
            a1 = e[k, 1] * gd[3]
            acc += a0 * a0 + a1 * a1
        score = math.sqrt(acc / (2.0 * N))
        if score < best_score[b]:
            best_score[b] = score
            best_u_f[b, :] = ufb
        if score > last_score[b]:
            growth[b] += 1
        else:
            growth[b] = 0
        last_score[b] = score
        if growth[b] >= gd[1]:
            stopped[b] = True
        if stopped[b]:
            ufb[:] = best_u_f[b]
        else:
            for k in range(N):
                ufb[k] = ufb[k] + (Lb[k, 0] * e[k + 1, 0] + Lb[k, 1] * e[k + 1, 1]) + lb[k] * ub[k]
    stop_out[b, i] = stopped[b]
    first_out[b, i] = int(track[2])


@njit(cache=True)
def _run_one(
    b,
    method,
    substeps,
    dt,
    y_d,
    x_nom,
    x0e,
    noise,
    draw_idx,
    td_tab,
    td_idx,
    w_add,
    w_idx,
    plant,
    L_tab,
    lam_tab,
    gain_idx,
    fb_kind,
    fb,
    guard,
    u_f,
    best_u_f,
    best_score,
    last_score,
    growth,
    stopped,
    keep_full,
    xs,
    us,
    ufs,
    ubs,
    stop_out,
    mse,
    tmse,
    maxe,
    bnd,
    first_out,
    e_last,
    ub_last,
):  # pragma: no cover - compiled
    """All trials of run ``b``: :func:`_trial`, then :func:`_finish_trial`, in place.

    Run ``b`` uses the draws ``x0e[draw_idx[b]]`` ``(T, 2)`` and ``noise[draw_idx[b]]``
    ``(T, N+1, 2)``, the time term of ``T_d`` ``td_tab[td_idx[b]]`` ``(N, substeps, 3)``, the
    additive ``w_add[w_idx[b]]`` ``(N, 2)`` (none if ``w_idx[b] < 0``), ``plant[b]``, the gains
    ``L_tab[gain_idx[b]]`` ``(N, 2)`` and ``lam_tab[gain_idx[b]]`` ``(N,)``, the feedback
    ``fb_kind[b], fb[b]`` and the guard ``guard[b]``; its learning memory (``u_f[b]``, ...)
    is updated in place. Outputs are indexed by ``b``: the summaries ``mse, tmse, maxe``
    ``(B, T, 2)`` always, the trajectories and the last trial's ``e_last, ub_last`` if
    ``keep_full``.
    """
    T = x0e.shape[1]
    N = y_d.shape[0] - 1
    d = draw_idx[b]
    e = np.empty((N + 1, 2))
    ub = np.empty(N)
    wi = w_idx[b]
    wb = w_add[max(wi, 0)]
    track = np.empty(3)
    for i in range(T):
        g0 = x_nom[b, 0] + x0e[d, i, 0]
        w0 = x_nom[b, 1] + x0e[d, i, 1]
        if keep_full:
            _trial(method, substeps, dt, y_d, g0, w0, noise[d, i], td_tab[td_idx[b]], wb, wi >= 0, plant[b],
                   fb_kind[b], fb[b], u_f[b], e, ub, True, xs[b, i], us[b, i], ufs[b, i], ubs[b, i], track,
                   bnd)  # fmt: skip
        else:
            _trial(method, substeps, dt, y_d, g0, w0, noise[d, i], td_tab[td_idx[b]], wb, wi >= 0, plant[b],
                   fb_kind[b], fb[b], u_f[b], e, ub, False, xs[0, 0], us[0, 0], ufs[0, 0], ubs[0, 0],
                   track, bnd)  # fmt: skip
        _finish_trial(b, i, e, ub, track, L_tab, lam_tab, gain_idx, guard, u_f, best_u_f, best_score, last_score,
                      growth, stopped, stop_out, mse, tmse, maxe, bnd, first_out)  # fmt: skip
    if keep_full:
        e_last[b, :, :] = e
        ub_last[b, :] = ub


@njit(cache=True)
def _run_four(
    b0,
    method,
    substeps,
    dt,
    y_d,
    x_nom,
    x0e,
    noise,
    draw_idx,
    td_tab,
    td_idx,
    w_add,
    w_idx,
    plant,
    L_tab,
    lam_tab,
    gain_idx,
    fb_kind,
    fb,
    guard,
    u_f,
    best_u_f,
    best_score,
    last_score,
    growth,
    stopped,
    stop_out,
    mse,
    tmse,
    maxe,
    bnd,
    first_out,
):  # pragma: no cover - compiled
    """Runs ``b0 .. b0 + 3`` (summaries only) with :func:`_trial4`: as :func:`_run_one` four times."""
    T = x0e.shape[1]
    N = y_d.shape[0] - 1
    e = np.empty((4, N + 1, 2))
    ub = np.empty((4, N))
    track = np.empty((4, 3))
    wb = np.empty((4, N, 2))
    for j in range(4):
        wb[j] = w_add[max(w_idx[b0 + j], 0)]
    b1, b2, b3 = b0 + 1, b0 + 2, b0 + 3
    d0, d1, d2, d3 = draw_idx[b0], draw_idx[b1], draw_idx[b2], draw_idx[b3]
    for i in range(T):
        _trial4(
            method, substeps, dt, y_d,
            x_nom[b0, 0] + x0e[d0, i, 0], x_nom[b0, 1] + x0e[d0, i, 1], noise[d0, i], td_tab[td_idx[b0]], wb[0],
            w_idx[b0] >= 0, plant[b0], fb_kind[b0], fb[b0], u_f[b0], e[0], ub[0], track[0],
            x_nom[b1, 0] + x0e[d1, i, 0], x_nom[b1, 1] + x0e[d1, i, 1], noise[d1, i], td_tab[td_idx[b1]], wb[1],
            w_idx[b1] >= 0, plant[b1], fb_kind[b1], fb[b1], u_f[b1], e[1], ub[1], track[1],
            x_nom[b2, 0] + x0e[d2, i, 0], x_nom[b2, 1] + x0e[d2, i, 1], noise[d2, i], td_tab[td_idx[b2]], wb[2],
            w_idx[b2] >= 0, plant[b2], fb_kind[b2], fb[b2], u_f[b2], e[2], ub[2], track[2],
            x_nom[b3, 0] + x0e[d3, i, 0], x_nom[b3, 1] + x0e[d3, i, 1], noise[d3, i], td_tab[td_idx[b3]], wb[3],
            w_idx[b3] >= 0, plant[b3], fb_kind[b3], fb[b3], u_f[b3], e[3], ub[3], track[3], bnd,
        )  # fmt: skip
        for j in range(4):
            _finish_trial(b0 + j, i, e[j], ub[j], track[j], L_tab, lam_tab, gain_idx, guard, u_f, best_u_f,
                          best_score, last_score, growth, stopped, stop_out, mse, tmse, maxe, bnd,
                          first_out)  # fmt: skip


@njit(cache=True, nogil=True)
def _run_serial(
    method,
    substeps,
    dt,
    y_d,
    x_nom,
    x0e,
    noise,
    draw_idx,
    td_tab,
    td_idx,
    w_add,
    w_idx,
    plant,
    L_tab,
    lam_tab,
    gain_idx,
    fb_kind,
    fb,
    guard,
    u_f,
    best_u_f,
    best_score,
    last_score,
    growth,
    stopped,
    keep_full,
    xs,
    us,
    ufs,
    ubs,
    stop_out,
    mse,
    tmse,
    maxe,
    bnd,
    first_out,
    e_last,
    ub_last,
):  # pragma: no cover - compiled
    """Every run, one after the other on the calling thread (one run: no thread pool to wake)."""
    for b in range(x_nom.shape[0]):
        _run_one(
            b, method, substeps, dt, y_d, x_nom, x0e, noise, draw_idx, td_tab, td_idx, w_add, w_idx, plant, L_tab,
            lam_tab, gain_idx, fb_kind, fb, guard, u_f, best_u_f, best_score, last_score, growth, stopped, keep_full,
            xs, us, ufs, ubs, stop_out, mse, tmse, maxe, bnd, first_out, e_last, ub_last,
        )  # fmt: skip


@njit(cache=True, parallel=True, nogil=True)
def _run_many(
    method,
    substeps,
    dt,
    y_d,
    x_nom,
    x0e,
    noise,
    draw_idx,
    td_tab,
    td_idx,
    w_add,
    w_idx,
    plant,
    L_tab,
    lam_tab,
    gain_idx,
    fb_kind,
    fb,
    guard,
    u_f,
    best_u_f,
    best_score,
    last_score,
    growth,
    stopped,
    keep_full,
    xs,
    us,
    ufs,
    ubs,
    stop_out,
    mse,
    tmse,
    maxe,
    bnd,
    first_out,
    e_last,
    ub_last,
):  # pragma: no cover - compiled
    """Every run, spread over the cores (numba ``prange``); four at a time when only summaries are kept."""
    B = x_nom.shape[0]
    quads = 0 if keep_full else B // 4
    for q in prange(quads + B - 4 * quads):
        if q < quads:
            _run_four(
                4 * q, method, substeps, dt, y_d, x_nom, x0e, noise, draw_idx, td_tab, td_idx, w_add, w_idx, plant,
                L_tab, lam_tab, gain_idx, fb_kind, fb, guard, u_f, best_u_f, best_score, last_score, growth, stopped,
                stop_out, mse, tmse, maxe, bnd, first_out,
            )  # fmt: skip
        else:
            _run_one(
                4 * quads + (q - quads), method, substeps, dt, y_d, x_nom, x0e, noise, draw_idx, td_tab, td_idx,
                w_add, w_idx, plant, L_tab, lam_tab, gain_idx, fb_kind, fb, guard, u_f, best_u_f, best_score,
                last_score, growth, stopped, keep_full, xs, us, ufs, ubs, stop_out, mse, tmse, maxe, bnd, first_out,
                e_last, ub_last,
            )  # fmt: skip


# =============================================================================================
# Packing the objects into the kernel's arrays
# =============================================================================================
def _not_covered(field_name: str, value: Any, what: str) -> NotCoveredError:
    return NotCoveredError(field_name, value, f"{what} (the fast core covers RobotPlant with CILC; use run_trials)")


@dataclass(frozen=True, eq=False)
class _PlantSpec:
    method: int
    substeps: int
    dt: float
    row: np.ndarray
    td_key: tuple[float, float, float]


def _plant_spec(system: Any) -> _PlantSpec:
    if not isinstance(system, RobotPlant):
        raise _not_covered("system", system, "a tractionlab.RobotPlant")
    lp = system.plant
    dist = lp.disturbance
    row = np.array(
        [lp.robot.inertia, lp._mgd_sin_alpha, dist.viscous, dist.coulomb, dist.coulomb_velocity, dist.bias],
        dtype=float,
    )
    method = _EULER if system.method == "euler" else _RK4
    substeps = 1 if method == _EULER else int(system.substeps)
    return _PlantSpec(method, substeps, float(system.dt), row, (dist.amplitude, dist.frequency, dist.phase))


@functools.lru_cache(maxsize=16)
def _time_table_cached(method: int, substeps: int, dt: float, td_key: tuple[float, float, float], n: int) -> np.ndarray:
    return _time_table(_PlantSpec(method, substeps, dt, np.zeros(_N_PLANT), td_key), n)


def _time_table(spec: _PlantSpec, n: int) -> np.ndarray:
    """``amplitude sin(2 pi f t + phase)`` at every time LegPlant evaluates it, ``(N, substeps, 3)``.

    The times are those of :meth:`LegPlant.rk4_step` called at ``t = k dt`` (``tj``,
    ``tj + h / 2``, ``tj + h`` with ``tj = t + j h``, ``h = dt / substeps``), computed with the
    same expressions, so the table holds the very numbers the reference computes.
    """
    amp, freq, phase = spec.td_key
    dt = spec.dt
    t = np.arange(n) * dt
    if spec.method == _EULER:
        times = t[:, None, None] * np.ones((1, 1, 3))
    else:
        h = dt / spec.substeps
        # the same float expressions: tj = t + j * h, then tj + 0.5 * h and tj + h
        tj = np.empty((n, spec.substeps))
        for j in range(spec.substeps):
            tj[:, j] = t + j * h
        times = np.stack([tj, tj + 0.5 * h, tj + h], axis=-1)
    return amp * np.sin(2.0 * math.pi * freq * times + phase)


@dataclass(frozen=True, eq=False)
class _ControllerSpec:
    L: np.ndarray  # (N, 2)
    lam: np.ndarray  # (N,)
    kind: int
    fb: np.ndarray  # (_N_FB,)
    guard: np.ndarray  # (_N_GUARD,)


def _controller_spec(controller: Any, n: int, m: int, r: int) -> _ControllerSpec:
    if type(controller) is not CILC:
        raise _not_covered("controller", controller, "a tractionlab.CILC")
    if (m, r) != (2, 1):
        raise _not_covered("controller", controller, "two outputs and one input (the robot)")
    L, lam = controller.gains(n, m, r)
    fb = np.zeros(_N_FB)
    feedback = controller.feedback
    if isinstance(feedback, NoFeedback):
        kind = _FB_NONE
    elif type(feedback) is LinearFeedback:
        kind = _FB_LINEAR
        fb[0:2] = feedback.L2[0]
        fb[2:4] = feedback.L3[0]
    elif type(feedback) is PID:
        kind = _FB_PID
        fb[0:2] = feedback.kp[0]
        fb[2:4] = feedback.ki[0]
        fb[4:6] = feedback.kd[0]
        fb[6] = feedback.dt
        fb[7] = feedback.u_max[0]
    else:
        raise _not_covered("controller.feedback", feedback, "LinearFeedback, PID or no feedback")
    gd = np.zeros(_N_GUARD)
    guard = controller.guard
    if isinstance(guard, LearningGuard):
        gd[0] = 1.0
        gd[1] = guard.patience
        weights = (1.0, 1.0) if guard.weights is None else guard.weights
        if len(weights) != 2:
            raise ValidationError("guard.weights", guard.weights, "2 weights (one per output)")
        gd[2:4] = weights
    return _ControllerSpec(L=np.ascontiguousarray(L[:, 0, :]), lam=np.ascontiguousarray(lam[:, 0, 0]), kind=kind,
                           fb=fb, guard=gd)  # fmt: skip


def _additive(disturbance: Any, n: int) -> np.ndarray | None:
    if disturbance is None:
        return None
    if callable(disturbance):
        arr = np.stack([np.asarray(disturbance(k), dtype=float) for k in range(n)])
    else:
        arr = v.finite_array("disturbance", disturbance)
    if arr.shape != (n, 2):
        raise ValidationError("disturbance", arr, f"w(0..N-1) of shape ({n}, 2) (or a function of k)")
    return arr


def _state_bounds(state_bounds: Any) -> np.ndarray | None:
    """``(2, 2)`` low and high per state, read as :func:`tractionlab.run_trials` reads them."""
    from tractionlab.sim.trials import state_bounds_array

    return state_bounds_array(state_bounds, 2)


def _check_reference(reference: Any, spec: _PlantSpec) -> None:
    if not isinstance(reference, Reference):
        raise ValidationError("reference", reference, "a tractionlab.Reference")
    if reference.m != 2:
        raise ValidationError("reference.y_d", reference.y_d, "a reference with m = 2 outputs (gamma, gamma_dot)")


def _c(arr: Any, dtype: Any = float) -> np.ndarray:
    """A C-contiguous, writeable array (one kernel signature for every call: no recompilation)."""
    out = np.ascontiguousarray(arr, dtype=dtype)
    return out if out.flags.writeable else out.copy()


@dataclass(frozen=True, eq=False)
class _Runs:
    """The per-run arrays of the kernel (everything but the random draws and the memory)."""

    method: int
    substeps: int
    dt: float
    x_nom: np.ndarray  # (B, 2)
    td_tab: np.ndarray  # (n_td, N, substeps, 3)
    td_idx: np.ndarray  # (B,)
    w_add: np.ndarray  # (1, N, 2)
    w_idx: np.ndarray  # (B,)
    plant: np.ndarray  # (B, _N_PLANT)
    L_tab: np.ndarray  # (n_ctrl, N, 2)
    lam_tab: np.ndarray  # (n_ctrl, N)
    gain_idx: np.ndarray  # (B,)
    fb_kind: np.ndarray  # (B,)
    fb: np.ndarray  # (B, _N_FB)
    guard: np.ndarray  # (B, _N_GUARD)

    @property
    def size(self) -> int:
        return self.x_nom.shape[0]

    @classmethod
    def build(
        cls,
        *,
        spec: _PlantSpec,
        controllers: Sequence[_ControllerSpec],
        gain_idx: np.ndarray,
        plants: Sequence[_PlantSpec],
        plant_idx: np.ndarray,
        x_nom: np.ndarray,
        n: int,
        w: np.ndarray | None,
    ) -> _Runs:
        for i, ps in enumerate(plants):
            if (ps.method, ps.substeps, ps.dt) != (spec.method, spec.substeps, spec.dt):
                raise _not_covered(f"systems[{i}]", ps, "plants of one integrator, substeps and dt in a batch")
        td_keys: dict[tuple[float, float, float], int] = {}
        tables = []
        td_of_plant = np.empty(len(plants), dtype=np.int64)
        for i, ps in enumerate(plants):
            if ps.td_key not in td_keys:
                td_keys[ps.td_key] = len(tables)
                tables.append(_time_table_cached(ps.method, ps.substeps, ps.dt, ps.td_key, n))
            td_of_plant[i] = td_keys[ps.td_key]
        B = x_nom.shape[0]
        return cls(
            method=spec.method,
            substeps=spec.substeps,
            dt=spec.dt,
            x_nom=_c(x_nom),
            td_tab=_c(np.stack(tables)),
            td_idx=_c(td_of_plant[plant_idx], np.int64),
            w_add=_c(np.zeros((1, n, 2)) if w is None else w[None]),
            w_idx=np.full(B, -1 if w is None else 0, dtype=np.int64),
            plant=_c(np.stack([ps.row for ps in plants])[plant_idx]),
            L_tab=_c(np.stack([c.L for c in controllers])),
            lam_tab=_c(np.stack([c.lam for c in controllers])),
            gain_idx=_c(gain_idx, np.int64),
            fb_kind=_c(np.array([c.kind for c in controllers], dtype=np.int64)[gain_idx], np.int64),
            fb=_c(np.stack([c.fb for c in controllers])[gain_idx]),
            guard=_c(np.stack([c.guard for c in controllers])[gain_idx]),
        )

    def take(self, idx: np.ndarray) -> _Runs:
        """The runs ``idx`` (a chunk of a batch)."""
        return _Runs(
            method=self.method, substeps=self.substeps, dt=self.dt, x_nom=_c(self.x_nom[idx]),
            td_tab=self.td_tab, td_idx=_c(self.td_idx[idx], np.int64), w_add=self.w_add,
            w_idx=_c(self.w_idx[idx], np.int64), plant=_c(self.plant[idx]), L_tab=self.L_tab,
            lam_tab=self.lam_tab, gain_idx=_c(self.gain_idx[idx], np.int64), fb_kind=_c(self.fb_kind[idx], np.int64),
            fb=_c(self.fb[idx]), guard=_c(self.guard[idx]),
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Outputs:
    u_f: np.ndarray
    best_u_f: np.ndarray
    best_score: np.ndarray
    last_score: np.ndarray
    growth: np.ndarray
    stopped: np.ndarray
    stop_out: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    ufs: np.ndarray
    ubs: np.ndarray
    mse: np.ndarray
    tmse: np.ndarray
    maxe: np.ndarray
    e_last: np.ndarray
    ub_last: np.ndarray
    first_out: np.ndarray


def _simulate(
    runs: _Runs,
    y_d: np.ndarray,
    x0e: np.ndarray,
    noise: np.ndarray,
    draw_idx: np.ndarray,
    trials: int,
    *,
    keep_full: bool,
    memory: LearningMemory | None = None,
    parallel: bool = True,
    state_bounds: np.ndarray | None = None,
) -> _Outputs:
    """Run the kernel on ``runs`` (fresh memories, or ``memory`` for a single run)."""
    B, n = runs.size, y_d.shape[0] - 1
    if memory is None:
        u_f = np.zeros((B, n))
        best_u_f = np.zeros((B, n))
        best_score = np.full(B, np.inf)
        last_score = np.full(B, np.inf)
        growth = np.zeros(B, dtype=np.int64)
        stopped = np.zeros(B, dtype=np.bool_)
    else:
        u_f = _c(memory.u_f[:, 0][None])
        best_u_f = _c(memory.best_u_f[:, 0][None])
        best_score = _c(np.reshape(memory.best_score, (1,)))
        last_score = _c(np.reshape(memory.last_score, (1,)))
        growth = _c(np.reshape(memory.growth, (1,)), np.int64)
        stopped = _c(np.reshape(memory.stopped, (1,)), np.bool_)
        if runs.guard[0, 0] == 0.0:  # no guard: like run_trials, a loaded "stopped" flag means nothing
            stopped[:] = False
    if keep_full:
        xs = np.empty((B, trials, n + 1, 2))
        us, ufs, ubs = (np.empty((B, trials, n)) for _ in range(3))
        e_last, ub_last = np.empty((B, n + 1, 2)), np.empty((B, n))
    else:
        xs = np.empty((1, 1, 1, 2))  # not written (keep_full False)
        us = ufs = ubs = np.empty((1, 1, 1))
        e_last, ub_last = np.empty((0, 0, 2)), np.empty((0, 0))
    mse, tmse, maxe = (np.empty((B, trials, 2)) for _ in range(3))
    stop_out = np.zeros((B, trials), dtype=np.bool_)
    first_out = np.full((B, trials), -1, dtype=np.int64)
    bnd = _c(np.array([[-np.inf, np.inf], [-np.inf, np.inf]]) if state_bounds is None else state_bounds)
    kernel = _run_many if parallel and B > 1 else _run_serial
    kernel(
        runs.method, runs.substeps, runs.dt, _c(y_d), runs.x_nom, _c(x0e), _c(noise), _c(draw_idx, np.int64),
        runs.td_tab, runs.td_idx, runs.w_add, runs.w_idx, runs.plant, runs.L_tab, runs.lam_tab, runs.gain_idx,
        runs.fb_kind, runs.fb, runs.guard, u_f, best_u_f, best_score, last_score, growth, stopped, keep_full, xs, us,
        ufs, ubs, stop_out, mse, tmse, maxe, bnd, first_out, e_last, ub_last,
    )  # fmt: skip
    return _Outputs(u_f, best_u_f, best_score, last_score, growth, stopped, stop_out, xs, us, ufs, ubs, mse, tmse,
                    maxe, e_last, ub_last, first_out)  # fmt: skip


# =============================================================================================
# One run: the signature and result of run_trials
# =============================================================================================
def run_trials_fast(
    system: RobotPlant,
    controller: CILC,
    reference: Reference,
    trials: int,
    *,
    x0: Any = None,
    x0_bound: Any = 0.0,
    noise_bound: Any = 0.0,
    disturbance: Any = None,
    seed: int = 0,
    memory: LearningMemory | None = None,
    initial_error: bool = True,
    noise: bool = True,
    disturb: bool = True,
    state_bounds: Any = None,
) -> TrialResults:
    """:func:`tractionlab.run_trials`, compiled: the same arguments, draws and result.

    Parameters are those of :func:`tractionlab.run_trials` (see there); ``x0`` must be a single
    initial state ``(2,)`` (for many runs use :func:`run_batch`).

    Returns
    -------
    TrialResults
        Equal to ``run_trials(...)`` on the same inputs to rounding (the tests check 1e-12).

    Raises
    ------
    NotCoveredError
        For a plant, controller or feedback the fast core does not cover (fall back to
        :func:`tractionlab.run_trials`).
    """
    trials = v.integer("trials", trials, minimum=1)
    spec = _plant_spec(system)
    _check_reference(reference, spec)
    n, p, m, r = reference.n_steps, 2, 2, 1
    ctrl = _controller_spec(controller, n, m, r)
    x_nom = reference.states(system.C)[0] if x0 is None else v.last_axis("x0", x0, p)
    if x_nom.shape != (p,):
        raise _not_covered("x0", x_nom, "a single initial state (2,); use run_batch for many runs")
    if memory is None:
        memory = controller.init_memory(n, m, r)
    elif not isinstance(memory, LearningMemory):
        raise ValidationError("memory", memory, "a tractionlab.LearningMemory or None")
    if memory.batch_shape != () or memory.u_f.shape != (n, r) or memory.e_prev.shape[-1] != m:
        raise ValidationError("memory", memory.u_f.shape, f"a memory for one run of N = {n}, r = {r}, m = {m}")
    w = _additive(disturbance, n) if disturb else None
    bounds = _state_bounds(state_bounds)
    start = memory.trial
    draws = trial_draws(seed, trials, p, m, n, x0_bound, noise_bound, start=start)
    x0e = draws.x0_error if initial_error else np.zeros_like(draws.x0_error)
    vnoise = draws.noise if noise else np.zeros_like(draws.noise)

    runs = _Runs.build(
        spec=spec, controllers=[ctrl], gain_idx=np.zeros(1, dtype=np.int64), plants=[spec],
        plant_idx=np.zeros(1, dtype=np.int64), x_nom=x_nom[None], n=n, w=w,
    )  # fmt: skip
    out = _simulate(
        runs, reference.y_d, x0e[None], vnoise[None], np.zeros(1, dtype=np.int64), trials, keep_full=True,
        memory=memory, state_bounds=bounds,
    )  # fmt: skip
    xs, us, ufs, ubs, stop_out = out.xs, out.us, out.ufs, out.ubs, out.stop_out
    u_f, best_u_f, best_score, last_score, growth, stopped = (
        out.u_f, out.best_u_f, out.best_score, out.last_score, out.growth, out.stopped
    )  # fmt: skip
    e_last, ub_last = out.e_last, out.ub_last
    if ctrl.guard[0] == 0.0:
        new_memory = LearningMemory(u_f=u_f[0][:, None], e_prev=e_last[0], u_b_prev=ub_last[0][:, None],
                                    trial=memory.trial + trials)  # fmt: skip
    else:
        new_memory = LearningMemory(
            u_f=u_f[0][:, None], e_prev=e_last[0], u_b_prev=ub_last[0][:, None], trial=memory.trial + trials,
            best_u_f=best_u_f[0][:, None], best_score=np.array(best_score[0]), last_score=np.array(last_score[0]),
            growth=np.array(growth[0]), stopped=np.array(stopped[0]),
        )  # fmt: skip
    x_out = xs[0]
    # C = I_2 (RobotPlant): X @ C.T is X itself, exactly (x * 1 + y * 0 == x for finite numbers)
    y_true = x_out.copy()
    y = y_true + vnoise
    errors = reference.y_d - y
    tracking = reference.y_d - y_true
    mse = out.mse[0]  # the kernel's sums, in numpy's order (np.mean over the sample axis)
    return TrialResults(
        t=reference.t.copy(),
        x=x_out,
        y=y,
        errors=errors,
        tracking_errors=tracking,
        u=us[0][..., None],
        u_f=ufs[0][..., None],
        u_b=ubs[0][..., None],
        mse=mse,
        rms=np.sqrt(mse),
        max_error=out.maxe[0],
        tracking_mse=out.tmse[0],
        learning_stopped=stop_out[0],
        bounds_exceeded=out.first_out[0] >= 0,
        first_violation=out.first_out[0],
        memory=new_memory,
        draws=draws,
        x0=x_nom,
        parameters={
            "seed": seed,
            "trials": trials,
            "first_trial": start,
            "x0_bound": np.broadcast_to(np.asarray(x0_bound, dtype=float), (p,)).tolist(),
            "noise_bound": np.broadcast_to(np.asarray(noise_bound, dtype=float), (m,)).tolist(),
            "initial_error": initial_error,
            "noise": noise,
            "disturb": disturb and w is not None,
            "dt": reference.dt,
            "n_steps": n,
            "state_bounds": None if bounds is None else bounds.tolist(),
        },
    )


# =============================================================================================
# Many runs
# =============================================================================================
@dataclass(frozen=True, eq=False)
class BatchResult:
    """Per-trial summaries (and, with ``keep="full"``, the trajectories) of a batch of runs.

    ``B`` is the number of runs, ``T`` the trials per run, ``N`` the steps per trial.

    Attributes
    ----------
    mse : numpy.ndarray
        Mean square of the errors ``e = y_d - y`` over ``k = 0..N`` per output (what
        :attr:`TrialResults.mse` holds), ``(B, T, 2)``.
    tracking_mse : numpy.ndarray
        Mean square of ``y_d - C X`` (without the noise), ``(B, T, 2)``.
    max_error : numpy.ndarray
        ``max_k |e|`` per output, ``(B, T, 2)``.
    learning_stopped : numpy.ndarray
        True after a trial where the learning guard had stopped learning, ``(B, T)``.
    bounds_exceeded : numpy.ndarray
        True for a trial whose states left ``state_bounds`` (all False without), ``(B, T)``.
    first_violation : numpy.ndarray
        First sample ``k`` at which they did, -1 where they did not, ``(B, T)``.
    x : numpy.ndarray or None
        States ``(B, T, N + 1, 2)`` with ``keep="full"``, else None.
    u, u_f, u_b : numpy.ndarray or None
        Input, feedforward, feedback ``(B, T, N, 1)`` with ``keep="full"``, else None.
    seeds : numpy.ndarray
        The seed of each run, ``(B,)``.
    wall_time : float
        Wall time of the simulation, s (packing, draws and kernel).
    peak_memory : int
        Peak of the memory traced by :mod:`tracemalloc` during the call, bytes (numpy arrays:
        draws, tables, outputs), if ``trace_memory``; else -1.
    max_rss : int
        The process's peak resident set size after the call (``resource.getrusage``), bytes.
    parameters : dict
        Trials, steps, chunk size, ``keep``, bounds.
    """

    mse: np.ndarray
    tracking_mse: np.ndarray
    max_error: np.ndarray
    learning_stopped: np.ndarray
    bounds_exceeded: np.ndarray
    first_violation: np.ndarray
    x: np.ndarray | None
    u: np.ndarray | None
    u_f: np.ndarray | None
    u_b: np.ndarray | None
    seeds: np.ndarray
    wall_time: float
    peak_memory: int
    max_rss: int
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def size(self) -> int:
        """Number of runs ``B``."""
        return self.mse.shape[0]

    def mse_reduction(self, output: int = 0) -> np.ndarray:
        """``mse[first trial] / mse[last trial]`` of one output per run, ``(B,)``."""
        return self.mse[:, 0, output] / self.mse[:, -1, output]


def _as_list(name: str, value: Any, kind: type | tuple[type, ...]) -> list[Any]:
    if isinstance(value, kind):
        return [value]
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ValidationError(name, value, "one object or a sequence of them (one per run)")
    if len(value) == 0:
        raise ValidationError(name, value, "at least one")
    return list(value)


def _unique(objs: list[Any], make: Any) -> tuple[list[Any], np.ndarray]:
    """Pack each distinct object once (by identity); the index of each run's pack."""
    ids: dict[int, int] = {}
    packs: list[Any] = []
    idx = np.empty(len(objs), dtype=np.int64)
    for i, o in enumerate(objs):
        if id(o) not in ids:
            ids[id(o)] = len(packs)
            packs.append(make(i, o))
        idx[i] = ids[id(o)]
    return packs, idx


def _max_rss() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def run_batch(
    systems: RobotPlant | Sequence[RobotPlant],
    controllers: CILC | Sequence[CILC],
    reference: Reference,
    trials: int,
    *,
    seeds: int | Sequence[int] = 0,
    x0: Any = None,
    x0_bound: Any = 0.0,
    noise_bound: Any = 0.0,
    disturbance: Any = None,
    initial_error: bool = True,
    noise: bool = True,
    keep: Literal["summary", "full"] = "summary",
    chunk: int = 32,
    trace_memory: bool = False,
    state_bounds: Any = None,
) -> BatchResult:
    """Many independent runs at once (gains, patients, seeds), over all CPU cores.

    Run ``b`` is ``run_trials(systems[b], controllers[b], reference, trials, seed=seeds[b], ...)``:
    the same draws, the same numbers (to rounding). A single plant, controller or seed is used
    for every run; the number of runs ``B`` is the longest sequence given.

    Parameters
    ----------
    systems : RobotPlant or sequence of RobotPlant
        The simulated plants (patients, disturbances); one integrator, ``substeps`` and ``dt``
        for the whole batch.
    controllers : CILC or sequence of CILC
        The controllers (gains); eq. (17) with LinearFeedback (eq. 50), PID or no feedback.
    reference : Reference
        ``y_d (N + 1, 2)``.
    trials : int
        Trials per run.
    seeds : int or sequence of int
        The seed of each run (:func:`tractionlab.trial_draws`).
    x0 : array_like, optional
        Nominal initial states ``(2,)`` or ``(B, 2)``; default ``y_d(0)``.
    x0_bound, noise_bound : float or array_like
        ``b_x0``, ``b_v`` as in :func:`tractionlab.run_trials` (the same for every run).
    disturbance : array_like or callable, optional
        Additive ``w(k)`` ``(N, 2)``, the same in every run and trial.
    initial_error, noise : bool
        Switch the initial-state error or the output noise off (as in ``run_trials``).
    keep : {"summary", "full"}
        ``"summary"``: only the per-trial summaries, memory ``O(chunk)`` whatever ``B``;
        ``"full"``: also the trajectories, ``B * T * (N + 1) * 5 * 8`` bytes.
    chunk : int
        Runs simulated per kernel call; the random draws of two chunks are held at a time (the
        next chunk's are drawn on a second thread while the kernel runs), ``2 * chunk * T *
        (N + 1) * 16`` bytes.
    trace_memory : bool
        Measure the peak of numpy's allocations with :mod:`tracemalloc` (slightly slower).
    state_bounds : array_like, optional
        ``(2, 2)`` low and high per state (inf for none), as in :func:`tractionlab.run_trials`:
        trials whose states leave them are flagged (nothing is enforced).

    Returns
    -------
    BatchResult

    Raises
    ------
    NotCoveredError
        For a plant or controller the fast core does not cover.
    """
    t_start = time.perf_counter()
    trials = v.integer("trials", trials, minimum=1)
    chunk = v.integer("chunk", chunk, minimum=1)
    if keep not in ("summary", "full"):
        raise ValidationError("keep", keep, '"summary" or "full"')
    sys_list = _as_list("systems", systems, RobotPlant)
    ctrl_list = _as_list("controllers", controllers, CILC)
    seed_list = [seeds] if isinstance(seeds, int | np.integer) else _as_list("seeds", seeds, (int, np.integer))
    seed_arr = np.array([v.integer(f"seeds[{i}]", s, minimum=0) for i, s in enumerate(seed_list)], dtype=np.int64)
    B = max(len(sys_list), len(ctrl_list), len(seed_arr))
    for name, seq in (("systems", sys_list), ("controllers", ctrl_list), ("seeds", seed_arr)):
        if len(seq) not in (1, B):
            raise ValidationError(name, f"{len(seq)} items", f"1 or {B} items (one per run)")
    sys_list = sys_list * B if len(sys_list) == 1 else sys_list
    ctrl_list = ctrl_list * B if len(ctrl_list) == 1 else ctrl_list
    seed_arr = np.broadcast_to(seed_arr, (B,)).copy()

    if trace_memory:
        was_tracing = tracemalloc.is_tracing()
        if not was_tracing:
            tracemalloc.start()
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
    try:
        first = _plant_spec(sys_list[0])
        _check_reference(reference, first)
        n = reference.n_steps
        plants, plant_idx = _unique(sys_list, lambda i, s: _plant_spec(s))
        ctrls, gain_idx = _unique(ctrl_list, lambda i, c: _controller_spec(c, n, 2, 1))
        if x0 is None:
            x_nom = np.broadcast_to(reference.states(np.eye(2))[0], (B, 2))
        else:
            x_nom = v.last_axis("x0", x0, 2)
            if x_nom.shape not in ((2,), (B, 2)):
                raise ValidationError("x0", x_nom, f"an initial state (2,) or one per run ({B}, 2)")
            x_nom = np.broadcast_to(x_nom, (B, 2))
        w = _additive(disturbance, n)
        bounds = _state_bounds(state_bounds)
        runs = _Runs.build(spec=first, controllers=ctrls, gain_idx=gain_idx, plants=plants, plant_idx=plant_idx,
                           x_nom=x_nom, n=n, w=w)  # fmt: skip
        full = keep == "full"
        shape3 = (B, trials, 2)
        mse, tmse, maxe = (np.empty(shape3) for _ in range(3))
        stop_all = np.zeros((B, trials), dtype=bool)
        first_all = np.full((B, trials), -1, dtype=np.int64)
        xs = np.empty((B, trials, n + 1, 2)) if full else None
        us = ufs = ubs = None
        if full:
            us, ufs, ubs = (np.empty((B, trials, n, 1)) for _ in range(3))

        def draws(lo: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            idx = np.arange(lo, min(B, lo + chunk))
            uniq, inverse = np.unique(seed_arr[idx], return_inverse=True)
            x0e = np.empty((len(uniq), trials, 2))
            vn = np.empty((len(uniq), trials, n + 1, 2))
            for q, s in enumerate(uniq):
                d = trial_draws(int(s), trials, 2, 2, n, x0_bound, noise_bound)
                x0e[q] = d.x0_error if initial_error else 0.0
                vn[q] = d.noise if noise else 0.0
            return idx, inverse.astype(np.int64), x0e, vn

        # the next chunk's draws are made on a second thread while the kernel (nogil) runs this one
        starts = list(range(0, B, chunk))
        with ThreadPoolExecutor(max_workers=1) as pool:
            pending = pool.submit(draws, starts[0])
            for c in range(len(starts)):
                idx, inverse, x0e, vn = pending.result()
                if c + 1 < len(starts):
                    pending = pool.submit(draws, starts[c + 1])
                out = _simulate(runs.take(idx), reference.y_d, x0e, vn, inverse, trials, keep_full=full,
                                state_bounds=bounds)  # fmt: skip
                stop_all[idx] = out.stop_out
                first_all[idx] = out.first_out
                mse[idx], tmse[idx], maxe[idx] = out.mse, out.tmse, out.maxe
                if full:
                    xs[idx] = out.xs
                    us[idx] = out.us[..., None]
                    ufs[idx] = out.ufs[..., None]
                    ubs[idx] = out.ubs[..., None]
                del out, x0e, vn
        peak = -1
        if trace_memory:
            peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        if trace_memory and not was_tracing:
            tracemalloc.stop()
    return BatchResult(
        mse=mse, tracking_mse=tmse, max_error=maxe, learning_stopped=stop_all, bounds_exceeded=first_all >= 0,
        first_violation=first_all, x=xs, u=us, u_f=ufs, u_b=ubs,
        seeds=seed_arr, wall_time=time.perf_counter() - t_start, peak_memory=int(peak), max_rss=_max_rss(),
        parameters={"trials": trials, "n_steps": n, "runs": B, "chunk": chunk, "keep": keep,
                    "x0_bound": np.broadcast_to(np.asarray(x0_bound, dtype=float), (2,)).tolist(),
                    "noise_bound": np.broadcast_to(np.asarray(noise_bound, dtype=float), (2,)).tolist(),
                    "initial_error": initial_error, "noise": noise, "threads": _threads(),
                    "state_bounds": None if bounds is None else bounds.tolist()},
    )  # fmt: skip


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


# =============================================================================================
# One controller step (a real-time loop)
# =============================================================================================
@njit(cache=True)
def _control_step(kind, fb, u_f_k, e0, e1, z):  # pragma: no cover - compiled
    """``u(k) = u_f(k) + u_b(k)`` and ``Z(k+1)`` (the kernel's feedback, one sample)."""
    z_next = z.copy()
    if kind == 1:
        u_b = z[0] + (e0 * fb[0] + e1 * fb[1])
        z_next[0] = e0 * fb[2] + e1 * fb[3]
    elif kind == 2:
        raw = (e0 * fb[0] + e1 * fb[1]) + z[0] + ((e0 - z[1]) * fb[4] + (e1 - z[2]) * fb[5]) / fb[6]
        umax = fb[7]
        u_b = min(max(raw, -umax), umax)
        d_int = fb[6] * (e0 * fb[2] + e1 * fb[3])
        if not ((raw > umax and d_int > 0.0) or (raw < -umax and d_int < 0.0)):
            z_next[0] = z[0] + d_int
        z_next[1] = e0
        z_next[2] = e1
    else:
        u_b = 0.0
    return u_f_k + u_b, u_b, z_next


@dataclass(frozen=True)
class FastStep:
    """One compiled controller step: ``u(k)``, its parts and the next feedback state.

    Attributes
    ----------
    u, u_f, u_b : float
        Input ``u(k) = u_f(k) + u_b(k)`` (eq. 17), N m.
    z : numpy.ndarray
        The feedback state ``Z(k+1)`` (eq. 18), ``(3,)``.
    """

    u: float
    u_f: float
    u_b: float
    z: np.ndarray


@dataclass(frozen=True, eq=False)
class FastStepper:
    """The compiled step of a :class:`tractionlab.CILC` for the robot (r = 1, m = 2).

    Explicit state: :meth:`start` gives ``Z(0) = 0``; :meth:`step` takes the feedforward of the
    coming sample ``u_f(k)`` (from a :class:`LearningMemory`), the current error ``e(k)`` and
    ``Z(k)`` and returns a :class:`FastStep`. Learning between trials is
    :meth:`tractionlab.CILC.learn`, unchanged. Build it with :func:`fast_stepper`.
    """

    kind: int
    fb: np.ndarray

    def start(self) -> np.ndarray:
        """``Z(0) = 0``, ``(3,)``."""
        return np.zeros(3)

    def step(self, u_f_k: float, e_k: Any, z: np.ndarray) -> FastStep:
        """``u(k)`` from ``u_f(k)``, ``e(k) = (e1, e2)`` and ``Z(k)``."""
        u, u_b, z_next = _control_step(self.kind, self.fb, float(u_f_k), float(e_k[0]), float(e_k[1]), z)
        return FastStep(u=u, u_f=float(u_f_k), u_b=u_b, z=z_next)


def fast_stepper(controller: CILC) -> FastStepper:
    """A :class:`FastStepper` for ``controller`` (raises :class:`NotCoveredError` if not covered)."""
    spec = _controller_spec(controller, 1, 2, 1)
    stepper = FastStepper(kind=spec.kind, fb=spec.fb.copy())
    stepper.step(0.0, (0.0, 0.0), stepper.start())  # compile (or load from the cache) now, not in the loop
    return stepper


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel; returns the seconds it took.

    The first call in a fresh environment compiles (tens of seconds on a small machine) and
    writes the cache; later processes load it in well under a second.
    """
    import warnings

    from tractionlab.model.dynamics import Disturbance, LegPlant
    from tractionlab.model.robot import AnthropometryWarning, Robot
    from tractionlab.model.systems import sine_reference

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        robot = Robot.paper()
    plant = RobotPlant(LegPlant(robot, alpha=0.5, disturbance=Disturbance(viscous=0.1)), method="euler")
    ref = sine_reference(n_steps=4)
    run_trials_fast(plant, CILC.paper(), ref, 1)
    run_batch(plant, CILC.paper(), ref, 1, seeds=list(range(5)))  # the parallel kernel (four and one)
    fast_stepper(CILC.paper())
    return time.perf_counter() - t0
