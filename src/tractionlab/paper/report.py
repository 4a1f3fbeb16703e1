"""The reproduction report (Markdown): scenario, convergence analysis, claims, figures, tables."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from tractionlab.paper.claims import Claim

__all__ = ["render_report"]

#: Human-readable names of the variants of results.json.
VARIANT_LABELS = {
    "cilc": "full CILC",
    "feedback_only": "feedback only (L = 0, lambda = 0, L3 = 0)",
    "paper_L0": "L = 0, L3 = 0, lambda as before (the paper's text read literally)",
    "no_lambda": "lambda = 0, L3 = 0",
    "no_previous_error": "L3 = 0",
    "pid": "PID",
}

STUDY_TITLES = {
    "convergence": "Study 1 (Figures 6-7): the CILC over the trials",
    "structures": "Study 2 (Figure 8): CILC structures",
    "learning_gains": "Study 3 (Figure 9): learning gains L(k)",
    "pid": "Figure 10: CILC against PID",
}


def _cell(text: str) -> str:
    """A Markdown table cell: a ``|`` inside it (as in ``||I - L C B||``) is escaped."""
    return str(text).replace("|", "\\|")


def _label(variant: str) -> str:
    return _cell(VARIANT_LABELS.get(variant, variant))


def _mse_table(study: Mapping[str, Any], output: str) -> list[str]:
    variants = list(study)
    trials = max(len(study[v][output]) for v in variants)
    head = "| trial | " + " | ".join(_label(v) for v in variants) + " |"
    rows = [head, "|" + " --- |" * (len(variants) + 1)]
    for i in range(trials):
        cells = [f"{study[v][output][i]:.4g}" if i < len(study[v][output]) else "" for v in variants]
        rows.append(f"| {i + 1} | " + " | ".join(cells) + " |")
    return rows


def _header(results: Mapping[str, Any], claims: Sequence[Claim], beyond_device: Sequence[str]) -> list[str]:
    sim = results["scenario"]["simulation"]
    lines = [
        "# tractionlab: reproduction of the paper's simulation studies",
        "",
        f"tractionlab {results.get('version', '?')}, seed {results['scenario']['seed']}, {sim['trials']} trials of "
        f"{sim['duration']:g} s at dt = {sim['dt']:g} s, extension alpha = {sim['alpha_deg']:g} deg, "
        f"plant: {sim['plant']}. Wall time {results.get('wall_time_s', float('nan')):.2f} s.",
        "",
    ]
    if beyond_device:
        lines += [
            "> **BEYOND THE DEVICE'S BOUNDS.** This scenario studies values the device cannot reach "
            "(`beyond_device_bounds = true`); these results are not those of the device:",
            *(f"> - {text}" for text in beyond_device),
            "",
        ]
    lines += [
        "## The paper's claims, checked against these data",
        "",
        "| claim | criterion | verdict | evidence |",
        "| --- | --- | --- | --- |",
    ]
    for c in claims:
        lines.append(f"| {_cell(c.statement)} | {_cell(c.criterion)} | **{c.verdict}** | {_cell(c.evidence)} |")
    return lines


def _convergence(ca: Mapping[str, Any]) -> list[str]:
    rho = float("inf") if ca["rho_max"] is None else ca["rho_max"]
    lines = [
        "",
        "## Convergence analysis (before any trial runs)",
        "",
        f"- rho(k) = ||I - L(k) C B(X, k)|| of eq. (19) along the reference and over a band around it: "
        f"max {rho:.4f} over the samples that learn "
        "(for the robot rho(k) = |1 - l2(k) dt / I| with the "
        "ramped gain l2(k); eq. 49's 0.907 for the paper's numbers is its value once the gain has ramped in).",
    ]
    for key, text in (
        ("spectral_radius", "spectral radius of the lifted trial-to-trial error map"),
        ("norm_2", "its 2-norm"),
        ("max_transient_growth", "largest transient growth over the trials, max_j ||T^j||"),
    ):
        if key in ca and ca[key] is not None:
            lines.append(f"- {text}: {ca[key]:.6g}")
    if ca.get("verdict"):
        lines.append(f"- verdict: **{ca['verdict']}**")
    if ca.get("notes"):
        lines.append(f"- {ca['notes']}")
    return lines


#: Captions of the figures, by key.
CAPTIONS = {
    "fig6": "Figure 6: tracking error and MSE of x1 (side bending) over the trials, full CILC.",
    "fig7": "Figure 7: tracking error and MSE of x2 (side-bending rate) over the trials, full CILC.",
    "fig8": "Figure 8: MSE of x1 per trial for the CILC structures.",
    "fig9": "Figure 9: MSE of x1 per trial for the learning gains L(k).",
    "fig10": "Figure 10: MSE of x1 per trial, CILC against PID.",
}


def _figures_and_tables(results: Mapping[str, Any], figures: Mapping[str, str]) -> list[str]:
    lines = ["", "## Figures", ""]
    for key, caption in CAPTIONS.items():
        if key in figures:
            lines += [f"![{caption}]({figures[key]})", "", f"*{caption}*", ""]
    lines += ["## Per-trial MSE of every variant", ""]
    for study_key, study in results["studies"].items():
        lines += [f"### {STUDY_TITLES.get(study_key, study_key)}", ""]
        for output, unit in (("mse_x1", "rad^2"), ("mse_x2", "(rad/s)^2")):
            lines += [f"MSE of {output[-2:]} [{unit}]:", "", *_mse_table(study, output), ""]
    return lines


def render_report(
    results: Mapping[str, Any],
    claims: Sequence[Claim],
    figures: Mapping[str, str],
    *,
    choices: Sequence[str],
    warnings: Sequence[str] = (),
    beyond_device: Sequence[str] = (),
) -> str:
    """The Markdown report of a reproduction.

    Parameters
    ----------
    results : the ``results.json`` dictionary.
    claims : the checked claims.
    figures : figure key -> relative path of its PNG (``"fig6"`` ... ``"fig10"``).
    choices : the scenario's choices where the paper is silent, one line each.
    warnings : warnings raised on the way (an implausible leg model, ...).
    beyond_device : the scenario's values beyond the device's bounds, one line each: marked at the top.
    """
    lines = _header(results, claims, beyond_device)
    lines += _convergence(results["convergence_analysis"])
    lines += _figures_and_tables(results, figures)
    lines += ["## Choices where the paper is silent", ""]
    lines += [f"- {c}" for c in choices]
    if warnings:
        lines += ["", "## Warnings", ""]
        lines += [f"- {w}" for w in warnings]
    lines.append("")
    return "\n".join(lines)
