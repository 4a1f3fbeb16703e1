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


# ---------------------------------------------------------------- the paper's figures (studies)
def plot_tracking(
    t: np.ndarray, errors: np.ndarray, mse: np.ndarray, *, output: str, unit: str, title: str, stem: Path
) -> list[Path]:
    """Figures 6-7: one output's tracking error over time, a line per trial, and its MSE per trial.

    Parameters
    ----------
    t : (n,) array, s.  errors : (trials, n) array, in the output's unit.  mse : (trials,) array.
    """
    trials = errors.shape[0]
    fig, (ax_e, ax_m) = plt.subplots(1, 2, figsize=(12, 3.8), constrained_layout=True, width_ratios=[2.2, 1])
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, trials))
    for i in range(trials):
        ax_e.plot(t, errors[i], color=colours[i], lw=0.8, label=f"trial {i + 1}" if i in (0, trials - 1) else None)
    ax_e.set(xlabel="time [s]", ylabel=f"tracking error of {output} [{unit}]", title=title)
    ax_e.legend(loc="upper right")
    ax_m.semilogy(np.arange(1, trials + 1), mse, "o-", color="k")
    ax_m.set(xlabel="trial", ylabel=f"MSE of {output} [{unit}$^2$]", title="MSE per trial")
    ax_m.set_xticks(np.arange(1, trials + 1))
    for ax in (ax_e, ax_m):
        ax.grid(True, which="both", alpha=0.3)
    return save_figure(fig, stem)


def plot_mse_variants(variants: dict[str, np.ndarray], *, output: str, unit: str, title: str, stem: Path) -> list[Path]:
    """Figures 8-10: MSE per trial of several controllers (label -> (trials,) array)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    markers = "osd^v<>"
    for j, (label, mse) in enumerate(variants.items()):
        ax.semilogy(np.arange(1, len(mse) + 1), mse, marker=markers[j % len(markers)], label=label)
    ax.set(xlabel="trial", ylabel=f"MSE of {output} [{unit}$^2$]", title=title)
    ax.set_xticks(np.arange(1, max(len(m) for m in variants.values()) + 1))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return save_figure(fig, stem)
