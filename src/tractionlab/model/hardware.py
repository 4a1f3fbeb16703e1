"""The device's cable actuators and load cell (see :mod:`tractionlab.sim.traction`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError

__all__ = ["Actuators", "LoadCell"]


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
        g = v.vector("actuators.gain", self.gain, 2)
        for i, x in enumerate(g):
            if x <= 0.0:
                raise ValidationError(f"actuators.gain[{i}]", x, "a gain > 0")
        object.__setattr__(self, "gain", g)

    def pole(self, dt: float) -> float:
        """``a = exp(-dt / time_constant)`` (0 for an instantaneous actuator)."""
        return 0.0 if self.time_constant == 0.0 else math.exp(-dt / self.time_constant)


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
