"""Make the traction figures of the README and print the measured figures (paper scale).

Run from the repository root:  MPLBACKEND=Agg .venv/bin/python docs/figures/make_traction_figures.py
The paper's scenario (30 s trials, 10 trials, dt = 5 ms, alpha = 30 deg, its disturbance and
noise), with a traction profile of each kind; about two minutes on two cores.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from tractionlab import CILC, deg
from tractionlab.control.traction import ConstantTraction, HarmonicTraction, IntermittentTraction
from tractionlab.control.workspace import WrenchDemand, rank_anchor_placements, symmetric_anchor_grid, wrench_workspace
from tractionlab.model.systems import sine_reference
from tractionlab.paper.scenario import Scenario
from tractionlab.sim.traction import simulate_traction
from tractionlab.viz.plotting import plot_anchor_ranking, plot_traction_run, plot_wrench_workspace

OUT = Path(__file__).parent

PROFILES = {
    "step": ConstantTraction(ramp_up=1.0, hold=27.0, ramp_down=2.0, set_force=300.0),
    "intermittent": IntermittentTraction(
        ramp_up=2.0, hold=26.0, ramp_down=2.0, hold_force=300.0, rest_force=150.0, hold_time=5.0, rest_time=3.0,
        transition=1.0,
    ),
    "harmonic": HarmonicTraction(ramp_up=2.0, hold=26.0, ramp_down=2.0, mean=250.0, amplitude=80.0, frequency=0.2),
}  # fmt: skip


def main() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = Scenario.paper()
    robot = sc.robot
    ref = sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    results = {}
    for name, profile in PROFILES.items():
        run = simulate_traction(
            robot, sc.alpha, profile, CILC.paper(sc.dt), ref, sc.trials, disturbance=sc.disturbance,
            x0_bound=sc.initial_error, noise_bound=sc.noise, substeps=sc.substeps, seed=sc.seed,
        )  # fmt: skip
        s = run.summary()
        results[name] = {
            "rms_N": s["traction_rms_error_hold_N"][-1],
            "max_N": s["traction_max_error_hold_N"][-1],
            "rms_percent": s["traction_rms_error_hold_percent_of_peak"],
            "max_percent": s["traction_max_error_hold_percent_of_peak"],
            "rms_N_per_trial": [round(x, 3) for x in s["traction_rms_error_hold_N"]],
            "mse_gamma_deg2_per_trial": [float(f"{np.rad2deg(1.0) ** 2 * x:.4g}") for x in s["motion_mse_gamma_rad2"]],
            "min_margin_N": s["min_tension_margin_N"],
            "max_tension_N": s["max_tension_N"],
        }
        plot_traction_run(run, OUT / f"traction_{name}")
    ws = wrench_workspace(robot, torque=np.linspace(-150.0, 150.0, 121), traction=np.linspace(-150.0, 1000.0, 116))
    plot_wrench_workspace(ws, OUT / "wrench_workspace")
    results["guaranteed_traction_at_30Nm"] = ws.guaranteed_traction(30.0)
    demand = WrenchDemand(motion_torque=(-30.0, 30.0), traction=(50.0, 400.0))
    cands = symmetric_anchor_grid(np.linspace(0.2, 1.2, 11), np.round(np.arange(0.95, 1.86, 0.05), 2))
    rk = rank_anchor_placements(robot, cands, demand, alpha=np.linspace(0.0, deg(50.0), 6))
    plot_anchor_ranking(rk, OUT / "anchor_ranking")
    results["best_anchors"] = rk.best.tolist()
    results["best_margin_N"] = float(rk.margin[rk.order[0]])
    paper = np.array([[-0.6, 1.3, 0.0], [0.6, 1.3, 0.0]])
    k = next(i for i, c in enumerate(rk.anchors) if np.allclose(c, paper))
    results["paper_anchors_margin_N"] = float(rk.margin[k])
    results["paper_anchors_rank"] = int(np.flatnonzero(rk.order == k)[0]) + 1
    for svg in OUT.glob("*.svg"):  # the README shows the PNGs; keep the repository light
        svg.unlink()
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
