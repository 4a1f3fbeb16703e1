"""The ``tractionlab`` command: a thin layer over the library.

Every command calls library functions that a notebook can call too. A bad input (a
:class:`~tractionlab.ValidationError`: a bad file, field or flag, an output folder that cannot be
written, a run too large for the memory) ends the command with one clear line on stderr and
exit status 2, never a traceback; output folders are checked before anything runs. An error of
the system (a full disk, no memory left) ends it the same way.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tractionlab.core.files import check_output_file, check_output_folder
from tractionlab.core.validation import InfeasibleError, KinematicsError, ValidationError
from tractionlab.core.version import __version__

if TYPE_CHECKING:
    from tractionlab.paper.scenario import Scenario

__all__ = ["main"]


def _cmd_demo(args: argparse.Namespace) -> int:
    from tractionlab.app.demo import model_demo

    print(model_demo(check_output_folder(args.out)))
    return 0


def _scenario(args: argparse.Namespace) -> Scenario:
    from tractionlab.paper.scenario import Scenario

    scenario = Scenario.paper() if args.scenario is None else Scenario.load(args.scenario)
    changes: dict[str, Any] = {}
    if getattr(args, "seed", None) is not None:
        changes["seed"] = args.seed
    if getattr(args, "trials", None) is not None:
        changes["trials"] = args.trials
    return scenario.replace(**changes) if changes else scenario


def _print_warnings(notes: Sequence[str]) -> None:
    for note in notes:
        print(f"warning: {note}", file=sys.stderr)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from tractionlab.paper.studies import reproduce

    check_output_folder(args.out)
    scenario = _scenario(args)
    _print_warnings(scenario.warnings)
    result = reproduce(scenario, Path(args.out), backend=args.backend, progress=sys.stderr.isatty())
    print(
        f"tractionlab reproduce: {len(result.files)} files in {args.out} ({result.wall_time:.2f} s, "
        f"{result.backend} core)"
    )
    print(f"convergence analysis: {result.analysis.verdict}")
    for claim in result.claims:
        print(f"  {claim.verdict}  {claim.statement}")
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from tractionlab.paper.studies import simulate

    check_output_folder(args.out)
    scenario = _scenario(args)
    _print_warnings(scenario.warnings)
    sim = simulate(scenario, Path(args.out), controller=args.controller)
    mse = sim.summary["mse_x1"]
    print(f"tractionlab simulate: {args.controller}, {len(mse)} trials; MSE of x1 per trial [rad^2]:")
    print("  " + " ".join(f"{x:.3g}" for x in mse))
    if "traction" in sim.summary:
        for key, value in sim.summary["traction"].items():
            print(f"  traction {key}: {value}")
    print("wrote " + ", ".join(str(p) for p in sim.files))
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from tractionlab.paper.studies import analyze

    scenario = _scenario(args)
    _print_warnings(scenario.warnings)
    report = analyze(scenario, controller=args.controller)
    print(f"rho_max (eq. 19) = {report.rho_max:.4f}; over the band: {report.rho_band_max:.4f}")
    print(
        f"lifted map: spectral radius {report.spectral_radius:.4f}, ||T||_2 {report.norm_2:.4f}, "
        f"transient growth {report.transient_growth:.4g}"
    )
    print(f"verdict: {report.verdict}")
    return 0 if report.code in ("monotonic", "transient") else 1


def _cmd_scenario(args: argparse.Namespace) -> int:
    from tractionlab.core.files import write_text_atomic
    from tractionlab.paper.scenario import default_scenario_text

    text = default_scenario_text()
    if args.out is None:
        sys.stdout.write(text)
    else:
        path = check_output_file(args.out, overwrite=args.force)
        write_text_atomic(path, text)
        print(f"wrote {path}")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from tractionlab.clinic.prescription import load_prescription
    from tractionlab.clinic.session import check_prescription

    report = check_prescription(load_prescription(args.prescription))
    print(report.text())
    return 0 if report.ok else 1


def _cmd_run(args: argparse.Namespace) -> int:
    from tractionlab.clinic.prescription import load_prescription
    from tractionlab.clinic.session import check_prescription, check_record_folder, run_session

    check_output_folder(args.out)
    check_record_folder(args.out, overwrite=args.force, field="--out")
    prescription = load_prescription(args.prescription)
    if args.trials is not None and not 1 <= args.trials <= prescription.session.trials:
        raise ValidationError(
            "--trials", args.trials, f"a number of trials in [1, {prescription.session.trials}] (the prescription's)"
        )
    report = check_prescription(prescription)
    print(report.text())
    if not report.ok:
        print("tractionlab run: the plan fails its check; nothing was run", file=sys.stderr)
        return 1
    if args.patient is None:
        record = run_session(prescription, trials=args.trials)
    else:
        from tractionlab.app.records_cli import run_recorded_session

        record = run_recorded_session(args.db, args.patient, prescription, trials=args.trials)
    paths = record.write(Path(args.out), overwrite=args.force)  # whole, renamed into place
    print(record.summary())
    from tractionlab.viz.plotting import plot_session

    try:
        paths += plot_session(record, Path(args.out) / "session")
    except OSError as err:
        print("wrote " + ", ".join(str(p) for p in paths))
        print(
            f"tractionlab run: error: the plots could not be written to {Path(args.out)} "
            f"({err.strerror or err}); the record above is complete",
            file=sys.stderr,
        )
        return 2
    print("wrote " + ", ".join(str(p) for p in paths))
    return 1 if record.stopped else 0


def _scenario_options(cmd: argparse.ArgumentParser, *, positional: bool) -> None:
    if positional:
        cmd.add_argument("scenario", help="scenario TOML file (tractionlab scenario writes the paper's)")
    else:
        cmd.add_argument("--scenario", default=None, metavar="FILE", help="scenario TOML file (default: the paper's)")
    cmd.add_argument("--seed", type=int, default=None, help="seed of every random draw (default: the scenario's)")
    cmd.add_argument("--trials", type=int, default=None, help="trials per run (default: the scenario's)")


def _add_demo(sub: Any) -> None:
    demo = sub.add_parser(
        "demo",
        help="print a table of the paper's robot over the range of motion and plot it",
        description="Cable lengths, moment arms and gravity torque of the paper's robot over "
        "the side-bending range; writes model.png and model.svg.",
    )
    demo.add_argument("--out", default="results", help="output folder (default: results)")
    demo.set_defaults(run=_cmd_demo)


def _add_reproduce(sub: Any) -> None:
    from tractionlab.paper.studies import Backend

    repro = sub.add_parser(
        "reproduce",
        help="run the paper's three studies and the PID comparison; write Figures 6-10, results.json, report.md",
        description="Study 1 (Figures 6-7), study 2 (Figure 8), study 3 (Figure 9) and the PID comparison "
        "(Figure 10) on one scenario, the convergence analysis, and each claim of the paper checked against "
        "the data (PASS/FAIL). Writes fig6..fig10 (PNG and SVG), results.json and report.md into --out.",
    )
    _scenario_options(repro, positional=False)
    repro.add_argument("--out", default="results", help="output folder (default: results)")
    repro.add_argument(
        "--backend",
        choices=[b.value for b in Backend],
        default=Backend.AUTO.value,
        help="simulation core: compiled (fast), plain numpy (reference), or fast where it applies (auto)",
    )
    repro.set_defaults(run=_cmd_reproduce)


def _add_simulate(sub: Any) -> None:
    simu = sub.add_parser(
        "simulate",
        help="run one controller of the studies on a scenario: its plots and data",
        description="One controller, one run of the scenario's trials: tracking-error figures, trials.npz and "
        "simulation.json. With a [traction] table the traction-force loop runs with the motion loop and the "
        "tensions, traction against its profile and margins are reported and plotted.",
    )
    _scenario_options(simu, positional=True)
    simu.add_argument(
        "--controller",
        default="cilc",
        help="cilc (default), feedback_only, paper_L0, no_lambda, no_previous_error, pid, "
        "or a learning-gain variant such as L=[50,25]",
    )
    simu.add_argument("--out", default="results/simulation", help="output folder (default: results/simulation)")
    simu.set_defaults(run=_cmd_simulate)


def _add_analyze(sub: Any) -> None:
    ana = sub.add_parser(
        "analyze",
        help="the convergence analysis alone: eq. (19) and the lifted trial-to-trial map, with a verdict",
        description="rho(k) = ||I - L(k) C B|| along the reference and over a band around it, and the lifted "
        "map of the linearised model: spectral radius, 2-norm, transient growth; a plain-language verdict. "
        "Exit 0: converges; 1: does not converge or does not learn; 2: invalid input.",
    )
    _scenario_options(ana, positional=True)
    ana.add_argument("--controller", default="cilc", help="which controller of the studies (default: cilc)")
    ana.set_defaults(run=_cmd_analyze)


def _add_scenario(sub: Any) -> None:
    scen = sub.add_parser(
        "scenario",
        help="write the paper's scenario file (with its comments) to edit and rerun",
        description="Prints the default scenario TOML, or writes it to --out.",
    )
    scen.add_argument("--out", default=None, metavar="FILE", help="file to write (default: print)")
    scen.add_argument("--force", action="store_true", help="overwrite an existing file")
    scen.set_defaults(run=_cmd_scenario)


def _add_check(sub: Any) -> None:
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


def _add_run(sub: Any) -> None:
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
    run.add_argument("--force", action="store_true", help="replace a record already in --out")
    from tractionlab.app.records_cli import add_patient_options

    add_patient_options(run)
    run.set_defaults(run=_cmd_run)


#: The commands, in the order of ``tractionlab --help``.
_COMMANDS = (_add_demo, _add_reproduce, _add_simulate, _add_analyze, _add_scenario, _add_check, _add_run)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command (also used to document them)."""
    parser = argparse.ArgumentParser(
        prog="tractionlab",
        description="Model, iterative learning control and safety of a cable-driven rehabilitation traction robot.",
    )
    parser.add_argument("--version", action="version", version=f"tractionlab {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in _COMMANDS:
        add(sub)

    # the commands of the extras (their dependencies are imported only when they run)
    from tractionlab.app import device_cli, plant_cli, records_cli, robustness_cli, sweep_cli, ui_cli

    records_cli.add_commands(sub)  # patients, history, export
    sweep_cli.add_command(sub)
    plant_cli.add_command(sub)  # plant export, plant render
    robustness_cli.add_command(sub)  # robustness
    device_cli.add_command(sub)  # device scan, sim, run
    ui_cli.add_command(sub)  # the therapist's screen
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
    except OSError as err:  # the system's: a full disk, a folder removed while writing
        where = f" ({err.filename})" if err.filename else ""
        print(f"tractionlab {args.command}: error: {err.strerror or err}{where}", file=sys.stderr)
        return 2
    except FloatingPointError as err:  # a simulated plant that diverged (MuJoCo's, on a [plant] table)
        print(f"tractionlab {args.command}: error: the simulation diverged ({err})", file=sys.stderr)
        return 1
    except MemoryError:
        print(f"tractionlab {args.command}: error: out of memory (fewer trials or shorter trials)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tractionlab {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
