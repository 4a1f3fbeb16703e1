"""Figures. Plotting lives here and takes models or result objects; it never shows a window."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only: no window is ever opened by the library
import matplotlib.pyplot as plt
import numpy as np

from tractionlab.core.units import to_deg
from tractionlab.model.robot import Robot

if TYPE_CHECKING:
    from tractionlab.clinic.session import SessionRecord
    from tractionlab.control.workspace import AnchorRanking, WrenchWorkspace
    from tractionlab.sim.traction import TractionRun

__all__ = [
    "plot_anchor_ranking",
    "plot_model",
    "plot_session",
    "plot_traction_run",
    "plot_wrench_workspace",
    "save_figure",
]


def save_figure(fig: plt.Figure, stem: Path) -> list[Path]:
    """Save ``fig`` as ``stem.png`` and ``stem.svg`` and close it; returns the paths.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (closed afterwards).
    stem : pathlib.Path
        The files' path without suffix (its folder is created).

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    # Agg renders a long line (6000 samples a trial) several times faster in chunks.
    with matplotlib.rc_context({"agg.path.chunksize": 1000}):
        fig.savefig(paths[0], dpi=130, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    plt.close(fig)
    return paths


def plot_model(robot: Robot, stem: Path, alpha: float = 0.0) -> list[Path]:
    """Cable lengths, moment arms and gravity torque over the side-bending range.

    Parameters
    ----------
    robot : Robot
        The robot.
    stem : pathlib.Path
        The files' path without suffix (its folder is created).
    alpha : float
        Extension of the gravity torque's panel, rad.

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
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
def _squared(unit: str) -> str:
    """``rad`` -> ``rad^2``, ``rad/s`` -> ``(rad/s)^2`` (for an axis label)."""
    return f"({unit})$^2$" if "/" in unit else f"{unit}$^2$"


def plot_tracking(
    t: np.ndarray, errors: np.ndarray, mse: np.ndarray, *, output: str, unit: str, title: str, stem: Path
) -> list[Path]:
    """Figures 6-7: one output's tracking error over time, a line per trial, and its MSE per trial.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times, s, ``(n,)``.
    errors : numpy.ndarray
        The output's tracking error per trial, in ``unit``, ``(trials, n)``.
    mse : numpy.ndarray
        Its mean square per trial, in ``unit`` squared, ``(trials,)``.
    output : str
        The output's name on the axes (``"gamma"``).
    unit : str
        Its unit on the axes (``"rad"``, ``"rad/s"``).
    title : str
        The title of the left panel.
    stem : pathlib.Path
        The files' path without suffix (its folder is created).

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
    trials = errors.shape[0]
    fig, (ax_e, ax_m) = plt.subplots(1, 2, figsize=(12, 3.8), width_ratios=[2.2, 1])
    fig.subplots_adjust(wspace=0.25)
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, trials))
    for i in range(trials):
        ax_e.plot(t, errors[i], color=colours[i], lw=0.8, label=f"trial {i + 1}" if i in (0, trials - 1) else None)
    ax_e.set(xlabel="time [s]", ylabel=f"tracking error of {output} [{unit}]", title=title)
    ax_e.legend(loc="upper right")
    ax_m.semilogy(np.arange(1, trials + 1), mse, "o-", color="k")
    ax_m.set(xlabel="trial", ylabel=f"MSE of {output} [{_squared(unit)}]", title="MSE per trial")
    ax_m.set_xticks(np.arange(1, trials + 1))
    for ax in (ax_e, ax_m):
        ax.grid(True, alpha=0.3)
    return save_figure(fig, stem)


def plot_mse_variants(variants: dict[str, np.ndarray], *, output: str, unit: str, title: str, stem: Path) -> list[Path]:
    """Figures 8-10: MSE per trial of several controllers (label -> (trials,) array).

    Parameters
    ----------
    variants : dict of str to numpy.ndarray
        Label -> MSE per trial, ``(trials,)``, in ``unit`` squared.
    output : str
        The output's name on the axes.
    unit : str
        Its unit.
    title : str
        The title.
    stem : pathlib.Path
        The files' path without suffix (its folder is created).

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    markers = "osd^v<>"
    for j, (label, mse) in enumerate(variants.items()):
        ax.semilogy(np.arange(1, len(mse) + 1), mse, marker=markers[j % len(markers)], label=label)
    ax.set(xlabel="trial", ylabel=f"MSE of {output} [{_squared(unit)}]", title=title)
    ax.set_xticks(np.arange(1, max(len(m) for m in variants.values()) + 1))
    ax.grid(True, alpha=0.3)
    ax.legend()
    return save_figure(fig, stem)


def plot_traction_run(run: TractionRun, stem: Path, *, trial: int = -1) -> list[Path]:
    """Plot a traction run (:func:`tractionlab.simulate_traction`) in four panels.

    The set against the spine traction, the traction error, the tensions and their margin (one
    trial), and both loops' errors over the trials.

    Parameters
    ----------
    run : TractionRun
        The run.
    stem : pathlib.Path
        The files' path without suffix (its folder is created).
    trial : int
        The trial of the first three panels (negative counts from the end).

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
    t = run.t
    j = trial % run.trials
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    ax = axes[0, 0]
    ax.plot(t, run.traction_set, color="k", lw=1.5, label="set (profile)")
    ax.plot(t, run.traction_spine[j], color="C0", lw=1.0, label="spine (true)")
    ax.plot(t, run.traction_measured[j], color="C1", lw=0.4, alpha=0.5, label="load cell (cable traction)")
    ax.set(
        xlabel="t [s]",
        ylabel="traction [N]",
        title=f"Traction force, trial {j + 1} ({run.parameters['profile']['mode']})",
    )
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    ax.plot(t, run.traction_error[j], color="C0", lw=0.8)
    ax.fill_between(t, 0, 1, where=run.hold, color="0.9", transform=ax.get_xaxis_transform(), label="hold phase")
    ax.set(xlabel="t [s]", ylabel="spine - set [N]", title="Traction error")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    for i in (0, 1):
        ax.plot(t, run.tensions[j, :, i], lw=0.9, label=f"cable {i + 1}")
    ax.plot(t, run.margin[j], color="k", lw=0.8, ls="--", label="tension margin")
    ax.set(xlabel="t [s]", ylabel="[N]", title="Tensions and margin to the limits")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    k = np.arange(1, run.trials + 1)
    ax.semilogy(k, np.rad2deg(1.0) ** 2 * run.tracking_mse[:, 0], "o-", label="MSE of gamma [deg$^2$]")
    ax2 = ax.twinx()
    ax2.plot(k, run.traction_rms(), "s--", color="C3", label="RMS traction error, hold [N]")
    ax.set(xlabel="trial", ylabel="MSE of gamma [deg$^2$]", title="Both loops over the trials")
    ax2.set_ylabel("RMS traction error [N]")
    ax2.set_ylim(bottom=0.0)
    ax.set_xticks(k)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8)
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    return save_figure(fig, stem)


def plot_wrench_workspace(ws: WrenchWorkspace, stem: Path) -> list[Path]:
    """The (torque, spine traction) demands allowed at every pose, and per extension alpha.

    Parameters
    ----------
    ws : WrenchWorkspace
        From :func:`tractionlab.wrench_workspace`.
    stem : pathlib.Path
        The files' path without suffix (its folder is created).

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    u, f = ws.torque, ws.traction
    ax = axes[0]
    ax.contourf(u, f, ws.feasible_everywhere.T.astype(float), levels=[0.5, 1.5], colors=["C2"], alpha=0.5)
    for ia in range(ws.alpha.size):
        ok = np.all(ws.feasible[ia], axis=0).T.astype(float)
        ax.contour(u, f, ok, levels=[0.5], colors=[plt.cm.viridis(ia / max(ws.alpha.size - 1, 1))], linewidths=1.0)
    ax.set(
        xlabel="generalised torque u [N m]",
        ylabel="spine traction F [N]",
        title=f"Allowed at every gamma in [{to_deg(ws.gamma[0]):.0f}, {to_deg(ws.gamma[-1]):.0f}] deg\n"
        "(filled: every alpha too; lines: one alpha each)",
    )
    ax = axes[1]
    for ia in range(ws.alpha.size):
        c = plt.cm.viridis(ia / max(ws.alpha.size - 1, 1))
        i0 = int(np.argmin(np.abs(ws.torque)))
        ax.fill_between(
            to_deg(ws.gamma), ws.traction_range[ia, :, i0, 0], ws.traction_range[ia, :, i0, 1], color=c, alpha=0.25
        )
        ax.plot(
            to_deg(ws.gamma), ws.traction_range[ia, :, i0, 1], color=c, label=f"alpha = {to_deg(ws.alpha[ia]):.0f} deg"
        )
    ax.set(xlabel="side bending gamma [deg]", ylabel="spine traction F [N]", title="Traction range at u = 0")
    ax.legend(fontsize=8)
    for a in axes:
        a.grid(True, alpha=0.3)
    return save_figure(fig, stem)


def plot_anchor_ranking(ranking: AnchorRanking, stem: Path, *, top: int = 10) -> list[Path]:
    """Anchor placements coloured by their worst tension margin; the best ``top`` numbered.

    Parameters
    ----------
    ranking : AnchorRanking
        From :func:`tractionlab.rank_anchor_placements`.
    stem : pathlib.Path
        The files' path without suffix (its folder is created).
    top : int
        How many of the best placements are numbered.

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    a2 = ranking.anchors[:, 1, :]
    m = np.where(np.isfinite(ranking.margin), ranking.margin, np.nan)
    top_m = max(float(np.nanmax(m)), 1.0) if np.any(np.isfinite(m)) else 1.0
    norm = matplotlib.colors.TwoSlopeNorm(vcenter=0.0, vmin=-4.0 * top_m, vmax=top_m)  # clipped below
    sc = ax.scatter(a2[:, 0], a2[:, 1], c=np.maximum(m, -4.0 * top_m), cmap="RdYlGn", norm=norm, s=60,
                    edgecolors="k", linewidths=0.4)  # fmt: skip
    for rank, j in enumerate(ranking.order[:top]):
        xy = (float(a2[j, 0]), float(a2[j, 1]))
        ax.annotate(str(rank + 1), xy, textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax.plot([0.0], [0.0], "k+", ms=12)
    ax.annotate("hip", (0.0, 0.0), textcoords="offset points", xytext=(5, -10), fontsize=8)
    fig.colorbar(sc, ax=ax, label="worst tension margin [N] (< 0: infeasible; clipped)")
    ax.set(
        xlabel="anchor A2 x [m] (A1 mirrored)", ylabel="anchor y [m]", title="Anchor placements ranked for the demand"
    )
    ax.grid(True, alpha=0.3)
    return save_figure(fig, stem)


def plot_session(record: SessionRecord, stem: Path) -> list[Path]:
    """A simulated session: side bending against the plan, traction and cable tensions per trial.

    Time runs over the whole session; a protective stop is marked with a red line.

    Parameters
    ----------
    record : SessionRecord
        A session of :func:`tractionlab.run_session`.
    stem : pathlib.Path
        The files' path without suffix (its folder is created).

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG written.
    """
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True, constrained_layout=True)
    for tr, start in zip(record.trials, record.trial_starts, strict=True):
        t = start + tr.t
        axes[0].plot(t, to_deg(tr.gamma_d), color="0.6", lw=1.0)
        axes[0].plot(t, to_deg(tr.x[:, 0]), color="C0", lw=1.0)
        axes[1].plot(t[:-1], tr.traction, color="C1", lw=1.0)
        axes[2].plot(t[:-1], tr.tensions[:, 0], color="C2", lw=1.0)
        axes[2].plot(t[:-1], tr.tensions[:, 1], color="C3", lw=1.0)
        if tr.stopped:
            for ax in axes:
                ax.axvline(t[tr.stop_index], color="red", lw=1.2)
    p = record.prescription
    axes[0].axhline(to_deg(p.limits.side_bending), color="k", ls=":", lw=0.8)
    axes[0].axhline(-to_deg(p.limits.side_bending), color="k", ls=":", lw=0.8)
    axes[1].axhline(p.traction.maximum, color="k", ls=":", lw=0.8)
    axes[0].set(ylabel="gamma [deg]", title="Side bending (blue) and the plan (grey); dotted: the patient's limits")
    axes[1].set(ylabel="traction [N]", title="Traction on the spine; dotted: the prescribed maximum")
    axes[2].set(xlabel="session time [s]", ylabel="tension [N]", title="Cable tensions (cable 1, cable 2)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return save_figure(fig, stem)
