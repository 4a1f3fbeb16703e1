"""Figures of a sweep's summary: convergence per gain point, trials to converge, final error vs body.

Each figure is a :class:`matplotlib.figure.Figure` (no pyplot state, no window), saved as PNG
atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from tractionlab.core.files import atomic_open
from tractionlab.core.units import to_deg
from tractionlab.sweep.summary import Outcome, SweepSummary

__all__ = ["plot_sweep"]


def _save(fig: Figure, path: Path) -> Path:
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=120, bbox_inches="tight")
    return path


def _convergence(summary: SweepSummary) -> Figure:
    fig = Figure(figsize=(7.5, 3.6), layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(len(summary.gains))
    ax.bar(x - 0.2, [100 * g.converged for g in summary.gains], 0.4, label="converged (simulated)")
    pred = [100 * g.predicted_converge if g.analysed else np.nan for g in summary.gains]
    ax.bar(x + 0.2, pred, 0.4, label="predicted (analyze_convergence)", color="tab:gray")
    for xi, g in zip(x, summary.gains, strict=True):
        if g.analysed:
            ax.annotate(f"theory right {100 * g.theory_right:.0f} %", (xi, 102), ha="center", fontsize=8)
    ax.set_xticks(x, [g.label for g in summary.gains], rotation=15, ha="right", fontsize=8)
    ax.set_ylabel("share of the population, %")
    ax.set_ylim(0, 112)
    ax.set_title(f"{summary.name}: {summary.patients} patients, RMS <= {summary.rms_tolerance_deg:g} deg")
    ax.legend(loc="center right", fontsize=8)
    return fig


def _trials(summary: SweepSummary) -> Figure:
    fig = Figure(figsize=(6.5, 3.6), layout="constrained")
    ax = fig.add_subplot()
    t = summary.table
    bins = list(np.arange(0.5, summary.trials + 1.5))
    for g in summary.gains:
        mask = (t.columns["gain_label"] == g.label) & (t.outcome == Outcome.CONVERGED.value)
        ax.hist(t.trials_to_converge[mask], bins=bins, histtype="step", linewidth=1.5, label=g.label)
    ax.set_xlabel("trials to converge")
    ax.set_ylabel("patients")
    ax.legend(fontsize=8)
    return fig


def _final_error(summary: SweepSummary) -> Figure:
    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    t = summary.table
    axes = fig.subplots(1, 2, sharey=True)
    for ax, key, label in ((axes[0], "body_mass", "body mass, kg"), (axes[1], "height", "height, m")):
        for g in summary.gains:
            mask = t.columns["gain_label"] == g.label
            ax.scatter(t.columns[key][mask], to_deg(t.final_rms[mask]), s=6, alpha=0.6, label=g.label)
        ax.axhline(summary.rms_tolerance_deg, color="k", linewidth=0.8, linestyle="--")
        ax.set_xlabel(label)
        ax.set_yscale("log")
    axes[0].set_ylabel("final RMS error of gamma, deg")
    axes[1].legend(fontsize=7, loc="upper right")
    return fig


def plot_sweep(summary: SweepSummary, folder: str | os.PathLike[str]) -> list[Path]:
    """Write ``convergence.png``, ``trials_to_converge.png`` and ``final_error.png`` into ``folder``.

    Parameters
    ----------
    summary : SweepSummary
        From :func:`summarize`.
    folder : str or os.PathLike
        The sweep's output folder.

    Returns
    -------
    list of pathlib.Path
        The three PNG files.
    """
    p = Path(folder)
    return [
        _save(_convergence(summary), p / "convergence.png"),
        _save(_trials(summary), p / "trials_to_converge.png"),
        _save(_final_error(summary), p / "final_error.png"),
    ]
