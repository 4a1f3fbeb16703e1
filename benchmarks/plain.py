"""The paper's closed loop as a plain-Python loop: scalar floats, the math module, no numpy.

This is what the same trial costs in the interpreter; ``benchmarks/run.py`` times it and checks
its numbers against the fast core. The arithmetic is that of ``tractionlab.run_trials`` with a
``RobotPlant`` and ``CILC`` with ``LinearFeedback`` (eq. 17, 47-48, 50).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PlainInputs:
    """Everything one run needs, as Python lists and floats (see ``run.py`` for how it is built)."""

    method: str  # "euler" or "rk4"
    substeps: int
    dt: float
    inertia: float
    mgs: float  # m g d sin(alpha)
    viscous: float
    coulomb: float
    coulomb_velocity: float
    bias: float
    amplitude: float
    omega: float  # 2 pi f
    phase: float
    L2: tuple[float, float]
    L3: tuple[float, float]
    y_d: list[tuple[float, float]]  # N + 1
    L: list[tuple[float, float]]  # N
    lam: list[float]  # N
    x0: list[tuple[float, float]]  # per trial, nominal + error
    noise: list[list[tuple[float, float]]]  # per trial, N + 1


def run_plain(p: PlainInputs) -> list[tuple[float, float]]:
    """All trials of one run; returns the MSE per trial and output (Figures 6-7)."""
    n = len(p.lam)
    dt, h = p.dt, p.dt / p.substeps
    inertia, mgs, visc, coul, cv, bias = p.inertia, p.mgs, p.viscous, p.coulomb, p.coulomb_velocity, p.bias
    amp, om, ph = p.amplitude, p.omega, p.phase
    l20, l21 = p.L2
    l30, l31 = p.L3
    sin, tanh = math.sin, math.tanh

    def acc(t: float, g: float, w: float, u: float) -> float:
        return (u - (-mgs * sin(g)) - (visc * w + coul * tanh(w / cv) + bias + amp * sin(om * t + ph))) / inertia

    u_f = [0.0] * n
    u_b = [0.0] * n
    mse = []
    for (g, w), v in zip(p.x0, p.noise, strict=True):
        z = 0.0
        e0s = [0.0] * (n + 1)
        e1s = [0.0] * (n + 1)
        for k in range(n):
            yd0, yd1 = p.y_d[k]
            v0, v1 = v[k]
            e0 = yd0 - (g + v0)
            e1 = yd1 - (w + v1)
            e0s[k] = e0
            e1s[k] = e1
            b = z + (e0 * l20 + e1 * l21)
            z = e0 * l30 + e1 * l31
            u = u_f[k] + b
            u_b[k] = b
            t = k * dt
            if p.method == "euler":
                a = acc(t, g, w, u)
                g, w = g + dt * w, w + dt * a
            else:
                for j in range(p.substeps):
                    tj = t + j * h
                    k1g = w
                    k1w = acc(tj, g, w, u)
                    k2g = w + 0.5 * h * k1w
                    k2w = acc(tj + 0.5 * h, g + 0.5 * h * k1g, k2g, u)
                    k3g = w + 0.5 * h * k2w
                    k3w = acc(tj + 0.5 * h, g + 0.5 * h * k2g, k3g, u)
                    k4g = w + h * k3w
                    k4w = acc(tj + h, g + h * k3g, k4g, u)
                    g = g + (h / 6.0) * (k1g + 2.0 * k2g + 2.0 * k3g + k4g)
                    w = w + (h / 6.0) * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
        yd0, yd1 = p.y_d[n]
        e0s[n] = yd0 - (g + v[n][0])
        e1s[n] = yd1 - (w + v[n][1])
        mse.append((sum(e * e for e in e0s) / (n + 1), sum(e * e for e in e1s) / (n + 1)))
        for k in range(n):
            lk0, lk1 = p.L[k]
            u_f[k] = u_f[k] + (lk0 * e0s[k + 1] + lk1 * e1s[k + 1]) + p.lam[k] * u_b[k]
    return mse
