"""Running trials: a plant, a learning controller and a reference, trial after trial.

Randomness (so that another simulator, e.g. the fast core, can reproduce ``run_trials``
exactly): everything comes from one ``rng = numpy.random.default_rng(seed)``. For each trial
``j = 0, 1, ...`` in order, two draws are made, *always* (also when a bound is zero, so that
switching one source off does not change the other's numbers):

1. the initial-state error ``rng.uniform(-b_x0, b_x0, size=p)``,
2. the output noise ``rng.uniform(-b_v, b_v, size=(N + 1, m))``.

``b_x0`` and ``b_v`` may be scalars or per-component arrays (``(p,)`` and ``(m,)``).
:func:`trial_draws` returns exactly these arrays. A run resumed from a memory that has learned
from ``n0`` trials uses the draws of trials ``n0, n0 + 1, ...``: a run of 5 trials, saved and
resumed for 5 more, equals a run of 10.

The disturbance ``w(k)`` (``(N, p)``, or a function of ``k``) is the same in every trial; it is
added to the plant's step: ``X(k+1) = plant.step(k, X(k), u(k)) + w(k)``. Output:
``y(k) = C X(k) + v(k)``; the controller sees ``e(k) = y_d(k) - y(k)`` (the paper's ``e_i``).

Arrays: for a single run, ``x`` is ``(trials, N + 1, p)``; a batch of runs (initial states with
leading axes ``B``, ``x0`` of shape ``B + (p,)``) gives ``B + (trials, N + 1, p)``. The draws are
the same for every batch element, so a batched run equals the single runs.

:func:`run_trials` is the engine of :mod:`tractionlab.sim.engine` with three blocks: the sensor
``y = C X + v`` (:class:`~tractionlab.sim.blocks.OutputSensor`), the learning controller
(:class:`~tractionlab.sim.blocks.LearningBlock`) and the plant with ``w``
(:class:`~tractionlab.sim.blocks.SystemPlant`); no command stage, supervisor or actuators.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tractionlab.control.ilc import Controller, LearningMemory
from tractionlab.core import validation as v
from tractionlab.core.blocks import SimulatedClock, Tick
from tractionlab.core.validation import ValidationError
from tractionlab.model.systems import Plant, Reference
from tractionlab.sim.blocks import LearningBlock, OutputSensor, SystemPlant
from tractionlab.sim.engine import Decision, Engine, FixedHorizon, LoopState, Observer, Period, run_horizon

__all__ = ["TrialDraws", "TrialResults", "draw_bound", "run_trials", "trial_draws"]


@dataclass(frozen=True, eq=False)
class TrialDraws:
    """The random draws of a run (see the module docstring for the order).

    Attributes
    ----------
    x0_error : numpy.ndarray
        Initial-state errors, ``(trials, p)``.
    noise : numpy.ndarray
        Output noise ``v(0..N)``, ``(trials, N + 1, m)``.
    """

    x0_error: np.ndarray
    noise: np.ndarray


def trial_draws(
    seed: int, trials: int, p: int, m: int, n_steps: int, x0_bound: Any = 0.0, noise_bound: Any = 0.0, start: int = 0
) -> TrialDraws:
    """The initial-state errors and output noise of trials ``start .. start + trials - 1``.

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``.
    trials : int
        Number of trials to return.
    p, m, n_steps : int
        States, outputs, ``N``.
    x0_bound : float or array_like
        ``b_x0`` (>= 0), scalar or ``(p,)``.
    noise_bound : float or array_like
        ``b_v`` (>= 0), scalar or ``(m,)``.
    start : int
        Index of the first trial returned (earlier trials are drawn and discarded).

    Returns
    -------
    TrialDraws
        ``x0_error`` ``(trials, p)`` and ``noise`` ``(trials, N + 1, m)``, in the units of the states and
        outputs.
    """
    seed = v.integer("seed", seed, minimum=0)
    trials = v.integer("trials", trials, minimum=0)
    start = v.integer("start", start, minimum=0)
    bx = draw_bound("x0_bound", x0_bound, p)
    bv = draw_bound("noise_bound", noise_bound, m)
    rng = np.random.default_rng(seed)
    x0e = np.empty((trials, p))
    noise = np.empty((trials, n_steps + 1, m))
    for j in range(start + trials):
        a = rng.uniform(-bx, bx, size=p)
        b = rng.uniform(-bv, bv, size=(n_steps + 1, m))
        if j >= start:
            x0e[j - start] = a
            noise[j - start] = b
    return TrialDraws(x0_error=x0e, noise=noise)


def draw_bound(name: str, value: Any, size: int) -> np.ndarray:
    """A bound of the uniform draws (``b_x0`` or ``b_v``), checked, as a ``(size,)`` array.

    The one reader of the bounds of :func:`trial_draws` (the fast core reads them with it too,
    so that both refuse the same values with the same message).

    Parameters
    ----------
    name : str
        The field named in the error (``"x0_bound"``, ``"noise_bound"``).
    value : float or array_like
        The bound, >= 0 and finite, in the units of the drawn quantity (rad, rad/s for the
        robot's states and outputs): a scalar for every component or one per component.
    size : int
        Components of the drawn vector (``p`` states for ``b_x0``, ``m`` outputs for ``b_v``).

    Returns
    -------
    numpy.ndarray
        The bound of each component, ``(size,)``, a new array (``-0.0`` made ``0.0``).

    Raises
    ------
    ValidationError
        If ``value`` is not finite, negative, or neither a scalar nor of shape ``(size,)``.
    """
    arr = v.finite_array(name, value)
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != size) or np.any(arr < 0):
        raise ValidationError(name, arr, f"a bound >= 0, a scalar or one per component ({size},)")
    return np.broadcast_to(arr, (size,)) + 0.0  # a copy, with -0.0 made 0.0 (uniform(-0.0, 0.0) is refused)


@dataclass(frozen=True, eq=False)
class TrialResults:
    """All trials of a run (:func:`run_trials`).

    Shapes for a single run (a batched run has its batch axes ``B`` in front of each).

    Attributes
    ----------
    t : numpy.ndarray
        Sample times ``k dt``, s, ``(N + 1,)``.
    x : numpy.ndarray
        States, ``(trials, N + 1, p)``.
    y : numpy.ndarray
        Measured outputs ``C X + v``, ``(trials, N + 1, m)``.
    errors : numpy.ndarray
        ``e = y_d - y`` (with the noise, what the controller saw), ``(trials, N + 1, m)``.
    tracking_errors : numpy.ndarray
        ``y_d - C X`` (without the noise), ``(trials, N + 1, m)``.
    u, u_f, u_b : numpy.ndarray
        Input, feedforward, feedback, ``(trials, N, r)``.
    mse : numpy.ndarray
        Mean square of ``errors`` over ``k = 0..N`` per output (Figures 6-7), ``(trials, m)``.
    rms : numpy.ndarray
        ``sqrt(mse)``, ``(trials, m)``.
    max_error : numpy.ndarray
        ``max_k |errors|`` per output, ``(trials, m)``.
    tracking_mse : numpy.ndarray
        Mean square of ``tracking_errors``, ``(trials, m)``.
    learning_stopped : numpy.ndarray
        True after a trial where the learning guard had stopped learning, ``(trials,)``.
    bounds_exceeded : numpy.ndarray
        True for a trial whose states left ``state_bounds`` (all False without bounds),
        ``(trials,)``. Optional when building the object (default all False).
    first_violation : numpy.ndarray
        First sample ``k`` at which they did, -1 where they did not, ``(trials,)`` (default -1).
    memory : LearningMemory
        The memory after the last trial (pass it to ``run_trials(memory=...)`` to resume).
    draws : TrialDraws
        The initial-state errors and noise used.
    x0 : numpy.ndarray
        Nominal initial state, ``B + (p,)``.
    parameters : dict
        Seed, bounds, first trial index, number of trials, ``dt``.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    errors: np.ndarray
    tracking_errors: np.ndarray
    u: np.ndarray
    u_f: np.ndarray
    u_b: np.ndarray
    mse: np.ndarray
    rms: np.ndarray
    max_error: np.ndarray
    tracking_mse: np.ndarray
    learning_stopped: np.ndarray
    memory: LearningMemory
    draws: TrialDraws
    x0: np.ndarray
    parameters: dict[str, Any]
    bounds_exceeded: np.ndarray | None = None
    first_violation: np.ndarray | None = None

    def __post_init__(self) -> None:
        shape = self.x.shape[:-2]
        if self.bounds_exceeded is None:
            object.__setattr__(self, "bounds_exceeded", np.zeros(shape, dtype=bool))
        if self.first_violation is None:
            object.__setattr__(self, "first_violation", np.full(shape, -1))

    @property
    def trials(self) -> int:
        """Number of trials."""
        return self.x.shape[-3]

    def mse_reduction(self, output: int = 0) -> np.ndarray:
        """``mse[first] / mse[last]`` of one output (batch shape).

        Parameters
        ----------
        output : int
            The output (0: ``gamma`` for the robot).

        Returns
        -------
        numpy.ndarray
            The ratio (dimensionless, > 1 when the error fell), of the batch shape.
        """
        return self.mse[..., 0, output] / self.mse[..., -1, output]


def state_bounds_array(state_bounds: Any, p: int) -> np.ndarray | None:
    """``(p, 2)`` low and high per state (infinite ends allowed), or None; NaN and wrong shapes refused."""
    if state_bounds is None:
        return None
    try:
        arr = np.asarray(state_bounds, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError("state_bounds", state_bounds, f"({p}, 2) numbers: low and high per state") from None
    if arr.shape != (p, 2) or np.any(np.isnan(arr)) or np.any(arr[:, 0] > arr[:, 1]):
        raise ValidationError("state_bounds", state_bounds, f"({p}, 2) bounds (low <= high, no NaN) per state")
    return np.clip(arr, -1e308, 1e308)


def _disturbance(w: Any, n: int, p: int) -> np.ndarray | None:
    """``w(0..N-1)`` as an ``(N, p)`` array (from an array or a function of ``k``), or None."""
    if w is None:
        return None
    if callable(w):
        arr = np.stack([np.asarray(w(k), dtype=float) for k in range(n)])
    else:
        arr = v.finite_array("disturbance", w)
    if arr.shape != (n, p):
        raise ValidationError("disturbance", arr, f"w(0..N-1) of shape ({n}, {p}) (or a function of k)")
    return arr


def run_trials(
    system: Plant,
    controller: Controller,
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
    """Run ``trials`` trials of ``system`` under ``controller`` tracking ``reference``.

    Parameters
    ----------
    system : Plant
        The simulated plant: a :class:`tractionlab.DiscreteSystem`, a
        :class:`tractionlab.RobotPlant`, or anything with ``step(k, X, u)``, ``C``, ``p``, ``r``.
    controller : Controller
        A learning controller (:class:`tractionlab.CILC`, ...).
    reference : Reference
        ``y_d (N + 1, m)``; ``N = reference.n_steps``.
    trials : int
        Number of trials (>= 1).
    x0 : array_like, optional
        Nominal initial state ``B + (p,)``; default ``pinv(C) y_d(0)`` (on the reference).
    x0_bound : float or array_like
        ``b_x0``: each trial starts at ``x0 + U(-b_x0, b_x0)`` (Assumption 5).
    noise_bound : float or array_like
        ``b_v``: output noise ``U(-b_v, b_v)``, fresh each trial (Assumption 4).
    disturbance : array_like or callable, optional
        ``w(k)``, ``(N, p)`` or ``k -> (p,)``, the same in every trial.
    seed : int
        Seed of the one random generator.
    memory : LearningMemory, optional
        Resume from this memory (default a fresh one); its ``trial`` count selects the draws.
    initial_error, noise, disturb : bool
        Switch the initial-state error, the output noise, the disturbance ``w`` off (the draws
        are still made, so the other sources keep their numbers).
    state_bounds : array_like, optional
        ``(p, 2)`` lower and upper bound per state (inf for none), e.g. the patient's range of
        motion: trials whose states leave them are flagged in ``bounds_exceeded`` (the
        simulation itself enforces nothing: a plant model has no end stops).

    Returns
    -------
    TrialResults
        Every trial's states, outputs, errors, inputs and summaries, the learning memory after
        the last trial and the draws.
    """
    s = _setup(system, controller, reference, trials, x0, memory, disturbance if disturb else None)
    bounds = state_bounds_array(state_bounds, s.p)
    draws = trial_draws(seed, s.trials, s.p, s.m, s.n, x0_bound, noise_bound, start=s.memory.trial)
    x0e = draws.x0_error if initial_error else np.zeros_like(draws.x0_error)
    vnoise = draws.noise if noise else np.zeros_like(draws.noise)
    rec = _Record(s)
    memory = s.memory
    for j in range(s.trials):
        state = s.engine.state(sensors=vnoise[j], controller=s.learner.init_state(memory), plant=s.x_nom + x0e[j])
        run_horizon(s.engine, state, SimulatedClock(reference.dt), FixedHorizon(s.n), rec.observer(j))
        memory = s.learner.learn(memory, rec.e_all[j], rec.u_b[..., j, :, :])
        rec.stopped[..., j] = memory.stopped
    flags = {"initial_error": initial_error, "noise": noise, "disturb": disturb and s.w is not None}
    return _results(s, rec, vnoise, bounds, memory, draws, _parameters(s, seed, x0_bound, noise_bound, bounds, flags))


def _parameters(
    s: _Setup, seed: int, x0_bound: Any, noise_bound: Any, bounds: np.ndarray | None, flags: dict[str, bool]
) -> dict[str, Any]:
    """:attr:`TrialResults.parameters`."""
    return {
        "seed": seed, "trials": s.trials, "first_trial": s.memory.trial,
        "x0_bound": np.broadcast_to(np.asarray(x0_bound, dtype=float), (s.p,)).tolist(),
        "noise_bound": np.broadcast_to(np.asarray(noise_bound, dtype=float), (s.m,)).tolist(),
        **flags, "dt": s.reference.dt, "n_steps": s.n, "state_bounds": None if bounds is None else bounds.tolist(),
    }  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Setup:
    """What :func:`run_trials` validated and built before the first trial."""

    reference: Reference
    C: np.ndarray
    p: int
    r: int
    m: int
    n: int
    trials: int
    x_nom: np.ndarray
    memory: LearningMemory
    w: np.ndarray | None
    learner: LearningBlock
    engine: Engine

    @property
    def batch(self) -> tuple[int, ...]:
        """The batch axes ``B``."""
        return self.x_nom.shape[:-1]


def _setup(system: Any, controller: Any, reference: Any, trials: Any, x0: Any, memory: Any, disturbance: Any) -> _Setup:
    """Validate the arguments of :func:`run_trials` and build its engine."""
    trials = v.integer("trials", trials, minimum=1)
    if not all(hasattr(system, name) for name in ("step", "C", "p", "r")):
        raise ValidationError("system", system, "a plant with step(k, X, u), C, p and r (e.g. a DiscreteSystem)")
    if not isinstance(controller, Controller):
        raise ValidationError("controller", controller, "a controller with init_memory, start_trial, step and learn")
    if not isinstance(reference, Reference):
        raise ValidationError("reference", reference, "a tractionlab.Reference")
    C = np.asarray(system.C, dtype=float)
    p, r = int(system.p), int(system.r)
    m, n = reference.m, reference.n_steps
    if C.shape != (m, p):
        raise ValidationError("system.C", C, f"an output matrix of shape (m, p) = ({m}, {p}) for this reference")
    x_nom = reference.states(C)[0] if x0 is None else v.last_axis("x0", x0, p)
    batch = x_nom.shape[:-1]
    if memory is None:
        memory = controller.init_memory(n, m, r, batch)
    elif not isinstance(memory, LearningMemory):
        raise ValidationError("memory", memory, "a tractionlab.LearningMemory or None")
    if memory.batch_shape != batch or memory.u_f.shape[-2:] != (n, r) or memory.e_prev.shape[-1] != m:
        raise ValidationError("memory", memory.u_f.shape, f"a memory for {batch} runs of N = {n}, r = {r}, m = {m}")
    w = _disturbance(disturbance, n, p)
    learner = LearningBlock(controller, reference.y_d)
    engine = Engine(sensors=OutputSensor(C), controller=learner, plant=SystemPlant(system, w))
    return _Setup(reference, C, p, r, m, n, trials, x_nom, memory, w, learner, engine)


class _Record:
    """The arrays of a run, filled sample by sample."""

    def __init__(self, s: _Setup) -> None:
        batch, trials, n = s.batch, s.trials, s.n
        self.x = np.empty((*batch, trials, n + 1, s.p))
        self.u = np.empty((*batch, trials, n, s.r))
        self.u_f = np.empty_like(self.u)
        self.u_b = np.empty_like(self.u)
        self.e_all = np.empty((trials, *batch, n + 1, s.m))  # what each trial's learning update gets
        self.stopped = np.zeros((*batch, trials), dtype=bool)

    def observer(self, j: int) -> Observer:
        """What records trial ``j``."""
        xs, us, ufs, ubs, e_all = self.x, self.u, self.u_f, self.u_b, self.e_all[j]

        def observe(tick: Tick, before: LoopState, decision: Decision, period: Period | None, after: LoopState) -> None:
            """Record sample ``k`` of trial ``j``."""
            k = tick.k
            xs[..., j, k, :] = before.plant
            out = decision.control
            e_all[..., k, :] = out.e
            if period is not None:
                us[..., j, k, :] = out.u
                ufs[..., j, k, :] = out.u_f
                ubs[..., j, k, :] = out.u_b

        return observe


def _results(
    s: _Setup, rec: _Record, vnoise: np.ndarray, bounds: np.ndarray | None, memory: LearningMemory,
    draws: TrialDraws, settings: dict[str, Any],
) -> TrialResults:  # fmt: skip
    """The :class:`TrialResults` of the recorded trials."""
    xs, y_d = rec.x, s.reference.y_d
    y_true = xs @ s.C.T
    y = y_true + vnoise
    errors = y_d - y
    tracking = y_d - y_true
    mse = np.mean(errors**2, axis=-2)
    if bounds is None:
        outside = np.zeros(xs.shape[:-1], dtype=bool)
    else:
        outside = np.any((xs < bounds[:, 0]) | (xs > bounds[:, 1]), axis=-1)
    exceeded = np.any(outside, axis=-1)
    first = np.where(exceeded, np.argmax(outside, axis=-1), -1)
    return TrialResults(
        t=s.reference.t.copy(), x=xs, y=y, errors=errors, tracking_errors=tracking, u=rec.u, u_f=rec.u_f,
        u_b=rec.u_b, mse=mse, rms=np.sqrt(mse), max_error=np.max(np.abs(errors), axis=-2),
        tracking_mse=np.mean(tracking**2, axis=-2), learning_stopped=rec.stopped, bounds_exceeded=exceeded,
        first_violation=first, memory=memory, draws=draws, x0=s.x_nom, parameters=settings,
    )  # fmt: skip
