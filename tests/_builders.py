"""What several test modules build alike: the safety tests' supervisor and the session tests' prescription.

A plain module (imported as ``_builders``, from this folder): the supervisor and its limits are
frozen values whose state is explicit, and the prescription is a new dictionary at each call,
so two test modules never share anything they could change.

* The supervisor of ``test_safety.py`` and ``test_safety_adversarial.py``: a 75 kg, 1.75 m man's
  robot at 20 deg of extension, 5 ms periods, held at ``GAMMA0`` with ``F0`` of traction.
* The prescription of ``test_session.py`` and ``test_loop_fixtures.py`` (3 s trials at 5 ms) and
  the fault cases both inject.
"""

from __future__ import annotations

import copy
import functools
from typing import Any

from tractionlab.control.safety import Command, Measurement, SafetyLimits, Supervisor, SupervisorState
from tractionlab.core.units import deg
from tractionlab.model.patient import Patient

# ---------------------------------------------------------------------------- the supervisor
DT = 0.005  # control period, s
ALPHA = deg(20.0)  # extension, rad
ROBOT = Patient(body_mass=75.0, height=1.75, sex="male").robot()
LIMITS = SafetyLimits(
    side_bending=deg(10.0),
    velocity=deg(20.0),
    acceleration=deg(120.0),
    tracking_error=deg(3.0),
    traction_max=200.0,
    traction_rate=400.0,
    stop_ramp=1.0,
)
SUP = Supervisor(ROBOT, LIMITS, ALPHA, DT)
GAMMA0 = deg(5.0)  # the pose held, rad
F0 = 150.0  # the traction held, N


def lengths_at(gamma: float) -> tuple[float, float]:
    """The cable lengths at side bending ``gamma`` (rad), m."""
    lengths = ROBOT.cable_lengths(gamma)
    return float(lengths[0]), float(lengths[1])


@functools.lru_cache(maxsize=4096)
def hold_tensions(gamma: float, traction: float) -> tuple[float, float]:
    """Tensions (N) that hold the leg still at ``gamma`` (rad, ``u = G``, eq. 11) with a traction (N)."""
    tau = ROBOT.tensions(float(ROBOT.gravity_torque(gamma, ALPHA)), traction, gamma).tensions
    return float(tau[0]), float(tau[1])


def nominal(k: int, gamma: float = GAMMA0, traction: float = F0) -> tuple[Measurement, Command]:
    """Sample ``k`` of a leg held still at ``gamma`` with ``traction``: what the sensors say, what to command."""
    m = Measurement(k * DT, gamma, 0.0, lengths_at(gamma), traction)
    return m, Command(hold_tensions(gamma, traction), gamma)


def running(n: int) -> SupervisorState:
    """A supervisor that has run ``n`` nominal samples (``0 .. n - 1``) at ``GAMMA0`` holding ``F0``."""
    state = SUP.init_state(traction=float(ROBOT.traction_force(hold_tensions(GAMMA0, F0), GAMMA0)))
    for k in range(n):
        out = SUP.step(state, k * DT, *nominal(k))
        assert out.mode == "run" and not out.events
        state = out.state
    return state


# ---------------------------------------------------------------------------- the session
#: The faults both session test modules inject: kind -> (time in the trial, s; magnitude or None).
FAULT_CASES: dict[str, tuple[float, float | None]] = {
    "non_finite": (1.0, None),
    "stale": (1.0, None),
    "out_of_range": (1.0, None),
    "jump": (1.0, None),
    "length_mismatch": (1.0, None),
    "tension": (1.0, None),
    "traction": (1.0, None),
    "traction_rate": (1.0, 30.0),
    "velocity": (1.35, -150.0),
    "acceleration": (1.0, None),
    "side_bending": (1.8, -40.0),
    "tracking_error": (1.2, 40.0),
}

_SESSION: dict[str, Any] = {
    "patient": {"body_mass": 70.0, "height": 1.70, "sex": "male"},
    "limits": {
        "side_bending_deg": 9.0,
        "extension_deg": 20.0,
        "velocity_deg_s": 25.0,
        "acceleration_deg_s2": 180.0,
        "tracking_error_deg": 3.0,
    },
    "motion": {"alpha_deg": 10.0, "type": "pendulum", "amplitude_deg": 8.0, "period_s": 3.0, "fade_in_s": 1.5},
    "traction": {
        "mode": "constant",
        "set_force": 120.0,
        "max_n": 200.0,  # cable traction at the brace: 120 N on the spine + the leg's load (~48 N)
        "ramp_up": 0.5,
        "hold": 2.0,
        "ramp_down": 0.5,
        "rate_n_s": 300.0,
    },
    "session": {"trial_duration_s": 3.0},
    "safety": {"stop_ramp_s": 1.0},
}


def session_prescription(trials: int) -> dict[str, Any]:
    """The session tests' prescription as the tables of its TOML file (a new copy at each call).

    A 70 kg, 1.70 m man, an 8 deg pendulum of 3 s faded in over 1.5 s at 10 deg of extension, a
    constant 120 N traction, ``trials`` trials of 3 s.
    """
    d = copy.deepcopy(_SESSION)
    d["session"] = {"trials": trials, **d["session"]}
    return d
