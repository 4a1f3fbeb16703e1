"""
The robot over its range of motion
==================================

The paper's robot (section II) over side bending :math:`\\gamma \\in [-15, 15]` deg: the cable
lengths (eq. 1-3), the moment arms :math:`|J_i|` (eq. 10), the gravity torque (eq. 14) at
several extensions :math:`\\alpha`, and the spine traction the tension limits allow when the
cables hold the leg against gravity.
"""

import warnings

import matplotlib.pyplot as plt
import numpy as np

import tractionlab as tl

warnings.simplefilter("ignore", tl.AnthropometryWarning)  # the paper's 14 kg leg warns by design

robot = tl.Robot.paper()
gamma = tl.deg(np.linspace(-15.0, 15.0, 121))
gamma_deg = tl.to_deg(gamma)

# %%
# Lengths, moment arms and the singularity analysis
# -------------------------------------------------
# Both moment arms stay above 0.38 m over the whole range: the 2 x 1 Jacobian never loses rank.

lengths = robot.cable_lengths(gamma)
arms = np.abs(robot.jacobian(gamma))
report = robot.singularity_report()
print(
    f"smallest moment arm {report.min_moment_arm:.3f} m (cable {report.cable_at_min + 1} "
    f"at {tl.to_deg(report.gamma_at_min):.0f} deg); singular: {report.singular}"
)

# %%
# Gravity torque and the traction available
# -----------------------------------------
# With the frame tilted the leg is an inverted pendulum: :math:`G = -m g d \sin\alpha\sin\gamma`.
# The cables must supply :math:`u = G` to hold it; the traction they can add on top lies in the
# interval ``traction_range`` of :class:`~tractionlab.TensionDistribution`.

alphas = tl.deg(np.array([0.0, 25.0, 50.0]))
fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), layout="constrained")
axes[0].plot(gamma_deg, lengths, label=["cable 1", "cable 2"])
axes[0].set(xlabel="side bending [deg]", ylabel="cable length [m]", title="eq. (1)-(3)")
axes[0].legend()
axes[1].plot(gamma_deg, arms, label=["cable 1", "cable 2"])
axes[1].set(xlabel="side bending [deg]", ylabel="moment arm |J_i| [m]", title="eq. (10)")
axes[1].set_ylim(0, None)
for alpha in alphas:
    torque = robot.gravity_torque(gamma, alpha)
    hold = robot.tensions(torque, 0.0, gamma)
    axes[2].plot(gamma_deg, torque, label=f"G, alpha = {tl.to_deg(alpha):.0f} deg")
    print(
        f"alpha = {tl.to_deg(alpha):2.0f} deg: |G| <= {np.abs(torque).max():5.2f} N m, "
        f"cable traction {hold.traction_range[:, 0].max():.0f}-{hold.traction_range[:, 1].min():.0f} N "
        "available at every pose"
    )
axes[2].set(xlabel="side bending [deg]", ylabel="torque [N m]", title="gravity, eq. (14)")
axes[2].legend(fontsize="small")
