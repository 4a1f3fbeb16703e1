"""The robustness study's figures and tables in the guide, from the data ``tractionlab robustness`` wrote.

    tractionlab robustness --out results/robustness          # the study (minutes; extra mujoco)
    python docs/figures/robustness.py [results/robustness/robustness.json]

copies the data to ``docs/figures/robustness.json`` (what the guide's numbers come from), draws
``docs/figures/robustness_mse.png`` and ``docs/figures/robustness_boundary.png``, and rewrites the
tables of ``docs/guide/mujoco.md`` between its ``<!-- robustness ... -->`` markers. Nothing in the
tables is typed by hand. Without an argument it redraws from ``docs/figures/robustness.json``.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from tractionlab.core.files import write_text_atomic
from tractionlab.paper.report import robustness_summary, robustness_table
from tractionlab.paper.robustness import TABLE_CONTROLLERS, RobustnessResult, plot_boundary, plot_mse

HERE = Path(__file__).resolve().parent
GUIDE = HERE.parent / "guide" / "mujoco.md"


def _replace(text: str, marker: str, lines: list[str]) -> str:
    begin, end = f"<!-- robustness {marker}: begin (docs/figures/robustness.py writes this) -->", \
        f"<!-- robustness {marker}: end -->"  # fmt: skip
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return head + begin + "\n" + "\n".join(lines) + "\n" + end + tail


def main(argv: list[str]) -> None:
    data_path = HERE / "robustness.json"
    if argv:
        shutil.copyfile(argv[0], data_path)
    result = RobustnessResult.load(data_path)
    data = result.to_dict()  # the rows as the library computes them from the runs
    plot_mse(result, HERE / "robustness_mse.png")
    plot_boundary(result, HERE / "robustness_boundary.png")
    table = [r for r in data["rows"] if r["group"] != "boundary"]
    boundary = [r for r in data["rows"] if r["group"] == "boundary"]
    timing = [
        f"{len(data['runs'])} runs in {data['wall_s']:.0f} s wall and {data['cpu_s']:.0f} s of CPU "
        f"({data['jobs']} processes; load average {data['load_average']:.1f} at the end, on a 2-core machine "
        "shared with other jobs: not a benchmark figure)."
    ]
    text = GUIDE.read_text(encoding="utf-8")
    text = _replace(text, "timing", timing)
    text = _replace(text, "summary", robustness_summary(table, [str(c) for c in TABLE_CONTROLLERS]))
    text = _replace(text, "boundary", robustness_table(boundary, true_model=True))
    floors = ", ".join(f"{d}: {x:.3g}" for d, x in data["delay_floor"].items() if int(d) > 0)
    text = _replace(text, "floors", [f"The delay's floor (rad^2) by samples of delay: {floors}."])
    write_text_atomic(GUIDE, text)
    print(f"wrote {HERE / 'robustness_mse.png'}, {HERE / 'robustness_boundary.png'}, {GUIDE}")
    print(json.dumps({"rows": len(data["rows"]), "runs": len(data["runs"])}))


if __name__ == "__main__":
    main(sys.argv[1:])
