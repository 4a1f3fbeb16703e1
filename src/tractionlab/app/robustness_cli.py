"""``tractionlab robustness``: the MuJoCo plant's robustness study (issue 12), a thin layer over
:func:`tractionlab.paper.robustness.run_robustness`.

``tractionlab robustness [--scenario FILE] [--out DIR] [--jobs N] [--quick]`` runs the study
(extra ``mujoco``) and writes ``robustness.json``, ``robustness.md`` and the figures into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_command"]


def _cmd_robustness(args: argparse.Namespace) -> int:
    from tractionlab.core.files import check_output_folder
    from tractionlab.model.mujoco.plant import import_mujoco
    from tractionlab.paper.robustness import run_robustness
    from tractionlab.paper.scenario import PLANT_TABLE_NOTE, Scenario

    import_mujoco("robustness", "the mujoco package is not installed")
    check_output_folder(args.out)
    scenario = Scenario.paper() if args.scenario is None else Scenario.load(args.scenario)
    for note in scenario.warnings:
        if note != PLANT_TABLE_NOTE:
            print(f"warning: {note}", file=sys.stderr)

    def progress(run: Any, done: int, total: int) -> None:
        if sys.stderr.isatty() or args.verbose:
            print(f"  [{done}/{total}] {run.condition}, {run.controller}, seed {run.seed}: {run.outcome} "
                  f"({run.cpu_time:.1f} s CPU)", file=sys.stderr, flush=True)  # fmt: skip

    result = run_robustness(scenario, quick=args.quick, jobs=args.jobs, progress=progress)
    paths = result.write(Path(args.out))
    wrong = [r for r in result.rows if not r.right]
    print(
        f"tractionlab robustness: {len(result.runs)} runs of {len(result.conditions)} conditions in "
        f"{result.wall_time:.0f} s ({result.cpu_time:.0f} s CPU, {result.jobs} processes, "
        f"load {result.load_average:.1f})"
    )
    print(f"the convergence analysis on the controller's model was wrong in {len(wrong)} of {len(result.rows)} rows")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def add_command(subparsers: Any) -> None:
    """Add ``tractionlab robustness`` to the CLI's subparsers."""
    cmd = subparsers.add_parser(
        "robustness",
        help="the learning controllers on the MuJoCo plant, one non-ideality at a time, the boundary (extra mujoco)",
        description="For the CILC, the feedback alone, the PID and the norm-optimal ILC: the final MSE, the trials "
        "to converge and the stops on the paper's model, on each non-ideality of the MuJoCo plant alone (realistic "
        "and severe) and on all together, beside what the convergence analysis predicts; then where the CILC stops "
        "converging (delay, winch resonance, the leg's mass) and what restores it. Writes robustness.json, "
        "robustness.md, robustness_mse.png and robustness_boundary.png into --out.",
    )
    cmd.add_argument("--scenario", default=None, metavar="FILE", help="scenario TOML file (default: the paper's); "
                     "its [plant] table is the 'all together' condition")  # fmt: skip
    cmd.add_argument("--out", default="results/robustness", help="output folder (default: results/robustness)")
    cmd.add_argument("--jobs", type=int, default=2, help="processes running the conditions in parallel (default 2)")
    cmd.add_argument("--quick", action="store_true", help="only the paper's model, the ideal plant, delay 4, "
                     "mass 2x and all together (no boundary)")  # fmt: skip
    cmd.add_argument("--verbose", action="store_true", help="a line per finished run on stderr (also on a terminal)")
    cmd.set_defaults(run=_cmd_robustness)
