"""A small demonstration of the model: a table and a figure over the range of motion."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from tractionlab.core.units import to_deg
from tractionlab.model.robot import AnthropometryWarning, Robot

__all__ = ["model_demo"]


def _no_negative_zero(x: float, digits: int) -> float:
    """``x``, or 0.0 where it would print as ``-0.000``."""
    return 0.0 if abs(x) < 0.5 * 10.0**-digits else float(x)


def model_demo(out: Path, robot: Robot | None = None, alpha: float = np.deg2rad(30.0)) -> str:
    """Tabulate and plot cable lengths, moment arms and gravity torque; returns the table."""
    from tractionlab.viz.plotting import plot_model

    if robot is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AnthropometryWarning)
            robot = Robot.paper()
    gamma = np.linspace(*robot.gamma_limits, 7)
    lengths = robot.cable_lengths(gamma)
    arms = np.abs(robot.jacobian(gamma))
    grav = robot.gravity_torque(gamma, alpha)
    rows = [
        f"{'gamma [deg]':>11} {'L1 [m]':>8} {'L2 [m]':>8} {'arm1 [m]':>9} {'arm2 [m]':>9} "
        f"{'G [N m] @ alpha=' + format(to_deg(alpha), '.0f') + ' deg':>24}"
    ]
    for k in range(gamma.size):
        rows.append(
            f"{to_deg(gamma[k]):11.1f} {lengths[k, 0]:8.4f} {lengths[k, 1]:8.4f} "
            f"{arms[k, 0]:9.4f} {arms[k, 1]:9.4f} {_no_negative_zero(grav[k], 3):24.3f}"
        )
    report = robot.singularity_report()
    rows.append(
        f"smallest moment arm {report.min_moment_arm:.4f} m (cable {report.cable_at_min + 1} at "
        f"gamma = {to_deg(report.gamma_at_min):.1f} deg); Jacobian rank 1 everywhere: "
        f"{not report.singular}"
    )
    out.mkdir(parents=True, exist_ok=True)
    paths = plot_model(robot, out / "model", alpha=alpha)
    rows.append("wrote " + ", ".join(str(p) for p in paths))
    return "\n".join(rows)
