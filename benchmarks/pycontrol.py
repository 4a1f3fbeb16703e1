"""The paper's closed loop written with python-control, as a control engineer would.

Plant and controller are ``control.NonlinearIOSystem`` (discrete time, ``dt`` = 5 ms),
interconnected with ``control.interconnect`` and simulated with
``control.input_output_response``, one call per trial; the learning update (eq. 17) runs in
numpy between trials. The plant's update is written in scalar math (the same RK4 or Euler step
as ``tractionlab.RobotPlant``), which is the cheapest form python-control can be given.

Inputs of the closed loop: ``y_d`` (2), the output noise ``v`` (2) and the feedforward ``u_f``;
outputs: ``gamma``, ``gamma_dot``, ``u``, ``u_b``.
"""

from __future__ import annotations

import math
from typing import Any

import control as ct
import numpy as np


def closed_loop(p: Any) -> ct.InterconnectedSystem:
    """The interconnection of plant and CILC feedback for :class:`plain.PlainInputs`-like ``p``."""
    dt, substeps = p.dt, p.substeps
    h = dt / substeps
    inertia, mgs, visc, coul, cv, bias = p.inertia, p.mgs, p.viscous, p.coulomb, p.coulomb_velocity, p.bias
    amp, om, ph = p.amplitude, p.omega, p.phase

    def acc(t: float, g: float, w: float, u: float) -> float:
        td = visc * w + coul * math.tanh(w / cv) + bias + amp * math.sin(om * t + ph)
        return (u - (-mgs * math.sin(g)) - td) / inertia

    def plant_update(t: float, x: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
        g, w, uu = float(x[0]), float(x[1]), float(u[0])
        if p.method == "euler":
            a = acc(t, g, w, uu)
            return np.array([g + dt * w, w + dt * a])
        for j in range(substeps):
            tj = t + j * h
            k1g, k1w = w, acc(tj, g, w, uu)
            k2g = w + 0.5 * h * k1w
            k2w = acc(tj + 0.5 * h, g + 0.5 * h * k1g, k2g, uu)
            k3g = w + 0.5 * h * k2w
            k3w = acc(tj + 0.5 * h, g + 0.5 * h * k2g, k3g, uu)
            k4g = w + h * k3w
            k4w = acc(tj + h, g + h * k3g, k4g, uu)
            g = g + (h / 6.0) * (k1g + 2.0 * k2g + 2.0 * k3g + k4g)
            w = w + (h / 6.0) * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
        return np.array([g, w])

    plant = ct.nlsys(
        plant_update, lambda t, x, u, params: x, inputs=["u"], outputs=["gamma", "gamma_dot"], states=2, dt=dt,
        name="plant",
    )  # fmt: skip
    L2 = np.asarray(p.L2, dtype=float)
    L3 = np.asarray(p.L3, dtype=float)

    def error(u: np.ndarray) -> np.ndarray:
        # u = (gamma, gamma_dot, yd0, yd1, v0, v1, u_f)
        return u[2:4] - (u[0:2] + u[4:6])

    def ctrl_update(t: float, z: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
        return np.array([L3 @ error(u)])

    def ctrl_output(t: float, z: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
        u_b = z[0] + L2 @ error(u)
        return np.array([u[6] + u_b, u_b])

    ctrl = ct.nlsys(
        ctrl_update, ctrl_output, inputs=["gamma", "gamma_dot", "yd0", "yd1", "v0", "v1", "u_f"],
        outputs=["u", "u_b"], states=1, dt=dt, name="cilc",
    )  # fmt: skip
    return ct.interconnect(
        [plant, ctrl], inputs=["yd0", "yd1", "v0", "v1", "u_f"], outputs=["gamma", "gamma_dot", "u", "u_b"],
        name="closed loop",
    )  # fmt: skip


def run_pycontrol(p: Any, trials: int) -> list[tuple[float, float]]:
    """``trials`` trials, one ``input_output_response`` each; the MSE per trial and output."""
    loop = closed_loop(p)
    y_d = np.asarray(p.y_d, dtype=float)
    n = y_d.shape[0] - 1
    t = p.dt * np.arange(n + 1)
    L = np.asarray(p.L, dtype=float)
    lam = np.asarray(p.lam, dtype=float)
    u_f = np.zeros(n)
    mse = []
    for i in range(trials):
        v = np.asarray(p.noise[i], dtype=float)
        U = np.vstack([y_d.T, v.T, np.append(u_f, 0.0)])
        x0 = [p.x0[i][0], p.x0[i][1], 0.0]
        resp = ct.input_output_response(loop, t, U, X0=x0)
        y = resp.outputs[0:2].T
        u_b = resp.outputs[3, :n]
        e = y_d - (y + v)
        mse.append(tuple(np.mean(e**2, axis=0)))
        u_f = u_f + np.einsum("km,km->k", L, e[1:]) + lam * u_b
    return mse
