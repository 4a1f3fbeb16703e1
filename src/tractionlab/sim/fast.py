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
  seed), spread over the CPU cores; ``keep=Keep.SUMMARY`` keeps only per-trial summaries (MSE
  per output and trial) so memory stays small for large batches; the result reports peak memory.
* :func:`fast_stepper` -- one compiled controller step, for a real-time loop (u(k) from e(k)).

Randomness follows :func:`tractionlab.trial_draws` exactly: each run draws inside the compiled
loop from its own ``numpy.random.default_rng(seed)``, number by number in the documented order
(the very numbers ``trial_draws`` returns; the tests check it bit for bit).

How it is built (``tractionlab.sim._fast_records``, ``tractionlab.sim._fast_kernels``): the
objects are packed once into records (a plant, feedback and guard record per run, the gain
tables, the time term of ``T_d`` at every time the integrator evaluates it); one kernel,
written once with each formula as an inlined helper, runs ``L`` runs side by side. A single
run is ``L = 1``; a batch runs four at a time (``L = 4``), interleaved sample by sample so that
the CPU overlaps their independent, latency-bound chains of ``sin``, ``tanh`` and divisions: a
run in a batch costs about 60 % of the CPU time of a run alone, and gives the same bits. A
batch's groups of four are spread over the cores by a thread pool (the kernel releases the GIL).

Also covered: ``state_bounds`` (trials whose states leave them are flagged, as in
:func:`tractionlab.run_trials`), resuming from a :class:`~tractionlab.LearningMemory`, the
switches ``initial_error``, ``noise``, ``disturb``.

Compilation: importing this module compiles nothing (and imports no numba). The kernel (one,
for a single run and for a batch) is compiled on its first use, the controller step of
:func:`fast_stepper` when a stepper is made, and both are cached on disk (numba's
``cache=True``, in ``__pycache__`` next to the kernels' file, or in ``NUMBA_CACHE_DIR`` if that
is set, e.g. on a read-only install or in CI). :func:`warm_up` compiles both ahead and returns
the time taken.
"""

from __future__ import annotations

import enum
import functools
import math
import resource
import time
import tracemalloc
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from tractionlab.control.ilc import CILC, LearningMemory
from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.systems import Reference, RobotPlant
from tractionlab.sim._fast_records import (
    Memory,
    NotCoveredError,
    Outputs,
    Packed,
    Plan,
    Record,
    additive,
    contiguous,
    controller_spec,
    not_covered,
    pack_runs,
    plant_spec,
    streams,
)
from tractionlab.sim.trials import TrialDraws, TrialResults, draw_bound, state_bounds_array

__all__ = [
    "BatchResult",
    "FastStep",
    "FastStepper",
    "Keep",
    "NotCoveredError",
    "fast_stepper",
    "run_batch",
    "run_trials_fast",
    "warm_up",
]

#: Runs interleaved in one loop by the batch kernel.
LANES = 4


class Keep(enum.StrEnum):
    """What :func:`run_batch` keeps of each run."""

    SUMMARY = "summary"  # per-trial summaries only: memory O(threads * chunk), whatever the batch size
    FULL = "full"  # also the trajectories x, u, u_f, u_b


#: ``keep=`` by name (an explicit mapping: an unknown name is refused with the known ones).
_KEEP = {k.value: k for k in Keep}


def _keep(value: Any) -> Keep:
    if isinstance(value, str) and value in _KEEP:
        return _KEEP[value]
    raise ValidationError("keep", value, f"one of {', '.join(repr(k) for k in _KEEP)}")


@functools.cache
def _kernels() -> ModuleType:
    """The compiled kernels' module (imports numba; each kernel compiles, or loads its cache, when first called)."""
    from tractionlab.sim import _fast_kernels

    return _fast_kernels


def _threads() -> int:
    """Threads a batch uses: numba's setting (``NUMBA_NUM_THREADS``, default the CPU count)."""
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]  # set by numba's config at import


def _check_reference(reference: Any) -> None:
    if not isinstance(reference, Reference):
        raise ValidationError("reference", reference, "a tractionlab.Reference")
    if reference.m != 2:
        raise ValidationError("reference.y_d", reference.y_d, "a reference with m = 2 outputs (gamma, gamma_dot)")


@functools.lru_cache(maxsize=8)
def _pinv(c: tuple[float, ...]) -> np.ndarray:
    return np.linalg.pinv(np.array(c).reshape(2, 2))


def _nominal_state(reference: Reference, C: Any) -> np.ndarray:
    """``pinv(C) y_d(0)``: row 0 of ``reference.states(C)``, with ``pinv(C)`` computed once per ``C``."""
    c = np.asarray(C, dtype=float)
    return (reference.y_d[:1] @ _pinv(tuple(c.ravel())).T)[0]


def _listed(bound: Any) -> list[float]:
    """A bound per component, as the results' parameters list it (as run_trials does)."""
    return np.broadcast_to(np.asarray(bound, dtype=float), (2,)).tolist()


def _plan(packed: Packed, reference: Reference, trials: int, record: Record, *, x0_bound: Any = 0.0,
          noise_bound: Any = 0.0, initial_error: bool = True, noise: bool = True,
          state_bounds: np.ndarray | None = None) -> Plan:  # fmt: skip
    """The :class:`Plan` of a kernel call (``x0_bound``, ``noise_bound`` read and checked as trial_draws does)."""
    spec = packed.spec
    bounds = np.array([[-np.inf, np.inf], [-np.inf, np.inf]]) if state_bounds is None else state_bounds
    return Plan(
        integrator=int(spec.integrator), substeps=spec.substeps, dt=spec.dt, trials=trials,
        y_d=contiguous(reference.y_d), time_terms=packed.time_terms,
        additive=packed.additive, state_bounds=contiguous(bounds),
        x0_bound=draw_bound("x0_bound", x0_bound, 2), noise_bound=draw_bound("noise_bound", noise_bound, 2),
        initial_error=bool(initial_error),
        noise=bool(noise), record=int(record),
    )  # fmt: skip


# =============================================================================================
# One run: the signature and result of run_trials
# =============================================================================================
def run_trials_fast(
    system: RobotPlant, controller: CILC, reference: Reference, trials: int, *, x0: Any = None, x0_bound: Any = 0.0,
    noise_bound: Any = 0.0, disturbance: Any = None, seed: int = 0, memory: LearningMemory | None = None,
    initial_error: bool = True, noise: bool = True, disturb: bool = True, state_bounds: Any = None,
) -> TrialResults:  # fmt: skip
    """:func:`tractionlab.run_trials`, compiled, for one run of the robot: the same arguments, draws and result.

    Parameters
    ----------
    system : RobotPlant
        The robot's leg (Euler or RK4, any ``substeps``).
    controller : CILC
        With a LinearFeedback (eq. 50), a PID or no feedback.
    reference : Reference
        ``y_d (N + 1, 2)``.
    trials : int
        Number of trials (>= 1).
    x0 : array_like, optional
        One nominal initial state ``(2,)``, rad and rad/s (default ``y_d(0)``; many: :func:`run_batch`).
    x0_bound, noise_bound : float or array_like
        ``b_x0`` and ``b_v``, rad and rad/s: the initial-state error ``U(-b_x0, b_x0)`` and the
        output noise ``U(-b_v, b_v)``, fresh each trial.
    disturbance : array_like, optional
        The additive ``w(k)``, ``(N, 2)``, the same in every trial.
    seed : int
        Seed of the draws (:func:`tractionlab.trial_draws`).
    memory : LearningMemory, optional
        Resume from this memory (one run, ``N`` inputs); its ``trial`` count selects the draws.
    initial_error, noise, disturb : bool
        Switch the initial-state error, the output noise, the disturbance off (still drawn).
    state_bounds : array_like, optional
        ``(2, 2)`` lower and upper bound per state: trials that leave them are flagged.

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
    plant_spec(system)  # a NotCoveredError first for a plant the core does not cover
    _check_reference(reference)
    n = reference.n_steps
    x_nom = _nominal_state(reference, system.C) if x0 is None else v.last_axis("x0", x0, 2)
    if x_nom.shape != (2,):
        raise not_covered("x0", x_nom, "a single initial state (2,); use run_batch for many runs")
    packed = pack_runs([system], [controller], x_nom[None], n, additive(disturbance, n) if disturb else None)
    if memory is not None and not isinstance(memory, LearningMemory):
        raise ValidationError("memory", memory, "a tractionlab.LearningMemory or None")
    if memory is not None and (memory.batch_shape != () or memory.u_f.shape != (n, 1) or memory.e_prev.shape[-1] != 2):
        raise ValidationError("memory", memory.u_f.shape, f"a memory for one run of N = {n}, r = 1, m = 2")
    bounds = state_bounds_array(state_bounds, 2)
    seed = v.integer("seed", seed, minimum=0)
    start = 0 if memory is None else memory.trial
    plan = _plan(packed, reference, trials, Record.RESULT, x0_bound=x0_bound, noise_bound=noise_bound,
                 initial_error=initial_error, noise=noise, state_bounds=bounds)  # fmt: skip
    guard_on = bool(packed.runs.guard[0]["on"])
    mem = Memory.fresh(1, n) if memory is None else Memory.of(memory, guard_on)
    out = Outputs.allocate(1, trials, n, Record.RESULT)
    rng = streams([seed], skip=start * (2 + 2 * (n + 1)))  # the draws of trials start, start + 1, ...
    _kernels().run_lanes(rng, plan, packed.runs, packed.gains, mem, out)
    parameters = {
        "seed": seed, "trials": trials, "first_trial": start, "x0_bound": _listed(x0_bound),
        "noise_bound": _listed(noise_bound), "initial_error": initial_error, "noise": noise,
        "disturb": disturb and disturbance is not None, "dt": reference.dt, "n_steps": n,
        "state_bounds": None if bounds is None else bounds.tolist(),
    }  # fmt: skip
    return _trial_results(out, _learning_memory(mem, start + trials, guard_on), reference, x_nom, parameters)


def _trial_results(out: Outputs, memory: LearningMemory, reference: Reference, x_nom: np.ndarray,
                   parameters: dict[str, Any]) -> TrialResults:  # fmt: skip
    """The :class:`TrialResults` of lane 0 of the kernel's outputs (views, no copies)."""
    return TrialResults(
        t=reference.t.copy(), x=out.x[0], y=out.y[0], errors=out.errors[0], tracking_errors=out.tracking[0],
        u=out.u[0][..., None], u_f=out.u_f[0][..., None], u_b=out.u_b[0][..., None], mse=out.mse[0],
        rms=np.sqrt(out.mse[0]), max_error=out.max_error[0], tracking_mse=out.tracking_mse[0],
        learning_stopped=out.learning_stopped[0], bounds_exceeded=out.first_violation[0] >= 0,
        first_violation=out.first_violation[0], memory=memory,
        draws=TrialDraws(x0_error=out.x0_error[0], noise=out.noise[0]), x0=x_nom, parameters=parameters,
    )  # fmt: skip


def _learning_memory(mem: Memory, trial: int, guard_on: bool) -> LearningMemory:
    """The :class:`LearningMemory` after the kernel (lane 0); the guard's fields only with a guard."""
    base: dict[str, Any] = {"u_f": mem.u_f[0][:, None], "e_prev": mem.e[0], "u_b_prev": mem.u_b[0][:, None],
                            "trial": trial}  # fmt: skip
    if not guard_on:
        return LearningMemory(**base)
    return LearningMemory(**base, best_u_f=mem.best_u_f[0][:, None], best_score=np.array(mem.best_score[0]),
                          last_score=np.array(mem.last_score[0]), growth=np.array(mem.growth[0]),
                          stopped=np.array(mem.stopped[0]))  # fmt: skip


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
        Wall time of the simulation, s (packing, kernel and draws).
    peak_memory : int
        Peak of the memory traced by :mod:`tracemalloc` during the call, bytes (numpy arrays:
        tables, learning memories, outputs), if ``trace_memory``; else -1.
    max_rss : int
        The process's peak resident set size after the call (``resource.getrusage``), bytes.
    parameters : dict
        Trials, steps, chunk size, ``keep``, bounds, threads.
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
        """``mse[first trial] / mse[last trial]`` of one output per run, ``(B,)``.

        Parameters
        ----------
        output : int
            The output (0: ``gamma``, 1: ``gamma_dot``).

        Returns
        -------
        numpy.ndarray
            The ratio per run (dimensionless), ``(B,)``.
        """
        return self.mse[:, 0, output] / self.mse[:, -1, output]


def _as_list(name: str, value: Any, kind: type | tuple[type, ...]) -> list[Any]:
    if isinstance(value, kind):
        return [value]
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ValidationError(name, value, "one object or a sequence of them (one per run)")
    if len(value) == 0:
        raise ValidationError(name, value, "at least one")
    return list(value)


def _per_run(systems: Any, controllers: Any, seeds: Any) -> tuple[list[Any], list[Any], np.ndarray]:
    """The plant, controller and seed of each run (a single one is used for every run)."""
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
    return sys_list, ctrl_list, np.broadcast_to(seed_arr, (B,)).copy()


def _max_rss() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class _Traced:
    """``with _Traced(on) as t``: the peak of numpy's traced allocations inside, ``t.peak`` (-1 if off)."""

    def __init__(self, on: bool) -> None:
        self.on, self.peak, self._was, self._base = on, -1, False, 0

    def __enter__(self) -> _Traced:
        if self.on:
            self._was = tracemalloc.is_tracing()
            if not self._was:
                tracemalloc.start()
            tracemalloc.reset_peak()
            self._base = tracemalloc.get_traced_memory()[0]
        return self

    def __exit__(self, *exc: object) -> None:
        if self.on:
            self.peak = int(tracemalloc.get_traced_memory()[1] - self._base)
            if not self._was:
                tracemalloc.stop()


def run_batch(
    systems: RobotPlant | Sequence[RobotPlant], controllers: CILC | Sequence[CILC], reference: Reference, trials: int,
    *, seeds: int | Sequence[int] = 0, x0: Any = None, x0_bound: Any = 0.0, noise_bound: Any = 0.0,
    disturbance: Any = None, initial_error: bool = True, noise: bool = True, keep: Keep | str = Keep.SUMMARY,
    chunk: int = 32, trace_memory: bool = False, state_bounds: Any = None,
) -> BatchResult:  # fmt: skip
    """Many independent runs at once (gains, patients, seeds), over all CPU cores.

    Run ``b`` is ``run_trials(systems[b], controllers[b], reference, trials, seed=seeds[b], ...)``:
    the same draws, the same numbers (to rounding). A single plant, controller or seed is used
    for every run; the number of runs ``B`` is the longest sequence given.

    Parameters
    ----------
    systems, controllers : RobotPlant, CILC or sequences of them
        The plants (patients, disturbances; one integrator, ``substeps`` and ``dt`` for the
        batch) and controllers (eq. 17 with LinearFeedback (eq. 50), PID or no feedback).
    reference : Reference
        ``y_d (N + 1, 2)``.
    trials : int
        Trials per run.
    seeds : int or sequence of int
        The seed of each run (:func:`tractionlab.trial_draws`).
    x0 : array_like, optional
        Nominal initial states ``(2,)`` or ``(B, 2)``; default ``y_d(0)``.
    x0_bound, noise_bound : float or array_like
        ``b_x0`` and ``b_v``, rad and rad/s, as in :func:`tractionlab.run_trials` (the same for
        every run).
    disturbance : array_like, optional
        The additive ``w(k)``, ``(N, 2)``, the same in every trial and run.
    initial_error, noise : bool
        Switch the initial-state error or the output noise off (the draws are still made).
    keep : Keep or {"summary", "full"}
        ``"summary"``: only the per-trial summaries, memory ``O(threads * chunk)`` whatever
        ``B``; ``"full"``: also the trajectories, ``B * T * (N + 1) * 5 * 8`` bytes.
    chunk : int
        At most this many runs (rounded up to a multiple of four) go to a thread at a time;
        their learning memories, ``chunk * N * 48`` bytes, are held together (the random
        numbers are drawn inside the compiled loop and take no memory).
    trace_memory : bool
        Measure the peak of numpy's allocations with :mod:`tracemalloc` (slightly slower).
    state_bounds : array_like, optional
        ``(2, 2)`` lower and upper bound per state: the trials that leave them are flagged.

    Returns
    -------
    BatchResult
        The per-trial summaries of every run (and with ``keep="full"`` the trajectories), the
        seeds, the wall time and the memory used.

    Raises
    ------
    NotCoveredError
        For a plant or controller the fast core does not cover.
    """
    t_start = time.perf_counter()
    trials = v.integer("trials", trials, minimum=1)
    chunk = v.integer("chunk", chunk, minimum=1)
    keep = _keep(keep)
    sys_list, ctrl_list, seed_arr = _per_run(systems, controllers, seeds)
    with _Traced(trace_memory) as traced:
        packed, plan = _batch_plan(sys_list, ctrl_list, reference, trials, keep, x0=x0, x0_bound=x0_bound,
                                   noise_bound=noise_bound, disturbance=disturbance, initial_error=initial_error,
                                   noise=noise, state_bounds=state_bounds)  # fmt: skip
        out, threads = _run_groups(packed, plan, seed_arr, chunk)
    parameters = {"trials": trials, "n_steps": reference.n_steps, "runs": len(seed_arr), "chunk": chunk,
                  "keep": keep.value, "x0_bound": _listed(x0_bound), "noise_bound": _listed(noise_bound),
                  "initial_error": initial_error, "noise": noise, "threads": threads,
                  "state_bounds": None if state_bounds is None else plan.state_bounds.tolist()}  # fmt: skip
    return _batch_result(out, seed_arr, keep, time.perf_counter() - t_start, traced.peak, parameters)


def _batch_plan(systems: list[Any], controllers: list[Any], reference: Reference, trials: int, keep: Keep, *,
                x0: Any, x0_bound: Any, noise_bound: Any, disturbance: Any, initial_error: bool, noise: bool,
                state_bounds: Any) -> tuple[Packed, Plan]:  # fmt: skip
    """A batch's runs, checked and packed (the last repeated to fill the last group of lanes), and its plan."""
    plant_spec(systems[0])  # a NotCoveredError first for a plant the core does not cover
    _check_reference(reference)
    bounds = state_bounds_array(state_bounds, 2)
    n = reference.n_steps
    runs = _padded(systems, controllers, _nominal(x0, reference, len(systems)))
    packed = pack_runs(*runs, n, additive(disturbance, n))
    record = Record.TRAJECTORIES if keep == Keep.FULL else Record.SUMMARY
    return packed, _plan(packed, reference, trials, record, x0_bound=x0_bound, noise_bound=noise_bound,
                         initial_error=initial_error, noise=noise, state_bounds=bounds)  # fmt: skip


def _batch_result(out: Outputs, seeds: np.ndarray, keep: Keep, wall: float, peak: int, parameters: dict) -> BatchResult:
    """The :class:`BatchResult` of the first ``B = len(seeds)`` rows of the kernel's outputs (the rest is padding)."""
    B, full = len(seeds), keep == Keep.FULL

    def trajectory(a: np.ndarray) -> np.ndarray | None:
        return (a[:B] if a.ndim == 4 else a[:B, ..., None]) if full else None

    return BatchResult(
        mse=out.mse[:B], tracking_mse=out.tracking_mse[:B], max_error=out.max_error[:B],
        learning_stopped=out.learning_stopped[:B], bounds_exceeded=out.first_violation[:B] >= 0,
        first_violation=out.first_violation[:B], x=trajectory(out.x), u=trajectory(out.u), u_f=trajectory(out.u_f),
        u_b=trajectory(out.u_b), seeds=seeds, wall_time=wall, peak_memory=peak, max_rss=_max_rss(),
        parameters=parameters,
    )  # fmt: skip


def _lanes(runs: int) -> int:
    """Runs per loop: four interleaved in a batch, one alone."""
    return 1 if runs == 1 else LANES


def _nominal(x0: Any, reference: Reference, runs: int) -> np.ndarray:
    """The nominal initial state of each run ``(B, 2)``; default ``y_d(0)``."""
    if x0 is None:
        return np.broadcast_to(_nominal_state(reference, np.eye(2)), (runs, 2))
    x_nom = v.last_axis("x0", x0, 2)
    if x_nom.shape not in ((2,), (runs, 2)):
        raise ValidationError("x0", x_nom, f"an initial state (2,) or one per run ({runs}, 2)")
    return np.broadcast_to(x_nom, (runs, 2))


def _padded(systems: list[Any], controllers: list[Any], x_nom: np.ndarray) -> tuple[list[Any], list[Any], np.ndarray]:
    """The runs, the last one repeated to fill the last group of lanes (its copies' outputs are dropped)."""
    B = len(systems)
    pad = np.minimum(np.arange(_lanes(B) * math.ceil(B / _lanes(B))), B - 1)
    return [systems[i] for i in pad], [controllers[i] for i in pad], x_nom[pad]


def _run_groups(packed: Packed, plan: Plan, seeds: np.ndarray, chunk: int) -> tuple[Outputs, int]:
    """Run every group of lanes, tasks of at most ``chunk`` runs spread over the threads; the outputs, threads used."""
    rows, n = packed.runs.plant.shape[0], plan.y_d.shape[0] - 1
    lanes = _lanes(len(seeds))
    rng = streams(seeds[np.minimum(np.arange(rows), len(seeds) - 1)])  # the padding repeats the last run
    out = Outputs.allocate(rows, plan.trials, n, Record(plan.record))
    groups = rows // lanes
    per_task = lanes * max(1, min(math.ceil(chunk / lanes), math.ceil(groups / _threads())))
    tasks = [slice(a, min(a + per_task, rows)) for a in range(0, rows, per_task)]
    kernel = _kernels().run_lanes

    def task(sl: slice) -> None:
        memory = Memory.fresh(sl.stop - sl.start, n)
        for a in range(sl.start, sl.stop, lanes):
            group, local = slice(a, a + lanes), slice(a - sl.start, a - sl.start + lanes)
            kernel(rng[group], plan, packed.runs.rows(group), packed.gains, memory.rows(local), out.rows(group))

    threads = min(_threads(), len(tasks))
    if threads == 1:
        for sl in tasks:
            task(sl)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(task, tasks))
    return out, threads


# =============================================================================================
# One controller step (a real-time loop)
# =============================================================================================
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

    Attributes
    ----------
    feedback : numpy.ndarray
        The feedback's parameters as the kernel reads them (one record, ``(1,)``): the same
        feedback law, compiled once, as in :func:`run_trials_fast`.
    """

    feedback: np.ndarray

    def start(self) -> np.ndarray:
        """``Z(0) = 0``, ``(3,)``.

        Returns
        -------
        numpy.ndarray
            ``Z(0) = 0``, ``(3,)``.
        """
        return np.zeros(3)

    def step(self, u_f_k: float, e_k: Any, z: np.ndarray) -> FastStep:
        """``u(k)`` from ``u_f(k)``, ``e(k) = (e1, e2)`` and ``Z(k)``.

        Parameters
        ----------
        u_f_k : float
            The feedforward of this sample, ``u_f(k)``, N m.
        e_k : array_like
            The current error ``(e_gamma, e_gamma_dot)``, rad and rad/s.
        z : numpy.ndarray
            The feedback state ``Z(k)``, ``(3,)``.

        Returns
        -------
        FastStep
            ``u(k)``, ``u_f(k)``, ``u_b(k)`` (N m) and ``Z(k+1)``.
        """
        u, u_b, z_next = _kernels().control_step(self.feedback, float(u_f_k), float(e_k[0]), float(e_k[1]), z)
        return FastStep(u=u, u_f=float(u_f_k), u_b=u_b, z=z_next)


def fast_stepper(controller: CILC) -> FastStepper:
    """A :class:`FastStepper` for ``controller`` (raises :class:`NotCoveredError` if not covered).

    Parameters
    ----------
    controller : CILC
        A CILC with a LinearFeedback, a PID or no feedback, for one input.

    Returns
    -------
    FastStepper
        Its compiled step, already compiled (or loaded from the cache).
    """
    spec = controller_spec(controller, 1)
    stepper = FastStepper(feedback=spec.feedback.reshape(1).copy())
    stepper.step(0.0, (0.0, 0.0), stepper.start())  # compile (or load from the cache) now, not in the loop
    return stepper


# =============================================================================================
# Compilation ahead
# =============================================================================================
def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel; returns the seconds it took.

    The first call in a fresh environment compiles the kernel and the controller step (a few
    seconds) and writes the cache; later processes load them in about a second. Without it,
    each is compiled when first used.

    Returns
    -------
    float
        The seconds it took (wall clock).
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
    run_trials_fast(plant, CILC.paper(), ref, 1)  # one lane
    run_batch(plant, CILC.paper(), ref, 1, seeds=[0, 1])  # four lanes
    fast_stepper(CILC.paper())
    return time.perf_counter() - t0
