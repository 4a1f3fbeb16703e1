"""Figures. Plotting lives here and takes models or result objects; it never shows a window."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no window is ever opened by the library
import matplotlib.pyplot as plt
import numpy as np

from tractionlab._units import to_deg
from tractionlab.robot import Robot

__all__ = ["plot_model", "save_figure"]


def save_figure(fig: plt.Figure, stem: Path) -> list[Path]:
    """Save ``fig`` as ``stem.png`` and ``stem.svg`` and close it; returns the paths."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    fig.savefig(paths[0], dpi=130, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    plt.close(fig)
    return paths


def plot_model(robot: Robot, stem: Path, alpha: float = 0.0) -> list[Path]:
    """Cable lengths, moment arms and gravity torque over the side-bending range."""
    gamma = np.linspace(*robot.gamma_limits, 301)
    g_deg = to_deg(gamma)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), constrained_layout=True)
    lengths = robot.cable_lengths(gamma)
    arms = np.abs(robot.jacobian(gamma))
    for i in (0, 1):
        axes[0].plot(g_deg, lengths[:, i], label=f"cable {i + 1}")
        axes[1].plot(g_deg, arms[:, i], label=f"cable {i + 1}")
    axes[0].set(xlabel="side bending gamma [deg]", ylabel="cable length L_i [m]", title="Inverse kinematics")
    axes[1].set(xlabel="side bending gamma [deg]", ylabel="moment arm |J_i| [m]", title="Jacobian")
    axes[2].plot(g_deg, robot.gravity_torque(gamma, alpha), color="k")
    axes[2].set(
        xlabel="side bending gamma [deg]",
        ylabel="G [N m]",
        title=f"Gravity torque at alpha = {to_deg(alpha):.0f} deg",
    )
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend()
    axes[1].legend()
    return save_figure(fig, stem)
