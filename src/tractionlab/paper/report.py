"""The reproduction report (Markdown): scenario, convergence analysis, claims, figures, tables."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from tractionlab.paper.claims import Claim

__all__ = ["render_report", "render_robustness", "robustness_summary", "robustness_table"]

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


# ---------------------------------------------------------------------------------------------
# The robustness study (tractionlab robustness): its own report file, robustness.md
# ---------------------------------------------------------------------------------------------
#: What each outcome of the robustness study means (tractionlab.paper.robustness.classify).
OUTCOME_TEXT = {
    "converged": "the last trial's MSE at most a tenth of the first's (and within 10 times the best)",
    "partial": "it learned, but less than a factor 10 within the trials run",
    "no_learning": "the last trial's MSE at least half the first's (a controller that does not learn)",
    "diverging": "the last trial's MSE an order of magnitude above the best trial's, or rising in each of the "
    "last three trials to more than three times the best: the error rose again",
    "unstable": "the last trial stopped (the leg left the range of motion by more than 5 deg) or diverged",
}


def _g(x: Any) -> str:
    return "-" if x is None else f"{x:.3g}"


def _final(row: Mapping[str, Any]) -> str:
    if row["seeds"] == 1:
        return _g(row["final_mse"])
    low, high = row["final_range"]
    return f"{_g(row['final_mse'])} ({_g(low)}-{_g(high)}, {row['seeds']} seeds)"


def _outcome(row: Mapping[str, Any]) -> str:
    outcomes = row["outcomes"]
    if len(set(outcomes)) == 1:
        return outcomes[0].replace("_", " ")
    return ", ".join(f"{o.replace('_', ' ')} {outcomes.count(o)}/{len(outcomes)}" for o in dict.fromkeys(outcomes))


def robustness_table(rows: Sequence[Mapping[str, Any]], *, true_model: bool = False) -> list[str]:
    """The Markdown table of robustness rows (``RobustnessResult.to_dict()["rows"]``)."""
    head = "| condition | controller | trials | first MSE | final MSE (rad^2) | trials to converge | stops | outcome |"
    head += " predicted (controller's model) | right |"
    rule = "| --- " * 10 + "|"
    if true_model:
        head += " on the true leg: rho, predicted | right |"
        rule += " --- | --- |"
    lines, previous = [head, rule], None
    for r in rows:
        ttc = r["trials_to_converge"]
        first = r["condition"] != previous
        previous = r["condition"]
        cells = [
            f"{r['condition']}: {r['description']}" if first else r["condition"],
            r["controller"].replace("_", " "), str(r["trials"]), _g(r["first_mse"]), _final(r),
            "-" if ttc is None else f"{ttc:g}", f"{r['stops']}/{r['trials'] * r['seeds']}", _outcome(r),
            r["predicted"], "yes" if r["right"] else "**no**",
        ]  # fmt: skip
        if true_model:
            t = r.get("true_model")
            cells += ["-", "-"] if t is None else [f"{_g(t['rho'])}, {t['code']}", "yes" if t["right"] else "**no**"]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


_SHORT = {"converged": "conv.", "partial": "partial", "no_learning": "no learning", "diverging": "**diverging**",
          "unstable": "**unstable**"}  # fmt: skip


def _summary_cell(r: Mapping[str, Any]) -> str:
    outcomes = r["outcomes"]
    what = _SHORT[r["outcome"]] if len(set(outcomes)) == 1 else _outcome(r)
    ttc = r["trials_to_converge"]
    text = f"{_g(r['first_mse'])} -> {_g(r['final_mse'])} ({what}"
    text += f", {ttc:g} trials" if ttc is not None else ""
    text += f", {r['stops']} stops)" if r["stops"] else ")"
    return text


def robustness_summary(rows: Sequence[Mapping[str, Any]], controllers: Sequence[str]) -> list[str]:
    """One line per condition: each controller's first -> final MSE (outcome, trials to converge, stops),
    and in how many of its rows the analysis on the controller's model was right."""
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    names = [c.replace("_", " ") for c in controllers]
    lines = ["| condition | " + " | ".join(names) + " | analysis right |", "| --- " * (len(names) + 2) + "|"]
    for cond in conditions:
        mine = {r["controller"]: r for r in rows if r["condition"] == cond}
        first = next(iter(mine.values()))
        cells = [f"{cond}: {first['description']}"]
        cells += [_summary_cell(mine[c]) if c in mine else "" for c in controllers]
        cells.append(f"{sum(r['right'] for r in mine.values())}/{len(mine)}")
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


def render_robustness(data: Mapping[str, Any], figures: Mapping[str, str]) -> str:
    """The Markdown report of a robustness study (``robustness.md``).

    Parameters
    ----------
    data : the ``robustness.json`` dictionary (``RobustnessResult.to_dict()``).
    figures : ``"mse"`` and ``"boundary"`` -> relative path of the PNG.
    """
    sc, sim = data["scenario"], data["scenario"]["simulation"]
    rows = data["rows"]
    table = [r for r in rows if r["group"] != "boundary"]
    boundary = [r for r in rows if r["group"] == "boundary"]
    lines = [
        "# tractionlab: the robustness study (issue 12)",
        "",
        f"tractionlab {data.get('version', '?')}, scenario seed {sc['seed']}, {sim['trials']} trials of "
        f"{sim['duration']:g} s at dt = {sim['dt']:g} s, alpha = {sim['alpha_deg']:g} deg. {len(data['runs'])} runs "
        f"in {data['wall_s']:.0f} s wall, {data['cpu_s']:.0f} s CPU, {data['jobs']} process(es), load average "
        f"{data['load_average']:.1f} at the end.",
        "",
        "MSE: the true tracking error of the hip's gamma, rad^2, the median over the seeds (range in brackets). "
        "Stops: trials in which the leg left the range of motion by more than 5 deg, of all trials run. "
        "Predicted: tractionlab.analyze_convergence on the controller's model (the paper's Euler model). Outcomes:",
        "",
        *(f"- **{k.replace('_', ' ')}**: {t}" for k, t in OUTCOME_TEXT.items()),
        "",
    ]
    if table:
        controllers = list(dict.fromkeys(r["controller"] for r in table))
        lines += ["## The controllers on each plant", "", "In short (first -> final MSE, rad^2):", ""]
        lines += [*robustness_summary(table, controllers), "", "Every row:", "", *robustness_table(table), ""]
    if boundary:
        floors = ", ".join(f"{d} samples: {_g(x)}" for d, x in data["delay_floor"].items() if int(d) > 0)
        lines += ["## The boundary, and what restores convergence", "", f"The delay's floor (rad^2): {floors}.", ""]
        lines += [*robustness_table(boundary, true_model=True), ""]
    for key, caption in (("mse", "MSE over the trials, per condition"), ("boundary", "The boundary")):
        if key in figures:
            lines += [f"![{caption}]({figures[key]})", "", f"*{caption}.*", ""]
    return "\n".join(lines)
