"""
A tension distribution at the limits
====================================

Two cables and one degree of freedom: every tension pair giving the torque :math:`u` is
:math:`\\tau = \\tau_p + t\\,n` with :math:`J^T n = 0`, and the free :math:`t` sets the traction.
The limits :math:`\\tau_{min} \\le \\tau_i \\le \\tau_{max}` make the traction an interval.
:meth:`tractionlab.Robot.tensions` finds the pair in closed form and says which limit binds
when a demand is out of reach; with ``priority="motion"`` the torque stays exact and the
traction is capped.
"""

import warnings

import matplotlib.pyplot as plt
import numpy as np

import tractionlab as tl

warnings.simplefilter("ignore", tl.AnthropometryWarning)  # the paper's leg warns by design

robot = tl.Robot.paper()
gamma = tl.deg(-15.0)  # the end of the range: cable 2 has its smallest moment arm there
torque = 20.0  # N m
demand = np.linspace(0.0, 1200.0, 241)  # cable traction asked for, N
d = robot.tensions(torque, demand, gamma)

low, high = d.traction_range[0]
print(f"at gamma = -15 deg and u = {torque:g} N m: {low:.1f}-{high:.1f} N of traction")
for f in (0.0, 300.0, 1200.0):
    one = robot.tensions(torque, f, gamma)
    print(
        f"asked {f:6.1f} N: tensions {one.tensions.round(1)} N, gives {float(one.traction):6.1f} N, "
        f"binding {str(one.binding) or 'none'!r}, margin {float(one.margin):.1f} N"
    )

# %%
# Tensions against the demanded traction
# --------------------------------------
# Below the interval a cable sits at its minimum (10 N), above it one reaches its maximum
# (1000 N): the traction given is capped there while the torque stays exact.

fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
ax.plot(demand, d.tensions, label=["cable 1", "cable 2"])
ax.plot(demand, d.traction, "k--", label="traction given")
ax.axvspan(low, high, color="tab:green", alpha=0.1, label="feasible")
for limit in (robot.tension_min, robot.tension_max):
    ax.axhline(limit, color="grey", lw=0.8)
ax.set(xlabel="demanded traction [N]", ylabel="N", title=f"u = {torque:g} N m at gamma = -15 deg")
ax.legend(fontsize="small")

# %%
# The margin over the range of motion
# -----------------------------------
# The smallest distance of a tension from its limits, over side bending and demanded traction,
# at the same torque: zero where a limit binds, outside the feasible band (dashed).

g = tl.deg(np.linspace(-15.0, 15.0, 121))
grid = robot.tensions(torque, demand[:, None], g[None, :])
fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
image = ax.pcolormesh(tl.to_deg(g), demand, grid.margin, shading="auto", cmap="magma")
for end in (0, 1):
    ax.plot(tl.to_deg(g), grid.traction_range[0, :, end], "w--", lw=1)
ax.set(xlabel="side bending [deg]", ylabel="demanded traction [N]", title="tension margin [N]")
fig.colorbar(image, ax=ax)
