"""The device's cable actuators and load cell (see :mod:`tractionlab.sim.traction`).

Both are blocks of the simulated loop (protocol :mod:`tractionlab.core.blocks`): the
:class:`LoadCell` itself (its state is the noise of a trial, drawn beforehand), and the
actuators through :meth:`Actuators.discretize` (:class:`DiscreteActuators`, state the tensions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.validation import ValidationError

__all__ = ["Actuators", "DiscreteActuators", "LoadCell"]


def _gains(gain: Any) -> tuple[float, float]:
    """Two actuator gains > 0 (``actuators.gain[i]`` names the one refused)."""
    g = v.vector("actuators.gain", gain, 2)
    for i, x in enumerate(g):
        if x <= 0.0:
            raise ValidationError(f"actuators.gain[{i}]", x, "a gain > 0")
    return (g[0], g[1])


@dataclass(frozen=True)
class Actuators:
    """Cable actuators: tension follows the command through a lag and a gain error.

    ``tau(k) = a tau(k-1) + (1 - a) clip(gain * tau_cmd(k), 0, ∞)``, ``a = exp(-dt / time_constant)``
    (a discrete first-order lag; the tension of sample ``k`` is held over that sample).

    Parameters
    ----------
    time_constant : float
        Tension time constant, s (>= 0; 0 means the tension follows at once). Default 10 ms.
    gain : tuple of 2 floats
        Actual over commanded tension of each cable (> 0). Default (0.97, 1.03): a few percent
        of torque-constant and pulley-friction error, unknown to the controller.
    """

    time_constant: float = 0.01
    gain: tuple[float, float] = (0.97, 1.03)

    def __post_init__(self) -> None:
        object.__setattr__(self, "time_constant", v.nonnegative("actuators.time_constant", self.time_constant))
        object.__setattr__(self, "gain", _gains(self.gain))

    def pole(self, dt: float) -> float:
        """``a = exp(-dt / time_constant)`` (0 for an instantaneous actuator).

        Parameters
        ----------
        dt : float
            The sample period, s.

        Returns
        -------
        float
            ``a`` in [0, 1).
        """
        return 0.0 if self.time_constant == 0.0 else math.exp(-dt / self.time_constant)

    def discretize(self, dt: float) -> DiscreteActuators:
        """The block of these actuators sampled at ``dt`` (s).

        Parameters
        ----------
        dt : float
            The sample period, s (> 0).

        Returns
        -------
        DiscreteActuators
            The block.
        """
        return DiscreteActuators(self.pole(v.positive("dt", dt)), self.gain)


@dataclass(frozen=True)
class DiscreteActuators:
    """The actuators as a block: ``tau(k) = a tau(k-1) + (1 - a) max(gain * tau_cmd(k), 0)``.

    State: the tensions ``tau`` in the cables, N, ``(2,)``. Input: a command with ``tensions``
    (``tau_cmd``, N). Output: the new tensions, held over the period. Build it with
    :meth:`Actuators.discretize`.

    Parameters
    ----------
    pole : float
        ``a``, in [0, 1).
    gain : tuple of 2 floats
        Actual over commanded tension (> 0).
    """

    pole: float
    gain: tuple[float, float]
    _gain: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = v.real("actuators.pole", self.pole)
        if not 0.0 <= a < 1.0:
            raise ValidationError("actuators.pole", a, "a discrete pole in [0, 1)")
        object.__setattr__(self, "pole", a)
        object.__setattr__(self, "gain", _gains(self.gain))
        gain = np.array(self.gain)
        gain.flags.writeable = False
        object.__setattr__(self, "_gain", gain)

    def init_state(self, command: Any) -> np.ndarray:
        """The steady tensions under a command held for long, ``max(gain * command, 0)``, N.

        Parameters
        ----------
        command : array_like
            The commanded tensions, N, ``(2,)``.

        Returns
        -------
        numpy.ndarray
            The tensions, N, ``(2,)``.
        """
        return np.clip(self._gain * np.asarray(command, dtype=float), 0.0, None)

    def step(self, state: np.ndarray, tick: Tick, command: Any) -> tuple[np.ndarray, np.ndarray]:
        """The tensions over this period under ``command.tensions``.

        Parameters
        ----------
        state : numpy.ndarray
            The tensions in the cables, N, ``(2,)``.
        tick : Tick
            The sample (its index ``k``).
        command : Any
            The command: its ``tensions`` (N, ``(2,)``).

        Returns
        -------
        numpy.ndarray
            The tensions over this period, N, ``(2,)``.
        numpy.ndarray
            The same, the next state.
        """
        a = self.pole
        tau = a * state + (1.0 - a) * np.maximum(self._gain * command.tensions, 0.0)
        return tau, tau


@dataclass(frozen=True)
class LoadCell:
    """The load cell in series with the ankle brace: ``F_meas = F_c + bias + noise``.

    Parameters
    ----------
    noise : float
        Bound of the uniform measurement noise, N (>= 0), fresh every sample and trial.
        Default 3 N: a 1 kN cell at 0.1 % of full scale plus electrical noise.
    bias : float
        Constant offset (a calibration error), N. The loop cannot see it: it shifts the spine
        traction by ``-bias``.
    """

    noise: float = 3.0
    bias: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise", v.nonnegative("load_cell.noise", self.noise))
        object.__setattr__(self, "bias", v.real("load_cell.bias", self.bias))

    def init_state(self, rng: np.random.Generator, n_steps: int) -> np.ndarray:
        """The noise of one trial, ``U(-noise, noise)`` at ``k = 0 .. n_steps - 1`` (one draw of ``rng``).

        Parameters
        ----------
        rng : numpy.random.Generator
            The trial's generator (one draw).
        n_steps : int
            The samples of the trial, ``N``.

        Returns
        -------
        numpy.ndarray
            The noise, N, ``(n_steps,)``, read-only.
        """
        table = rng.uniform(-self.noise, self.noise, size=v.integer("n_steps", n_steps, minimum=0))
        table.flags.writeable = False
        return table

    def step(self, state: np.ndarray, tick: Tick, traction: float) -> tuple[float, np.ndarray]:
        """The reading ``F_c + bias + noise(k)`` of the true traction ``F_c`` (N); NaN past the noise table.

        Parameters
        ----------
        state : numpy.ndarray
            The trial's noise table, N.
        tick : Tick
            The sample (its index ``k``).
        traction : float
            The true cable traction ``F_c``, N.

        Returns
        -------
        float
            The reading, N (NaN past the table).
        numpy.ndarray
            ``state``, unchanged.
        """
        if tick.k >= state.shape[0]:
            return math.nan, state
        return traction + self.bias + state[tick.k], state
