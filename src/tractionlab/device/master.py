"""The CANopen master of the device: two CiA 402 winch drives and the sensor node.

:class:`DriveMaster` works with any standard counterpart, through ``canopen``:

* NMT: every node to PRE-OPERATIONAL, its heartbeat awaited, its identity (0x1018), device type
  (0x1000: a CiA 402 drive) and supported modes (0x6502: cyclic synchronous torque) read;
* PDO mapping READ from each node by SDO (``BaseNode402.setup_402_state_machine``), never
  assumed: the master finds the controlword and the target torque (0x6071, or the REAL64 0x2071)
  in the RPDOs, the statusword, position (0x6064), velocity (0x606C) and torque actual (0x6077 or
  0x2077) in the synchronous TPDOs, and refuses a node whose mapping lacks one (naming it);
* configuration: the communication cycle period (0x1006) and the heartbeat consumer (0x1016,
  the master's own heartbeat, which it produces) in each drive;
* the state machine with ``BaseNode402``: NMT OPERATIONAL, cyclic synchronous torque (0x6060 =
  10), then switch on and enable operation while a background cycle runs (RPDOs then SYNC every
  period), fault reset, quick stop;
* the cycle the runtime calls each period (:meth:`DriveMaster.write` the target torques,
  :meth:`DriveMaster.cycle` the RPDOs and SYNC, :meth:`DriveMaster.wait` for the answers,
  :meth:`DriveMaster.read` the feedback) and the supervision of the bus
  (:meth:`DriveMaster.faults`: EMCY, heartbeat timeouts, a drive out of OPERATION ENABLED,
  stale PDOs, bus errors).

Units: the feedback is SI (cable lengths and their rates in m and m/s, tensions in N, side
bending in rad); :class:`~tractionlab.device.config.DriveParameters` converts.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import can
import canopen
import numpy as np
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import unpack_message
from canopen.profiles.p402 import BaseNode402

from tractionlab.core.validation import ValidationError
from tractionlab.device.cia402 import DriveState, OperationMode, state_of
from tractionlab.device.config import DriveParameters, shipped
from tractionlab.model.robot import Robot

__all__ = [
    "BusInterface",
    "BusSpec",
    "DeviceError",
    "DriveMaster",
    "Feedback",
    "HostMulticastBus",
    "MasterEvent",
    "MasterEventKind",
    "NodeInfo",
    "PdoDirection",
    "receive_threads",
    "scan",
    "task_thread",
]

logger = logging.getLogger(__name__)


class PdoDirection(StrEnum):
    """Which way a PDO goes, seen from the drive."""

    RPDO = "rpdo"
    TPDO = "tpdo"


class MasterEventKind(StrEnum):
    """What the master saw on the bus (:class:`MasterEvent`)."""

    EMCY = "emcy"
    EMCY_RESET = "emcy reset"
    HEARTBEAT = "heartbeat"
    STATE = "state"
    STALE = "stale"
    BUS = "bus"


#: Objects the master needs in the drives' PDOs: (direction, alternatives, name).
REQUIRED_DRIVE_OBJECTS: tuple[tuple[PdoDirection, tuple[int, ...], str], ...] = (
    (PdoDirection.RPDO, (0x6040,), "controlword"),
    (PdoDirection.RPDO, (0x2071, 0x6071), "target torque"),
    (PdoDirection.TPDO, (0x6041,), "statusword"),
    (PdoDirection.TPDO, (0x6064,), "position actual value"),
    (PdoDirection.TPDO, (0x606C,), "velocity actual value"),
    (PdoDirection.TPDO, (0x2077, 0x6077), "torque actual value"),
)
#: Objects of the sensor node: load cell force, side bending and its rate.
REQUIRED_SENSOR_OBJECTS: tuple[tuple[int, str], ...] = (
    (0x2110, "load cell force"),
    (0x2120, "side bending angle"),
    (0x2121, "side bending rate"),
)


class DeviceError(RuntimeError):
    """The device does not do what the master needs (a node missing, a mapping, a state); the
    message names the node and what to check."""


class BusInterface(StrEnum):
    """The python-can interfaces a bus may be given on."""

    VIRTUAL = "virtual"
    SOCKETCAN = "socketcan"
    UDP_MULTICAST = "udp_multicast"


#: The port of ``udp_multicast`` without one (python-can's default).
UDP_PORT = 43113


class HostMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus between the processes of this machine, without its own frames.

    Every process that opens it on the same port (IPv4 group 239.74.163.2) shares one bus, as the
    nodes of a CAN bus do. Its frames never leave the machine (hop limit 0: multicast to local
    sockets only), and, as on SocketCAN, a bus does not receive the frames it sent itself
    (python-can's ``udp_multicast`` delivers them back: a master would read its own RPDOs as if a
    drive had sent them, a late one over a newer target). Each bus tags what it sends with its
    own tag in the frame's ``channel`` and drops what carries it; another program on the bus
    (``python -m can.viewer -i udp_multicast -c 239.74.163.2``) sees every frame. It needs the
    ``msgpack`` package (python-can's format of the frames).

    Parameters
    ----------
    port : int
        The UDP port, 1024-65535: one bus per port.
    """

    GROUP = UdpMulticastBus.DEFAULT_GROUP_IPv4

    def __init__(self, port: int = UDP_PORT, **kwargs: Any) -> None:
        super().__init__(channel=self.GROUP, port=port, hop_limit=0, **kwargs)
        self._tag = f"tractionlab-{uuid.uuid4().hex}"
        self._tag_bytes = self._tag.encode()
        self.channel_info = f"udp_multicast {self.GROUP} port {port} (this machine only)"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` tagged as this bus's (its ``channel``: the bus sends each frame it is given once)."""
        msg.channel = self._tag
        super().send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The next frame of another bus: its own frames are dropped before they are decoded (the
        receive thread then needs the interpreter a few microseconds, not the decoding's tens)."""
        try:
            result = self._multicast.recv(timeout)
        except (can.CanOperationError, OSError):
            if self._is_shutdown:  # closed under a receive thread that was waiting
                return None, False
            raise
        if not result or self._tag_bytes in result[0]:
            return None, False  # nothing, or its own frame: python-can's recv goes on waiting
        data, _, timestamp = result
        try:
            return unpack_message(data, replace={"timestamp": timestamp}, check=True), False
        except Exception as err:  # as python-can's udp_multicast
            raise can.CanOperationError("could not unpack received message") from err


def _quick_notifier(network: canopen.Network) -> None:
    """The receive thread's wait short (10 ms), so that it stops within two periods of the loop
    (the master stops it for every trial: :meth:`DriveMaster.receive_in_loop`)."""
    network.NOTIFIER_SHUTDOWN_TIMEOUT = 0.5
    network.NOTIFIER_CYCLE = 0.01


@dataclass(frozen=True)
class BusSpec:
    """A CAN bus: ``virtual`` (in-process), ``virtual:NAME``, ``socketcan:can0`` or
    ``udp_multicast[:PORT]`` (between the processes of this machine, :class:`HostMulticastBus`).

    Attributes
    ----------
    interface : BusInterface
    channel : str
        The virtual bus's name, the SocketCAN interface, or the UDP port.
    """

    interface: BusInterface
    channel: str

    @classmethod
    def parse(cls, text: str, field: str = "--bus") -> BusSpec:
        """Parse ``INTERFACE[:CHANNEL]``; an unknown interface is refused, listing the known ones."""
        if not isinstance(text, str) or not text.strip():
            raise ValidationError(field, text, "virtual, virtual:NAME, socketcan:CHANNEL or udp_multicast[:PORT]")
        name, _, channel = text.strip().partition(":")
        try:
            interface = BusInterface(name)
        except ValueError:
            raise ValidationError(field, text, f"a bus on one of {[b.value for b in BusInterface]}") from None
        if interface is BusInterface.SOCKETCAN and not channel:
            raise ValidationError(field, text, "socketcan:CHANNEL (for example socketcan:can0)")
        if interface is BusInterface.UDP_MULTICAST:
            if channel and not (channel.isdecimal() and 1024 <= int(channel) <= 65535):
                raise ValidationError(field, text, "udp_multicast[:PORT] with a UDP port in [1024, 65535]")
            return cls(interface, str(int(channel)) if channel else str(UDP_PORT))
        return cls(interface, channel or "tractionlab")

    def network(self) -> canopen.Network:
        """A connected ``canopen.Network`` on this bus (a bus that cannot open: :class:`DeviceError`)."""
        try:
            if self.interface is BusInterface.UDP_MULTICAST:
                net = canopen.Network(HostMulticastBus(int(self.channel)))
                _quick_notifier(net)
                net.connect()
            else:
                net = canopen.Network()
                _quick_notifier(net)
                net.connect(interface=self.interface.value, channel=self.channel, receive_own_messages=False)
        except can.CanInterfaceNotImplementedError as err:
            hint = "the device extra's msgpack: pip install 'tractionlab[device]'"
            raise DeviceError(f"cannot open the CAN bus {self}: {err} ({hint})") from None
        except (can.CanError, OSError, ValueError) as err:
            raise DeviceError(f"cannot open the CAN bus {self}: {err}") from None
        return net

    def __str__(self) -> str:
        return f"{self.interface.value}:{self.channel}"


@dataclass(frozen=True)
class NodeInfo:
    """What :func:`scan` finds about one node."""

    node_id: int
    device_type: int
    name: str
    vendor_id: int
    product_code: int
    revision: int
    serial: int
    nmt_state: str
    drive_state: str
    modes: tuple[str, ...]

    def line(self) -> str:
        """One line for a terminal."""
        profile = self.device_type & 0xFFFF
        return (
            f"node {self.node_id:3d}  CiA {profile:<3d} {self.name!r:32} vendor 0x{self.vendor_id:08X} "
            f"product 0x{self.product_code:08X} rev 0x{self.revision:08X} serial {self.serial}  "
            f"NMT {self.nmt_state}" + (f"  {self.drive_state}" if self.drive_state else "")
            + (f"  modes: {', '.join(self.modes)}" if self.modes else "")
        )  # fmt: skip


@dataclass(frozen=True)
class MasterEvent:
    """Something the master saw on the bus: an EMCY, a heartbeat timeout, a state change, a bus error.

    Attributes
    ----------
    time : float
        ``time.monotonic()``, s.
    node_id : int
        The node (0 for the bus).
    kind : MasterEventKind
    message : str
    code : int
        EMCY error code (0 otherwise).
    """

    time: float
    node_id: int
    kind: MasterEventKind
    message: str
    code: int = 0


@dataclass(frozen=True)
class Feedback:
    """The last PDOs of the drives and the sensor node, in SI units.

    Attributes
    ----------
    statusword : tuple of 2 int
        Of the drive of cable 1 and cable 2.
    states : tuple of 2 DriveState or None
    lengths : numpy.ndarray
        Cable lengths from the encoders, m, ``(2,)``.
    length_rates : numpy.ndarray
        m/s, ``(2,)``.
    tensions : numpy.ndarray
        Tensions of the torque actual values, N, ``(2,)``.
    gamma : float
        Side bending, rad.
    gamma_dot : float
        rad/s.
    traction : float
        Load cell, N.
    """

    statusword: tuple[int, int]
    states: tuple[DriveState | None, DriveState | None]
    lengths: np.ndarray
    length_rates: np.ndarray
    tensions: np.ndarray
    gamma: float
    gamma_dot: float
    traction: float


def receive_threads(network: canopen.Network) -> list[threading.Thread]:
    """The threads python-can's notifier reads ``network``'s bus with (none for an asyncio loop)."""
    notifier = network.notifier
    readers = getattr(notifier, "_readers", []) if notifier is not None else []
    return [r for r in readers if isinstance(r, threading.Thread)]


def task_thread(task: Any) -> list[threading.Thread]:
    """The thread of a periodic message (canopen's task over python-can's), if it has one (a
    SocketCAN bus sends periodic messages from the kernel: no thread)."""
    inner = getattr(task, "_task", task)
    thread = getattr(inner, "thread", None)
    return [thread] if isinstance(thread, threading.Thread) else []


def _mode_names(bits: int) -> tuple[str, ...]:
    from canopen.profiles.p402 import OperationMode as Modes

    return tuple(name for name, bit in Modes.SUPPORTED.items() if bit and bits & bit == bit)


def scan(network: canopen.Network, *, limit: int = 127, wait: float = 0.3) -> list[NodeInfo]:
    """Find the nodes on ``network`` (SDO requests to every node-ID) and read what they are."""
    network.scanner.reset()
    network.scanner.search(limit)
    time.sleep(wait)
    found = []
    for node_id in sorted(set(network.scanner.nodes)):
        node = network.add_node(node_id, canopen.ObjectDictionary()) if node_id not in network else network[node_id]
        found.append(_identify(node))
    return found


def _identify(node: Any) -> NodeInfo:
    def u32(index: int, sub: int = 0) -> int:
        try:
            return int.from_bytes(node.sdo.upload(index, sub)[:4], "little")
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError):
            return 0

    try:
        name = node.sdo.upload(0x1008, 0).decode("latin-1").rstrip("\x00")
    except (canopen.SdoAbortedError, canopen.SdoCommunicationError):
        name = ""
    device_type = u32(0x1000)
    drive_state, modes = "", tuple[str, ...]()
    if device_type & 0xFFFF == 402:
        state = state_of(u32(0x6041) & 0xFFFF)
        drive_state = str(state) if state else "UNKNOWN"
        modes = _mode_names(u32(0x6502))
    try:
        nmt = node.nmt.wait_for_heartbeat(0.5)
    except canopen.nmt.NmtError:
        nmt = "no heartbeat"
    return NodeInfo(node.id, device_type, name, u32(0x1018, 1), u32(0x1018, 2), u32(0x1018, 3), u32(0x1018, 4),
                    nmt, drive_state, modes)  # fmt: skip


class _PdoField:
    """A mapped object of a received PDO, decoded from the PDO's last data: the value of
    canopen's ``PdoVariable.raw`` (the same ``struct`` of the object's data type, at its byte) without
    its per-read message text and copies (a tenth of the time; the loop reads eleven a period).
    A field that is not whole bytes, or data that does not fit, goes the ``raw`` way.

    Parameters
    ----------
    var : canopen.pdo.PdoVariable
    """

    def __init__(self, var: Any) -> None:
        self.var = var
        byte, bit = divmod(int(var.offset), 8)
        form = var.od.STRUCT_TYPES.get(var.od.data_type)
        whole = form is not None and not bit and int(var.length) == 8 * form.size
        self.fast = (form, byte) if whole else None

    @property
    def raw(self) -> Any:
        """The value in the PDO last received."""
        if self.fast is None:
            return self.var.raw
        form, byte = self.fast
        try:
            return form.unpack_from(self.var.pdo_parent.data, byte)[0]
        except struct.error:
            return self.var.raw

    def set(self, value: Any) -> None:
        """Put ``value`` in the PDO to send next (canopen's ``PdoVariable.raw = value``: the same
        bytes, without its per-write log record; a value out of the type's range is refused)."""
        data = self.var.pdo_parent.data
        if self.fast is None or len(data) < self.fast[1] + self.fast[0].size:
            self.var.raw = value
            return
        form, byte = self.fast
        try:
            form.pack_into(data, byte, value)
        except struct.error:
            self.var.raw = value  # canopen's own error for it


@dataclass
class _Drive:
    """One drive as the master sees it: its node, parameters and the PDO variables it uses."""

    params: DriveParameters
    node: BaseNode402
    target: Any = None
    target_field: _PdoField | None = None
    fine: bool = False
    position: Any = None
    velocity: Any = None
    torque: Any = None
    fine_torque: bool = False


class DriveMaster:
    """The master of the device's CANopen bus (see the module docstring).

    Parameters
    ----------
    network : canopen.Network
        A connected network (:meth:`BusSpec.network`).
    robot : Robot
        For the cable lengths at position zero (``gamma = 0``, where the drives are homed).
    drives : sequence of DriveParameters
        One per cable.
    sensor_id : int
        Node-ID of the sensor node (load cell and side bending).
    master_id : int
        The node-ID the master's heartbeat is sent with (the drives consume it).
    period : float
        The loop's period, s: SYNC, 0x1006 and the background cycle.
    heartbeat_timeout : float
        s without a node's heartbeat that is a fault (and the drives' consumer time of the master).
    """

    def __init__(
        self,
        network: canopen.Network,
        robot: Robot,
        drives: Sequence[DriveParameters],
        *,
        sensor_id: int = 10,
        master_id: int = 127,
        period: float = 0.005,
        heartbeat_timeout: float = 0.3,
    ) -> None:
        if len(drives) != 2 or sorted(d.cable for d in drives) != [0, 1]:
            raise ValidationError("drives", drives, "two drives, one for cable 1 and one for cable 2")
        self.network = network
        self.robot = robot
        self.period = float(period)
        self.master_id = master_id
        self.heartbeat_timeout = float(heartbeat_timeout)
        self.zero_length = robot.cable_lengths(0.0)
        self.drives = [_Drive(d, BaseNode402(d.node_id, d.eds)) for d in sorted(drives, key=lambda d: d.cable)]
        self.sensor = canopen.RemoteNode(sensor_id, str(shipped("sensor_node.eds")))
        self.events: list[MasterEvent] = []
        self._seen = 0
        self._sensor_vars: dict[int, Any] = {}
        self._expected: set[int] = set()
        self._arrived: set[int] = set()
        self._answered = threading.Event()
        self._missing: list[int] = []
        self._heartbeat: dict[int, float] = {}
        self._producer: Any = None
        self._cycler: threading.Thread | None = None
        self._cycling = threading.Event()
        self._in_loop = False
        self.lock = threading.Lock()

    @property
    def nodes(self) -> list[Any]:
        """The drives' nodes (cable 1, cable 2), then the sensor node."""
        return [d.node for d in self.drives] + [self.sensor]

    def threads(self) -> list[threading.Thread]:
        """The master's threads a trial depends on: the bus's receive thread(s), the heartbeat's."""
        return receive_threads(self.network) + task_thread(self._producer)

    # -- set-up
    def connect(self, timeout: float = 2.0) -> list[NodeInfo]:
        """NMT PRE-OPERATIONAL, heartbeats, identity, PDO mappings read and checked, configuration."""
        for node in self.nodes:
            self.network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = 1.0  # a shared machine: canopen's 0.3 s is tight
            node.nmt.add_heartbeat_callback(self._heartbeat_of(node.id))
            node.emcy.add_callback(self._emcy_of(node.id))
        infos = []
        for node in self.nodes:
            node.nmt.state = "PRE-OPERATIONAL"
            try:
                node.nmt.wait_for_heartbeat(timeout)
            except canopen.nmt.NmtError:
                raise DeviceError(f"node {node.id}: no heartbeat within {timeout:g} s (is it on the bus, powered, "
                                  "with a producer heartbeat time 0x1017?)") from None  # fmt: skip
            infos.append(_identify(node))
        for drive, info in zip(self.drives, infos, strict=False):
            self._check_drive(drive, info)
            drive.node.setup_402_state_machine(read_pdos=True)
            self._bind(drive)
        self._bind_sensor()
        self._configure()
        return infos

    def _check_drive(self, drive: _Drive, info: NodeInfo) -> None:
        if info.device_type & 0xFFFF != 402:
            raise DeviceError(f"node {info.node_id}: device type 0x{info.device_type:08X} is not a CiA 402 drive")
        if "CYCLIC SYNCHRONOUS TORQUE" not in info.modes:
            raise DeviceError(f"node {info.node_id}: the drive does not support cyclic synchronous torque "
                              f"(0x6502 lists {', '.join(info.modes) or 'nothing'})")  # fmt: skip

    def _bind(self, drive: _Drive) -> None:
        """Find the objects the loop needs in the mapping the drive reported."""
        # BaseNode402's pointers are PdoVariables (canopen annotates them as maps)
        node: Any = drive.node
        rx: dict[int, Any] = node.rpdo_pointers
        tx: dict[int, Any] = node.tpdo_pointers
        for direction, indices, name in REQUIRED_DRIVE_OBJECTS:
            found = rx if direction is PdoDirection.RPDO else tx
            if not any(i in found for i in indices):
                raise DeviceError(f"node {node.id}: the {name} ({' or '.join(f'0x{i:04X}' for i in indices)}) "
                                  f"is in none of its enabled {direction.upper()}s; map it")  # fmt: skip
        drive.fine = 0x2071 in rx
        drive.target = rx[0x2071] if drive.fine else rx[0x6071]
        drive.target_field = _PdoField(drive.target)
        drive.fine_torque = 0x2077 in tx
        drive.torque = _PdoField(tx[0x2077] if drive.fine_torque else tx[0x6077])
        drive.position, drive.velocity = _PdoField(tx[0x6064]), _PdoField(tx[0x606C])
        for index in (0x6041, 0x6064, 0x606C, 0x2077 if drive.fine_torque else 0x6077):
            self._expect(int(node.id), tx[index].pdo_parent)

    def _expect(self, node_id: int, pdo: Any) -> None:
        if pdo.trans_type is None or not 1 <= pdo.trans_type <= 1:
            raise DeviceError(f"node {node_id}: {pdo.name} (COB-ID 0x{pdo.cob_id:03X}) has transmission type "
                              f"{pdo.trans_type}; the loop needs it on every SYNC (type 1)")  # fmt: skip
        if pdo.cob_id not in self._expected:
            self._expected.add(pdo.cob_id)
            pdo.add_callback(self._arrival)

    def _bind_sensor(self) -> None:
        self.sensor.tpdo.read()
        for index, name in REQUIRED_SENSOR_OBJECTS:
            for pdo in self.sensor.tpdo.values():
                var = next((x for x in pdo.map if x.index == index), None) if pdo.enabled else None
                if var is not None:
                    self._sensor_vars[index] = _PdoField(var)
                    self._expect(self.sensor.id or 0, pdo)
                    break
            else:
                raise DeviceError(f"node {self.sensor.id}: the {name} (0x{index:04X}) is in none of its enabled TPDOs")

    def _configure(self) -> None:
        """0x1006 in every node; the master's heartbeat, consumed by the drives (0x1016)."""
        us = round(self.period * 1e6)
        consumer = (self.master_id << 16) | max(round(self.heartbeat_timeout * 1000), 1)
        hb = max(round(self.heartbeat_timeout * 1000 / 3), 1)
        self._producer = self.network.send_periodic(0x700 + self.master_id, bytes([5]), hb / 1000)
        for node in self.nodes:
            node.sdo.download(0x1006, 0, us.to_bytes(4, "little"))
            node.sdo.download(0x1017, 0, hb.to_bytes(2, "little"))
        for drive in self.drives:
            drive.node.sdo.download(0x1016, 1, consumer.to_bytes(4, "little"))

    # -- supervision callbacks (the network's receive thread)
    def _heartbeat_of(self, node_id: int) -> Any:
        def on_heartbeat(state: int) -> None:
            self._heartbeat[node_id] = time.monotonic()

        return on_heartbeat

    def _emcy_of(self, node_id: int) -> Any:
        def on_emcy(entry: Any) -> None:
            kind = MasterEventKind.EMCY if entry.code else MasterEventKind.EMCY_RESET
            with self.lock:
                self.events.append(MasterEvent(time.monotonic(), node_id, kind, str(entry), entry.code))

        return on_emcy

    def _arrival(self, pdo: Any) -> None:
        self._arrived.add(pdo.cob_id)
        if self._arrived >= self._expected:
            self._answered.set()

    # -- the state machine
    def start(self, timeout: float = 2.0) -> None:
        """NMT OPERATIONAL, cyclic synchronous torque, then switch on and enable every drive.

        A background cycle (RPDOs then SYNC every period, :meth:`hold`) runs while
        ``BaseNode402`` walks the state machine, and goes on after this returns (the drives
        watch the SYNC): the runtime takes over with :meth:`take_over`. A drive that does not
        reach OPERATION ENABLED within ``timeout`` is a :class:`DeviceError` naming it and its
        state (the background cycle is then stopped).
        """
        for drive in self.drives:
            drive.target.raw = 0
        for node in self.nodes:
            node.nmt.state = "OPERATIONAL"
        self.hold()
        try:
            for drive in self.drives:
                self._enable(drive, timeout)
        except BaseException:
            self.take_over()
            raise

    def _enable(self, drive: _Drive, timeout: float) -> None:
        node = drive.node
        node.TIMEOUT_SWITCH_STATE_FINAL = timeout
        if node.state == DriveState.FAULT:
            node.reset_from_fault()
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"  # BaseNode402 only logs a refusal: check it
        if node.tpdo_values.get(0x6061, node.sdo[0x6061].raw) != OperationMode.CYCLIC_SYNCHRONOUS_TORQUE:
            raise DeviceError(f"node {node.id}: the drive did not switch to cyclic synchronous torque (0x6061)")
        try:
            node.state = "OPERATION ENABLED"
        except RuntimeError:
            word = node.statusword
            raise DeviceError(
                f"node {node.id}: the drive did not reach OPERATION ENABLED within {timeout:g} s; it is in "
                f"{state_of(word) or 'an unknown state'} (statusword 0x{word:04X}): check its enable input (STO), "
                "its power stage and its error code (0x603F)"
            ) from None

    def hold(self) -> None:
        """Run the cycle in a background thread with the targets as they are (between trials)."""
        if self._cycler is not None:
            return
        self.receive_in_thread()  # the background cycle's answers: the receive thread's
        self._cycling.set()

        def run() -> None:
            deadline = time.perf_counter()
            while self._cycling.is_set():
                self.cycle()
                deadline += self.period
                time.sleep(max(deadline - time.perf_counter(), 0.0))

        self._cycler = threading.Thread(target=run, name="tractionlab-master-cycle", daemon=True)
        self._cycler.start()

    def take_over(self) -> None:
        """Stop the background cycle: the caller now runs :meth:`cycle` every period."""
        self._cycling.clear()
        if self._cycler is not None:
            self._cycler.join(timeout=1.0)
            self._cycler = None

    def quick_stop(self) -> None:
        """Controlword quick stop (0x0002) to every drive now (by PDO, then a SYNC applies it)."""
        for drive in self.drives:
            rx: dict[int, Any] = drive.node.rpdo_pointers
            rx[0x6040].raw = 0x0002
        self.cycle()

    def disable(self) -> None:
        """Controlword shutdown (0x0006) to every drive: the power stage off (by PDO and a SYNC)."""
        for drive in self.drives:
            rx: dict[int, Any] = drive.node.rpdo_pointers
            rx[0x6040].raw = 0x0006
            drive.target.raw = 0
        self.cycle()

    # -- the cycle
    def write(self, tensions: Sequence[float]) -> None:
        """Set each drive's target torque for cable tensions ``tensions`` (N, cable 1 and 2)."""
        for drive, tension in zip(self.drives, tensions, strict=True):
            torque = float(tension) * drive.params.torque_per_tension
            field = drive.target_field
            assert field is not None  # bound by connect()
            if drive.fine:
                field.set(torque)
            else:
                field.set(int(max(min(round(drive.params.per_mille(torque)), 32767), -32768)))

    def cycle(self) -> None:
        """Send every drive's enabled RPDOs, then the SYNC that applies them and asks the answers
        (in the loop's own reception, the frames received before are passed on first: only what
        comes after this SYNC answers it)."""
        self.drain()
        self._arrived = set()
        self._answered.clear()
        for drive in self.drives:
            for pdo in drive.node.rpdo.values():
                if pdo.enabled:
                    pdo.transmit()
        self.network.sync.transmit()

    def wait(self, timeout: float) -> bool:
        """Wait until every expected TPDO answered the last SYNC; False at the timeout (the
        COB-IDs missing then are kept for :meth:`faults`). In the loop's own reception
        (:meth:`receive_in_loop`) the caller's thread reads the frames meanwhile."""
        if self._in_loop:
            answered = self._receive(timeout)
        else:
            answered = self._answered.wait(timeout)
        if answered:
            return True
        self._missing = sorted(self._expected - self._arrived)
        return False

    # -- the loop's own reception (a trial)
    def receive_in_loop(self) -> None:
        """From now on the caller's thread reads the bus (:meth:`wait`, :meth:`drain`): the
        network's receive thread is stopped. Every frame then reaches ``canopen`` (PDOs,
        heartbeats, EMCY) in the loop itself, as the receive thread would pass it, without the
        hand-over from one thread to another (a wake-up and the interpreter lock, each period).
        :meth:`receive_in_thread` gives the bus back to a receive thread."""
        if self._in_loop:
            return
        notifier = self.network.notifier
        if notifier is not None:
            notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
            if any(t.is_alive() for t in receive_threads(self.network)):
                raise DeviceError("the bus's receive thread did not stop: the loop cannot read the bus")
            self.network.check()  # a receive thread that died of a bus error: say so now
        self._in_loop = True

    def receive_in_thread(self) -> None:
        """A receive thread reads the bus again (between trials: SDO, the background cycle)."""
        if not self._in_loop:
            return
        self._in_loop = False
        network = self.network
        network.notifier = can.Notifier(self._bus(), network.listeners, network.NOTIFIER_CYCLE)

    def drain(self) -> int:
        """Pass every frame already received to ``canopen`` (in the loop's own reception: the
        heartbeats and EMCYs that came between two cycles, so that a fault is seen at the next
        sample); returns how many (0 with a receive thread)."""
        if not self._in_loop:
            return 0
        bus, n = self._bus(), 0
        while (msg := bus.recv(0.0)) is not None:
            self._dispatch(msg)
            n += 1
        return n

    def _dispatch(self, msg: can.Message) -> None:
        """One frame to ``canopen``'s listeners, as python-can's notifier passes it."""
        for listener in self.network.listeners:
            listener(msg)

    def _bus(self) -> can.BusABC:
        """The network's bus (a disconnected network: :class:`DeviceError`)."""
        if self.network.bus is None:
            raise DeviceError("the CAN network is not connected")
        return self.network.bus

    def _receive(self, timeout: float) -> bool:
        """Read frames (each to ``canopen``, :meth:`_dispatch`) until every expected TPDO has
        answered the last SYNC, or ``timeout`` s."""
        bus, clock = self._bus(), time.perf_counter
        end = clock() + timeout
        while not self._arrived >= self._expected:
            remaining = end - clock()
            if remaining <= 0.0:
                return False
            msg = bus.recv(remaining)
            if msg is None:
                return False
            self._dispatch(msg)
        return True

    def read(self) -> Feedback:
        """The last PDOs received, in SI units."""
        words, states, lengths, rates, tensions = [], [], np.zeros(2), np.zeros(2), np.zeros(2)
        for i, drive in enumerate(self.drives):
            p = drive.params
            word = int(drive.node.tpdo_values.get(0x6041, 0))
            words.append(word)
            states.append(state_of(word))
            per_count = p.length_per_count
            lengths[i] = self.zero_length[i] - drive.position.raw * per_count
            rates[i] = -drive.velocity.raw * per_count
            torque = drive.torque.raw if drive.fine_torque else drive.torque.raw * p.rated_torque / 1000.0
            tensions[i] = torque / p.torque_per_tension
        s = self._sensor_vars
        return Feedback((words[0], words[1]), (states[0], states[1]), lengths, rates, tensions,
                        float(s[0x2120].raw), float(s[0x2121].raw), float(s[0x2110].raw))  # fmt: skip

    def faults(self, answered: bool = True) -> list[MasterEvent]:
        """What is wrong on the bus now: stale PDOs, heartbeat timeouts, drives out of OPERATION
        ENABLED, EMCYs and bus errors since the last call (each also appended to :attr:`events`)."""
        now = time.monotonic()
        found: list[MasterEvent] = []
        with self.lock:
            found += [e for e in self.events[self._seen :] if e.kind is MasterEventKind.EMCY]
            self._seen = len(self.events)
        if not answered:
            missing = ", ".join(f"0x{c:03X}" for c in self._missing) or "none by then: they came late"
            found.append(
                MasterEvent(
                    now, 0, MasterEventKind.STALE, f"no answer in time to the last SYNC from COB-ID(s) {missing}"
                )
            )
        for node in self.nodes:
            last = self._heartbeat.get(node.id)
            if last is not None and now - last > self.heartbeat_timeout:
                found.append(
                    MasterEvent(now, node.id, MasterEventKind.HEARTBEAT, f"no heartbeat for {now - last:.3f} s")
                )
        for drive in self.drives:
            word = int(drive.node.tpdo_values.get(0x6041, 0))
            if state_of(word) is not DriveState.OPERATION_ENABLED:
                message = f"left OPERATION ENABLED: {state_of(word)} (statusword 0x{word:04X})"
                found.append(MasterEvent(now, drive.params.node_id, MasterEventKind.STATE, message))
        try:
            self.network.check()
        except Exception as err:  # the receive thread died: the bus is gone
            found.append(MasterEvent(now, 0, MasterEventKind.BUS, f"bus error: {err}"))
        with self.lock:
            self.events += [e for e in found if e.kind is not MasterEventKind.EMCY]
        return found

    def close(self) -> None:
        """Stop the background cycle and the master's heartbeat (the network is the caller's)."""
        self.take_over()
        if self._in_loop:  # the network back as it was given, with a receive thread (if the bus works)
            try:
                self.drain()
            except Exception:  # the bus is gone: nothing to give back
                self._in_loop = False
            else:
                self.receive_in_thread()
        if self._producer is not None:
            self._producer.stop()
            self._producer = None
