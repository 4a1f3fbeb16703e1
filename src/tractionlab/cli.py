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
