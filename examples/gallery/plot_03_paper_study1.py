"""
The paper's study 1, shortened
==============================

Study 1 of the paper (Figures 6-7): the full CILC (eq. 17 with the feedback of eq. 50 and the
paper's gains) on the robot at 30 deg of extension, with the scenario's disturbance, a fresh
bounded initial-state error and fresh output noise in every trial. The paper runs 10 trials of
30 s; here 6 trials of one 10 s swing, on the reference simulator, so that the page builds in
seconds. ``tractionlab reproduce`` runs the whole study (and studies 2, 3 and the PID).
"""

import warnings

import matplotlib.pyplot as plt
import numpy as np

import tractionlab as tl
from tractionlab.paper import studies
from tractionlab.paper.scenario import Scenario

warnings.simplefilter("ignore", tl.AnthropometryWarning)  # the paper's 14 kg leg warns by design

scenario = Scenario.paper().replace(duration=10.0, trials=6)
setup = studies.setup(scenario)  # the RK4 plant, the Euler model (eq. 48), the reference
cilc = studies.variants(scenario)["cilc"]
print(
    f"{scenario.trials} trials of {scenario.n_steps} samples, alpha = {tl.to_deg(scenario.alpha):.0f} deg, "
    f"seed {scenario.seed}"
)

# %%
# The analysis, then the trials
# -----------------------------

print(tl.analyze_convergence(setup.model, cilc, setup.reference).verdict)
result = tl.run_trials(
    setup.plant, cilc, setup.reference, scenario.trials, seed=scenario.seed,
    x0_bound=np.asarray(scenario.initial_error), noise_bound=np.asarray(scenario.noise),
)  # fmt: skip
for trial, (mse1, mse2) in enumerate(result.tracking_mse, start=1):
    print(f"trial {trial}: MSE of x1 {mse1:.2e} rad^2, of x2 {mse2:.2e} (rad/s)^2")
print(f"the MSE of x1 falls {result.tracking_mse[0, 0] / result.tracking_mse[-1, 0]:.0f}x")

# %%
# Figure 6, shortened: the tracking error of x1 per trial and its MSE
# -------------------------------------------------------------------

fig, (ax_e, ax_mse) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
colors = plt.cm.viridis(np.linspace(0, 0.9, scenario.trials))
for trial in range(scenario.trials):
    ax_e.plot(
        result.t,
        tl.to_deg(result.tracking_errors[trial, :, 0]),
        color=colors[trial],
        lw=0.8,
        label=f"trial {trial + 1}",
    )
ax_e.set(xlabel="time [s]", ylabel="tracking error of x1 [deg]", title="error per trial")
ax_e.legend(ncol=2, fontsize="small")
ax_mse.semilogy(np.arange(1, scenario.trials + 1), result.tracking_mse[:, 0], "o-")
ax_mse.set(xlabel="trial", ylabel="MSE of x1 [rad^2]", title="MSE per trial")
