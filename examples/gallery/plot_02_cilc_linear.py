"""
CILC on a linear system
=======================

The paper's law (eq. 17) with the feedback of eq. (50) works on any system of its class (15).
Here a damped mass on a spring, discretised at 10 ms, tracks a sine: the feedback alone repeats
the same error every trial, the learning lowers it trial after trial, and the convergence
analysis predicts both before a trial runs.
"""

import matplotlib.pyplot as plt
import numpy as np

import tractionlab as tl

dt = 0.01
A = np.array([[1.0, dt], [-4.0 * dt, 1.0 - 0.4 * dt]])  # x1 position, x2 velocity
B = np.array([[0.0], [dt]])
system = tl.DiscreteSystem.linear(A, B, np.eye(2))
t = np.arange(301) * dt
reference = tl.Reference.from_array(np.column_stack([np.sin(t), np.cos(t)]), dt)

feedback = tl.LinearFeedback(L2=[[200.0, 40.0]], L3=[[0.0, 0.0]])
controllers = {
    "feedback only": tl.CILC.feedback_only(feedback),
    "CILC, L = [0, 40]": tl.CILC(L=[[0.0, 40.0]], feedback=feedback),
}

# %%
# Before the trials: eq. (19) and the lifted map
# ----------------------------------------------

for name, controller in controllers.items():
    report = tl.analyze_convergence(system, controller, reference)
    print(f"{name}: {report.verdict}")

# %%
# Ten trials
# ----------

fig, (ax_e, ax_mse) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
for name, controller in controllers.items():
    result = tl.run_trials(
        system, controller, reference, trials=10, x0_bound=0.01, noise_bound=1e-4, seed=3
    )
    ax_mse.semilogy(np.arange(1, 11), result.mse[:, 0], "o-", label=name)
    print(name, "MSE of x1 per trial:", " ".join(f"{m:.1e}" for m in result.mse[:, 0]))
    if name.startswith("CILC"):
        for trial in (0, 2, 9):
            ax_e.plot(result.t, result.errors[trial, :, 0], label=f"trial {trial + 1}")
ax_e.set(xlabel="time [s]", ylabel="error of x1", title="CILC: error per trial")
ax_e.legend()
ax_mse.set(xlabel="trial", ylabel="MSE of x1", title="MSE per trial")
ax_mse.legend()
