"""Benchmark of ``tractionlab sweep`` (not a test): its overhead over run_batch, memory per worker, scaling.

The paper scenario (RK4 with 2 substeps, 6000 samples a trial, 10 trials, noise and initial
errors on) with the paper's CILC, on a population of the example's patients (``examples/sweep.toml``,
the analysis off: the comparison is of the same simulations):

* **overhead**: ``P`` patients through the sweep on a local cluster of ``W`` workers (one process
  per core), from the first submitted chunk to the last Parquet file written (``run_time``),
  and end to end (``wall_time``: cluster start, warm-up, population, Parquet), against
  :func:`tractionlab.run_batch` on the same cores in one process (numba threads = ``W``) on the
  same runs, plants built beforehand (their building is part of the sweep's chunks). Target:
  ``run_time`` at most 15 % above run_batch.
* **memory per worker**: the peak RSS of each worker process for two sweep sizes: bounded if it
  does not grow with the size (a chunk's size is set by the work per patient, not by the sweep).
* **scaling**: the same sweep on 1 and 2 workers.

Full: P = 10,000 (600 M plant samples), memory at 2,000 and 10,000 patients, scaling at 2,000.
``--quick``: P = 1,000, memory at 300 and 1,000, scaling at 600. The machine should be quiet
(``uptime``): on a shared machine the figures are not the code's. Results are printed and, with
``--json FILE``, written as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numba
import numpy as np

from tractionlab import run_batch
from tractionlab.sim.fast import warm_up
from tractionlab.sweep.cluster import run_sweep
from tractionlab.sweep.population import draw_population
from tractionlab.sweep.spec import SweepSpec, parse_sweep
from tractionlab.sweep.work import chunk_runs, chunk_size, reference_of

ROOT = Path(__file__).resolve().parents[1]


def paper_sweep(patients: int) -> SweepSpec:
    """The example sweep with the paper's CILC only, no analysis, ``patients`` patients."""
    data = tomllib.loads((ROOT / "examples" / "sweep.toml").read_text(encoding="utf-8"))
    data["population"]["size"] = patients
    data["analysis"]["theory"] = False
    data["controllers"] = [dict(data["controllers"][0], L=[[100.0, 70.0]])]
    data["sweep"] = {"name": f"bench-{patients}"}
    return parse_sweep(data)


def time_run_batch(spec: SweepSpec, threads: int) -> dict[str, float]:
    """run_batch on every run of ``spec`` in this process, ``threads`` numba threads."""
    t0 = time.perf_counter()
    runs = chunk_runs(spec, draw_population(spec.population))
    build = time.perf_counter() - t0
    numba.set_num_threads(threads)
    t1 = time.perf_counter()
    run_batch(runs.systems, runs.controllers, reference_of(spec), spec.trials, seeds=runs.seeds,
              x0_bound=np.asarray(spec.initial_error), noise_bound=np.asarray(spec.noise))  # fmt: skip
    return {"build_s": build, "run_batch_s": time.perf_counter() - t1}


def time_sweep(spec: SweepSpec, workers: int, cache: Path) -> dict[str, Any]:
    """The sweep of ``spec`` on a local cluster of ``workers`` into a scratch folder."""
    with tempfile.TemporaryDirectory(prefix="tractionlab-bench-sweep-") as out:
        run = run_sweep(spec, Path(out) / "out", workers=workers, cache=cache)
    rss = sorted(run.peak_rss.values())
    return {
        "workers": workers, "chunks": run.chunks, "run_time_s": run.run_time, "wall_time_s": run.wall_time,
        "warm_up_s": run.warm_up_time, "simulate_s": sum(s.simulate_time for s in run.ran),
        "chunk_s": sum(s.wall_time for s in run.ran), "peak_rss_mib": [r / 2**20 for r in rss],
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes (see the module docstring)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="cores used (default: all)")
    parser.add_argument("--cache", default=None, help="the workers' numba cache folder (default: the sweep's)")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the results as JSON")
    parser.add_argument("--memory-only", type=int, nargs="+", default=None, metavar="PATIENTS",
                        help="only the peak RSS per worker, for these sweep sizes")  # fmt: skip
    args = parser.parse_args(argv)
    big, memory_sizes, scaling_size = (1000, (300, 1000), 600) if args.quick else (10_000, (2000, 10_000), 2000)
    cache = Path(args.cache) if args.cache else Path.home() / ".cache" / "tractionlab" / "numba-workers"
    W = args.workers
    print(f"load average before: {os.getloadavg()}; warm-up {warm_up():.2f} s; {W} workers")
    out: dict[str, Any] = {"quick": args.quick, "workers": W, "load_before": os.getloadavg()}
    if args.memory_only:
        out["memory"] = [_memory(size, W, cache) for size in args.memory_only]
        return _finish(out, args.json)

    spec = paper_sweep(big)
    samples = spec.population.size * spec.trials * spec.n_steps
    base = time_run_batch(spec, W)
    sweep = time_sweep(spec, W, cache)
    overhead = sweep["run_time_s"] / base["run_batch_s"] - 1.0
    out["overhead"] = {"patients": big, "plant_samples": samples, "chunk_patients": chunk_size(spec), **base,
                       "sweep": sweep, "overhead_run": overhead,
                       "overhead_wall": sweep["wall_time_s"] / base["run_batch_s"] - 1.0}  # fmt: skip
    print(f"{big} patients x {spec.trials} trials ({samples / 1e6:.0f} M plant samples), {chunk_size(spec)} per chunk:")
    print(f"  run_batch on {W} threads: {base['run_batch_s']:.2f} s (+ {base['build_s']:.2f} s building the plants)")
    print(f"  sweep on {W} workers: {sweep['run_time_s']:.2f} s from first chunk to last file "
          f"(overhead {overhead:+.1%}), "
          f"{sweep['wall_time_s']:.2f} s end to end (warm-up {sweep['warm_up_s']:.2f} s)")  # fmt: skip

    out["memory"] = [_memory(size, W, cache, sweep if size == big else None) for size in memory_sizes]

    spec = paper_sweep(scaling_size)
    one, two = time_sweep(spec, 1, cache), time_sweep(spec, 2, cache)
    out["scaling"] = {
        "patients": scaling_size,
        "one": one,
        "two": two,
        "speedup": one["run_time_s"] / two["run_time_s"],
    }
    print(f"  scaling, {scaling_size} patients: 1 worker {one['run_time_s']:.2f} s, "
          f"2 workers {two['run_time_s']:.2f} s "
          f"(x{out['scaling']['speedup']:.2f})")  # fmt: skip
    return _finish(out, args.json)


def _memory(size: int, workers: int, cache: Path, done: dict[str, Any] | None = None) -> dict[str, Any]:
    """The peak RSS of each worker in a sweep of ``size`` patients (``done``: that sweep's figures, if run)."""
    m = done if done is not None else time_sweep(paper_sweep(size), workers, cache)
    print(f"  peak RSS per worker, {size} patients: " + ", ".join(f"{r:.0f} MiB" for r in m["peak_rss_mib"]))
    return {"patients": size, "peak_rss_mib": m["peak_rss_mib"], "chunks": m["chunks"]}


def _finish(out: dict[str, Any], json_file: str | None) -> int:
    out["load_after"] = os.getloadavg()
    print(f"load average after: {out['load_after']}")
    if json_file:
        Path(json_file).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
