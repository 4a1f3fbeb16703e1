"""The Dask side of a sweep: a local cluster with one numba cache per worker, the warm-up, the task.

Imported only when a sweep runs (``import tractionlab`` never imports Dask).

**numba's cache, one per worker.** Parallel writes to one numba cache are a known crash, so each
worker of the local cluster gets its own ``NUMBA_CACHE_DIR``, ``<cache>/worker-<slot>``. The
variable must be set before the worker imports tractionlab (numba picks a function's cache
folder when the function is defined), and a spawned worker may import it before any of its
own code runs (when it re-imports the parent's main module, e.g. the ``tractionlab`` command),
so the workers are started one at a time, each with the variable set in the environment it
inherits (and again in its Nanny's ``env``). A slot is locked (``fcntl.flock``) by the process
that runs the cluster, so two sweeps on one machine never share one; a slot's cache is kept
from one sweep to the next, so the kernels are compiled once per slot.

**Warm-up.** A worker plugin compiles (or loads) the kernels on every worker, those there at the
start and any that joins later, before it runs a task. Workers of an existing cluster that share
one cache folder on one host warm up one at a time (a lock file next to the system's temporary
files): the first compiles and writes, the others only read.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import hashlib
import logging
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import dask
from distributed import Client, LocalCluster
from distributed.diagnostics.plugin import WorkerPlugin

from tractionlab.sweep.population import Population
from tractionlab.sweep.spec import SweepSpec
from tractionlab.sweep.work import ChunkResult, run_chunk

__all__ = ["WarmUp", "local_cluster", "task"]

#: Environment of every worker process: one thread for numba and the BLAS.
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Dask configuration of the local cluster's workers (a nanny hands its process's configuration to
#: its worker): a worker keeps its last ``low-level-log-length`` task events (1000 by default), each
#: with its task's arguments, about 200 kB a chunk, so its memory would grow by up to 200 MB over its
#: first 1000 chunks; 20 of them are enough to debug a chunk.
WORKER_CONFIG = {"distributed.admin.low-level-log-length": 20}


def _cache_key() -> str:
    """Where this process's numba cache is: ``NUMBA_CACHE_DIR`` or next to the compiled core."""
    explicit = os.environ.get("NUMBA_CACHE_DIR")
    if explicit:
        return os.path.abspath(explicit)
    import tractionlab.sim.fast as fast

    return os.path.dirname(os.path.abspath(fast.__file__))


def warm(theory: bool) -> float:
    """Compile or load the kernels in this process (one process per cache folder at a time); seconds."""
    from tractionlab.sim.fast import warm_up

    t0 = time.perf_counter()
    digest = hashlib.sha1(_cache_key().encode()).hexdigest()[:16]
    lock = Path(tempfile.gettempdir()) / f"tractionlab-numba-{digest}.lock"
    with lock.open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            warm_up()
            if theory:
                _warm_analysis()
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
    return time.perf_counter() - t0


def _warm_analysis() -> None:
    from tractionlab.control.convergence import analyze_convergence
    from tractionlab.control.ilc import CILC
    from tractionlab.model.patient import Patient
    from tractionlab.model.systems import robot_system, sine_reference

    model = robot_system(Patient(70.0, 1.7, "male").robot())
    analyze_convergence(model, CILC.paper(), sine_reference(n_steps=20), trials=2, window=8, windows=1)


class WarmUp(WorkerPlugin):
    """Warm the compiled kernels on each worker before its first task.

    Parameters
    ----------
    theory : bool
        Also warm the convergence analysis' kernel (a sweep with ``[analysis] theory``).
    """

    name = "tractionlab-sweep-warm-up"

    def __init__(self, theory: bool) -> None:
        self.theory = theory

    def setup(self, worker: Any) -> None:
        """Run on each worker when it starts or when the plugin is registered.

        Parameters
        ----------
        worker : distributed.Worker
            The worker (not used: the warm-up runs in its process).
        """
        warm(self.theory)


def task(spec: SweepSpec, patients: Population, index: int) -> ChunkResult:
    """One chunk on a worker: one numba thread (the worker is one core), then :func:`run_chunk`.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    patients : Population
        The chunk's patients.
    index : int
        The chunk's index.

    Returns
    -------
    ChunkResult
        The chunk's rows and its timings.
    """
    import numba

    numba.set_num_threads(1)
    return run_chunk(spec, patients, index)


def default_cache() -> Path:
    """The folder of the workers' numba caches: ``$XDG_CACHE_HOME`` (or ``~/.cache``)/tractionlab/numba-workers."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tractionlab" / "numba-workers"


def _claim_slots(base: Path, n: int, stack: contextlib.ExitStack) -> list[Path]:
    """``n`` cache folders under ``base`` that no other running sweep holds, locked until ``stack`` closes."""
    base.mkdir(parents=True, exist_ok=True)
    slots: list[Path] = []
    i = 0
    while len(slots) < n:
        path = base / f"worker-{i}"
        path.mkdir(exist_ok=True)
        fh: IO[str] = stack.enter_context((path / ".lock").open("a"))
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            slots.append(path)
        except BlockingIOError:
            pass
        i += 1
    return slots


@contextlib.contextmanager
def _environ(values: dict[str, str]) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, value in old.items():
            if value is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = value


@contextlib.contextmanager
def local_cluster(workers: int, cache: Path | None = None) -> Iterator[Client]:
    """A ``LocalCluster`` of ``workers`` processes of one thread, each with its numba cache; its client.

    Parameters
    ----------
    workers : int
        Worker processes (one thread each).
    cache : pathlib.Path, optional
        Folder of the workers' numba caches (default ``~/.cache/tractionlab/numba-workers``).

    Yields
    ------
    distributed.Client
        The client of the running cluster (cluster and client are closed on exit).
    """
    with contextlib.ExitStack() as stack:
        slots = _claim_slots(cache or default_cache(), workers, stack)
        stack.enter_context(dask.config.set(WORKER_CONFIG))
        envs = {i: {**WORKER_ENV, "NUMBA_CACHE_DIR": str(slot)} for i, slot in enumerate(slots)}

        class _Cluster(LocalCluster):
            def new_worker_spec(self) -> dict[Any, Any]:
                out = super().new_worker_spec()
                for name, spec in out.items():
                    spec = copy.deepcopy(spec)
                    spec.setdefault("options", {})["env"] = envs[int(name)]
                    out[name] = spec
                return out

        options = {"threads_per_worker": 1, "processes": True, "dashboard_address": None, "silence_logs": logging.ERROR}
        cluster = stack.enter_context(_Cluster(n_workers=0, **options))
        client = stack.enter_context(Client(cluster))
        for i in range(workers):
            with _environ(envs[i]):  # inherited by the spawned process, before it imports anything
                cluster.scale(i + 1)
                client.wait_for_workers(i + 1, timeout=300)
        yield client
