"""``tractionlab device ...``: the drives and the real-time runtime from the command line.

``device scan`` lists the nodes on a bus (state, identity, operation modes); ``device sim`` puts
simulated drives and the sensor node on a bus for another process to drive (``udp_multicast``
between the processes of this machine, or SocketCAN, real or vcan: python-can's ``virtual`` bus
reaches only within one process, so on ``virtual`` the commands start the simulated device in
their own process). A thin layer over
:mod:`tractionlab.device`; the optional dependencies (``pip install tractionlab[device]``) are
imported only when a device command runs.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import warnings
from typing import Any

from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError

__all__ = ["add_command"]


def _need_device() -> None:
    try:
        import can  # noqa: F401
        import canopen  # noqa: F401
    except ImportError:
        raise ValidationError(
            "tractionlab device", "canopen / python-can missing", "the device extra: pip install 'tractionlab[device]'"
        ) from None


def _rig(args: argparse.Namespace, *, dt: float = 0.005) -> Any:
    """The simulated device: the one of ``tractionlab run``'s simulation of the prescription (its
    leg, extension, disturbance, period, initial errors and sensor noise, and its plant: the MuJoCo
    plant of its ``[plant]`` table, else the paper's leg, unless ``--plant`` says) or the paper's
    robot at 30 deg, with the drive files given (or the shipped ones); ``--exact``: REAL64 torques,
    no quantisation."""
    from tractionlab.device.config import default_drives, load_drive_parameters
    from tractionlab.device.simdrive import SimulatedRig
    from tractionlab.model.robot import Robot

    plant = _plant(getattr(args, "plant", None))
    drives = tuple(load_drive_parameters(f) for f in args.drives) if args.drives else default_drives()
    if args.prescription:
        from tractionlab.clinic.prescription import load_prescription

        p = load_prescription(args.prescription)
        return SimulatedRig.for_prescription(p, drives, exact=getattr(args, "exact", False), plant=plant,
                                             **_sim_options(args))  # fmt: skip
    with warnings.catch_warnings():  # the paper's 14 kg leg: its AnthropometryWarning is known
        warnings.simplefilter("ignore")
        robot = Robot.paper()
    if plant == "mujoco":
        from tractionlab.model.mujoco.params import PlantParameters

        options = {"plant_parameters": PlantParameters(), **_sim_options(args)}
    else:
        options = _sim_options(args)
    return SimulatedRig(robot, deg(30.0), drives, dt=dt, quantise=not getattr(args, "exact", False), **options)


def _sim_options(args: argparse.Namespace) -> dict[str, Any]:
    cycles = getattr(args, "sync_loss_cycles", None)
    return {} if cycles is None else {"sync_loss_cycles": cycles}


def _cmd_scan(args: argparse.Namespace) -> int:
    _need_device()
    from tractionlab.device.master import BusInterface, BusSpec, DeviceError, scan

    bus = BusSpec.parse(args.bus)
    rig = rig_net = None
    try:
        if bus.interface is BusInterface.VIRTUAL:
            print(f"bus {bus}: a virtual bus reaches only this process; scanning the simulated device started here")
            rig, rig_net = _rig(args), bus.network()
            rig.start(rig_net)
        net = bus.network()
        try:
            nodes = scan(net, limit=args.limit)
        finally:
            net.disconnect()
    except DeviceError as err:
        print(f"tractionlab device scan: error: {err}", file=sys.stderr)
        return 2
    finally:
        if rig is not None and rig_net is not None:
            rig.stop()
            rig_net.disconnect()
    print(f"{len(nodes)} node(s) on {bus}")
    for info in nodes:
        print("  " + info.line())
    return 0 if nodes else 1


def _cmd_sim(args: argparse.Namespace) -> int:
    _need_device()
    from tractionlab.device.clock import realtime
    from tractionlab.device.master import BusInterface, BusSpec, DeviceError

    bus = BusSpec.parse(args.bus)
    _plant(args.plant)  # before anything is said or opened: a missing extra is the one line
    if not 1 <= args.priority <= 99:
        raise ValidationError("--priority", args.priority, "a SCHED_FIFO priority in [1, 99]")
    if bus.interface is BusInterface.VIRTUAL:
        print(f"bus {bus}: a virtual bus reaches only this process (for another process: udp_multicast or "
              "socketcan:CHANNEL)", file=sys.stderr)  # fmt: skip
    rig = _rig(args)
    try:
        net = bus.network()
    except DeviceError as err:
        print(f"tractionlab device sim: error: {err}", file=sys.stderr)
        return 2
    rig.start(net)
    ids = ", ".join(str(i) for i in rig.drives)
    stop = threading.Event()
    previous = _stop_on_signals()
    try:
        with realtime(args.priority, None, args.realtime, rig.threads()) as rt:
            line = f"; {rt.line()}" if args.realtime else ""
            print(f"simulated drives (nodes {ids}) and sensor node {rig.sensor.node.id} on {bus} ({rig.plant_kind} "
                  f"plant){line}; Ctrl-C or SIGTERM stops", flush=True)  # fmt: skip
            stop.wait(args.seconds) if args.seconds else stop.wait()
    except KeyboardInterrupt:
        print("stopped", flush=True)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        rig.stop()
        net.disconnect()
        _report_timing(rig, args.timing)
    return 0


def _stop_on_signals() -> dict[int, Any]:
    """Ctrl-C (SIGINT) and SIGTERM both stop the simulated device in order (its timing written),
    even when it was started in the background of a script, whose SIGINT is then ignored; returns
    the handlers to restore (none outside the main thread, where Python gives no signal handler)."""

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous: dict[int, Any] = {}
    if threading.current_thread() is not threading.main_thread():
        return previous  # signals reach only the main thread (a test's or an embedding's thread)
    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, interrupt)
    return previous


def _report_timing(rig: Any, path: str | None) -> None:
    """The device's own time per SYNC: one line on stdout, and the JSON file ``path`` if given."""
    timing = rig.sync_timing()
    print(timing.line(), flush=True)
    if path:
        import json

        from tractionlab.core.files import write_text_atomic

        data = {"device_sync": {**timing.to_dict(), "plant": str(rig.plant_kind)}}
        print(f"wrote {write_text_atomic(path, json.dumps(data, indent=2) + chr(10))}", flush=True)


#: ``RuntimeSettings().spin`` (``tractionlab.device.runtime``, not imported until a device command runs).
RUNTIME_SPIN = 0.0005

#: The plants behind the simulated drives (``tractionlab.device.simdrive.RigPlant``).
PLANTS = ("paper", "mujoco")


def _plant(name: str | None) -> str | None:
    """``--plant``: None (the prescription's), ``paper`` or ``mujoco`` (its extra checked here: one line)."""
    if name is None:
        return None
    if name not in PLANTS:
        raise ValidationError("--plant", name, f"one of {list(PLANTS)} (the paper's leg model, the MuJoCo plant)")
    if name == "mujoco":
        from tractionlab.model.mujoco.plant import import_mujoco

        import_mujoco("--plant", "mujoco, but the mujoco package is not installed")
    return name


def _cmd_run(args: argparse.Namespace) -> int:
    _need_device()
    from tractionlab.clinic.prescription import load_prescription
    from tractionlab.clinic.session import check_record_folder
    from tractionlab.device.master import BusInterface, BusSpec
    from tractionlab.device.runtime import plan_session

    bus = BusSpec.parse(args.bus)
    plant = _plant(args.plant)
    p = load_prescription(args.prescription)
    check_record_folder(args.out, overwrite=args.force, field="--out", also=("device.toml",))
    if args.trials is not None and not 1 <= args.trials <= p.session.trials:
        raise ValidationError(
            "--trials", args.trials, f"a number of trials in [1, {p.session.trials}] (the prescription's)"
        )
    plan = plan_session(p, trials=args.trials)  # the checks of tractionlab run
    print(plan.check.text())
    if not plan.check.ok:
        print("tractionlab device run: the plan fails its check; nothing was run", file=sys.stderr)
        return 1
    if bus.interface is BusInterface.VIRTUAL:
        chosen = plant or ("mujoco" if p.plant_parameters is not None else "paper")
        print(f"bus {bus}: a virtual bus reaches only this process; the simulated device runs here ({chosen} plant)")
        other = "mujoco" if p.plant_parameters is not None else "paper"
        if chosen != other:
            print(f"note: tractionlab run simulates this prescription on the {other} plant, this session runs on the "
                  f"{chosen} plant")  # fmt: skip
    return _run_on_bus(args, plan, bus)


def _run_on_bus(args: argparse.Namespace, plan: Any, bus: Any) -> int:
    from pathlib import Path

    from tractionlab.device.config import default_drives, load_drive_parameters
    from tractionlab.device.master import BusInterface, DeviceError, DriveMaster
    from tractionlab.device.runtime import RuntimeSettings, run_device_session
    from tractionlab.device.simdrive import SimulatedRig

    p = plan.prescription
    drives = tuple(load_drive_parameters(f) for f in args.drives) if args.drives else default_drives()
    settings = RuntimeSettings(
        max_deadline_misses=args.max_deadline_misses, realtime=not args.no_realtime, spin=args.spin
    )
    settings.check_period(p.session.dt)  # before the bus opens (run_device_session's own check)
    rig = rig_net = None
    try:
        net = bus.network()
    except DeviceError as err:
        print(f"tractionlab device run: error: {err}", file=sys.stderr)
        return 2
    if bus.interface is BusInterface.VIRTUAL:
        rig = SimulatedRig.for_prescription(p, drives, exact=args.exact, plant=args.plant)
        rig_net = bus.network()
        rig.start(rig_net)
    master = DriveMaster(net, p.robot, drives, period=p.session.dt)
    try:
        infos = master.connect()
        simulated = any(i.product_code == 0x404 and i.vendor_id == 0x544C4142 for i in infos)
        threads = rig.threads() if rig is not None else []
        session = run_device_session(plan, master, settings=settings, simulated=simulated, out=Path(args.out),
                                     threads=threads)  # fmt: skip
    except DeviceError as err:
        print(f"tractionlab device run: error: {err}", file=sys.stderr)
        return 2
    finally:
        _shut_down(master, net, rig, rig_net)
    paths = session.write(Path(args.out), overwrite=args.force)
    print(session.summary())
    if rig is not None:
        print(rig.sync_timing().line())
    print("wrote " + ", ".join(str(x) for x in paths))
    return 1 if session.record.stopped or session.events else 0


def _shut_down(master: Any, net: Any, rig: Any, rig_net: Any) -> None:
    """Drives to READY TO SWITCH ON (torque off), the master's cycle and heartbeat off, buses closed."""
    try:
        master.take_over()
        master.disable()
    except Exception as err:
        print(f"tractionlab device run: the drives could not be disabled over the bus ({err})", file=sys.stderr)
    master.close()
    net.disconnect()
    if rig is not None:
        rig.stop()
        rig_net.disconnect()


#: The ``--plant`` option's help.
PLANT_HELP = ("the plant behind the simulated drives: paper (the paper's leg, RK4) or mujoco (the MuJoCo plant of "
              "the prescription's [plant] table, else its defaults; needs tractionlab[mujoco]); default: the "
              "prescription's, as tractionlab run simulates it")  # fmt: skip

#: The ``--bus`` option's help.
BUS_HELP = ("virtual[:NAME] (default: this process only), udp_multicast[:PORT] (the processes of this machine) "
            "or socketcan:CHANNEL")  # fmt: skip


def add_command(subparsers: Any) -> None:
    """Add ``tractionlab device`` and its subcommands to the main parser's ``subparsers``."""
    device = subparsers.add_parser(
        "device",
        help="the drives over CANopen: scan a bus, simulate the device, run a session in real time",
        description="CiA 402 winch drives and the sensor node over CANopen (needs the device extra).",
    )
    sub = device.add_subparsers(dest="device_command", required=True, metavar="SUBCOMMAND")

    def bus_options(cmd: argparse.ArgumentParser) -> None:
        cmd.add_argument("--bus", default="virtual", help=BUS_HELP)
        cmd.add_argument("--prescription", default=None, help="the simulated device of this prescription")
        cmd.add_argument("--drives", nargs=2, default=None, metavar="TOML", help="drive files of cable 1 and 2")

    scan = sub.add_parser("scan", help="list the nodes on a bus: state, identity, operation modes")
    bus_options(scan)
    scan.add_argument("--limit", type=int, default=127, help="highest node-ID asked (default 127)")
    scan.set_defaults(run=_cmd_scan)
    sim = sub.add_parser("sim", help="put simulated drives and the sensor node on a bus until Ctrl-C")
    bus_options(sim)
    sim.add_argument("--seconds", type=float, default=None, help="stop after this long (default: Ctrl-C)")
    sim.add_argument(
        "--exact", action="store_true", help="drives without quantisation, REAL64 PDOs (device run --exact)"
    )
    sim.add_argument(
        "--sync-loss-cycles",
        type=int,
        default=None,
        metavar="N",
        help="communication cycles without SYNC before a drive's own quick stop (default 10)",
    )
    sim.add_argument(
        "--realtime",
        action="store_true",
        help="the simulated device's threads at SCHED_FIFO --priority (the garbage collector off)",
    )
    sim.add_argument("--priority", type=int, default=70, help="their SCHED_FIFO priority with --realtime (70)")
    sim.add_argument("--plant", default=None, help=PLANT_HELP)
    sim.add_argument(
        "--timing",
        default=None,
        metavar="JSON",
        help="write the device's own time per SYNC (SYNC received to last TPDO sent: wall and CPU percentiles) "
        "to this file when it stops (the line is always printed)",
    )
    sim.set_defaults(run=_cmd_sim)
    run = sub.add_parser(
        "run",
        help="check a prescription, then run its session on the drives in real time; write the record",
        description="The checks of tractionlab run, then the session on the device over CANopen (on the virtual "
        "bus: the simulated device in this process), at the prescription's rate on an absolute deadline clock. "
        "Writes the record of tractionlab run plus device.toml (per-cycle timing, the device's faults). Ctrl-C "
        "is a controlled stop (the traction ramps down). Exit 0: completed; 1: refused, stopped or a device "
        "fault; 2: invalid input or no device.",
    )
    run.add_argument("prescription", help="prescription TOML file")
    run.add_argument("--bus", default="virtual", help=BUS_HELP)
    run.add_argument("--plant", default=None, help=PLANT_HELP + " (on a virtual bus)")
    run.add_argument("--drives", nargs=2, default=None, metavar="TOML", help="drive files of cable 1 and 2")
    run.add_argument("--out", default="results/device", help="record folder (default: results/device)")
    run.add_argument("--force", action="store_true", help="replace a record already in --out")
    run.add_argument("--trials", type=int, default=None, help="run only this many trials (default: all)")
    run.add_argument("--max-deadline-misses", type=int, default=0, help="deadline misses tolerated per trial")
    run.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO and one CPU")
    run.add_argument(
        "--spin",
        type=float,
        default=RUNTIME_SPIN,
        metavar="S",
        help=f"the last part of each period's wait spent polling the clock, s (default {RUNTIME_SPIN:g}; 0: sleep)",
    )
    run.add_argument("--exact", action="store_true", help="simulated drives without quantisation, REAL64 PDOs")
    run.set_defaults(run=_cmd_run)
