"""The population of a sweep: its patients' factors drawn (seeded) or laid on a grid, and their legs.

A random population is drawn from ``numpy.random.default_rng(population.seed)`` one factor after
the other in the order of :data:`tractionlab.sweep.spec.FACTORS` (sex, body mass, height, spine
stiffness, disturbance level), ``size`` values each: patient ``i`` is the same whatever the
chunking or the number of workers. A truncated normal is drawn by the inverse of its
distribution function (one uniform per patient). A grid is the product of the listed values, the
last factor varying fastest. The leg of each patient comes from de Leva's tables
(:class:`tractionlab.Patient`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr, ndtri

from tractionlab.model.patient import Patient
from tractionlab.model.robot import Robot
from tractionlab.sweep.spec import FACTORS, Distribution, Factor, PopulationKind, PopulationSpec

__all__ = ["Population", "draw_population"]


@dataclass(frozen=True, eq=False)
class Population:
    """Patients ``first .. first + n - 1`` of a sweep, as columns ``(n,)``.

    Attributes
    ----------
    first : int
        Index of the first patient in the whole population.
    sex : numpy.ndarray
        ``"male"`` or ``"female"``.
    body_mass : numpy.ndarray
        kg.
    height : numpy.ndarray
        Stature, m.
    spine_stiffness : numpy.ndarray
        Axial stiffness of the spine chain, N/m (:class:`tractionlab.SpineModel`). Recorded with
        the results; the side-bending motion simulated by the sweep does not depend on it.
    disturbance_level : numpy.ndarray
        Factor on the torques of ``T_d`` (viscous, Coulomb, bias, periodic).
    """

    first: int
    sex: np.ndarray
    body_mass: np.ndarray
    height: np.ndarray
    spine_stiffness: np.ndarray
    disturbance_level: np.ndarray

    @property
    def size(self) -> int:
        """Number of patients."""
        return int(self.body_mass.shape[0])

    @property
    def index(self) -> np.ndarray:
        """Patient numbers in the whole population, ``(n,)``."""
        return np.arange(self.first, self.first + self.size, dtype=np.int64)

    def take(self, lo: int, hi: int) -> Population:
        """Take patients ``lo .. hi - 1`` of this population (indices relative to it).

        Parameters
        ----------
        lo, hi : int
            The first row and one past the last.

        Returns
        -------
        Population
            Those rows, numbered from ``first + lo``.
        """
        return Population(
            first=self.first + lo, sex=self.sex[lo:hi], body_mass=self.body_mass[lo:hi], height=self.height[lo:hi],
            spine_stiffness=self.spine_stiffness[lo:hi], disturbance_level=self.disturbance_level[lo:hi],
        )  # fmt: skip

    def patient(self, i: int) -> Patient:
        """The :class:`tractionlab.Patient` of row ``i``.

        Parameters
        ----------
        i : int
            The row.

        Returns
        -------
        Patient
            Its body mass (kg), height (m) and sex.
        """
        return Patient(body_mass=float(self.body_mass[i]), height=float(self.height[i]), sex=str(self.sex[i]))

    def robot(self, i: int) -> Robot:
        """The paper's robot fitted to the patient of row ``i`` (:meth:`tractionlab.Patient.robot`).

        Parameters
        ----------
        i : int
            The row.

        Returns
        -------
        Robot
            The robot with that patient's leg.
        """
        return self.patient(i).robot()


def _draw(factor: Factor, size: int, rng: np.random.Generator) -> np.ndarray:
    if factor.distribution is Distribution.VALUES:
        values = np.asarray(factor.values)
        p = None if factor.weights is None else np.asarray(factor.weights)
        return values[rng.choice(len(values), size=size, p=p)]
    if factor.distribution is Distribution.UNIFORM:
        return rng.uniform(factor.low, factor.high, size=size)
    a = ndtr((factor.low - factor.mean) / factor.std)
    b = ndtr((factor.high - factor.mean) / factor.std)
    x = factor.mean + factor.std * ndtri(rng.uniform(a, b, size=size))
    return np.clip(x, factor.low, factor.high)  # rounding at the tails only


def draw_population(spec: PopulationSpec) -> Population:
    """The whole population of ``spec`` (random: seeded draws; grid: every combination).

    Parameters
    ----------
    spec : PopulationSpec
        The ``[population]`` of a sweep.

    Returns
    -------
    Population
        One row per patient.
    """
    names = [name for name in FACTORS if name in spec.factors]
    if spec.kind is PopulationKind.RANDOM:
        rng = np.random.default_rng(spec.seed)
        cols = {name: _draw(spec.factors[name], spec.size, rng) for name in names}
    else:
        combos = list(itertools.product(*(spec.factors[name].values for name in names)))
        cols = {name: np.array([c[j] for c in combos]) for j, name in enumerate(names)}
    floats = {name: np.asarray(cols[name], dtype=float) for name in names if name != "sex"}
    if "bmi" in floats:
        # within [20, 300] kg by the file's check; the clip only absorbs rounding at the ends
        floats["body_mass"] = np.clip(floats.pop("bmi") * floats["height"] ** 2, *FACTORS["body_mass"][:2])
    return Population(first=0, sex=np.asarray(cols["sex"], dtype=str), **floats)
