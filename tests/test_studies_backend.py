"""The studies' choice of simulation core: the compiled core where it covers the run, else the reference.

A controller the fast core does not cover (a CILC with a general feedback of form 18) must run on
the reference under ``backend="auto"`` with the reference's numbers, and be refused under
``backend="fast"``; a covered one runs on the fast core with the same numbers.
"""

from __future__ import annotations

import numpy as np
import pytest

from tractionlab.control.ilc import CILC, GeneralFeedback
from tractionlab.paper import studies
from tractionlab.paper.scenario import Scenario
from tractionlab.sim import fast
from tractionlab.sim.trials import run_trials

SCENARIO = Scenario.paper().replace(trials=2, duration=1.0)


@pytest.fixture(scope="module")
def setup_():
    return studies.setup(SCENARIO)


def _general(controller: CILC) -> CILC:
    """The same CILC with its feedback (eq. 50: ``Z+ = L3 e``, ``u_b = Z + L2 e``) written as a general one."""
    L2 = np.asarray(controller.feedback.L2, dtype=float).reshape(1, 2)
    L3 = np.asarray(controller.feedback.L3, dtype=float).reshape(1, 2)
    general = GeneralFeedback(
        p=lambda z: np.zeros_like(z),
        q=lambda z: np.broadcast_to(L3, (*z.shape[:-1], 1, 2)),
        r=lambda z: z,
        s=lambda z: np.broadcast_to(L2, (*z.shape[:-1], 1, 2)),
        nz=1,
    )
    return CILC(L=controller.L, lam=controller.lam, feedback=general)


def test_the_fast_core_does_not_cover_a_general_feedback(setup_):
    ctrl = _general(CILC.paper(SCENARIO.dt))
    with pytest.raises(fast.NotCoveredError, match="feedback"):
        fast.run_trials_fast(setup_.plant, ctrl, setup_.reference, SCENARIO.trials)


def test_run_variants_falls_back_to_the_reference(setup_):
    ctrl = _general(CILC.paper(SCENARIO.dt))
    runs, used = studies.run_variants(setup_, {"general": ctrl}, backend="auto", keep_errors=("general",))
    assert used == studies.Backend.REFERENCE
    bounds = {"x0_bound": np.asarray(SCENARIO.initial_error), "noise_bound": np.asarray(SCENARIO.noise)}
    direct = run_trials(setup_.plant, ctrl, setup_.reference, SCENARIO.trials, seed=SCENARIO.seed, **bounds)
    np.testing.assert_array_equal(runs["general"].mse, direct.mse)
    np.testing.assert_array_equal(runs["general"].tracking_errors, direct.tracking_errors)
    with pytest.raises(fast.NotCoveredError):
        studies.run_variants(setup_, {"general": ctrl}, backend="fast")


def test_learned_floor_falls_back_to_the_reference(setup_):
    ctrl = _general(CILC.paper(SCENARIO.dt))
    floor = studies.learned_floor(setup_, ctrl, backend="auto")
    reference = studies.learned_floor(setup_, ctrl, backend="reference")
    np.testing.assert_array_equal(floor.mse, reference.mse)
    with pytest.raises(fast.NotCoveredError):
        studies.learned_floor(setup_, ctrl, backend="fast")


def test_a_covered_controller_runs_on_the_fast_core_with_the_same_numbers(setup_):
    ctrl = CILC.paper(SCENARIO.dt)
    runs, used = studies.run_variants(setup_, {"cilc": ctrl}, backend="auto")
    assert used == studies.Backend.FAST
    reference, used_ref = studies.run_variants(setup_, {"cilc": ctrl}, backend="reference")
    assert used_ref == studies.Backend.REFERENCE
    np.testing.assert_allclose(runs["cilc"].mse, reference["cilc"].mse, rtol=1e-9)
    # The general feedback is the same controller: the fallback gives the fast core's numbers.
    general, _ = studies.run_variants(setup_, {"g": _general(ctrl)}, backend="auto")
    np.testing.assert_allclose(general["g"].mse, runs["cilc"].mse, rtol=1e-9)
