"""The paper's studies: files, results.json schema, claims that read the data, the CLI."""

from __future__ import annotations

import copy
import json
import math
import re

import numpy as np
import pytest

from tractionlab import ValidationError
from tractionlab.app.cli import main
from tractionlab.paper.claims import check_claims
from tractionlab.paper.scenario import Scenario, default_scenario_text
from tractionlab.paper.studies import Backend, gain_name, reproduce, run_variants, setup, simulate, variants

FIGURES = ("fig6", "fig7", "fig8", "fig9", "fig10")
VARIANTS = {
    "convergence": {"cilc"},
    "structures": {"cilc", "feedback_only", "paper_L0", "no_lambda", "no_previous_error"},
    "learning_gains": {"L=[50,25]", "L=[100,70]", "L=[200,140]"},
    "pid": {"cilc", "pid"},
}


@pytest.fixture(scope="module")
def short() -> Scenario:
    """The paper's scenario, shortened: 3 trials of 2 s (one full period of a faster reference)."""
    return Scenario.paper().replace(trials=3, duration=2.0, period=2.0)


@pytest.fixture(scope="module")
def reproduction(short, tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    return reproduce(short, out, backend="reference"), out


def test_files_written(reproduction):
    result, out = reproduction
    for fig in FIGURES:
        for ext in (".png", ".svg"):
            path = out / f"{fig}{ext}"
            assert path.exists() and path.stat().st_size > 1000, path
    assert (out / "results.json").exists() and (out / "report.md").exists()
    assert set(result.files) == {*(out / f"{f}{e}" for f in FIGURES for e in (".png", ".svg")),
                                 out / "results.json", out / "report.md"}  # fmt: skip


def test_results_json_schema(reproduction, short):
    result, out = reproduction
    data = json.loads((out / "results.json").read_text())
    assert data == json.loads(json.dumps(result.results))
    assert set(data["studies"]) == set(VARIANTS)
    for study, names in VARIANTS.items():
        assert set(data["studies"][study]) == names
        for name in names:
            for key in ("mse_x1", "mse_x2"):
                values = data["studies"][study][name][key]
                assert len(values) == short.trials
                assert all(isinstance(x, float) and math.isfinite(x) and x >= 0 for x in values)
    ca = data["convergence_analysis"]
    assert ca["rho_max"] == pytest.approx(result.analysis.rho_max)
    assert 0 < ca["rho_max"] < 1
    assert Scenario.from_dict(data["scenario"]) == short
    assert {c["verdict"] for c in data["claims"]} <= {"PASS", "FAIL"}
    assert [c["key"] for c in data["claims"]] == [c.key for c in check_claims(data)]


def test_json_numbers_are_the_runs(reproduction):
    """The JSON holds what was simulated: MSE of the kept tracking errors, variant by variant."""
    result, _ = reproduction
    errors = result.runs["cilc"].tracking_errors
    np.testing.assert_allclose(
        np.mean(errors**2, axis=1)[:, 0], result.results["studies"]["convergence"]["cilc"]["mse_x1"]
    )
    same = result.results["studies"]
    assert same["structures"]["cilc"] == same["convergence"]["cilc"] == same["pid"]["cilc"]
    assert same["learning_gains"]["L=[100,70]"] == same["convergence"]["cilc"]
    assert same["learning_gains"]["L=[200,140]"] != same["convergence"]["cilc"]


def test_a_variant_run_names_its_mses_as_trial_results_do(reproduction):
    """``mse`` is the measured error's everywhere, ``tracking_mse`` the true state's (results.json's mse_x1)."""
    result, _ = reproduction
    run = result.runs["cilc"]
    data = result.results["studies"]["convergence"]["cilc"]
    assert run.tracking_mse[:, 0].tolist() == data["mse_x1"] and run.tracking_mse[:, 1].tolist() == data["mse_x2"]
    assert run.mse[:, 0].tolist() == data["mse_measured_x1"] and run.mse[:, 1].tolist() == data["mse_measured_x2"]
    assert run.mse[:, 0].tolist() != run.tracking_mse[:, 0].tolist()
    assert result.backend == Backend.REFERENCE == "reference" and result.results["backend"] == "reference"


def test_the_backend_is_one_of_the_enums_values(short):
    with pytest.raises(ValidationError) as info:
        run_variants(setup(short), variants(short), backend="gpu")
    assert info.value.field == "backend" and '"auto", "fast", "reference"' in str(info.value)


def test_report_shows_claims_figures_and_tables(reproduction):
    result, out = reproduction
    text = (out / "report.md").read_text()
    for claim in result.claims:
        assert claim.statement.replace("|", "\\|") in text and f"**{claim.verdict}**" in text
    # Every row of the claims table has the header's cells (a "|" inside a cell is escaped).
    lines = text.splitlines()
    start = lines.index("| claim | criterion | verdict | evidence |")
    rows = lines[start : start + 2 + len(result.claims)]
    cells = [len(re.findall(r"(?<!\\)\|", row)) for row in rows]
    assert cells == [5] * len(rows), cells
    assert all(re.search(r"\| \*\*(PASS|FAIL|UNTESTED)\*\* \|", row) for row in rows[2:])
    for fig in FIGURES:
        assert f"({fig}.png)" in text
    assert "rho(k)" in text and "Per-trial MSE" in text and "Choices where the paper is silent" in text
    assert "leg.mass = 14 kg" in text  # the scenario's warning reaches the report


def test_same_seed_same_numbers(short, reproduction, tmp_path):
    first = reproduce(short, tmp_path / "a", backend="fast")
    again = reproduce(short, tmp_path / "b", backend="fast")
    assert again.results["studies"] == first.results["studies"]
    other = reproduce(short.replace(seed=short.seed + 1), tmp_path / "c", backend="fast")
    assert other.results["studies"] != first.results["studies"]


def test_fast_core_gives_the_reference_numbers(short, reproduction, tmp_path):
    fast = reproduce(short, tmp_path / "fast", backend="fast")
    assert fast.backend == "fast"
    ref = reproduction[0].results["studies"]
    for study, names in VARIANTS.items():
        for name in names:
            for key in ("mse_x1", "mse_x2"):
                np.testing.assert_allclose(fast.results["studies"][study][name][key], ref[study][name][key], rtol=1e-10)


def test_variants_are_the_papers_structures(short):
    v = variants(short)
    n = short.n_steps
    L, lam = v["cilc"].gains(n, 2, 1)
    ramp = 1 - np.exp(-0.5 * short.dt * np.arange(n))
    np.testing.assert_allclose(L[:, 0, :], ramp[:, None] * [100.0, 70.0])
    np.testing.assert_allclose(lam[:, 0, 0], 0.4 * ramp)
    assert tuple(v["cilc"].feedback.L3.ravel()) == (60.0, 24.0)
    for name in ("feedback_only", "paper_L0", "no_lambda", "no_previous_error"):
        assert not np.any(v[name].feedback.L3)
    assert not np.any(v["feedback_only"].gains(n, 2, 1)[0]) and not np.any(v["feedback_only"].gains(n, 2, 1)[1])
    assert not np.any(v["paper_L0"].gains(n, 2, 1)[0]) and np.any(v["paper_L0"].gains(n, 2, 1)[1])
    assert np.any(v["no_lambda"].gains(n, 2, 1)[0]) and not np.any(v["no_lambda"].gains(n, 2, 1)[1])
    L200 = v[gain_name((200.0, 140.0))].gains(n, 2, 1)[0]
    np.testing.assert_allclose(L200[:, 0, :], ramp[:, None] * [200.0, 140.0])


# ---------------------------------------------------------------- claims read the data
def _good() -> dict:
    falling = [1e-3 * 0.3**i for i in range(6)]
    flat = [2e-3, 2.05e-3, 1.98e-3, 2.02e-3, 2.0e-3, 2.01e-3]
    slower = [1e-3 * 0.6**i for i in range(6)]

    def series(values):
        return {"mse_x1": list(values), "mse_x2": [10 * x for x in values]}

    return {
        "studies": {
            "convergence": {"cilc": series(falling)},
            "structures": {
                "cilc": series(falling), "feedback_only": series(flat), "paper_L0": series(slower),
                "no_lambda": series(slower), "no_previous_error": series([2e-3, *(2 * x for x in falling[1:])]),
            },
            "learning_gains": {"L=[100,70]": series(falling)},
            "pid": {"cilc": series(falling), "pid": series(flat)},
        },
        "convergence_analysis": {"rho_max": 0.907},
        "noise_floor": {"mse_x1": [1e-6] * 6, "mse_x2": [1e-5] * 6},
    }  # fmt: skip


def test_claims_pass_on_supporting_data():
    assert all(c.passed for c in check_claims(_good())), [c for c in check_claims(_good()) if not c.passed]


@pytest.mark.parametrize(
    ("key", "doctor"),
    [
        ("rho_below_one", lambda d: d["convergence_analysis"].update(rho_max=1.02)),
        ("mse_falls", lambda d: d["studies"]["convergence"]["cilc"]["mse_x1"].__setitem__(3, 5e-4)),
        ("mse_falls", lambda d: d["studies"]["convergence"]["cilc"].update(mse_x1=[1e-4] * 6)),
        ("mse_falls", lambda d: d["studies"]["convergence"]["cilc"]["mse_x2"].__setitem__(4, 1e-2)),
        # A tail that rises trial after trial above the floor band fails, however small each rise.
        ("mse_falls", lambda d: d["studies"]["convergence"]["cilc"].update(
            mse_x1=[1e-2, 1e-3, 1.04e-3, 1.08e-3, 1.12e-3, 1.16e-3])),
        # Once converged (within 1 % of the first excess), a rise out of that band fails.
        ("mse_falls", lambda d: d["studies"]["convergence"]["cilc"].update(mse_x1=[*RISE_IN_BAND[:5], 4e-5])),
        # The floor is what makes a trial converged: with a floor as high as the MSE, nothing is left to learn.
        ("mse_falls", lambda d: d["noise_floor"].update(mse_x1=[2e-3] * 6)),
        ("pid_no_improvement", lambda d: d["studies"]["pid"]["pid"].update(mse_x1=[2e-3 * 1.5**i for i in range(6)])),
        ("full_cilc_smallest", lambda d: d["studies"]["structures"]["no_lambda"].update(mse_x1=[1e-6] * 6)),
        ("previous_error_first_trial",
         lambda d: d["studies"]["structures"]["no_previous_error"]["mse_x1"].__setitem__(0, 0.9e-3)),
        ("pid_no_improvement", lambda d: d["studies"]["pid"]["pid"].update(mse_x1=[2e-4 * 0.8**i for i in range(6)])),
        ("cilc_beats_pid", lambda d: d["studies"]["pid"]["cilc"]["mse_x1"].__setitem__(5, 1.0)),
    ],
)  # fmt: skip
def test_a_doctored_result_flips_its_claim(key, doctor):
    data = copy.deepcopy(_good())
    doctor(data)
    verdicts = {c.key: c.passed for c in check_claims(data)}
    assert verdicts[key] is False
    others = {k: p for k, p in verdicts.items() if k != key}
    assert all(others.values()), others


RISE_IN_BAND = [1e-3, 3e-4, 9e-5, 2.7e-5, 2.0e-6, 2.9e-6]  # the last rise stays within 1 % of the first excess


def test_a_rise_inside_the_floor_band_passes():
    data = copy.deepcopy(_good())
    data["studies"]["convergence"]["cilc"]["mse_x1"] = list(RISE_IN_BAND)
    assert {c.key: c.passed for c in check_claims(data)}["mse_falls"]


def test_one_trial_cannot_test_a_trend():
    data = copy.deepcopy(_good())
    for study in data["studies"].values():
        for series in study.values():
            series["mse_x1"], series["mse_x2"] = series["mse_x1"][:1], series["mse_x2"][:1]
    verdicts = {c.key: c.verdict for c in check_claims(data)}
    assert verdicts["mse_falls"] == "UNTESTED" and verdicts["pid_no_improvement"] == "UNTESTED"
    assert verdicts["rho_below_one"] == "PASS"


def test_the_floor_is_each_trial_rerun_with_learning_frozen(reproduction, short):
    result, _ = reproduction
    floor = result.results["noise_floor"]
    mse = result.results["studies"]["convergence"]["cilc"]
    assert len(floor["mse_x1"]) == len(floor["mse_x2"]) == short.trials
    # Trial 1 of the learning run had no feedforward; rerun with the learned one it does far better.
    assert floor["mse_x1"][0] < mse["mse_x1"][0] / 2


def test_a_floor_of_the_wrong_length_is_an_error():
    data = copy.deepcopy(_good())
    data["noise_floor"]["mse_x1"] = [1e-6] * 5
    with pytest.raises(KeyError, match="noise_floor"):
        check_claims(data)


# ---------------------------------------------------------------- simulate and the CLI
def test_simulate_with_a_traction_profile(short, tmp_path):
    s = short.replace(trials=2, traction={"mode": "constant", "set_force": 200.0, "ramp_up": 0.5, "hold": 1.0})
    sim = simulate(s, tmp_path, controller="cilc")
    assert (tmp_path / "traction.png").exists() and (tmp_path / "trials.npz").exists()
    assert "traction" in sim.summary and len(sim.summary["mse_x1"]) == 2
    data = np.load(tmp_path / "trials.npz")
    assert np.all(data["tensions"] >= s.robot.tension_min - 1e-9)
    assert np.all(data["tensions"] <= s.robot.tension_max + 1e-9)


def test_simulate_refuses_an_unknown_controller(short, tmp_path):
    with pytest.raises(ValidationError, match="controller"):
        simulate(short, tmp_path, controller="fuzzy")


def test_setup_uses_the_scenarios_plant(short):
    st = setup(short)
    assert st.plant.method == short.plant and st.plant.substeps == short.substeps
    assert st.reference.n_steps == short.n_steps


def test_cli_scenario_analyze_simulate(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    assert main(["scenario", "--out", str(path)]) == 0
    assert path.read_text() == default_scenario_text()
    assert main(["scenario", "--out", str(path)]) == 2  # refuses to overwrite without --force
    text = path.read_text().replace("duration = 30.0", "duration = 2.0").replace("period = 10.0 ", "period = 2.0 ")
    path.write_text(text)
    capsys.readouterr()
    assert main(["analyze", str(path)]) == 0
    assert "verdict: converges" in capsys.readouterr().out
    assert main(["simulate", str(path), "--trials", "2", "--controller", "pid", "--out", str(tmp_path / "sim")]) == 0
    assert (tmp_path / "sim" / "simulation.json").exists()


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [("dt = 0.005", "dt = 0", "simulation.dt"), ("mass = 14.0", "mass = -14.0", "robot.leg.mass")],
)
def test_cli_bad_scenario_one_clear_line(tmp_path, capsys, old, new, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(default_scenario_text().replace(old, new, 1))
    for argv in (["reproduce", "--scenario", str(bad), "--out", str(tmp_path / "o")], ["analyze", str(bad)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and field in err[0] and "Traceback" not in err[0]


def test_tune_pid_still_picks_the_shipped_gain():
    from tractionlab.paper.studies import tune_pid

    s = Scenario.paper()
    tuning = tune_pid(s)
    assert tuning.ki == s.pid.ki
    # The choice has its margin: twice the gain is stable, four times is not.
    assert tuning.stable[2 * tuning.ki] and not tuning.stable[4 * tuning.ki]
    assert tuning.mse[tuning.ki] == min(tuning.mse[k] for k in tuning.mse if tuning.stable.get(2 * k, False))
