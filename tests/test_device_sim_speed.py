"""The simulated device's lean SYNC path computes what the simulator's blocks and canopen compute.

* The paper's leg on floats (the rig's plant) against the simulator's ``CablePlant`` (RK4, two
  substeps, every disturbance term), period by period: 1e-13 rad (the same operations in the same
  order; only ``sin``/``tanh`` of numpy and of ``math`` may differ by an ulp).
* The sensors on floats against ``SessionSensors.step`` with the session's noise draws.
* The TPDOs packed with ``struct`` layouts against canopen's own per-variable encoding, for the
  EDS mapping, the exact one and a remapped drive; the RPDOs stored as canopen stores them.
* The device's own time per SYNC is recorded for every SYNC it answers, and ``device sim
  --timing`` writes it (the figures themselves are the benchmark's, not a test's).
"""

from __future__ import annotations

import json
import threading
import uuid
import warnings

import numpy as np
import pytest

pytest.importorskip("canopen")

from tractionlab.app.cli import main
from tractionlab.clinic.session import SensorNoise, SessionSensors
from tractionlab.core.blocks import Tick
from tractionlab.core.units import deg
from tractionlab.device.config import default_drives
from tractionlab.device.master import BusSpec, DriveMaster
from tractionlab.device.simdrive import EXACT_MAPPING, SimulatedRig, SimulationSettings
from tractionlab.model.dynamics import Disturbance, LegPlant
from tractionlab.model.robot import Robot
from tractionlab.sim.blocks import CablePlant, CableState


def _robot() -> Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Robot.paper()


DISTURBANCE = Disturbance(viscous=0.7, coulomb=0.3, coulomb_velocity=0.05, bias=0.2, amplitude=0.4, frequency=1.3,
                          phase=0.5)  # fmt: skip


def test_the_paper_leg_on_floats_is_the_simulators_cable_plant():
    robot, alpha, dt = _robot(), deg(20.0), 0.005
    rig = SimulatedRig(robot, alpha, default_drives(), disturbance=DISTURBANCE, dt=dt)
    cables = CablePlant(LegPlant(robot, alpha, DISTURBANCE), dt, "rk4", 2)
    rng = np.random.default_rng(7)
    state = CableState(np.array([deg(3.0), 0.1]), np.zeros(2))
    rig.plant.place(deg(3.0), 0.1, (0.0, 0.0))
    worst = 0.0
    for k in range(400):
        tensions = rng.uniform(20.0, 160.0, 2)
        _, state = cables.period(state, Tick(k, k * dt, k * dt), tensions, None)
        rig.plant.period(k, k * dt, (float(tensions[0]), float(tensions[1])))
        worst = max(worst, abs(rig.plant.gamma - state.x[0]), abs(rig.plant.rate - state.x[1]) * dt)
    assert worst < 1e-13
    assert abs(state.x[1]) > 0.01  # the leg moved: the comparison is not of two resting legs


def test_the_sensors_on_floats_are_the_sessions_with_its_noise():
    robot = _robot()
    noise = SensorNoise(gamma=1e-3, gamma_dot=2e-3, length=1e-4, traction=0.5)
    settings = SimulationSettings(seed=3, initial_error=0.01, noise=noise, samples=50)
    rig = SimulatedRig(robot, deg(20.0), default_drives(), quantise=False, simulation=settings)
    sensors = SessionSensors(robot, noise)
    rig._place(deg(2.0), 0.0, 1, (80.0, 60.0))
    rng = np.random.default_rng([3, 1])
    e0 = rng.uniform(-0.01, 0.01)
    state = sensors.init_state(rng, 50)  # the same draws, in the same order, as the rig's
    assert rig.plant.gamma == deg(2.0) + e0
    for k in range(5):
        rig.k = k
        rig.plant.period(k, 0.005 * k, (80.0 + k, 60.0))
        rig._sample()
        x = np.array([rig.plant.gamma, rig.plant.rate])
        m, state = sensors.step(state, Tick(k, 0.005 * k, 0.005 * k), CableState(x, np.array(rig.plant.tensions)))
        np.testing.assert_allclose(rig.sensor.values, (m.gamma, m.gamma_dot, m.traction), rtol=0, atol=1e-12)
        for drive in rig.drives.values():
            c = drive.params.cable
            counts = (rig.zero_length[c] - m.lengths[c]) / drive.params.length_per_count
            assert drive._position == round(counts)


MAPPINGS = {
    "eds": None,
    "exact": EXACT_MAPPING,
    "remapped": {0x1A00: [(0x6064, 0, 32), (0x6041, 0, 16), (0x6077, 0, 16)], 0x1A01: [(0x2077, 0, 64)],
                 0x1600: [(0x6060, 0, 8), (0x6040, 0, 16), (0x6071, 0, 16)]},
}  # fmt: skip


@pytest.mark.parametrize("name", list(MAPPINGS))
def test_pdo_frames_are_canopens_own_encoding(name):
    mapping = MAPPINGS[name]
    rig = SimulatedRig(_robot(), deg(20.0), default_drives(), mappings={1: mapping} if mapping else None)
    net = BusSpec.parse(f"virtual:pdo-{uuid.uuid4().hex[:8]}").network()
    rig.start(net)
    try:
        _compare_frames(rig, name)
    finally:
        rig.stop()
        net.disconnect()


def _compare_frames(rig: SimulatedRig, name: str) -> None:
    drive = rig.drives[1]
    drive.operational()
    drive.torque, drive._position, drive._velocity, drive._mode = 0.123456789, -12345, 678, 10
    for tpdo in drive.pdos.tpdos:
        for var in tpdo.pdo.map:
            if var.length:
                var.set_data(drive.node.get_data(var.index, var.subindex))
        assert tpdo.form is not None  # every mapping here is whole bytes: the fast path is the one tested
        assert tpdo.frame(drive.node) == bytes(tpdo.pdo.data)
    for rpdo in drive.pdos.rpdos:  # a frame as a master sends it, stored as canopen's set_data stores it
        frame = bytes(range(1, 1 + rpdo.size))
        rpdo.pdo.data = bytearray(frame)
        if 0x6040 in [var.index for var in rpdo.pdo.map]:
            continue  # a controlword is a command (tested by the drive's state-machine tests)
        rpdo.store(drive.node)
        for var in rpdo.pdo.map:
            a = var.offset // 8
            assert drive.node.data_store[var.index][var.subindex] == frame[a : a + var.length // 8]
    if name == "exact":
        assert drive._target() == np.frombuffer(bytes(range(1, 9)), "<f8")[0]  # the REAL64 target, as written


def test_the_device_times_every_sync_it_answers_and_device_sim_writes_them(tmp_path):
    """``device sim --timing`` in a thread of this process (a virtual bus reaches only this process)."""
    channel = f"virtual:timing-{uuid.uuid4().hex[:8]}"
    out = tmp_path / "timing.json"
    status: list[int] = []
    sim = threading.Thread(target=lambda: status.append(main(["device", "sim", "--bus", channel, "--seconds", "2.5",
                                                                "--timing", str(out)])))  # fmt: skip
    sim.start()
    net = BusSpec.parse(channel).network()
    master = DriveMaster(net, _robot(), default_drives(), period=0.005)
    try:
        master.connect()
        master.start()  # OPERATIONAL, enabled (the background cycle), then this test's cycles
        master.take_over()
        for _ in range(40):
            master.cycle()
            assert master.wait(0.5)
    finally:
        master.take_over()
        master.close()
        net.disconnect()
    sim.join(10.0)
    assert status == [0]
    timing = json.loads(out.read_text())["device_sync"]
    assert timing["count"] >= 40 and timing["plant"] == "paper"
    for series in (timing["wall_s"], timing["cpu_s"]):
        assert 0.0 < series["p50"] <= series["p99"] <= series["p99.9"] <= series["max"] < 1.0
