"""Simulated CiA 402 winch drives and a sensor node on a CAN bus, in lock-step with SYNC.

:class:`SimulatedRig` puts the device on a bus (python-can's ``virtual`` interface by default, or
SocketCAN): two :class:`SimulatedDrive` (``canopen`` local nodes with the object dictionary of
``data/cia402_winch.eds``, the CiA 402 state machine of :mod:`tractionlab.device.cia402`, cyclic
synchronous torque) and a :class:`SensorNode` (``data/sensor_node.eds``: the load cell at the
brace and the side-bending sensor at the hip). They share one plant (:class:`RigPlant`): the
paper's leg (:class:`tractionlab.LegPlant`, RK4 in 2 substeps, as ``tractionlab run`` integrates
it, on floats) or the MuJoCo plant of a ``[plant]`` table (``plant_parameters``). On each SYNC the
rig, in this order:

1. applies every drive's synchronous RPDOs received since the last SYNC (controlword, target
   torque, mode of operation) and ticks its state machine by one period;
2. turns each drive's motor torque (limited by its current limit, 0 unless OPERATION ENABLED in
   cyclic synchronous torque mode, ramping down in a quick stop or fault reaction) into a cable
   tension ``T gear / r`` (a cable cannot push) and advances the leg by one period ``dt``
   (lock-step: the period is simulated between the SYNC and the answers);
3. samples the drives (encoder position and velocity, torque actual) and the sensors (side bending
   and its rate; the load cell reads the traction of the tensions just applied at the new pose),
   with quantisation (``quantise``) and bounded noise (``noise``) if asked;
4. sends every node's synchronous TPDOs back to back, mapped as the nodes' own mapping objects
   say now (read when the node enters OPERATIONAL, so a master may remap in PRE-OPERATIONAL,
   and turned into ``struct`` layouts then).

The rig times itself: :meth:`SimulatedRig.sync_timing` gives its own time per SYNC, from the
SYNC's callback to the last TPDO sent (wall and CPU).

Faults (:class:`DriveFault`) can be injected into a drive from a test or a drill:
:meth:`SimulatedRig.inject`. A drive also detects, by itself, a following error (its torque
actual further than its window from the target for longer than its time-out: a saturated
current), a missed SYNC (none for ``SYNC_LOSS_CYCLES`` = 10 communication cycles, 0x1006) and the loss of the master's
heartbeat (its consumer time, 0x1016): an EMCY, then the fault reaction (0x605E) or the abort
connection option (0x6007, default 3: quick stop). Without SYNC the simulated plant keeps
running in real time (a watchdog thread), so a drive's own quick stop is simulated too.

The sensor node's object 0x2F00 ("simulation: place the leg": side bending, rate, trial, arm) puts
the leg at a state at the next SYNC instead of advancing it: it is how a runtime starts each trial
of a simulated session where ``tractionlab run`` starts it (the leg at rest at the plan's start
pose), through the bus; the rig then adds that trial's initial error and draws its sensor noise
as the session's simulation does (:class:`SimulationSettings`).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from functools import partial
from typing import Any, ClassVar

import canopen
import numpy as np
from canopen.sdo import SdoAbortedError

from tractionlab.clinic.session import SensorNoise, SessionSensors
from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.toml import choice
from tractionlab.core.validation import ValidationError
from tractionlab.device.cia402 import (
    DriveCommand,
    DriveState,
    OperationMode,
    decode_controlword,
    statusword,
    transition,
)
from tractionlab.device.config import DriveParameters, shipped
from tractionlab.model.dynamics import Disturbance, LegPlant
from tractionlab.model.mujoco._scalar import PlanarGeometry
from tractionlab.model.mujoco.params import PlantParameters
from tractionlab.model.robot import Robot
from tractionlab.sim.mujoco_blocks import MujocoCablePlant, MujocoCableState

__all__ = [
    "EMCY_CODES",
    "EXACT_MAPPING",
    "DriveFault",
    "RigPlant",
    "SensorNode",
    "SimulatedDrive",
    "SimulatedRig",
    "SimulationSettings",
    "SyncTiming",
]

NMT_OPERATIONAL = "OPERATIONAL"
#: Communication cycles (0x1006) without SYNC after which a drive reacts (0x6007): 50 ms at 5 ms, a
#: margin for a master in Python on a shared machine (a drive's own setting; 3-10 are common).
SYNC_LOSS_CYCLES = 10


class DriveFault(StrEnum):
    """Faults a test can inject into a simulated drive (:meth:`SimulatedRig.inject`)."""

    #: The torque loop cannot follow: EMCY 0x8611, fault reaction, FAULT.
    FOLLOWING_ERROR = "following_error"
    #: An over-current in the power stage: EMCY 0x2310, fault reaction, FAULT.
    OVER_CURRENT = "over_current"
    #: The drive stops answering SYNC: its PDOs go stale (it stays in its state).
    SILENT = "silent"
    #: The drive's heartbeat producer stops.
    NO_HEARTBEAT = "no_heartbeat"
    #: The drive's enable input drops: it leaves OPERATION ENABLED for SWITCH ON DISABLED.
    DISABLE = "disable"
    #: Safe torque off: the drive never switches on (it stays in READY TO SWITCH ON).
    NO_ENABLE = "no_enable"


#: A drive mapping that carries the torques exactly (REAL64, N m at the motor): controlword and
#: mode in RPDO 1, the target torque 0x2071 in RPDO 2; statusword, torque actual (INTEGER16), mode
#: display and error register in TPDO 1, position and velocity in TPDO 2, the REAL64 torque actual
#: 0x2077 in TPDO 3 (for :meth:`SimulatedRig.for_prescription` with ``exact``).
EXACT_MAPPING: dict[int, Any] = {
    0x1600: [(0x6040, 0, 16), (0x6060, 0, 8)],
    0x1401: (0x300, 1),  # + node-ID
    0x1601: [(0x2071, 0, 64)],
    0x1802: (0x380, 1),  # + node-ID
}

#: EMCY error codes (CiA 301 / CiA 402) the simulated drives send.
EMCY_CODES: dict[str, int] = {
    "following_error": 0x8611,
    "over_current": 0x2310,
    "heartbeat": 0x8130,
    "sync": 0x8100,
}
#: Error register (0x1001) bits of each EMCY: generic, plus current / communication / profile.
_REGISTER = {"following_error": 0x21, "over_current": 0x03, "heartbeat": 0x11, "sync": 0x11}


#: Exact sensors.
NO_NOISE = SensorNoise(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SimulationSettings:
    """What the simulation adds to the device, trial by trial, as ``tractionlab run`` simulates it.

    When a runtime places the leg for trial ``i`` (object 0x2F00), the rig draws from
    ``numpy.random.default_rng([seed, i])`` the initial-state error
    ``uniform(-initial_error, initial_error)`` added to the side bending, then the session's
    sensors (:class:`tractionlab.clinic.session.SessionSensors`) draw their noise table of
    ``samples`` samples: the same numbers, in the same order, as the session's simulation.

    Parameters
    ----------
    seed : int
    initial_error : float
        rad.
    noise : SensorNoise
        The session's sensor noise (default none at all).
    samples : int
        Noise rows drawn per trial (at least the trial's samples and its stop ramp).
    """

    seed: int = 0
    initial_error: float = 0.0
    noise: SensorNoise = NO_NOISE
    samples: int = 1

    def __post_init__(self) -> None:
        v.integer("simulation.seed", self.seed, minimum=0)
        object.__setattr__(self, "initial_error", v.nonnegative("simulation.initial_error", self.initial_error))
        if not isinstance(self.noise, SensorNoise):
            raise ValidationError("simulation.noise", self.noise, "a tractionlab SensorNoise")
        v.integer("simulation.samples", self.samples, minimum=1)


# ---------------------------------------------------------------------------- PDOs of a local node
#: A node's computed objects: index -> the value now (the drive's and the sensor node's readings).
Readers = dict[int, Callable[[], Any]]


def _layout(pdo: Any) -> list[tuple[Any, struct.Struct, int]] | None:
    """``[(OD variable, struct, byte offset)]`` of a PDO's mapped objects, or None when one of them
    is not a whole number of bytes of its type (then canopen's own per-variable path is used)."""
    fields = []
    for var in pdo.map:
        if not var.length:
            continue
        byte, bit = divmod(int(var.offset), 8)
        form = var.od.STRUCT_TYPES.get(var.od.data_type)
        if form is None or bit or int(var.length) != 8 * form.size:
            return None
        fields.append((var.od, form, byte))
    return fields


class _Rpdo:
    """A receive PDO's mapped objects as byte ranges of its frame (read at each (re)mapping)."""

    def __init__(self, pdo: Any) -> None:
        self.pdo = pdo
        fields = _layout(pdo)
        self.fields = None if fields is None else [(od.index, od.subindex, od, a, a + f.size) for od, f, a in fields]
        self.size = 0 if not self.fields else self.fields[-1][4]

    def store(self, node: canopen.LocalNode) -> None:
        """Write the last frame's objects to ``node`` as an SDO download would (its write callbacks, then its store)."""
        data = self.pdo.data
        if self.fields is None or len(data) < self.size:  # canopen's path (and its length check)
            for var in self.pdo.map:
                if var.length:
                    node.set_data(var.index, var.subindex, bytes(var.get_data()))
            return
        callbacks, store = node._write_callbacks, node.data_store  # canopen's LocalNode.set_data, inline
        for index, sub, od, a, b in self.fields:
            chunk = bytes(data[a:b])
            for callback in callbacks:
                callback(index=index, subindex=sub, od=od, data=chunk)
            store.setdefault(index, {})[sub] = chunk


def _stored(node: canopen.LocalNode, od: Any) -> Any:
    return od.decode_raw(node.get_data(od.index, od.subindex))


def _integer(read: Callable[[], Any]) -> int:
    return int(read())


class _Tpdo:
    """A transmit PDO as one ``struct`` layout and a reader per mapped object (read at each (re)mapping)."""

    def __init__(self, pdo: Any, node: canopen.LocalNode, readers: Readers) -> None:
        self.pdo, self.cob_id, self.every = pdo, int(pdo.cob_id), int(pdo.trans_type or 1)
        fields = _layout(pdo)
        self.form: struct.Struct | None = None
        self.readers: list[Callable[[], Any]] = []
        if fields is None:
            return
        self.form = struct.Struct("<" + "".join(f.format.lstrip("<=") for _, f, _ in fields))
        for od, _, _ in fields:
            read = readers.get(od.index)
            integer = od.data_type in canopen.objectdictionary.INTEGER_TYPES
            if read is None:  # a stored object: as the node holds it now
                self.readers.append(partial(_stored, node, od))
            elif integer:
                self.readers.append(partial(_integer, read))
            else:
                self.readers.append(read)

    def frame(self, node: canopen.LocalNode) -> bytes:
        """The PDO's data now."""
        if self.form is None:
            for var in self.pdo.map:
                if var.length:
                    var.set_data(node.get_data(var.index, var.subindex))
            return bytes(self.pdo.data)
        try:
            return self.form.pack(*[read() for read in self.readers])
        except struct.error:
            raise ValueError(f"PDO 0x{self.cob_id:X}: a value does not fit its mapped object") from None


@dataclass
class _Pdos:
    """A local node's PDOs as its mapping objects say (read on entering OPERATIONAL).

    The frames are encoded and decoded with ``struct`` layouts made from the mapping when it is
    read (as a drive's firmware does), not object by object through canopen at every SYNC.
    """

    node: canopen.LocalNode
    readers: Readers = field(default_factory=dict)
    rpdos: list[_Rpdo] = field(default_factory=list)
    tpdos: list[_Tpdo] = field(default_factory=list)
    received: dict[int, bool] = field(default_factory=dict)
    syncs: int = 0

    def read(self) -> None:
        """(Re)read the mapping of every enabled PDO from the node's own object dictionary."""
        self.rpdos, self.tpdos = [], []
        rx: Any = self.node.rpdo.map
        tx: Any = self.node.tpdo.map
        for pdo in [*rx.values(), *tx.values()]:
            pdo.read()
        for pdo in rx.values():
            if pdo.enabled:
                self.rpdos.append(_Rpdo(pdo))
                if self._on_rpdo not in pdo.callbacks:
                    pdo.add_callback(self._on_rpdo)
        self.tpdos = [_Tpdo(pdo, self.node, self.readers) for pdo in tx.values() if pdo.enabled]

    def _on_rpdo(self, pdo: Any) -> None:
        if pdo.trans_type is not None and pdo.trans_type >= 254:  # event-driven: applied at once
            _Rpdo(pdo).store(self.node)
        else:
            self.received[pdo.cob_id] = True

    def apply(self) -> None:
        """Apply the synchronous RPDOs received since the last SYNC (CiA 301: at the SYNC)."""
        if not self.received:
            return
        for rpdo in self.rpdos:
            if self.received.pop(rpdo.pdo.cob_id, False):
                rpdo.store(self.node)

    def transmit(self) -> None:
        """Send the synchronous TPDOs due at this SYNC (transmission type n: every n-th SYNC), back to back."""
        self.syncs += 1
        due = [t for t in self.tpdos if t.every <= 240 and not self.syncs % t.every]
        frames = [(t.cob_id, t.frame(self.node)) for t in due]  # sampled first, then sent together
        send = self.node.network.send_message
        for cob_id, data in frames:
            send(cob_id, data)


# ---------------------------------------------------------------------------- a drive
class SimulatedDrive:
    """One simulated winch drive (CiA 402, cyclic synchronous torque); see the module docstring.

    Parameters
    ----------
    params : DriveParameters
        Gear, drum, encoder, torque constant, current limit, EDS.
    quantise : bool
        Round the applied torque to the drive's resolution (1 per mille of the rated torque) and
        the encoder to its increments. Off, the torque of the REAL64 target (0x2071) is exact.
    mapping : dict, optional
        ``{mapping index: [(index, subindex, bits), ...]}`` replacing the EDS defaults of PDO
        mapping objects (0x1600-0x1601, 0x1A00-0x1A03), and ``{comm index: (cob_id, type)}``
        entries for the communication objects (0x1400-0x1401, 0x1800-0x1803): a drive mapped
        differently, for a master that must read the mapping.
    """

    def __init__(
        self, params: DriveParameters, *, quantise: bool = True, mapping: dict[int, Any] | None = None
    ) -> None:
        if not isinstance(params, DriveParameters):
            raise ValidationError("drive", params, "tractionlab DriveParameters")
        self.params = params
        self.quantise = bool(quantise)
        self.node = canopen.LocalNode(params.node_id, params.eds)
        self.pdos = _Pdos(self.node, {index: partial(read, self) for index, read in self._READ.items()})
        self.state = DriveState.NOT_READY_TO_SWITCH_ON
        self.transitions: list[int] = []
        self.faults: set[DriveFault] = set()
        self.error: str = ""
        self.torque = 0.0  # applied motor torque, N m
        self.target = 0.0  # demanded motor torque, N m
        self.limited = False
        self._controlword = 0
        self._mode = 0
        self._fine = False
        self._over_window = 0.0
        self._position = 0
        self._velocity = 0
        self.emcy: list[int] = []
        self._targets = {0x6071: 0.0, 0x2071: 0.0}  # the last target torques written (raw), as 0x6040 is
        for (index, sub), raw in params.object_values().items():
            self._set(index, sub, raw)
        for index, entries in (mapping or {}).items():
            self._remap(index, entries)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        for index in self._targets:
            self._targets[index] = float(self._raw(index))

    # -- object dictionary
    def _set(self, index: int, sub: int, raw: Any) -> None:
        var = self.node.object_dictionary.get_variable(index, sub)
        assert var is not None
        self.node.data_store.setdefault(index, {})[sub] = var.encode_raw(raw)

    def _remap(self, index: int, entries: Any) -> None:
        if 0x1400 <= index <= 0x1401 or 0x1800 <= index <= 0x1803:
            cob_id, kind = entries
            if cob_id & 0x7F == 0:  # a predefined base: add the node-ID
                cob_id |= self.params.node_id
            self._set(index, 1, cob_id)
            self._set(index, 2, kind)
            return
        self._set(index, 0, 0)
        for i, (obj, sub, bits) in enumerate(entries, start=1):
            self._set(index, i, (obj << 16) | (sub << 8) | bits)
        self._set(index, 0, len(entries))

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        read = self._READ.get(index)
        return None if read is None else read(self)

    def _torque_per_mille(self) -> int:
        return round(max(min(self.params.per_mille(self.torque), 32767), -32768))

    def _current_per_mille(self) -> int:
        return round(max(min(1000.0 * self.current / self.params.rated_current, 32767), -32768))

    #: The objects the drive computes when read (the others are stored).
    _READ: ClassVar[dict[int, Callable[[SimulatedDrive], Any]]] = {
        0x6041: lambda d: d.statusword,
        0x6061: lambda d: d._mode,
        0x6064: lambda d: d._position,
        0x606C: lambda d: d._velocity,
        0x6077: lambda d: d._torque_per_mille(),
        0x2077: lambda d: d.torque,
        0x6078: lambda d: d._current_per_mille(),
        0x603F: lambda d: EMCY_CODES.get(d.error, 0),
        0x1001: lambda d: _REGISTER.get(d.error, 0),
    }

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x6040:
            self.command(od.decode_raw(data))
        elif index in self._targets:
            self._targets[index] = float(od.decode_raw(data))
        elif index == 0x6060:
            mode = od.decode_raw(data)
            if mode not in (OperationMode.NO_MODE, OperationMode.CYCLIC_SYNCHRONOUS_TORQUE):
                raise SdoAbortedError(0x06090030)  # value range exceeded: only CST is supported
            self._mode = mode

    @property
    def statusword(self) -> int:
        """The statusword (0x6041) now."""
        warning = DriveFault.NO_ENABLE in self.faults
        return statusword(self.state, warning=warning, internal_limit=self.limited)

    @property
    def current(self) -> float:
        """Motor current, A."""
        return self.torque / self.params.torque_constant

    def _raw(self, index: int) -> Any:
        var: Any = self.node.object_dictionary[index]
        stored = self.node.data_store.get(index, {}).get(0)
        return var.decode_raw(stored if stored is not None else self.node.get_data(index, 0))

    # -- state machine
    def boot(self) -> None:
        """Power-up: transitions 0 and 1 (self-test passed) to SWITCH ON DISABLED."""
        self.state = DriveState.SWITCH_ON_DISABLED
        self.transitions += [0, 1]

    def command(self, controlword: int) -> None:
        """Process a controlword (0x6040), written by SDO or applied from an RPDO."""
        cmd = decode_controlword(controlword, self._controlword)
        self._controlword = int(controlword)
        if cmd is DriveCommand.NONE or self.state is DriveState.FAULT_REACTION_ACTIVE:
            return
        option = int(self._raw(0x605A)) if self.state is DriveState.QUICK_STOP_ACTIVE else 0  # 0x605A: for 16 only
        step = transition(self.state, cmd, option)
        if not step.numbers:
            return
        if 3 in step.numbers and DriveFault.NO_ENABLE in self.faults:
            return  # safe torque off: the power stage cannot be switched on
        if step.numbers == (15,):
            self.error = ""
            self.faults -= {DriveFault.FOLLOWING_ERROR, DriveFault.OVER_CURRENT}
            self.node.emcy.reset()
        self.state = step.state
        self.transitions += list(step.numbers)

    def fault(self, kind: str) -> None:
        """Transition 13: an EMCY with the fault's code, then the fault reaction."""
        if self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            return
        self.error = kind
        self.emcy.append(EMCY_CODES[kind])
        self.node.emcy.send(EMCY_CODES[kind], _REGISTER[kind])
        self.state = DriveState.FAULT_REACTION_ACTIVE
        self.transitions.append(13)

    def lose_connection(self, kind: str) -> None:
        """The master is gone (SYNC or heartbeat): EMCY, then the abort connection option (0x6007)."""
        if self.state is not DriveState.OPERATION_ENABLED:
            return
        option = int(self._raw(0x6007))
        if option == 1:
            self.fault(kind)
            return
        self.emcy.append(EMCY_CODES[kind])
        self.node.emcy.send(EMCY_CODES[kind], _REGISTER[kind])
        if option == 2:
            self.command(0x0000)
        elif option == 3:
            self.command(0x0002)

    def tick(self, dt: float) -> None:
        """One period: automatic transitions, the torque applied over the period, fault detection."""
        if DriveFault.DISABLE in self.faults and self.state is DriveState.OPERATION_ENABLED:
            self.state = DriveState.SWITCH_ON_DISABLED
            self.transitions.append(9)
        for kind in (DriveFault.FOLLOWING_ERROR, DriveFault.OVER_CURRENT):
            if kind in self.faults:
                self.fault(str(kind))
        p = self.params
        slope = p.torque_slope * dt
        if self.state is DriveState.OPERATION_ENABLED and self._mode == OperationMode.CYCLIC_SYNCHRONOUS_TORQUE:
            self.target = self._target()
            applied = min(max(self.target, -p.torque_limit), p.torque_limit)
            self.limited = applied != self.target
            if self.quantise:
                applied = round(p.per_mille(applied)) * p.rated_torque / 1000.0
            self.torque = applied
            self._follow(dt)
        elif self.state in (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE):
            self._ramp(slope)
        else:
            self.torque, self.target, self.limited = 0.0, 0.0, False

    def _target(self) -> float:
        if self._fine:
            return self._targets[0x2071]
        return self._targets[0x6071] * self.params.rated_torque / 1000.0

    def _follow(self, dt: float) -> None:
        p = self.params
        self._over_window = self._over_window + dt if abs(self.target - self.torque) > p.following_error else 0.0
        if self._over_window > p.following_error_time:
            self.fault("following_error")

    def _ramp(self, slope: float) -> None:
        """The drive's own stop: the torque ramps to zero (0x6087), then the stop completes."""
        if self.state is DriveState.FAULT_REACTION_ACTIVE:
            # an over-current switches the power stage off at once; other faults follow 0x605E
            option = 0 if self.error == "over_current" else int(self._raw(0x605E))
        else:
            option = int(self._raw(0x605A))
        self.torque = 0.0 if option == 0 else math.copysign(max(abs(self.torque) - slope, 0.0), self.torque)
        self.limited = False
        if self.torque != 0.0:
            return
        if self.state is DriveState.FAULT_REACTION_ACTIVE:
            self.state = DriveState.FAULT
            self.transitions.append(14)
        elif not 5 <= option <= 8:
            self.state = DriveState.SWITCH_ON_DISABLED
            self.transitions.append(12)

    def operational(self) -> None:
        """NMT OPERATIONAL entered: read the PDO mapping as it stands now."""
        self.pdos.read()
        self._fine = any(var.index == 0x2071 for rpdo in self.pdos.rpdos for var in rpdo.pdo.map)

    def sample(self, length: float, length_rate: float, zero_length: float) -> None:
        """Encoder position and velocity from the cable's length and rate (winding in counts up)."""
        counts = (zero_length - length) / self.params.length_per_count
        rate = -length_rate / self.params.length_per_count
        self._position = math.floor(counts) if self.quantise else round(counts)
        self._velocity = round(rate)

    @property
    def tension(self) -> float:
        """The cable tension the applied torque gives, N (a cable cannot push)."""
        return max(self.torque, 0.0) / self.params.torque_per_tension


# ---------------------------------------------------------------------------- the sensor node
class SensorNode:
    """The load cell at the brace and the side-bending sensor at the hip (``data/sensor_node.eds``).

    Parameters
    ----------
    node_id : int
        CANopen node-ID (default 10).
    resolution : tuple of 3 floats
        Quantisation steps of side bending (rad), its rate (rad/s) and the load cell (N) when the
        rig quantises; default a 17-bit angle encoder, 1e-4 rad/s and 0.1 N.
    """

    def __init__(self, node_id: int = 10, resolution: Sequence[float] = (2 * math.pi / 2**17, 1e-4, 0.1)) -> None:
        if not 1 <= v.integer("sensor.node_id", node_id) <= 127:
            raise ValidationError("sensor.node_id", node_id, "a CANopen node-ID in [1, 127]")
        self.resolution = tuple(v.positive(f"sensor.resolution[{i}]", x) for i, x in enumerate(resolution))
        if len(self.resolution) != 3:
            raise ValidationError("sensor.resolution", resolution, "3 steps (angle, rate, force)")
        self.node = canopen.LocalNode(node_id, str(shipped("sensor_node.eds")))
        self.pdos = _Pdos(self.node, {0x2120: lambda: self.values[0], 0x2121: lambda: self.values[1],
                                      0x2110: lambda: self.values[2]})  # fmt: skip
        self.values = (0.0, 0.0, 0.0)  # gamma, gamma_dot, traction
        self.silent = False
        self.node.add_read_callback(self._on_read)

    def operational(self) -> None:
        """NMT OPERATIONAL entered: read the PDO mapping as it stands now."""
        self.pdos.read()

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        return {0x2120: self.values[0], 0x2121: self.values[1], 0x2110: self.values[2]}.get(index)

    def placement(self) -> tuple[float, float, int] | None:
        """The placement armed by 0x2F00 (side bending, rate, trial), once (the arm flag is cleared)."""
        store = self.node.data_store.get(0x2F00, {})
        if store.get(4, b"\x00") == b"\x00":
            return None
        store[4] = b"\x00"
        gamma, rate = (struct.unpack("<d", store.get(i, bytes(8)))[0] for i in (1, 2))
        trial = struct.unpack("<H", store.get(3, bytes(2)))[0]
        return gamma, rate, trial


# ---------------------------------------------------------------------------- the plants
class RigPlant(StrEnum):
    """The plant behind the simulated drives."""

    #: The paper's rigid leg (eq. 47) by RK4 in 2 substeps, as ``tractionlab run`` without ``[plant]``.
    PAPER = "paper"
    #: The MuJoCo plant of a ``[plant]`` table (``tractionlab[mujoco]``), as ``tractionlab run`` with it.
    MUJOCO = "mujoco"


class _RigidLeg:
    """The paper's leg under the cable tensions, on floats: :class:`~tractionlab.sim.blocks.CablePlant`
    with :class:`~tractionlab.LegPlant`'s RK4, the same operations in the same order (the tests
    compare the two), without the arrays that cost tens of microseconds each on one pose.

    State: ``gamma``, ``rate`` (rad, rad/s) and the ``tensions`` acting (N), as ``CableState``.
    """

    def __init__(self, robot: Robot, alpha: float, disturbance: Disturbance, dt: float, substeps: int) -> None:
        leg = LegPlant(robot, alpha, disturbance)  # validates the extension and the disturbance
        self.geometry = PlanarGeometry(robot)
        d, body = leg.disturbance, robot.leg
        self._mgd = body.mass * robot.gravity * body.com_distance * math.sin(leg.alpha)
        self._inertia = robot.inertia
        self._d = (d.viscous, d.coulomb, d.coulomb_velocity, d.bias, d.amplitude, 2.0 * math.pi * d.frequency, d.phase)
        self.dt, self.substeps = dt, substeps
        self.gamma, self.rate, self.tensions = 0.0, 0.0, (0.0, 0.0)

    def place(self, gamma: float, rate: float, tensions: tuple[float, float]) -> None:
        """The leg at ``(gamma, rate)`` under ``tensions`` (the rig places it at rest)."""
        self.gamma, self.rate, self.tensions = gamma, rate, tensions

    def _acceleration(self, t: float, g: float, w: float, u: float) -> float:
        vis, cou, cv, bias, amp, omega, phase = self._d
        t_d = vis * w + cou * math.tanh(w / cv) + bias + amp * math.sin(omega * t + phase)
        return (u - -self._mgd * math.sin(g) - t_d) / self._inertia

    def period(self, k: int, t: float, tensions: tuple[float, float]) -> None:
        """One period from time ``t`` (sample ``k``) under ``tensions`` (the torque ``-J^T tau`` at the start pose)."""
        j1, j2 = self.geometry.jacobian(self.gamma)
        u = -(tensions[0] * j1 + tensions[1] * j2)
        g, w, h, acc = self.gamma, self.rate, self.dt / self.substeps, self._acceleration
        for j in range(self.substeps):
            tj = t + j * h
            a1 = acc(tj, g, w, u)
            g2, w2 = g + 0.5 * h * w, w + 0.5 * h * a1
            a2 = acc(tj + 0.5 * h, g2, w2, u)
            g3, w3 = g + 0.5 * h * w2, w + 0.5 * h * a2
            a3 = acc(tj + 0.5 * h, g3, w3, u)
            g4, w4 = g + h * w3, w + h * a3
            a4 = acc(tj + h, g4, w4, u)
            g, w = g + h / 6.0 * (w + 2.0 * w2 + 2.0 * w3 + w4), w + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        self.gamma, self.rate, self.tensions = g, w, tensions


class _MujocoLeg:
    """The MuJoCo plant of a session (:class:`~tractionlab.sim.mujoco_blocks.MujocoCablePlant`):
    ``gamma`` and ``rate`` are the brace's true angle and rate, ``tensions`` the cables' true forces."""

    def __init__(self, plant: MujocoCablePlant, robot: Robot) -> None:
        self.plant, self.geometry = plant, PlanarGeometry(robot)
        self.place(0.0, 0.0, (0.0, 0.0))

    def place(self, gamma: float, rate: float, tensions: tuple[float, float]) -> None:
        """The leg at ``(gamma, rate)`` held by ``tensions`` (drums, spine, knee and ankle in equilibrium)."""
        self._read(self.plant.init_state(np.array((gamma, rate)), np.array(tensions)))

    def period(self, k: int, t: float, tensions: tuple[float, float]) -> None:
        """One period under the winches' set points ``tensions``."""
        self._read(self.plant.period(self.state, Tick(k, t, t), np.array(tensions), None)[1])

    def _read(self, state: MujocoCableState) -> None:
        self.state = state
        self.gamma, self.rate = float(state.x[0]), float(state.x[1])
        self.tensions = (float(state.tensions[0]), float(state.tensions[1]))


def _mujoco_leg(robot: Robot, alpha: float, parameters: Any, dt: float, disturbance: Disturbance) -> _MujocoLeg:
    """The MuJoCo plant of ``clinic.session.session_plant``, or a one-line error naming the extra."""
    from tractionlab.model.mujoco.plant import MujocoPlant, import_mujoco

    if not isinstance(parameters, PlantParameters):
        raise ValidationError("plant_parameters", parameters, "tractionlab PlantParameters (a [plant] table)")
    import_mujoco("plant", "a MuJoCo plant behind the simulated drives, but the mujoco package is not installed")
    return _MujocoLeg(MujocoCablePlant(MujocoPlant(robot, alpha, parameters, dt=dt, disturbance=disturbance)), robot)


# ---------------------------------------------------------------------------- the device's own time
@dataclass(frozen=True)
class SyncTiming:
    """The simulated device's own time per SYNC: from the SYNC's callback to its last TPDO sent.

    Attributes
    ----------
    count : int
        SYNCs answered.
    wall : dict of str to float
        Wall-clock time per SYNC, s: ``p50``, ``p99``, ``p99.9``, ``max``.
    cpu : dict of str to float
        The receive thread's CPU time per SYNC, s (the same keys): on a loaded machine, the
        device's own cost (the wall time also counts the time it waited for a CPU).
    """

    count: int
    wall: dict[str, float]
    cpu: dict[str, float]

    def line(self) -> str:
        """One line: the percentiles in microseconds."""
        if not self.count:
            return "device time per SYNC: no SYNC answered"

        def us(d: dict[str, float]) -> str:
            return " / ".join(f"{1e6 * d[q]:.0f}" for q in ("p50", "p99", "p99.9", "max"))

        return (f"device time per SYNC ({self.count} SYNCs), p50 / p99 / p99.9 / max: wall {us(self.wall)} us, "
                f"cpu {us(self.cpu)} us")  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """Plain data (seconds), for a JSON or TOML file."""
        return {"count": self.count, "wall_s": dict(self.wall), "cpu_s": dict(self.cpu)}


class _SyncClock:
    """Per-SYNC wall and CPU times of the rig, in nanoseconds (appended without allocation of objects)."""

    def __init__(self) -> None:
        self.wall, self.cpu = array("q"), array("q")

    def summary(self) -> SyncTiming:
        out = []
        for a in (self.wall, self.cpu):
            x = np.frombuffer(a, dtype=np.int64).astype(float) * 1e-9 if len(a) else np.zeros(1)
            p = np.percentile(x, (50.0, 99.0, 99.9))
            out.append({"p50": float(p[0]), "p99": float(p[1]), "p99.9": float(p[2]), "max": float(x.max())})
        return SyncTiming(len(self.wall), out[0], out[1])


# ---------------------------------------------------------------------------- the rig
class SimulatedRig:
    """The device on a CAN bus: two simulated drives, the sensor node and the leg (module docstring).

    Parameters
    ----------
    robot : Robot
        The robot whose leg the drives move.
    alpha : float
        Extension, rad.
    drives : sequence of DriveParameters
        One per cable (cables 0 and 1, any node-IDs).
    disturbance : Disturbance
        ``T_d`` of the leg (eq. 11); default none.
    dt : float
        The period of the plant per SYNC, s, unless a master writes the communication cycle
        period 0x1006 to the sensor node (then that).
    quantise : bool
        Quantise the drives' torque and encoders and the sensors.
    simulation : SimulationSettings, optional
        Initial errors and sensor noise per trial (default none: the leg where it is placed, exact
        sensors).
    sensor : SensorNode, optional
        Default node-ID 10.
    mappings : dict, optional
        ``{node_id: mapping}`` for :class:`SimulatedDrive` (a drive mapped differently).
    substeps : int
        RK4 substeps per period of the paper's leg (2, as ``tractionlab run``).
    sync_loss_cycles : int
        Communication cycles (0x1006) without SYNC after which a drive reacts (default
        :data:`SYNC_LOSS_CYCLES`; more for a lock-step run on a loaded machine).
    plant_parameters : PlantParameters, optional
        The MuJoCo plant's (a ``[plant]`` table; needs ``tractionlab[mujoco]``) instead of the
        paper's rigid leg: the drives' tension set points drive its winches, one period per SYNC,
        and the encoders and the sensor node read its brace's true angle and its cables' true
        forces (as ``tractionlab run``'s sensors read them). Its time step must divide ``dt``.

    Attributes
    ----------
    timing : SyncTiming
        The device's own time per SYNC so far (:meth:`sync_timing`).
    """

    def __init__(
        self,
        robot: Robot,
        alpha: float,
        drives: Sequence[DriveParameters],
        *,
        disturbance: Disturbance | None = None,
        dt: float = 0.005,
        quantise: bool = True,
        simulation: SimulationSettings | None = None,
        sensor: SensorNode | None = None,
        mappings: dict[int, Any] | None = None,
        substeps: int = 2,
        sync_loss_cycles: int = SYNC_LOSS_CYCLES,
        plant_parameters: Any = None,
    ) -> None:
        self.sync_loss_cycles = v.integer("sync_loss_cycles", sync_loss_cycles, minimum=1)
        self.robot = robot
        if len(drives) != 2 or sorted(d.cable for d in drives) != [0, 1]:
            raise ValidationError("drives", drives, "two drives, one for cable 1 and one for cable 2")
        self.drives = {d.node_id: SimulatedDrive(d, quantise=quantise, mapping=(mappings or {}).get(d.node_id))
                       for d in drives}  # fmt: skip
        if len(self.drives) != 2:
            raise ValidationError("drives", [d.node_id for d in drives], "two different node-IDs")
        self.sensor = sensor or SensorNode()
        if self.sensor.node.id in self.drives:
            raise ValidationError("sensor.node_id", self.sensor.node.id, "a node-ID no drive uses")
        self.dt = v.positive("dt", dt)
        self.quantise = bool(quantise)
        self.simulation = simulation or SimulationSettings()
        #: The leg under the cable tensions (the simulator's plant, on floats), and the session's sensors' draws.
        disturbance = disturbance or Disturbance()
        self.plant_kind = RigPlant.PAPER if plant_parameters is None else RigPlant.MUJOCO
        self.plant: _RigidLeg | _MujocoLeg = (
            _RigidLeg(robot, alpha, disturbance, self.dt, v.integer("substeps", substeps, minimum=1))
            if plant_parameters is None
            else _mujoco_leg(robot, alpha, plant_parameters, self.dt, disturbance)
        )
        self.sensors = SessionSensors(robot, self.simulation.noise)
        self._noise: list[list[float]] = [[0.0] * 5]
        self.zero_length = tuple(float(x) for x in robot.cable_lengths(0.0))
        self._cables = sorted(self.drives.values(), key=lambda d: d.params.cable)
        self._clock = _SyncClock()
        self.k = 0  # periods since the leg was placed (the trial's sample)
        self.syncs = 0
        self.network: canopen.Network | None = None
        self.lock = threading.RLock()
        self._last_sync = time.monotonic()
        self._last_step = self._last_sync
        self._heartbeats: dict[int, float] = {}
        self._watchdog: threading.Thread | None = None
        self._running = threading.Event()
        self.on_step: Callable[[SimulatedRig], None] | None = None

    @classmethod
    def for_prescription(
        cls,
        prescription: Any,
        drives: Sequence[DriveParameters],
        *,
        exact: bool = False,
        plant: RigPlant | str | None = None,
        **options: Any,
    ) -> Any:
        """The device of ``tractionlab run``'s simulation of ``prescription``: its leg, extension,
        disturbance, period, initial errors and sensor noise
        (:class:`SimulationSettings`).

        ``options`` go to the constructor. ``exact``: no quantisation, and the drives mapped with
        the REAL64 target and torque actual (:data:`EXACT_MAPPING`), so that the wire carries the
        tensions exactly. ``plant``: the plant behind the drives (:class:`RigPlant`); default the
        prescription's, as ``tractionlab run`` simulates it (the MuJoCo plant of its ``[plant]``
        table, else the paper's leg); ``"mujoco"`` for a prescription without the table: the
        table's defaults.
        """
        p = prescription
        kind = None if plant is None else choice(RigPlant)("plant", plant)
        if kind is RigPlant.PAPER:
            options["plant_parameters"] = None
        elif kind is RigPlant.MUJOCO or p.plant_parameters is not None:
            options["plant_parameters"] = p.plant_parameters or PlantParameters()
        extra = math.ceil(p.supervisor().limits.stop_ramp / p.session.dt) + 1
        noise = SensorNoise(gamma=p.simulation.gamma_noise)
        settings = SimulationSettings(p.simulation.seed, p.simulation.initial_error, noise, p.session.n_steps + extra)
        mappings = {d.node_id: EXACT_MAPPING for d in drives} if exact else None
        return cls(p.robot, p.alpha, drives, disturbance=p.simulation.disturbance, dt=p.session.dt,
                   quantise=not exact, simulation=settings, mappings=mappings, **options)  # fmt: skip

    # -- bus
    def nodes(self) -> list[canopen.LocalNode]:
        """Every local node of the rig (the drives, then the sensor node)."""
        return [d.node for d in self.drives.values()] + [self.sensor.node]

    def start(self, network: canopen.Network) -> None:
        """Put the rig on a connected network: boot-up messages, PRE-OPERATIONAL, heartbeats."""
        self.network = network
        for node in self.nodes():
            network.create_node(node)  # type: ignore[arg-type]  # canopen accepts a LocalNode here
        network.subscribe(0x80, self._on_sync)
        network.subscribe(0, self._on_nmt)
        for drive in self.drives.values():
            drive.boot()
            drive.node.add_write_callback(self._on_consumer_write)
        for node in self.nodes():
            node.nmt.send_command(0x81)  # reset: boot-up message (state INITIALISING)
            node.nmt.send_command(0x80)  # PRE-OPERATIONAL: the heartbeat starts (0x1017)
        self._running.set()
        self._watchdog = threading.Thread(target=self._watch, name="tractionlab-rig-watchdog", daemon=True)
        self._watchdog.start()

    def threads(self) -> list[threading.Thread]:
        """The rig's threads: the bus's receive thread(s), the watchdog, the heartbeat producers."""
        from tractionlab.device.master import receive_threads, task_thread

        found = receive_threads(self.network) if self.network is not None else []
        found += [self._watchdog] if self._watchdog is not None else []
        for node in self.nodes():
            found += task_thread(node.nmt._send_task)  # canopen's heartbeat producer task
        return found

    def stop(self) -> None:
        """Stop the watchdog and the heartbeats (the network is the caller's to disconnect)."""
        self._running.clear()
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
        for node in self.nodes():
            node.nmt.stop_heartbeat()

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """After the nodes' own NMT handlers: react to OPERATIONAL and to a reset."""
        cmd, target = data[0], data[1]
        for node in self.nodes():
            if target not in (0, node.id):
                continue
            if cmd == 0x01:
                with self.lock:
                    (self.drives[node.id] if node.id in self.drives else self.sensor).operational()
            elif cmd in (0x81, 0x82):
                node.nmt.send_command(0x81)
                node.nmt.send_command(0x80)

    def inject(self, node_id: int, fault: DriveFault | str) -> None:
        """Inject a fault into drive ``node_id`` (see :class:`DriveFault`)."""
        kind = DriveFault(fault)
        with self.lock:
            if node_id == self.sensor.node.id and kind is DriveFault.SILENT:
                self.sensor.silent = True
                return
            drive = self.drives[node_id]
            drive.faults.add(kind)
            if kind is DriveFault.NO_HEARTBEAT:
                drive.node.nmt.stop_heartbeat()

    # -- one period
    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        wall, cpu = time.perf_counter_ns(), time.thread_time_ns()
        with self.lock:
            self._last_sync = time.monotonic()
            self.step(answer=True)
        self._clock.wall.append(time.perf_counter_ns() - wall)
        self._clock.cpu.append(time.thread_time_ns() - cpu)

    def sync_timing(self) -> SyncTiming:
        """The device's own time per SYNC so far: from the SYNC's callback (on the bus's receive
        thread) to the last TPDO sent, wall and CPU (:class:`SyncTiming`)."""
        return self._clock.summary()

    def _period(self) -> float:
        raw = self.sensor.node.data_store.get(0x1006, {}).get(0)
        us = struct.unpack("<I", raw)[0] if raw else 0
        return us * 1e-6 if us else self.dt

    @property
    def x(self) -> np.ndarray:
        """The leg's true state ``(gamma, gamma_dot)`` (for the MuJoCo plant: the brace's)."""
        return np.array((self.plant.gamma, self.plant.rate))

    def step(self, answer: bool) -> None:
        """One period of the rig (see the module docstring); ``answer``: send the TPDOs."""
        dt = self._period()
        for drive in self._cables:
            if drive.node.nmt.state == NMT_OPERATIONAL and DriveFault.SILENT not in drive.faults:
                drive.pdos.apply()
            drive.tick(dt)
        tensions = (self._cables[0].tension, self._cables[1].tension)
        placed = self.sensor.placement()
        if placed is not None:
            self._place(*placed, tensions)
        else:
            self.plant.period(self.k, self.k * dt, tensions)
            self.k += 1
        self.syncs += 1
        self._last_step = time.monotonic()
        self._sample()
        if self.on_step is not None:
            self.on_step(self)
        if answer:
            self._answer()

    def _place(self, gamma: float, rate: float, trial: int, tensions: tuple[float, float]) -> None:
        """Trial ``trial`` starts: the leg at ``gamma`` plus the trial's initial error, at rest."""
        sim = self.simulation
        rng = np.random.default_rng([sim.seed, int(trial)])
        e0 = float(rng.uniform(-sim.initial_error, sim.initial_error))
        self._noise = self.sensors.init_state(rng, sim.samples).noise.tolist()  # the session's draws, in order
        self.plant.place(gamma + e0, rate, tensions)
        self.k = 0

    def _sample(self) -> None:
        """The session's sensors read the leg (``SessionSensors.step`` on floats: the true side bending
        and rate, the cable lengths and the load cell's traction of the cables' forces, plus the
        trial's noise); the drives' encoders and the sensor node report it."""
        leg, geometry = self.plant, self.plant.geometry
        g, w = leg.gamma, leg.rate
        row = self._noise[min(self.k, len(self._noise) - 1)]
        lengths = geometry.lengths(g)
        j = geometry.jacobian(g)
        for drive in self._cables:
            c = drive.params.cable
            drive.sample(lengths[c] + row[2 + c], j[c] * w, self.zero_length[c])
        values = (g + row[0], w + row[1], geometry.traction(leg.tensions, g) + row[4])
        if self.quantise:
            q = self.sensor.resolution
            values = (round(values[0] / q[0]) * q[0], round(values[1] / q[1]) * q[1], round(values[2] / q[2]) * q[2])
        self.sensor.values = values

    def _answer(self) -> None:
        """Every node's TPDOs due at this SYNC, back to back."""
        for drive in self._cables:
            if drive.node.nmt.state == NMT_OPERATIONAL and DriveFault.SILENT not in drive.faults:
                drive.pdos.transmit()
        if self.sensor.node.nmt.state == NMT_OPERATIONAL and not self.sensor.silent:
            self.sensor.pdos.transmit()

    # -- the drives' own supervision, in real time
    def _on_consumer_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """A master configured a drive's heartbeat consumer (0x1016): listen to that heartbeat."""
        if index == 0x1016 and subindex == 1 and self.network is not None:
            node = (struct.unpack("<I", bytes(data))[0] >> 16) & 0x7F
            if node:
                self._heartbeats[node] = time.monotonic()
                self.network.subscribe(0x700 + node, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._heartbeats[can_id - 0x700] = time.monotonic()

    @staticmethod
    def _u32(node: canopen.LocalNode, index: int, sub: int) -> int:
        raw = node.data_store.get(index, {}).get(sub)
        return int(struct.unpack("<I", raw)[0]) if raw else 0

    def _watch(self) -> None:
        """Every 2 ms: each drive's SYNC and heartbeat watchdogs, and the free-running plant."""
        while self._running.is_set():
            time.sleep(0.002)
            now = time.monotonic()
            with self.lock:
                silent = now - self._last_sync
                armed = False
                for drive in self.drives.values():
                    cycle = self._u32(drive.node, 0x1006, 0) * 1e-6
                    armed = armed or cycle > 0.0
                    if cycle > 0.0 and silent > self.sync_loss_cycles * cycle:
                        drive.lose_connection("sync")
                    consumer = self._u32(drive.node, 0x1016, 1)
                    node, timeout = (consumer >> 16) & 0x7F, (consumer & 0xFFFF) * 1e-3
                    if node and timeout and now - self._heartbeats.get(node, now) > timeout:
                        drive.lose_connection("heartbeat")
                period = self._period()
                if armed and silent > self.sync_loss_cycles * period and now - self._last_step >= period:
                    self.step(answer=False)  # without SYNC the plant keeps running in real time
