"""The paper's claims about its simulation studies, checked against the data.

Each check reads only the ``results.json`` layout (the dictionary :func:`tractionlab.paper.studies.reproduce`
writes), so a doctored result changes its verdict. A claim the data do not support is reported as
FAIL; no check has a tolerance chosen to make it pass. The criteria are stated with the verdict.
"""

from __future__ import annotations

import math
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
        "For x1 and x2, the MSE above the floor (excess = MSE - noise_floor, the MSE of the same trial, same "
        "initial-state error and noise, with the final learned feedforward frozen) falls in every trial until it "
        "is below 1 % of the first trial's excess, and stays below that."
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
        if len(floor) != len(mse):
            raise KeyError(f"results.json's noise_floor.{output} has {len(floor)} values for {len(mse)} trials")
        excess = [m - f for m, f in zip(mse, floor, strict=True)]
        small = 0.01 * excess[0]
        bad = []
        for i in range(1, len(excess)):
            converged = abs(excess[i]) <= small
            falling = excess[i] < excess[i - 1] and not any(abs(e) <= small for e in excess[:i])
            if not (converged or falling):
                bad.append(i + 1)
        passed = passed and excess[0] > 0 and not bad
        text = f"{output[-2:]}: MSE above the floor per trial {_fmt(excess)} (1 % of the first: {small:.2g})"
        if bad:
            text += f", neither falling nor converged at trial(s) {bad}"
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
        "The least-squares trend of log(MSE of x1) of PID over the trials changes it by less than a factor 2 "
        "from the first trial to the last, either way (a learning controller changes it by 10x or more; one "
        "unlucky trial's initial error does not make a trend)."
    )
    pid = _series(results, "pid", "pid")
    if len(pid) < 3:
        return _untested("pid_no_improvement", statement, criterion, f"{len(pid)} trial(s): no trend to judge")
    if min(pid) <= 0:
        return Claim("pid_no_improvement", statement, criterion, False, f"PID MSE of x1 {_fmt(pid)}: not positive")
    n = len(pid)
    xs = list(range(n))
    logs = [math.log(x) for x in pid]
    xm, ym = sum(xs) / n, sum(logs) / n
    slope = sum((x - xm) * (y - ym) for x, y in zip(xs, logs, strict=True)) / sum((x - xm) ** 2 for x in xs)
    change = math.exp(slope * (n - 1))
    return Claim(
        "pid_no_improvement",
        statement,
        criterion,
        0.5 < change < 2.0,
        f"PID MSE of x1 per trial {_fmt(pid)}; trend first to last x{change:.3g}",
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
        "ramped gain (1 - exp(-rate k dt)) L makes L(0) = 0: u(0) never learns) and over a band of states "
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
