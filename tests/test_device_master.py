"""tractionlab's CANopen master (DriveMaster) on the virtual bus: the mapping it reads, the feedback
it decodes, and every bus fault it reports (EMCY, heartbeat, state, stale PDOs), plus the CLI."""

from __future__ import annotations

import time
import uuid
import warnings

import numpy as np
import pytest

pytest.importorskip("canopen")

from tractionlab.app.cli import main
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError
from tractionlab.device.config import default_drives, load_drive_parameters, parse_drive_parameters
from tractionlab.device.master import BusSpec, DeviceError, DriveMaster, receive_threads
from tractionlab.device.simdrive import DriveFault, SimulatedRig
from tractionlab.model.robot import Robot

#: Drive 1 mapped unlike the EDS default: the REAL64 target torque alone in RPDO 1 at another
#: COB-ID, controlword and mode in RPDO 2; position and velocity in TPDO 1, statusword and the REAL64
#: torque actual in TPDO 3, TPDO 2 off.
REMAPPED = {
    0x1400: (0x211, 1),
    0x1600: [(0x2071, 0, 64)],
    0x1401: (0x311, 1),
    0x1601: [(0x6040, 0, 16), (0x6060, 0, 8)],
    0x1800: (0x191, 1),
    0x1A00: [(0x6064, 0, 32), (0x606C, 0, 32)],
    0x1801: (0x80000281, 1),
    0x1802: (0x391, 1),
    0x1A02: [(0x6041, 0, 16), (0x2077, 0, 64)],
}


def _robot() -> Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Robot.paper()


@pytest.fixture
def device(request):
    """A rig and a connected DriveMaster on a fresh virtual channel (rig options from the marker)."""
    options = getattr(request, "param", {})
    bus = BusSpec.parse(f"virtual:master-{uuid.uuid4().hex[:8]}")
    robot = _robot()
    rig = SimulatedRig(robot, deg(20.0), default_drives(), **options)
    rig_net, net = bus.network(), bus.network()
    rig.start(rig_net)
    master = DriveMaster(net, robot, default_drives())
    yield rig, master
    master.close()
    rig.stop()
    net.disconnect()
    rig_net.disconnect()


def _cycle(master, tensions, n=3):
    for _ in range(n):
        master.write(tensions)
        master.cycle()
        assert master.wait(1.0)
        time.sleep(0.002)


def test_connect_start_and_feedback(device):
    rig, master = device
    infos = master.connect()
    assert [i.node_id for i in infos] == [1, 2, 10]
    assert infos[0].modes == ("CYCLIC SYNCHRONOUS TORQUE",)
    master.start()
    master.take_over()
    states = []
    rig.on_step = lambda r: states.append((r.x.copy(), [r.drives[i].tension for i in (1, 2)]))
    _cycle(master, [250.0, 180.0])
    fb = master.read()
    assert fb.states == ("OPERATION ENABLED", "OPERATION ENABLED")
    x, tensions = states[-1]
    p = default_drives()[0]
    resolution = p.rated_torque / 1000 / p.torque_per_tension  # 0.6 N: 1 mN m at the motor
    np.testing.assert_allclose(fb.tensions, [250.0, 180.0], atol=resolution / 2)
    np.testing.assert_allclose(fb.tensions, tensions, atol=1e-9)
    assert fb.gamma == pytest.approx(x[0], abs=2 * np.pi / 2**17)
    np.testing.assert_allclose(fb.lengths, rig.robot.cable_lengths(x[0]), atol=p.length_per_count)
    assert fb.traction == pytest.approx(float(rig.robot.traction_force(tensions, x[0])), abs=0.1)
    assert master.faults() == []


@pytest.mark.parametrize("device", [{"quantise": False, "mappings": {1: REMAPPED}}], indirect=True)
def test_master_reads_a_mapping_unlike_the_default(device):
    rig, master = device
    master.connect()
    drive = master.drives[0]
    assert drive.fine and drive.fine_torque  # it found the REAL64 objects where they are
    assert drive.node.tpdo_pointers[0x6041].pdo_parent.cob_id == 0x391
    master.start()
    master.take_over()
    applied = []
    rig.on_step = lambda r: applied.append(r.drives[1].tension)
    _cycle(master, [234.5678, 150.0])
    fb = master.read()
    assert fb.states[0] == "OPERATION ENABLED"
    assert applied[-1] == pytest.approx(234.5678, rel=1e-14)  # exact: REAL64, no quantisation
    assert fb.tensions[0] == pytest.approx(234.5678, rel=1e-14)
    assert fb.tensions[1] == pytest.approx(150.0, abs=0.3)  # drive 2: the default INTEGER16 per mille


@pytest.mark.parametrize("device", [{"quantise": False, "mappings": {1: REMAPPED}}], indirect=True)
def test_the_targets_are_written_as_canopens_own_setter_writes_them(device):
    """The master's write (``_PdoField.set``: ``struct`` into the PDO's data) gives the bytes of
    canopen's ``PdoVariable.raw = value``, for the REAL64 target of drive 1 and the INTEGER16
    per-mille target of drive 2, on values across their range."""
    _, master = device
    master.connect()
    for tensions in ([0.0, 0.0], [234.5678, 150.0], [1e-9, 1999.99], [-3.5, 4321.0]):
        master.write(tensions)
        ours = [bytes(d.target.pdo_parent.data) for d in master.drives]
        for drive, tension in zip(master.drives, tensions, strict=True):
            torque = tension * drive.params.torque_per_tension
            value = torque if drive.fine else int(max(min(round(drive.params.per_mille(torque)), 32767), -32768))
            drive.target.raw = value  # canopen's own path
        assert [bytes(d.target.pdo_parent.data) for d in master.drives] == ours, tensions
    assert [d.fine for d in master.drives] == [True, False]


def test_the_loop_reads_the_bus_itself_during_a_trial_and_gives_it_back(device):
    """``receive_in_loop``: the receive thread stopped, the answers read by the caller's ``wait``
    (each frame to canopen as the thread passed it), a heartbeat's loss still seen; then
    ``receive_in_thread``: a receive thread again (SDO works)."""
    rig, master = device
    master.connect()
    master.start()
    master.take_over()
    master.receive_in_loop()
    assert not any(t.is_alive() for t in receive_threads(master.network))
    for tension in (200.0, 250.0, 300.0):
        master.write([tension, tension])
        master.cycle()
        assert master.wait(1.0)
        time.sleep(0.002)
    fb = master.read()
    assert fb.states == ("OPERATION ENABLED", "OPERATION ENABLED")
    np.testing.assert_allclose(fb.tensions, [300.0, 300.0], atol=0.6)
    rig.inject(2, DriveFault.NO_HEARTBEAT)
    deadline, found = time.monotonic() + 2.0, []
    while time.monotonic() < deadline and not any(e.kind == "heartbeat" for e in found):
        master.drain()
        time.sleep(0.01)
        found += master.faults()
    assert any(e.kind == "heartbeat" and e.node_id == 2 for e in found), found
    assert not any(e.kind == "heartbeat" and e.node_id != 2 for e in found), found  # theirs came through drain
    master.receive_in_thread()
    assert any(t.is_alive() for t in receive_threads(master.network))
    assert master.sensor.sdo[0x1017].raw > 0  # an SDO answered: the receive thread reads again


@pytest.mark.parametrize("device", [{"mappings": {1: {0x1A00: [(0x6077, 0, 16), (0x6061, 0, 8)]}}}], indirect=True)
def test_a_mapping_without_the_statusword_is_refused_by_name(device):
    _, master = device
    with pytest.raises(DeviceError, match=r"node 1: the statusword \(0x6041\)"):
        master.connect()


def test_a_drive_that_never_enables_is_named(device):
    rig, master = device
    master.connect()
    rig.inject(2, DriveFault.NO_ENABLE)
    with pytest.raises(DeviceError, match=r"node 2: .*READY TO SWITCH ON"):
        master.start(timeout=0.5)


@pytest.mark.parametrize(
    ("fault", "kind", "node"),
    [
        (DriveFault.FOLLOWING_ERROR, "emcy", 1),
        (DriveFault.OVER_CURRENT, "emcy", 2),
        (DriveFault.DISABLE, "state", 1),
        (DriveFault.NO_HEARTBEAT, "heartbeat", 2),
    ],
)
def test_each_bus_fault_is_reported(device, fault, kind, node):
    rig, master = device
    master.connect()
    master.start()
    master.take_over()
    _cycle(master, [200.0, 200.0])
    assert master.faults() == []
    rig.inject(node, fault)
    deadline = time.monotonic() + 2.0
    found = []
    while time.monotonic() < deadline and not any(e.kind == kind and e.node_id == node for e in found):
        _cycle(master, [200.0, 200.0], n=1)
        found += master.faults()
    assert any(e.kind == kind and e.node_id == node for e in found), found


def test_a_silent_drive_leaves_its_pdos_stale(device):
    rig, master = device
    master.connect()
    master.start()
    master.take_over()
    _cycle(master, [200.0, 200.0])
    rig.inject(1, DriveFault.SILENT)
    master.cycle()
    answered = master.wait(0.05)
    assert not answered
    stale = [e for e in master.faults(answered) if e.kind == "stale"]
    assert stale and "0x181" in stale[0].message and "0x281" in stale[0].message


def test_the_drives_quick_stop_when_the_masters_heartbeat_stops(device):
    rig, master = device
    master.connect()
    master.start()  # the background cycle goes on: only the heartbeat stops
    master._producer.stop()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and 0x8130 not in rig.drives[1].emcy:
        time.sleep(0.01)
    assert 0x8130 in rig.drives[1].emcy and 0x8130 in rig.drives[2].emcy
    assert 11 in rig.drives[1].transitions  # their own quick stop (abort connection option 3)


def test_bus_spec():
    assert str(BusSpec.parse("virtual")) == "virtual:tractionlab"
    assert str(BusSpec.parse("socketcan:can0")) == "socketcan:can0"
    with pytest.raises(ValidationError, match="--bus"):
        BusSpec.parse("pcan:1")
    with pytest.raises(ValidationError, match="socketcan:CHANNEL"):
        BusSpec.parse("socketcan")


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [
        ("node_id", 0, "drive.node_id"),
        ("cable", 3, "drive.cable"),
        ("gear_ratio", -1.0, "drive.gear_ratio"),
        ("drum_radius_m", "big", "drive.drum_radius_m"),
        ("encoder_counts", 1.5, "drive.encoder_counts"),
        ("current_limit_a", 0.0, "drive.current_limit_a"),
        ("eds", "missing.eds", "drive.eds"),
        ("colour", "red", "drive.colour"),
    ],
)
def test_drive_file_is_strict(key, value, field):
    data = {"drive": {"node_id": 1, "cable": 1, key: value}}
    with pytest.raises(ValidationError) as err:
        parse_drive_parameters(data)
    assert err.value.field == field


def test_drive_files_round_trip(tmp_path):
    path = tmp_path / "w.toml"
    path.write_text("[drive]\nnode_id = 5\ncable = 2\ngear_ratio = 20.0\n", encoding="utf-8")
    d = load_drive_parameters(path)
    assert (d.node_id, d.cable, d.gear_ratio) == (5, 1, 20.0)
    assert d.torque_per_tension == pytest.approx(0.025 / 20.0)


def test_cli_scan_and_sim(capsys):
    assert main(["device", "scan", "--limit", "12"]) == 0
    out = capsys.readouterr().out
    assert "3 node(s)" in out and "CYCLIC SYNCHRONOUS TORQUE" in out and "CiA 404" in out
    assert main(["device", "sim", "--seconds", "0.2"]) == 0
    assert main(["device", "sim", "--bus", "can:0"]) == 2
    assert "--bus" in capsys.readouterr().err
    assert main(["device", "scan", "--bus", "socketcan:tlnone0"]) == 2  # no such interface: one line
    assert "cannot open the CAN bus socketcan:tlnone0" in capsys.readouterr().err
