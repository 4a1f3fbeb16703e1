"""The ``tractionlab`` command: a thin layer over the library.

Every command calls library functions that a notebook can call too. A bad input (a
:class:`~tractionlab.ValidationError`) ends the command with one clear line on stderr and
exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from tractionlab._validation import InfeasibleError, KinematicsError, ValidationError

__all__ = ["main"]


def _cmd_demo(args: argparse.Namespace) -> int:
    from tractionlab.demo import model_demo

    print(model_demo(Path(args.out)))
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from tractionlab.prescription import load_prescription
    from tractionlab.session import check_prescription

    report = check_prescription(load_prescription(args.prescription))
    print(report.text())
    return 0 if report.ok else 1


def _cmd_run(args: argparse.Namespace) -> int:
    from tractionlab.prescription import load_prescription
    from tractionlab.session import check_prescription, run_session

    prescription = load_prescription(args.prescription)
    report = check_prescription(prescription)
    print(report.text())
    if not report.ok:
        print("tractionlab run: the plan fails its check; nothing was run", file=sys.stderr)
        return 1
    record = run_session(prescription, trials=args.trials)
    paths = record.write(Path(args.out))
    print(record.summary())
    print("wrote " + ", ".join(str(p) for p in paths))
    return 1 if record.stopped else 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command (also used to document them)."""
    parser = argparse.ArgumentParser(
        prog="tractionlab",
        description="Model, iterative learning control and safety of a cable-driven rehabilitation traction robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = sub.add_parser(
        "demo",
        help="print a table of the paper's robot over the range of motion and plot it",
        description="Cable lengths, moment arms and gravity torque of the paper's robot over "
        "the side-bending range; writes model.png and model.svg.",
    )
    demo.add_argument("--out", default="results", help="output folder (default: results)")
    demo.set_defaults(run=_cmd_demo)
    check = sub.add_parser(
        "check",
        help="validate a prescription and report the feasibility of its whole plan",
        description="Strict validation of a prescription TOML file, then feasibility before anything "
        "moves: range of motion, velocity, acceleration, tensions along the trajectory with the "
        "traction profile, traction rate, CILC convergence. Exit 0: feasible; 1: not feasible; "
        "2: invalid prescription.",
    )
    check.add_argument("prescription", help="prescription TOML file (see examples/prescription.toml)")
    check.set_defaults(run=_cmd_check)
    run = sub.add_parser(
        "run",
        help="check a prescription, simulate its session under the safety supervisor, write the record",
        description="Checks the plan (refuses an infeasible one), simulates every trial (CILC, tension "
        "distribution, safety supervisor, leg), and writes summary.toml, events.csv, trials.npz and "
        "memory.npz. Exit 0: completed; 1: refused or ended in a protective stop; 2: invalid input.",
    )
    run.add_argument("prescription", help="prescription TOML file")
    run.add_argument("--out", default="results/session", help="record folder (default: results/session)")
    run.add_argument("--trials", type=int, default=None, help="run only this many trials (default: all)")
    run.set_defaults(run=_cmd_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except (ValidationError, KinematicsError, InfeasibleError) as err:
        print(f"tractionlab {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tractionlab {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
