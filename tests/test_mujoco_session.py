"""Supervised sessions on the MuJoCo plant: a prescription's ``[plant]`` table, the plant as the session's block.

* With every non-ideality off the session agrees with the rigid leg's, to a tolerance derived as in
  ``test_mujoco_plant.py::test_ideal_plant_agrees_with_the_rigid_rk4_plant`` (for this session's own
  tensions and speeds).
* On the realistic plant the supervisor keeps its promises: every commanded tension inside the
  limits, the traction never raised once a stop has begun, the leg held, nothing learned.
* Without the ``mujoco`` package a ``[plant]`` table is one clear error naming the extra.
"""

from __future__ import annotations

import copy
import math
import sys

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.clinic.prescription import parse_prescription
from tractionlab.clinic.session import prepare_session, session_plant
from tractionlab.control.convergence import lifted_maps
from tractionlab.model.mujoco import PlantParameters
from tractionlab.model.systems import linearize, robot_system
from tractionlab.sim.blocks import CablePlant
from tractionlab.sim.mujoco_blocks import MujocoCablePlant

pytest.importorskip("mujoco")

#: A short session (two trials of 3 s): the prescription of tests/test_session.py, with a viscous
#: hip friction only (MuJoCo's dry friction is clipped-linear where LegPlant's is tanh: another law).
BASE = {
    "patient": {"body_mass": 70.0, "height": 1.70, "sex": "male"},
    "limits": {
        "side_bending_deg": 9.0, "extension_deg": 20.0, "velocity_deg_s": 25.0, "acceleration_deg_s2": 180.0,
        "tracking_error_deg": 3.0,
    },
    "motion": {"alpha_deg": 10.0, "type": "pendulum", "amplitude_deg": 8.0, "period_s": 3.0, "fade_in_s": 1.5},
    "traction": {
        "mode": "constant", "set_force": 120.0, "max_n": 200.0, "ramp_up": 0.5, "hold": 2.0, "ramp_down": 0.5,
        "rate_n_s": 300.0,
    },
    "session": {"trials": 2, "trial_duration_s": 3.0},
    "safety": {"stop_ramp_s": 1.0},
    "simulation": {"disturbance": {"viscous": 0.5, "coulomb": 0.0}},
}  # fmt: skip


def _prescription(plant: PlantParameters | None) -> tl.Prescription:
    data = copy.deepcopy(BASE)
    if plant is not None:
        data["plant"] = plant.to_dict()
    return parse_prescription(data)


def test_the_plant_table_is_read_and_absent_keeps_the_rigid_plant() -> None:
    rigid = _prescription(None)
    assert rigid.plant_parameters is None
    assert isinstance(session_plant(rigid), CablePlant)
    ideal = _prescription(PlantParameters.ideal())
    assert ideal.plant_parameters == PlantParameters.ideal()
    plant = session_plant(ideal)
    assert isinstance(plant, MujocoCablePlant) and plant.dt == ideal.session.dt
    data = copy.deepcopy(BASE)
    data["plant"] = {"winch": {"drum_raduis": 0.03}}
    with pytest.raises(tl.ValidationError) as err:
        parse_prescription(data)
    assert err.value.field == "plant.winch.drum_raduis" and "drum_radius" in err.value.expected
    data["plant"] = {"timestep": 0.003}
    with pytest.raises(tl.ValidationError) as err:
        parse_prescription(data)
    assert err.value.field == "plant.timestep" and "session.dt_s" in err.value.expected


def _torque_drift(robot: tl.Robot, x: np.ndarray, tensions: np.ndarray) -> np.ndarray:
    """Per sample: the mean over the sample of ``-J(gamma(t))^T tau`` less its value at the sample's start.

    The rigid session holds the torque of each sample's tensions; the MuJoCo plant holds the
    tensions, whose torque drifts with ``gamma`` within the sample (Simpson's rule on the straight
    path between the samples).
    """
    s = np.linspace(0.0, 1.0, 9)[:, None]
    path = x[:-1, 0] + s * (x[1:, 0] - x[:-1, 0])
    torque = -np.sum(robot.jacobian(path) * tensions, axis=-1)
    w = np.array([1, 4, 2, 4, 2, 4, 2, 4, 1]) / 24.0
    return w @ torque - torque[0]


def test_a_session_on_the_ideal_mujoco_plant_agrees_with_the_rigid_one() -> None:
    """The first trial on both plants, with the same draws; the tolerance of the agreement test, re-derived.

    Same reasoning as the plant's agreement test: both integrators are RK4 (their share is below
    1e-9 rad, measured there); the only physical difference is the torque drift within a sample
    ``du`` (:func:`_torque_drift`), which reaches ``gamma`` through the closed loop's response
    ``R_e`` to an input disturbance (the lifted map of the session's CILC on the model linearised
    along the plan): ``|d gamma| <= 1.5 ||R_e||_inf max |du|`` (1.5 for the linearisation). The
    difference must also be explained by it: ``-R_e du`` predicts it to a tenth of its size.
    """
    rigid_p, ideal_p = _prescription(None), _prescription(PlantParameters.ideal())
    rigid = tl.run_session(rigid_p, trials=1).trials[0]
    ideal = tl.run_session(ideal_p, trials=1).trials[0]
    assert not rigid.stopped and not ideal.stopped and rigid.learned and ideal.learned
    n = rigid_p.session.n_steps
    du = _torque_drift(rigid_p.robot, rigid.x, rigid.tensions)
    ref = rigid_p.reference()
    y_d = np.stack([ref.gamma, ref.gamma_dot], axis=-1)
    lin = linearize(robot_system(rigid_p.robot, rigid_p.alpha, rigid_p.session.dt), tl.Reference(ref.t, y_d, 0.005))
    g = rigid_p.gains
    ctl = tl.CILC.paper(0.005, L=g.L, lam=g.lam, L2=g.L2, L3=g.L3, rate=g.rate)
    R_e = lifted_maps(lin, ctl, n, responses=True).R_e
    gain = np.abs(R_e).reshape(n, 2, n).sum(axis=-1).max(axis=0)
    tolerance = 1.5 * gain * np.abs(du).max() + 1e-9
    error = np.abs(ideal.x - rigid.x).max(axis=0)
    assert np.all(error <= tolerance), (error, tolerance)
    predicted = -(R_e @ du).reshape(n, 2)
    measured = (ideal.x - rigid.x)[1:]
    assert np.abs(predicted - measured).max(axis=0) == pytest.approx(0.0, abs=0.1 * np.abs(measured).max())
    assert ideal.mse == pytest.approx(rigid.mse, rel=0.02)


@pytest.mark.parametrize(("kind", "time", "magnitude"), [("jump", 1.0, None), ("velocity", 1.35, -150.0)])
def test_the_supervisor_keeps_its_promises_on_the_realistic_plant(kind: str, time: float, magnitude) -> None:
    """On the [plant] defaults (elastic cables, winches with inertia, friction, a current limit and a
    command delay, the de Leva chain, the spine) a clean trial, then a fault: a sensor jump, or a
    spasm that pushes the leg (tests/test_session.py's cases). The promises hold on this plant too:
    every commanded tension inside the limits, the traction never raised from the stop on and ramped
    down, the leg held where the stop found it (not against a spasm), the faulty trial not learned."""
    p = _prescription(PlantParameters())
    fault = tl.Fault(kind, 1, time) if magnitude is None else tl.Fault(kind, 1, time, magnitude)
    record = tl.run_session(p, faults=(fault,))
    first, faulty = record.trials
    assert not first.stopped and first.learned and faulty.stopped and not faulty.learned
    assert record.memory is record.memories[1] and record.memory.trial == 1
    for tr in record.trials:
        assert np.all(tr.tensions >= p.robot.tension_min) and np.all(tr.tensions <= p.robot.tension_max)
        assert np.max(tr.traction_supervisor) <= p.traction.maximum
        assert np.all(tr.traction >= 0.0)  # the cables pull or are slack
    k, onset = faulty.stop_index, round(time / p.session.dt)
    assert onset <= k and (kind != "jump" or k <= onset + 1)  # a jump is seen in the sample it happens
    assert np.all(np.diff(faulty.traction_supervisor[k - 1 :]) <= 1e-6)
    assert faulty.mode[-1] == "stopped" and faulty.traction_supervisor[-1] < faulty.traction_supervisor[k]
    if kind == "jump":
        assert np.max(np.abs(faulty.x[k:, 0] - faulty.x[k, 0])) < math.radians(0.6)


def test_the_cables_pull_and_the_session_state_is_the_plants() -> None:
    p = _prescription(PlantParameters())
    s = prepare_session(p, (), 1, None, None)
    assert isinstance(s.cables, MujocoCablePlant)
    state = s.cables.init_state(np.array([0.01, 0.0]), s.pre_tensions)
    assert state.x[0] == pytest.approx(0.01, abs=1e-3)  # the brace's angle: the knee sags a little
    assert np.allclose(state.tensions, s.pre_tensions, rtol=1e-6)
    tick = tl.SimulatedClock(p.session.dt).tick(0)
    for tensions in (s.pre_tensions, np.array([5.0, 5.0]), np.array([300.0, 5.0])):
        out, state = s.cables.period(state, tick, tensions, 2.0)
        assert np.all(state.tensions >= 0.0)
        pose = s.cables.plant.true_pose(state.plant)
        assert state.x[0] == pose.brace_gamma and out.traction == pytest.approx(
            s.cables.plant.geometry.traction(pose.tensions, pose.brace_gamma)
        )


def test_a_plant_table_without_mujoco_is_one_clear_error(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    with pytest.raises(tl.ValidationError) as err:
        session_plant(_prescription(PlantParameters()))
    assert err.value.field == "plant" and "tractionlab[mujoco]" in err.value.expected
    assert "\n" not in str(err.value)


def test_cli_run_with_a_plant_table_without_mujoco_is_one_line(tmp_path, monkeypatch, capsys) -> None:
    import tomli_w

    from tractionlab.app.cli import main

    data = copy.deepcopy(BASE)
    data["plant"] = PlantParameters().to_dict()
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(data))
    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        len(err.splitlines()) == 1
        and 'pip install "tractionlab[mujoco]"' in err
        and err.startswith("tractionlab run: error: plant:")
    )
