"""The lumbar spine along the leg's axis: a Kelvin-Voigt spring-damper (see :mod:`tractionlab.sim.traction`).

:class:`SpineModel` holds the parameters; :meth:`SpineModel.discretize` gives the block that a
simulation steps (:class:`DiscreteSpine`, protocol :mod:`tractionlab.core.blocks`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from tractionlab.core import validation as v
from tractionlab.core.blocks import Tick
from tractionlab.core.validation import ValidationError

__all__ = ["DiscreteSpine", "SpineModel"]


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
        """Spine traction ``k s + c s_dot``, N (positive: the spine is pulled).

        Parameters
        ----------
        s : array_like
            Stretch of the spine, m.
        s_dot : array_like
            Its rate, m/s.

        Returns
        -------
        numpy.ndarray
            The traction, N, of the broadcast shape.
        """
        return self.stiffness * np.asarray(s, dtype=float) + self.damping * np.asarray(s_dot, dtype=float)

    def discrete(self, mass: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold model of ``m s_ddot = w - k s - c s_dot``: ``z+ = Ad z + Bd w``.

        ``z = (s, s_dot)``; returns ``(Ad (2, 2), Bd (2,))``.

        Parameters
        ----------
        mass : float
            The mass the spine is loaded through (the leg's), kg (> 0).
        dt : float
            The sample period, s (> 0).

        Returns
        -------
        Ad : numpy.ndarray
            ``(2, 2)``.
        Bd : numpy.ndarray
            ``(2,)``, (m, m/s) per N.
        """
        m = v.positive("leg.mass", mass)
        dt = v.positive("dt", dt)
        a = np.array([[0.0, 1.0], [-self.stiffness / m, -self.damping / m]])
        aug = np.zeros((3, 3))
        aug[:2, :2] = a
        aug[1, 2] = 1.0 / m
        e = expm(aug * dt)
        return e[:2, :2], e[:2, 2]

    def discretize(self, mass: float, dt: float) -> DiscreteSpine:
        """The block of this spine loaded through the leg's axial ``mass`` (kg), sampled at ``dt`` (s).

        Parameters
        ----------
        mass : float
            The mass the spine is loaded through (the leg's), kg (> 0).
        dt : float
            The sample period, s (> 0).

        Returns
        -------
        DiscreteSpine
            The block.
        """
        ad, bd = self.discrete(mass, dt)
        return DiscreteSpine(self.stiffness, self.damping, ad, bd)


@dataclass(frozen=True, eq=False)
class DiscreteSpine:
    """The spine as a block: ``z(k+1) = Ad z(k) + Bd w(k)``, ``z = (s, s_dot)`` (m, m/s).

    The input ``w`` is the net axial load on the leg's mass, N (the cable traction less the
    leg's own axial load); the output of each period is the spine's traction at its start,
    ``F_spine = k s + c s_dot``, N. Build it with :meth:`SpineModel.discretize`.

    Parameters
    ----------
    stiffness, damping : float
        ``k`` (N/m) and ``c`` (N s/m).
    ad, bd : numpy.ndarray
        The zero-order-hold model, ``(2, 2)`` and ``(2,)``.
    """

    stiffness: float
    damping: float
    ad: np.ndarray
    bd: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "stiffness", v.positive("spine.stiffness", self.stiffness))
        object.__setattr__(self, "damping", v.positive("spine.damping", self.damping))
        for name, shape in (("ad", (2, 2)), ("bd", (2,))):
            arr = v.finite_array(f"spine.{name}", getattr(self, name))
            if arr.shape != shape:
                raise ValidationError(f"spine.{name}", arr, f"an array of shape {shape}")
            arr = arr.view()  # a read-only view with the caller's strides (the arithmetic stays the same)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    def init_state(self, force: float) -> np.ndarray:
        """At rest under the traction ``force`` (N): ``z = (force / k, 0)``.

        Parameters
        ----------
        force : float
            The steady traction, N.

        Returns
        -------
        numpy.ndarray
            ``z = (s, s_dot)``, m and m/s.
        """
        return np.array([force / self.stiffness, 0.0])

    def step(self, state: np.ndarray, tick: Tick, load: float) -> tuple[float, np.ndarray]:
        """The traction ``k s + c s_dot`` now (N), and the state after the period under ``load``.

        Parameters
        ----------
        state : numpy.ndarray
            ``z = (s, s_dot)``, m and m/s.
        tick : Tick
            The sample (its index ``k``).
        load : float
            The net axial load on the leg's mass over the period, N.

        Returns
        -------
        float
            The spine's traction at the start of the period, N.
        numpy.ndarray
            ``z`` after the period.
        """
        return self.stiffness * state[0] + self.damping * state[1], self.ad @ state + self.bd * load
