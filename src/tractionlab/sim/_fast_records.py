"""The fast core's records: the parameters its compiled kernel reads, packed from tractionlab's objects.

:mod:`tractionlab.sim._fast_kernels` runs ``L`` runs side by side ("lanes"). It reads

* a :class:`Plan`: what every run of a call shares (integrator, the reference, the time term of
  ``T_d``, the additive disturbance, the bounds of the draws, what to record);
* :class:`Runs`: one row per lane, with the lane's plant (a :data:`PLANT` record), feedback
  (:data:`FEEDBACK`), learning guard (:data:`GUARD`) and the indices of its tables;
* :class:`Gains`: the tables ``L(k)`` and ``lam(k)`` of eq. (17), one per distinct controller;
* :class:`Memory`: each lane's learning memory and the last trial's errors (updated in place);
* :class:`Outputs`: the per-trial summaries and, as :class:`Record` says, trajectories.

The records are numpy structured scalars (numba reads their fields by name); the containers are
named tuples of arrays (numba passes them as one argument). This module imports no numba.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from tractionlab.control.ilc import CILC, PID, LearningGuard, LearningMemory, LinearFeedback, NoFeedback
from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.systems import RobotPlant

__all__: list[str] = []  # private: tractionlab.sim.fast is the public face


class NotCoveredError(ValidationError):
    """A configuration the fast core does not cover; use :func:`tractionlab.run_trials` for it."""


NotCoveredError.__module__ = "tractionlab.sim.fast"  # where users import it from


class Integrator(enum.IntEnum):
    """How the kernel integrates the leg (``RobotPlant.method``)."""

    EULER = 0  # LegPlant.euler_step, eq. (48)
    RK4 = 1  # LegPlant.rk4_step, with substeps


#: ``RobotPlant.method`` -> :class:`Integrator` (an explicit mapping: an unknown method is refused).
INTEGRATORS = {"euler": Integrator.EULER, "rk4": Integrator.RK4}


class FeedbackKind(enum.IntEnum):
    """The feedback ``u_b`` of a :class:`tractionlab.CILC` the kernel computes."""

    NONE = 0
    LINEAR = 1  # LinearFeedback, eq. (50)
    PID = 2  # tractionlab.PID, with its actuator limit and anti-windup


class Record(enum.IntEnum):
    """What the kernel writes besides the per-trial summaries (each level includes the lower ones)."""

    SUMMARY = 0  # MSE, tracking MSE, max error, learning stopped, first violation
    TRAJECTORIES = 1  # also x, u, u_f, u_b per trial (run_batch keep="full")
    RESULT = 2  # also y, errors, tracking errors and the raw draws (a TrialResults)


#: The leg (LegPlant.acceleration): inertia I (kg m^2), m g d sin(alpha) (N m), and T_d's
#: viscous (N m s/rad), Coulomb (N m), Coulomb velocity (rad/s) and bias (N m) terms.
PLANT = np.dtype(
    [("inertia", "f8"), ("mgd_sin_alpha", "f8"), ("viscous", "f8"), ("coulomb", "f8"),
     ("coulomb_velocity", "f8"), ("bias", "f8")]
)  # fmt: skip
#: The feedback: its kind, eq. (50)'s L2 and L3 (per output), the PID's kp, ki, kd, dt (s), u_max (N m).
FEEDBACK = np.dtype(
    [("kind", "i8"), ("l2_0", "f8"), ("l2_1", "f8"), ("l3_0", "f8"), ("l3_1", "f8"), ("kp_0", "f8"),
     ("kp_1", "f8"), ("ki_0", "f8"), ("ki_1", "f8"), ("kd_0", "f8"), ("kd_1", "f8"), ("dt", "f8"), ("u_max", "f8")]
)  # fmt: skip
#: The learning guard: on or off, its patience (trials) and the per-output weights of its score.
GUARD = np.dtype([("on", "?"), ("patience", "i8"), ("weight_0", "f8"), ("weight_1", "f8")])


class Plan(NamedTuple):
    """What every lane of a kernel call shares.

    ``y_d (N + 1, 2)``; ``time_terms (n_td, N, substeps, 3)``, the time term of ``T_d`` at the
    times the integrator evaluates it; ``additive (n_w, N, 2)``, the disturbance ``w(k)``;
    ``state_bounds (2, 2)``; ``x0_bound``, ``noise_bound`` ``(2,)`` (``b_x0``, ``b_v``);
    ``record``: a :class:`Record` value.
    """

    integrator: int
    substeps: int
    dt: float
    trials: int
    y_d: np.ndarray
    time_terms: np.ndarray
    additive: np.ndarray
    state_bounds: np.ndarray
    x0_bound: np.ndarray
    noise_bound: np.ndarray
    initial_error: bool
    noise: bool
    record: int


class Runs(NamedTuple):
    """One row per run: nominal ``x0 (B, 2)``, table indices ``(B,)`` (additive -1: none), records ``(B,)``."""

    x_nom: np.ndarray
    time_term: np.ndarray
    additive: np.ndarray
    gains: np.ndarray
    plant: np.ndarray
    feedback: np.ndarray
    guard: np.ndarray

    def rows(self, sl: slice) -> Runs:
        """The runs ``sl`` (a group of lanes)."""
        return Runs(*(a[sl] for a in self))


class Gains(NamedTuple):
    """The learning gains of eq. (17) per distinct controller: ``L (n, N, 2)``, ``lam (n, N)``."""

    L: np.ndarray
    lam: np.ndarray


class Memory(NamedTuple):
    """Each lane's learning memory (``u_f``, the guard's) and its last trial's ``e (B, N + 1, 2)``, ``u_b (B, N)``."""

    u_f: np.ndarray
    best_u_f: np.ndarray
    best_score: np.ndarray
    last_score: np.ndarray
    growth: np.ndarray
    stopped: np.ndarray
    e: np.ndarray
    u_b: np.ndarray

    @classmethod
    def fresh(cls, rows: int, n: int) -> Memory:
        """A fresh memory (``u_f = 0``, no best score yet) for ``rows`` lanes."""
        return cls(u_f=np.zeros((rows, n)), best_u_f=np.zeros((rows, n)), best_score=np.full(rows, np.inf),
                   last_score=np.full(rows, np.inf), growth=np.zeros(rows, dtype=np.int64),
                   stopped=np.zeros(rows, dtype=np.bool_), e=np.empty((rows, n + 1, 2)),
                   u_b=np.empty((rows, n)))  # fmt: skip

    @classmethod
    def of(cls, memory: LearningMemory, guard_on: bool) -> Memory:
        """One lane resuming from ``memory`` (without a guard a loaded ``stopped`` means nothing, as in run_trials)."""
        n = memory.u_f.shape[0]
        # LearningMemory fills every field when it is built
        assert memory.best_u_f is not None and memory.best_score is not None and memory.last_score is not None
        assert memory.growth is not None and memory.stopped is not None

        def row(a: Any, dtype: Any = float) -> np.ndarray:  # a copy: the kernel updates it in place
            return np.array(np.reshape(a, (1, -1)), dtype=dtype, order="C")

        return cls(u_f=row(memory.u_f[:, 0]), best_u_f=row(memory.best_u_f[:, 0]), best_score=row(memory.best_score)[0],
                   last_score=row(memory.last_score)[0], growth=row(memory.growth, np.int64)[0],
                   stopped=row(np.logical_and(memory.stopped, guard_on), np.bool_)[0], e=np.empty((1, n + 1, 2)),
                   u_b=np.empty((1, n)))  # fmt: skip

    def rows(self, sl: slice) -> Memory:
        """The lanes ``sl`` (views)."""
        return Memory(*(a[sl] for a in self))


class Outputs(NamedTuple):
    """What the kernel writes, one row per lane.

    Always ``mse``, ``tracking_mse``, ``max_error`` ``(B, T, 2)``, ``learning_stopped``,
    ``first_violation`` ``(B, T)``; with :attr:`Record.TRAJECTORIES` also ``x (B, T, N + 1, 2)``
    and ``u``, ``u_f``, ``u_b`` ``(B, T, N)``; with :attr:`Record.RESULT` also ``y``, ``errors``,
    ``tracking`` ``(B, T, N + 1, 2)`` and the raw draws ``x0_error (B, T, 2)``, ``noise (B, T, N + 1, 2)``.
    Arrays not recorded have a zero-length trial axis.
    """

    mse: np.ndarray
    tracking_mse: np.ndarray
    max_error: np.ndarray
    learning_stopped: np.ndarray
    first_violation: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_f: np.ndarray
    u_b: np.ndarray
    y: np.ndarray
    errors: np.ndarray
    tracking: np.ndarray
    x0_error: np.ndarray
    noise: np.ndarray

    @classmethod
    def allocate(cls, rows: int, trials: int, n: int, record: Record) -> Outputs:
        """Empty outputs for ``rows`` lanes, ``trials`` trials of ``N = n`` steps, recording ``record``.

        The float arrays are views of one buffer: one large allocation (which the kernel of the OS
        backs with huge pages) costs a fraction of the page faults of a dozen separate ones.
        """
        t_traj = trials if record >= Record.TRAJECTORIES else 0
        t_res = trials if record >= Record.RESULT else 0
        shapes = {
            "mse": (rows, trials, 2), "tracking_mse": (rows, trials, 2), "max_error": (rows, trials, 2),
            "x": (rows, t_traj, n + 1, 2), "u": (rows, t_traj, n), "u_f": (rows, t_traj, n), "u_b": (rows, t_traj, n),
            "y": (rows, t_res, n + 1, 2), "errors": (rows, t_res, n + 1, 2), "tracking": (rows, t_res, n + 1, 2),
            "x0_error": (rows, t_res, 2), "noise": (rows, t_res, n + 1, 2),
        }  # fmt: skip
        buffer = np.empty(sum(math.prod(shape) for shape in shapes.values()))
        arrays, offset = {}, 0
        for name, shape in shapes.items():
            arrays[name] = buffer[offset : offset + math.prod(shape)].reshape(shape)
            offset += math.prod(shape)
        return cls(**arrays, learning_stopped=np.empty((rows, trials), dtype=np.bool_),
                   first_violation=np.empty((rows, trials), dtype=np.int64))  # fmt: skip

    def rows(self, sl: slice) -> Outputs:
        """The lanes ``sl`` (views: the kernel writes into these arrays)."""
        return Outputs(*(a[sl] for a in self))


_MASK64 = (1 << 64) - 1


def streams(seeds: Sequence[int] | np.ndarray, skip: int = 0) -> np.ndarray:
    """Each seed's ``numpy.random.default_rng(seed)`` as the kernel draws from it, ``(B, 4)`` uint64.

    A row is the generator's PCG64 state ``(state >> 64, state & (2**64 - 1), inc >> 64, inc & ...)``,
    advanced by ``skip`` draws (one 64-bit step per ``random()``). The kernel steps it exactly as
    numpy does, so it draws the numbers :func:`tractionlab.trial_draws` draws.
    """
    out = np.empty((len(seeds), 4), dtype=np.uint64)
    for b, seed in enumerate(seeds):
        bit_generator = np.random.default_rng(int(seed)).bit_generator
        if type(bit_generator) is not np.random.PCG64:
            raise not_covered("seed", seed, "numpy.random.default_rng drawing from PCG64 (the kernel's generator)")
        if skip:
            bit_generator.advance(skip)
        state = bit_generator.state["state"]
        out[b] = (state["state"] >> 64, state["state"] & _MASK64, state["inc"] >> 64, state["inc"] & _MASK64)
    return out


def contiguous(arr: Any, dtype: Any = float) -> np.ndarray:
    """A C-contiguous, writeable array (one kernel signature for every call: no recompilation)."""
    out = np.ascontiguousarray(arr, dtype=dtype)
    return out if out.flags.writeable else out.copy()


# =============================================================================================
# Packing tractionlab's objects
# =============================================================================================
def not_covered(field_name: str, value: Any, what: str) -> NotCoveredError:
    """The error for a configuration outside the fast core's cover."""
    return NotCoveredError(field_name, value, f"{what} (the fast core covers RobotPlant with CILC; use run_trials)")


@dataclass(frozen=True, eq=False)
class PlantSpec:
    """A :class:`tractionlab.RobotPlant` as the kernel reads it: integrator, substeps, dt (s), a :data:`PLANT`
    record and the amplitude (N m), frequency (Hz) and phase (rad) of ``T_d``'s time term."""

    integrator: Integrator
    substeps: int
    dt: float
    row: np.ndarray
    td_key: tuple[float, float, float]


def plant_spec(system: Any) -> PlantSpec:
    """Pack a :class:`tractionlab.RobotPlant` (raises :class:`NotCoveredError` for anything else)."""
    if not isinstance(system, RobotPlant):
        raise not_covered("system", system, "a tractionlab.RobotPlant")
    if system.method not in INTEGRATORS:
        raise not_covered("system.method", system.method, f"one of {sorted(INTEGRATORS)}")
    lp = system.plant
    dist = lp.disturbance
    row = np.array((lp.robot.inertia, lp._mgd_sin_alpha, dist.viscous, dist.coulomb, dist.coulomb_velocity,
                    dist.bias), dtype=PLANT)  # fmt: skip
    integrator = INTEGRATORS[system.method]
    substeps = 1 if integrator == Integrator.EULER else int(system.substeps)
    return PlantSpec(integrator, substeps, float(system.dt), row, (dist.amplitude, dist.frequency, dist.phase))


@functools.lru_cache(maxsize=16)
def time_table(
    integrator: Integrator, substeps: int, dt: float, td_key: tuple[float, float, float], n: int
) -> np.ndarray:
    """``amplitude sin(2 pi f t + phase)`` at every time LegPlant evaluates it, ``(N, substeps, 3)`` (read-only).

    The times are those of :meth:`LegPlant.rk4_step` called at ``t = k dt`` (``tj``,
    ``tj + h / 2``, ``tj + h`` with ``tj = t + j h``, ``h = dt / substeps``), computed with the
    same expressions, so the table holds the very numbers the reference computes (Euler: ``t``).
    """
    amp, freq, phase = td_key
    t = np.arange(n) * dt
    if integrator == Integrator.EULER:
        times = t[:, None, None] * np.ones((1, 1, 3))
    else:
        h = dt / substeps
        tj = np.empty((n, substeps))
        for j in range(substeps):
            tj[:, j] = t + j * h  # the same float expressions: tj = t + j * h, then tj + 0.5 * h and tj + h
        times = np.stack([tj, tj + 0.5 * h, tj + h], axis=-1)
    table = amp * np.sin(2.0 * math.pi * freq * times + phase)
    table.flags.writeable = False
    return table


@dataclass(frozen=True, eq=False)
class ControllerSpec:
    """A :class:`tractionlab.CILC` as the kernel reads it: ``L (N, 2)``, ``lam (N,)`` and the records."""

    L: np.ndarray
    lam: np.ndarray
    feedback: np.ndarray
    guard: np.ndarray


def feedback_record(feedback: Any) -> np.ndarray:
    """Pack a CILC's feedback into a :data:`FEEDBACK` record (raises :class:`NotCoveredError` if not covered)."""
    rec = np.zeros((), dtype=FEEDBACK)
    if type(feedback) in (LinearFeedback, PID):
        feedback.state_size(2, 1)  # gains of shape (r, m) = (1, 2), the robot's, or a ValidationError
    if isinstance(feedback, NoFeedback):
        rec["kind"] = FeedbackKind.NONE
    elif type(feedback) is LinearFeedback:
        rec["kind"] = FeedbackKind.LINEAR
        rec["l2_0"], rec["l2_1"] = feedback.L2[0]
        rec["l3_0"], rec["l3_1"] = feedback.L3[0]
    elif type(feedback) is PID:
        rec["kind"] = FeedbackKind.PID
        rec["kp_0"], rec["kp_1"] = feedback.kp[0]
        rec["ki_0"], rec["ki_1"] = feedback.ki[0]
        rec["kd_0"], rec["kd_1"] = feedback.kd[0]
        rec["dt"] = feedback.dt
        rec["u_max"] = feedback.u_max[0]
    else:
        raise not_covered("controller.feedback", feedback, "LinearFeedback, PID or no feedback")
    return rec


def controller_spec(controller: Any, n: int) -> ControllerSpec:
    """Pack a :class:`tractionlab.CILC` for the robot (two outputs, one input) over ``N = n`` steps."""
    if type(controller) is not CILC:
        raise not_covered("controller", controller, "a tractionlab.CILC")
    L, lam = controller.gains(n, 2, 1)
    feedback = feedback_record(controller.feedback)
    guard = np.zeros((), dtype=GUARD)
    if isinstance(controller.guard, LearningGuard):
        weights = (1.0, 1.0) if controller.guard.weights is None else controller.guard.weights
        if len(weights) != 2:
            raise ValidationError("guard.weights", controller.guard.weights, "2 weights (one per output)")
        guard[()] = (True, controller.guard.patience, weights[0], weights[1])
    return ControllerSpec(L=contiguous(L[:, 0, :]), lam=contiguous(lam[:, 0, 0]), feedback=feedback, guard=guard)


def additive(disturbance: Any, n: int) -> np.ndarray | None:
    """The additive ``w(0..N-1)`` ``(N, 2)`` (an array or a function of ``k``), or None."""
    if disturbance is None:
        return None
    if callable(disturbance):
        arr = np.stack([np.asarray(disturbance(k), dtype=float) for k in range(n)])
    else:
        arr = v.finite_array("disturbance", disturbance)
    if arr.shape != (n, 2):
        raise ValidationError("disturbance", arr, f"w(0..N-1) of shape ({n}, 2) (or a function of k)")
    return arr


def unique(objs: Sequence[Any], pack: Any) -> tuple[list[Any], np.ndarray]:
    """Pack each distinct object once (by identity): the packs and the index of each object's pack."""
    ids: dict[int, int] = {}
    packs: list[Any] = []
    idx = np.empty(len(objs), dtype=np.int64)
    for i, o in enumerate(objs):
        if id(o) not in ids:
            ids[id(o)] = len(packs)
            packs.append(pack(o))
        idx[i] = ids[id(o)]
    return packs, idx


@dataclass(frozen=True, eq=False)
class Packed:
    """Everything the kernel reads about a set of runs but the draws: shared tables, gains and rows."""

    spec: PlantSpec
    time_terms: np.ndarray
    additive: np.ndarray
    gains: Gains
    runs: Runs


def pack_runs(
    systems: Sequence[Any], controllers: Sequence[Any], x_nom: np.ndarray, n: int, w: np.ndarray | None
) -> Packed:
    """Pack ``B`` runs (plant ``systems[b]``, controller ``controllers[b]``, nominal ``x_nom[b]``) of ``N = n`` steps.

    All plants must share one integrator, substeps and ``dt``; each distinct object is packed once.
    """
    plants, plant_idx = unique(systems, plant_spec)
    ctrls, ctrl_idx = unique(controllers, lambda c: controller_spec(c, n))
    spec = plants[0]
    td_keys: dict[tuple[float, float, float], int] = {}
    tables: list[np.ndarray] = []
    td_of_plant = np.empty(len(plants), dtype=np.int64)
    for i, ps in enumerate(plants):
        if (ps.integrator, ps.substeps, ps.dt) != (spec.integrator, spec.substeps, spec.dt):
            raise not_covered(f"systems[{i}]", ps, "plants of one integrator, substeps and dt in a batch")
        if ps.td_key not in td_keys:
            td_keys[ps.td_key] = len(tables)
            tables.append(time_table(ps.integrator, ps.substeps, ps.dt, ps.td_key, n))
        td_of_plant[i] = td_keys[ps.td_key]
    B = x_nom.shape[0]
    runs = Runs(
        x_nom=contiguous(x_nom), time_term=contiguous(td_of_plant[plant_idx], np.int64),
        additive=np.full(B, -1 if w is None else 0, dtype=np.int64), gains=contiguous(ctrl_idx, np.int64),
        plant=contiguous(np.stack([ps.row for ps in plants])[plant_idx], PLANT),
        feedback=contiguous(np.stack([c.feedback for c in ctrls])[ctrl_idx], FEEDBACK),
        guard=contiguous(np.stack([c.guard for c in ctrls])[ctrl_idx], GUARD),
    )  # fmt: skip
    gains = Gains(L=contiguous(np.stack([c.L for c in ctrls])), lam=contiguous(np.stack([c.lam for c in ctrls])))
    w_tab = contiguous(np.zeros((1, n, 2)) if w is None else w[None])
    return Packed(spec=spec, time_terms=contiguous(np.stack(tables)), additive=w_tab, gains=gains, runs=runs)
