"""
A prescription checked and run
==============================

A therapist's prescription (``examples/prescription.toml``: a 52-year-old patient of 78 kg,
pendulum side bending of 10 deg at 20 deg of extension, intermittent traction of 25 % of body
weight) is checked as a whole plan before anything moves, then run under the safety supervisor.
The prescription has 6 trials of 20 s; two are run here, as ``tractionlab run ... --trials 2``.
"""

from pathlib import Path

import matplotlib.pyplot as plt

import tractionlab as tl

# the scripts run from examples/gallery; the prescription is one folder up
prescription = tl.load_prescription(Path("..") / "prescription.toml")

# %%
# The check (``tractionlab check``)
# ---------------------------------
# Range of motion, velocity, acceleration, tensions along the plan, traction and its rate, the
# stop's ramp-down and the CILC's convergence (eq. 19 and the lifted map).

report = tl.check_prescription(prescription)
print(report.text())

# %%
# Two supervised trials (``tractionlab run --trials 2``)
# ------------------------------------------------------

record = tl.run_session(prescription, trials=2)
print(record.summary())

fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True, layout="constrained")
for trial in record.trials:
    label = f"trial {trial.index + 1}"
    axes[0].plot(trial.t, tl.to_deg(trial.x[:, 0]), label=label)
    axes[1].plot(trial.t[:-1], trial.traction, label=label)
    axes[2].plot(trial.t[:-1], trial.tensions, lw=0.8)
axes[0].plot(record.trials[0].t, tl.to_deg(record.trials[0].gamma_d), "k--", lw=1, label="plan")
axes[0].set(ylabel="side bending [deg]")
axes[0].legend(ncol=3, fontsize="small")
axes[1].plot(
    record.trials[0].t[:-1], record.trials[0].traction_demand, "k--", lw=1, label="spine demand"
)
axes[1].set(ylabel="cable traction [N]")
axes[1].legend(ncol=3, fontsize="small")
axes[2].set(xlabel="time in the trial [s]", ylabel="tensions [N]")
