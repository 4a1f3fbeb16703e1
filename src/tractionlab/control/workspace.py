"""Wrench-feasible workspace and anchor placement: what the tension limits allow, and where.

At a pose the cable tensions ``tau`` in the box ``[tension_min, tension_max]^2`` map linearly
onto the generalised torque and the cable traction,

    [u, F_c]^T = A(gamma) tau,   A = [[-J_1, -J_2], [c_1, c_2]]      (u = -J^T tau, eq. 10-11),

with ``c_i`` the traction per newton of cable ``i`` (:meth:`Robot.traction_coefficients`). So the
demands the limits allow form a parallelogram, and a demand is allowed exactly when
``A^-1 [u, F_c]`` lies in the box. The traction that reaches the spine is the cable traction
less the leg's own axial load (its weight along the tilted leg, :func:`leg_axial_load`), which
is how the extension ``alpha`` enters: the workspace here is in (``u``, spine traction ``F``).

For the design helper a demand is a rectangle: a motion torque range (on top of the gravity
torque ``G(gamma, alpha)``, eq. 14, which the cables also supply) and a spine-traction range.
The tensions are affine in the demand and the tension margin is the minimum of affine
functions, hence concave: its worst case over the rectangle is at one of its four corners, so
checking the corners over a grid of poses is exact for each pose.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.model.robot import Robot

__all__ = [
    "AnchorRanking",
    "ProfileCheck",
    "WrenchDemand",
    "WrenchWorkspace",
    "check_traction_profile",
    "demand_margin",
    "rank_anchor_placements",
    "symmetric_anchor_grid",
    "wrench_workspace",
]


def _pose_grid(robot: Robot, gamma: Any, alpha: Any, n_gamma: int, n_alpha: int) -> tuple[np.ndarray, np.ndarray]:
    g = np.linspace(*robot.gamma_limits, n_gamma) if gamma is None else np.atleast_1d(v.finite_array("gamma", gamma))
    a = np.linspace(*robot.alpha_limits, n_alpha) if alpha is None else np.atleast_1d(v.finite_array("alpha", alpha))
    if g.ndim != 1 or a.ndim != 1:
        raise ValidationError("gamma", (g.shape, a.shape), "one-dimensional grids of gamma and alpha")
    return g, a


def _map(robot: Robot, gamma: np.ndarray) -> np.ndarray:
    """``A(gamma)``, ``S + (2, 2)``: rows torque and cable traction, columns the two cables."""
    return np.stack([-robot.jacobian(gamma), robot.traction_coefficients(gamma)], axis=-2)


def _solve_tensions(robot: Robot, torque: np.ndarray, cable_traction: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Tensions giving the demands exactly (no limits), broadcast shape ``+ (2,)``; NaN where singular."""
    a = _map(robot, gamma)
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    scale = np.abs(a).max(axis=(-1, -2)) ** 2
    ok = np.abs(det) > 1e-12 * scale
    det = np.where(ok, det, np.nan)
    t1 = (a[..., 1, 1] * torque - a[..., 0, 1] * cable_traction) / det
    t2 = (-a[..., 1, 0] * torque + a[..., 0, 0] * cable_traction) / det
    return np.stack(np.broadcast_arrays(t1, t2), axis=-1)


def _margin(robot: Robot, tau: np.ndarray) -> np.ndarray:
    m = np.minimum(tau - robot.tension_min, robot.tension_max - tau).min(axis=-1)
    return np.where(np.isnan(m), -np.inf, m)


@dataclass(frozen=True)
class WrenchWorkspace:
    """Which (torque, spine traction) demands the tension limits allow over a range of poses.

    Attributes
    ----------
    gamma, alpha : numpy.ndarray
        The poses, rad, ``(n_gamma,)`` and ``(n_alpha,)``.
    torque, traction : numpy.ndarray
        The demand grid: generalised torque ``u`` (N m, ``(n_torque,)``) and traction on the
        spine ``F`` (N, ``(n_traction,)``).
    margin : numpy.ndarray
        Tension margin of the exact tensions for each demand at each pose, N,
        ``(n_alpha, n_gamma, n_torque, n_traction)``; negative where a limit is violated.
    feasible : numpy.ndarray
        ``margin >= 0``, same shape.
    feasible_everywhere : numpy.ndarray
        ``(n_torque, n_traction)``: the demand is allowed at every pose of the range.
    traction_range : numpy.ndarray
        ``(n_alpha, n_gamma, n_torque, 2)``: lowest and highest spine traction the limits allow
        with each torque, N (NaN where the torque itself is out of reach).
    """

    gamma: np.ndarray
    alpha: np.ndarray
    torque: np.ndarray
    traction: np.ndarray
    margin: np.ndarray
    feasible: np.ndarray
    feasible_everywhere: np.ndarray
    traction_range: np.ndarray

    def guaranteed_traction(self, torque_bound: float) -> tuple[float, float]:
        """The spine traction range allowed at every pose for every ``|u| <= torque_bound``, N.

        Returns ``(nan, nan)`` when no traction is allowed everywhere.

        Parameters
        ----------
        torque_bound : float
            The largest ``|u|`` the motion needs, N m (>= 0).

        Returns
        -------
        tuple of 2 floats
            The lowest and highest spine traction allowed everywhere, N (NaN, NaN when none is).
        """
        b = v.nonnegative("torque_bound", torque_bound)
        sel = np.abs(self.torque) <= b
        if not np.any(sel):
            raise ValidationError(
                "torque_bound", b, f">= the smallest |torque| of the grid, {np.min(abs(self.torque))}"
            )
        rng = self.traction_range[:, :, sel, :]
        if np.any(np.isnan(rng)):
            return (float("nan"), float("nan"))
        lo, hi = float(np.max(rng[..., 0])), float(np.min(rng[..., 1]))
        return (lo, hi) if lo <= hi else (float("nan"), float("nan"))


def wrench_workspace(
    robot: Robot,
    *,
    gamma: Any = None,
    alpha: Any = None,
    torque: Any = None,
    traction: Any = None,
    n_gamma: int = 31,
    n_alpha: int = 6,
    n_torque: int = 81,
    n_traction: int = 81,
) -> WrenchWorkspace:
    """The wrench-feasible workspace of ``robot`` over a prescription's gamma and alpha.

    Parameters
    ----------
    robot : Robot
        Geometry, leg and tension limits.
    gamma, alpha : array_like, optional
        Poses, rad; default ``n_gamma`` / ``n_alpha`` points over the robot's limits (pass a
        prescription's narrower ranges here).
    torque, traction : array_like, optional
        The demand grid, N m and N; default +-250 N m and 0 to ``tension_max`` N.
    n_gamma, n_alpha : int
        Points of the default grids of ``gamma`` and ``alpha``.
    n_torque, n_traction : int
        Points of the default grids of the torque and the traction.

    Returns
    -------
    WrenchWorkspace
        The tensions' margins (N) and feasibility over the grid, and the traction range of each pose and torque.
    """
    g, a = _pose_grid(robot, gamma, alpha, n_gamma, n_alpha)
    u = np.linspace(-250.0, 250.0, n_torque) if torque is None else np.atleast_1d(v.finite_array("torque", torque))
    if traction is None:
        f = np.linspace(0.0, robot.tension_max, n_traction)
    else:
        f = np.atleast_1d(v.finite_array("traction", traction))
    gg = g[None, :, None, None]
    load = leg_axial_load(robot, g[None, :], a[:, None])[..., None, None]  # (n_alpha, n_gamma, 1, 1)
    tau = _solve_tensions(robot, u[None, None, :, None], f[None, None, None, :] + load, gg)
    margin = _margin(robot, tau)
    feasible = margin >= 0.0
    dist = robot.tensions(u[None, None, :], 0.0, g[None, :, None])  # traction range at each torque
    traction_range = dist.traction_range - leg_axial_load(robot, g[None, :], a[:, None])[..., None, None]
    return WrenchWorkspace(
        gamma=g,
        alpha=a,
        torque=u,
        traction=f,
        margin=margin,
        feasible=feasible,
        feasible_everywhere=np.all(feasible, axis=(0, 1)),
        traction_range=traction_range,
    )


@dataclass(frozen=True)
class WrenchDemand:
    """A rectangle of demands the robot must meet at every pose of a prescription.

    Parameters
    ----------
    motion_torque : tuple of 2 floats
        Range of the motion torque ``I gamma_ddot + T_d`` the cables supply on top of the
        gravity torque ``G(gamma, alpha)`` (eq. 11, 14), N m, low < high.
    traction : tuple of 2 floats
        Range of the traction on the spine, N, ``0 <= low <= high``.
    """

    motion_torque: tuple[float, float] = (-30.0, 30.0)
    traction: tuple[float, float] = (50.0, 400.0)

    def __post_init__(self) -> None:
        mt = v.vector("demand.motion_torque", self.motion_torque, 2)
        v.ordered("demand.motion_torque", *mt)
        tr = v.vector("demand.traction", self.traction, 2)
        if tr[0] < 0.0 or tr[1] < tr[0]:
            raise ValidationError("demand.traction", tr, "a range (low, high) of tractions, 0 <= low <= high N")
        object.__setattr__(self, "motion_torque", mt)
        object.__setattr__(self, "traction", tr)

    def corners(self) -> np.ndarray:
        """The four corners ``(motion torque, traction)``, ``(4, 2)``.

        Returns
        -------
        numpy.ndarray
            ``(4, 2)``: N m and N.
        """
        (u0, u1), (f0, f1) = self.motion_torque, self.traction
        return np.array([[u0, f0], [u0, f1], [u1, f0], [u1, f1]])


def demand_margin(
    robot: Robot, demand: WrenchDemand, gamma: np.ndarray, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Tension margin at each pose for the worst corner of ``demand``, and which corner.

    Returns ``(margin, corner)``, both ``(n_alpha, n_gamma)``; margin in N (negative: a
    limit is violated, ``-inf``: the cables cannot give the demand at all).

    Parameters
    ----------
    robot : Robot
        Geometry, leg and tension limits.
    demand : WrenchDemand
        The box of motion torques and tractions.
    gamma : numpy.ndarray
        Side-bending poses, rad, ``(n_gamma,)``.
    alpha : numpy.ndarray
        Extensions, rad, ``(n_alpha,)``.

    Returns
    -------
    margin : numpy.ndarray
        The worst corner's margin, N, ``(n_alpha, n_gamma)``.
    corner : numpy.ndarray
        Its index in :meth:`WrenchDemand.corners`, ``(n_alpha, n_gamma)``.
    """
    c = demand.corners()
    gg, aa = np.meshgrid(gamma, alpha)
    torque = c[:, 0][:, None, None] + robot.gravity_torque(gg, aa)[None]
    cable = c[:, 1][:, None, None] + leg_axial_load(robot, gg, aa)[None]
    m = _margin(robot, _solve_tensions(robot, torque, cable, gg[None]))
    k = np.argmin(m, axis=0)
    return np.take_along_axis(m, k[None], axis=0)[0], k


@dataclass(frozen=True)
class AnchorRanking:
    """Anchor placements ranked for a demand (:func:`rank_anchor_placements`), best first.

    Attributes
    ----------
    anchors : numpy.ndarray
        The candidates, ``(n, 2, 3)`` m (``anchors[j, 0]`` is ``A1``), in the order given.
    valid : numpy.ndarray
        ``(n,)``: False where the placement is not a valid robot (a cable through the hip
        or the brace's path); its margin is ``-inf``.
    margin : numpy.ndarray
        ``(n,)``: worst tension margin over the poses and the demand's corners, N. ``>= 0``:
        the demand is met everywhere with that much room; ``< 0``: a limit is exceeded by
        that much somewhere.
    feasible : numpy.ndarray
        ``margin >= 0``.
    worst_gamma, worst_alpha : numpy.ndarray
        ``(n,)``: the pose where the margin is smallest, rad.
    order : numpy.ndarray
        Candidate indices from best (largest margin) to worst.
    reason : tuple of str
        Why a placement is invalid (``""`` for valid ones).
    """

    anchors: np.ndarray
    valid: np.ndarray
    margin: np.ndarray
    feasible: np.ndarray
    worst_gamma: np.ndarray
    worst_alpha: np.ndarray
    order: np.ndarray
    reason: tuple[str, ...]

    @property
    def best(self) -> np.ndarray:
        """The best placement, ``(2, 3)`` m."""
        return self.anchors[self.order[0]]


def rank_anchor_placements(
    robot: Robot,
    candidates: Iterable[Sequence[Sequence[float]]],
    demand: WrenchDemand,
    *,
    gamma: Any = None,
    alpha: Any = None,
    n_gamma: int = 31,
    n_alpha: int = 6,
) -> AnchorRanking:
    """Rank anchor placements by their worst tension margin for ``demand`` over the poses.

    Parameters
    ----------
    robot : Robot
        The robot whose leg, limits and ranges are kept; only the anchors change.
    candidates : iterable of ``(A1, A2)``
        Anchor pairs, m, each a pair of points ``(x, y, 0)`` in the holder frame.
    demand : WrenchDemand
        What the robot must do at every pose.
    gamma, alpha : array_like, optional
        The prescription's poses, rad; default grids over the robot's limits.
    n_gamma, n_alpha : int
        Points of the default grids of ``gamma`` and ``alpha``.

    Returns
    -------
    AnchorRanking
        The candidates' margins (N), their order (best first) and why an invalid one is refused.
    """
    if not isinstance(demand, WrenchDemand):
        raise ValidationError("demand", demand, "a tractionlab.WrenchDemand")
    g, a = _pose_grid(robot, gamma, alpha, n_gamma, n_alpha)
    cand = [np.asarray(c, dtype=float) for c in candidates]
    if not cand or any(c.shape != (2, 3) for c in cand):
        raise ValidationError("candidates", candidates, "a non-empty list of anchor pairs, each of shape (2, 3)")
    n = len(cand)
    margin = np.full(n, -np.inf)
    valid = np.zeros(n, dtype=bool)
    wg, wa = np.full(n, np.nan), np.full(n, np.nan)
    reasons = []
    for j, c in enumerate(cand):
        try:
            r = robot.replace(anchor_1=tuple(c[0]), anchor_2=tuple(c[1]))
        except ValidationError as err:
            reasons.append(str(err))
            continue
        reasons.append("")
        valid[j] = True
        m, _ = demand_margin(r, demand, g, a)
        k = int(np.argmin(m))
        ia, ig = divmod(k, g.size)
        margin[j], wg[j], wa[j] = m[ia, ig], g[ig], a[ia]
    order = np.argsort(-margin, kind="stable")
    return AnchorRanking(
        anchors=np.stack(cand),
        valid=valid,
        margin=margin,
        feasible=margin >= 0.0,
        worst_gamma=wg,
        worst_alpha=wa,
        order=order,
        reason=tuple(reasons),
    )


def symmetric_anchor_grid(x: Any, y: Any) -> list[np.ndarray]:
    """Symmetric candidates ``A1 = (-x, y, 0)``, ``A2 = (x, y, 0)`` for every ``x``, ``y`` (m).

    Parameters
    ----------
    x : float or array_like
        Half the anchors' spacing, m.
    y : float or array_like
        The anchors' height above the hip, m.

    Returns
    -------
    list of numpy.ndarray
        One ``(2, 3)`` anchor pair per ``(x, y)``, m.
    """
    xs = np.atleast_1d(v.finite_array("x", x))
    ys = np.atleast_1d(v.finite_array("y", y))
    return [np.array([[-xi, yi, 0.0], [xi, yi, 0.0]]) for yi in ys for xi in xs]


@dataclass(frozen=True)
class ProfileCheck:
    """Whether the tension limits can give a traction profile at every pose (:func:`check_traction_profile`).

    Attributes
    ----------
    fits : bool
        True when the profile's whole hold phase lies inside ``guaranteed``.
    guaranteed : tuple of 2 floats
        The spine traction allowed at every pose with any ``|u| <= torque_bound``, N
        (:meth:`WrenchWorkspace.guaranteed_traction`); NaN when there is none.
    peak, floor : float
        The profile's largest force and the smallest force of its hold phase, N.
    headroom : float
        ``guaranteed[1] - peak``, N (negative: the peak cannot be given everywhere).
    reason : str
        Why it does not fit (``""`` when it does).
    """

    fits: bool
    guaranteed: tuple[float, float]
    peak: float
    floor: float
    headroom: float
    reason: str


def check_traction_profile(
    robot: Robot, profile: Any, alpha: Any, *, torque_bound: float = 30.0, gamma: Any = None, n_gamma: int = 31
) -> ProfileCheck:
    """Check a traction profile against the wrench-feasible workspace before a session.

    Parameters
    ----------
    robot : Robot
        Geometry, leg and tension limits.
    profile : TractionProfile
        The prescribed traction.
    alpha : float or array_like
        The extension(s) of the session, rad.
    torque_bound : float
        The largest ``|u|`` the motion needs, N m (gravity included).
    gamma : array_like, optional
        The side-bending poses of the session, rad; default the robot's range.
    n_gamma : int
        Points of the default grid of ``gamma``.

    Returns
    -------
    ProfileCheck
        Whether the profile fits the traction allowed everywhere, its peak and floor, the headroom (N) and why.
    """
    from tractionlab.control.traction import TractionProfile

    if not isinstance(profile, TractionProfile):
        raise ValidationError("profile", profile, "a traction profile (tractionlab.ConstantTraction, ...)")
    b = v.nonnegative("torque_bound", torque_bound)
    ws = wrench_workspace(
        robot, gamma=gamma, alpha=alpha, torque=np.linspace(-b, b, 21), traction=np.zeros(1), n_gamma=n_gamma
    )
    lo, hi = ws.guaranteed_traction(b)
    t = np.linspace(profile.ramp_up, profile.ramp_up + profile.hold, 4001)
    f = profile.force(t)
    peak, floor = float(np.max(f)), float(np.min(f))
    if np.isnan(hi):
        reason = f"no traction is allowed at every pose with |u| <= {b:g} N m"
    elif peak > hi:
        reason = f"peak {peak:.1f} N above the {hi:.1f} N the tension limits allow at every pose"
    elif floor < lo:
        reason = f"hold-phase force {floor:.1f} N below the {lo:.1f} N the minimum tensions already pull"
    else:
        reason = ""
    return ProfileCheck(
        fits=reason == "", guaranteed=(lo, hi), peak=peak, floor=floor, headroom=hi - peak, reason=reason
    )
