"""The simulated CiA 402 drive on python-can's virtual bus, driven by canopen's own BaseNode402 master.

Every commanded transition of the state machine, the automatic ones (quick stop completed, fault
reaction), fault and reset, the PDO contents against the plant, the current limit, EMCY on a
following error and an over-current, the heartbeat producer, the drive's own quick stop when the
SYNC stops, and a drive that never enables.
"""

from __future__ import annotations

import math
import time
import uuid
import warnings

import numpy as np
import pytest

pytest.importorskip("canopen")
import canopen
from canopen.profiles.p402 import BaseNode402

from tractionlab.core.units import deg
from tractionlab.device.config import default_drives, shipped
from tractionlab.device.simdrive import EMCY_CODES, DriveFault, SimulatedRig
from tractionlab.model.robot import Robot

PERIOD = 0.005


def _robot() -> Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Robot.paper()


@pytest.fixture
def bench():
    """A rig on a fresh virtual channel and canopen's BaseNode402 for drive 1, cycling (SYNC + RPDO)."""
    channel = f"drive-{uuid.uuid4().hex[:8]}"
    rig = SimulatedRig(_robot(), deg(20.0), default_drives())
    rig_net = canopen.Network()
    rig_net.connect(interface="virtual", channel=channel)
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    rig.start(rig_net)
    node = BaseNode402(1, str(shipped("cia402_winch.eds")))
    net.add_node(node)
    node.nmt.wait_for_heartbeat(2.0)
    node.nmt.state = "PRE-OPERATIONAL"
    node.setup_402_state_machine(read_pdos=True)
    node.nmt.state = "OPERATIONAL"
    net.sync.start(PERIOD)
    node.rpdo[1].start(PERIOD)
    node.TIMEOUT_SWITCH_STATE_FINAL = 3.0
    node.TIMEOUT_SWITCH_STATE_SINGLE = 1.0
    node.check_statusword(timeout=1.0)
    yield rig, node, net
    net.sync.stop()
    node.rpdo[1].stop()
    rig.stop()
    net.disconnect()
    rig_net.disconnect()


def _settle(node, n=3):
    for _ in range(n):
        node.check_statusword(timeout=1.0)


def test_power_up_reaches_switch_on_disabled(bench):
    rig, node, _ = bench
    assert node.state == "SWITCH ON DISABLED"
    assert rig.drives[1].transitions[:2] == [0, 1]
    assert node.nmt.state == "OPERATIONAL"


def test_walk_every_commanded_transition(bench):
    rig, node, _ = bench
    drive = rig.drives[1]
    walk = [
        ("READY TO SWITCH ON", 2), ("SWITCHED ON", 3), ("OPERATION ENABLED", 4), ("SWITCHED ON", 5),
        ("READY TO SWITCH ON", 6), ("SWITCH ON DISABLED", 7), ("READY TO SWITCH ON", 2), ("SWITCHED ON", 3),
        ("SWITCH ON DISABLED", 10), ("READY TO SWITCH ON", 2), ("SWITCHED ON", 3), ("OPERATION ENABLED", 4),
        ("READY TO SWITCH ON", 8), ("SWITCHED ON", 3), ("OPERATION ENABLED", 4), ("SWITCH ON DISABLED", 9),
    ]  # fmt: skip
    for target, number in walk:
        before = len(drive.transitions)
        node.state = target
        assert node.state == target
        assert drive.transitions[before:] == [number], (target, drive.transitions[before:])


def test_quick_stop_ramps_down_then_disables(bench):
    """Transitions 11 and 12: the torque ramps at the torque slope (0x6087) to zero, never up."""
    rig, node, _ = bench
    drive = rig.drives[1]
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    node.rpdo_pointers[0x6071].raw = 200  # 0.2 N m
    _settle(node)
    assert drive.torque == pytest.approx(0.2)
    torques = []
    rig.on_step = lambda r: torques.append(r.drives[1].torque)
    node.state = "QUICK STOP ACTIVE"  # transition 11
    deadline = time.monotonic() + 5.0
    while node.state != "SWITCH ON DISABLED" and time.monotonic() < deadline:
        node.check_statusword(timeout=1.0)
    assert node.state == "SWITCH ON DISABLED"
    assert drive.transitions[-2:] == [11, 12]
    ramp = np.array(torques)
    assert np.all(np.diff(ramp) <= 1e-12)  # never raised
    assert ramp[-1] == 0.0
    steps = -np.diff(ramp[ramp > 0])
    assert np.max(steps) <= drive.params.torque_slope * PERIOD + 1e-12


def test_transition_16_with_a_quick_stop_option_that_stays(bench):
    rig, node, _ = bench
    node.sdo[0x605A].raw = 6  # quick stop ramp, stay in QUICK STOP ACTIVE
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    node.state = "QUICK STOP ACTIVE"
    _settle(node, 20)
    assert node.state == "QUICK STOP ACTIVE"
    node.state = "OPERATION ENABLED"
    assert rig.drives[1].transitions[-2:] == [11, 16]


def test_pdo_contents_follow_the_plant(bench):
    rig, node, _ = bench
    drive = rig.drives[1]
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    node.rpdo_pointers[0x6071].raw = 321
    states = []
    rig.on_step = lambda r: states.append(r.x.copy())
    _settle(node, 4)
    values = dict(node.tpdo_values)
    assert values[0x6061] == 10
    assert values[0x6077] == 321  # torque actual, per mille of the rated torque (1 mN m)
    assert values[0x6041] == 0x0237  # operation enabled, voltage, quick stop, remote
    lpc = drive.params.length_per_count

    def encoder(x):
        length = float(rig.robot.cable_lengths(x[0])[0])
        rate = float(rig.robot.jacobian(x[0])[0] * x[1])
        return math.floor((rig.zero_length[0] - length) / lpc), round(-rate / lpc)

    # the TPDOs answer one of the last SYNCs: the encoder of that period's plant state
    assert (values[0x6064], values[0x606C]) in [encoder(x) for x in states[-3:]]


def test_current_limit_then_following_error_emcy_and_fault_reset(bench):
    rig, node, _ = bench
    drive = rig.drives[1]
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    node.rpdo_pointers[0x6071].raw = 2500  # 2.5 N m > 25 A * 0.0705 N m/A = 1.7625 N m
    emcy = node.emcy.wait(EMCY_CODES["following_error"], timeout=3.0)
    assert emcy is not None and emcy.code == 0x8611
    assert max(abs(drive.torque), 0) <= drive.params.torque_limit + 1e-12
    node.rpdo_pointers[0x6071].raw = 0
    deadline = time.monotonic() + 10.0
    while node.state != "FAULT" and time.monotonic() < deadline:
        node.check_statusword(timeout=1.0)
    assert node.state == "FAULT"
    assert node.sdo[0x603F].raw == 0x8611
    assert drive.transitions[-2:] == [13, 14]
    node.reset_from_fault()  # rising edge of bit 7, then back up to OPERATION ENABLED
    assert node.state == "OPERATION ENABLED"
    assert 15 in drive.transitions
    assert node.sdo[0x603F].raw == 0


def test_internal_limit_bit_while_the_current_is_limited(bench):
    rig, node, _ = bench
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    node.rpdo_pointers[0x6071].raw = 1800  # just above the 1762.5 mN m the current allows
    _settle(node, 3)
    assert node.statusword & 0x0800
    assert node.tpdo_values[0x6077] == round(rig.drives[1].params.per_mille(rig.drives[1].params.torque_limit))


def test_over_current_switches_the_power_stage_off_at_once(bench):
    rig, node, _ = bench
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    node.rpdo_pointers[0x6071].raw = 300
    _settle(node)
    rig.inject(1, DriveFault.OVER_CURRENT)
    assert node.emcy.wait(0x2310, timeout=2.0) is not None
    _settle(node, 3)
    assert node.state == "FAULT"
    assert rig.drives[1].torque == 0.0
    assert node.emcy.active[-1].register & 0x02  # current bit of the error register


def test_heartbeat_producer_and_its_loss(bench):
    rig, node, _ = bench
    assert node.nmt.wait_for_heartbeat(1.0) == "OPERATIONAL"
    rig.inject(1, DriveFault.NO_HEARTBEAT)
    time.sleep(0.3)
    with pytest.raises(canopen.nmt.NmtError):
        node.nmt.wait_for_heartbeat(0.4)


def test_drive_quick_stops_by_itself_when_the_sync_stops(bench):
    rig, node, net = bench
    drive = rig.drives[1]
    node.sdo[0x1006].raw = round(PERIOD * 1e6)  # the drive now watches the SYNC
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    node.rpdo_pointers[0x6071].raw = 100
    _settle(node)
    net.sync.stop()
    emcy = node.emcy.wait(EMCY_CODES["sync"], timeout=2.0)
    assert emcy is not None
    deadline = time.monotonic() + 3.0
    while drive.state.value != "SWITCH ON DISABLED" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert drive.transitions[-2:] == [11, 12]  # its own quick stop (0x6007 = 3), then disabled
    assert drive.torque == 0.0


def test_a_drive_that_never_enables(bench):
    rig, node, _ = bench
    rig.inject(1, DriveFault.NO_ENABLE)
    node.TIMEOUT_SWITCH_STATE_FINAL = 0.5
    with pytest.raises(RuntimeError):
        node.state = "OPERATION ENABLED"
    assert node.state == "READY TO SWITCH ON"
    assert node.statusword & 0x80  # warning bit


def test_unsupported_mode_is_refused(bench):
    _, node, _ = bench
    with pytest.raises(canopen.SdoAbortedError):
        node.sdo[0x6060].raw = 8  # cyclic synchronous position
    assert not node.is_op_mode_supported("PROFILED POSITION")
    assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
