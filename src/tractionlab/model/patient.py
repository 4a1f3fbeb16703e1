"""Patient-specific legs from the de Leva (1996) anthropometric tables.

de Leva P. (1996), "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters",
J. Biomechanics 29(9):1223-1230, Table 4. Segment lengths are the table's mean lengths scaled
by the patient's stature over the table's reference stature (1741 mm male, 1735 mm female);
masses are fractions of body mass; centres of mass are fractions of segment length from the
proximal end; radii of gyration are fractions of segment length.

Modelling choices (documented, and parameters of :func:`leg_from_segments`):

* The two legs are combined into one segment on the leg axis, as in the paper (Fig. 3-4);
  their small lateral offset from the axis is neglected.
* Side bending is abduction of the supine legs, a rotation about the anteroposterior axis
  (perpendicular to the bed), so the thigh's and shank's radii of gyration are the table's
  "sagittal" ones. The supine foot points up, its heel-to-toe axis parallel to that axis, so the
  foot's is the table's "longitudinal" radius.
* The foot hangs from the ankle brace: its centre of mass is taken at the ankle (hip-to-ankle
  distance), with its own inertia about its centre of mass added.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.robot import PAPER_ANCHOR_1, PAPER_ANCHOR_2, Leg, Robot

__all__ = ["SEGMENTS", "Patient", "Segment", "Sex"]


class Sex(StrEnum):
    """Which of de Leva's tables a patient's legs come from."""

    MALE = "male"
    FEMALE = "female"


@dataclass(frozen=True)
class Segment:
    """One row of de Leva's Table 4 for one sex.

    Attributes
    ----------
    length : float
        Mean segment length of the reference population, m.
    mass_fraction : float
        Segment mass over body mass.
    com_fraction : float
        Centre of mass from the proximal end, over segment length.
    radius_fraction : float
        Radius of gyration about the side-bending axis, over segment length: the table's
        "sagittal" radius for thigh and shank, its "longitudinal" one for the (supine) foot.
    flexion_radius_fraction : float
        Radius of gyration about the mediolateral (flexion) axis, over segment length: the
        table's "transverse" radius (thigh, shank and foot).
    axial_radius_fraction : float
        Radius of gyration about the leg's axis (hip to ankle), over segment length: the table's
        "longitudinal" radius for thigh and shank, its "sagittal" one for the supine foot (whose
        heel-to-toe axis is perpendicular to the bed).

    The last two hardly matter for side bending; the three-dimensional leg of the MuJoCo plant
    (:func:`tractionlab.model.mujoco.leg_segments`) uses them.
    """

    length: float
    mass_fraction: float
    com_fraction: float
    radius_fraction: float
    flexion_radius_fraction: float
    axial_radius_fraction: float


#: de Leva (1996) Table 4: thigh (hip joint centre to knee joint centre), shank (knee joint
#: centre to lateral malleolus), foot (heel to toe tip), and the reference stature, m. The one
#: place de Leva's numbers are written (the patient's leg and the MuJoCo plant's chain read them).
SEGMENTS: dict[str, dict[str, Segment | float]] = {
    "male": {
        "stature": 1.741,
        "thigh": Segment(0.4222, 0.1416, 0.4095, 0.329, 0.329, 0.149),
        "shank": Segment(0.4340, 0.0433, 0.4459, 0.255, 0.249, 0.103),
        "foot": Segment(0.2581, 0.0137, 0.4415, 0.124, 0.245, 0.257),
    },
    "female": {
        "stature": 1.735,
        "thigh": Segment(0.3685, 0.1478, 0.3612, 0.369, 0.364, 0.162),
        "shank": Segment(0.4323, 0.0481, 0.4416, 0.271, 0.267, 0.093),
        "foot": Segment(0.2283, 0.0129, 0.4014, 0.139, 0.279, 0.299),
    },
}


@dataclass(frozen=True)
class Patient:
    """A patient, from whom a leg model and a robot are built.

    Parameters
    ----------
    body_mass : float
        Body mass, kg, in [20, 300].
    height : float
        Stature, m, in [1.0, 2.5].
    sex : Sex or {"male", "female"}
        Selects the de Leva table (stored as a :class:`Sex`).
    age : float, optional
        Age in years, in [0, 120]; informational here (range-of-motion limits by age belong to
        a prescription).
    """

    body_mass: float
    height: float
    sex: Sex | str
    age: float | None = None

    def __post_init__(self) -> None:
        m = v.positive("patient.body_mass", self.body_mass)
        if not 20.0 <= m <= 300.0:
            raise ValidationError("patient.body_mass", m, "a body mass in [20, 300] kg")
        h = v.positive("patient.height", self.height)
        if not 1.0 <= h <= 2.5:
            raise ValidationError("patient.height", h, "a stature in [1.0, 2.5] m")
        try:
            sex = Sex(self.sex)
        except (ValueError, TypeError):
            raise ValidationError("patient.sex", self.sex, '"male" or "female"') from None
        object.__setattr__(self, "sex", sex)
        object.__setattr__(self, "body_mass", m)
        object.__setattr__(self, "height", h)
        if self.age is not None:
            a = v.nonnegative("patient.age", self.age)
            if a > 120.0:
                raise ValidationError("patient.age", a, "an age in [0, 120] years")
            object.__setattr__(self, "age", a)

    def _segment(self, name: str) -> tuple[float, float, float, float]:
        """(mass, length, com distance from proximal end, radius of gyration) of one leg's segment."""
        table = SEGMENTS[self.sex]
        seg = table[name]
        assert isinstance(seg, Segment)
        scale = self.height / float(table["stature"])  # type: ignore[arg-type]
        length = seg.length * scale
        return seg.mass_fraction * self.body_mass, length, seg.com_fraction * length, seg.radius_fraction * length

    @property
    def leg_length(self) -> float:
        """Hip joint centre to ankle (lateral malleolus), m."""
        return self._segment("thigh")[1] + self._segment("shank")[1]

    @property
    def leg(self) -> Leg:
        """Both legs combined: mass, hip-to-ankle length, inertia about the hip, centre of mass."""
        thigh_m, thigh_l, thigh_d, thigh_r = self._segment("thigh")
        shank_m, shank_l, shank_d, shank_r = self._segment("shank")
        foot_m, _, _, foot_r = self._segment("foot")
        parts = [
            (thigh_m, thigh_d, thigh_r),
            (shank_m, thigh_l + shank_d, shank_r),
            (foot_m, thigh_l + shank_l, foot_r),
        ]
        mass = 2.0 * sum(m for m, _, _ in parts)
        inertia = 2.0 * sum(m * (d * d + r * r) for m, d, r in parts)
        com = 2.0 * sum(m * d for m, d, _ in parts) / mass
        return Leg(mass=mass, length=thigh_l + shank_l, inertia=inertia, com_distance=com)

    def robot(self, base: Robot | None = None, **overrides: Any) -> Robot:
        """A robot for this patient: ``base`` (default the paper's) with this patient's leg.

        The brace goes to this patient's ankle, ``(0, leg_length, 0)``. Without a ``base`` the
        anchors are the paper's placed as far beyond this patient's feet as the paper's are beyond
        a 0.9 m leg (``(-+0.6, leg_length + 0.4, 0)`` m); other fields come from ``base`` (or the
        defaults) unless given in ``overrides``.
        """
        leg = self.leg
        fields = {"leg": leg, "brace": (0.0, leg.length, 0.0), **overrides}
        if base is None:
            # The paper's anchors (0.4 m beyond a 0.9 m leg), placed beyond this patient's feet.
            beyond = PAPER_ANCHOR_1[1] - 0.9
            fields.setdefault("anchor_1", (PAPER_ANCHOR_1[0], leg.length + beyond, 0.0))
            fields.setdefault("anchor_2", (PAPER_ANCHOR_2[0], leg.length + beyond, 0.0))
            return Robot(**fields)
        return base.replace(**fields)
