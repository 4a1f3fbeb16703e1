"""Run a sweep on Dask: a local cluster by default, or an existing cluster by its scheduler's address.

:func:`run_sweep` draws the population, opens (or resumes) the output folder, skips the chunks
already written, warms the compiled kernels on every worker, and submits the other chunks, a few
per worker at a time; each result is written as a Parquet file as soon as it arrives, so that a
sweep stopped at any moment resumes where it stopped. The client holds at most a few chunks'
results at a time and a worker one chunk: memory does not grow with the size of the sweep.

Workers must have one thread each (a chunk runs on one core; the compiled core's parallel
kernels are not meant to be entered from several threads of one process): the local cluster
has, and an existing cluster with more is refused (``dask worker --nthreads 1``). Dask is
imported only here, inside the functions (the ``sweep`` extra).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tractionlab.core.validation import ValidationError
from tractionlab.sweep.population import draw_population
from tractionlab.sweep.spec import SweepSpec
from tractionlab.sweep.store import SweepFolder, open_folder, require_pyarrow

__all__ = ["ChunkStat", "SweepRun", "run_sweep"]


@dataclass(frozen=True)
class ChunkStat:
    """How one chunk ran: its worker (``host:pid``), seconds (all, and in run_batch), peak RSS (bytes)."""

    index: int
    worker: str
    wall_time: float
    simulate_time: float
    max_rss: int


@dataclass(frozen=True, eq=False)
class SweepRun:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    folder : SweepFolder
    chunks : int
        Chunks of the sweep.
    skipped : int
        Chunks already written before this call (resumed).
    ran : list of ChunkStat
        The chunks run by this call, in the order they finished.
    workers : int
        Workers of the cluster (0 if nothing was left to run).
    wall_time : float
        Seconds of the whole call.
    warm_up_time : float
        Seconds from a connected cluster to warmed kernels on every worker.
    run_time : float
        Seconds from the first submitted chunk to the last written one.
    """

    folder: SweepFolder
    chunks: int
    skipped: int
    ran: list[ChunkStat] = field(default_factory=list)
    workers: int = 0
    wall_time: float = 0.0
    warm_up_time: float = 0.0
    run_time: float = 0.0

    @property
    def peak_rss(self) -> dict[str, int]:
        """The largest peak RSS seen per worker process, bytes."""
        out: dict[str, int] = {}
        for s in self.ran:
            out[s.worker] = max(out.get(s.worker, 0), s.max_rss)
        return out


def _dask() -> Any:
    try:
        from tractionlab.sweep import _dask
    except ImportError as err:
        raise ValidationError(
            "sweep", f"{err.name} missing", "the sweep extra installed: pip install 'tractionlab[sweep]'"
        ) from None
    return _dask


def run_sweep(
    spec: SweepSpec,
    out: str | os.PathLike[str],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    cache: str | os.PathLike[str] | None = None,
    progress: bool = False,
    on_chunk: Callable[[ChunkStat], None] | None = None,
) -> SweepRun:
    """Run (or resume) ``spec`` into the folder ``out``.

    Parameters
    ----------
    spec : SweepSpec
        The sweep (:func:`tractionlab.load_sweep`).
    out : path
        The output folder (new, empty, or this same sweep's, to resume).
    scheduler : str, optional
        Address of an existing cluster's scheduler (``tcp://host:8786``); default: a local cluster.
    workers : int, optional
        Processes of the local cluster (default: one per core). Not with ``scheduler``.
    cache : path, optional
        Folder of the local workers' numba caches (default ``~/.cache/tractionlab/numba-workers``).
    progress : bool
        Show a progress bar (tqdm, on stderr).
    on_chunk : callable, optional
        Called with each written chunk's :class:`ChunkStat`.

    Returns
    -------
    SweepRun
        The folder, the chunks run and skipped, and the timings (s).
    """
    t0 = time.perf_counter()
    if scheduler is not None and workers is not None:
        raise ValidationError("--workers", workers, "no --workers with --scheduler (the cluster has its own)")
    if workers is not None and not (isinstance(workers, int) and 1 <= workers <= 4096):
        raise ValidationError("--workers", workers, "a number of worker processes in [1, 4096]")
    require_pyarrow()  # before anything is written: without the sweep extra, one line and nothing else
    folder = open_folder(out, spec)
    todo = [i for i in range(len(folder.bounds)) if i not in folder.done()]
    run = SweepRun(folder=folder, chunks=len(folder.bounds), skipped=len(folder.bounds) - len(todo))
    if not todo:
        return SweepRun(folder=folder, chunks=run.chunks, skipped=run.skipped, wall_time=time.perf_counter() - t0)
    dk = _dask()
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        context = dk.local_cluster(n, None if cache is None else Path(cache))
    else:
        context = _connect(dk, scheduler)
    with context as client:
        stats, n_workers, warm_time, run_time = _run(dk, client, spec, folder, todo, progress, on_chunk)
    return SweepRun(
        folder=folder, chunks=run.chunks, skipped=run.skipped, ran=stats, workers=n_workers,
        wall_time=time.perf_counter() - t0, warm_up_time=warm_time, run_time=run_time,
    )  # fmt: skip


def _connect(dk: Any, address: str) -> Any:
    try:
        return dk.Client(address, timeout=30)
    except (OSError, TimeoutError) as err:
        raise ValidationError("--scheduler", address, f"the address of a running Dask scheduler ({err})") from None


def _run(dk: Any, client: Any, spec: SweepSpec, folder: SweepFolder, todo: list[int], progress: bool,
         on_chunk: Callable[[ChunkStat], None] | None) -> tuple[list[ChunkStat], int, float, float]:  # fmt: skip
    from distributed import as_completed
    from tqdm import tqdm

    info = client.scheduler_info(n_workers=-1)["workers"]
    if not info:
        raise ValidationError("--scheduler", client.scheduler.address, "a cluster with at least one worker")
    threads = {w["nthreads"] for w in info.values()}
    if threads != {1}:
        raise ValidationError("--scheduler", client.scheduler.address, f"workers of one thread each, got {threads}")
    t_warm = time.perf_counter()
    client.register_plugin(dk.WarmUp(spec.theory))
    t_run = time.perf_counter()
    population = draw_population(spec.population)
    window = 2 * len(info) + 2  # chunks in flight: every worker busy, the client holds a few results
    pending = list(reversed(todo))

    def submit() -> Any:
        i = pending.pop()
        lo, hi = folder.bounds[i]
        key = f"tractionlab-sweep-{spec.fingerprint[:12]}-{i}"
        return client.submit(dk.task, spec, population.take(lo, hi), i, key=key, pure=False, retries=1)

    stats: list[ChunkStat] = []
    bar = tqdm(total=len(folder.bounds), initial=len(folder.bounds) - len(todo), unit="chunk", disable=not progress)
    with bar:
        futures = as_completed([submit() for _ in range(min(window, len(pending)))])
        for fut in futures:
            result = fut.result()
            fut.release()
            folder.write_chunk(result)
            stat = ChunkStat(result.index, result.worker, result.wall_time, result.simulate_time, result.max_rss)
            stats.append(stat)
            bar.update(1)
            if on_chunk is not None:
                on_chunk(stat)
            del result
            if pending:
                futures.add(submit())
    return stats, len(info), t_run - t_warm, time.perf_counter() - t_run
