"""A live session: the loop in its own thread (the simulated plant) or process (the drives), the
screen reading it.

The screen never runs the control loop. :class:`LiveSession` starts :func:`run_live` in a thread
of its own (the simulated plant, paced by a :class:`WallClock`) or in a process of its own (the
drives, over CANopen), and the two sides share only a :class:`Channel`:

* a :class:`SampleRing` of decimated samples (the loop writes a row every ``decimate`` samples,
  the screen reads the rows it has not seen; a screen that falls behind skips to the newest),
* a :class:`RequestBox` for the operator's requests (pause, resume, stop), which the
  supervisor takes at the next sample (:class:`~tractionlab.control.safety.SupervisorBlock`'s ``request``),
  and the screen's heartbeat: a loop whose heartbeat is older than ``heartbeat_timeout`` asks
  the supervisor for a stop itself (the screen is gone or hangs: nobody could press Stop),
* a queue of :class:`LiveMessage` (the supervisor's events, trials that ended, the outcome).

Closing a page changes nothing of this: the session belongs to the screen's process, not to a
page. The loop records its trials in the record store itself, trial by trial as each ends (on the
drives too), so that a screen that dies loses nothing.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import queue
import threading
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from tractionlab.clinic.prescription import Prescription, parse_prescription
from tractionlab.clinic.session import LiveHooks, check_prescription, run_session
from tractionlab.control.safety import Mode, Request
from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.validation import ValidationError
from tractionlab.sim.engine import Decision, LoopState, Period

__all__ = [
    "COLUMNS",
    "Channel",
    "LiveMessage",
    "LiveSession",
    "LiveSpec",
    "MessageKind",
    "Plant",
    "RequestBox",
    "SampleRing",
    "WallClock",
    "run_live",
]

#: The columns of a sample row (SI units): session time, trial (0-based), desired and measured
#: side bending, its measured rate, the spine traction prescribed, the load cell's traction (at
#: the brace), the two tensions applied, the supervisor's mode (index in :class:`Mode`), and the
#: measured tracking error ``gamma_d - gamma_m``.
COLUMNS = ("t", "trial", "gamma_d", "gamma", "gamma_dot", "traction_demand", "load_cell", "tension_1", "tension_2",
           "mode", "error")  # fmt: skip
_COL = {name: i for i, name in enumerate(COLUMNS)}
_MODES = tuple(Mode)
#: The context of every primitive of a channel (a process is spawned: the screen has threads).
_CTX = multiprocessing.get_context("spawn")


class Plant(StrEnum):
    """What a live session runs on."""

    SIMULATION = "simulation"  # the simulated plant of tractionlab run, in a thread, in real time
    DRIVES = "drives"  # the drives over CANopen (on a virtual bus: the simulated drives), in a process


class MessageKind(StrEnum):
    """What a :class:`LiveMessage` says."""

    STATUS = "status"  # a line for the operator (checking, started, the learning's starting point)
    EVENT = "event"  # an event of the supervisor's log
    TRIAL = "trial"  # a trial ended
    FINISHED = "finished"  # the session ended (``text``: its outcome)
    FAILED = "failed"  # the session could not run or raised


@dataclass(frozen=True)
class LiveMessage:
    """One message from the loop to the screen.

    Attributes
    ----------
    kind : MessageKind
    text : str
        For a person (an event's message, a status line, the outcome).
    trial : int
        0-based trial (-1: none).
    time : float
        Session time, s (NaN: none).
    name : str
        An event's kind, or the outcome's name.
    values : dict
        A trial's figures: ``rms_error`` and ``max_error`` (rad, measured), ``stopped`` (0 or 1).
    """

    kind: MessageKind
    text: str = ""
    trial: int = -1
    time: float = math.nan
    name: str = ""
    values: dict[str, float] = field(default_factory=dict)


class SampleRing:
    """A ring of sample rows (:data:`COLUMNS`) in shared memory: one writer (the loop), one reader.

    The writer fills a row, then counts it; the reader reads the count, then the rows before it.

    Parameters
    ----------
    capacity : int
        Rows kept (the oldest are overwritten).
    """

    def __init__(self, capacity: int = 4096) -> None:
        self.capacity = v.integer("ring.capacity", capacity, minimum=2)
        self._data = _CTX.RawArray("d", self.capacity * len(COLUMNS))
        self._count = _CTX.RawValue("q", 0)
        self._view: np.ndarray | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "_data": self._data, "_count": self._count, "_view": None}

    def _rows(self) -> np.ndarray:
        if self._view is None:
            self._view = np.frombuffer(self._data, dtype=float).reshape(self.capacity, len(COLUMNS))
        return self._view

    @property
    def count(self) -> int:
        """Rows written so far."""
        return int(self._count.value)

    def write(self, row: tuple[float, ...]) -> None:
        """Append one row (the loop's side).

        Parameters
        ----------
        row : tuple of float
            One value per column of :data:`COLUMNS`.
        """
        n = self._count.value
        self._rows()[n % self.capacity] = row
        self._count.value = n + 1

    def read(self, seen: int) -> tuple[np.ndarray, int]:
        """The rows after the first ``seen`` (at most the newest ``capacity - 1``) and the new count.

        Parameters
        ----------
        seen : int
            Rows read before.

        Returns
        -------
        rows : numpy.ndarray
            ``(n, len(COLUMNS))``, oldest first.
        count : int
            Rows written so far (the next call's ``seen``).
        """
        n = self.count
        first = max(seen, n - self.capacity + 1)  # the row being overwritten next is left out
        if first >= n:
            return np.empty((0, len(COLUMNS))), n
        idx = np.arange(first, n) % self.capacity
        return self._rows()[idx].copy(), n


class RequestBox:
    """The operator's requests and the screen's heartbeat, as the loop sees them.

    ``box(tick)`` is the loop's :data:`~tractionlab.clinic.session.RequestHook`: it hands over the
    request posted since the last sample (once), or a stop once the heartbeat is older than
    ``heartbeat_timeout`` (then at every sample). A pause holds until a resume: the box asks for it
    at every sample, so that the next trial (whose supervisor starts afresh) starts paused too and
    nothing moves again before the operator resumes. It also keeps the session time of the last
    sample it was asked at, so that a post knows the sample after which it was made.

    Parameters
    ----------
    heartbeat_timeout : float
        Seconds (> 0).
    shared : bool
        Shared with a spawned process (its lock a process's); else with a thread of this process.
    """

    _CODES = (None, Request.PAUSE, Request.RESUME, Request.STOP)

    def __init__(self, heartbeat_timeout: float = 2.0, *, shared: bool = False) -> None:
        self.heartbeat_timeout = v.positive("heartbeat_timeout", heartbeat_timeout)
        self._lock: Any = _CTX.Lock() if shared else threading.Lock()
        self._pending = _CTX.RawValue("i", 0)
        self._polled = _CTX.RawValue("d", math.nan)
        self._heartbeat = _CTX.RawValue("d", time.monotonic())
        self._lost = _CTX.RawValue("d", math.nan)
        self._paused = _CTX.RawValue("i", 0)

    def post(self, request: Request | str) -> float:
        """Post a request (pause, resume or stop): the supervisor acts on it at the next sample.

        Parameters
        ----------
        request : Request or str
            ``pause``, ``resume`` or ``stop``.

        Returns
        -------
        float
            The session time of the last sample taken before it, s (NaN before the first).
        """
        req = Request(request)
        if req not in self._CODES:
            raise ValidationError("request", request, "pause, resume or stop")
        with self._lock:
            self._pending.value = self._CODES.index(req)
            return float(self._polled.value)

    def beat(self) -> None:
        """The screen is alive (its event loop runs)."""
        self._heartbeat.value = time.monotonic()

    @property
    def lost_at(self) -> float:
        """The session time at which the heartbeat was found lost (NaN: never)."""
        return float(self._lost.value)

    def __call__(self, tick: Tick) -> Request | None:
        self._polled.value = tick.now
        if not math.isnan(self._lost.value) or time.monotonic() - self._heartbeat.value > self.heartbeat_timeout:
            if math.isnan(self._lost.value):
                self._lost.value = tick.now
            return Request.STOP
        code = 0
        if self._pending.value != 0:
            with self._lock:
                code, self._pending.value = self._pending.value, 0
        request = self._CODES[code]
        if request is Request.PAUSE:
            self._paused.value = 1
        elif request is not None:  # a resume ends the pause; a stop ends everything
            self._paused.value = 0
        elif self._paused.value:
            return Request.PAUSE  # still paused (the supervisor logs the pause once per trial)
        return request


@dataclass(eq=False)
class Channel:
    """What the loop and the screen share (every part picklable to a spawned process).

    Attributes
    ----------
    samples : SampleRing
    requests : RequestBox
    messages : multiprocessing queue of LiveMessage
    """

    samples: SampleRing
    requests: RequestBox
    messages: Any

    @classmethod
    def create(cls, *, capacity: int = 4096, heartbeat_timeout: float = 2.0, shared: bool = False) -> Channel:
        """A fresh channel, ``shared`` with a spawned process or else with a thread.

        Parameters
        ----------
        capacity : int
            Rows of the sample ring.
        heartbeat_timeout : float
            s (:class:`RequestBox`).
        shared : bool
            With a spawned process (else a thread of this process).

        Returns
        -------
        Channel
        """
        messages: Any = _CTX.Queue() if shared else queue.Queue()
        return cls(SampleRing(capacity), RequestBox(heartbeat_timeout, shared=shared), messages)

    def send(self, kind: MessageKind, text: str = "", **fields: Any) -> None:
        """Put a message (never blocks, never raises).

        Parameters
        ----------
        kind : MessageKind
        text : str
        **fields
            The other fields of :class:`LiveMessage`.
        """
        with contextlib.suppress(Exception):
            self.messages.put_nowait(LiveMessage(kind, text, **fields))


class WallClock:
    """A clock that paces a simulated trial in real time.

    Sample ``k`` is returned ``k dt / speed`` seconds of wall time after sample 0 (at once when
    the loop is late). Its ticks are those of :class:`~tractionlab.core.blocks.SimulatedClock`
    (``now = start + k dt``).

    Parameters
    ----------
    dt : float
        Sample period, s.
    start : float
        Session time of sample 0, s.
    speed : float
        Wall-time speed-up (1: real time).
    """

    def __init__(self, dt: float, start: float, speed: float = 1.0) -> None:
        self.dt = v.positive("clock.dt", dt)
        self.start = v.real("clock.start", start)
        self.speed = v.positive("clock.speed", speed)
        self._origin = math.nan

    def tick(self, k: int) -> Tick:
        """The tick of sample ``k``, when its time has come.

        Parameters
        ----------
        k : int
            Sample index in the trial.

        Returns
        -------
        Tick
        """
        now = time.perf_counter()
        if k == 0 or math.isnan(self._origin):
            self._origin = now - k * self.dt / self.speed
        wait = self._origin + k * self.dt / self.speed - now
        if wait > 0:
            time.sleep(wait)
        t = k * self.dt
        return Tick(k, t, self.start + t)


class _Sampler:
    """The loop's observer (:data:`~tractionlab.clinic.session.SampleHook`): a row every ``decimate``
    samples, the supervisor's new events, and each trial's measured tracking error."""

    def __init__(self, channel: Channel, decimate: int, n_steps: int) -> None:
        self.channel, self.decimate, self.n_steps = channel, decimate, n_steps
        self.trial, self.events, self.errors = -1, 0, 0
        self.sum_e2, self.count, self.max_e, self.stopped = 0.0, 0, 0.0, False

    def __call__(self, trial: int, tick: Tick, decision: Decision, period: Period | None, after: LoopState) -> None:
        try:
            self._sample(trial, tick, decision, period, after)
        except Exception:  # the screen's view must never stop the loop
            self.errors += 1

    def _sample(self, trial: int, tick: Tick, decision: Decision, period: Period | None, after: LoopState) -> None:
        if trial != self.trial:
            self.finish()
            self.trial, self.sum_e2, self.count, self.max_e, self.stopped = trial, 0.0, 0, 0.0, False
        sup, m, cmd, out = after.supervisor, decision.measurement, decision.command, decision.applied
        for ev in sup.events[self.events :]:
            self.channel.send(MessageKind.EVENT, ev.message, trial=trial, time=ev.time, name=str(ev.kind))
        self.events = len(sup.events)
        gamma_d = float(cmd.command.gamma_d)
        error = gamma_d - float(m.gamma)
        if sup.stopped:
            self.stopped = True
        elif tick.k <= self.n_steps and math.isfinite(error):
            self.sum_e2 += error * error
            self.count += 1
            self.max_e = max(self.max_e, abs(error))
        if tick.k % self.decimate == 0 or period is None:
            tau = out.tensions
            self.channel.samples.write((tick.now, trial, gamma_d, m.gamma, m.gamma_dot, cmd.demand, m.traction,
                                        tau[0], tau[1], _MODES.index(out.mode), error))  # fmt: skip

    def finish(self) -> None:
        """Report the trial in progress as ended."""
        if self.trial < 0:
            return
        rms = math.sqrt(self.sum_e2 / self.count) if self.count else math.nan
        values = {"rms_error": rms, "max_error": self.max_e, "stopped": float(self.stopped)}
        self.channel.send(MessageKind.TRIAL, "", trial=self.trial, values=values)
        self.trial = -1


@dataclass(frozen=True)
class LiveSpec:
    """What a live session runs: a stored prescription of a patient, on a plant.

    Parameters
    ----------
    db : str
        The record store (a SQLite file or a PostgreSQL URL).
    patient : str
        The patient's id.
    toml : str
        The prescription's text, as stored.
    version : int
        Its version in the store.
    plant : Plant
        The simulated plant (a thread) or the drives (a process).
    bus : str or None
        The drives' bus (``virtual[:NAME]`` or ``socketcan:CHANNEL``), for ``Plant.DRIVES``.
    speed : float
        Wall-time speed-up of the simulated plant (1: real time).
    lock_step : bool
        The simulated drives in lock-step without deadlines (refused on a real device).
    rate : float
        Rows a second the screen gets (Hz).
    heartbeat_timeout : float
        Seconds without the screen's heartbeat before the loop stops the session itself.
    checked : bool
        The screen has checked this very text and it passed: the simulated session's loop then
        checks it only once (``run_session`` does, and refuses a plan that fails).
    """

    db: str
    patient: str
    toml: str
    version: int
    plant: Plant = Plant.SIMULATION
    bus: str | None = None
    speed: float = 1.0
    lock_step: bool = False
    rate: float = 50.0
    heartbeat_timeout: float = 2.0
    checked: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "plant", Plant(self.plant))
        if self.plant is Plant.DRIVES and not self.bus:
            raise ValidationError("bus", self.bus, "the drives' bus (tractionlab ui --bus ...)")
        v.positive("speed", self.speed)
        v.positive("rate", self.rate)

    def prescription(self) -> Prescription:
        """The prescription, parsed from its stored text.

        Returns
        -------
        Prescription
        """
        source = f"record store: patient {self.patient}, prescription v{self.version}"
        return parse_prescription(tomllib.loads(self.toml), source=source)


def run_live(spec: LiveSpec, channel: Channel) -> None:
    """Run a live session to its end: the loop's side (a thread's or a spawned process's target).

    Checks the plan, opens the session in the record store, runs it with the channel's hooks and
    reports on the channel; never raises (a failure is a ``failed`` message; a session opened in
    the store is closed as interrupted).
    """
    try:
        p = spec.prescription()
        sampler = _Sampler(channel, max(1, round(1.0 / (spec.rate * p.session.dt))), p.session.n_steps)
        if spec.plant is Plant.SIMULATION:
            paced = LiveHooks(sampler, channel.requests, lambda dt, start: WallClock(dt, start, spec.speed))
            outcome = _run_simulation(spec, p, paced, channel)
        else:
            outcome = _run_drives(spec, p, LiveHooks(sampler, channel.requests), channel)
        sampler.finish()
        channel.send(MessageKind.FINISHED, outcome, name=outcome)
    except ValidationError as err:
        channel.send(MessageKind.FAILED, str(err))
    except Exception as err:  # reported to the screen, with where it happened
        where = traceback.format_exception(err)[-2].strip().splitlines()[0] if err.__traceback__ else ""
        channel.send(MessageKind.FAILED, f"{type(err).__name__}: {err} ({where})")


def _refused(check: Any) -> str | None:
    """The line that refuses a plan whose check fails (None when it passes)."""
    if check.ok:
        return None
    failed = ", ".join(it.name for it in check.items if not it.ok)
    return f"refused: the plan fails its check ({failed}); nothing moved"


def _run_simulation(spec: LiveSpec, p: Prescription, hooks: LiveHooks, channel: Channel) -> str:
    """The simulated session, each trial recorded as it ends; returns the outcome."""
    from tractionlab.clinic.records import SessionOutcome, SessionRecorder, Store, exercise_of

    channel.send(MessageKind.STATUS, "checking the plan")
    refused = None if spec.checked else _refused(check_prescription(p))
    if refused:
        return refused
    with Store.open(spec.db) as store:
        start = store.starting_point(spec.patient, exercise_of(p))
        recorder = SessionRecorder.begin(store, spec.patient, p, start=start, text=spec.toml)
        channel.send(MessageKind.STATUS, f"session {recorder.session_id} started: {start.reason}")
        try:

            def store_trial(trial: Any, memory: Any) -> None:
                recorder.on_trial(trial, memory)

            record = run_session(p, memory=start.memory, on_trial=store_trial, live=hooks)
        except BaseException:
            recorder.close(SessionOutcome.INTERRUPTED)
            raise
        return str(recorder.finish(record))


def _run_drives(spec: LiveSpec, p: Prescription, hooks: LiveHooks, channel: Channel) -> str:
    """The session on the drives (on a virtual bus: the simulated drives, here), each trial recorded
    as it ends (between trials, while the device holds); returns the outcome."""
    from tractionlab.clinic.records import SessionOutcome, SessionRecorder, Store, exercise_of
    from tractionlab.device.runtime import plan_session

    channel.send(MessageKind.STATUS, "checking the plan")
    with Store.open(spec.db) as store:
        start = store.starting_point(spec.patient, exercise_of(p))
        plan = plan_session(p, memory=start.memory)
        refused = _refused(plan.check)
        if refused:
            return refused
        simulated = bool(spec.bus and spec.bus.startswith("virtual"))
        device = f"drives on {spec.bus}" + (" (the simulated device)" if simulated else "")
        recorder = SessionRecorder.begin(
            store, spec.patient, p, start=start, text=spec.toml, device=device, trials=plan.n_trials
        )
        channel.send(MessageKind.STATUS, f"connecting to the drives on {spec.bus}: {start.reason}")
        try:
            session = _on_bus(spec, plan, hooks, recorder.on_trial)
        except BaseException:
            recorder.close(SessionOutcome.INTERRUPTED)
            raise
        outcome = recorder.finish(session.record)
    return f"{outcome} (session {recorder.session_id})"


def _on_bus(spec: LiveSpec, plan: Any, hooks: LiveHooks, on_trial: Any = None) -> Any:
    """Connect the master (and, on a virtual bus, the simulated device), run (``on_trial``: after
    each trial, :func:`~tractionlab.device.runtime.run_device_session`'s), shut the drives down."""
    from tractionlab.device.config import default_drives
    from tractionlab.device.master import BusInterface, BusSpec, DriveMaster
    from tractionlab.device.runtime import RuntimeSettings, run_device_session
    from tractionlab.device.simdrive import SimulatedRig

    p, drives = plan.prescription, default_drives()
    bus = BusSpec.parse(spec.bus or "", field="bus")
    net = bus.network()
    rig = rig_net = None
    if bus.interface is BusInterface.VIRTUAL:
        options: dict[str, Any] = {"sync_loss_cycles": 400} if spec.lock_step else {}
        rig = SimulatedRig.for_prescription(p, drives, **options)
        rig_net = bus.network()
        rig.start(rig_net)
    master = DriveMaster(net, p.robot, drives, period=p.session.dt)
    settings = RuntimeSettings(deadlines=not spec.lock_step, realtime=not spec.lock_step)
    try:
        master.connect()
        threads = rig.threads() if rig is not None else []
        return run_device_session(plan, master, settings=settings, simulated=rig is not None, threads=threads,
                                  live=hooks, on_trial=on_trial)  # fmt: skip
    finally:
        with contextlib.suppress(Exception):
            master.take_over()
            master.disable()
        master.close()
        net.disconnect()
        if rig is not None and rig_net is not None:
            rig.stop()
            rig_net.disconnect()


def _child(spec: LiveSpec, channel: Channel) -> None:
    """A spawned process's target: the loop, and the queue's feeder never waited for at exit."""
    channel.messages.cancel_join_thread()  # the screen may be gone: exiting must not wait for a reader
    run_live(spec, channel)


class LiveSession:
    """The screen's side of a live session (see the module docstring).

    Parameters
    ----------
    spec : LiveSpec
        What runs.
    window : float
        Seconds of samples kept for the live plots.
    """

    def __init__(self, spec: LiveSpec, *, window: float = 10.0) -> None:
        self.spec = spec
        self.prescription = spec.prescription()  # refused here, before anything starts, if it does not parse
        process = spec.plant is Plant.DRIVES
        self.channel = Channel.create(heartbeat_timeout=spec.heartbeat_timeout, shared=process)
        self.window = v.positive("window", window)
        self.rows = np.empty((0, len(COLUMNS)))
        self.messages: list[LiveMessage] = []
        self.started = time.time()
        self.outcome: LiveMessage | None = None
        self._seen = 0
        if process:
            self.worker: Any = _CTX.Process(target=_child, args=(spec, self.channel), name="tractionlab-live")
        else:
            self.worker = threading.Thread(target=run_live, args=(spec, self.channel), name="tractionlab-live")
        self.worker.start()

    @property
    def running(self) -> bool:
        """True until the loop has reported its end."""
        return self.outcome is None

    def post(self, request: Request | str) -> float:
        """The operator's request (see :meth:`RequestBox.post`).

        Parameters
        ----------
        request : Request or str
            ``pause``, ``resume`` or ``stop``.

        Returns
        -------
        float
            The session time of the last sample before it, s.
        """
        return self.channel.requests.post(request)

    def beat(self) -> None:
        """The screen's heartbeat."""
        self.channel.requests.beat()

    def poll(self) -> list[LiveMessage]:
        """Take what the loop sent since the last poll.

        New rows go into :attr:`rows` (the last ``window`` seconds), new messages into
        :attr:`messages`; a loop that ended without an outcome becomes a ``failed`` one.

        Returns
        -------
        list of LiveMessage
            The new messages.
        """
        new, self._seen = self.channel.samples.read(self._seen)
        if new.shape[0]:
            rows = np.concatenate([self.rows, new])
            self.rows = rows[rows[:, _COL["t"]] >= rows[-1, _COL["t"]] - self.window]
        ended = not self.worker.is_alive()  # before draining: what it sent before it ended is in the queue
        fresh = self._drain(1.0 if ended and self.outcome is None else 0.0)
        for m in fresh:
            if m.kind in (MessageKind.FINISHED, MessageKind.FAILED):
                self.outcome = m
        if self.outcome is None and ended:
            self.outcome = LiveMessage(MessageKind.FAILED, "the session's loop ended without a word")
        self.messages += fresh
        return fresh

    def _drain(self, wait: float) -> list[LiveMessage]:
        """The messages in the queue (waiting up to ``wait`` s for an outcome of a loop that ended)."""
        fresh: list[LiveMessage] = []
        deadline = time.monotonic() + wait
        while True:
            try:
                left = deadline - time.monotonic()
                m = self.channel.messages.get(timeout=left) if left > 0 else self.channel.messages.get_nowait()
            except (queue.Empty, OSError, EOFError, ValueError):
                return fresh
            fresh.append(m)
            if m.kind in (MessageKind.FINISHED, MessageKind.FAILED):
                deadline = 0.0

    def column(self, name: str) -> np.ndarray:
        """One column of :attr:`rows`.

        Parameters
        ----------
        name : str
            One of :data:`COLUMNS`.

        Returns
        -------
        numpy.ndarray
        """
        return self.rows[:, _COL[name]]

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the loop to end.

        Parameters
        ----------
        timeout : float, optional
            s (None: as long as it takes).

        Returns
        -------
        bool
            True when it has ended.
        """
        self.worker.join(timeout)
        return not self.worker.is_alive()
