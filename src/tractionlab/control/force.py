"""The traction-force controller: feedforward through the tension distribution plus PI feedback.

See :mod:`tractionlab.sim.traction` for the loop it runs in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tractionlab.core import validation as v

__all__ = ["ForceController"]


@dataclass(frozen=True)
class ForceController:
    """Traction-force controller: feedforward through the tension distribution plus PI feedback.

    Demanded cable traction ``F_c,cmd(k) = F_set(t_k + preview) + load_hat + clip(kp e + I,
    +-feedback_limit)`` with ``e = filt(F_set) - (filt(F_meas) - load_hat)``: the load-cell
    signal and the set force pass through the same first-order low-pass filter, so the
    filter's lag is not mistaken for an error; ``load_hat`` is the modelled
    :func:`leg_axial_load` at the measured pose. The feedforward looks ``preview`` seconds
    ahead in the prescribed profile to make up for the actuator lag and the one-sample delay.
    ``I`` integrates ``ki e`` except while the tension limits cap the traction in the
    direction of ``e`` (no wind-up), and stays inside ``+-feedback_limit``.

    Parameters
    ----------
    kp : float
        Proportional gain (N/N, >= 0).
    ki : float
        Integral gain, 1/s (>= 0).
    cutoff : float
        Low-pass cutoff of the load-cell signal, Hz (> 0).
    feedback_limit : float
        Bound of the feedback correction, N (> 0): the loop's authority over the feedforward.
    preview : float
        How far ahead the feedforward reads the profile, s (>= 0); about the actuator time
        constant plus one sample.
    """

    kp: float = 0.3
    ki: float = 6.0
    cutoff: float = 8.0
    feedback_limit: float = 60.0
    preview: float = 0.015

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", v.nonnegative("force.kp", self.kp))
        object.__setattr__(self, "ki", v.nonnegative("force.ki", self.ki))
        object.__setattr__(self, "cutoff", v.positive("force.cutoff", self.cutoff))
        object.__setattr__(self, "feedback_limit", v.positive("force.feedback_limit", self.feedback_limit))
        object.__setattr__(self, "preview", v.nonnegative("force.preview", self.preview))

    def filter_pole(self, dt: float) -> float:
        """Discrete pole of the load-cell filter, ``exp(-2 pi cutoff dt)``."""
        return math.exp(-2.0 * math.pi * self.cutoff * dt)
