"""Convergence analysis of a CILC before a trial runs: eq. (19) and the lifted trial-to-trial map.

Two analyses, both of the *model* (a :class:`tractionlab.DiscreteSystem`), not of the plant:

1. **Eq. (19)**: ``rho(k) = ||I - L(k) C B(X, k)||_2`` along the reference ``X_d(k)`` and its
   maximum over a band of states around it. For the robot ``rho = |1 - l2 dt / I|``
   (eq. 49: 0.907 with the paper's numbers once the gain has ramped in). It is the paper's
   sufficient condition (together with the alpha-norm argument of eq. 37-43).

2. **Lifted map** of the model linearised along the reference (NOTES.md). With ``e`` the
   errors ``e(1..N)`` and ``u_f`` the feedforward ``u_f(0..N-1)`` of one trial (lifted vectors),
   ``G`` the lifted plant, ``K`` the lifted feedback and ``L``, ``Lambda`` the block-diagonal
   learning gains, one trial maps

   * the error increments by ``T_e = I - (I + G K)^-1 G (L + Lambda K)``  (``N m`` square), and
   * the feedforward increments by ``T_u = I - (L + Lambda K) (I + G K)^-1 G``  (``N r`` square).

   ``T_e`` and ``T_u`` have the same nonzero spectrum: ``T_e`` only adds ``N (m - r)`` unit
   eigenvalues in output directions the input cannot reach and the error increments never
   visit (``Delta e = -(I + G K)^-1 G Delta u_f``). **This module analyses ``T_u``**: for the
   robot it is 6000 x 6000 (288 MB), a quarter of ``T_e`` (12000 x 12000, 1.1 GB), and it is what
   eq. (17) iterates. Both are block lower triangular (causality), so

   * the spectral radius is exact and cheap on the whole trial: ``max_k rho_spec(I - L(k) C B_k)``
     (the diagonal blocks; neither the feedback nor ``lam`` changes it);
   * the 2-norm over the whole trial is exact without forming ``T_u``: ``T_u`` is the map of a
     linear time-varying system (the closed loop driven by the feedforward change), and
     ``||T_u|| < gamma`` exactly when the finite-horizon bounded-real Riccati recursion stays
     positive; bisection on ``gamma`` (a compiled ``O(N n^3)`` kernel per test);
   * the transient growth ``max_{j <= J} ||T_u^j||_2`` is computed exactly for
     the principal blocks of ``T_u`` on ``windows`` windows of ``window`` samples each (default
     two windows of 400 samples = 2 s: at the start and at the end of the trial), by dense
     powers and a symmetric eigenvalue solver. Because ``T_u`` is lower
     triangular, the block of ``T_u^j`` on a window of consecutive samples *is* the j-th power
     of the block of ``T_u`` (every path from a sample to a later one stays between them): each
     window is an exact sub-dynamics, and the values over the whole trial can only be larger
     (a lower bound; pass ``window=N`` for the whole trial, at ``O(J (N r)^3)`` cost). Lanczos
     (``svds``) on the full 6000 x 6000 map was tried and is far too slow here: the singular
     values cluster at 1.

   Each block is built by simulating the linearised closed loop from rest at the window's first
   sample with all unit feedforward impulses of the window at once (``O(n^2 p)`` operations).

   Samples where the learning gains are exactly zero (``L(k) = 0`` and ``lam(k) = 0``, e.g.
   ``k = 0`` for the paper's ramped gains) never change ``u_f(k)``: the increments live in the
   other samples, and the analysis is restricted to them (reported as ``unlearned``).

Verdicts (plain language, :attr:`ConvergenceReport.verdict`):

* ``"converges monotonically"`` -- spectral radius < 1 and ``||T_u||_2 <= 1``: the feedforward
  error never grows from one trial to the next (in the 2-norm). This is a statement about
  ``u_f``; the tracking error ``T_e`` (error space, NOTES.md) can still rise in some trial.
* ``"converges but may first grow by a factor F or more"`` -- spectral radius < 1,
  ``||T_u||_2 > 1``: ``F = max_j ||T_u^j||_2`` over the trials analysed, computed exactly on
  windows, hence a lower bound of the whole trial's growth (which is at most ``||T_u||_2^J``).
* ``"does not converge"`` -- spectral radius >= 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import scipy.linalg as sla

from tractionlab.control.ilc import CILC, FeedbackLinearization
from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.systems import DiscreteSystem, LinearizedSystem, Reference, linearize

__all__ = [
    "ConvergenceOutcome",
    "ConvergenceReport",
    "LiftedMaps",
    "analyze_convergence",
    "convergence_verdict",
    "lifted_maps",
    "lifted_norm",
]


@dataclass(frozen=True, eq=False)
class LiftedMaps:
    """The lifted trial-to-trial maps of a CILC on a linearised model (first ``n`` samples).

    Attributes
    ----------
    T_u : numpy.ndarray
        Feedforward map ``u_f,i+1 - u_f,i = T_u (u_f,i - u_f,i-1)``, ``(n r, n r)``; index
        ``k r + a`` is input ``a`` at sample ``k``.
    R_e : numpy.ndarray or None
        Closed-loop response of the errors ``e(1..n)`` to ``u_f(0..n-1)``, ``(n m, n r)``
        (``= -(I + G K)^-1 G``); index ``(k - 1) m + b`` is output ``b`` at sample ``k``.
    R_b : numpy.ndarray or None
        Response of the feedback ``u_b(0..n-1)`` to ``u_f``, ``(n r, n r)``.
    K : numpy.ndarray or None
        Lifted feedback ``u_b(0..n-1)`` from ``e(1..n)``, ``(n r, n m)`` (strictly lower).
    T_e : numpy.ndarray or None
        Error map ``e_i+1 - e_i = T_e (e_i - e_i-1)`` on ``e(1..n)``, ``(n m, n m)``.
    learned : numpy.ndarray
        Mask of the samples whose feedforward is learned, ``(n,)``.
    """

    T_u: np.ndarray
    R_e: np.ndarray | None
    R_b: np.ndarray | None
    K: np.ndarray | None
    T_e: np.ndarray | None
    learned: np.ndarray


class ConvergenceOutcome(StrEnum):
    """What :func:`analyze_convergence` concludes (:attr:`ConvergenceReport.code`)."""

    #: Spectral radius < 1 and ``||T_u||_2 <= 1``: the feedforward error never grows.
    MONOTONIC = "monotonic"
    #: Spectral radius < 1 but ``||T_u||_2 > 1``: it converges after a transient growth.
    TRANSIENT = "transient"
    #: Spectral radius >= 1.
    DIVERGES = "diverges"
    #: All learning gains are zero: every trial repeats the first.
    NO_LEARNING = "no_learning"

    @property
    def converges(self) -> bool:
        """True for :attr:`MONOTONIC` and :attr:`TRANSIENT`."""
        return self in (ConvergenceOutcome.MONOTONIC, ConvergenceOutcome.TRANSIENT)


@dataclass(frozen=True, eq=False)
class ConvergenceReport:
    """What :func:`analyze_convergence` found: the numbers and the outcome.

    The plain-language verdict is built from them (:attr:`verdict`, :func:`convergence_verdict`).

    Attributes
    ----------
    rho : numpy.ndarray
        Eq. (19) along the reference, ``||I - L(k) C B(X_d(k), k)||_2``, ``(N,)``.
    rho_max : float
        ``max_k rho(k)`` over the learned samples (NaN when no sample learns).
    rho_band_max : float
        The maximum of ``rho`` over the band of states around the reference (= ``rho_max``
        without a band).
    condition_19 : bool
        ``rho_band_max < 1``.
    spectral_radius : float
        Of the lifted map ``T_u`` (learned samples), exact.
    norm_2 : float
        ``||T_u||_2`` over the whole trial: the dense value when one window covers the trial,
        otherwise from the bounded-real Riccati recursion and bisection, at most 1e-9 (relative)
        above the true value (``inf`` beyond 1e15).
    growth : numpy.ndarray
        ``||T_u^j||_2`` for ``j = 1..trials``: the maximum over the windows (lower bounds), except
        ``growth[0]``, the whole trial's ``||T_u||_2``.
    transient_growth : float
        ``max(1, max_j growth[j])``: the factor by which the feedforward error may first grow.
    code : ConvergenceOutcome
        ``"monotonic"``, ``"transient"``, ``"diverges"``, or ``"no_learning"`` (all gains zero);
        a :class:`enum.StrEnum`, so it compares equal to these strings.
    unlearned : numpy.ndarray
        Samples ``k`` whose feedforward is never changed (zero gains).
    horizon : int
        Samples analysed for ``spectral_radius`` (``N``, the whole trial).
    window : int
        Samples per window for ``norm_2`` and ``growth`` (maxima over the windows).
    window_starts : numpy.ndarray
        First sample of each window.
    dt : float
        Sample time of the reference, s (the windows last ``window dt``).
    """

    rho: np.ndarray
    rho_max: float
    rho_band_max: float
    condition_19: bool
    spectral_radius: float
    norm_2: float
    growth: np.ndarray
    transient_growth: float
    code: ConvergenceOutcome
    unlearned: np.ndarray
    horizon: int
    window: int
    window_starts: np.ndarray
    dt: float

    @property
    def converges(self) -> bool:
        """True when the lifted map converges (monotonically or after a transient)."""
        return self.code.converges

    @property
    def learned(self) -> np.ndarray:
        """Mask of the samples whose feedforward is learned, ``(N,)``."""
        mask = np.ones(self.horizon, dtype=bool)
        mask[self.unlearned] = False
        return mask

    @property
    def verdict(self) -> str:
        """Plain-language verdict with the numbers (see the module docstring)."""
        return convergence_verdict(self)

    def __str__(self) -> str:
        return self.verdict


def _learned(L: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Mask of the samples where ``L(k)`` or ``lam(k)`` is nonzero, ``(N,)``."""
    return ~((np.abs(L).sum(axis=(1, 2)) == 0.0) & (np.abs(lam).sum(axis=(1, 2)) == 0.0))


def _check(controller: Any) -> CILC:
    if not isinstance(controller, CILC):
        raise ValidationError("controller", controller, "a tractionlab.CILC (the law of eq. 17 with a feedback (18))")
    return controller


def _window(N: int, horizon: int | None, start: int, error_map: bool) -> tuple[int, int]:
    """The validated first sample and length of a window of a trial of ``N`` samples."""
    start = v.integer("start", start, minimum=0)
    if start >= N:
        raise ValidationError("start", start, f"a first sample < N = {N}")
    n = N - start if horizon is None else v.integer("horizon", horizon, minimum=1)
    if start + n > N:
        raise ValidationError("horizon", n, f"at most N - start = {N - start} samples")
    if error_map and start != 0:
        raise ValidationError("start", start, "0 when the error map is requested")
    return start, n


def _feedforward_maps(
    lin: LinearizedSystem, gains: tuple[np.ndarray, np.ndarray], fb: FeedbackLinearization, start: int, *,
    responses: bool, error_response: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:  # fmt: skip
    """``T_u`` (and ``R_e``, ``R_b`` when asked) of the window from ``start`` (``n`` = the gains' length).

    Simulates the linearised closed loop from rest with all unit feedforward impulses of the
    window at once (one column per impulse).
    """
    L, lam = gains
    n, r, m = L.shape
    nc, C = n * r, lin.C
    dx = np.zeros((nc, lin.B.shape[1]))
    z = np.zeros((nc, fb.P.shape[0]))
    T_u = np.zeros((nc, nc))
    R_e = np.zeros((n * m, nc)) if (responses or error_response) else None
    R_b = np.zeros((nc, nc)) if responses else None
    eye_r = np.eye(r)
    for k in range(n):
        e_k = -dx @ C.T
        ub = z @ fb.R.T + e_k @ fb.S.T
        z = z @ fb.P.T + e_k @ fb.Q.T
        u = ub.copy()
        u[k * r : (k + 1) * r, :] += eye_r
        dx = dx @ lin.A[start + k].T + u @ lin.B[start + k].T
        e_next = -dx @ C.T
        rows = slice(k * r, (k + 1) * r)
        T_u[rows, :] = L[k] @ e_next.T + lam[k] @ ub.T
        T_u[rows, rows] += eye_r
        if R_e is not None:
            R_e[k * m : (k + 1) * m, :] = e_next.T
        if R_b is not None:
            R_b[rows, :] = ub.T
    return T_u, R_e, R_b


def _error_map(
    R_e: np.ndarray, gains: tuple[np.ndarray, np.ndarray], fb: FeedbackLinearization
) -> tuple[np.ndarray, np.ndarray]:
    """The lifted feedback ``K`` and the error map ``T_e = I + R_e (L + Lambda K)`` from sample 0."""
    L, lam = gains
    n, r, m = L.shape
    nc = n * r
    K = np.zeros((nc, n * m))
    ze = np.zeros((n * m, fb.P.shape[0]))
    for k in range(n):
        # columns: unit error at sample j = 1..n (index (j-1) m + b); e(k) is column block k-1
        e_k = np.zeros((n * m, m))
        if k >= 1:
            e_k[(k - 1) * m : k * m, :] = np.eye(m)
        ub = ze @ fb.R.T + e_k @ fb.S.T
        ze = ze @ fb.P.T + e_k @ fb.Q.T
        K[k * r : (k + 1) * r, :] = ub.T
    L_blk = np.zeros((nc, n * m))
    lam_blk = np.zeros((nc, nc))
    for k in range(n):
        L_blk[k * r : (k + 1) * r, k * m : (k + 1) * m] = L[k]
        lam_blk[k * r : (k + 1) * r, k * r : (k + 1) * r] = lam[k]
    return K, np.eye(n * m) + R_e @ (L_blk + lam_blk @ K)


def lifted_maps(
    lin: LinearizedSystem,
    controller: CILC,
    horizon: int | None = None,
    *,
    start: int = 0,
    responses: bool = False,
    error_map: bool = False,
) -> LiftedMaps:
    """The lifted maps of ``controller`` on the linearised model ``lin`` on samples ``start .. start + horizon - 1``.

    With ``start > 0`` the maps are the principal blocks of the whole trial's maps on that window
    (the loop starts from rest at ``start``); ``T_u``'s block is an exact sub-dynamics (lower
    triangular). Indices below are relative to ``start``.

    Parameters
    ----------
    lin : LinearizedSystem
        From :func:`tractionlab.model.systems.linearize`.
    controller : CILC
        Gains ``L(k)``, ``lam(k)`` and a feedback (linearised at zero).
    horizon : int, optional
        Samples ``n`` (default all ``N - start``).
    start : int
        First sample of the window.
    responses : bool
        Also return ``R_e`` and ``R_b`` (memory ``n^2 m r``).
    error_map : bool
        Also return ``K`` and the error-space map ``T_e`` (memory ``(n m)^2``; small ``n`` only).

    Returns
    -------
    LiftedMaps
        ``T_u`` (and ``R_e``, ``R_b``, ``K``, ``T_e`` when asked) and the mask of learned samples.
    """
    controller = _check(controller)
    N, _, r = lin.B.shape
    m = lin.C.shape[0]
    start, n = _window(N, horizon, start, error_map)
    L, lam = controller.gains(N, m, r)
    gains = (L[start : start + n], lam[start : start + n])
    fb = controller.feedback.linearization(m, r)
    T_u, R_e, R_b = _feedforward_maps(lin, gains, fb, start, responses=responses, error_response=error_map)
    K = T_e = None
    if error_map:
        assert R_e is not None  # computed for the error map
        K, T_e = _error_map(R_e, gains, fb)
    return LiftedMaps(T_u=T_u, R_e=R_e, R_b=R_b, K=K, T_e=T_e, learned=_learned(*gains))


def _bounded_real(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma2: float) -> bool:
    """Finite-horizon bounded-real test: is the 2-norm of the LTV operator below ``sqrt(gamma2)``?

    ``xi(k+1) = A_k xi + B_k w``, ``y = C_k xi + D_k w``, ``xi(0) = 0``, ``k = 0..N-1``. Backward
    Riccati recursion of ``max sum ||y||^2 - gamma2 ||w||^2`` (dynamic programming): the norm is
    below ``sqrt(gamma2)`` if and only if ``gamma2 I - D^T D - B^T X B > 0`` at every step. A
    compiled kernel of :mod:`tractionlab.control._riccati`: the scalar one for one input (the
    robot's case, quick to compile), the matrix one otherwise.
    """
    from tractionlab.control import _riccati  # numba, imported when the first norm is computed

    kernel = _riccati.bounded_real_scalar if B.shape[2] == 1 else _riccati.bounded_real_matrix
    return bool(kernel(A, B, C, D, gamma2))


def _realization(lin: LinearizedSystem, controller: CILC) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A state-space realisation of the feedforward map ``T_u`` (see :func:`lifted_norm`)."""
    N, p, r = lin.B.shape
    m = lin.C.shape[0]
    L, lam = controller.gains(N, m, r)
    fb = controller.feedback.linearization(m, r)
    nz = fb.P.shape[0]
    C = lin.C
    n = p + nz
    A = np.zeros((N, n, n))
    A[:, :p, :p] = lin.A - np.einsum("kpr,rm,mq->kpq", lin.B, fb.S, C)
    A[:, :p, p:] = np.einsum("kpr,rz->kpz", lin.B, fb.R)
    A[:, p:, :p] = -fb.Q @ C
    A[:, p:, p:] = fb.P
    B = np.zeros((N, n, r))
    B[:, :p, :] = lin.B
    H = np.hstack([-fb.S @ C, fb.R])  # u_b = H xi
    LC = np.einsum("krm,mp->krp", L, C)
    Cy = -np.einsum("krp,kpn->krn", LC, A[:, :p, :]) + np.einsum("krs,sn->krn", lam, H)
    Dy = np.eye(r) - np.einsum("krp,kps->krs", LC, lin.B)
    learned = _learned(L, lam)
    B[~learned] = 0.0  # the feedforward of an unlearned sample never changes: no input, no output
    Cy[~learned] = 0.0
    Dy[~learned] = 0.0
    return (np.ascontiguousarray(A), np.ascontiguousarray(B), np.ascontiguousarray(Cy), np.ascontiguousarray(Dy))


def lifted_norm(lin: LinearizedSystem, controller: CILC, *, lower: float = 0.0, rtol: float = 1e-9) -> float:
    """``||T_u||_2`` over the whole trial (learned samples), without forming ``T_u``.

    ``T_u`` is the input-output map of a linear time-varying system (the closed loop
    ``xi = (dX, Z)`` driven by the feedforward change, its output the next change):
    ``||T_u|| < gamma`` exactly when a backward Riccati recursion (the finite-horizon bounded
    real lemma) stays positive, so bisection on ``gamma`` gives the norm to relative ``rtol`` in
    ``O(N n^3)`` per test (a compiled kernel). Returns ``inf`` if the norm exceeds ``1e15``
    times ``max(lower, 1)`` (an unstable loop over a long trial).

    Parameters
    ----------
    lin : LinearizedSystem
        The model linearised along the reference.
    controller : CILC
        The learning law and its feedback.
    lower : float
        A known lower bound of the norm (e.g. a window's dense norm): the search starts there.
    rtol : float
        Relative tolerance of the bisection.

    Returns
    -------
    float
        An upper estimate of ``||T_u||_2`` within ``rtol`` (dimensionless), or inf.
    """
    A, B, C, D = _realization(lin, controller)
    lo = max(float(lower), 0.0)
    hi = max(lo, 1e-12) * 1.001 + 1e-12
    while not _bounded_real(A, B, C, D, hi * hi):
        lo = hi
        hi *= 2.0
        if hi > 1e15 * max(lower, 1.0):
            return float("inf")
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if _bounded_real(A, B, C, D, mid * mid):
            hi = mid
        else:
            lo = mid
    return hi


def _restrict(T: np.ndarray, learned: np.ndarray, r: int) -> np.ndarray:
    """The block of a lifted map ``T`` on the learned samples (``r`` inputs per sample)."""
    idx = np.flatnonzero(np.repeat(learned, r))
    return T[np.ix_(idx, idx)]


def _norm2(T: np.ndarray) -> float:
    """``||T||_2 = sqrt(lambda_max(T^T T))`` (a symmetric solver: several times faster than an SVD)."""
    if T.size == 0:
        return 0.0
    n = T.shape[1]
    top = sla.eigh(T.T @ T, subset_by_index=[n - 1, n - 1], eigvals_only=True, check_finite=False)[0]
    return float(np.sqrt(max(top, 0.0)))


def _rho(L: np.ndarray, C: np.ndarray, Bk: np.ndarray) -> np.ndarray:
    """Eq. (19), ``||I - L(k) C B_k||_2`` at every sample, for ``B_k`` of shape ``(N, p, r)``."""
    M = np.eye(L.shape[1]) - np.einsum("...rm,mp,...ps->...rs", L, C, Bk)
    return np.linalg.norm(M, ord=2, axis=(-2, -1))


def _rho_band(
    model: DiscreteSystem, lin: LinearizedSystem, L: np.ndarray, rho: np.ndarray, learned: np.ndarray, *,
    band: Any, band_samples: int, seed: int,
) -> float:  # fmt: skip
    """``max rho`` over the corners of the band around ``X_d(k)`` and ``band_samples`` random points.

    The random points are drawn once (``default_rng(seed)``) and used at every sample.
    """
    N, p, r = lin.B.shape
    width = np.broadcast_to(v.finite_array("band", band), (p,))
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * p, indexing="ij")).reshape(p, -1).T
    rng = np.random.default_rng(seed)
    offsets = np.vstack([corners, rng.uniform(-1.0, 1.0, size=(band_samples, p))]) * width
    Xk = lin.X_d[:-1]
    worst = rho.copy()
    for off in offsets:
        if model.vectorized_k:
            Bk = model.input_matrix(Xk + off, np.arange(N))
        else:
            Bk = np.stack([model.input_matrix(Xk[k] + off, k) for k in range(N)])
        worst = np.maximum(worst, _rho(L, model.C, np.asarray(Bk).reshape(N, p, r)))
    return float(np.max(worst[learned])) if np.any(learned) else float("nan")


@dataclass(frozen=True)
class _WindowGrowth:
    """The dense analysis of ``T_u`` on the windows: their first samples, the largest window
    norm, and ``max over the windows of ||T_u^j||_2`` for ``j = 1..trials``."""

    starts: list[int]
    norm: float
    growth: np.ndarray


def _window_growth(lin: LinearizedSystem, controller: CILC, window: int, windows: int, trials: int) -> _WindowGrowth:
    """``||T_u||_2`` and the powers' norms on ``windows`` windows of ``window`` samples, exactly."""
    N, _, r = lin.B.shape
    starts = sorted({round(float(s0)) for s0 in np.linspace(0, N - window, windows)})
    window_norm = 0.0
    growth = np.zeros(trials)
    for k0 in starts:
        maps = lifted_maps(lin, controller, window, start=k0)
        T = _restrict(maps.T_u, maps.learned, r)
        window_norm = max(window_norm, _norm2(T))
        P = np.eye(T.shape[0])
        for j in range(trials):
            P = T @ P
            growth[j] = max(growth[j], _norm2(P))
    return _WindowGrowth(starts=starts, norm=window_norm, growth=growth)


@dataclass(frozen=True)
class _Eq19:
    """Eq. (19) along the reference (``rho``), its maximum there and over the band."""

    rho: np.ndarray
    rho_max: float
    rho_band_max: float


def _condition_19(
    model: DiscreteSystem, lin: LinearizedSystem, L: np.ndarray, learned: np.ndarray, *, band: Any, band_samples: int,
    seed: int,
) -> _Eq19:  # fmt: skip
    """``rho(k)`` along ``X_d``, its maximum over the learned samples, and over the band (if any)."""
    rho = _rho(L, model.C, lin.B)
    rho_max = float(np.max(rho[learned])) if np.any(learned) else float("nan")
    rho_band = rho_max
    if band is not None:
        rho_band = _rho_band(model, lin, L, rho, learned, band=band, band_samples=band_samples, seed=seed)
    return _Eq19(rho=rho, rho_max=rho_max, rho_band_max=rho_band)


@dataclass(frozen=True)
class _Lifted:
    """The numbers of the lifted map ``T_u``: spectral radius, 2-norm, growth, the windows."""

    spectral_radius: float
    norm_2: float
    growth: np.ndarray
    window: int
    window_starts: list[int]


def _lifted_numbers(
    lin: LinearizedSystem, controller: CILC, L: np.ndarray, learned: np.ndarray, *, window: int, windows: int,
    trials: int,
) -> _Lifted:  # fmt: skip
    """Spectral radius (whole trial), 2-norm (whole trial) and growth (windows of ``window``, capped at N)."""
    N, _, r = lin.B.shape
    any_learned = bool(np.any(learned))
    # Spectral radius: T_u is block lower triangular with diagonal blocks I - L(k) C B_k.
    diag = np.eye(r) - np.einsum("krm,mp,kps->krs", L, lin.C, lin.B)
    spectral = float(np.max(np.abs(np.linalg.eigvals(diag[learned])))) if any_learned else 0.0
    nw = min(window, N)
    dense = _window_growth(lin, controller, nw, windows, trials)
    # The whole trial's 2-norm, exactly (it is at least every window's).
    if nw == N:  # one window is the whole trial: its dense norm is exact
        norm2 = dense.norm
    else:  # an upper estimate within 1e-9 (on the safe side for the verdict)
        norm2 = max(dense.norm, lifted_norm(lin, controller, lower=dense.norm)) if any_learned else 0.0
    growth = dense.growth
    growth[0] = max(growth[0], norm2)  # one trial: the whole trial's norm is known exactly
    return _Lifted(spectral_radius=spectral, norm_2=norm2, growth=growth, window=nw, window_starts=dense.starts)


def _outcome(any_learned: bool, spectral: float, norm2: float) -> ConvergenceOutcome:
    """The outcome of the analysis from the spectral radius and the 2-norm of ``T_u``."""
    if not any_learned:
        return ConvergenceOutcome.NO_LEARNING
    if spectral >= 1.0 - 1e-12:
        return ConvergenceOutcome.DIVERGES
    if norm2 <= 1.0 + 1e-12:
        return ConvergenceOutcome.MONOTONIC
    return ConvergenceOutcome.TRANSIENT


def _report(eq19: _Eq19, lifted: _Lifted, learned: np.ndarray, dt: float) -> ConvergenceReport:
    """The report of eq. (19)'s and the lifted map's numbers, with the outcome they give."""
    return ConvergenceReport(
        rho=eq19.rho,
        rho_max=eq19.rho_max,
        rho_band_max=eq19.rho_band_max,
        condition_19=bool(eq19.rho_band_max < 1.0),
        spectral_radius=lifted.spectral_radius,
        norm_2=lifted.norm_2,
        growth=lifted.growth,
        transient_growth=float(max(1.0, np.max(lifted.growth))),
        code=_outcome(bool(np.any(learned)), lifted.spectral_radius, lifted.norm_2),
        unlearned=np.flatnonzero(~learned),
        horizon=learned.size,
        window=lifted.window,
        window_starts=np.array(lifted.window_starts),
        dt=dt,
    )


def analyze_convergence(
    model: DiscreteSystem,
    controller: CILC,
    reference: Reference,
    *,
    band: Any = None,
    band_samples: int = 32,
    trials: int = 10,
    window: int = 400,
    windows: int = 2,
    seed: int = 0,
    X_d: Any = None,
    u_d: Any = None,
) -> ConvergenceReport:
    """Analyse ``controller`` on ``model`` along ``reference`` before running a trial.

    Parameters
    ----------
    model : DiscreteSystem
        The model of the analysis (may differ from the simulated plant).
    controller : CILC
        The learning law (eq. 17) with its feedback (eq. 18).
    reference : Reference
        ``y_d (N + 1, m)``.
    band : float or array_like, optional
        Half-width of the band of states around ``X_d(k)`` (``(p,)`` or a scalar) over which
        eq. (19) is maximised: its corners and ``band_samples`` random points (seeded).
    band_samples : int
        Random points per sample in the band.
    trials : int
        Trials ``J`` over which the transient growth ``max_j ||T_u^j||`` is computed.
    window : int
        Samples per analysis window for the 2-norm and the growth (default 400; capped at ``N``).
    windows : int
        Number of windows, evenly spread from the start to the end of the trial (default 2: the
        first and the last ``window`` samples, where the ramped gains are smallest and largest).
    seed : int
        Seed of the band's random points.
    X_d, u_d : array_like, optional
        The linearisation trajectory (default ``pinv(C) y_d`` and the model's least-squares
        inverse; see :func:`tractionlab.model.systems.linearize`).

    Returns
    -------
    ConvergenceReport
        The numbers and the outcome; its :attr:`~ConvergenceReport.verdict` says them in words.
    """
    if not isinstance(model, DiscreteSystem):
        raise ValidationError("model", model, "a tractionlab.DiscreteSystem (the analysis model)")
    controller = _check(controller)
    trials = v.integer("trials", trials, minimum=1)
    window = v.integer("window", window, minimum=1)
    windows = v.integer("windows", windows, minimum=1)
    band_samples = v.integer("band_samples", band_samples, minimum=0)
    lin = linearize(model, reference, X_d=X_d, u_d=u_d)
    L, lam = controller.gains(lin.B.shape[0], model.m, lin.B.shape[2])
    learned = _learned(L, lam)
    eq19 = _condition_19(model, lin, L, learned, band=band, band_samples=band_samples, seed=seed)
    lifted = _lifted_numbers(lin, controller, L, learned, window=window, windows=windows, trials=trials)
    return _report(eq19, lifted, learned, reference.dt)


# ---------------------------------------------------------------------------------------------
# The verdict in words
# ---------------------------------------------------------------------------------------------
def _eq19(report: ConvergenceReport) -> str:
    """The span of eq. (19)'s rho over the learned samples ("" when none learns)."""
    rho = report.rho[report.learned]
    return f"eq. 19: rho(k) from {np.min(rho):.4g} to {report.rho_max:.4g}" if rho.size else ""


def _no_learning(report: ConvergenceReport) -> str:
    return "does not learn: L(k) and lam(k) are zero at every sample, every trial repeats the first"


def _diverges(report: ConvergenceReport) -> str:
    text = (
        f"does not converge: the lifted trial-to-trial map has spectral radius {report.spectral_radius:.4g} >= 1 "
        f"({_eq19(report)})"
    )
    return text + "; rho < 1 but the map is not contracting" if report.rho_max < 1.0 else text


def _monotonic(report: ConvergenceReport) -> str:
    return (
        f"converges monotonically in the feedforward: spectral radius {report.spectral_radius:.4g}, "
        f"||T_u||_2 = {report.norm_2:.6g} <= 1, so the feedforward's distance to its limit never grows from "
        f"trial to trial (the tracking error is a filtered image of it and need not fall in every trial) "
        f"({_eq19(report)})"
    )


def _transient(report: ConvergenceReport) -> str:
    trials = report.growth.size
    growth = report.transient_growth
    factor = f"{growth:.4g}" if np.isfinite(growth) else "of more than 1e15"
    return (
        f"converges but may first grow by a factor {factor} or more (a lower bound, exact on windows of "
        f"{report.window * report.dt:g} s over {trials} trials; at most ||T||_2^{trials}): spectral radius "
        f"{report.spectral_radius:.4g} < 1 but ||T||_2 = {report.norm_2:.6g} > 1 ({_eq19(report)})"
    )


#: The sentence of each outcome (an explicit mapping: every outcome has one).
_SENTENCES: dict[ConvergenceOutcome, Callable[[ConvergenceReport], str]] = {
    ConvergenceOutcome.NO_LEARNING: _no_learning,
    ConvergenceOutcome.DIVERGES: _diverges,
    ConvergenceOutcome.MONOTONIC: _monotonic,
    ConvergenceOutcome.TRANSIENT: _transient,
}


def convergence_verdict(report: ConvergenceReport) -> str:
    """The plain-language verdict of a :class:`ConvergenceReport`, with its numbers.

    One sentence per :class:`ConvergenceOutcome` (see the module docstring); a converging map
    whose slowest sample contracts by more than 0.999 per trial also says so.

    Parameters
    ----------
    report : ConvergenceReport
        From :func:`analyze_convergence`.

    Returns
    -------
    str
        One line: the outcome in words with the spectral radius, the 2-norm and eq. (19)'s span.
    """
    verdict = _SENTENCES[report.code](report)
    if report.code is not ConvergenceOutcome.DIVERGES and report.spectral_radius > 0.999:
        verdict += (
            "; slowly where the gain is small (the slowest sample contracts by only "
            f"{report.spectral_radius:.5g} per trial)"
        )
    return verdict
