"""The device's outer bounds, in one place (SI units).

Every limit that a prescription, a scenario, a :class:`tractionlab.SafetyLimits` or a
:class:`tractionlab.Supervisor` sets is validated against these: a patient's limits may only be
tighter. The side-bending and extension bounds are the paper's (section II.A); the others are
this project's choices for the prototype, each said where it is defined.
"""

from __future__ import annotations

from tractionlab.core.units import deg

__all__ = [
    "DEVICE_ACCELERATION",
    "DEVICE_EXTENSION",
    "DEVICE_SIDE_BENDING",
    "DEVICE_TENSION_MAX",
    "DEVICE_TENSION_MIN",
    "DEVICE_TRACTION_MAX",
    "DEVICE_VELOCITY",
]

#: Device outer bound on side bending, rad (paper section II.A: +-15 deg).
DEVICE_SIDE_BENDING = deg(15.0)
#: Device outer bound on extension (frame tilt), rad (paper section II.A: up to 50 deg).
DEVICE_EXTENSION = deg(50.0)
#: Device bound on the side-bending velocity, rad/s (a project choice: 45 deg/s).
DEVICE_VELOCITY = deg(45.0)
#: Device bound on the side-bending acceleration, rad/s^2 (a project choice: 180 deg/s^2).
DEVICE_ACCELERATION = deg(180.0)
#: Highest traction force, N: about 90 kgf, the top of commercial lumbar traction tables
#: (NOTES.md). A patient-specific limit is lower; it belongs to the prescription.
DEVICE_TRACTION_MAX = 900.0
#: Highest cable tension the winches may apply, N (the default ``Robot.tension_max``).
DEVICE_TENSION_MAX = 1000.0
#: The default lowest cable tension, N: cables kept taut (the default ``Robot.tension_min``).
DEVICE_TENSION_MIN = 10.0
