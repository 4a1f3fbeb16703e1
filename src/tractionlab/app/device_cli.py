"""``tractionlab device ...``: the drives and the real-time runtime from the command line.

``device scan`` lists the nodes on a bus (state, identity, operation modes); ``device sim`` puts
simulated drives and the sensor node on a bus for another process to drive (SocketCAN, real or
vcan: python-can's ``virtual`` bus reaches only within one process, so on ``virtual`` the
commands start the simulated device in their own process). A thin layer over
:mod:`tractionlab.device`; the optional dependencies (``pip install tractionlab[device]``) are
imported only when a device command runs.
"""

from __future__ import annotations

import argparse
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
    """The simulated device: the prescription's leg, extension and disturbance (or the paper's robot
    at 30 deg), the drive files given (or the shipped ones)."""
    from tractionlab.device.config import default_drives, load_drive_parameters
    from tractionlab.device.simdrive import SimulatedRig
    from tractionlab.model.robot import Robot

    drives = tuple(load_drive_parameters(f) for f in args.drives) if args.drives else default_drives()
    if args.prescription:
        from tractionlab.clinic.prescription import load_prescription

        p = load_prescription(args.prescription)
        return SimulatedRig(p.robot, p.alpha, drives, disturbance=p.simulation.disturbance, dt=p.session.dt)
    with warnings.catch_warnings():  # the paper's 14 kg leg: its AnthropometryWarning is known
        warnings.simplefilter("ignore")
        robot = Robot.paper()
    return SimulatedRig(robot, deg(30.0), drives, dt=dt)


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
    from tractionlab.device.master import BusSpec, DeviceError

    bus = BusSpec.parse(args.bus)
    rig = _rig(args)
    try:
        net = bus.network()
    except DeviceError as err:
        print(f"tractionlab device sim: error: {err}", file=sys.stderr)
        return 2
    rig.start(net)
    ids = ", ".join(str(i) for i in rig.drives)
    print(f"simulated drives (nodes {ids}) and sensor node {rig.sensor.node.id} on {bus}; Ctrl-C stops")
    stop = threading.Event()
    try:
        stop.wait(args.seconds) if args.seconds else stop.wait()
    except KeyboardInterrupt:
        print("stopped")
    finally:
        rig.stop()
        net.disconnect()
    return 0


#: The simulated plants ``device run --bus virtual`` can drive (the MuJoCo plant: not on this branch).
PLANTS = ("paper",)


def _plant(name: str) -> str:
    if name not in PLANTS:
        raise ValidationError("--plant", name, f"one of {list(PLANTS)} (the paper's leg model)")
    return name


def _cmd_run(args: argparse.Namespace) -> int:
    _need_device()
    from tractionlab.clinic.prescription import load_prescription
    from tractionlab.clinic.session import check_record_folder
    from tractionlab.device.master import BusInterface, BusSpec
    from tractionlab.device.runtime import plan_session

    bus = BusSpec.parse(args.bus)
    _plant(args.plant)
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
        print(f"bus {bus}: a virtual bus reaches only this process; the simulated device runs here ({args.plant})")
    return _run_on_bus(args, plan, bus)


def _run_on_bus(args: argparse.Namespace, plan: Any, bus: Any) -> int:
    from pathlib import Path

    from tractionlab.device.config import default_drives, load_drive_parameters
    from tractionlab.device.master import BusInterface, DeviceError, DriveMaster
    from tractionlab.device.runtime import RuntimeSettings, run_device_session
    from tractionlab.device.simdrive import SimulatedRig

    p = plan.prescription
    drives = tuple(load_drive_parameters(f) for f in args.drives) if args.drives else default_drives()
    rig = rig_net = None
    try:
        net = bus.network()
    except DeviceError as err:
        print(f"tractionlab device run: error: {err}", file=sys.stderr)
        return 2
    if bus.interface is BusInterface.VIRTUAL:
        rig = SimulatedRig.for_prescription(p, drives, exact=args.exact)
        rig_net = bus.network()
        rig.start(rig_net)
    master = DriveMaster(net, p.robot, drives, period=p.session.dt)
    settings = RuntimeSettings(max_deadline_misses=args.max_deadline_misses, realtime=not args.no_realtime)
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


def add_command(subparsers: Any) -> None:
    """Add ``tractionlab device`` and its subcommands to the main parser's ``subparsers``."""
    device = subparsers.add_parser(
        "device",
        help="the drives over CANopen: scan a bus, simulate the device, run a session in real time",
        description="CiA 402 winch drives and the sensor node over CANopen (needs the device extra).",
    )
    sub = device.add_subparsers(dest="device_command", required=True, metavar="SUBCOMMAND")

    def bus_options(cmd: argparse.ArgumentParser) -> None:
        cmd.add_argument("--bus", default="virtual", help="virtual[:NAME] (default) or socketcan:CHANNEL")
        cmd.add_argument("--prescription", default=None, help="the simulated leg of this prescription")
        cmd.add_argument("--drives", nargs=2, default=None, metavar="TOML", help="drive files of cable 1 and 2")

    scan = sub.add_parser("scan", help="list the nodes on a bus: state, identity, operation modes")
    bus_options(scan)
    scan.add_argument("--limit", type=int, default=127, help="highest node-ID asked (default 127)")
    scan.set_defaults(run=_cmd_scan)
    sim = sub.add_parser("sim", help="put simulated drives and the sensor node on a bus until Ctrl-C")
    bus_options(sim)
    sim.add_argument("--seconds", type=float, default=None, help="stop after this long (default: Ctrl-C)")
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
    run.add_argument("--bus", default="virtual", help="virtual[:NAME] (default) or socketcan:CHANNEL")
    run.add_argument("--plant", default="paper", help="the simulated plant on a virtual bus (paper)")
    run.add_argument("--drives", nargs=2, default=None, metavar="TOML", help="drive files of cable 1 and 2")
    run.add_argument("--out", default="results/device", help="record folder (default: results/device)")
    run.add_argument("--force", action="store_true", help="replace a record already in --out")
    run.add_argument("--trials", type=int, default=None, help="run only this many trials (default: all)")
    run.add_argument("--max-deadline-misses", type=int, default=0, help="deadline misses tolerated per trial")
    run.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO and one CPU")
    run.add_argument("--exact", action="store_true", help="simulated drives without quantisation, REAL64 PDOs")
    run.set_defaults(run=_cmd_run)
