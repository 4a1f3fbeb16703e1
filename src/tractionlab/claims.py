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
        The verdict (False when untested).
    evidence : str
        The numbers behind the verdict.
    tested : bool
        False when the data cannot test the claim (e.g. one trial to judge a trend).
    """

    key: str
    statement: str
    criterion: str
    passed: bool
    evidence: str
    tested: bool = True

    @property
    def verdict(self) -> str:
        """``"PASS"``, ``"FAIL"``, or ``"UNTESTED"`` when the data cannot test the claim."""
        if not self.tested:
            return "UNTESTED"
        return "PASS" if self.passed else "FAIL"


def _series(results: Mapping[str, Any], study: str, variant: str, output: str = "mse_x1") -> list[float]:
    try:
        values = results["studies"][study][variant][output]
    except (KeyError, TypeError):
        raise KeyError(f"results.json has no studies.{study}.{variant}.{output}") from None
    return [float(x) for x in values]


def _fmt(values: list[float]) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in values) + "]"


def _untested(key: str, statement: str, criterion: str, why: str) -> Claim:
    return Claim(key, statement, criterion, False, why, tested=False)


def _mse_falls(results: Mapping[str, Any]) -> Claim:
    statement = "With the full CILC the tracking error and its MSE fall from trial to trial and converge (Figures 6-7)."
    criterion = (
        "For x1 and x2, every trial either sets a new lowest MSE or lies inside the floor band: no higher than "
        "the largest MSE of the trials run after the last one with the learned feedforward frozen (fresh "
        "initial-state error and noise, which no learning can remove); and the last trial is below the first."
    )
    passed = True
    parts = []
    for output in ("mse_x1", "mse_x2"):
        mse = _series(results, "convergence", "cilc", output)
        if len(mse) < 2:
            return _untested("mse_falls", statement, criterion, f"{len(mse)} trial: no trend to judge")
        try:
            floor = [float(x) for x in results["noise_floor"][output]]
        except (KeyError, TypeError):
            raise KeyError(f"results.json has no noise_floor.{output}") from None
        top = max(floor)
        bad = [i + 1 for i in range(1, len(mse)) if not (mse[i] < min(mse[:i]) or mse[i] <= top)]
        ratio = mse[0] / mse[-1] if mse[-1] > 0 else float("inf")
        passed = passed and not bad and ratio > 1.0
        text = f"{output[-2:]}: MSE per trial {_fmt(mse)}, first/last = {ratio:.3g}, floor band up to {top:.3g}"
        if bad:
            text += f", above the band without a new low at trial(s) {bad}"
        parts.append(text)
    return Claim("mse_falls", statement, criterion, passed, "; ".join(parts))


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
    statement = "PID performs the same in every trial: it does not improve from trial to trial (Figure 10)."
    criterion = (
        "Every trial's MSE of x1 of PID within a factor 2 of its first trial's, up or down (a learning "
        "controller falls by 10x or more in a trial or two; the random draws move PID's MSE by far less)."
    )
    pid = _series(results, "pid", "pid")
    if len(pid) < 2:
        return _untested("pid_no_improvement", statement, criterion, f"{len(pid)} trial: no trend to judge")
    ratios = [x / pid[0] for x in pid] if pid[0] > 0 else [float("inf")]
    passed = all(0.5 <= r <= 2.0 for r in ratios)
    return Claim(
        "pid_no_improvement",
        statement,
        criterion,
        passed,
        f"PID MSE of x1 per trial {_fmt(pid)}; trial / first from {min(ratios):.3g} to {max(ratios):.3g}",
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
    rho = results["convergence_analysis"]["rho_max"]
    rho = float("inf") if rho is None else float(rho)  # results.json writes infinity as null
    return Claim(
        "rho_below_one",
        "The paper's learning gain meets the convergence condition (19): ||I - L C B|| < 1 (eq. 49).",
        "rho_max, the largest rho(k) = ||I - L(k) C B|| over the samples where the gains are not zero (a "
        "ramped gain (1 - exp(-rise k dt)) L makes L(0) = 0: u(0) never learns) and over a band of states "
        "around the reference, below 1.",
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
