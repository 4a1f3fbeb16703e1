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
    "DEVICE_CLOCK_GAP",
    "DEVICE_EXTENSION",
    "DEVICE_GAMMA_NOISE",
    "DEVICE_JUMP",
    "DEVICE_LENGTH_JUMP",
    "DEVICE_LENGTH_NOISE",
    "DEVICE_LENGTH_TOLERANCE",
    "DEVICE_LOAD_CELL",
    "DEVICE_PLAUSIBILITY_WINDOW",
    "DEVICE_SENSOR_GAMMA",
    "DEVICE_SENSOR_VELOCITY",
    "DEVICE_SIDE_BENDING",
    "DEVICE_STALE",
    "DEVICE_TENSION_MAX",
    "DEVICE_TENSION_MIN",
    "DEVICE_TRACKING_ERROR",
    "DEVICE_TRACTION_MAX",
    "DEVICE_TRACTION_STEP",
    "DEVICE_VELOCITY",
    "DEVICE_VELOCITY_NOISE",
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

# The supervisor's sensor thresholds and tolerances (a project choice for the prototype's sensors).
# A SafetyLimits may only make each of them stricter (smaller); the load cell's range only narrower.
#: Largest age of a sensor sample, s (4 periods of 5 ms).
DEVICE_STALE = 0.02
#: Largest plausible change of the measured side bending between two samples, rad.
DEVICE_JUMP = deg(2.0)
#: Largest plausible change of a measured cable length between two samples, m.
DEVICE_LENGTH_JUMP = 0.02
#: Largest disagreement of a measured cable length with the measured pose (eq. 3), m.
DEVICE_LENGTH_TOLERANCE = 0.005
#: Range of the side-bending sensor, rad (``|gamma|`` beyond it is a sensor fault).
DEVICE_SENSOR_GAMMA = deg(30.0)
#: Range of the side-bending rate signal, rad/s.
DEVICE_SENSOR_VELOCITY = 10.0
#: Range of the load cell, N (low, high).
DEVICE_LOAD_CELL = (-50.0, 2000.0)
#: Largest tracking error ``|gamma_d - gamma|`` a patient's limit may allow, rad.
DEVICE_TRACKING_ERROR = deg(10.0)
#: Largest distance of the commanded traction from its rate-limited reference, N.
DEVICE_TRACTION_STEP = 2.0
#: Bound of the side-bending sensor's noise, rad (the sensors' specification; the velocity
#: plausibility check's tolerance is built from it).
DEVICE_GAMMA_NOISE = deg(0.1)
#: Bound of the side-bending rate signal's noise, rad/s (the acceleration estimate, a difference over
#: one period, sees twice this over dt: 40 deg/s^2 at 5 ms).
DEVICE_VELOCITY_NOISE = deg(0.1)
#: Bound of a cable-length encoder's noise, m.
DEVICE_LENGTH_NOISE = 5e-4
#: The window over which the velocity reading is checked against the change of the pose and of
#: the cable lengths, s (at least one period).
DEVICE_PLAUSIBILITY_WINDOW = 0.02
#: Largest gap between two control times, s, beyond one period: a loop that missed more than this
#: held its last tensions for longer than a sample may be old (DEVICE_STALE).
DEVICE_CLOCK_GAP = 0.02
