"""Wrench-feasible workspace and anchor ranking against brute force through Robot.tensions."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from tractionlab import Robot, ValidationError, deg
from tractionlab.control.workspace import (
    WrenchDemand,
    demand_margin,
    rank_anchor_placements,
    symmetric_anchor_grid,
    wrench_workspace,
)
from tractionlab.model.dynamics import leg_axial_load

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    ROBOT = Robot.paper()


def test_leg_axial_load_is_the_weight_along_the_tilted_leg():
    gamma, alpha = deg(10.0), deg(30.0)
    m, g, d = ROBOT.leg.mass, ROBOT.gravity, ROBOT.leg.com_distance
    weight = np.array([0.0, 0.0, -m * g])
    axis = ROBOT.leg_axis(gamma, alpha)
    assert leg_axial_load(ROBOT, gamma, alpha) == pytest.approx(-(weight @ axis))
    assert leg_axial_load(ROBOT, gamma, alpha) == pytest.approx(m * g * np.sin(alpha) * np.cos(gamma))
    assert leg_axial_load(ROBOT, gamma, 0.0, 2.0) == pytest.approx(-m * d * 4.0)


def test_workspace_agrees_with_the_tension_distribution():
    g = np.linspace(*ROBOT.gamma_limits, 5)
    a = np.array([0.0, deg(25.0), deg(50.0)])
    u = np.linspace(-300.0, 300.0, 13)
    f = np.linspace(-50.0, 1100.0, 17)
    ws = wrench_workspace(ROBOT, gamma=g, alpha=a, torque=u, traction=f)
    assert ws.margin.shape == (3, 5, 13, 17)
    load = leg_axial_load(ROBOT, g[None, :, None, None], a[:, None, None, None])
    d = ROBOT.tensions(u[None, None, :, None], f[None, None, None, :] + load, g[None, :, None, None])
    assert np.array_equal(ws.feasible, d.feasible)
    np.testing.assert_allclose(ws.margin[ws.feasible], d.margin[d.feasible], atol=1e-8)
    np.testing.assert_allclose(ws.traction_range, d.traction_range[..., 0, :] - load[..., 0, :][..., None], atol=1e-8)
    assert np.array_equal(ws.feasible_everywhere, np.all(d.feasible, axis=(0, 1)))
    # Tilting the frame costs traction: the leg's weight must be carried first.
    assert np.count_nonzero(ws.feasible[2]) != np.count_nonzero(ws.feasible[0])
    assert 0 < np.count_nonzero(ws.feasible) < ws.feasible.size


def test_guaranteed_traction_is_allowed_everywhere_and_tight():
    ws = wrench_workspace(ROBOT, n_gamma=11, n_alpha=4, torque=np.linspace(-40.0, 40.0, 9))
    lo, hi = ws.guaranteed_traction(40.0)
    assert lo < hi
    g, a = np.meshgrid(ws.gamma, ws.alpha)
    for f, ok in ((lo + 1e-6, True), (hi - 1e-6, True), (lo - 1.0, False), (hi + 1.0, False)):
        allowed = [bool(np.all(ROBOT.tensions(u, f + leg_axial_load(ROBOT, g, a), g).feasible)) for u in ws.torque]
        assert all(allowed) == ok
    with pytest.raises(ValidationError, match="torque_bound"):
        ws.guaranteed_traction(-1.0)


def _brute_margin(robot: Robot, demand: WrenchDemand, g: np.ndarray, a: np.ndarray) -> float:
    """Worst margin over a dense demand grid and the poses, through Robot.tensions."""
    uu, ff = np.meshgrid(np.linspace(*demand.motion_torque, 9), np.linspace(*demand.traction, 9), indexing="ij")
    gg, aa = np.meshgrid(g, a)
    gg, aa = gg[..., None, None], aa[..., None, None]
    torque = uu + robot.gravity_torque(gg, aa)
    cable = ff + leg_axial_load(robot, gg, aa)
    d = robot.tensions(torque, cable, gg)
    if not np.all(d.feasible):
        # Violation: how far the exact (unbounded) tensions leave the box, from the 2 x 2 solve.
        jac = robot.jacobian(gg)
        coef = robot.traction_force(np.broadcast_to(np.eye(2), (*gg.shape, 2, 2)), gg[..., None])
        mat = np.stack([-jac, coef], axis=-2)
        tau = np.linalg.solve(
            np.broadcast_to(mat, (*torque.shape, 2, 2)), np.stack([torque, cable], axis=-1)[..., None]
        )[..., 0]
        return float(np.min(np.minimum(tau - robot.tension_min, robot.tension_max - tau)))
    return float(np.min(d.margin))


def test_ranking_agrees_with_brute_force_on_a_grid():
    demand = WrenchDemand(motion_torque=(-25.0, 25.0), traction=(60.0, 350.0))
    g = np.linspace(*ROBOT.gamma_limits, 7)
    a = np.linspace(*ROBOT.alpha_limits, 3)
    cands = symmetric_anchor_grid([0.25, 0.45, 0.6, 0.9, 1.2], [1.05, 1.3, 1.6])
    rk = rank_anchor_placements(ROBOT, cands, demand, gamma=g, alpha=a)
    brute = np.array(
        [_brute_margin(ROBOT.replace(anchor_1=tuple(c[0]), anchor_2=tuple(c[1])), demand, g, a) for c in cands]
    )
    np.testing.assert_allclose(rk.margin, brute, rtol=1e-9, atol=1e-7)
    assert np.array_equal(rk.order, np.argsort(-brute, kind="stable"))
    assert np.array_equal(rk.feasible, brute >= 0.0)
    assert rk.feasible.any() and not rk.feasible.all()
    assert np.array_equal(rk.best, cands[int(np.argmax(brute))])
    m, _ = demand_margin(ROBOT, demand, g, a)
    assert m.shape == (3, 7)


def test_invalid_placements_rank_last():
    # An anchor on the brace's path (at gamma = 0) is not a robot.
    cands = [np.array([[-0.6, 1.3, 0.0], [0.6, 1.3, 0.0]]), np.array([[0.0, 0.9, 0.0], [0.6, 1.3, 0.0]])]
    rk = rank_anchor_placements(ROBOT, cands, WrenchDemand(), n_gamma=5, n_alpha=2)
    assert list(rk.valid) == [True, False]
    assert rk.order[-1] == 1 and rk.margin[1] == -np.inf
    assert "robot.anchor_1" in rk.reason[1]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"motion_torque": (5.0, -5.0)}, "demand.motion_torque"), ({"traction": (-1.0, 5.0)}, "demand.traction")],
)
def test_demand_validation(kwargs, field):
    with pytest.raises(ValidationError) as info:
        WrenchDemand(**kwargs)
    assert info.value.field == field


def test_plots_write_files(tmp_path):
    from tractionlab.viz.plotting import plot_anchor_ranking, plot_wrench_workspace

    ws = wrench_workspace(ROBOT, n_gamma=5, n_alpha=2, n_torque=11, n_traction=11)
    rk = rank_anchor_placements(
        ROBOT, symmetric_anchor_grid([0.4, 0.6], [1.2, 1.4]), WrenchDemand(), n_gamma=5, n_alpha=2
    )
    for paths in (plot_wrench_workspace(ws, tmp_path / "ws"), plot_anchor_ranking(rk, tmp_path / "rk")):
        assert all(p.exists() and p.stat().st_size > 1000 for p in paths)


def test_check_traction_profile_against_the_distribution():
    from tractionlab.control.traction import ConstantTraction, HarmonicTraction
    from tractionlab.control.workspace import check_traction_profile

    alpha = deg(30.0)
    ok = check_traction_profile(ROBOT, HarmonicTraction(hold=10.0, mean=300.0, amplitude=100.0, frequency=0.2), alpha)
    assert ok.fits and ok.reason == "" and ok.headroom > 0.0
    _lo, hi = ok.guaranteed
    # Independently: the peak can be given at every pose with |u| <= 30 N m; hi + 1 N cannot at some.
    g = np.linspace(*ROBOT.gamma_limits, 31)
    for f, expect in ((ok.peak, True), (hi + 1.0, False)):
        allowed = [
            bool(np.all(ROBOT.tensions(u, f + leg_axial_load(ROBOT, g, alpha), g).feasible))
            for u in np.linspace(-30, 30, 21)
        ]
        assert all(allowed) == expect
    weak = ROBOT.replace(tension_max=400.0)
    hi_weak = check_traction_profile(weak, ConstantTraction(hold=10.0, set_force=100.0), alpha).guaranteed[1]
    too_much = check_traction_profile(weak, ConstantTraction(hold=10.0, set_force=hi_weak + 5.0), alpha)
    assert not too_much.fits and "peak" in too_much.reason and too_much.headroom < 0.0
    floor = check_traction_profile(ROBOT, ConstantTraction(hold=10.0, set_force=5.0), 0.0)
    assert not floor.fits and "minimum tensions" in floor.reason
