"""
A tension distribution at the limits
====================================

Two cables and one degree of freedom: every tension pair giving the torque :math:`u` is
:math:`\\tau = \\tau_p + t\\,n` with :math:`J^T n = 0`, and the free :math:`t` sets the traction.
The limits :math:`\\tau_{min} \\le \\tau_i \\le \\tau_{max}` make the traction an interval.
:meth:`tractionlab.Robot.tensions` finds the pair in closed form and says which limit binds when a
demand is out of reach; with ``priority="motion"`` the torque stays exact and the traction is
capped.
"""

import warnings

import matplotlib.pyplot as plt
import numpy as np

import tractionlab as tl

warnings.simplefilter("ignore", tl.AnthropometryWarning)  # the paper's 14 kg leg warns by design

robot = tl.Robot.paper()
gamma = tl.deg(-15.0)  # the end of the range, where cable 2 has its smallest moment arm
torque = 20.0  # N m
demand = np.linspace(0.0, 1200.0, 241)  # cable traction asked for, N
d = robot.tensions(torque, demand, gamma)

low, high = d.traction_range[0]
print(f"at gamma = -15 deg and u = {torque:g} N m the limits allow {low:.1f}-{high:.1f} N of traction")
for f in (0.0, 300.0, 1200.0):
    one = robot.tensions(torque, f, gamma)
    print(f"asked {f:6.1f} N: tensions {one.tensions.round(1)} N, traction {float(one.traction):6.1f} N, "
          f"feasible {bool(one.feasible)}, binding {str(one.binding) or 'none'!r}, margin {float(one.margin):.1f} N")

# %%
# Tensions against the demanded traction
# --------------------------------------
# Below the interval a cable sits at its minimum (10 N), above it one reaches its maximum (1000 N):
# the traction given is capped there while the torque stays exact.

fig, (ax_t, ax_map) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
ax_t.plot(demand, d.tensions, label=["cable 1", "cable 2"])
ax_t.plot(demand, d.traction, "k--", label="traction given")
ax_t.axvspan(low, high, color="tab:green", alpha=0.1, label="feasible")
ax_t.axhline(robot.tension_max, color="grey", lw=0.8)
ax_t.axhline(robot.tension_min, color="grey", lw=0.8)
ax_t.set(xlabel="demanded traction [N]", ylabel="N", title=f"u = {torque:g} N m at gamma = -15 deg")
ax_t.legend(fontsize="small")

# %%
# The margin over the range of motion
# -----------------------------------
# The smallest distance of a tension from its limits, over side bending and traction, at the same
# torque: zero where a limit binds (outside the feasible band).

g = tl.deg(np.linspace(-15.0, 15.0, 121))
grid = robot.tensions(torque, demand[:, None], g[None, :])
image = ax_map.pcolormesh(tl.to_deg(g), demand, grid.margin, shading="auto", cmap="magma")
ax_map.plot(tl.to_deg(g), grid.traction_range[0, :, 0], "w--", lw=1)
ax_map.plot(tl.to_deg(g), grid.traction_range[0, :, 1], "w--", lw=1)
ax_map.set(xlabel="side bending [deg]", ylabel="demanded traction [N]", title="tension margin [N]")
fig.colorbar(image, ax=ax_map)
