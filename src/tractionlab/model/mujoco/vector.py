"""The MuJoCo plant behind the :class:`~tractionlab.Plant` protocol, for :func:`tractionlab.run_trials`.

:class:`MujocoRobotPlant` takes the motion controller's input ``u`` (the generalised torque about
the hip, N m), distributes it into cable tensions at the *measured* ``gamma`` with a constant
traction demand (the device's tension distribution, :meth:`Robot.tensions` with motion first)
and steps :class:`MujocoPlant`. Its state ``X`` is the plant's whole :class:`PlantState` as one
vector, laid out so that ``run_trials`` can use it unchanged:

* ``X[0], X[1]``: the hip's true ``(gamma, gamma_dot)`` (what ``x0_bound`` perturbs),
* ``X[2], X[3]``: the reading's error ``(gamma_meas - gamma, gamma_dot_meas - gamma_dot)``, so
  that ``C X`` with ``C = [[1, 0, 1, 0, ...], [0, 1, 0, 1, ...]]`` is the *measured* output,
* ``X[4]``: 1 for a state the plant has stepped, 0 for a trial start that :meth:`initial_state`
  made: a trial start is built by :meth:`MujocoPlant.init_state` from ``X[0], X[1]`` (drums,
  spine, joints in equilibrium, the encoders homed there), so that ``run_trials``' initial-state
  error moves the whole device state consistently,
* then the rest of :class:`PlantState` (MuJoCo's positions and velocities, warm start, currents,
  filters, the delay queues, the homing).

``run_trials(..., x0=plant.initial_state(), x0_bound=plant.x0_bound(b_gamma, b_rate))`` draws
``p`` initial errors per trial where a two-state plant draws two, so its random numbers differ
from a run of :class:`tractionlab.RobotPlant` with the same seed; its ``tracking_errors`` are
``y_d - C X``, which include the sensors' errors (the true tracking error is
``y_d - x[..., :2]``). The load-cell noise restarts with every trial (the state's sample counter
does); the motion loop does not use the load cells.

The object keeps one cache, the last state it returned with its vector, so that the next step
need not unpack it; a hit gives exactly the state unpacking would (``unpack(pack(s))`` is ``s``
field for field, tested), so results never depend on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.model.mujoco.plant import Home, MujocoPlant, PlantState, SensorReading

__all__ = ["MujocoRobotPlant"]

_HEAD = 6  # gamma, gamma_dot, e_gamma, e_gamma_dot, settled, k


@dataclass(frozen=True, eq=False)
class MujocoRobotPlant:
    """A :class:`MujocoPlant` as a plant of :func:`tractionlab.run_trials` (see the module docstring).

    Parameters
    ----------
    plant : MujocoPlant
        The plant.
    traction : float
        The cable traction demanded of the tension distribution at every sample, N (>= 0).
    """

    plant: MujocoPlant
    traction: float = 100.0
    _sizes: tuple[int, int, int, int] = field(init=False, repr=False)
    _C: np.ndarray = field(init=False, repr=False)
    _memo: list[Any] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, MujocoPlant):
            raise ValidationError("plant", self.plant, "a tractionlab.model.mujoco.MujocoPlant")
        object.__setattr__(self, "traction", v.nonnegative("traction", self.traction))
        m = self.plant.model
        delay = self.plant.parameters.delay
        object.__setattr__(self, "_sizes", (m.nq, m.nv, delay.command, delay.measurement + 1))
        C = np.zeros((2, self.p))
        C[0, 0] = C[0, 2] = C[1, 1] = C[1, 3] = 1.0
        C.flags.writeable = False
        object.__setattr__(self, "_C", C)
        object.__setattr__(self, "_memo", [None, None])

    r = 1
    m = 2

    @property
    def p(self) -> int:
        """Length of the state vector."""
        nq, nv, nu, ny = self._sizes
        return _HEAD + nq + 2 * nv + 2 + 1 + 1 + 2 + 2 * nu + 8 * ny + 6 + 4

    @property
    def C(self) -> np.ndarray:
        """``(2, p)``: picks the measured ``(gamma, gamma_dot)`` (true value plus the reading's error)."""
        return self._C

    def initial_state(self, gamma: float = 0.0, gamma_dot: float = 0.0) -> np.ndarray:
        """A trial start at ``(gamma, gamma_dot)``, built by the plant at the first step, ``(p,)``."""
        X = np.zeros(self.p)
        X[0], X[1] = v.real("gamma", gamma), v.real("gamma_dot", gamma_dot)
        return X

    def x0_bound(self, gamma: float, gamma_dot: float) -> np.ndarray:
        """Bounds of ``run_trials``' initial-state error: on the hip's pose only, ``(p,)``."""
        out = np.zeros(self.p)
        out[0], out[1] = v.nonnegative("x0_bound[0]", gamma), v.nonnegative("x0_bound[1]", gamma_dot)
        return out

    # ------------------------------------------------------------------ packing
    def pack(self, state: PlantState) -> np.ndarray:
        """The state as one vector (module docstring)."""
        nq, nv = self._sizes[:2]
        X = np.empty(self.p)
        g, w = float(state.qpos[self.plant._hip_q]), float(state.qvel[self.plant._hip_v])
        reading = state.readings[0]
        X[:_HEAD] = (g, w, reading.gamma - g, reading.gamma_dot - w, 1.0, float(state.k))
        i = _HEAD
        X[i : i + nq] = state.qpos
        X[i + nq : i + nq + nv] = state.qvel
        X[i + nq + nv : i + nq + 2 * nv] = state.warmstart
        i += nq + 2 * nv
        X[i : i + 6] = (*state.current, state.gamma_prev, state.rate, *state.load)
        i += 6
        for c in state.commands:
            X[i : i + 2] = c
            i += 2
        for r in state.readings:
            X[i : i + 8] = r.as_tuple()
            i += 8
        h = state.home
        X[i:] = (*h.lengths, *h.drum_angles, *h.stretch, *state.stiffness, float(state.taut[0]), float(state.taut[1]))
        return X

    def unpack(self, X: np.ndarray) -> PlantState:
        """The :class:`PlantState` of a stepped vector (``X[0], X[1]`` are the hip's)."""
        nq, nv, nu, ny = self._sizes
        i = _HEAD
        qpos = np.array(X[i : i + nq])
        qvel = np.array(X[i + nq : i + nq + nv])
        warm = np.array(X[i + nq + nv : i + nq + 2 * nv])
        i += nq + 2 * nv
        qpos[self.plant._hip_q], qvel[self.plant._hip_v] = X[0], X[1]
        cur, (gp, rate), load = X[i : i + 2], X[i + 2 : i + 4], X[i + 4 : i + 6]
        i += 6
        commands = tuple((float(X[i + 2 * j]), float(X[i + 2 * j + 1])) for j in range(nu))
        i += 2 * nu
        readings = tuple(SensorReading.from_tuple(X[i + 8 * j : i + 8 * j + 8]) for j in range(ny))
        i += 8 * ny
        h = [float(x) for x in X[i : i + 10]]
        for arr in (qpos, qvel, warm):
            arr.flags.writeable = False
        return PlantState(
            k=int(X[5]),
            qpos=qpos,
            qvel=qvel,
            warmstart=warm,
            current=(float(cur[0]), float(cur[1])),
            gamma_prev=float(gp),
            rate=float(rate),
            load=(float(load[0]), float(load[1])),
            commands=commands,
            readings=readings,
            home=Home(lengths=(h[0], h[1]), drum_angles=(h[2], h[3]), stretch=(h[4], h[5])),
            stiffness=(h[6], h[7]),
            taut=(h[8] != 0.0, h[9] != 0.0),
        )

    # ------------------------------------------------------------------ the protocol
    def state_of(self, X: Any) -> PlantState:
        """The plant state of a vector: unpacked, or built at a trial start (``X[4] == 0``)."""
        X = np.asarray(X, dtype=float)
        if X.shape != (self.p,):
            raise ValidationError("X", X, f"a state vector of shape ({self.p},)")
        if X[4] == 0.0:
            g = float(X[0])
            return self.plant.init_state(g, float(X[1]), self.plant.hold_tensions(g, self.traction))
        last, state = self._memo
        if last is not None and np.array_equal(X, last):
            return state  # the vector this plant returned last: unpacking it gives this very state
        return self.unpack(X)

    def step(self, k: int, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One sample: ``u`` (``(..., 1)``, N m) to tensions at the measured ``gamma``, then the plant."""
        X = np.asarray(X, dtype=float)
        u = np.asarray(u, dtype=float)
        if X.ndim > 1:
            out = np.empty_like(X)
            for idx in np.ndindex(X.shape[:-1]):
                out[idx] = self.step(k, X[idx], np.broadcast_to(u, (*X.shape[:-1], 1))[idx])
            return out
        state = self.state_of(X)
        tensions = self.plant.geometry.tensions(float(u[0]), self.traction, state.reading.gamma)
        _, new = self.plant.step(state, tensions)
        out = self.pack(new)
        self._memo[:] = [out.copy(), new]
        return out
