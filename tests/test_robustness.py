"""The robustness study (tractionlab.paper.robustness): its rules, its remedies, its runs and what it writes.

The full study is the command (``tractionlab robustness``); these tests run it on short trials.
"""

from __future__ import annotations

import json
import math
import re
import sys
import warnings
from dataclasses import replace

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.model.mujoco import DelayParameters, MujocoPlant, MujocoRobotPlant, PlantParameters
from tractionlab.paper import robustness as rb
from tractionlab.paper.robustness import Condition, RunOutcome, StudyController
from tractionlab.paper.robustness import ConditionGroup as G
from tractionlab.paper.scenario import Scenario
from tractionlab.sim.mujoco_blocks import run_plant_trials

pytest.importorskip("mujoco")

with warnings.catch_warnings():
    warnings.simplefilter("ignore", tl.AnthropometryWarning)
    #: The paper's scenario on short trials (1.5 s, 300 samples; 3 trials), its T_d without the dry
    #: friction (tanh on the rigid plant, clipped-linear on MuJoCo's: another law).
    SHORT = Scenario.paper().replace(
        duration=1.5, trials=3, disturbance=tl.Disturbance(viscous=0.5, bias=0.2, amplitude=0.5, frequency=0.15)
    )
IDEAL = PlantParameters.ideal()


# ---------------------------------------------------------------------------------------- the rules
@pytest.mark.parametrize(
    ("mse", "stopped", "outcome"),
    [
        ([1e-3, 1e-4, 2e-5], (), RunOutcome.CONVERGED),
        ([1e-3, 1e-6, 4e-6], (), RunOutcome.CONVERGED),  # the scatter at a noise floor: within 10x of the best
        ([1e-3, 1e-6, 2e-5], (), RunOutcome.DIVERGING),  # learned, then rose an order of magnitude above the best
        ([1e-3, 1e-6, 1.5e-6, 2e-6, 4e-6], (), RunOutcome.DIVERGING),  # rising trial after trial, 4x the best
        ([1e-3, 1e-6, 1.5e-6, 2e-6, 2.5e-6], (), RunOutcome.CONVERGED),  # rising, but within 3x of the best
        ([1e-3, 5e-3, 2e-2], (), RunOutcome.DIVERGING),  # never learned, grew an order of magnitude
        ([1e-3, 1.1e-3, 0.9e-3], (), RunOutcome.NO_LEARNING),
        ([1e-3, 0.8e-3, 2.5e-3], (), RunOutcome.NO_LEARNING),  # the scatter of a controller that does not learn
        ([1e-3, 5e-4, 3e-4], (), RunOutcome.PARTIAL),
        ([1e-3, 1e-4, 2e-5], (False, False, True), RunOutcome.UNSTABLE),  # the last trial stopped
        ([1e-2, 1e-4, 2e-5], (True, False, False), RunOutcome.CONVERGED),  # an early stop, then it learned
        ([1e-3, math.nan, math.nan], (), RunOutcome.UNSTABLE),
    ],
)
def test_outcomes_follow_the_rules(mse, stopped, outcome) -> None:
    assert rb.classify(mse, stopped) == outcome


def test_a_rise_below_the_noise_floor_is_not_a_divergence() -> None:
    """At a noise floor of 1.2e-7 rad^2 (0.02 deg of output noise) a lucky trial at 1e-9 does not make 5e-7 a rise."""
    assert rb.classify([1e-3, 1e-9, 5e-7]) == RunOutcome.DIVERGING
    assert rb.classify([1e-3, 1e-9, 5e-7], (), 1.2e-7) == RunOutcome.CONVERGED
    assert rb.classify([1e-3, 1e-9, 5e-6], (), 1.2e-7) == RunOutcome.DIVERGING


def test_a_prediction_is_right_only_for_its_outcome() -> None:
    conv = rb.Prediction(StudyController.CILC, "controller", "transient", "")
    none = rb.Prediction(StudyController.PID, "controller", "no_learning", "")
    div = rb.Prediction(StudyController.CILC, "controller", "diverges", "")
    assert conv.right(RunOutcome.CONVERGED) and not conv.right(RunOutcome.PARTIAL)
    assert not conv.right(RunOutcome.DIVERGING)
    assert none.right(RunOutcome.NO_LEARNING) and not none.right(RunOutcome.UNSTABLE)
    assert div.right(RunOutcome.UNSTABLE) and div.right(RunOutcome.DIVERGING) and not div.right(RunOutcome.CONVERGED)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"name": ""}, "condition.name"),
        ({"group": "elsewhere"}, "condition.group"),
        ({"plant": {"delay": 1}}, "condition.plant"),
        ({"mass_factor": 0.0}, "condition.mass_factor"),
        ({"spasm": 30.0}, "condition.spasm"),  # on the rigid plant
        ({"controllers": ("cilc", "ilc2000")}, "condition.controllers[1]"),
        ({"controllers": ()}, "condition.controllers"),
        ({"seeds": 0}, "condition.seeds"),
    ],
)
def test_bad_conditions_are_named(changes, field) -> None:
    with pytest.raises(tl.ValidationError) as err:
        Condition(**{"name": "x", "description": "y", "group": G.PAPER, **changes})
    assert err.value.field == field


def test_the_default_conditions_cover_the_issue() -> None:
    names = [c.name for c in rb.table_conditions(SHORT)]
    needed = ("paper model", "cable severe", "drum realistic", "current severe", "delay 1", "delay 4",
              "quantisation severe", "3D leg realistic", "mass 0.5x", "mass 2x", "spasm", "all together")  # fmt: skip
    assert set(needed) <= set(names)
    boundary = rb.boundary_conditions(SHORT)
    assert {c.delay for c in boundary} >= {2, 3, 4, 6} and any(c.mass_factor == 6.0 for c in boundary)
    assert all(c.group == G.BOUNDARY for c in boundary)
    own = SHORT.replace(plant_parameters=IDEAL.replace(delay=DelayParameters(2, 0)))
    assert rb.table_conditions(own)[-1].plant == own.plant_parameters  # the scenario's [plant] is "all together"


def test_the_delay_floor_is_the_sine_in_closed_form() -> None:
    ref = tl.sine_reference(SHORT.amplitude, SHORT.period, SHORT.dt, 20000)
    omega = 2 * math.pi / SHORT.period
    for d in (1, 4):
        assert rb.delay_floor(ref, d) == pytest.approx((SHORT.amplitude * omega * d * SHORT.dt) ** 2 / 2, rel=1e-3)
    assert rb.delay_floor(ref, 0) == 0.0


# ---------------------------------------------------------------------------------------- the engine blocks
def test_trials_on_the_engine_equal_run_trials_on_the_plant_protocol() -> None:
    """run_plant_trials (the engine with the plant's blocks) against run_trials on MujocoRobotPlant."""
    ref = tl.sine_reference(SHORT.amplitude, SHORT.period, SHORT.dt, 200)
    ctl = tl.CILC.from_gains(SHORT.cilc, SHORT.dt)
    plant = MujocoPlant(SHORT.robot, SHORT.alpha, PlantParameters(), dt=SHORT.dt, disturbance=SHORT.disturbance)
    draws = tl.trial_draws(0, 2, 2, 2, 200)  # no initial error, no noise
    mine = run_plant_trials(plant, ctl, ref, draws)
    motion = MujocoRobotPlant(plant)
    theirs = tl.run_trials(motion, ctl, ref, 2, x0=motion.initial_state(*ref.y_d[0]))
    np.testing.assert_allclose(mine.x, theirs.x[..., :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(mine.y, theirs.y, rtol=0, atol=1e-12)  # what the controller saw: the sensors'


def test_a_diverging_run_ends_as_nan_and_is_unstable() -> None:
    """When the plant refuses a step (MuJoCo diverged: FloatingPointError), that trial and the later ones are
    NaN; the trials before it are kept."""

    class Diverging(MujocoPlant):
        def step(self, state, tensions, *, hip_torque=0.0):
            if self.count == 1 and state.k == 50:  # in the second trial
                raise FloatingPointError("diverged")
            if state.k == 199:
                self.count += 1
            return super().step(state, tensions, hip_torque=hip_torque)

    ref = tl.sine_reference(SHORT.amplitude, SHORT.period, SHORT.dt, 200)
    plant = Diverging(SHORT.robot, SHORT.alpha, IDEAL, dt=SHORT.dt)
    plant.count = 0
    res = run_plant_trials(plant, tl.CILC.from_gains(SHORT.cilc, SHORT.dt), ref, tl.trial_draws(0, 3, 2, 2, 200))
    assert np.all(np.isfinite(res.x[0])) and np.all(np.isnan(res.x[1:])) and np.all(np.isnan(res.u[1:]))
    assert np.isfinite(res.tracking_mse[0, 0]) and np.all(np.isnan(res.tracking_mse[1:]))
    assert rb.classify(res.tracking_mse[:, 0]) == RunOutcome.UNSTABLE


# ---------------------------------------------------------------------------------------- a short study
_C = StudyController
CONDITIONS = (
    Condition("paper model", "rigid", G.PAPER, controllers=(_C.CILC, _C.PID)),
    Condition("mujoco ideal", "ideal", G.PAPER, IDEAL, controllers=(_C.CILC, _C.PID)),
    Condition("delay 3", "3 samples", G.ALONE, IDEAL.replace(delay=DelayParameters(0, 3)),
              controllers=(_C.CILC, _C.CILC_LEAD)),
    Condition("spasm", "20 N m", G.ALONE, IDEAL, spasm=20.0, spasm_start=0.5, controllers=(_C.PID,)),
    Condition("boundary mass 2x", "2x", G.BOUNDARY, mass_factor=2.0, controllers=(_C.CILC,), seeds=2),
)  # fmt: skip


@pytest.fixture(scope="module")
def study() -> rb.RobustnessResult:
    return rb.run_robustness(SHORT, conditions=CONDITIONS, jobs=1)


def test_the_study_runs_every_condition_controller_and_seed(study) -> None:
    assert len(study.runs) == sum(len(c.controllers) * c.seeds for c in CONDITIONS) == 9
    assert len(study.rows) == 8
    assert {r.seed for r in study.runs if r.condition == "boundary mass 2x"} == {SHORT.seed, SHORT.seed + 1}
    for r in study.runs:
        assert len(r.mse) == SHORT.trials and all(x > 0 for x in r.mse)


def test_common_random_numbers_make_the_ideal_plant_the_rigid_one(study) -> None:
    """The same draws on both plants: the RMS errors differ by at most the plants' largest difference
    (the triangle inequality), whose tolerance test_mujoco_plant.py derives: 3.1e-4 rad. Other draws
    (initial errors of up to 0.5 deg, 9e-3 rad) would not pass."""
    for ctl in (StudyController.CILC, StudyController.PID):
        rigid, ideal = study.row("paper model", ctl).runs[0], study.row("mujoco ideal", ctl).runs[0]
        assert np.all(np.abs(np.sqrt(ideal.mse) - np.sqrt(rigid.mse)) <= 3.1e-4)
    # a spasm costs the feedback alone: its MSE is larger than without
    assert study.row("spasm", "pid").final_mse > 3 * study.row("mujoco ideal", "pid").final_mse


def test_predictions_are_the_analysis_on_the_models(study) -> None:
    sc = SHORT
    model = tl.robot_system(sc.robot, sc.alpha, sc.dt, sc.disturbance)
    ref = tl.sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    rep = tl.analyze_convergence(model, tl.CILC.from_gains(sc.cilc, sc.dt), ref)
    assert study.prediction(StudyController.CILC).code == rep.code
    assert study.prediction(StudyController.PID).code == "no_learning"
    assert "lead is not in it" in study.prediction(StudyController.CILC_LEAD).verdict
    heavy = study.prediction(StudyController.CILC, "boundary mass 2x")
    # eq. (49): rho = 1 - l2(k) dt / I at the last sample k = N - 1, on the true (twice heavier) leg
    l2 = sc.cilc.L[1] * (1 - math.exp(-sc.cilc.rate * (sc.n_steps - 1) * sc.dt))
    inertia = 2 * sc.robot.leg.inertia
    assert heavy.rho == pytest.approx(1 - l2 * sc.dt / inertia, rel=1e-6)
    row = study.row("paper model", "cilc")
    assert row.right == row.prediction.right(row.outcome)


def test_the_study_writes_its_data_and_the_report_shows_it(study, tmp_path) -> None:
    paths = study.write(tmp_path / "out")
    assert {p.name for p in paths} == {"robustness.json", "robustness.md", "robustness_mse.png",
                                       "robustness_boundary.png"}  # fmt: skip
    data = json.loads((tmp_path / "out" / "robustness.json").read_text())
    again = rb.RobustnessResult.from_dict(data)
    assert [r.to_dict() for r in again.rows] == [r.to_dict() for r in study.rows]
    md = (tmp_path / "out" / "robustness.md").read_text()
    for row in data["rows"]:  # every row of the data is a line of the table, with its numbers
        line = next(x for x in md.splitlines() if x.startswith(f"| {row['condition']}") and
                    f"| {row['controller'].replace('_', ' ')} |" in x)  # fmt: skip
        assert f"{row['final_mse']:.3g}" in line and f"{row['first_mse']:.3g}" in line
        assert re.search(rf"\| {row['stops']}/\d+ \|", line)


def test_parallel_runs_equal_the_serial_ones(study) -> None:
    two = rb.run_robustness(SHORT, conditions=CONDITIONS[2:4], jobs=2)
    for r in two.runs:
        same = next(s for s in study.runs if (s.condition, s.controller, s.seed) == (r.condition, r.controller, r.seed))
        assert r.mse == same.mse and r.measured_mse == same.measured_mse


def test_cli_robustness_without_mujoco_is_one_line(tmp_path, monkeypatch, capsys) -> None:
    from tractionlab.app.cli import main

    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert main(["robustness", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tractionlab[mujoco]" in err


def test_cli_robustness_quick_on_a_short_scenario(tmp_path, capsys) -> None:
    from tractionlab.app.cli import main

    scenario = tmp_path / "short.toml"
    SHORT.replace(trials=2, duration=0.5).save(scenario)
    assert (
        main(["robustness", "--scenario", str(scenario), "--quick", "--jobs", "1", "--out", str(tmp_path / "o")]) == 0
    )
    out = capsys.readouterr().out
    assert "20 runs of 5 conditions" in out and "robustness.md" in out
    data = json.loads((tmp_path / "o" / "robustness.json").read_text())
    assert {r["condition"] for r in data["rows"]} == set(rb.QUICK)


def test_the_scenario_reads_and_writes_its_plant_table() -> None:
    own = SHORT.replace(plant_parameters=IDEAL.replace(timestep=0.0025))
    again = Scenario.from_dict(own.to_dict())
    assert again.plant_parameters == own.plant_parameters
    assert any("[plant]" in w for w in again.warnings)
    with pytest.raises(tl.ValidationError) as err:
        replace(SHORT, plant_parameters=IDEAL.replace(timestep=0.003))
    assert err.value.field == "plant.timestep"
    data = SHORT.to_dict()
    data["plant"] = {"winch": {"gear": 3}}
    with pytest.raises(tl.ValidationError) as err:
        Scenario.from_dict(data)
    assert err.value.field == "plant.winch.gear"
