"""
The convergence analysis predicting a divergence
================================================

Before a trial runs, :func:`tractionlab.analyze_convergence` judges a CILC on the model
(eq. 48): eq. (19), :math:`\\rho(k) = \\|I - L(k) C B\\| = |1 - l_2(k)\\,dt / I|` (eq. 49), and the
lifted trial-to-trial map :math:`T_u` of the feedforward. The paper's gains converge; a velocity
gain :math:`l_2` = 3000 instead of 70 does not, and the trials show it. Shortened trials of 2 s.
"""

import warnings

import matplotlib.pyplot as plt
import numpy as np

import tractionlab as tl

warnings.simplefilter("ignore", tl.AnthropometryWarning)  # the paper's 14 kg leg warns by design

model = tl.robot_system(alpha=tl.deg(30), disturbance=tl.Disturbance(viscous=0.5, coulomb=0.3))
reference = tl.sine_reference(n_steps=400)  # 2 s of the paper's 15 deg, 10 s swing
controllers = {
    "paper, L = [100, 70]": tl.CILC.paper(),
    "L = [100, 3000]": tl.CILC.paper(L=(100, 3000)),
}
trials = 6

# %%
# The prediction
# --------------
# The spectral radius of :math:`T_u` decides whether the feedforward converges at all; its
# 2-norm and powers :math:`\|T_u^j\|_2` (``report.growth``) bound how much its error may first
# grow. One window covers the whole 2 s trial here, so both are exact.

reports = {
    name: tl.analyze_convergence(model, c, reference, trials=trials)
    for name, c in controllers.items()
}
for name, report in reports.items():
    print(f"{name}: {report.verdict}")

# %%
# The trials
# ----------

fig, (ax_rho, ax_mse) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
for name, controller in controllers.items():
    report = reports[name]
    result = tl.run_trials(model, controller, reference, trials=trials)
    ratio = result.mse[-1, 0] / result.mse[0, 0]
    print(
        f"{name}: MSE of x1 from {result.mse[0, 0]:.2e} to {result.mse[-1, 0]:.2e} ({ratio:.3g}x) in {trials} trials"
    )
    ax_rho.plot(reference.t[:-1], report.rho, label=name)
    ax_mse.semilogy(np.arange(1, trials + 1), result.mse[:, 0], "o-", label=f"{name}: simulated")
ax_rho.axhline(1.0, color="k", lw=0.8)
ax_rho.set(xlabel="time [s]", ylabel="rho(k), eq. (19)", title="eq. (19) along the reference")
ax_rho.legend(fontsize="small")
ax_mse.set(xlabel="trial", ylabel="MSE of x1 [rad^2]", title="the trials")
ax_mse.legend(fontsize="small")
