"""Blocks with explicit state: the protocol every stateful part of a closed loop follows.

A block holds only parameters: a frozen dataclass, validated when it is built. Everything that
changes while it runs lives in an explicit state value that the caller passes in and gets
back::

    state = block.init_state(...)                        # the block's own arguments
    output, state = block.step(state, tick, *inputs)     # one sample period

``step`` is pure: it neither mutates its state nor its inputs (a state is a frozen value, a
tuple, or a small array the block never writes to once it has returned it), so calling it twice
with the same arguments gives the same result, a state can be kept, inspected and restored, and
two runs never share one by accident. Randomness is part of the state as drawn tables (the
sensor noise of a whole trial, for example), never as a generator that changes underneath.

The ``tick`` says which sample is being computed: its index ``k``, the time ``t = k dt`` since
the start of the run (the trial, in the simulations) and the clock time ``now``. A
:class:`SimulatedClock` makes ticks without waiting; a real-time runtime supplies a clock whose
``tick`` returns when the period starts (its ``now`` read from the wall clock). The blocks do not
know which clock drives them.

:mod:`tractionlab.sim.engine` composes blocks into the closed loop, once for every simulation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

from tractionlab.core import validation as v

__all__ = ["Block", "Clock", "SimulatedClock", "Tick"]

#: Builds a NamedTuple from a tuple of all its fields, without its generated ``__new__`` (for the
#: values made every sample).
_new = tuple.__new__


class Tick(NamedTuple):
    """One sample period as a block sees it.

    Attributes
    ----------
    k : int
        Sample index (0 at the start of the run or trial).
    t : float
        ``k dt``, s: the time since the start of the run or trial.
    now : float
        Clock time, s (for a simulated session: the session time ``start + t``).
    """

    k: int
    t: float
    now: float


@runtime_checkable
class Block(Protocol):
    """A stateful part of a closed loop (see the module docstring).

    Each block documents the arguments of its ``init_state`` and the inputs of its ``step``;
    :mod:`tractionlab.sim.engine` names the roles (sensors, controller, command, supervisor,
    actuators, plant) and what each receives.
    """

    def init_state(self, *args: Any, **kwargs: Any) -> Any:
        """The state at the start of a run or trial.

        Parameters
        ----------
        *args, **kwargs : Any
            The block's own arguments (each block documents them).

        Returns
        -------
        Any
            The block's state.
        """
        ...

    def step(self, *args: Any, **kwargs: Any) -> tuple[Any, Any]:
        """``step(state, tick, *inputs) -> (output, state)``, pure.

        Parameters
        ----------
        *args, **kwargs : Any
            The state, the :class:`Tick` and the block's inputs, in that order.

        Returns
        -------
        tuple
            The block's output and its next state.
        """
        ...


@runtime_checkable
class Clock(Protocol):
    """What drives the loop: the tick of sample ``k`` (a wall clock returns it when the period starts)."""

    def tick(self, k: int) -> Tick:
        """The tick of sample ``k``.

        Parameters
        ----------
        k : int
            Sample index (>= 0).

        Returns
        -------
        Tick
            The tick of sample ``k``.
        """
        ...


@dataclass(frozen=True)
class SimulatedClock:
    """A clock that never waits: sample ``k`` is at ``t = k dt``, ``now = start + t``.

    Parameters
    ----------
    dt : float
        Sample period, s (> 0).
    start : float
        Clock time of sample 0, s (e.g. the session time at which a trial starts).
    """

    dt: float
    start: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "dt", v.positive("clock.dt", self.dt))
        object.__setattr__(self, "start", v.real("clock.start", self.start))

    def tick(self, k: int) -> Tick:
        """``Tick(k, k dt, start + k dt)``.

        Parameters
        ----------
        k : int
            Sample index (>= 0).

        Returns
        -------
        Tick
            ``k``, ``t = k dt`` (s) and ``now = start + t`` (s).
        """
        t = k * self.dt
        return _new(Tick, (k, t, self.start + t))
