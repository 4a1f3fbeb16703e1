"""The closed-loop engine: the loop composed once, from blocks with explicit state.

Every simulation in tractionlab is this engine with different blocks (:mod:`tractionlab.core.blocks`
for the protocol). One sample period ``k``, in this order::

    measurement = sensors(plant state)                          what the sensors read
    control     = controller(measurement, enabled)              the motion controller (CILC, eq. 17-18)
    command     = command(measurement, control, enabled, last actuation)
                                                                force control and tension distribution
    applied     = supervisor(measurement, command)              the safety checks; what may reach the actuators
    ------------------------------------------------------------ control() above, advance() below
    actuation   = actuators(applied)                            what the actuators do with it
    plant state = plant(actuation)                              one period of the plant

``enabled`` is False while the supervisor holds the device (a protective stop): the controllers
then compute no command. A stage left out passes its input on (no command stage: the controller's
output is the command; no supervisor: the command is applied; no actuators: the applied command
acts on the plant).

========================  =====================  =========================  ===================
stage                     :func:`run_trials`     :func:`simulate_traction`  :func:`run_session`
========================  =====================  =========================  ===================
sensors                   ``C X + v``            pose noise, load cell      sensors with faults
controller                any ``Controller``     CILC                       CILC, held on a stop
command                   --                     force loop, distribution   demand, distribution
supervisor                --                     --                         ``Supervisor``
actuators                 --                     lag and gain error         ideal
plant                     any ``Plant`` + ``w``  true leg and spine         true leg (+ spasm)
========================  =====================  =========================  ===================

:meth:`Engine.control` and :meth:`Engine.advance` split the period where a real-time runtime
sends the command to the drives; :meth:`Engine.step` is both. :func:`run_horizon` runs one trial
(or any run) period by period against a :class:`~tractionlab.core.blocks.Clock` until its
:class:`Horizon` says stop, and shows every sample to an observer that records what it needs.
What happens around a trial (``start_trial``, the learning update, a supervisor's reset) belongs
to the caller.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

from tractionlab.control.safety import Mode
from tractionlab.core import validation as v
from tractionlab.core.blocks import Clock, Tick
from tractionlab.core.validation import ValidationError

__all__ = [
    "ActuatorStage",
    "CommandStage",
    "ControllerStage",
    "Decision",
    "Engine",
    "FixedHorizon",
    "Horizon",
    "HorizonEnd",
    "LoopState",
    "Observer",
    "Period",
    "PlantStage",
    "SensorStage",
    "SupervisedHorizon",
    "SupervisorStage",
    "run_horizon",
]


# ---------------------------------------------------------------------------------------------
# The roles: which inputs each stage's step receives
# ---------------------------------------------------------------------------------------------
@runtime_checkable
class SensorStage(Protocol):
    """Sensors: ``step(state, tick, plant_state) -> (measurement, state)``."""

    def step(self, state: Any, tick: Tick, plant: Any) -> tuple[Any, Any]:
        """Read the plant.

        Parameters
        ----------
        state : Any
            The block's own state (from its ``init_state``).
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.
        plant : Any
            The plant's state (what the sensors read).

        Returns
        -------
        tuple
            The measurement and the sensors' next state.
        """
        ...


@runtime_checkable
class ControllerStage(Protocol):
    """Motion controller: ``step(state, tick, measurement, enabled) -> (control, state)``."""

    def step(self, state: Any, tick: Tick, measurement: Any, enabled: bool) -> tuple[Any, Any]:
        """The control output of this sample.

        Parameters
        ----------
        state : Any
            The block's own state (from its ``init_state``).
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.
        measurement : Any
            What the sensors read at this sample.
        enabled : bool
            False while a supervisor holds the device: the controller then commands nothing.

        Returns
        -------
        tuple
            The control output and the controller's next state.
        """
        ...


@runtime_checkable
class CommandStage(Protocol):
    """From the controller's output to the actuators' command (force control, tension distribution)."""

    def step(
        self, state: Any, tick: Tick, measurement: Any, control: Any, enabled: bool, actuation: Any
    ) -> tuple[Any, Any]:
        """``actuation`` is what the actuators did in the last period.

        Parameters
        ----------
        state : Any
            The block's own state (from its ``init_state``).
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.
        measurement : Any
            What the sensors read at this sample.
        control : Any
            The controller's output at this sample.
        enabled : bool
            False while a supervisor holds the device.
        actuation : Any
            What the actuators did in the last period.

        Returns
        -------
        tuple
            The command and the stage's next state.
        """
        ...


@runtime_checkable
class SupervisorStage(Protocol):
    """The safety supervisor: checks every sample and gives what may reach the actuators."""

    def enabled(self, state: Any) -> bool:
        """False while the supervisor holds the device (the controllers command nothing).

        Parameters
        ----------
        state : Any
            The supervisor's state.

        Returns
        -------
        bool
            True when the controllers may command.
        """
        ...

    def step(self, state: Any, tick: Tick, measurement: Any, command: Any) -> tuple[Any, Any]:
        """What the actuators get.

        Parameters
        ----------
        state : Any
            The block's own state (from its ``init_state``).
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.
        measurement : Any
            What the sensors read at this sample.
        command : Any
            The command stage's (or the controller's) command.

        Returns
        -------
        tuple
            What may reach the actuators and the supervisor's next state.
        """
        ...


@runtime_checkable
class ActuatorStage(Protocol):
    """Actuators: ``step(state, tick, applied) -> (actuation, state)``."""

    def step(self, state: Any, tick: Tick, applied: Any) -> tuple[Any, Any]:
        """What the actuators do over this period.

        Parameters
        ----------
        state : Any
            The block's own state (from its ``init_state``).
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.
        applied : Any
            What the supervisor let through (or the command, without one).

        Returns
        -------
        tuple
            The actuation over this period and the actuators' next state.
        """
        ...


@runtime_checkable
class PlantStage(Protocol):
    """The plant: ``step(state, tick, actuation) -> (output, state)``; the sensors read its state."""

    def step(self, state: Any, tick: Tick, actuation: Any) -> tuple[Any, Any]:
        """One period.

        Parameters
        ----------
        state : Any
            The block's own state (from its ``init_state``).
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.
        actuation : Any
            What the actuators do over this period.

        Returns
        -------
        tuple
            The plant's output and its next state.
        """
        ...


# ---------------------------------------------------------------------------------------------
# State and signals
# ---------------------------------------------------------------------------------------------
class LoopState(NamedTuple):
    """The state of the whole loop: one state per stage, and the last actuation.

    Attributes
    ----------
    sensors, controller, command, supervisor, actuators, plant : Any
        Each stage's state (None for a stage that is left out or has none).
    actuation : Any
        What the actuators did in the last period (the command stage may hold it at the end of
        a horizon); before the first period, what the caller says (e.g. the pre-trial tensions).
    """

    sensors: Any
    controller: Any
    command: Any
    supervisor: Any
    actuators: Any
    plant: Any
    actuation: Any = None


class Decision(NamedTuple):
    """The first half of a period (:meth:`Engine.control`): what was read and decided."""

    measurement: Any
    control: Any
    command: Any
    applied: Any


class Period(NamedTuple):
    """The second half of a period (:meth:`Engine.advance`): what the actuators and the plant did."""

    actuation: Any
    plant: Any


#: Builds a NamedTuple from a tuple of all its fields without the generated ``__new__`` (a Python
#: function): the engine makes a few of these every sample, and that call was a third of its cost.
_new = tuple.__new__


# ---------------------------------------------------------------------------------------------
# The engine
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Engine:
    """The closed loop of the module docstring, composed from its stages.

    The engine holds only its blocks; the loop's state is a :class:`LoopState` that
    :meth:`control`, :meth:`advance` and :meth:`step` take and return.

    Parameters
    ----------
    sensors : SensorStage
        What reads the plant's state.
    controller : ControllerStage
        The motion controller (e.g. :class:`~tractionlab.sim.blocks.LearningBlock`).
    plant : PlantStage
        The simulated plant (or, in a runtime, the drives).
    command, supervisor, actuators : optional
        Left out (None), a stage passes its input on.
    """

    sensors: SensorStage
    controller: ControllerStage
    plant: PlantStage
    command: CommandStage | None = None
    supervisor: SupervisorStage | None = None
    actuators: ActuatorStage | None = None

    def __post_init__(self) -> None:
        roles: tuple[tuple[str, type, bool], ...] = (
            ("sensors", SensorStage, False), ("controller", ControllerStage, False), ("plant", PlantStage, False),
            ("command", CommandStage, True), ("supervisor", SupervisorStage, True), ("actuators", ActuatorStage, True),
        )  # fmt: skip
        for name, role, optional in roles:
            block = getattr(self, name)
            if not (isinstance(block, role) or (optional and block is None)):
                what = "None or a block" if optional else "a block"
                raise ValidationError(f"engine.{name}", block, f"{what} for the role {role.__name__}: {role.__doc__}")

    def state(
        self,
        *,
        sensors: Any = None,
        controller: Any = None,
        plant: Any = None,
        command: Any = None,
        supervisor: Any = None,
        actuators: Any = None,
        actuation: Any = None,
    ) -> LoopState:
        """The loop's state from each stage's state (built with that block's ``init_state``).

        Parameters
        ----------
        sensors, controller, plant, command, supervisor, actuators : Any
            Each stage's state (None for a stage left out or without state).
        actuation : Any
            The actuation before the first period (e.g. the pre-trial tensions).

        Returns
        -------
        LoopState
            The loop's state.
        """
        return LoopState(sensors, controller, command, supervisor, actuators, plant, actuation)

    def enabled(self, state: LoopState) -> bool:
        """True unless a supervisor holds the device.

        Parameters
        ----------
        state : LoopState
            The loop's state.

        Returns
        -------
        bool
            False while the supervisor holds the device.
        """
        return True if self.supervisor is None else self.supervisor.enabled(state.supervisor)

    def control(self, state: LoopState, tick: Tick) -> tuple[Decision, LoopState]:
        """Sensors, controller, command, supervisor: what reaches the actuators at ``tick``.

        Parameters
        ----------
        state : LoopState
            The loop's state before the sample.
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.

        Returns
        -------
        Decision
            What was read, controlled, commanded and applied at ``tick``.
        LoopState
            The state after the decision (actuators and plant not yet advanced).
        """
        measurement, s_sensors = self.sensors.step(state.sensors, tick, state.plant)
        enabled = self.enabled(state)
        control, s_controller = self.controller.step(state.controller, tick, measurement, enabled)
        if self.command is None:
            command, s_command = control, state.command
        else:
            command, s_command = self.command.step(state.command, tick, measurement, control, enabled, state.actuation)
        if self.supervisor is None:
            applied, s_supervisor = command, state.supervisor
        else:
            applied, s_supervisor = self.supervisor.step(state.supervisor, tick, measurement, command)
        after = _new(
            LoopState, (s_sensors, s_controller, s_command, s_supervisor, state.actuators, state.plant, state.actuation)
        )
        return _new(Decision, (measurement, control, command, applied)), after

    def advance(self, state: LoopState, tick: Tick, decision: Decision) -> tuple[Period, LoopState]:
        """Run the actuators and the plant over the period of ``tick``, from what :meth:`control` decided.

        Parameters
        ----------
        state : LoopState
            The state after :meth:`control`.
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.
        decision : Decision
            What :meth:`control` decided at ``tick``.

        Returns
        -------
        Period
            What the actuators and the plant did over the period.
        LoopState
            The state at the next sample.
        """
        if self.actuators is None:
            actuation, s_actuators = decision.applied, state.actuators
        else:
            actuation, s_actuators = self.actuators.step(state.actuators, tick, decision.applied)
        output, s_plant = self.plant.step(state.plant, tick, actuation)
        after = _new(
            LoopState,
            (state.sensors, state.controller, state.command, state.supervisor, s_actuators, s_plant, actuation),
        )
        return _new(Period, (actuation, output)), after

    def step(self, state: LoopState, tick: Tick) -> tuple[Decision, Period, LoopState]:
        """One whole period: :meth:`control`, then :meth:`advance`.

        Parameters
        ----------
        state : LoopState
            The loop's state before the sample.
        tick : Tick
            The sample: its index ``k``, its time ``t`` (s) and the clock's ``now``.

        Returns
        -------
        Decision
            The first half of the period.
        Period
            The second half.
        LoopState
            The state at the next sample.
        """
        decision, state = self.control(state, tick)
        period, state = self.advance(state, tick, decision)
        return decision, period, state


# ---------------------------------------------------------------------------------------------
# Running a horizon
# ---------------------------------------------------------------------------------------------
@runtime_checkable
class Horizon(Protocol):
    """When a run goes on: before each sample, and between deciding and applying it."""

    def runs(self, k: int, state: LoopState) -> bool:
        """Whether sample ``k`` is read and decided at all.

        Parameters
        ----------
        k : int
            The sample index.
        state : LoopState
            The loop's state before it.

        Returns
        -------
        bool
            True when sample ``k`` is read and decided.
        """
        ...

    def applies(self, k: int, before: LoopState, after: LoopState) -> bool:
        """Whether the period of sample ``k`` is run once it is decided (False ends the run).

        Parameters
        ----------
        k : int
            The sample index.
        before : LoopState
            The loop's state before the sample.
        after : LoopState
            The state once it is decided.

        Returns
        -------
        bool
            True when its period runs; False ends the run.
        """
        ...


@dataclass(frozen=True)
class FixedHorizon:
    """``N`` periods, then the sample ``k = N`` is read and decided but not applied (it gives ``e(N)``).

    Parameters
    ----------
    n_steps : int
        ``N`` (>= 1).
    """

    n_steps: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_steps", v.integer("horizon.n_steps", self.n_steps, minimum=1))

    def runs(self, k: int, state: LoopState) -> bool:
        """``k <= N``.

        Parameters
        ----------
        k : int
            The sample index.
        state : LoopState
            The loop's state (not used).

        Returns
        -------
        bool
            ``k <= N``.
        """
        return k <= self.n_steps

    def applies(self, k: int, before: LoopState, after: LoopState) -> bool:
        """``k < N``.

        Parameters
        ----------
        k : int
            The sample index.
        before, after : LoopState
            The loop's states (not used).

        Returns
        -------
        bool
            ``k < N``.
        """
        return k < self.n_steps


@dataclass(frozen=True)
class SupervisedHorizon:
    """``N`` periods under a supervisor, and after a protective stop until its ramp-down has ended.

    The sample ``k = N`` (``e(N)``) goes through the supervisor's checks like every other: if it
    passes, the run ends there (no period is run after it); if the supervisor stops, the run goes
    on while the stop ramps down (mode ``stopping``), at most ``extra`` periods past the horizon,
    and ends when the ramp has ended (mode ``stopped``; a real device brakes the winches there).
    The loop's supervisor state must have ``mode`` and ``stopped``
    (:class:`~tractionlab.control.safety.SupervisorState`).

    Parameters
    ----------
    n_steps : int
        ``N`` (>= 1).
    extra : int
        The most periods run after the horizon (>= 1): the stop ramp's length in periods plus one.
    """

    n_steps: int
    extra: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_steps", v.integer("horizon.n_steps", self.n_steps, minimum=1))
        object.__setattr__(self, "extra", v.integer("horizon.extra", self.extra, minimum=1))

    def runs(self, k: int, state: LoopState) -> bool:
        """Inside the horizon, or while a stop ramps down; never once the ramp has ended.

        Parameters
        ----------
        k : int
            The sample index.
        state : LoopState
            The loop's state; its supervisor state has ``mode``.

        Returns
        -------
        bool
            True inside the horizon or while a stop ramps down, within ``N + extra`` samples.
        """
        mode = state.supervisor.mode
        return (k <= self.n_steps or mode == Mode.STOPPING) and mode != Mode.STOPPED and k < self.n_steps + self.extra

    def applies(self, k: int, before: LoopState, after: LoopState) -> bool:
        """Every period but the one after ``e(N)`` when ``e(N)`` passed the checks.

        Parameters
        ----------
        k : int
            The sample index.
        before, after : LoopState
            The loop's states before and after the decision (their supervisor states have ``stopped``).

        Returns
        -------
        bool
            False only at ``k = N`` when neither state is stopped.
        """
        return not (k == self.n_steps and not before.supervisor.stopped and not after.supervisor.stopped)


#: ``observe(tick, before, decision, period, after)``: ``period`` is None for a sample that was
#: decided but not applied (the run ends there); ``before`` and ``after`` are the loop's states.
Observer = Callable[[Tick, LoopState, Decision, Period | None, LoopState], None]


class HorizonEnd(NamedTuple):
    """How :func:`run_horizon` ended: the loop's state and the number of periods run."""

    state: LoopState
    periods: int


def run_horizon(engine: Engine, state: LoopState, clock: Clock, horizon: Horizon, observe: Observer) -> HorizonEnd:
    """Run ``engine`` from ``state`` period by period until ``horizon`` ends it.

    For ``k = 0, 1, ...`` while ``horizon.runs(k, state)``: :meth:`Engine.control` at
    ``clock.tick(k)``; if ``horizon.applies(k, before, after)``, :meth:`Engine.advance` too, else the
    run ends after this sample. Every sample is shown to ``observe`` (see :data:`Observer`).

    Parameters
    ----------
    engine : Engine
        The loop.
    state : LoopState
        Its state at ``k = 0``.
    clock : Clock
        Gives the tick of each sample (simulated or wall time).
    horizon : Horizon
        Says which samples run and apply.
    observe : Observer
        Called with every sample (see :data:`Observer`).

    Returns
    -------
    HorizonEnd
        The state after the last sample and the number of periods run.
    """
    runs, applies, tick_of, control, advance = horizon.runs, horizon.applies, clock.tick, engine.control, engine.advance
    k = 0
    while runs(k, state):
        tick = tick_of(k)
        decision, after = control(state, tick)
        if not applies(k, state, after):
            observe(tick, state, decision, None, after)
            return HorizonEnd(after, k)
        period, after = advance(after, tick, decision)
        observe(tick, state, decision, period, after)
        state = after
        k += 1
    return HorizonEnd(state, k)
