"""Sessions: the plan check, the simulated loop, fault injection end to end, the record and the CLI."""

from __future__ import annotations

import contextlib
import copy
import csv
import io
import math
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _builders import FAULT_CASES, session_prescription
from tractionlab.app import cli
from tractionlab.clinic.prescription import parse_prescription
from tractionlab.clinic.session import FAULT_KINDS, Fault, check_prescription, run_session
from tractionlab.control.ilc import LearningMemory
from tractionlab.core.units import deg
from tractionlab.core.validation import ValidationError

BASE = session_prescription(trials=2)


def prescription(**changes):
    d = copy.deepcopy(BASE)
    for path, value in changes.items():
        table, key = path.split("__")
        d[table][key] = value
    return parse_prescription(d)


P = prescription()
DT = P.session.dt


@pytest.fixture(scope="module")
def clean():
    return run_session(P)


@pytest.fixture(scope="module")
def one_trial():
    return run_session(P, trials=1)


# ---------------------------------------------------------------------------- the check
def test_check_matches_closed_forms_and_flags_a_start_in_motion():
    p = prescription(motion__fade_in_s=0.0)  # a pure sine: closed-form peaks, but it starts moving
    report = check_prescription(p)
    items = {it.name: it for it in report.items}
    w = 2 * math.pi / 3.0
    assert items["range of motion"].value == pytest.approx(8.0, rel=1e-3)
    assert items["velocity"].value == pytest.approx(8.0 * w, rel=1e-6)
    # From rest to 8 w deg/s in one period.
    assert items["acceleration"].value == pytest.approx(8.0 * w / DT, rel=1e-9)
    assert not items["acceleration"].ok and "starts at rest" in items["acceleration"].detail
    # With the fade-in the planned acceleration is the analytic peak, well inside the limit.
    faded = {it.name: it for it in check_prescription(P).items}
    ref = P.reference()
    assert faded["acceleration"].ok
    assert faded["acceleration"].value == pytest.approx(np.rad2deg(np.max(np.abs(ref.gamma_ddot))), rel=0.02)
    # rho of eq. (19): max_k |1 - l2(k) dt / I| over the samples that learn (k >= 1), with this
    # patient's inertia and the ramped gain l2(k) = (1 - exp(-rate k dt)) 70.
    k = np.arange(1, p.session.n_steps)
    l2 = -np.expm1(-p.gains.rate * k * DT) * 70.0
    assert report.rho == pytest.approx(np.max(np.abs(1.0 - l2 * DT / p.robot.inertia)), rel=1e-9)
    assert report.converges


@pytest.mark.parametrize(
    ("changes", "failing"),
    [
        ({"motion__amplitude_deg": 10.0}, "range of motion"),
        ({"motion__period_s": 1.0, "motion__fade_in_s": 1.0}, "velocity"),
        ({"safety__tension_max_n": 80.0}, "tensions along the plan"),
        ({"traction__ramp_up": 0.1}, "traction rate"),
        ({"gains__L": [100.0, 3000.0]}, "CILC convergence rho"),
    ],
)
def test_check_reports_each_infeasibility_and_run_refuses(changes, failing):
    d = copy.deepcopy(BASE)
    for path, value in changes.items():
        table, key = path.split("__")
        d.setdefault(table, {})[key] = value
    p = parse_prescription(d)
    report = check_prescription(p)
    bad = [it.name for it in report.items if not it.ok]
    assert failing in bad and not report.ok
    assert "NOT feasible" in report.text()
    with pytest.raises(ValidationError, match=failing):
        run_session(p)


def _items(p):
    return {it.name: it for it in check_prescription(p).items}


def test_check_evaluates_the_trajectory_between_the_samples():
    # A 1 deg minimum-jerk move between two waypoints one period apart: on the control grid its
    # velocity and acceleration are 0 (a minimum-jerk segment starts and ends at rest).
    d = copy.deepcopy(BASE)
    d["motion"] = {
        "alpha_deg": 10.0,
        "type": "min_jerk",
        "waypoints": [[0.0, 0.0], [1.0, 0.0], [1.01, 1.0], [3.0, 1.0]],
    }
    d["session"]["dt_s"] = 0.01
    p = parse_prescription(d)
    ref = p.reference()
    assert np.max(np.abs(ref.gamma_dot)) == 0.0 and np.max(np.abs(ref.gamma_ddot)) < 1e-9
    items = _items(p)
    # Closed forms of the segment: peak velocity 15/8 D/T, peak acceleration 10 / sqrt(3) D/T^2.
    assert not items["velocity"].ok and items["velocity"].value == pytest.approx(1.875 * 1.0 / 0.01, rel=1e-3)
    assert "between the control samples" in items["velocity"].detail
    assert not items["acceleration"].ok
    assert items["acceleration"].value == pytest.approx(10 / math.sqrt(3) * 1.0 / 0.01**2, rel=0.02)
    with pytest.raises(ValidationError, match="velocity"):
        run_session(p)


def test_check_predicts_the_stop_a_noisy_sensor_causes():
    # gamma_noise_deg = 1 is inside the prescription's range, but the pose noise moves the cable
    # lengths the supervisor expects by more than its 5 mm tolerance: every trial stopped at t = 0.
    d = copy.deepcopy(BASE)
    d["simulation"] = {"gamma_noise_deg": 1.0}
    p = parse_prescription(d)
    items = _items(p)
    assert not items["sensor noise"].ok and items["sensor noise"].value == pytest.approx(10.0)
    assert not items["length cross-check noise"].ok and items["length cross-check noise"].value > 5.0
    dry = items["dry run of trial 1"]
    assert not dry.ok and "length_mismatch" in dry.detail and "t = 0.000 s" in dry.detail
    # The run does what the dry run said.
    record = run_session(p, trials=1, require_check=False)
    assert record.trials[0].stop_index == 0 and record.events[0].kind == "length_mismatch"


def test_check_predicts_the_stop_of_a_tight_tracking_limit():
    p = prescription(limits__tracking_error_deg=0.3)
    items = _items(p)
    dry = items["dry run of trial 1"]
    assert [name for name, it in items.items() if not it.ok] == ["dry run of trial 1"]  # nothing else sees it
    assert not dry.ok and "tracking_error" in dry.detail
    record = run_session(p, trials=1, require_check=False)
    tr = record.trials[0]
    assert tr.stopped and record.events[0].kind == "tracking_error"
    assert f"t = {tr.t[tr.stop_index]:.3f} s" in dry.detail  # the same sample
    with pytest.raises(ValidationError, match="dry run"):
        run_session(p)


def test_the_dry_run_is_the_first_trial_of_the_run(one_trial):
    dry = _items(P)["dry run of trial 1"]
    tr = one_trial.trials[0]
    assert dry.ok and "no stop" in dry.detail
    assert dry.value == pytest.approx(np.rad2deg(np.max(np.abs(tr.gamma_d - tr.y[:, 0]))), rel=1e-12)
    assert dry.value < dry.limit


# ---------------------------------------------------------------------------- a clean session
def test_clean_session_learns_and_stays_inside_limits(clean):
    assert not clean.stopped and clean.events == ()
    assert [tr.learned for tr in clean.trials] == [True, True]
    assert clean.memory.trial == 2
    assert clean.trials[1].mse < 0.7 * clean.trials[0].mse  # learning reduces the error (eq. 17)
    for tr in clean.trials:
        assert np.all(tr.tensions >= P.robot.tension_min) and np.all(tr.tensions <= P.robot.tension_max)
        assert np.max(tr.traction_supervisor) <= P.traction.maximum
        assert np.all(tr.mode == "run")
        # The supervisor passed the distribution's tensions through unchanged.
        np.testing.assert_array_equal(tr.tensions, tr.tensions_command)


def test_trials_are_independent_of_the_ones_before(clean, one_trial):
    np.testing.assert_array_equal(clean.trials[0].x, one_trial.trials[0].x)
    np.testing.assert_array_equal(clean.memories[1].u_f, one_trial.memory.u_f)


def test_plant_sees_only_the_supervisors_tensions(one_trial):
    """Re-simulate the leg from the recorded applied tensions alone: the same trajectory."""
    from tractionlab.model.dynamics import LegPlant

    tr = one_trial.trials[0]
    plant = LegPlant(P.robot, P.alpha, P.simulation.disturbance)
    x = tr.x[0]
    for k in range(tr.tensions.shape[0]):
        u = float(P.robot.generalized_torque(tr.tensions[k], x[0]))
        x = plant.rk4_step(k * DT, x, u, DT, 2)
        np.testing.assert_allclose(x, tr.x[k + 1], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------- fault injection
def test_every_fault_kind_is_tested():
    assert set(FAULT_CASES) == set(FAULT_KINDS)


def _first_visible(kind: str, tr, onset: int) -> int:
    """The first sample at which the fault is visible in what the supervisor received (recomputed here)."""
    lim, y = P.limits, tr.y
    if kind == "traction":
        f = np.array([
            P.robot.traction_force(t, g) if np.all(np.isfinite(t)) else np.nan
            for t, g in zip(tr.tensions_command, y[:-1, 0], strict=True)
        ])  # fmt: skip
        # The load cell (noise up to 1 N, SensorNoise) may see the drift first: at sample k it reads
        # the traction applied at k - 1, so the first sample it can see is one after the commanded
        # traction comes within 1 N of the maximum (the drift is 0.3 N a period).
        near = np.flatnonzero(f > P.traction.maximum - 1.0)
        over = np.flatnonzero(f > P.traction.maximum)
        return int(over[0]) if over.size else int(near[0]) + 1
    if kind == "velocity":
        return int(np.flatnonzero(np.abs(y[:, 1]) > lim.velocity)[0])
    if kind == "acceleration":
        a = np.abs(np.diff(y[:, 1])) / DT
        return int(np.flatnonzero(a > lim.acceleration)[0]) + 1
    if kind == "side_bending":
        return int(np.flatnonzero(np.abs(y[:, 0]) > lim.side_bending)[0])
    if kind == "tracking_error":
        return int(np.flatnonzero(np.abs(tr.gamma_d - y[:, 0]) > lim.tracking_error)[0])
    return onset


@pytest.mark.parametrize("kind", list(FAULT_CASES))
def test_fault_injection_stops_within_one_period_and_freezes_learning(kind, one_trial):
    time, magnitude = FAULT_CASES[kind]
    rec = run_session(P, faults=(Fault(kind, 1, time, magnitude),))
    assert len(rec.trials) == 2  # the session ends with the faulty trial (a stop is latched)
    first, faulty = rec.trials
    assert not first.stopped and first.learned
    assert faulty.stopped and not faulty.learned
    onset = round(time / DT)
    visible = _first_visible(kind, faulty, onset)
    # The stop starts at the first sample where the fault is visible: within one control period.
    if kind == "traction":  # the measured traction may cross first: within the load cell's 1 N
        assert onset <= faulty.stop_index <= visible + 1
        assert visible - faulty.stop_index <= math.ceil(1.0 / (FAULT_KINDS["traction"][0] * DT)) + 1
    else:
        assert onset <= visible <= faulty.stop_index <= visible + 1
    if kind not in ("traction", "velocity", "side_bending", "tracking_error"):
        assert faulty.stop_index - onset <= 1
    t_stop = rec.trial_starts[1] + faulty.t[faulty.stop_index]
    kinds_at_stop = {e.kind for e in faulty.events if e.time == pytest.approx(t_stop)}
    assert kind in kinds_at_stop
    # No commanded tension or traction beyond its limit at any sample, in any mode.
    for tr in rec.trials:
        assert np.all(tr.tensions >= P.robot.tension_min) and np.all(tr.tensions <= P.robot.tension_max)
        assert np.max(tr.traction_supervisor) <= P.traction.maximum
        # At the true pose (the supervisor knows the pose only to the sensor noise).
        assert np.max(tr.traction) <= P.traction.maximum * 1.001
    # The stop never raises the traction (not even at the stop sample), and ramps it down to the
    # least traction that holds the leg where the stop found it (u = G there, one cable at its minimum).
    assert faulty.mode[-1] == "stopped"
    k = faulty.stop_index
    assert np.all(np.diff(faulty.traction_supervisor[k - 1 :]) <= 1e-6)
    assert faulty.traction_supervisor[-1] < faulty.traction_supervisor[k]
    poses = [g for g in (faulty.y[k - 1, 0], faulty.y[k, 0]) if np.isfinite(g) and abs(g) < 0.5]
    floors = [float(P.robot.tensions(P.robot.gravity_torque(g, P.alpha), 0.0, g).traction_range[0]) for g in poses]
    assert faulty.traction_supervisor[-1] <= max(floors) + 1.0
    # The leg is held where the stop found it (the spasm faults keep pushing: not those). The hold
    # torque is limited to what the ramp's traction allows, so a leg in motion settles within 0.6 deg.
    if kind not in ("velocity", "side_bending", "tracking_error"):
        k = faulty.stop_index
        assert np.max(np.abs(faulty.x[k:, 0] - faulty.x[k, 0])) < deg(0.6)
    # The learning memory is unchanged by the faulty trial, and equals a run of the first trial alone.
    assert rec.memory is rec.memories[1]
    assert rec.memory.trial == 1
    for name in ("u_f", "e_prev", "u_b_prev"):
        np.testing.assert_array_equal(getattr(rec.memory, name), getattr(one_trial.memory, name))


def test_reset_after_stop_continues_from_the_memory_before_the_fault():
    rec = run_session(prescription(session__trials=3), faults=(Fault("tension", 1, 1.0),), reset_after_stop=True)
    assert [tr.learned for tr in rec.trials] == [True, False, True]
    np.testing.assert_array_equal(rec.memories[2].u_f, rec.memories[1].u_f)
    assert rec.memory.trial == 2
    assert [e.kind for e in rec.events] == ["tension", "reset"]


# ---------------------------------------------------------------------------- the record and the CLI
def test_record_folder_round_trip(tmp_path):
    rec = run_session(P, faults=(Fault("jump", 1, 1.0),))
    paths = rec.write(tmp_path / "rec")
    names = sorted(p.name for p in paths)
    assert names == ["events.csv", "memory.npz", "summary.toml", "trials.npz"]
    summary = tomllib.loads((tmp_path / "rec" / "summary.toml").read_text())
    assert summary["trials_run"] == 2 and summary["stopped"] is True
    assert [t["learned"] for t in summary["trial"]] == [True, False]
    with open(tmp_path / "rec" / "events.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["kind"] for r in rows] == [e.kind for e in rec.events]
    mem = LearningMemory.load(tmp_path / "rec" / "memory.npz")
    np.testing.assert_array_equal(mem.u_f, rec.memory.u_f)
    data = np.load(tmp_path / "rec" / "trials.npz")
    np.testing.assert_array_equal(data["trial1_tensions"], rec.trials[1].tensions)


def test_record_to_an_unwritable_place_is_a_validation_error(tmp_path):
    rec = run_session(P, trials=1)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValidationError, match="out"):
        rec.write(blocker / "sub")


def _cli(args):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(args)
    return status, out.getvalue(), err.getvalue()


def test_cli_check_and_run(tmp_path):
    d = copy.deepcopy(BASE)
    d["session"]["trials"] = 1
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(d))
    status, out, _ = _cli(["check", str(path)])
    assert status == 0 and "verdict: feasible" in out
    status, out, err = _cli(["run", str(path), "--out", str(tmp_path / "rec")])
    assert status == 0, err
    assert (tmp_path / "rec" / "summary.toml").exists() and "learned" in out
    assert (tmp_path / "rec" / "session.png").exists()

    d["motion"]["amplitude_deg"] = 12.0  # beyond this patient's side bending (9 deg)
    path.write_text(tomli_w.dumps(d))
    status, out, err = _cli(["run", str(path), "--out", str(tmp_path / "rec2")])
    assert status == 1 and "FAIL range of motion" in out and not (tmp_path / "rec2").exists()

    d["motion"]["amplitude_deg"] = "big"
    path.write_text(tomli_w.dumps(d))
    status, out, err = _cli(["run", str(path)])
    assert status == 2
    assert err.strip().splitlines() == [
        "tractionlab run: error: motion.amplitude_deg: expected a finite real number, got 'big'"
    ]


def test_cli_run_trials_must_be_positive(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(BASE))
    status, _, err = _cli(["run", str(path), "--trials", "0", "--out", str(tmp_path / "r")])
    assert status == 2 and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("trials", ["0", "3", "150"])
def test_cli_run_trials_within_the_prescription(tmp_path, trials):
    # BASE prescribes 2 trials: --trials must be in [1, 2].
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(BASE))
    status, _, err = _cli(["run", str(path), "--trials", trials, "--out", str(tmp_path / "r")])
    assert status == 2 and err.strip().splitlines()[-1].startswith("tractionlab run: error: --trials:")
    assert not (tmp_path / "r").exists()
    with pytest.raises(ValidationError, match="trials"):
        run_session(P, trials=P.session.trials + 1)


def test_a_fault_on_the_final_sample_is_a_stop_and_nothing_is_learned(one_trial):
    # A sensor jump at t = T is seen only in e(N): it must go through the supervisor.
    rec = run_session(P, trials=1, faults=(Fault("jump", 0, P.session.trial_duration, deg(8.0)),))
    tr = rec.trials[0]
    assert tr.stopped and tr.stop_index == P.session.n_steps and not tr.learned
    assert "jump" in {e.kind for e in tr.events}
    assert rec.memory is rec.memories[0]  # the feedforward is unchanged
    # Up to the final sample the trial is the clean one (the fault changes nothing before it).
    n = P.session.n_steps
    np.testing.assert_array_equal(tr.x[: n + 1], one_trial.trials[0].x)
    assert one_trial.trials[0].learned and not one_trial.trials[0].stopped


def test_the_cables_carry_the_spine_demand_plus_the_legs_load(one_trial):
    # The profile is the traction on the spine: the distribution is asked for it plus the leg's
    # axial load at the measured pose; with the torque feasible the command gives exactly that.
    from tractionlab.model.dynamics import leg_axial_load

    tr = one_trial.trials[0]
    n = P.session.n_steps
    y = tr.y[:n]
    cable = np.array([P.robot.traction_force(t, g) for t, g in zip(tr.tensions_command, y[:, 0], strict=True)])
    load = leg_axial_load(P.robot, y[:, 0], P.alpha, y[:, 1])
    np.testing.assert_array_equal(tr.traction_demand[:n], P.traction_profile()[:n])
    hold = tr.traction_demand[:n] > 20.0  # above the traction floor the distribution meets the demand
    assert hold.sum() > n // 2
    np.testing.assert_allclose(cable[hold], tr.traction_demand[:n][hold] + load[hold], rtol=1e-9, atol=1e-6)
    assert float(np.min(load)) > 40.0  # alpha = 10 deg: the leg's weight along its axis matters


def test_check_flags_a_traction_step_from_the_pre_trial_hold():
    # A constant 150 N from t = 0 (ramp_up = 0): the run would stop at sample 0 of every trial.
    d = copy.deepcopy(BASE)
    d["traction"] = {"mode": "constant", "set_force": 100.0, "ramp_up": 0.0, "hold": 2.5, "ramp_down": 0.5,
                     "max_n": 200.0, "rate_n_s": 300.0}  # fmt: skip
    p = parse_prescription(d)
    items = {it.name: it for it in check_prescription(p).items}
    assert not items["traction rate"].ok
    assert items["traction rate"].value >= 100.0 / DT * 0.99  # the step from the pre-trial hold
    with pytest.raises(ValidationError, match="traction rate"):
        run_session(p)
    # The run agrees: without the check, trial 1 stops at its first sample on the traction rate.
    rec = run_session(p, trials=1, require_check=False)
    assert rec.trials[0].stop_index == 0 and "traction_rate" in {e.kind for e in rec.trials[0].events}


def test_summary_is_written_last(tmp_path, monkeypatch):
    # If a file of the record cannot be written, no summary.toml claims a complete record.
    rec = run_session(P, trials=1)
    from tractionlab.clinic import session as session_module

    def broken(path, arrays):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(session_module, "write_npz_atomic", broken)
    with pytest.raises(ValidationError, match="out"):
        rec.write(tmp_path / "rec")
    assert not (tmp_path / "rec" / "summary.toml").exists()


def test_cli_run_reports_unwritable_plots_in_one_line(tmp_path, monkeypatch):
    from tractionlab.viz import plotting

    def broken(record, stem):
        raise OSError(13, "Permission denied")

    monkeypatch.setattr(plotting, "plot_session", broken)
    d = copy.deepcopy(BASE)
    d["session"]["trials"] = 1
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(d))
    status, out, err = _cli(["run", str(path), "--out", str(tmp_path / "rec")])
    assert status == 2 and "learned" in out  # the session's summary is printed before the plots
    assert err.strip().splitlines() == [
        f"tractionlab run: error: the plots could not be written to {tmp_path / 'rec'} (Permission denied); "
        "the record above is complete"
    ]
    assert (tmp_path / "rec" / "summary.toml").exists()


def test_fault_objects_are_validated():
    with pytest.raises(ValidationError, match=r"fault\.kind"):
        Fault("gremlin", 0, 1.0)
    with pytest.raises(ValidationError, match=r"fault\.time"):
        Fault("jump", 0, -1.0)
    assert Fault("jump", 0, 1.0).value == deg(4.0)


run_mutation = st.tuples(
    st.sampled_from([
        ("limits", "side_bending_deg"), ("limits", "velocity_deg_s"), ("limits", "acceleration_deg_s2"),
        ("limits", "tracking_error_deg"), ("motion", "amplitude_deg"), ("motion", "alpha_deg"),
        ("traction", "set_force"), ("traction", "max_n"), ("traction", "rate_n_s"), ("gains", "L2"),
        ("gains", "lam"), ("gains", "rate"), ("safety", "stop_ramp_s"), ("safety", "jump_deg"),
        ("simulation", "gamma_noise_deg"), ("simulation", "initial_error_deg"), ("session", "dt_s"),
    ]),
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(min_value=-1e6, max_value=1e6),
        st.floats(min_value=0.1, max_value=30.0),
        st.floats(min_value=0.1, max_value=30.0),
        st.lists(st.floats(min_value=-1e6, max_value=1e6), min_size=2, max_size=2),
        st.text(max_size=4),
    ),
)  # fmt: skip


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(run_mutation, min_size=1, max_size=2))
def test_cli_run_on_extreme_prescriptions_never_crashes(mutations):
    d = copy.deepcopy(BASE)
    d["session"]["trials"] = 1
    d["session"]["trial_duration_s"] = 3.0
    for (table, key), value in mutations:
        d.setdefault(table, {})[key] = value
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.toml"
        path.write_text(tomli_w.dumps(d))
        status, out, err = _cli(["run", str(path), "--out", str(Path(tmp) / "rec")])
        if status == 0:
            summary = tomllib.loads((Path(tmp) / "rec" / "summary.toml").read_text())
            assert summary["trials_run"] == 1 and not summary["stopped"]
    assert status in (0, 1, 2)
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("tractionlab run: error: ")
    else:
        assert "verdict:" in out


EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("prescription*.toml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_every_example_prescription_is_feasible_and_runs(path):
    from tractionlab.clinic.prescription import load_prescription

    p = load_prescription(path)
    assert check_prescription(p).ok
    rec = run_session(p, trials=1)
    tr = rec.trials[0]
    assert not tr.stopped and tr.learned
    assert np.max(np.abs(tr.gamma_d - tr.x[:, 0])) < p.limits.tracking_error
    assert np.max(tr.traction_supervisor) <= p.traction.maximum
