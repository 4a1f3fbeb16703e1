"""A patient's progress across sessions: a table for a terminal and a figure.

The figure has three panels over the trials of every session in order: the mean squared
side-bending error of each trial (log scale; a stopped trial, whose horizon was not run, is a
red cross at the bottom), the largest traction at the brace, and the safety events. A dashed
line separates two sessions; a session that started from a stored feedforward is labelled
so. Plotting uses matplotlib's object API (no window, no global state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tractionlab.clinic.records.entries import PatientInfo, SessionInfo, TrialInfo, TrialOutcome
from tractionlab.core.units import to_deg
from tractionlab.core.validation import ValidationError

__all__ = ["History", "plot_history"]


@dataclass(frozen=True)
class History:
    """A patient and their sessions (oldest first), each with its trials.

    Attributes
    ----------
    patient : PatientInfo
    sessions : tuple of SessionInfo
    """

    patient: PatientInfo
    sessions: tuple[SessionInfo, ...]

    @property
    def trials(self) -> tuple[TrialInfo, ...]:
        """Every trial in order, across sessions."""
        return tuple(t for s in self.sessions for t in s.trials)

    def mse(self) -> np.ndarray:
        """The MSE of gamma of every trial in order, rad^2 (NaN for a stopped trial).

        Returns
        -------
        numpy.ndarray
            One value per trial, rad^2, ``(trials,)``.
        """
        return np.array([math.nan if t.mse_gamma is None else t.mse_gamma for t in self.trials], dtype=float)

    def table(self) -> str:
        """The history as lines for a terminal.

        Returns
        -------
        str
            The patient, then per session its trials (MSE in rad^2, errors in deg, traction in N, outcome,
            events).
        """
        p = self.patient
        rows = [
            f"patient {p.id}: {p.sex}, body mass {_num(p.body_mass, 'kg')}, height {_num(p.height, 'm')}; "
            f"{len(self.sessions)} sessions, {len(self.trials)} trials"
        ]
        for s in self.sessions:
            ended = "open (running, or its process died)" if s.ended_at is None else s.outcome.value
            rows.append(f"session {s.id} {s.started_at:%Y-%m-%d %H:%M} UTC, prescription v{s.prescription_version}, "
                        f"{len(s.trials)}/{s.trials_planned} trials, {ended}; {s.start_note}")  # fmt: skip
            rows.append(f"  {'trial':>5} {'MSE [rad^2]':>12} {'RMS [deg]':>10} {'max |e| [deg]':>13} "
                        f"{'max traction [N]':>17}  outcome")  # fmt: skip
            for t in s.trials:
                mse = "-" if t.mse_gamma is None else f"{t.mse_gamma:.3e}"
                outcome = t.outcome.value + (
                    f" -> feedforward v{t.feedforward_version}" if t.feedforward_version else ""
                )
                if t.outcome is TrialOutcome.STOPPED:
                    outcome += f" at {t.stop_time:.3f} s"
                kinds = sorted({ev.kind for ev in t.events})
                rows.append(
                    f"  {t.index + 1:>5} {mse:>12} {to_deg(t.rms_error):>10.4f} {to_deg(t.max_error):>13.4f} "
                    f"{t.max_traction:>17.1f}  {outcome}" + (f"; events: {', '.join(kinds)}" if kinds else "")
                )
        return "\n".join(rows)

    def plot(self, stem: str | Path) -> list[Path]:
        """Write the figure as ``stem.png`` and ``stem.svg`` (see :func:`plot_history`).

        Parameters
        ----------
        stem : str or pathlib.Path
            The files' path without suffix.

        Returns
        -------
        list of pathlib.Path
            The PNG and the SVG.
        """
        return plot_history(self, stem)


def _num(value: float | None, unit: str) -> str:
    return "?" if value is None else f"{value:g} {unit}"


def plot_history(history: History, stem: str | Path) -> list[Path]:
    """The progress figure of a patient (see the module docstring); returns the files written.

    Parameters
    ----------
    history : History
        The patient's history (at least one trial).
    stem : str or pathlib.Path
        The files' path without suffix.

    Returns
    -------
    list of pathlib.Path
        The PNG and the SVG.
    """
    from matplotlib.figure import Figure

    if not isinstance(history, History):
        raise ValidationError("history", history, "a records History")
    trials = history.trials
    if not trials:
        raise ValidationError("patient", history.patient.id, "a patient with at least one recorded trial")
    fig = Figure(figsize=(9.0, 7.0), layout="constrained")
    ax_mse, ax_trac, ax_ev = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 1.3])
    x0 = 1
    finite = history.mse()[np.isfinite(history.mse())]
    floor = float(np.min(finite)) / 3 if finite.size else 1e-12
    colors = [f"C{i % 10}" for i in range(len(history.sessions))]
    for s, color in zip(history.sessions, colors, strict=True):
        xs = np.arange(x0, x0 + len(s.trials))
        mse = np.array([math.nan if t.mse_gamma is None else t.mse_gamma for t in s.trials], dtype=float)
        label = f"session {s.id}" + ("" if s.start_feedforward_id is None else " (from the stored feedforward)")
        ax_mse.semilogy(xs, mse, "o-", color=color, label=label)
        stopped = xs[[t.outcome is TrialOutcome.STOPPED for t in s.trials]]
        ax_mse.plot(stopped, np.full(stopped.shape, floor), "x", color="red", ms=9, mew=2)
        ax_trac.plot(xs, [t.max_traction for t in s.trials], "s-", color=color, ms=4)
        ax_ev.bar(xs, [len(t.events) for t in s.trials], color=["red" if t.outcome is TrialOutcome.STOPPED else color
                                                               for t in s.trials])  # fmt: skip
        if x0 > 1:
            for ax in (ax_mse, ax_trac, ax_ev):
                ax.axvline(x0 - 0.5, color="0.5", ls="--", lw=0.8)
        x0 += len(s.trials)
    ax_mse.set(ylabel="MSE of gamma [rad^2]", title=f"Patient {history.patient.id}: tracking error across sessions")
    ax_mse.legend(fontsize=8, loc="upper right")
    ax_trac.set(ylabel="max traction at the brace [N]", ylim=(0.0, 1.15 * max(t.max_traction for t in trials) + 1.0))
    ax_ev.set(ylabel="safety events", xlabel="trial (all sessions in order; red: protective stop)",
              ylim=(0.0, max(1, max(len(t.events) for t in trials)) * 1.15))  # fmt: skip
    ax_ev.yaxis.get_major_locator().set_params(integer=True)
    ax_ev.set_xlim(0.5, x0 - 0.5)
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    fig.savefig(paths[0], dpi=130)
    fig.savefig(paths[1])
    return paths
