"""``tractionlab sweep``: a population study on Dask (a thin layer over :mod:`tractionlab.sweep`).

``app/cli.py`` calls :func:`add_command` to add the subcommand; a bad sweep file, folder or
option is a :class:`~tractionlab.ValidationError`, which ``main`` prints as one line (exit 2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tractionlab.core.units import to_deg

__all__ = ["add_command"]


def add_command(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to the parser of ``tractionlab``."""
    cmd = subparsers.add_parser(
        "sweep",
        help="a population study: patients x controllers x gains on Dask (local cluster or --scheduler); Parquet",
        description="Runs every patient of the sweep file's population with every gain point of its controllers "
        "on the compiled core, on a Dask cluster: a local one (one process per core) or the one at --scheduler. "
        "Results go to --out as Parquet (one row per patient x controller x gain x trial), chunk by chunk; running "
        "the same command again resumes an interrupted sweep. Then summary.md, summary.json and figures. "
        "Exit 0: done; 2: invalid input. Needs the sweep extra: pip install 'tractionlab[sweep]'.",
    )
    cmd.add_argument("file", help="sweep TOML file (see examples/sweep.toml)")
    cmd.add_argument("--out", default="results/sweep", help="output folder (default: results/sweep)")
    cmd.add_argument("--scheduler", default=None, metavar="ADDRESS", help="address of a running Dask scheduler")
    cmd.add_argument("--workers", type=int, default=None, metavar="N", help="local worker processes (default: cores)")
    cmd.add_argument(
        "--numba-cache", default=None, metavar="DIR",
        help="folder of the local workers' numba caches (default: ~/.cache/tractionlab/numba-workers)",
    )  # fmt: skip
    cmd.set_defaults(run=_cmd_sweep)
    return cmd


def _cmd_sweep(args: argparse.Namespace) -> int:
    from tractionlab.sweep.cluster import run_sweep
    from tractionlab.sweep.spec import load_sweep
    from tractionlab.sweep.work import chunk_size

    spec = load_sweep(args.file)
    n_runs = spec.population.size * len(spec.points)
    print(
        f"tractionlab sweep: {spec.name}: {spec.population.size} patients x {len(spec.points)} gain points x "
        f"{spec.trials} trials ({n_runs * spec.trials * spec.n_steps / 1e6:.4g} M plant samples), "
        f"{chunk_size(spec)} patients per chunk"
    )
    run = run_sweep(
        spec, args.out, scheduler=args.scheduler, workers=args.workers, cache=args.numba_cache,
        progress=sys.stderr.isatty(),
    )  # fmt: skip
    if run.ran:
        peak = max(run.peak_rss.values()) / 2**20
        print(
            f"ran {len(run.ran)} chunks on {run.workers} workers in {run.run_time:.1f} s "
            f"(warm-up {run.warm_up_time:.1f} s, "
            f"peak RSS per worker {peak:.0f} MiB); {run.skipped} chunks were already done"
        )
    else:
        print(f"all {run.chunks} chunks were already done in {args.out}")
    return _report(spec, Path(args.out))


def _report(spec, out: Path) -> int:  # spec: SweepSpec
    from tractionlab.sweep.figures import plot_sweep
    from tractionlab.sweep.summary import summarize

    summary = summarize(spec, out)
    files = summary.write(out) + plot_sweep(summary, out / "figures")
    print(f"converged (RMS of gamma <= {to_deg(spec.rms_tolerance):g} deg from a trial to the last):")
    for g in summary.gains:
        theory = "" if g.analysed == 0 else f"; theory right for {g.theory_right:.1%}"
        print(f"  {g.label}: {g.converged:.1%} of {g.runs}, median final RMS {g.final_rms_deg_median:.3g} deg{theory}")
    print("wrote " + ", ".join(str(p) for p in files))
    return 0
