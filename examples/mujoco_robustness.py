"""The robustness study of issue 12 from Python: what ``tractionlab robustness [--quick]`` runs.

    python examples/mujoco_robustness.py [--quick]     # writes results/robustness/

(the ``__main__`` guard matters: the study's worker processes are spawned, and import this file).
"""

import sys

from tractionlab.paper.robustness import run_robustness

if __name__ == "__main__":
    result = run_robustness(quick="--quick" in sys.argv, jobs=2)
    print(f"{len(result.runs)} runs in {result.wall_time:.0f} s; rows where the analysis was wrong:")
    print("\n".join(f"  {r.condition.name}, {r.controller}: {r.outcome}" for r in result.rows if not r.right))
    print("wrote " + ", ".join(str(p) for p in result.write("results/robustness")))
