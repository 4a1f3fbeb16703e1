"""The paper's claims about its simulation studies, checked against the data.

Each check reads only the ``results.json`` layout (the dictionary :func:`tractionlab.studies.reproduce`
writes), so a doctored result changes its verdict. A claim the data do not support is reported as
FAIL; no check has a tolerance chosen to make it pass. The criteria are stated with the verdict.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["CLAIMS", "Claim", "check_claims"]


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and its verdict on the data.

    Attributes
    ----------
    key : str
        Short identifier (``"mse_falls"``).
    statement : str
        What the paper says.
    criterion : str
        How the data are tested.
    passed : bool
        The verdict.
    evidence : str
        The numbers behind the verdict.
    """

    key: str
    statement: str
    criterion: str
    passed: bool
    evidence: str

    @property
    def verdict(self) -> str:
        """``"PASS"`` or ``"FAIL"``."""
        return "PASS" if self.passed else "FAIL"


def _series(results: Mapping[str, Any], study: str, variant: str, output: str = "mse_x1") -> list[float]:
    try:
        values = results["studies"][study][variant][output]
    except (KeyError, TypeError):
        raise KeyError(f"results.json has no studies.{study}.{variant}.{output}") from None
    return [float(x) for x in values]


def _fmt(values: list[float]) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in values) + "]"


def _mse_falls(results: Mapping[str, Any]) -> Claim:
    passed = True
    parts = []
    for output in ("mse_x1", "mse_x2"):
        mse = _series(results, "convergence", "cilc", output)
        # The scatter that the non-repeating parts (fresh initial-state error and noise in each
        # trial) give a loop that does not learn, with the same draws: feedback only.
        fb = _series(results, "structures", "feedback_only", output)
        scatter = max(fb) - min(fb)
        rises = [(i + 2, mse[i + 1] - mse[i]) for i in range(len(mse) - 1) if not mse[i + 1] < mse[i]]
        beyond = [(t, d) for t, d in rises if d > scatter]
        ratio = mse[0] / mse[-1] if mse[-1] > 0 else float("inf")
        passed = passed and len(mse) >= 2 and not beyond and ratio > 1.0
        text = f"{output[-2:]}: MSE per trial {_fmt(mse)}, first/last = {ratio:.3g}"
        if rises:
            text += ", rises at trial(s) " + ", ".join(f"{t} (+{d:.2g})" for t, d in rises)
        parts.append(text + f", scatter without learning {scatter:.2g}")
    return Claim(
        "mse_falls",
        "With the full CILC the tracking error and its MSE fall from trial to trial and converge (Figures 6-7).",
        "For x1 and x2: MSE lower in every trial than in the one before, except for rises no larger than the "
        "trial-to-trial scatter (max - min) that the same random draws give the feedback alone, which does not "
        "learn; and lower in the last trial than in the first.",
        passed,
        "; ".join(parts),
    )


def _full_cilc_smallest(results: Mapping[str, Any]) -> Claim:
    def mean(variant: str) -> float:
        values = _series(results, "structures", variant)
        return sum(values) / len(values)

    full = mean("cilc")
    others = {k: mean(k) for k in ("feedback_only", "paper_L0", "no_lambda", "no_previous_error")}
    worse = [k for k, x in others.items() if not full < x]
    evidence = "mean MSE of x1 over the trials: " + ", ".join(
        f"{k} {x:.3g}" for k, x in {"cilc": full, **others}.items()
    )
    return Claim(
        "full_cilc_smallest",
        "The proposed CILC with all its gains has the smallest MSE of the structures (Figure 8).",
        "Mean over the trials of the MSE of x1 (the area under each curve of Figure 8) lowest for the full CILC, "
        "against feedback only, L = 0 with L3 = 0, lambda = 0 with L3 = 0, and L3 = 0.",
        not worse,
        evidence + (f"; not below: {worse}" if worse else ""),
    )


def _previous_error_first_trial(results: Mapping[str, Any]) -> Claim:
    full = _series(results, "structures", "cilc")
    no_prev = _series(results, "structures", "no_previous_error")
    better = [i + 1 for i in range(min(len(full), len(no_prev))) if full[i] < no_prev[i]]
    return Claim(
        "previous_error_first_trial",
        "Using the previous time-index error in the feedback (L3) improves tracking, the first trial included.",
        "MSE of x1 in trial 1 lower with L3 than with L3 = 0 (the trials where it is lower are listed).",
        full[0] < no_prev[0],
        f"trial-1 MSE of x1: with L3 {full[0]:.3g}, L3 = 0 {no_prev[0]:.3g}; lower with L3 in trials {better}",
    )


def _pid_no_improvement(results: Mapping[str, Any]) -> Claim:
    pid = _series(results, "pid", "pid")
    change = (pid[-1] - pid[0]) / pid[0] if pid[0] > 0 else 0.0
    return Claim(
        "pid_no_improvement",
        "PID performs the same in every trial: it does not improve from trial to trial (Figure 10).",
        "Last-trial MSE of x1 of PID at least 90 % of its first-trial MSE.",
        pid[-1] >= 0.9 * pid[0],
        f"PID MSE of x1 per trial {_fmt(pid)}; change first to last {100 * change:+.1f} %",
    )


def _cilc_beats_pid(results: Mapping[str, Any]) -> Claim:
    cilc = _series(results, "pid", "cilc")[-1]
    pid = _series(results, "pid", "pid")[-1]
    return Claim(
        "cilc_beats_pid",
        "The proposed controller is more efficient than PID (Figure 10).",
        "Last-trial MSE of x1 of the CILC below that of PID.",
        cilc < pid,
        f"last-trial MSE of x1: CILC {cilc:.3g}, PID {pid:.3g} (ratio {pid / cilc if cilc > 0 else float('inf'):.3g})",
    )


def _rho_below_one(results: Mapping[str, Any]) -> Claim:
    rho = float(results["convergence_analysis"]["rho_max"])
    return Claim(
        "rho_below_one",
        "The paper's learning gain meets the convergence condition (19): ||I - L C B|| < 1 (eq. 49).",
        "rho_max, the largest rho(k) over the horizon and a band of states around the reference, below 1.",
        rho < 1.0,
        f"rho_max = {rho:.4f}",
    )


#: The checks, in report order.
CLAIMS: tuple[Callable[[Mapping[str, Any]], Claim], ...] = (
    _rho_below_one,
    _mse_falls,
    _full_cilc_smallest,
    _previous_error_first_trial,
    _pid_no_improvement,
    _cilc_beats_pid,
)


def check_claims(results: Mapping[str, Any]) -> list[Claim]:
    """Every claim of :data:`CLAIMS` checked against a ``results.json`` dictionary."""
    return [check(results) for check in CLAIMS]
