"""Summaries of a sweep, read back from its Parquet files: who converges, how fast, and was the theory right.

Per run (patient x controller x gain point), from the tracking MSE of ``gamma`` per trial:

* **outcome** (:class:`Outcome`): ``converged`` when the RMS tracking error is at or below the
  sweep's ``rms_tolerance`` from some trial to the last; ``diverged`` when the last trial's MSE is
  not finite or more than :data:`DIVERGED_GROWTH` times the first trial's (the RMS error has
  doubled); ``not_converged`` otherwise;
* **trials to converge**: the first trial from which it stays at or below the tolerance;
* **the theory's prediction**: :func:`tractionlab.analyze_convergence`'s code for the patient's
  model and the gain point: ``monotonic`` or ``transient`` predict convergence, ``diverges`` and
  ``no_learning`` predict none. It is *right* when it predicted convergence and the run converged,
  or predicted none and the run did not. The theory speaks of the feedforward after infinitely
  many trials, the outcome of the tracking error after the sweep's trials: a slow convergence
  that has not reached the tolerance yet counts as a miss of the theory.

Per gain point: the share of the population that converges, the trials to converge, the final
RMS error, the worst patients with their parameters, and how often the theory was right.
"""

from __future__ import annotations

import enum
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tractionlab.core.files import write_text_atomic
from tractionlab.core.units import to_deg
from tractionlab.sweep.spec import SweepSpec
from tractionlab.sweep.store import read_results

__all__ = ["GainSummary", "Outcome", "RunTable", "SweepSummary", "run_table", "summarize"]

#: Codes of analyze_convergence that predict convergence.
PREDICTS_CONVERGENCE = ("monotonic", "transient")
#: A run whose last trial's MSE exceeds its first trial's by this factor has diverged.
DIVERGED_GROWTH = 4.0
#: The per-patient columns kept in a run table.
PATIENT_COLUMNS = ("patient", "sex", "body_mass", "height", "spine_stiffness", "disturbance_level",
                   "leg_mass", "leg_inertia")  # fmt: skip


class Outcome(enum.StrEnum):
    """What a run did over the sweep's trials (see the module docstring)."""

    CONVERGED = "converged"
    NOT_CONVERGED = "not_converged"
    DIVERGED = "diverged"


@dataclass(frozen=True, eq=False)
class RunTable:
    """One row per run (patient x controller x gain point), as columns ``(runs,)``.

    Attributes
    ----------
    columns : dict of str to numpy.ndarray
        The patient's parameters, ``controller``, ``gain``, ``gain_label``, ``theory`` and the
        analysis' numbers, and ``mse`` ``(runs, trials)`` (tracking MSE of gamma, rad^2).
    outcome : numpy.ndarray
        :class:`Outcome` values.
    trials_to_converge : numpy.ndarray
        First trial (1 ..) from which the RMS error stays within the tolerance; 0 where never.
    final_rms : numpy.ndarray
        RMS tracking error of gamma in the last trial, rad.
    """

    columns: dict[str, np.ndarray]
    outcome: np.ndarray
    trials_to_converge: np.ndarray
    final_rms: np.ndarray

    @property
    def predicted(self) -> np.ndarray:
        """1: the theory predicts convergence, 0: it does not, -1: not analysed."""
        code = self.columns["theory"]
        out = np.where(np.isin(code, PREDICTS_CONVERGENCE), 1, 0)
        return np.where(code == "", -1, out)


def run_table(columns: dict[str, np.ndarray], rms_tolerance: float) -> RunTable:
    """Group the trial rows of a sweep into runs, and judge each run.

    Parameters
    ----------
    columns : dict of str to numpy.ndarray
        The rows of :func:`read_results`.
    rms_tolerance : float
        The final RMS error of a converged run, rad.

    Returns
    -------
    RunTable
        One row per run: its outcome, final RMS error (rad) and trials to converge.
    """
    _ctrl_names, ctrl_idx = np.unique(columns["controller"], return_inverse=True)
    order = np.lexsort((columns["trial"], columns["gain"], ctrl_idx, columns["patient"]))
    trials = int(columns["trial"].max())
    n_runs = order.size // trials
    first = order.reshape(n_runs, trials)[:, 0]
    if not np.array_equal(
        columns["trial"][order].reshape(n_runs, trials), np.tile(np.arange(1, trials + 1), (n_runs, 1))
    ):
        raise ValueError("the chunk files do not hold every trial of every run once")  # pragma: no cover - damaged
    mse = columns["mse_x1"][order].reshape(n_runs, trials)
    keep = (*PATIENT_COLUMNS, "controller", "gain", "gain_label", "theory", "spectral_radius", "norm_2", "rho_max")
    cols = {k: columns[k][first] for k in keep} | {"mse": mse}
    tol2 = rms_tolerance * rms_tolerance
    within = np.isfinite(mse) & (mse <= tol2)
    stays = np.flip(np.logical_and.accumulate(np.flip(within, axis=1), axis=1), axis=1)  # within from j to the end
    converged = stays[:, -1]
    trials_to = np.where(converged, np.argmax(stays, axis=1) + 1, 0)
    diverged = ~np.isfinite(mse[:, -1]) | (mse[:, -1] > DIVERGED_GROWTH * mse[:, 0])
    outcome = np.where(converged, Outcome.CONVERGED.value,
                       np.where(diverged, Outcome.DIVERGED.value, Outcome.NOT_CONVERGED.value))  # fmt: skip
    return RunTable(columns=cols, outcome=outcome, trials_to_converge=trials_to, final_rms=np.sqrt(mse[:, -1]))


@dataclass(frozen=True)
class GainSummary:
    """The population's results for one gain point (RMS errors in degrees).

    ``theory_right`` is the share of the analysed runs whose prediction was right (NaN if none
    was analysed); ``worst`` lists the runs of the largest final error with the patient's
    parameters.
    """

    label: str
    runs: int
    converged: float
    diverged: float
    trials_to_converge_median: float
    trials_to_converge_p90: float
    final_rms_deg_median: float
    final_rms_deg_p95: float
    final_rms_deg_max: float
    analysed: int
    predicted_converge: float
    theory_right: float
    confusion: dict[str, dict[str, int]]
    worst: list[dict[str, Any]]


def _gain_summary(table: RunTable, mask: np.ndarray, worst: int) -> GainSummary:
    c = table.columns
    conv = table.outcome[mask] == Outcome.CONVERGED.value
    t = table.trials_to_converge[mask][conv]
    rms = to_deg(table.final_rms[mask])
    finite = rms[np.isfinite(rms)]
    pred = table.predicted[mask]
    analysed = pred >= 0
    right = (pred[analysed] == 1) == conv[analysed]
    confusion: dict[str, dict[str, int]] = {}
    for code, out in zip(c["theory"][mask][analysed], table.outcome[mask][analysed], strict=True):
        confusion.setdefault(str(code), {}).setdefault(str(out), 0)
        confusion[str(code)][str(out)] += 1
    idx = np.flatnonzero(mask)
    bad = idx[np.argsort(np.nan_to_num(table.final_rms[idx], nan=np.inf))[::-1][:worst]]
    rows = [{**{k: _plain(c[k][i]) for k in PATIENT_COLUMNS}, "final_rms_deg": _plain(to_deg(table.final_rms[i])),
             "outcome": str(table.outcome[i]), "theory": str(c["theory"][i])} for i in bad]  # fmt: skip

    def q(x: np.ndarray, p: float) -> float:
        return float(np.percentile(x, p)) if x.size else math.nan

    return GainSummary(
        label=str(c["gain_label"][idx[0]]), runs=int(mask.sum()), converged=float(conv.mean()),
        diverged=float(np.mean(table.outcome[mask] == Outcome.DIVERGED.value)),
        trials_to_converge_median=q(t, 50), trials_to_converge_p90=q(t, 90), final_rms_deg_median=q(finite, 50),
        final_rms_deg_p95=q(finite, 95), final_rms_deg_max=float(np.max(rms)) if rms.size else math.nan,
        analysed=int(analysed.sum()),
        predicted_converge=float(np.mean(pred[analysed] == 1)) if analysed.any() else math.nan,
        theory_right=float(right.mean()) if right.size else math.nan, confusion=confusion, worst=rows,
    )  # fmt: skip


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    return x


@dataclass(frozen=True, eq=False)
class SweepSummary:
    """A sweep's results per gain point, and its run table."""

    name: str
    patients: int
    trials: int
    rms_tolerance_deg: float
    gains: list[GainSummary]
    table: RunTable

    def markdown(self) -> str:
        """The summary as Markdown tables.

        Returns
        -------
        str
            The per-gain table and the worst runs (errors in deg).
        """
        lines = [f"# Sweep {self.name}: {self.patients} patients, {self.trials} trials",
                 "", f"Converged: RMS tracking error of gamma at or below {self.rms_tolerance_deg:g} deg from some "
                 "trial to the last. Theory: `analyze_convergence` predicts convergence (`monotonic`, `transient`) "
                 "or not (`diverges`, `no_learning`); right = prediction matches the outcome.", "",
                 "| gain point | runs | converged | diverged | trials to converge (median, p90) "
                 "| final RMS deg (median, p95, max) | theory right |",
                 "| --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
        for g in self.gains:
            theory = "not analysed" if g.analysed == 0 else f"{g.theory_right:.1%} of {g.analysed}"
            lines.append(
                f"| {g.label} | {g.runs} | {g.converged:.1%} | {g.diverged:.1%} | {g.trials_to_converge_median:g}, "
                f"{g.trials_to_converge_p90:g} | {g.final_rms_deg_median:.3g}, {g.final_rms_deg_p95:.3g}, "
                f"{g.final_rms_deg_max:.3g} | {theory} |"
            )
        for g in self.gains:
            lines += ["", f"## {g.label}", "", f"Theory x outcome: {json.dumps(g.confusion, sort_keys=True)}", "",
                      "| patient | sex | body mass kg | height m | leg inertia kg m^2 | disturbance level "
                      "| final RMS deg | outcome | theory |", "|" + " --- |" * 9]  # fmt: skip
            for w in g.worst:
                lines.append(
                    f"| {w['patient']} | {w['sex']} | {w['body_mass']:.1f} | {w['height']:.2f} "
                    f"| {w['leg_inertia']:.3g} | {w['disturbance_level']:.2f} | {w['final_rms_deg']:.3g} "
                    f"| {w['outcome']} | {w['theory'] or '-'} |"
                )
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict[str, Any]:
        """The summary as plain data (JSON).

        Returns
        -------
        dict
            Numbers, strings and lists, ready for :func:`json.dumps`.
        """
        return {"name": self.name, "patients": self.patients, "trials": self.trials,
                "rms_tolerance_deg": self.rms_tolerance_deg, "gains": [asdict(g) for g in self.gains]}  # fmt: skip

    def write(self, folder: str | os.PathLike[str]) -> list[Path]:
        """Write ``summary.md`` and ``summary.json`` into ``folder`` (atomically).

        Parameters
        ----------
        folder : str or os.PathLike
            The sweep's folder.

        Returns
        -------
        list of pathlib.Path
            The two files.
        """
        p = Path(folder)
        text = json.dumps(self.to_dict(), indent=2, default=_plain, allow_nan=True) + "\n"
        return [write_text_atomic(p / "summary.md", self.markdown()), write_text_atomic(p / "summary.json", text)]


def summarize(spec: SweepSpec, folder: str | os.PathLike[str], worst: int = 5) -> SweepSummary:
    """Summarise the Parquet files of ``folder`` (every chunk written so far) for ``spec``.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    folder : str or os.PathLike
        The sweep's output folder.
    worst : int
        How many of the worst runs to list.

    Returns
    -------
    SweepSummary
        The per-gain outcomes and the worst runs.
    """
    table = run_table(read_results(folder), spec.rms_tolerance)
    c = table.columns
    gains = []
    for point in spec.points:
        mask = (c["controller"] == point.controller) & (c["gain"] == point.index)
        if mask.any():
            gains.append(_gain_summary(table, mask, worst))
    return SweepSummary(
        name=spec.name, patients=int(np.unique(c["patient"]).size), trials=spec.trials,
        rms_tolerance_deg=float(to_deg(spec.rms_tolerance)), gains=gains, table=table,
    )  # fmt: skip
