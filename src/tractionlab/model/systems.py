"""Systems of the class (15), the robot's ready-made instances, and reference trajectories.

The class of discrete-time nonlinear systems of eq. (15)::

    X_i(k+1) = f(X_i(k), k) + B(X_i(k), k) u_i(k) + w_i(k),      X in R^p, u in R^r
    y_i(k)   = C X_i(k) + v_i(k),                                y in R^m

:class:`DiscreteSystem` holds ``f``, ``B`` and ``C``. The disturbance ``w`` and the output noise
``v`` are not part of the system: :func:`tractionlab.run_trials` adds them (the same ``w`` in
every trial, a fresh ``v`` per trial).

A *plant* is anything that :func:`tractionlab.run_trials` can simulate: an object with
``step(k, X, u) -> X_next`` (``X`` of shape ``(..., p)``, ``u`` of shape ``(..., r)``), an output
matrix ``C`` ``(m, p)`` and the sizes ``p``, ``r``, ``m``. A :class:`DiscreteSystem` is one; a
:class:`RobotPlant` (the continuous leg model integrated with RK4) is another. The model the
convergence analysis uses and the plant that is simulated may differ (model mismatch, as in
CASPR's controller simulator).

The robot (eq. 47-48): state ``X = (gamma, gamma_dot)``, input the generalised torque about the
hip ``u = -J^T tau`` (N m; the paper writes ``J^T tau``, NOTES.md), output ``C = I_2``::

    X(k+1) = [x1 + dt x2,  x2 + dt (-G(x1) - T_d(k dt, x2)) / I] + [0, dt / I]^T u(k)

with ``G(gamma) = -m g d sin(alpha) sin(gamma)`` (eq. 14) and ``T_d`` a
:class:`tractionlab.Disturbance` (friction opposing the motion, model uncertainty) inside ``f``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import Disturbance, Integrator, LegPlant, integrator
from tractionlab.model.robot import AnthropometryWarning, Robot

__all__ = [
    "DiscreteSystem",
    "LinearizedSystem",
    "Plant",
    "Reference",
    "RobotPlant",
    "linearize",
    "robot_system",
    "sine_reference",
]

#: Sample time and horizon of the paper's simulations (section IV): 5 ms, 6000 steps, 30 s.
PAPER_DT = 0.005
PAPER_N_STEPS = 6000
#: Extension during the side-bending trials (not given by the paper; NOTES.md suggests 30 deg).
PAPER_ALPHA = deg(30.0)


@runtime_checkable
class Plant(Protocol):
    """What :func:`tractionlab.run_trials` simulates: ``step(k, X, u) -> X_next`` and ``C``."""

    @property
    def C(self) -> np.ndarray:
        """Output matrix ``(m, p)``."""
        ...

    @property
    def p(self) -> int:
        """Number of states."""
        ...

    @property
    def r(self) -> int:
        """Number of inputs."""
        ...

    def step(self, k: int, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``X(k+1)`` from ``X(k)`` ``(..., p)`` and ``u(k)`` ``(..., r)``.

        Parameters
        ----------
        k : int
            The sample index.
        X : numpy.ndarray
            The state ``X(k)``, ``(..., p)``.
        u : numpy.ndarray
            The input ``u(k)``, ``(..., r)``.
        """
        ...


@dataclass(frozen=True, eq=False)
class DiscreteSystem:
    """A system of class (15): ``X(k+1) = f(X, k) + B(X, k) u``, ``y = C X``.

    Parameters
    ----------
    f : callable
        ``f(X, k) -> (..., p)`` for ``X`` of shape ``(..., p)`` and an integer ``k``; must
        broadcast over leading axes.
    B : callable or array_like
        ``B(X, k) -> (..., p, r)``, or a constant ``(p, r)`` matrix.
    C : array_like
        Output matrix ``(m, p)``.
    r : int, optional
        Number of inputs; default from ``B`` (a constant, or ``B(0, 0)``).
    vectorized_k : bool
        True if ``f`` and ``B`` also accept an integer array ``k`` of the batch shape of ``X``
        (the analysis then evaluates all samples in one call instead of a loop).
    name : str
        A label for reports.
    df : callable, optional
        ``df(X, k) -> (..., p, p)``, the Jacobian of ``f`` if known; :func:`linearize` then uses
        it (exact) instead of central differences. Only used when ``B`` is a constant.

    Notes
    -----
    Assumption 3 of the paper asks ``C B(X, k)`` to be non-singular; with ``m > r`` (the robot:
    two outputs, one input) it is read as full column rank ``r``, which is what eq. (49) uses.
    """

    f: Callable[[np.ndarray, Any], np.ndarray]
    B: Any
    C: Any
    r: int | None = None
    vectorized_k: bool = False
    name: str = ""
    df: Callable[[np.ndarray, Any], np.ndarray] | None = None

    def __post_init__(self) -> None:
        if not callable(self.f):
            raise ValidationError("system.f", self.f, "a function f(X, k) -> (..., p)")
        C = v.finite_array("system.C", self.C)
        if C.ndim != 2 or C.shape[0] < 1 or C.shape[1] < 1:
            raise ValidationError("system.C", C, "an output matrix of shape (m, p)")
        C = C.copy()
        C.flags.writeable = False
        object.__setattr__(self, "C", C)
        p = C.shape[1]
        if callable(self.B):
            probe = np.asarray(self.B(np.zeros(p), 0), dtype=float)
        else:
            probe = v.finite_array("system.B", self.B)
            if probe.ndim == 1:
                probe = probe.reshape(-1, 1)
            probe = probe.copy()
            probe.flags.writeable = False
            object.__setattr__(self, "B", probe)
        if probe.ndim != 2 or probe.shape[0] != p:
            raise ValidationError("system.B", probe, f"an input matrix of shape (p, r) = ({p}, r)")
        r = probe.shape[1] if self.r is None else v.integer("system.r", self.r, minimum=1)
        if probe.shape[1] != r:
            raise ValidationError("system.r", self.r, f"the number of columns of B, {probe.shape[1]}")
        object.__setattr__(self, "r", r)
        fx = np.asarray(self.f(np.zeros(p), 0), dtype=float)
        if fx.shape != (p,):
            raise ValidationError("system.f", self.f, f"a function returning shape (p,) = ({p},); got {fx.shape}")

    # ---------------------------------------------------------------- constructors
    @classmethod
    def linear(cls, A: Any, B: Any, C: Any, *, name: str = "linear") -> DiscreteSystem:
        """A linear time-invariant system ``X(k+1) = A X + B u``, ``y = C X``.

        Parameters
        ----------
        A : array_like
            ``(p, p)``.
        B : array_like
            ``(p, r)``.
        C : array_like
            ``(m, p)``.
        name : str
            A label for reports.

        Returns
        -------
        DiscreteSystem
            The system (its ``f`` and Jacobian linear in ``X``).
        """
        A = v.finite_array("system.A", A)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValidationError("system.A", A, "a square matrix (p, p)")
        A = A.copy()
        A.flags.writeable = False

        def f(X: np.ndarray, k: Any) -> np.ndarray:
            return np.asarray(X) @ A.T

        def df(X: np.ndarray, k: Any) -> np.ndarray:
            return np.broadcast_to(A, np.shape(X)[:-1] + A.shape)

        return cls(f=f, B=B, C=C, vectorized_k=True, name=name, df=df)

    # ---------------------------------------------------------------- sizes
    @property
    def p(self) -> int:
        """Number of states."""
        return self.C.shape[1]

    @property
    def m(self) -> int:
        """Number of outputs."""
        return self.C.shape[0]

    def input_matrix(self, X: Any, k: Any) -> np.ndarray:
        """``B(X, k)``, ``(..., p, r)``.

        Parameters
        ----------
        X : array_like
            States, ``(..., p)``.
        k : int or array_like
            Sample index or indices.

        Returns
        -------
        numpy.ndarray
            ``B(X, k)``, ``(..., p, r)``.
        """
        if callable(self.B):
            return np.asarray(self.B(X, k), dtype=float)
        return np.broadcast_to(self.B, np.shape(X)[:-1] + self.B.shape)

    def step(self, k: int, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``f(X, k) + B(X, k) u`` (eq. 15 without ``w``).

        Parameters
        ----------
        k : int
            The sample index.
        X : numpy.ndarray
            The state ``X(k)``, ``(..., p)``.
        u : numpy.ndarray
            The input ``u(k)``, ``(..., r)``.

        Returns
        -------
        numpy.ndarray
            ``X(k+1)``, ``(..., p)``.
        """
        X = np.asarray(X, dtype=float)
        if callable(self.B):
            Bu = np.einsum("...pr,...r->...p", self.B(X, k), u)
        else:
            Bu = np.asarray(u) @ self.B.T
        return np.asarray(self.f(X, k), dtype=float) + Bu

    def output(self, X: Any) -> np.ndarray:
        """``C X``, ``(..., m)``.

        Parameters
        ----------
        X : array_like
            States, ``(..., p)``.

        Returns
        -------
        numpy.ndarray
            ``y = C X``, ``(..., m)``.
        """
        return np.asarray(X, dtype=float) @ self.C.T


@dataclass(frozen=True, eq=False)
class RobotPlant:
    """The robot's leg as a simulated plant: :class:`tractionlab.LegPlant` with a chosen integrator.

    A "true" plant for :func:`tractionlab.run_trials` that can differ from the Euler model the
    controller's analysis uses (``robot_system``): a different integrator (RK4 with substeps),
    a different leg or disturbance (model mismatch as a parameter).

    Parameters
    ----------
    plant : LegPlant
        The continuous model (eq. 47) at a fixed extension, with its disturbance ``T_d``.
    dt : float
        Sample time, s.
    method : Integrator or {"rk4", "euler"}
        Integrator over each sample (``"euler"`` is eq. 48 exactly).
    substeps : int
        RK4 substeps per sample.
    """

    plant: LegPlant
    dt: float = PAPER_DT
    method: Integrator | str = Integrator.RK4
    substeps: int = 4

    def __post_init__(self) -> None:
        if not isinstance(self.plant, LegPlant):
            raise ValidationError("robot_plant.plant", self.plant, "a tractionlab.LegPlant")
        object.__setattr__(self, "dt", v.positive("robot_plant.dt", self.dt))
        object.__setattr__(self, "method", integrator("robot_plant.method", self.method))
        object.__setattr__(self, "substeps", v.integer("robot_plant.substeps", self.substeps, minimum=1))

    C = np.eye(2)
    C.flags.writeable = False
    p = 2
    r = 1
    m = 2

    def step(self, k: int, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One sample of the leg under the held torque ``u`` (``(..., 1)``).

        Parameters
        ----------
        k : int
            The sample index.
        X : numpy.ndarray
            The state ``(gamma, gamma_dot)``, rad and rad/s, ``(..., 2)``.
        u : numpy.ndarray
            The torque, N m, ``(..., 1)``.

        Returns
        -------
        numpy.ndarray
            The state one period later, ``(..., 2)``.
        """
        return self.plant.step(k * self.dt, X, np.asarray(u)[..., 0], self.dt, self.method, self.substeps)


def _paper_robot() -> Robot:
    """:meth:`Robot.paper`, without its :class:`AnthropometryWarning` (the paper's leg is light)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        return Robot.paper()


def _euler_jacobian(plant: LegPlant, dt: float) -> Callable[[np.ndarray, Any], np.ndarray]:
    """``df/dX`` of the Euler model of ``plant`` (eq. 48), in closed form, ``(..., 2, 2)``."""
    robot, dist = plant.robot, plant.disturbance
    mgd = robot.leg.mass * robot.gravity * robot.leg.com_distance * math.sin(plant.alpha)

    def df(X: np.ndarray, k: Any) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        th = np.tanh(X[..., 1] / dist.coulomb_velocity)
        d_td = dist.viscous + dist.coulomb / dist.coulomb_velocity * (1.0 - th * th)
        out = np.zeros((*X.shape[:-1], 2, 2))
        out[..., 0, 0] = 1.0
        out[..., 0, 1] = dt
        out[..., 1, 0] = dt * mgd * np.cos(X[..., 0]) / robot.inertia
        out[..., 1, 1] = 1.0 - dt * d_td / robot.inertia
        return out

    return df


def robot_system(
    robot: Robot | None = None,
    alpha: float = PAPER_ALPHA,
    dt: float = PAPER_DT,
    disturbance: Disturbance | None = None,
) -> DiscreteSystem:
    """The robot's discrete model of eq. (48) as a :class:`DiscreteSystem` (p = 2, r = 1, m = 2).

    Parameters
    ----------
    robot : Robot, optional
        Default :meth:`tractionlab.Robot.paper`.
    alpha : float
        Extension during the trials, rad (default 30 deg, NOTES.md).
    dt : float
        Sample time, s (default 5 ms).
    disturbance : Disturbance, optional
        ``T_d`` inside ``f`` (default none).

    Returns
    -------
    DiscreteSystem
        ``f(X, k) = X + dt [x2, (-G(x1) - T_d(k dt, x2)) / I]``, ``B = [0, dt / I]^T``,
        ``C = I_2``; ``k`` may be an array (``vectorized_k``); the exact Jacobian ``df``.
    """
    robot = _paper_robot() if robot is None else robot
    plant = LegPlant(robot, alpha=alpha, disturbance=disturbance if disturbance is not None else Disturbance())
    dt = v.positive("dt", dt)

    def f(X: np.ndarray, k: Any) -> np.ndarray:
        return plant.euler_step(np.asarray(k) * dt, X, 0.0, dt)

    return DiscreteSystem(
        f=f,
        B=np.array([[0.0], [dt / robot.inertia]]),
        C=np.eye(2),
        vectorized_k=True,
        name=f"robot Euler model (eq. 48), alpha = {math.degrees(alpha):g} deg",
        df=_euler_jacobian(plant, dt),
    )


@dataclass(frozen=True, eq=False)
class Reference:
    """A desired trajectory ``y_d(0..N)`` on the grid ``t = k dt``.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times, s, ``(N + 1,)``.
    y_d : numpy.ndarray
        Desired outputs, ``(N + 1, m)``.
    dt : float
        Sample time, s.
    """

    t: np.ndarray
    y_d: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        dt = v.positive("reference.dt", self.dt)
        y = v.finite_array("reference.y_d", self.y_d)
        if y.ndim != 2 or y.shape[0] < 2:
            raise ValidationError("reference.y_d", y, "an array of shape (N + 1, m) with N >= 1")
        t = v.finite_array("reference.t", self.t)
        if t.shape != (y.shape[0],):
            raise ValidationError("reference.t", t, f"times of shape ({y.shape[0]},)")
        for name, arr in (("t", t), ("y_d", y)):
            arr = arr.copy()
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dt", dt)

    @classmethod
    def from_array(cls, y_d: Any, dt: float) -> Reference:
        """A reference from samples ``y_d (N + 1, m)`` at spacing ``dt``.

        Parameters
        ----------
        y_d : array_like
            The desired outputs, ``(N + 1, m)`` (or ``(N + 1,)`` for one output).
        dt : float
            Sample spacing, s (> 0).

        Returns
        -------
        Reference
            The reference, ``t = k dt``.
        """
        y = v.finite_array("reference.y_d", y_d)
        if y.ndim == 1:
            y = y[:, None]
        return cls(t=v.positive("dt", dt) * np.arange(y.shape[0]), y_d=y, dt=dt)

    @property
    def n_steps(self) -> int:
        """``N``: inputs per trial (``N + 1`` samples)."""
        return self.y_d.shape[0] - 1

    @property
    def m(self) -> int:
        """Number of outputs."""
        return self.y_d.shape[1]

    def states(self, C: Any) -> np.ndarray:
        """A state trajectory consistent with ``y_d``: ``X_d = pinv(C) y_d``, ``(N + 1, p)``.

        Parameters
        ----------
        C : array_like
            The output matrix ``(m, p)``.

        Returns
        -------
        numpy.ndarray
            ``X_d``, ``(N + 1, p)``.
        """
        return self.y_d @ np.linalg.pinv(np.asarray(C, dtype=float)).T


def sine_reference(
    amplitude: float = deg(15.0),
    period: float = 10.0,
    dt: float = PAPER_DT,
    n_steps: int = PAPER_N_STEPS,
    phase: float = 0.0,
) -> Reference:
    """The paper's side-bending trajectory ``gamma_d = A sin(2 pi t / P + phase)`` and its derivative.

    ``y_d = (gamma_d, gamma_dot_d)`` with the exact derivative ``A (2 pi / P) cos(...)``, ``(N + 1, 2)``.
    Defaults: 15 deg, 10 s, 5 ms, 6000 steps (30 s).

    Parameters
    ----------
    amplitude : float
        ``A``, rad.
    period : float
        ``P``, s (> 0).
    dt : float
        Sample spacing, s (> 0).
    n_steps : int
        ``N`` (>= 1): ``N + 1`` samples.
    phase : float
        Phase at ``t = 0``, rad.

    Returns
    -------
    Reference
        ``y_d = (gamma_d, gamma_dot_d)``, rad and rad/s.
    """
    amplitude = v.real("amplitude", amplitude)
    period = v.positive("period", period)
    dt = v.positive("dt", dt)
    n_steps = v.integer("n_steps", n_steps, minimum=1)
    phase = v.real("phase", phase)
    t = dt * np.arange(n_steps + 1)
    w = 2.0 * math.pi / period
    y = np.stack([amplitude * np.sin(w * t + phase), amplitude * w * np.cos(w * t + phase)], axis=-1)
    return Reference(t=t, y_d=y, dt=dt)


@dataclass(frozen=True, eq=False)
class LinearizedSystem:
    """A system of class (15) linearised along a reference (the lifted analysis' plant).

    ``dX(k+1) = A(k) dX(k) + B(k) du(k)``, ``dy = C dX`` around ``X_d(k)``, ``u_d(k)``.

    Attributes
    ----------
    A : numpy.ndarray
        ``(N, p, p)``: ``d/dX [f(X, k) + B(X, k) u_d(k)]`` at ``X_d(k)``.
    B : numpy.ndarray
        ``(N, p, r)``: ``B(X_d(k), k)``.
    C : numpy.ndarray
        ``(m, p)``.
    X_d : numpy.ndarray
        States linearised about, ``(N + 1, p)``.
    u_d : numpy.ndarray
        Inputs linearised about, ``(N, r)``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    X_d: np.ndarray
    u_d: np.ndarray


def _along(fun: Callable[[np.ndarray, Any], Any], X: np.ndarray, vectorized: bool) -> np.ndarray:
    """``fun(X[k], k)`` for every ``k``, stacked."""
    n = X.shape[0]
    if vectorized:
        return np.asarray(fun(X, np.arange(n)), dtype=float)
    return np.stack([np.asarray(fun(X[k], k), dtype=float) for k in range(n)])


def linearize(
    system: DiscreteSystem,
    reference: Reference,
    *,
    X_d: Any = None,
    u_d: Any = None,
    step: float = 1e-6,
) -> LinearizedSystem:
    """Linearise ``system`` along ``reference`` by central differences.

    Parameters
    ----------
    system : DiscreteSystem
        The model (eq. 15).
    reference : Reference
        ``y_d (N + 1, m)``.
    X_d : array_like, optional
        States to linearise about, ``(N + 1, p)``; default ``pinv(C) y_d``.
    u_d : array_like, optional
        Inputs, ``(N, r)``; default the least-squares inverse of the model,
        ``u_d(k) = pinv(C B) (y_d(k+1) - C f(X_d(k), k))`` (Assumption 1).
    step : float
        Finite-difference step (relative to ``max(1, |X|)``).

    Returns
    -------
    LinearizedSystem
        ``A(k)``, ``B(k)``, ``C`` and the trajectory linearised about.
    """
    if not isinstance(system, DiscreteSystem):
        raise ValidationError("system", system, "a tractionlab.DiscreteSystem (the model of the analysis)")
    n, p = reference.n_steps, system.p
    if reference.m != system.m:
        raise ValidationError("reference.y_d", reference.y_d, f"a reference with m = {system.m} outputs")
    Xd = reference.states(system.C) if X_d is None else v.finite_array("X_d", X_d)
    if Xd.shape != (n + 1, p):
        raise ValidationError("X_d", Xd, f"states of shape ({n + 1}, {p})")
    Xk = Xd[:-1]
    Bk = _along(system.input_matrix, Xk, system.vectorized_k).reshape(n, p, -1)
    r = Bk.shape[2]
    if r != system.r:
        raise ValidationError("system.B", Bk, f"input matrices of shape (p, r) = ({p}, {system.r}) along the reference")
    if u_d is None:
        fk = _along(system.f, Xk, system.vectorized_k).reshape(n, p)
        CB = np.einsum("mp,kpr->kmr", system.C, Bk)
        rhs = reference.y_d[1:] - fk @ system.C.T
        ud = np.einsum("krm,km->kr", np.linalg.pinv(CB), rhs)
    else:
        ud = v.finite_array("u_d", u_d).reshape(n, r)

    def total(X: np.ndarray, k: Any) -> np.ndarray:
        if system.vectorized_k:
            return np.asarray(system.step(k, X, ud), dtype=float)
        return np.asarray(system.step(k, X, ud[k]), dtype=float)

    if system.df is not None and not callable(system.B):
        A = _along(system.df, Xk, system.vectorized_k).reshape(n, p, p)
        return LinearizedSystem(A=A, B=Bk, C=np.array(system.C), X_d=Xd, u_d=ud)
    A = np.empty((n, p, p))
    for j in range(p):
        h = step * np.maximum(1.0, np.abs(Xk[:, j]))
        dX = np.zeros_like(Xk)
        dX[:, j] = h
        plus = _along(total, Xk + dX, system.vectorized_k)
        minus = _along(total, Xk - dX, system.vectorized_k)
        A[:, :, j] = (plus - minus) / (2.0 * h[:, None])
    return LinearizedSystem(A=A, B=Bk, C=np.array(system.C), X_d=Xd, u_d=ud)
