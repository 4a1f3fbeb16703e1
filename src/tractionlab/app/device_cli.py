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
