"""The loop engine and its blocks: the protocol, purity, closed forms, swapping the clock, the horizons.

The numbers of the three loops built on the engine are compared with the code before it in
tests/test_loop_fixtures.py; here the parts themselves.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from tractionlab.clinic.prescription import parse_prescription
from tractionlab.clinic.session import (
    FAULT_INJECTORS,
    FAULT_KINDS,
    Fault,
    FaultKind,
    FaultSite,
    SensorNoise,
    SessionSensors,
    TrialFaults,
    fault_injector,
    run_session,
)
from tractionlab.control.force import ForceController, ForceLoopState
from tractionlab.control.ilc import CILC, PID, LearningMemory
from tractionlab.control.safety import EVENT_KINDS, EventKind, Mode, Request, SupervisorBlock
from tractionlab.control.traction import ConstantTraction
from tractionlab.core.blocks import Block, Clock, SimulatedClock, Tick
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import Disturbance, LegPlant
from tractionlab.model.hardware import Actuators, DiscreteActuators, LoadCell
from tractionlab.model.robot import Robot
from tractionlab.model.spine import DiscreteSpine, SpineModel
from tractionlab.model.systems import RobotPlant, sine_reference
from tractionlab.sim.blocks import (
    CablePlant,
    CableState,
    FeedbackBlock,
    IdealActuators,
    LearningBlock,
    OutputMeasurement,
    OutputSensor,
    SystemPlant,
)
from tractionlab.sim.engine import Engine, FixedHorizon, LoopState, SupervisedHorizon, run_horizon
from tractionlab.sim.trials import run_trials, trial_draws

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    ROBOT = Robot.paper()
DT = 0.005
ALPHA = deg(30.0)
DIST = Disturbance(viscous=0.5, coulomb=0.3, bias=0.2)
REF = sine_reference(deg(15.0), 2.0, DT, 120)
TICK = Tick(3, 3 * DT, 10.0 + 3 * DT)


def _frozen_copy(x):
    return np.array(x, copy=True) if isinstance(x, np.ndarray) else x


# ---------------------------------------------------------------------------- the protocol
def _blocks():
    spine = SpineModel().discretize(ROBOT.leg.mass, DT)
    act = Actuators().discretize(DT)
    learner = LearningBlock(CILC.paper(DT), REF.y_d)
    force = ForceController().discretize(
        ROBOT, ALPHA, ConstantTraction(ramp_up=0.2, hold=0.3, set_force=100.0), DT, 120
    )
    return [spine, act, LoadCell(), learner, force, OutputSensor(np.eye(2)),
            SystemPlant(RobotPlant(LegPlant(ROBOT, ALPHA, DIST), DT)), CablePlant(LegPlant(ROBOT, ALPHA), DT),
            IdealActuators(), FeedbackBlock(CILC.paper(DT).feedback, 2, 1)]  # fmt: skip


@pytest.mark.parametrize("block", _blocks(), ids=lambda b: type(b).__name__)
def test_every_block_follows_the_protocol(block):
    assert isinstance(block, Block)
    with pytest.raises(AttributeError):  # parameters are frozen
        block.some_field = 1.0


def test_the_clock_protocol_and_the_simulated_clock():
    clock = SimulatedClock(DT, start=2.0)
    assert isinstance(clock, Clock)
    assert clock.tick(4) == Tick(4, 4 * DT, 2.0 + 4 * DT)
    with pytest.raises(ValidationError, match=r"clock\.dt"):
        SimulatedClock(0.0)


# ---------------------------------------------------------------------------- purity and closed forms
def test_spine_block_is_the_zero_order_hold_model_and_pure():
    model = SpineModel(stiffness=3.0e4, damping=900.0)
    ad, bd = model.discrete(14.0, DT)
    block = model.discretize(14.0, DT)
    z = block.init_state(150.0)
    assert z.tolist() == [150.0 / 3.0e4, 0.0]  # at rest under 150 N
    kept = z.copy()
    force, z1 = block.step(z, TICK, 120.0)
    assert force == pytest.approx(150.0)
    np.testing.assert_array_equal(z1, ad @ z + bd * 120.0)
    np.testing.assert_array_equal(z, kept)  # the state passed in is untouched
    assert block.step(z, TICK, 120.0)[1].tobytes() == z1.tobytes()  # same state and input: same result
    with pytest.raises(ValueError, match="read-only"):
        block.ad[0, 0] = 1.0
    with pytest.raises(ValidationError, match=r"spine\.ad"):
        DiscreteSpine(1.0, 1.0, np.eye(3), np.zeros(2))


def test_actuator_block_lag_gain_and_steady_state():
    act = Actuators(time_constant=0.02, gain=(0.9, 1.1)).discretize(DT)
    a = math.exp(-DT / 0.02)
    assert act.pole == a
    command = type("C", (), {"tensions": np.array([100.0, -5.0])})()
    tau0 = np.array([50.0, 60.0])
    tau, state = act.step(tau0, TICK, command)
    np.testing.assert_allclose(tau, a * tau0 + (1 - a) * np.array([90.0, 0.0]), rtol=1e-15)
    assert state is tau and tau0.tolist() == [50.0, 60.0]
    np.testing.assert_array_equal(act.init_state([100.0, -5.0]), [90.0, 0.0])  # steady under a held command
    ideal = Actuators(time_constant=0.0, gain=(1.0, 1.0)).discretize(DT)
    np.testing.assert_array_equal(ideal.step(tau0, TICK, command)[0], [100.0, 0.0])  # no lag, no push
    with pytest.raises(ValidationError, match=r"actuators\.pole"):
        DiscreteActuators(1.0, (1.0, 1.0))
    with pytest.raises(ValidationError, match=r"actuators\.gain\[0\]"):
        DiscreteActuators(0.5, (0.0, 1.0))


def test_load_cell_block_reads_traction_bias_and_the_drawn_noise():
    cell = LoadCell(noise=2.0, bias=1.5)
    table = cell.init_state(np.random.default_rng(7), 5)
    np.testing.assert_array_equal(table, np.random.default_rng(7).uniform(-2.0, 2.0, size=5))
    reading, state = cell.step(table, TICK, 100.0)
    assert reading == 100.0 + 1.5 + table[3] and state is table
    assert math.isnan(cell.step(table, Tick(5, 5 * DT, 5 * DT), 100.0)[0])  # past the table: no reading
    with pytest.raises(ValueError, match="read-only"):
        table[0] = 0.0


def test_force_loop_integrates_only_when_the_limits_do_not_cap():
    profile = ConstantTraction(ramp_up=0.0, hold=0.5, set_force=200.0)
    fc = ForceController(kp=0.5, ki=10.0, cutoff=5.0, feedback_limit=50.0, preview=0.0)
    loop = fc.discretize(ROBOT, ALPHA, profile, DT, 100)
    y = np.array([0.01, 0.0])
    first, s1 = loop.step(loop.init_state(), Tick(0, 0.0, 0.0), 150.0, y, None)
    # The filter starts at the first reading; the error is then the set force less the estimate.
    assert s1.filtered == 150.0 and s1.integral == 0.0
    a = fc.filter_pole(DT)
    ref = a * (150.0 - first.load) + (1 - a) * 200.0
    assert first.error == pytest.approx(ref - (150.0 - first.load), rel=1e-12)
    assert first.demand == pytest.approx(200.0 + first.load + 0.5 * first.error, rel=1e-12)
    # The distribution met the demand: the integral takes ki dt e. It fell short: no integration.
    _, met = loop.step(s1, Tick(1, DT, DT), 150.0, y, first.demand)
    assert met.integral == pytest.approx(10.0 * DT * first.error, rel=1e-12)
    _, capped = loop.step(s1, Tick(1, DT, DT), 150.0, y, first.demand - 1.0)
    assert capped.integral == 0.0 and first.error > 0
    # Never beyond the authority bound.
    wound = loop._integrate(ForceLoopState(150.0, 150.0, 49.9, 1e3, 10.0), 10.0)
    assert wound == 50.0


def test_feedback_block_gives_the_cilc_feedback():
    for feedback in (CILC.paper(DT).feedback, PID.robot(200.0, 50.0, 60.0, DT, 40.0)):
        ctrl = CILC(L=0.0, lam=0.0, feedback=feedback)
        block = FeedbackBlock(feedback, 2, 1)
        memory = ctrl.init_memory(10, 2, 1)
        trial, z = ctrl.start_trial(memory), block.init_state()
        rng = np.random.default_rng(1)
        for k in range(10):
            e = rng.normal(size=2)
            out = ctrl.step(k, e, memory, trial)
            u_b, z = block.step(z, Tick(k, k * DT, k * DT), e)
            np.testing.assert_array_equal(u_b, out.u_b)
            trial = out.state
    with pytest.raises(ValidationError, match="feedback"):
        FeedbackBlock(None, 2, 1)


def test_session_sensors_are_pure_even_when_stale():
    faults = TrialFaults((Fault("stale", 0, 2 * DT),))
    sensors = SessionSensors(ROBOT, SensorNoise(gamma=deg(0.05)), faults)
    state = sensors.init_state(np.random.default_rng(3), 10)
    plant = CableState(np.array([0.05, 0.1]), np.array([40.0, 45.0]))
    fresh, s1 = sensors.step(state, Tick(1, DT, 7.0), plant)
    again, _ = sensors.step(state, Tick(1, DT, 7.0), plant)
    assert fresh == again and state.last is None  # the same call gives the same sample; the state is untouched
    assert fresh.gamma == 0.05 + float(state.noise[1, 0]) and fresh.time == 7.0
    stale, s2 = sensors.step(s1, Tick(2, 2 * DT, 7.0 + DT), plant)
    assert stale is fresh and s2.frozen is fresh  # from the onset the sensor repeats its last sample
    assert sensors.step(s2, Tick(3, 3 * DT, 7.0 + 2 * DT), plant)[0] is fresh


# ---------------------------------------------------------------------------- the engine
def _trials_engine(plant=None):
    system = plant or RobotPlant(LegPlant(ROBOT, ALPHA, DIST), DT, "rk4", 2)
    learner = LearningBlock(CILC.paper(DT), REF.y_d)
    return Engine(sensors=OutputSensor(np.eye(2)), controller=learner, plant=SystemPlant(system)), learner, system


def test_engine_step_is_control_then_advance():
    engine, learner, _ = _trials_engine()
    memory = learner.controller.init_memory(REF.n_steps, 2, 1)
    noise = trial_draws(1, 1, 2, 2, REF.n_steps, 0.0, deg(0.1)).noise[0]
    state = engine.state(sensors=noise, controller=learner.init_state(memory), plant=REF.y_d[0] + 0.01)
    decision, period, after = engine.step(state, TICK)
    d2, mid = engine.control(state, TICK)
    p2, after2 = engine.advance(mid, TICK, d2)
    assert decision.measurement.y.tobytes() == d2.measurement.y.tobytes()
    assert after.plant.tobytes() == after2.plant.tobytes() and period.plant.tobytes() == p2.plant.tobytes()
    np.testing.assert_array_equal(decision.measurement.y, state.plant + noise[3])
    assert isinstance(after, LoopState) and after.actuation is decision.applied  # no supervisor, no actuators


def test_engine_refuses_blocks_that_do_not_fit_their_role():
    engine, learner, _ = _trials_engine()
    with pytest.raises(ValidationError, match=r"engine\.sensors"):
        Engine(sensors=object(), controller=learner, plant=engine.plant)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match=r"engine\.supervisor"):
        Engine(sensors=engine.sensors, controller=learner, plant=engine.plant, supervisor=IdealActuators())  # type: ignore[arg-type]


def test_a_hand_built_engine_is_run_trials():
    """The engine composed here by hand, trial after trial, gives run_trials' numbers exactly."""
    engine, learner, system = _trials_engine()
    res = run_trials(system, learner.controller, REF, 2, seed=4, x0_bound=deg(0.3), noise_bound=deg(0.05))
    memory = learner.controller.init_memory(REF.n_steps, 2, 1)
    n = REF.n_steps
    for j in range(2):
        xs, es, ubs = [], [], []

        def observe(tick, before, decision, period, after, xs=xs, es=es, ubs=ubs):
            xs.append(before.plant)
            es.append(decision.control.e)
            if period is not None:
                ubs.append(decision.control.u_b)

        state = engine.state(
            sensors=res.draws.noise[j], controller=learner.init_state(memory), plant=REF.y_d[0] + res.draws.x0_error[j]
        )
        end = run_horizon(engine, state, SimulatedClock(DT), FixedHorizon(n), observe)
        assert end.periods == n and len(xs) == n + 1
        memory = learner.learn(memory, np.array(es), np.array(ubs))
        assert np.array(xs).tobytes() == res.x[j].tobytes()
    assert memory.u_f.tobytes() == res.memory.u_f.tobytes()


def test_the_clock_can_be_swapped():
    """A clock with another start (a wall clock's) changes ``now`` only: the same trial."""

    class Recorded:
        def __init__(self, start):
            self.start, self.seen = start, []

        def tick(self, k):
            self.seen.append(k)
            return Tick(k, k * DT, self.start + 1e-3 * k)  # an irregular clock time, as a wall clock gives

    engine, learner, _ = _trials_engine()
    memory = learner.controller.init_memory(REF.n_steps, 2, 1)
    runs = []
    for clock in (SimulatedClock(DT), Recorded(1234.5)):
        state = engine.state(sensors=np.zeros((REF.n_steps + 1, 2)), controller=learner.init_state(memory),
                             plant=REF.y_d[0].copy())  # fmt: skip
        out = []
        run_horizon(engine, state, clock, FixedHorizon(REF.n_steps), lambda t, b, d, p, a, out=out: out.append(b.plant))
        runs.append(np.array(out))
    assert runs[0].tobytes() == runs[1].tobytes()
    assert clock.seen == list(range(REF.n_steps + 1))


def test_the_plant_can_be_swapped():
    """The same engine with another plant block: the cable-driven leg with exact tensions for u."""
    engine, learner, _ = _trials_engine(RobotPlant(LegPlant(ROBOT, ALPHA), DT, "rk4", 2))

    class TorqueByCables:
        """The leg pulled by cables, fed the tensions that give the controller's torque (and 100 N)."""

        cables = CablePlant(LegPlant(ROBOT, ALPHA), DT, "rk4", 2)

        def step(self, state, tick, command):
            tau = ROBOT.tensions(float(command.u[0]), 100.0, float(state.x[0])).tensions
            return self.cables.step(state, tick, tau)

    class PoseSensor:
        def step(self, state, tick, plant):
            return OutputMeasurement(plant.x), state

    swapped = Engine(sensors=PoseSensor(), controller=learner, plant=TorqueByCables())
    memory = learner.controller.init_memory(REF.n_steps, 2, 1)
    x0 = REF.y_d[0].copy()
    outs = []
    for eng, plant_state in ((engine, x0), (swapped, CableState(x0, np.zeros(2)))):
        xs = []
        state = eng.state(
            sensors=np.zeros((REF.n_steps + 1, 2)), controller=learner.init_state(memory), plant=plant_state
        )

        def observe(tick, before, decision, period, after, xs=xs):
            xs.append(before.plant if isinstance(before.plant, np.ndarray) else before.plant.x)

        run_horizon(eng, state, SimulatedClock(DT), FixedHorizon(REF.n_steps), observe)
        outs.append(np.array(xs))
    np.testing.assert_allclose(outs[1], outs[0], rtol=0, atol=1e-10)  # the tensions give u exactly


# ---------------------------------------------------------------------------- horizons
class _Sup:
    def __init__(self, mode):
        self.mode = Mode(mode)

    @property
    def stopped(self):
        return self.mode in (Mode.STOPPING, Mode.STOPPED)


def _loop(mode):
    return LoopState(None, None, None, _Sup(mode), None, None)


def test_fixed_horizon():
    h = FixedHorizon(5)
    assert [h.runs(k, _loop("run")) for k in (0, 5, 6)] == [True, True, False]
    assert [h.applies(k, _loop("run"), _loop("run")) for k in (4, 5)] == [True, False]
    with pytest.raises(ValidationError, match=r"horizon\.n_steps"):
        FixedHorizon(0)


def test_supervised_horizon_runs_the_stop_ramp_down_past_the_horizon():
    h = SupervisedHorizon(5, 3)
    run, stopping, stopped = _loop("run"), _loop("stopping"), _loop("stopped")
    assert h.runs(5, run) and not h.runs(6, run)  # the horizon and e(N)
    assert h.runs(7, stopping) and not h.runs(8, stopping)  # a ramp-down, at most 3 periods past it
    assert not h.runs(2, stopped)  # the ramp has ended
    assert not h.applies(5, run, run)  # e(N) passed: no period after it
    assert h.applies(5, run, stopping) and h.applies(5, stopping, stopping) and h.applies(4, run, run)


# ---------------------------------------------------------------------------- supervisor and faults
def test_supervisor_enums_compare_as_the_old_strings():
    assert Mode.STOPPING == "stopping" and "stopped" in {Mode.STOPPED} and Request("pause") is Request.PAUSE
    assert set(EVENT_KINDS) == set(EventKind) and "length_mismatch" in EVENT_KINDS
    assert str(EventKind.TRACTION_RATE) == "traction_rate"


def test_supervisor_refuses_unknown_requests_and_blocks_while_stopped():
    p = parse_prescription(_BASE)
    sup = p.supervisor()
    block = SupervisorBlock(sup)
    state = block.init_state()
    assert block.enabled(state) and not block.enabled(replace(state, mode=Mode.STOPPING))
    from tractionlab.control.safety import Command, Measurement

    m = Measurement(0.0, 0.0, 0.0, (1.0, 1.0), 0.0)
    with pytest.raises(ValidationError, match="request"):
        sup.step(state, 0.0, m, Command((10.0, 10.0), 0.0), request="bogus")
    with pytest.raises(ValidationError, match="supervisor"):
        SupervisorBlock(object())  # type: ignore[arg-type]


def test_every_fault_kind_has_an_injector_and_unknown_kinds_are_listed():
    assert set(FAULT_INJECTORS) == set(FaultKind) and set(FAULT_KINDS) == set(FaultKind)
    assert fault_injector("jump").site == FaultSite.SENSORS and FAULT_KINDS["jump"][0] == deg(4.0)
    with pytest.raises(ValidationError, match="one of") as info:
        fault_injector("gremlin")
    assert "tracking_error" in str(info.value)
    assert Fault("traction", 0, 1.0).kind is FaultKind.TRACTION


def test_trial_faults_inject_at_their_site_from_their_onset():
    faults = TrialFaults((Fault("traction", 0, 1.0, 60.0), Fault("traction_rate", 0, 2.0, 40.0),
                          Fault("traction", 0, 0.5, 1e6), Fault("velocity", 0, 1.0, 10.0)))  # fmt: skip
    assert faults.inject(FaultSite.DEMAND, 100.0, 0.4) == 100.0  # nothing active yet
    # The first active fault of each kind in the order given: before 1 s the second "traction" ...
    assert faults.inject(FaultSite.DEMAND, 100.0, 0.9) == 100.0 + 1e6 * (0.9 - 0.5)
    # ... from 1 s the first, and from 2 s the step of "traction_rate" on top.
    assert faults.inject(FaultSite.DEMAND, 100.0, 1.5) == 100.0 + 60.0 * 0.5
    assert faults.inject(FaultSite.DEMAND, 100.0, 2.5) == (100.0 + 60.0 * 1.5) + 40.0
    assert faults.inject(FaultSite.LEG, 0.0, 1.5) == 5.0
    assert faults.inject(FaultSite.TENSIONS, 3.0, 5.0) == 3.0  # no tension fault


# ---------------------------------------------------------------------------- the session's new arguments
_BASE = {
    "patient": {"body_mass": 70.0, "height": 1.70, "sex": "male"},
    "limits": {"side_bending_deg": 9.0, "extension_deg": 20.0, "velocity_deg_s": 25.0,
               "acceleration_deg_s2": 180.0, "tracking_error_deg": 3.0},
    "motion": {"alpha_deg": 10.0, "type": "pendulum", "amplitude_deg": 8.0, "period_s": 3.0, "fade_in_s": 1.5},
    "traction": {"mode": "constant", "set_force": 120.0, "max_n": 200.0, "ramp_up": 0.5, "hold": 0.4,
                 "ramp_down": 0.5, "rate_n_s": 300.0},
    "session": {"trials": 2, "trial_duration_s": 1.4},
    "safety": {"stop_ramp_s": 1.0},
}  # fmt: skip


def test_run_session_calls_back_after_each_trial_with_its_record_and_memory():
    p = parse_prescription(_BASE)
    seen = []
    rec = run_session(p, faults=(Fault("tension", 1, 0.5),), on_trial=lambda tr, mem: seen.append((tr, mem)))
    assert [tr for tr, _ in seen] == list(rec.trials)
    assert [mem for _, mem in seen] == list(rec.memories[1:])
    assert seen[1][1] is rec.memories[1]  # the stopped trial learned nothing: the same memory

    def failing(tr, mem):
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        run_session(p, on_trial=failing)


def test_run_session_starts_from_a_given_memory():
    p = parse_prescription(_BASE)
    first = run_session(p, trials=1)
    again = run_session(p, trials=1, memory=first.memory)
    assert again.memories[0] is first.memory
    tr = again.trials[0]
    n = p.session.n_steps
    np.testing.assert_allclose(tr.u[:n] - tr.u_b[:n], first.memory.u_f[:, 0], rtol=1e-12, atol=1e-12)
    assert again.memory.trial == 2
    with pytest.raises(ValidationError, match="memory"):
        run_session(p, memory=LearningMemory.zeros(n + 1, 2, 1))
