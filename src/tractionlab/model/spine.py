"""The lumbar spine along the leg's axis: a Kelvin-Voigt spring-damper (see :mod:`tractionlab.sim.traction`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from tractionlab.core import validation as v

__all__ = ["SpineModel"]


@dataclass(frozen=True)
class SpineModel:
    """Lumbar spine, hip and soft tissue along the leg axis: a Kelvin-Voigt element.

    ``F_spine = stiffness * s + damping * s_dot``, driven through the leg's axial mass.

    Parameters
    ----------
    stiffness : float
        Axial stiffness of the whole chain (lumbar spine, hip capsule, soft tissue under the
        brace and the pelvic harness), N/m (> 0). Default 20 kN/m: about 15 mm of total
        elongation at 300 N (40 % of a 75 kg body weight), the order of magnitude that
        lumbar traction studies report for segmental separation (a few mm over the lumbar
        segments) plus the soft tissue and harness slack in series. A plausible value, not a
        measured one: a parameter to vary.
    damping : float
        Axial damping, N s/m (> 0). Default 1 kN s/m: about critical damping with a 14 kg leg.
        Creep (the slow elongation over minutes of sustained traction) is not modelled.
    """

    stiffness: float = 2.0e4
    damping: float = 1.0e3

    def __post_init__(self) -> None:
        object.__setattr__(self, "stiffness", v.positive("spine.stiffness", self.stiffness))
        object.__setattr__(self, "damping", v.positive("spine.damping", self.damping))

    def force(self, s: Any, s_dot: Any) -> np.ndarray:
        """Spine traction ``k s + c s_dot``, N (positive: the spine is pulled)."""
        return self.stiffness * np.asarray(s, dtype=float) + self.damping * np.asarray(s_dot, dtype=float)

    def discrete(self, mass: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold model of ``m s_ddot = w - k s - c s_dot``: ``z+ = Ad z + Bd w``.

        ``z = (s, s_dot)``; returns ``(Ad (2, 2), Bd (2,))``.
        """
        m = v.positive("leg.mass", mass)
        dt = v.positive("dt", dt)
        a = np.array([[0.0, 1.0], [-self.stiffness / m, -self.damping / m]])
        aug = np.zeros((3, 3))
        aug[:2, :2] = a
        aug[1, 2] = 1.0 / m
        e = expm(aug * dt)
        return e[:2, :2], e[:2, 2]
