"""The real-time runtime: a prescribed session on the device's drives, over CANopen.

:func:`run_device_session` runs the session of ``tractionlab run`` against the drives of a
:class:`~tractionlab.device.master.DriveMaster`, with the SAME blocks as the simulator
(:mod:`tractionlab.sim.engine`): the session's CILC (:class:`~tractionlab.clinic.session.SessionMotion`,
its step on the compiled stepper :func:`tractionlab.fast_stepper`), the traction demand and the
tension distribution (:class:`~tractionlab.clinic.session.SessionCommand`) and the safety supervisor.
Only the plant differs: the device on the bus. One period, on an absolute deadline clock
(:class:`~tractionlab.device.clock.DeadlineClock`)::

    wait for the deadline                              wake-up latency
    the last PDOs -> Measurement (the bus's faults with it)
    Engine.control: CILC, demand, distribution, supervisor            compute time
    write the supervisor's tensions as target torques, RPDOs, SYNC    \
    wait for the answers (TPDOs of the drives and the sensor node)    /  bus I/O time

Between trials: learn (eq. 17), save the memory atomically, and the device holds the pre-trial
tensions (the master's background cycle). The garbage collector is frozen and off during a trial,
and the loop asks for real-time scheduling and one CPU (:func:`~tractionlab.device.clock.realtime`).

Faults of the device (:class:`DeviceFaultKind`): deadline misses beyond
:attr:`RuntimeSettings.max_deadline_misses`, a missed SYNC (sent more than a period late), stale
PDOs (an answer missing at the wait's end), a drive out of OPERATION ENABLED, an EMCY, a heartbeat
timeout, a bus error, and Ctrl-C (an operator stop). Each is a protective stop at the first sample
where it is seen, as the supervisor defines it (the traction ramps down at the rate limit from
where it is, never up, the leg held): the supervisor gets a ``"stop"`` request and the run goes on
until its ramp has ended (:class:`~tractionlab.sim.engine.SupervisedHorizon`). When the bus itself
is gone nothing more can be sent: the drives' own quick stop takes over (their SYNC and heartbeat
watchdogs, abort connection option 0x6007).
"""

from __future__ import annotations

import gc
import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tractionlab.clinic.prescription import Prescription
from tractionlab.clinic.session import (
    LiveHooks,
    RequestHook,
    SessionCommand,
    SessionMotion,
    SessionRecord,
    TrialFaults,
    TrialLog,  # the per-sample record run_session keeps (the same record)
    TrialRecord,
    check_prescription,
    prepare_session,  # the validated session plan run_session builds (shared, not duplicated)
)
from tractionlab.control.ilc import CILC, ControlStep, LearningMemory, TrialState
from tractionlab.control.safety import Measurement, Request, Supervisor, SupervisorOutput, SupervisorState
from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.validation import ValidationError
from tractionlab.device.cia402 import DriveState
from tractionlab.device.clock import CycleTimes, DeadlineClock, realtime
from tractionlab.device.master import DriveMaster, Feedback, MasterEventKind
from tractionlab.sim.blocks import IdealActuators, LearningBlock
from tractionlab.sim.engine import Engine, LoopState, Period, SupervisedHorizon
from tractionlab.sim.fast import FastStepper, fast_stepper

__all__ = [
    "BusPlant",
    "BusSensors",
    "BusState",
    "BusSupervisor",
    "CompiledCILC",
    "DeviceEvent",
    "DeviceFaultKind",
    "DeviceSession",
    "RuntimeSettings",
    "plan_session",
    "run_device_session",
]


class DeviceFaultKind(StrEnum):
    """What the runtime treats as a fault of the device (each a protective stop)."""

    DEADLINE_MISSES = "deadline_misses"
    MISSED_SYNC = "missed_sync"
    STALE_PDO = "stale_pdo"
    DRIVE_STATE = "drive_state"
    EMCY = "emcy"
    HEARTBEAT = "heartbeat"
    BUS_ERROR = "bus_error"
    OPERATOR_STOP = "operator_stop"


#: The master's event kinds as device faults.
_MASTER_KINDS = {
    MasterEventKind.STALE: DeviceFaultKind.STALE_PDO,
    MasterEventKind.STATE: DeviceFaultKind.DRIVE_STATE,
    MasterEventKind.EMCY: DeviceFaultKind.EMCY,
    MasterEventKind.HEARTBEAT: DeviceFaultKind.HEARTBEAT,
    MasterEventKind.BUS: DeviceFaultKind.BUS_ERROR,
}


@dataclass(frozen=True)
class DeviceEvent:
    """A fault of the device, as the runtime saw it.

    Attributes
    ----------
    time : float
        Session time of the sample, s.
    trial : int
        0-based trial.
    k : int
        Sample of the trial.
    kind : DeviceFaultKind
    node_id : int
        The node (0: the bus or the loop).
    message : str
    """

    time: float
    trial: int
    k: int
    kind: DeviceFaultKind
    node_id: int
    message: str


@dataclass(frozen=True)
class RuntimeSettings:
    """How the runtime runs.

    Parameters
    ----------
    max_deadline_misses : int
        Deadline misses tolerated in a trial; one more is a fault (default 0: none).
    answer_wait : float
        Fraction of the period the loop waits for the answers to its SYNC, in (0, 1].
    realtime : bool
        Ask for ``SCHED_FIFO`` and one CPU (the garbage collector is frozen in any case).
    priority : int
        The ``SCHED_FIFO`` priority, 1-99.
    cpu : int or None
        The CPU to run on (default the last one).
    spin : float
        The last part of each period's wait spent polling the clock, s (:class:`DeadlineClock`):
        a wake-up within microseconds of the deadline on a warm CPU, for that share of one CPU
        (default 0.5 ms, a tenth of the paper's period; 0 sleeps all the way).
    deadlines : bool
        Lateness is a fault (deadline misses, a late SYNC, an answer later than the wait). False
        only for a simulated device in lock-step (refused otherwise): the loop then waits up to
        a second for every answer and a late cycle is no fault, so that a session on a loaded
        machine still runs sample for sample (the equivalence with ``tractionlab run``).
    """

    max_deadline_misses: int = 0
    answer_wait: float = 0.8
    realtime: bool = True
    priority: int = 80
    cpu: int | None = None
    spin: float = 0.0005
    deadlines: bool = True

    def __post_init__(self) -> None:
        v.integer("runtime.max_deadline_misses", self.max_deadline_misses, minimum=0)
        wait = v.positive("runtime.answer_wait", self.answer_wait)
        if wait > 1.0:
            raise ValidationError("runtime.answer_wait", wait, "a fraction of the period in (0, 1]")
        if not 1 <= v.integer("runtime.priority", self.priority) <= 99:
            raise ValidationError("runtime.priority", self.priority, "a SCHED_FIFO priority in [1, 99]")
        v.nonnegative("runtime.spin", self.spin)

    def check_period(self, dt: float) -> None:
        """Refuse settings that cannot run at the period ``dt`` (s): a spin of half of it or more."""
        if not self.spin < 0.5 * dt:
            raise ValidationError("runtime.spin", self.spin, f"less than half the period ({0.5 * dt:g} s)")


# ---------------------------------------------------------------------------- the device's blocks
@dataclass(frozen=True, eq=False)
class CompiledCILC:
    """A :class:`~tractionlab.CILC` whose step is the compiled :func:`tractionlab.fast_stepper`
    (the same arithmetic as ``CILC.step``; memory and learning are the CILC's own).

    Parameters
    ----------
    cilc : CILC
    """

    cilc: CILC
    stepper: FastStepper = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "stepper", fast_stepper(self.cilc))

    def init_memory(self, n_steps: int, m: int, r: int, batch_shape: tuple[int, ...] = ()) -> LearningMemory:
        """:meth:`CILC.init_memory`."""
        return self.cilc.init_memory(n_steps, m, r, batch_shape)

    def start_trial(self, memory: LearningMemory) -> TrialState:
        """``Z(0) = 0`` of the compiled feedback."""
        return TrialState(z=self.stepper.start())

    def step(self, k: int, e_k: Any, memory: LearningMemory, state: TrialState) -> ControlStep:
        """``u(k) = u_f(k) + u_b(k)`` on the compiled stepper."""
        out = self.stepper.step(float(memory.u_f[k, 0]), e_k, state.z)
        u, u_f, u_b = np.array([out.u]), np.array([out.u_f]), np.array([out.u_b])
        return ControlStep(u=u, u_f=u_f, u_b=u_b, state=TrialState(z=out.z))

    def learn(self, memory: LearningMemory, errors: Any, u_b: Any) -> LearningMemory:
        """:meth:`CILC.learn` (eq. 17)."""
        return self.cilc.learn(memory, errors, u_b)


class BusState(NamedTuple):
    """The device as the bus last reported it (the plant stage's state in the runtime).

    Attributes
    ----------
    x : numpy.ndarray
        Measured ``(gamma, gamma_dot)``, ``(2,)``.
    feedback : Feedback
    fresh : bool
        The answers to the last SYNC all came in time.
    time : float
        Session time of the last fresh sample, s (what a stale sample repeats).
    faults : tuple of DeviceFaultKind
        The device's faults seen at this sample.
    tensions : numpy.ndarray
        The tensions commanded over the last period, N.
    """

    x: np.ndarray
    feedback: Feedback
    fresh: bool
    time: float
    faults: tuple[DeviceFaultKind, ...]
    tensions: np.ndarray


class BusOutput(NamedTuple):
    """What the tensions of one period did, as far as the runtime knows: their traction at the
    measured pose (N)."""

    traction: float


@dataclass(frozen=True)
class DeviceMeasurement(Measurement):
    """A :class:`~tractionlab.control.safety.Measurement` with the device's faults of the sample."""

    faults: tuple[DeviceFaultKind, ...] = ()


@dataclass(frozen=True, eq=False)
class BusSensors:
    """The sensors of the device: the side bending, its rate and the load cell of the sensor node,
    the cable lengths of the drives' encoders (no state)."""

    def step(self, state: None, tick: Tick, plant: BusState) -> tuple[DeviceMeasurement, None]:
        """The sample the last PDOs carry: stamped ``tick.now`` when fresh, else the last fresh stamp."""
        fb = plant.feedback
        lengths = (float(fb.lengths[0]), float(fb.lengths[1]))
        stamp = tick.now if plant.fresh else plant.time
        return DeviceMeasurement(stamp, fb.gamma, fb.gamma_dot, lengths, fb.traction, plant.faults), None


def _request(faults: tuple[DeviceFaultKind, ...]) -> Request | None:
    """The supervisor's request for the device's faults of a sample: ``FAULT`` for any fault of the
    drives or the bus (a ``device_fault`` event), ``STOP`` for the operator's Ctrl-C alone (an
    ``emergency_stop`` event), None for none."""
    if not faults:
        return None
    return Request.STOP if set(faults) == {DeviceFaultKind.OPERATOR_STOP} else Request.FAULT


@dataclass(frozen=True, eq=False)
class BusSupervisor:
    """The session's :class:`~tractionlab.control.safety.Supervisor` as the supervisor stage, with
    the device's faults as a request (a protective stop at the sample that carries them, logged as a
    ``device_fault``; the operator's Ctrl-C as an ``emergency_stop``).

    Parameters
    ----------
    supervisor : Supervisor
    operator : callable, optional
        ``operator(tick) -> Request or None``: a live session's operator requests (pause, resume,
        stop), asked at every sample; a fault of the device at the same sample comes first.
    """

    supervisor: Supervisor
    operator: RequestHook | None = None

    def init_state(self, traction: float | None = None) -> SupervisorState:
        """:meth:`Supervisor.init_state`."""
        return self.supervisor.init_state(traction)

    def enabled(self, state: SupervisorState) -> bool:
        """False during and after a protective stop."""
        return not state.stopped

    def step(
        self, state: SupervisorState, tick: Tick, measurement: DeviceMeasurement, command: Any
    ) -> tuple[SupervisorOutput, SupervisorState]:
        """Check the sample; a fault of the device requests the stop."""
        request = _request(measurement.faults)
        if self.operator is not None:
            asked = self.operator(tick)  # asked at every sample, so that it is never queued behind a fault
            request = request or asked
        out = self.supervisor.step(state, tick.now, measurement, command.command, request)
        return out, out.state


@dataclass(frozen=True, eq=False)
class BusPlant:
    """The plant stage of the runtime: the drives and the leg on the bus. Its period is the
    exchange over the bus the runtime makes (:func:`run_device_session`); the engine never
    advances it."""

    def step(self, state: BusState, tick: Tick, actuation: Any) -> tuple[BusOutput, BusState]:
        """Not a computation: the device runs the period."""
        raise RuntimeError("the device's plant is the bus: the runtime exchanges the period, not Engine.advance")


# ---------------------------------------------------------------------------- the run
@dataclass
class _Loop:
    """What every trial of a device session shares (built once by :func:`run_device_session`)."""

    plan: Any  # clinic.session._Session: the validated plan, the same as tractionlab run's
    master: DriveMaster
    settings: RuntimeSettings
    times: CycleTimes
    on_cycle: Callable[[int, int], None] | None
    place: bool
    out: Path | None
    events: list[DeviceEvent] = field(default_factory=list)
    seen: set[tuple[int, DeviceFaultKind, int]] = field(default_factory=set)
    operator_stop: bool = False
    bus_gone: bool = False
    silent: bool = False
    live: LiveHooks = field(default_factory=LiveHooks)
    on_trial: Callable[[TrialRecord, LearningMemory], None] | None = None

    def engine(self) -> Engine:
        """The session's blocks around the bus: the same controller, command and supervisor."""
        p = self.plan.prescription
        compiled: Any = CompiledCILC(self.plan.learner.controller)  # a Controller (structurally)
        learner = LearningBlock(compiled, self.plan.learner.y_d)
        command = SessionCommand(p.robot, p.alpha, self.plan.demand, self.plan.reference.gamma, TrialFaults())
        return Engine(
            sensors=BusSensors(),
            controller=SessionMotion(learner),
            command=command,
            supervisor=BusSupervisor(self.plan.supervisor.supervisor, self.live.request),
            actuators=IdealActuators(),
            plant=BusPlant(),
        )

    def fault(self, t: float, trial: int, k: int, kind: DeviceFaultKind, node: int, message: str) -> None:
        """Log a fault of the device, once per trial, kind and node."""
        if (trial, kind, node) not in self.seen:
            self.seen.add((trial, kind, node))
            self.events.append(DeviceEvent(t, trial, k, kind, node, message))


class _Exchange(NamedTuple):
    """One period's exchange over the bus: every answer in time, the SYNC more than a period late,
    and the time spent waiting for the answers (ns)."""

    answered: bool
    late: bool
    wait_ns: int


def _exchange(loop: _Loop, tensions: Any, deadline_ns: int, period_ns: int) -> _Exchange:
    """Write the targets, RPDOs and SYNC, wait for the answers."""
    m = loop.master
    m.write(tensions)
    m.cycle()
    sent = time.perf_counter_ns()
    late = sent - deadline_ns > period_ns
    if not loop.settings.deadlines and not loop.silent:  # lock-step: every answer, however late
        answered = m.wait(1.0)
        loop.silent = not answered  # then a node is silent: no more waiting a second a period
        return _Exchange(answered, False, time.perf_counter_ns() - sent)
    wait = deadline_ns + round(loop.settings.answer_wait * period_ns) - sent
    answered = m.wait(max(wait, 0) * 1e-9)
    return _Exchange(answered, late, time.perf_counter_ns() - sent)


def _bus_faults(
    loop: _Loop, answered: bool, late: bool, misses: int, t: float, i: int, k: int
) -> tuple[DeviceFaultKind, ...]:
    """The device's faults seen at sample ``k`` (each logged once, at the sample it appears)."""
    kinds: list[DeviceFaultKind] = []

    def add(kind: DeviceFaultKind, node: int, message: str) -> None:
        kinds.append(kind)
        loop.fault(t, i, k, kind, node, message)

    for event in loop.master.faults(answered):
        add(_MASTER_KINDS[event.kind], event.node_id, event.message)
    if late:
        add(DeviceFaultKind.MISSED_SYNC, 0, "the last SYNC went out more than one period after its deadline")
    if loop.settings.deadlines and misses > loop.settings.max_deadline_misses:
        add(DeviceFaultKind.DEADLINE_MISSES, 0, f"{misses} deadline misses in this trial "
            f"(at most {loop.settings.max_deadline_misses})")  # fmt: skip
    if loop.operator_stop:
        add(DeviceFaultKind.OPERATOR_STOP, 0, "Ctrl-C: controlled stop")
    return tuple(dict.fromkeys(kinds))


def _state(fb: Feedback, fresh: bool, t: float, faults: tuple, tensions: np.ndarray) -> BusState:
    return BusState(np.array([fb.gamma, fb.gamma_dot]), fb, fresh, t, faults, tensions)


def _place(master: DriveMaster, trial: int, gamma: float) -> None:
    """A simulated device (object 0x2F00 of its sensor node): place the leg for ``trial`` at rest at
    ``gamma`` at the next SYNC, as ``tractionlab run`` starts a trial (the simulation adds its
    initial error and draws its noise for that trial)."""
    sdo = master.sensor.sdo
    sdo[0x2F00][1].raw = float(gamma)
    sdo[0x2F00][2].raw = 0.0
    sdo[0x2F00][3].raw = int(trial)
    sdo[0x2F00][4].raw = 1


def _first_sample(loop: _Loop, i: int, t0: float, pre: Any) -> BusState:
    """Take the loop over from the background cycle: the pre-trial tensions, and the sample k = 0."""
    m = loop.master
    m.take_over()  # first: a background SYNC must not take the placement
    m.write(pre)
    if loop.place:
        _place(m, i, float(loop.plan.reference.gamma[0]))
    m.receive_in_loop()  # the trial's frames are read by the loop itself (no hand-over between threads)
    m.cycle()
    if not m.wait(0.5):
        raise ValidationError("device", "no answer", "answers to the SYNC before the trial (is the device on?)")
    return _state(m.read(), True, t0, (), pre)


def _device_trial(
    loop: _Loop, i: int, memory: LearningMemory, sup_state: SupervisorState, t0: float
) -> tuple[TrialRecord, LearningMemory, SupervisorState, int]:
    """Trial ``i`` on the device from session time ``t0`` (as ``tractionlab run``'s trial, over the bus)."""
    plan, p = loop.plan, loop.plan.prescription
    n, dt = p.session.n_steps, p.session.dt
    engine = loop.engine()
    motion: Any = engine.controller
    pre = plan.pre_tensions.copy()
    state = engine.state(
        controller=motion.init_state(memory),
        supervisor=sup_state,
        plant=_first_sample(loop, i, t0, pre),
        actuation=pre,
    )
    log = TrialLog(state.plant.x, n, dt, loop.live.observer(i))
    n_events = len(sup_state.events)
    horizon, clock = SupervisedHorizon(n, plan.extra), DeadlineClock(dt, loop.settings.spin)
    misses, k, answered, late = 0, 0, True, False
    clock.start()
    while horizon.runs(k, state):
        latency = clock.wait()
        if loop.on_cycle is not None:
            loop.on_cycle(i, k)  # a test's or a drill's fault injection
        tick = Tick(k, k * dt, t0 + k * dt)
        d0 = time.perf_counter_ns()
        try:
            loop.master.drain()  # the heartbeats and EMCYs since the last cycle: seen at this sample
        except Exception as err:
            state = _bus_gone(loop, engine, state, tick, log, i, err)
            break
        c0 = time.perf_counter_ns()
        faults = _bus_faults(loop, answered, late, misses, tick.now, i, k)
        if faults:
            state = state._replace(plant=state.plant._replace(faults=faults))
        decision, after = engine.control(state, tick)
        c1 = time.perf_counter_ns()
        if not horizon.applies(k, state, after):
            log(tick, state, decision, None, after)
            state = after
            break
        tensions = np.asarray(decision.applied.tensions, dtype=float)
        try:
            answered, late, wait_ns = _exchange(loop, tensions, clock.deadline_ns, clock.period_ns)
        except Exception as err:
            state = _bus_gone(loop, engine, state, tick, log, i, err)
            break
        bus = _state(loop.master.read(), answered, decision.measurement.time, (), tensions)
        period = Period(tensions, BusOutput(math.nan))  # its traction: after the trial (_end_trial)
        after = after._replace(plant=bus, actuation=tensions)
        c2 = time.perf_counter_ns()
        missed = c2 > clock.deadline_ns + clock.period_ns
        misses += int(missed)
        loop.times.record(latency, c1 - c0, c2 - c1 + c0 - d0, missed, wait_ns)
        log(tick, state, decision, period, after)
        state, k = after, k + 1
        clock.advance()
    return _end_trial(loop, i, memory, state, log, k, n_events)


def _bus_gone(loop: _Loop, engine: Engine, state: LoopState, tick: Tick, log: TrialLog, i: int, err: Exception) -> Any:
    """The bus failed at ``tick``: the stop at this sample (logged; nothing more can be sent)."""
    loop.bus_gone = True
    loop.fault(tick.now, i, tick.k, DeviceFaultKind.BUS_ERROR, 0,
               f"bus error ({type(err).__name__}: {err}); the drives' own quick stop takes over")  # fmt: skip
    faulty = state._replace(plant=state.plant._replace(faults=(DeviceFaultKind.BUS_ERROR,)))
    decision, after = engine.control(faulty, tick)
    log(tick, faulty, decision, None, after)
    return after


def _end_trial(
    loop: _Loop, i: int, memory: LearningMemory, state: LoopState, log: TrialLog, periods: int, n_events: int
) -> tuple[TrialRecord, LearningMemory, SupervisorState, int]:
    """Between trials: learn, save the memory atomically, hold the pre-trial tensions."""
    plan, n = loop.plan, loop.plan.prescription.session.n_steps
    sup = state.supervisor
    assert log.last is not None
    if log.tas:  # the traction of each period's tensions at the measured pose, out of the loop
        gammas = np.asarray(log.xs)[: len(log.tas), 0]
        log.frs = [float(f) for f in plan.prescription.robot.traction_force(np.asarray(log.tas), gammas)]
    learned = log.stop_index is None and log.last.learning_allowed and bool(np.all(np.isfinite(log.errors)))
    learned = learned and not log.paused  # the operator paused the trial: it teaches nothing
    if not loop.bus_gone:
        loop.master.write(plan.pre_tensions)
        loop.master.hold()  # the device holds the leg's load while the next trial is prepared
    if learned:
        memory = plan.learner.learn(memory, log.errors, np.asarray(log.ubs[:n]).reshape(n, 1))
        if loop.out is not None:
            memory.save(loop.out / "memory.npz")
    record = log.record(i, periods, plan.reference, learned, sup.events[n_events:])
    return record, memory, sup, periods


@dataclass(frozen=True)
class DeviceSession:
    """A session run on the device: the record of ``tractionlab run`` and the runtime's own.

    Attributes
    ----------
    record : SessionRecord
        The same record as :func:`tractionlab.run_session` gives.
    times : CycleTimes
        Per-cycle timing.
    events : tuple of DeviceEvent
        The device's faults.
    realtime : str
        What the OS granted (one line).
    """

    record: SessionRecord
    times: CycleTimes
    events: tuple[DeviceEvent, ...]
    realtime: str

    def timing(self) -> dict[str, Any]:
        """The timing report (percentiles and histograms, µs)."""
        return self.times.report()

    def summary(self) -> str:
        """The record's summary, the device's events and the timing, for a terminal."""
        t = self.timing()
        lines = [self.record.summary(), self.realtime]
        lines += [f"{e.time:.3f} s  trial {e.trial + 1} sample {e.k}  {e.kind}: node {e.node_id}: {e.message}"
                  for e in self.events]  # fmt: skip
        lines.append(
            f"cycles {t['cycles']}, deadline misses {t['deadline_misses']}; wake-up latency p50/p99/p99.9 "
            f"{t['latency']['p50_us']:.0f}/{t['latency']['p99_us']:.0f}/{t['latency']['p999_us']:.0f} us, "
            f"compute p99 {t['compute']['p99_us']:.0f} us, bus I/O p99 {t['io']['p99_us']:.0f} us (waiting for the "
            f"answers p99 {t['wait']['p99_us']:.0f} us), compute + I/O p99 {t['cycle']['p99_us']:.0f} us, the loop's "
            f"own (compute + I/O less the wait) p99 {t['busy']['p99_us']:.0f} us"
        )
        return "\n".join(lines)

    def write(self, out: Any, *, overwrite: bool = False) -> list[Path]:
        """The session record (:meth:`SessionRecord.write`, atomic) with ``device.toml`` (timing,
        the device's events) in it; ``summary.toml`` last. A folder that holds only the memory the
        run saved between its trials (``memory.npz``) is this run's own, and is replaced."""
        folder = Path(out)
        own = folder.is_dir() and [p.name for p in folder.iterdir()] == ["memory.npz"]
        events = [{"time_s": e.time, "trial": e.trial, "k": e.k, "kind": str(e.kind), "node_id": e.node_id,
                   "message": e.message} for e in self.events]  # fmt: skip
        device = {"realtime": self.realtime, "timing": self.timing(), "event": events}
        return self.record.write(out, overwrite=overwrite or own, extra={"device.toml": device})


def plan_session(prescription: Prescription, *, trials: int | None = None, memory: LearningMemory | None = None) -> Any:
    """Check ``prescription`` and build its session plan, as ``tractionlab run`` does (the check's
    report is ``plan.check``; :func:`run_device_session` refuses a plan that fails it). A plan is
    immutable and may run several times."""
    return prepare_session(prescription, (), trials, memory, check_prescription(prescription))


def run_device_session(
    plan: Any,
    master: DriveMaster,
    *,
    settings: RuntimeSettings | None = None,
    simulated: bool = False,
    out: Any = None,
    on_cycle: Callable[[int, int], None] | None = None,
    threads: Sequence[threading.Thread] = (),
    live: LiveHooks | None = None,
    on_trial: Callable[[TrialRecord, LearningMemory], None] | None = None,
) -> DeviceSession:
    """Run a planned session on the device (module docstring).

    The loop's blocks are built (and compiled) first; only then are the drives enabled
    (:meth:`DriveMaster.start`), so that nothing slow runs while they watch the SYNC.

    Parameters
    ----------
    plan : session plan
        :func:`plan_session` of the prescription (its check must pass).
    master : DriveMaster
        Connected (:meth:`DriveMaster.connect`); this enables the drives.
    settings : RuntimeSettings, optional
    simulated : bool
        The device is simulated (:class:`~tractionlab.device.simdrive.SimulatedRig`): before each
        trial the runtime places the simulated leg where ``tractionlab run`` starts it (0x2F00).
    out : path, optional
        Where the memory is saved (``memory.npz``, atomically) after every trial that learned.
    on_cycle : callable, optional
        ``on_cycle(trial, k)`` at the start of every cycle (fault injection in tests and drills).
    threads : sequence of threading.Thread
        Other threads to run at real-time priority during a trial with the master's
        (:meth:`DriveMaster.threads`): an in-process simulated device's (:meth:`SimulatedRig.threads`).
        Every thread that takes the interpreter lock while the loop waits should be among them.
    live : LiveHooks, optional
        A live session's hooks (:mod:`tractionlab.ui`): every sample shown to ``live.on_sample``,
        the operator's requests (``live.request``) passed to the supervisor; ``live.clock`` is not
        used (the loop keeps its deadline clock).
    on_trial : callable, optional
        ``on_trial(record, memory)`` after each trial, as :func:`~tractionlab.clinic.session.run_session`
        calls it (the trial's record and the memory after it: to persist them as the session goes,
        e.g. :meth:`tractionlab.clinic.records.SessionRecorder.on_trial`). It runs between trials,
        out of the real-time part, while the device holds the leg; an exception it raises ends the
        session (the drives are left holding, for the caller to disable) and propagates.

    Returns
    -------
    DeviceSession
    """
    prescription = plan.prescription
    settings = settings or RuntimeSettings()
    _refuse(plan, settings, simulated)
    n = prescription.session.n_steps
    times = CycleTimes(plan.n_trials * (n + plan.extra + 1))
    loop = _Loop(plan, master, settings, times, on_cycle, bool(simulated), None if out is None else Path(out))
    loop.live = live or LiveHooks()
    loop.on_trial = on_trial
    _warm_up(loop, plan.memory)  # before the drives are enabled: first calls (and compiling) are slow
    gc.collect()  # a full collection now, not while the drives watch the SYNC; then frozen (realtime)
    gc.freeze()
    master.start()
    previous = _catch_ctrl_c(loop)
    try:
        records, memories, starts, state, line = _trials(loop, threads)
    finally:
        gc.unfreeze()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    whole = SessionRecord(
        prescription=prescription, check=plan.check, trials=tuple(records), memories=tuple(memories),
        events=state.events, trial_starts=tuple(starts), faults=(), trials_requested=plan.n_trials,
    )  # fmt: skip
    return DeviceSession(whole, times, tuple(loop.events), line)


def _trials(loop: _Loop, threads: Sequence[threading.Thread]) -> tuple[list, list, list, SupervisorState, str]:
    """The session's trials, as ``run_session`` runs them (one stop ends the session)."""
    plan, settings, master = loop.plan, loop.settings, loop.master
    mem, line = plan.memory, ""
    memories: list[LearningMemory] = [mem]
    records: list[TrialRecord] = []
    starts: list[float] = []
    state = plan.supervisor.init_state(traction=plan.pre_traction)
    t0 = 0.0
    for i in range(plan.n_trials):
        if loop.operator_stop and records:
            break
        receivers = [*master.threads(), *threads]
        with realtime(settings.priority, settings.cpu, settings.realtime, receivers) as rt:
            line = line or rt.line()
            record, mem, state, n_run = _device_trial(loop, i, mem, state, t0)
        records.append(record)
        starts.append(t0)
        memories.append(mem)
        if loop.on_trial is not None:
            loop.on_trial(record, mem)
        t0 += (n_run + 1) * plan.prescription.session.dt
        if record.stopped or loop.bus_gone:
            break
        state = replace(plan.supervisor.init_state(traction=plan.pre_traction), events=state.events)
    return records, memories, starts, state, line


def _refuse(plan: Any, settings: RuntimeSettings, simulated: bool) -> None:
    """A plan that fails its check, a spin of half the period or more, or no deadlines on a real
    device: a ValidationError."""
    if not plan.check.ok:
        failed = ", ".join(it.name for it in plan.check.items if not it.ok)
        where = plan.prescription.source or "(in memory)"
        raise ValidationError("prescription", where, f"a plan that passes its check; failed: {failed}")
    settings.check_period(plan.prescription.session.dt)
    if not settings.deadlines and not simulated:
        raise ValidationError("runtime.deadlines", False, "True on a real device (False only for a simulated one)")


def _warm_up(loop: _Loop, memory: LearningMemory, samples: int = 20) -> None:
    """Run the loop's blocks on the pre-trial pose for a few samples (results discarded): the
    first calls of the blocks (and the compiled stepper's loading) happen here, not in a trial."""
    plan, p = loop.plan, loop.plan.prescription
    dt, g0, pre = p.session.dt, float(plan.reference.gamma[0]), plan.pre_tensions
    ok = DriveState.OPERATION_ENABLED
    fb = Feedback((0x0237, 0x0237), (ok, ok), p.robot.cable_lengths(g0), np.zeros(2), pre.copy(), g0, 0.0,
                  plan.pre_traction)  # fmt: skip
    engine = replace(loop, live=LiveHooks()).engine()  # the operator's requests are the trials', not the warm-up's
    motion: Any = engine.controller
    state = engine.state(
        controller=motion.init_state(memory),
        supervisor=plan.supervisor.init_state(traction=plan.pre_traction),
        plant=_state(fb, True, 0.0, (), pre),
        actuation=pre,
    )
    for k in range(samples):
        _, after = engine.control(state, Tick(k, k * dt, k * dt))
        state = after._replace(plant=_state(fb, True, k * dt, (), pre))


def _catch_ctrl_c(loop: _Loop) -> Any:
    """Ctrl-C (SIGINT) becomes an operator stop at the next cycle; a second one is abrupt."""

    def on_sigint(signum: int, frame: Any) -> None:
        if loop.operator_stop:
            raise KeyboardInterrupt
        loop.operator_stop = True

    try:
        return signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread: Ctrl-C stays Python's
        return None
