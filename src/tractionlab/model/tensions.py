"""Cable tensions for a torque and a traction demand: the tension distribution of the two cables.

Two cables, one degree of freedom: one degree of redundancy. Every tension vector with
generalised torque ``u`` is ``tau = tau_p + t n`` with ``tau_p = -J u / |J|^2`` (the smallest
such vector) and ``n`` a unit vector of the null space of ``J^T``, oriented so that a larger
``t`` pulls harder along the leg. The limits ``tension_min <= tau_i <= tension_max`` make ``t``
an interval (closed form), and the traction ``F = f_p + slope t`` is affine in ``t``, so the
traction the limits allow with torque ``u`` is an interval too.

:func:`tension_distribution` works on anything that has the robot's Jacobian, its traction
coefficients and its tension limits (:class:`CableGeometry`; a :class:`tractionlab.Robot` is
one); :meth:`tractionlab.Robot.tensions` calls it. Which limit binds where a demand is not met
is a :class:`Binding`: the distribution computes integer codes and decodes them once into an
array of the enum's values (fixed-width strings, so vectorised comparisons stay cheap).

One demand of plain floats (a control loop's sample) takes a scalar path (:func:`_one_demand`):
the same operations on Python floats, in the same order, instead of a dozen tiny arrays; it gives
the array path's numbers to the bit (``tests/test_tensions.py`` compares them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.units import to_deg
from tractionlab.core.validation import InfeasibleError, ValidationError

__all__ = ["Binding", "CableGeometry", "TensionDistribution", "TensionPriority", "tension_distribution"]


class Binding(StrEnum):
    """Which tension limit binds where a demand was not met (:attr:`TensionDistribution.binding`).

    The values are the strings the distribution has always reported: ``""`` where the demand
    is met, ``"cable 1 min"`` ... ``"cable 2 max"`` where it is not.
    """

    NONE = ""
    CABLE_1_MIN = "cable 1 min"
    CABLE_1_MAX = "cable 1 max"
    CABLE_2_MIN = "cable 2 min"
    CABLE_2_MAX = "cable 2 max"

    @property
    def cable(self) -> int | None:
        """The cable (0 or 1) whose limit binds, None for :attr:`NONE`."""
        return None if self is Binding.NONE else int(self.value.split()[1]) - 1

    @property
    def at_max(self) -> bool:
        """True when the binding limit is a cable's maximum tension."""
        return self.value.endswith("max")


#: The members in code order: the code of a binding is its index here.
_BINDINGS = tuple(Binding)
#: The members' values, indexed by code (decodes an integer code array in one take).
_BINDING_VALUES = np.array([b.value for b in _BINDINGS])
_NONE = _BINDINGS.index(Binding.NONE)
#: The codes of cable 1's and cable 2's minimum and maximum.
_MIN = (_BINDINGS.index(Binding.CABLE_1_MIN), _BINDINGS.index(Binding.CABLE_2_MIN))
_MAX = (_BINDINGS.index(Binding.CABLE_1_MAX), _BINDINGS.index(Binding.CABLE_2_MAX))


def _decode(code: np.ndarray) -> np.ndarray:
    """The :class:`Binding` values of an integer code array, same shape (0-d stays an array)."""
    return _BINDING_VALUES[code.reshape(-1)].reshape(code.shape)


class TensionPriority(StrEnum):
    """What :func:`tension_distribution` does where a demand cannot be met."""

    #: Keep the torque exact and cap the traction at the nearest end of its feasible range; if
    #: even the torque is out of reach, the nearest torque the limits allow.
    MOTION = "motion"
    #: Raise :class:`tractionlab.InfeasibleError`.
    REFUSE = "refuse"


def _priority(value: Any) -> TensionPriority:
    """``value`` as a :class:`TensionPriority`, or a :class:`ValidationError` naming ``priority``."""
    try:
        return TensionPriority(value)
    except (ValueError, TypeError):
        raise ValidationError("priority", value, '"motion" or "refuse"') from None


class CableGeometry(Protocol):
    """What the tension distribution needs of a robot (a :class:`tractionlab.Robot` has it)."""

    @property
    def tension_min(self) -> float:
        """Lowest cable tension, N."""
        ...

    @property
    def tension_max(self) -> float:
        """Highest cable tension, N."""
        ...

    def jacobian(self, gamma: Any) -> np.ndarray:
        """``J_i = dL_i/dgamma``, ``S + (2,)``, m."""
        ...

    def traction_coefficients(self, gamma: Any) -> np.ndarray:
        """Traction along the leg per newton of tension in each cable, ``S + (2,)``."""
        ...

    def pose(self, gamma: float) -> Any:
        """The kinematics at one side bending on floats (a :class:`tractionlab.model.robot.Pose`:
        ``jacobian``, ``coefficients``, ``traction(tau_1, tau_2)``, ``torque(tau_1, tau_2)``)."""
        ...


@dataclass(frozen=True)
class TensionDistribution:
    """Cable tensions for a torque and a traction demand (:func:`tension_distribution`).

    All arrays have the demand's broadcast shape ``S`` (``S + (2,)`` for per-cable ones).

    Attributes
    ----------
    tensions : numpy.ndarray
        Cable tensions, N, ``S + (2,)``, always inside ``[tension_min, tension_max]``.
    torque : numpy.ndarray
        Generalised torque the tensions produce, N m.
    traction : numpy.ndarray
        Traction force the tensions produce along the leg, N.
    feasible : numpy.ndarray
        True where both demands are met exactly.
    torque_feasible : numpy.ndarray
        True where the torque demand is met (at some traction in the limits).
    traction_range : numpy.ndarray
        ``S + (2,)``: the lowest and highest traction the limits allow with the demanded
        torque, N (NaN where the torque itself is infeasible).
    binding : numpy.ndarray
        Which limit binds where a demand was not met, the values of :class:`Binding`
        (``""`` where the demand is met, ``"cable 2 max"`` and so on), a fixed-width string
        array (``Binding(str(d.binding))`` decodes a scalar, ``d.binding == Binding.CABLE_2_MAX``
        compares a batch).
    margin : numpy.ndarray
        Smallest distance of a tension from its limits, N (0 where a limit binds).
    """

    tensions: np.ndarray
    torque: np.ndarray
    traction: np.ndarray
    feasible: np.ndarray
    torque_feasible: np.ndarray
    traction_range: np.ndarray
    binding: np.ndarray
    margin: np.ndarray


@dataclass(frozen=True)
class _Basis:
    """``tau = tau_p + t n`` and ``F = f_p + slope t`` at each demand (``slope >= 0``)."""

    jac: np.ndarray
    coef: np.ndarray
    tau_p: np.ndarray
    n: np.ndarray
    slope: np.ndarray
    f_p: np.ndarray


@dataclass(frozen=True)
class _Interval:
    """The interval ``[lo, hi]`` of ``t`` the limits allow, and the binding code of each end."""

    lo: np.ndarray
    hi: np.ndarray
    lo_code: np.ndarray
    hi_code: np.ndarray


def _basis(robot: CableGeometry, u: np.ndarray, g: np.ndarray) -> _Basis:
    """The particular solution ``tau_p = -J u / |J|^2`` and the null-space direction ``n``."""
    jac = robot.jacobian(g)
    coef = robot.traction_coefficients(g)
    j2 = np.sum(jac * jac, axis=-1)
    tau_p = -jac * (u / j2)[..., None]
    n = np.stack([jac[..., 1], -jac[..., 0]], axis=-1) / np.sqrt(j2)[..., None]
    slope = np.sum(coef * n, axis=-1)
    flip = np.where(slope < 0.0, -1.0, 1.0)  # orient n so that a larger t pulls harder
    f_p = np.sum(coef * tau_p, axis=-1)
    return _Basis(jac=jac, coef=coef, tau_p=tau_p, n=n * flip[..., None], slope=slope * flip, f_p=f_p)


def _interval(robot: CableGeometry, basis: _Basis) -> _Interval:
    """The interval of ``t`` from each cable's limits, with the limit that sets each end."""
    tmin, tmax = robot.tension_min, robot.tension_max
    lo = np.full(basis.f_p.shape, -np.inf)
    hi = np.full(basis.f_p.shape, np.inf)
    lo_code = np.full(basis.f_p.shape, _NONE)
    hi_code = np.full(basis.f_p.shape, _NONE)
    for i in (0, 1):
        n_i, p_i = basis.n[..., i], basis.tau_p[..., i]
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (tmin - p_i) / n_i
            b = (tmax - p_i) / n_i
        pos, neg = n_i > 1e-12, n_i < -1e-12
        rising = pos | ~(pos | neg)  # t raises tension i (or leaves it: then named as rising)
        inside = (p_i >= tmin) & (p_i <= tmax)
        cand_lo = np.where(pos, a, np.where(neg, b, np.where(inside, -np.inf, np.inf)))
        cand_hi = np.where(pos, b, np.where(neg, a, np.where(inside, np.inf, -np.inf)))
        upd = cand_lo > lo
        lo = np.where(upd, cand_lo, lo)
        lo_code = np.where(upd, np.where(rising, _MIN[i], _MAX[i]), lo_code)
        upd = cand_hi < hi
        hi = np.where(upd, cand_hi, hi)
        hi_code = np.where(upd, np.where(rising, _MAX[i], _MIN[i]), hi_code)
    return _Interval(lo=lo, hi=hi, lo_code=lo_code, hi_code=hi_code)


def _wanted_t(basis: _Basis, f: np.ndarray, span: _Interval) -> np.ndarray:
    """The ``t`` that gives the demanded traction ``f`` (``+-inf`` where no ``t`` does)."""
    lo, hi, slope, f_p = span.lo, span.hi, basis.slope, basis.f_p
    with np.errstate(invalid="ignore", divide="ignore"):
        # Where the internal force does not change the traction (slope 0: both cables on one
        # line through the brace), the traction is f_p whatever t: the demand is met or not.
        flat = slope < 1e-12
        mid = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), np.clip(0.0, lo, hi))
        return np.where(flat, np.where(np.abs(f - f_p) <= 1e-9, mid, np.where(f > f_p, np.inf, -np.inf)),
                        (f - f_p) / np.where(flat, 1.0, slope))  # fmt: skip


def _traction_range(basis: _Basis, span: _Interval, torque_ok: np.ndarray) -> np.ndarray:
    """``F = f_p + slope t`` at both ends of the interval of ``t``, ``S + (2,)`` (NaN where it is empty)."""
    with np.errstate(invalid="ignore"):
        f_lo = np.where(torque_ok, basis.f_p + basis.slope * span.lo, np.nan)
        f_hi = np.where(torque_ok, basis.f_p + basis.slope * span.hi, np.nan)
    return np.stack([f_lo, f_hi], axis=-1)


def _nearest_torque(robot: CableGeometry, jac: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tensions of the nearest torque the limits allow, and the binding code, at every demand.

    The box of tensions maps onto an interval of torques ``[u_min, u_max]``; nearer its top (above
    its middle), each cable goes to the limit that raises the torque, nearer its bottom to the one
    that lowers it. (For cables on opposite sides this is the largest torque of the demanded sign;
    for cables on one side it is not.) A demand judged out of reach only by rounding (at an end of
    the interval, within the tolerance of the interval of ``t``) so gets that end, never the other
    one. Returns ``(tensions S + (2,), codes S)``.
    """
    per = -jac[..., None] * np.array([robot.tension_min, robot.tension_max])
    middle = 0.5 * (per.max(axis=-1).sum(axis=-1) + per.min(axis=-1).sum(axis=-1))
    direction = np.where(u > middle, 1.0, -1.0)
    pull = np.where((-jac * direction[..., None]) > 0.0, robot.tension_max, robot.tension_min)
    code = np.where(
        pull[..., 0] == robot.tension_max,
        _MAX[0],
        np.where(pull[..., 1] == robot.tension_max, _MAX[1], _MIN[0]),
    )
    return pull, code


def _refusal(
    robot: CableGeometry, u: np.ndarray, f: np.ndarray, g: np.ndarray, feasible: np.ndarray, torque_ok: np.ndarray,
    binding: np.ndarray,
) -> InfeasibleError:  # fmt: skip
    """The error of ``priority="refuse"`` for the first demand (flat index) not met."""
    k = int(np.flatnonzero(~feasible.ravel())[0])
    reason = "torque" if not torque_ok.ravel()[k] else "traction"
    return InfeasibleError(
        f"demand {k} (torque {u.ravel()[k]:.4g} N m, traction {f.ravel()[k]:.4g} N at gamma "
        f"{to_deg(float(g.ravel()[k])):.3g} deg): the {reason} is outside what tensions in "
        f"[{robot.tension_min:g}, {robot.tension_max:g}] N allow; binding limit "
        f"{binding.ravel()[k]}"
    )


def _sum2(a: float, b: float) -> float:
    """``np.sum`` of two floats along an axis: from 0.0, left to right (``-0.0 + -0.0`` is 0.0 there)."""
    return 0.0 + a + b


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of a float: ``x`` itself where it equals a bound (a signed zero stays as it is)."""
    return min(max(x, lo), hi)


#: The types of one demand the scalar path takes (anything else goes the array way).
_FLOATS = (float, np.float64)


def _one_demand(robot: CableGeometry, u: float, f: float, g: float) -> TensionDistribution | None:
    """:func:`tension_distribution` of one demand of finite floats, on Python floats: the array
    path's operations (:func:`_basis`, :func:`_interval`, :func:`_wanted_t`) in its order, so the
    same numbers. None where the array path must decide (a singular Jacobian, an infeasible torque)."""
    pose = robot.pose(g)
    (j0, j1), (c0, c1) = pose.jacobian, pose.coefficients
    j2 = _sum2(j0 * j0, j1 * j1)
    if not (j2 > 0.0 and math.isfinite(j2)):
        return None
    root, ratio = math.sqrt(j2), u / j2
    p0, p1 = -j0 * ratio, -j1 * ratio
    n0, n1 = j1 / root, -j0 / root
    slope = _sum2(c0 * n0, c1 * n1)
    flip = -1.0 if slope < 0.0 else 1.0
    f_p, n0, n1, slope = _sum2(c0 * p0, c1 * p1), n0 * flip, n1 * flip, slope * flip
    tmin, tmax = robot.tension_min, robot.tension_max
    lo, hi, lo_code, hi_code = -math.inf, math.inf, _NONE, _NONE
    for i, n_i, p_i in ((0, n0, p0), (1, n1, p1)):
        pos, neg = n_i > 1e-12, n_i < -1e-12
        if pos or neg:
            a, b = (tmin - p_i) / n_i, (tmax - p_i) / n_i
            cand_lo, cand_hi = (a, b) if pos else (b, a)
        else:
            cand_lo, cand_hi = (-math.inf, math.inf) if tmin <= p_i <= tmax else (math.inf, -math.inf)
        if cand_lo > lo:
            lo, lo_code = cand_lo, (_MAX[i] if neg else _MIN[i])
        if cand_hi < hi:
            hi, hi_code = cand_hi, (_MIN[i] if neg else _MAX[i])
    if not lo <= hi + 1e-12:
        return None
    if slope < 1e-12:  # _wanted_t's flat case
        mid = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else _clip(0.0, lo, hi)
        t_want = mid if abs(f - f_p) <= 1e-9 else (math.inf if f > f_p else -math.inf)
    else:
        t_want = (f - f_p) / slope
    t = _clip(t_want, lo, hi)
    feasible = lo - 1e-9 <= t_want <= hi + 1e-9
    code = _NONE if feasible else (lo_code if t_want < lo else hi_code)
    tau = np.array([_clip(p0 + t * n0, tmin, tmax), _clip(p1 + t * n1, tmin, tmax)])
    return TensionDistribution(
        tensions=tau,
        torque=np.asarray(pose.torque(float(tau[0]), float(tau[1])))[()],  # a NumPy float, as the array path's
        traction=np.asarray(pose.traction(float(tau[0]), float(tau[1])))[()],
        feasible=np.asarray(feasible)[()],  # a NumPy bool, as the array path's
        torque_feasible=np.asarray(True)[()],
        traction_range=np.array([f_p + slope * lo, f_p + slope * hi]),
        binding=_decode(np.asarray(code)),
        margin=np.min(np.minimum(tau - tmin, tmax - tau), axis=-1),
    )


def tension_distribution(
    robot: CableGeometry,
    torque: Any,
    traction: Any,
    gamma: Any,
    alpha: Any = 0.0,
    *,
    priority: TensionPriority | str = TensionPriority.MOTION,
) -> TensionDistribution:
    """Cable tensions giving a generalised torque and a traction force, inside the limits.

    Parameters
    ----------
    robot : CableGeometry
        The robot (a :class:`tractionlab.Robot`): Jacobian, traction coefficients, limits.
    torque : array_like
        Demanded generalised torque ``u``, N m.
    traction : array_like
        Demanded traction force, N.
    gamma, alpha : array_like
        The pose, rad. Tensions do not depend on alpha (it is accepted for symmetry).
    priority : TensionPriority or {"motion", "refuse"}
        Where a demand cannot be met: ``"motion"`` keeps the torque exact and caps the
        traction at the nearest end of its feasible range; if even the torque is out of
        reach, each cable goes to one of its limits, giving the nearest torque the limits
        allow (for cables on opposite sides of the hip, the largest torque of the demanded
        sign). ``"refuse"`` raises :class:`InfeasibleError`.
        Either way the result says what was met and which limit binds.

    Returns
    -------
    TensionDistribution
        Arrays of the demands' broadcast shape.
    """
    mode = _priority(priority)
    if type(torque) in _FLOATS and type(traction) in _FLOATS and type(gamma) in _FLOATS and type(alpha) in _FLOATS:
        if math.isfinite(torque) and math.isfinite(traction) and math.isfinite(gamma) and math.isfinite(alpha):
            one = _one_demand(robot, float(torque), float(traction), float(gamma))
            if one is not None and (mode is TensionPriority.MOTION or bool(one.feasible)):
                return one
    u, f, g, _ = np.broadcast_arrays(
        v.finite_array("torque", torque),
        v.finite_array("traction", traction),
        v.finite_array("gamma", gamma),
        v.finite_array("alpha", alpha),
    )
    basis = _basis(robot, u, g)
    span = _interval(robot, basis)
    torque_ok = span.lo <= span.hi + 1e-12
    t_want = _wanted_t(basis, f, span)
    t = np.clip(t_want, span.lo, span.hi)
    feasible = torque_ok & (t_want >= span.lo - 1e-9) & (t_want <= span.hi + 1e-9)
    code = np.where(feasible, _NONE, np.where(t_want < span.lo, span.lo_code, span.hi_code))
    tau = basis.tau_p + t[..., None] * basis.n
    if np.any(~torque_ok):
        pull, sat_code = _nearest_torque(robot, basis.jac, u)
        tau = np.where(torque_ok[..., None], tau, pull)
        code = np.where(torque_ok, code, sat_code)
    tau = np.clip(tau, robot.tension_min, robot.tension_max)  # rounding only: tau is inside by construction
    binding = _decode(code)
    if mode is TensionPriority.REFUSE and not np.all(feasible):
        raise _refusal(robot, u, f, g, feasible, torque_ok, binding)
    return TensionDistribution(
        tensions=tau,
        torque=-np.sum(tau * basis.jac, axis=-1),
        traction=np.sum(tau * basis.coef, axis=-1),
        feasible=feasible,
        torque_feasible=torque_ok,
        traction_range=_traction_range(basis, span, torque_ok),
        binding=binding,
        margin=np.min(np.minimum(tau - robot.tension_min, robot.tension_max - tau), axis=-1),
    )
