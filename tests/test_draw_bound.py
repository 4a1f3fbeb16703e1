"""The bounds of the random draws (``b_x0``, ``b_v``): one reader for both cores."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.sim import fast, trials
from tractionlab.sim.trials import draw_bound


def test_draw_bound_broadcasts_copies_and_clears_negative_zero() -> None:
    np.testing.assert_array_equal(draw_bound("x0_bound", 0.25, 3), [0.25, 0.25, 0.25])
    given = np.array([0.1, 0.2])
    out = draw_bound("noise_bound", given, 2)
    np.testing.assert_array_equal(out, given)
    out[0] = 5.0
    assert given[0] == 0.1  # a new array, not a view of the input
    zero = draw_bound("x0_bound", -0.0, 2)
    assert not np.any(np.signbit(zero))  # uniform(-0.0, 0.0) would be refused by numpy
    assert np.random.default_rng(0).uniform(-zero, zero).tolist() == [0.0, 0.0]


@pytest.mark.parametrize(
    ("value", "size"),
    [(-1e-3, 2), ([0.1, -0.1], 2), ([0.1, 0.2, 0.3], 2), ([[0.1, 0.2]], 2), (np.nan, 2), (np.inf, 1), ("a", 2)],
)
def test_draw_bound_refuses_what_is_not_a_bound(value, size) -> None:
    with pytest.raises(tl.ValidationError, match="x0_bound"):
        draw_bound("x0_bound", value, size)


def test_both_cores_read_the_bounds_with_the_one_reader() -> None:
    assert fast.draw_bound is trials.draw_bound
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        robot = tl.Robot.paper()
    plant = tl.RobotPlant(tl.LegPlant(robot, alpha=0.3), method="euler")
    ref = tl.sine_reference(n_steps=20)
    for bad in ({"x0_bound": [0.1, -0.1]}, {"noise_bound": [0.1, 0.2, 0.3]}):
        messages = []
        for run in (tl.run_trials, fast.run_trials_fast):
            with pytest.raises(tl.ValidationError) as err:
                run(plant, tl.CILC.paper(), ref, 1, **bad)
            messages.append(str(err.value))
        assert messages[0] == messages[1] and next(iter(bad)) in messages[0]
