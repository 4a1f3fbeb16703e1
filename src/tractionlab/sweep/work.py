"""The work of a sweep: chunks of patients, and one chunk run on the compiled core.

A chunk is a range of patients; its runs are every patient of the range with every gain point
of every controller, patient after patient (run ``r = i G + g``), made by one call of
:func:`tractionlab.run_batch` (``keep="summary"``, so a task's memory does not grow with the
chunk's trials or samples beyond the summaries). Patient ``i`` runs with seed ``spec.seed + i``
for every gain point: each patient's initial-state errors and noise are the same for every
controller (as in the paper's comparisons), and the numbers of a run do not depend on the chunk
it is in, on the chunk size or on the worker.

The result of a chunk is a :class:`ChunkResult`: one row per patient x controller x gain x trial
(the layout of the Parquet files), as columns of numpy arrays, so that a worker needs no Parquet
library and the result it sends back is small.
"""

from __future__ import annotations

import os
import resource
import socket
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from tractionlab.control.convergence import analyze_convergence
from tractionlab.control.ilc import CILC
from tractionlab.model.dynamics import Disturbance, LegPlant
from tractionlab.model.robot import AnthropometryWarning
from tractionlab.model.systems import Reference, RobotPlant, robot_system, sine_reference
from tractionlab.sim.fast import run_batch
from tractionlab.sweep.population import Population
from tractionlab.sweep.spec import ControllerKind, GainPoint, SweepSpec

__all__ = ["ANALYSIS_STEPS", "STEPS_PER_CHUNK", "ChunkResult", "chunk_bounds", "chunk_size", "peak_rss", "run_chunk"]

#: Plant samples (trials x steps summed over a chunk's runs) that the automatic chunk size aims
#: at: about 2 s of one core on the compiled core, so that a task's scheduling (a few ms) and
#: its Parquet write stay well under 1 % of it.
STEPS_PER_CHUNK = 10_000_000
#: What one convergence analysis costs, in plant samples of the same time (about 0.5 s).
ANALYSIS_STEPS = 2_500_000
#: The automatic chunk size never exceeds this many patients.
MAX_CHUNK_PATIENTS = 2000


def chunk_size(spec: SweepSpec) -> int:
    """Choose the patients per chunk: ``spec.chunk_patients``, or about :data:`STEPS_PER_CHUNK` of work.

    It depends on the sweep file alone (not on the workers), so that a resumed sweep has the
    chunks of the first run.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.

    Returns
    -------
    int
        Patients per chunk (>= 1).
    """
    if spec.chunk_patients is not None:
        return spec.chunk_patients
    points = spec.points
    per_patient = len(points) * spec.trials * spec.n_steps
    if spec.theory:
        per_patient += ANALYSIS_STEPS * sum(p.kind is ControllerKind.CILC for p in points)
    return int(min(MAX_CHUNK_PATIENTS, max(1, round(STEPS_PER_CHUNK / per_patient))))


def chunk_bounds(spec: SweepSpec) -> list[tuple[int, int]]:
    """The chunks ``(first patient, last patient + 1)``, in order.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.

    Returns
    -------
    list of tuple of int
        ``(lo, hi)`` per chunk.
    """
    n = chunk_size(spec)
    size = spec.population.size
    return [(lo, min(size, lo + n)) for lo in range(0, size, n)]


@dataclass(frozen=True, eq=False)
class ChunkResult:
    """The rows of one chunk (one per patient x controller x gain x trial) and how it ran.

    Attributes
    ----------
    index : int
        The chunk's number.
    columns : dict of str to numpy.ndarray
        The Parquet columns (see :data:`tractionlab.sweep.store.COLUMNS`), each ``(rows,)``.
    wall_time : float
        Seconds the chunk took on its worker (building, simulating, analysing).
    simulate_time : float
        Of which in :func:`tractionlab.run_batch`, s.
    max_rss : int
        The worker process's peak resident set size after the chunk, bytes (:func:`peak_rss`).
    worker : str
        ``host:pid`` of the process that ran it.
    """

    index: int
    columns: dict[str, np.ndarray]
    wall_time: float
    simulate_time: float
    max_rss: int
    worker: str = field(default="")

    @property
    def rows(self) -> int:
        """Number of rows."""
        return int(next(iter(self.columns.values())).shape[0])


def peak_rss() -> int:
    """Read this process's peak resident set size, bytes.

    On Linux ``VmHWM`` of ``/proc/self/status``: ``getrusage``'s ``ru_maxrss`` survives
    ``execve``, so a spawned worker would report its parent's peak if that was larger.
    Elsewhere ``ru_maxrss``.

    Returns
    -------
    int
        Bytes.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def scaled_disturbance(base: Disturbance, level: float) -> Disturbance:
    """``T_d`` with its torques (viscous, Coulomb, bias, periodic) multiplied by ``level``."""
    return replace(
        base, viscous=level * base.viscous, coulomb=level * base.coulomb, bias=level * base.bias,
        amplitude=level * base.amplitude,
    )  # fmt: skip


def reference_of(spec: SweepSpec) -> Reference:
    """The sweep's reference ``gamma_d = amplitude sin(2 pi t / period)``."""
    return sine_reference(spec.amplitude, spec.period, dt=spec.dt, n_steps=spec.n_steps)


@dataclass(frozen=True, eq=False)
class ChunkRuns:
    """The arguments of :func:`tractionlab.run_batch` for a chunk: run ``r = i G + g``."""

    systems: list[RobotPlant]
    controllers: list[CILC]
    seeds: list[int]
    points: tuple[GainPoint, ...]
    by_point: list[CILC]
    disturbances: list[Disturbance]


def chunk_runs(spec: SweepSpec, patients: Population) -> ChunkRuns:
    """Plants, controllers and seeds of every run of ``patients`` (patient-major)."""
    points = spec.points
    by_point = [spec.controller(p.controller).build(p, spec.dt) for p in points]
    systems: list[RobotPlant] = []
    disturbances: list[Disturbance] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)  # de Leva legs; the sweep records them
        for i in range(patients.size):
            dist = scaled_disturbance(spec.disturbance, float(patients.disturbance_level[i]))
            leg = LegPlant(patients.robot(i), alpha=spec.alpha, disturbance=dist)
            plant = RobotPlant(leg, dt=spec.dt, method=spec.plant.value, substeps=spec.substeps)
            systems += [plant] * len(points)
            disturbances.append(dist)
    seeds = [spec.seed + int(i) for i in patients.index for _ in points]
    return ChunkRuns(systems, by_point * patients.size, seeds, points, by_point, disturbances)


def _theory(spec: SweepSpec, patients: Population, runs: ChunkRuns, reference: Reference) -> dict[str, np.ndarray]:
    """:func:`tractionlab.analyze_convergence` for each patient x CILC gain point (NaN / "" for the others)."""
    n = patients.size * len(runs.points)
    out = {k: np.full(n, np.nan) for k in ("spectral_radius", "norm_2", "rho_max", "transient_growth")}
    codes = np.full(n, "", dtype=object)
    if spec.theory:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AnthropometryWarning)
            for i in range(patients.size):
                model = robot_system(patients.robot(i), alpha=spec.alpha, dt=spec.dt, disturbance=runs.disturbances[i])
                for g, point in enumerate(runs.points):
                    if point.kind is not ControllerKind.CILC:
                        continue
                    rep = analyze_convergence(model, runs.by_point[g], reference, trials=spec.trials,
                                              window=spec.window, windows=spec.windows)  # fmt: skip
                    r = i * len(runs.points) + g
                    codes[r] = rep.code
                    out["spectral_radius"][r], out["norm_2"][r] = rep.spectral_radius, rep.norm_2
                    out["rho_max"][r], out["transient_growth"][r] = rep.rho_max, rep.transient_growth
    return {**out, "theory": codes.astype(str)}


def run_chunk(spec: SweepSpec, patients: Population, index: int = 0) -> ChunkResult:
    """Simulate (and analyse) every run of ``patients``; the rows of the Parquet file of the chunk.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    patients : Population
        The chunk's patients.
    index : int
        The chunk's index (in its rows).

    Returns
    -------
    ChunkResult
        The chunk's rows (one per patient, gain point and trial) and its timings.
    """
    t0 = time.perf_counter()
    reference = reference_of(spec)
    runs = chunk_runs(spec, patients)
    t1 = time.perf_counter()
    batch = run_batch(
        runs.systems, runs.controllers, reference, spec.trials, seeds=runs.seeds,
        x0_bound=np.asarray(spec.initial_error), noise_bound=np.asarray(spec.noise), keep="summary",
    )  # fmt: skip
    simulate = time.perf_counter() - t1
    per_run = _theory(spec, patients, runs, reference)
    G, T = len(runs.points), spec.trials
    patient_cols = {
        "patient": patients.index, "sex": patients.sex, "body_mass": patients.body_mass, "height": patients.height,
        "spine_stiffness": patients.spine_stiffness, "disturbance_level": patients.disturbance_level,
    }  # fmt: skip
    legs = [patients.patient(i).leg for i in range(patients.size)]
    patient_cols |= {
        "leg_mass": np.array([leg.mass for leg in legs]), "leg_length": np.array([leg.length for leg in legs]),
        "leg_inertia": np.array([leg.inertia for leg in legs]), "leg_com": np.array([leg.com_distance for leg in legs]),
    }  # fmt: skip
    point_cols = {
        "controller": np.array([p.controller for p in runs.points]), "gain": np.array([p.index for p in runs.points]),
        "gain_label": np.array([p.label for p in runs.points]), "l1": np.array([p.l1 for p in runs.points]),
        "l2": np.array([p.l2 for p in runs.points]), "lam": np.array([p.lam for p in runs.points]),
        "kp": np.array([p.kp for p in runs.points]), "ki": np.array([p.ki for p in runs.points]),
        "kd": np.array([p.kd for p in runs.points]),
    }  # fmt: skip
    cols: dict[str, np.ndarray] = {k: np.repeat(c, G * T) for k, c in patient_cols.items()}
    cols |= {k: np.tile(np.repeat(c, T), patients.size) for k, c in point_cols.items()}
    cols["seed"] = np.repeat(batch.seeds, T)
    cols |= {k: np.repeat(c, T) for k, c in per_run.items()}
    cols["trial"] = np.tile(np.arange(1, T + 1, dtype=np.int64), patients.size * G)
    for name, arr in (("mse", batch.tracking_mse), ("measured_mse", batch.mse), ("max_error", batch.max_error)):
        cols[f"{name}_x1"], cols[f"{name}_x2"] = arr[..., 0].reshape(-1), arr[..., 1].reshape(-1)
    cols["learning_stopped"] = batch.learning_stopped.reshape(-1)
    return ChunkResult(
        index=index, columns=cols, wall_time=time.perf_counter() - t0, simulate_time=simulate,
        max_rss=peak_rss(),
        worker=f"{socket.gethostname()}:{os.getpid()}",
    )  # fmt: skip
