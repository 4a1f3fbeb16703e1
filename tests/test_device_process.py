"""The device in another process: ``tractionlab device sim`` and the runtime over ``udp_multicast``.

python-can's ``virtual`` bus reaches only within one process, and this machine's kernel has no
``vcan`` module; the bus between the processes of one machine is python-can's ``udp_multicast``
kept on the machine (:class:`~tractionlab.device.master.HostMulticastBus`: hop limit 0, a bus's own
frames dropped as on SocketCAN). A session run by this process's runtime against ``tractionlab device
sim`` in another process gives the numbers of ``tractionlab run`` (exact PDOs, lock-step, the same
tolerances as the in-process equivalence of ``tests/test_device_runtime.py``), and ``tractionlab
device run`` drives it from the command line. Each test has its own UDP port (a bus per port).
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("canopen")
pytest.importorskip("msgpack", reason="udp_multicast needs msgpack (the device extra)")

import can

from tractionlab.app.cli import main
from tractionlab.clinic.prescription import load_prescription
from tractionlab.clinic.session import run_session
from tractionlab.core.files import read_toml
from tractionlab.core.validation import ValidationError
from tractionlab.device.clock import SERIES, CycleTimes
from tractionlab.device.config import default_drives
from tractionlab.device.master import BusInterface, BusSpec, DriveMaster, HostMulticastBus, _PdoField
from tractionlab.device.runtime import DeviceFaultKind, RuntimeSettings, plan_session, run_device_session

SHORT = Path(__file__).parent / "data" / "device_short.toml"
#: The command in a child process, with Ctrl-C its own: a process started in the background of a
#: non-interactive shell (a CI job) inherits SIGINT ignored, and Python then keeps ignoring it.
CLI = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from tractionlab.app.cli import main; sys.exit(main())"
)


def _port() -> int:
    return random.randint(20000, 39999)


@pytest.fixture(scope="module")
def prescription():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_prescription(SHORT)


class _Sim:
    """``tractionlab device sim`` in a child process on ``udp_multicast:PORT``."""

    def __init__(self, port: int, *options: str) -> None:
        cmd = [sys.executable, "-c", CLI, "device", "sim", "--bus", f"udp_multicast:{port}", *options]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert self.proc.stdout is not None
        self.ready = self.proc.stdout.readline()

    def stop(self) -> tuple[int, str]:
        """Ctrl-C: its exit status and the rest of its output."""
        self.proc.send_signal(signal.SIGINT)
        try:
            out, _ = self.proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        return self.proc.returncode, out


def test_bus_spec_of_udp_multicast():
    assert BusSpec.parse("udp_multicast") == BusSpec(BusInterface.UDP_MULTICAST, "43113")
    assert str(BusSpec.parse("udp_multicast:45000")) == "udp_multicast:45000"
    for bad in ("udp_multicast:80", "udp_multicast:70000", "udp_multicast:can0"):
        with pytest.raises(ValidationError, match=r"--bus: expected udp_multicast\[:PORT\]"):
            BusSpec.parse(bad)


def test_host_bus_shares_the_frames_of_others_not_its_own():
    port = _port()
    a, b = HostMulticastBus(port), HostMulticastBus(port)
    other = HostMulticastBus(port + 1)  # another port: another bus
    try:
        a.send(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
        got = b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x181 and bytes(got.data) == b"\x01\x02"
        assert a.recv(0.2) is None  # its own frame is not delivered back
        assert other.recv(0.2) is None
        b.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        back = a.recv(2.0)
        assert back is not None and back.arbitration_id == 0x80 and b.recv(0.2) is None
    finally:
        for bus in (a, b, other):
            bus.shutdown()


def test_a_session_against_device_sim_in_another_process_gives_tractionlab_runs_numbers(prescription, tmp_path):
    port = _port()
    sim = _Sim(port, "--prescription", str(SHORT), "--exact", "--sync-loss-cycles", "400", "--seconds", "300")
    net = None
    try:
        assert "simulated drives (nodes 1, 2) and sensor node 10 on udp_multicast" in sim.ready, sim.ready
        net = BusSpec.parse(f"udp_multicast:{port}").network()
        master = DriveMaster(net, prescription.robot, default_drives(), period=prescription.session.dt)
        infos = master.connect()
        assert [i.node_id for i in infos] == [1, 2, 10] and infos[2].product_code == 0x404  # the simulated sensor node
        plan = plan_session(prescription, trials=2)
        session = run_device_session(plan, master, settings=RuntimeSettings(deadlines=False), simulated=True)
        master.take_over()
        master.disable()
        master.close()
    finally:
        if net is not None:
            net.disconnect()
        status, out = sim.stop()
    assert status == 0 and "stopped" in out
    reference, record = run_session(prescription, trials=2), session.record
    assert not record.stopped and len(record.trials) == 2 and session.events == ()
    for a, b in zip(reference.trials, record.trials, strict=True):
        assert b.learned == a.learned is True
        np.testing.assert_allclose(b.y, a.y, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.u_b, a.u_b, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.tensions, a.tensions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.traction_supervisor, a.traction_supervisor, rtol=0, atol=1e-9)
        assert list(b.mode) == list(a.mode)
    np.testing.assert_allclose(record.memory.u_f, reference.memory.u_f, rtol=0, atol=1e-9)
    t = session.timing()
    assert 0 < t["wait"]["p50_us"] <= t["io"]["p50_us"] and t["busy"]["max_us"] <= t["cycle"]["max_us"]


def test_cli_device_run_against_device_sim(tmp_path, capsys):
    """``device run --bus udp_multicast:PORT``: the session on the device of the other process. With
    deadlines on, a shared machine may make an answer late: then the run ends in that fault's stop."""
    port = _port()
    sim = _Sim(port, "--prescription", str(SHORT), "--seconds", "300")
    try:
        assert "simulated drives" in sim.ready, sim.ready
        status = main(["device", "run", str(SHORT), "--bus", f"udp_multicast:{port}", "--trials", "1",
                       "--out", str(tmp_path), "--max-deadline-misses", "100"])  # fmt: skip
    finally:
        sim_status, _ = sim.stop()
    out = capsys.readouterr().out
    assert sim_status == 0 and "the simulated device runs here" not in out
    assert (tmp_path / "summary.toml").is_file() and "wake-up latency" in out
    events = read_toml(tmp_path / "device.toml")["event"]
    late = {DeviceFaultKind.STALE_PDO, DeviceFaultKind.MISSED_SYNC, DeviceFaultKind.DEADLINE_MISSES}
    assert (status == 0 and not events) or (status == 1 and {e["kind"] for e in events} <= late), events


def test_device_sim_refuses_what_it_cannot_do(capsys):
    assert main(["device", "sim", "--bus", "udp_multicast:1", "--seconds", "0.1"]) == 2
    assert "--bus" in capsys.readouterr().err
    assert main(["device", "sim", "--bus", f"udp_multicast:{_port()}", "--priority", "0", "--seconds", "0.1"]) == 2
    assert "--priority" in capsys.readouterr().err


def test_pdo_fields_decode_as_canopen(prescription):
    """The loop's decoding of the TPDOs gives canopen's ``PdoVariable.raw`` for every field a drive maps."""
    from tractionlab.device.simdrive import SimulatedRig

    bus = BusSpec.parse(f"virtual:fields-{random.getrandbits(32):08x}")
    rig = SimulatedRig.for_prescription(prescription, default_drives())
    rig_net, net = bus.network(), bus.network()
    rig.start(rig_net)
    master = DriveMaster(net, prescription.robot, default_drives(), period=prescription.session.dt)
    try:
        master.connect()
        master.start()
        time.sleep(0.1)
        fields = [var for d in master.drives for pdo in d.node.tpdo.values() if pdo.enabled for var in pdo.map]
        fields += [var for pdo in master.sensor.tpdo.values() if pdo.enabled for var in pdo.map]
        with master.lock:
            pairs = [(_PdoField(var).raw, var.raw) for var in fields]
        assert len(pairs) >= 9 and any(isinstance(a, float) for a, _ in pairs)
        assert all(type(a) is type(b) and a == b for a, b in pairs), pairs
        assert sum(_PdoField(var).fast is not None for var in fields) == len(fields)
    finally:
        master.take_over()
        master.disable()
        master.close()
        rig.stop()
        net.disconnect()
        rig_net.disconnect()


def test_cycle_times_series():
    times = CycleTimes(3)
    times.record(10_000, 200_000, 1_500_000, False, 1_000_000)
    times.record(20_000, 300_000, 2_500_000, True, 2_000_000)
    np.testing.assert_array_equal(times.series("wait"), [1000.0, 2000.0])
    np.testing.assert_array_equal(times.series("cycle"), [1700.0, 2800.0])
    np.testing.assert_array_equal(times.series("busy"), [700.0, 800.0])  # compute + I/O less the wait
    report = times.report()
    assert set(SERIES) <= set(report) and report["deadline_misses"] == 1 and report["busy"]["max_us"] == 800.0
    with pytest.raises(ValidationError, match="timing series"):
        times.series("jitter")


def test_device_sim_stops_in_order_on_sigterm_even_with_sigint_ignored(tmp_path):
    """Started in the background of a script (SIGINT ignored, no handler of the test's own), a
    SIGTERM stops the simulated device in order: it says so and writes its timing."""
    timing = tmp_path / "timing.json"
    cmd = [sys.executable, "-c", "from tractionlab.app.cli import main; import sys; sys.exit(main())", "device", "sim",
           "--bus", f"udp_multicast:{_port()}", "--timing", str(timing)]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # fmt: skip
    assert proc.stdout is not None
    assert "SIGTERM stops" in proc.stdout.readline()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "stopped" in out, out
    assert json.loads(timing.read_text())["device_sync"]["count"] == 0  # no master: no SYNC answered
