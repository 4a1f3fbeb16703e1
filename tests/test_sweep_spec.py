"""The sweep without a cluster: its file read strictly, the population, the chunks, the Parquet store, the summary."""

from __future__ import annotations

import copy
import itertools
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tractionlab import Patient, ValidationError, analyze_convergence, run_batch
from tractionlab.app.cli import main
from tractionlab.core.units import deg
from tractionlab.model.systems import robot_system
from tractionlab.paper.scenario import Scenario
from tractionlab.sweep import store
from tractionlab.sweep.population import draw_population
from tractionlab.sweep.spec import ControllerKind, PlantModel, load_sweep, parse_sweep
from tractionlab.sweep.summary import Outcome, run_table, summarize
from tractionlab.sweep.work import chunk_bounds, chunk_runs, chunk_size, reference_of, run_chunk, scaled_disturbance

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sweep.toml"
try:
    import pyarrow  # noqa: F401
except ImportError:  # the sweep extra is not installed: the Parquet tests cannot run
    HAS_PYARROW = False
else:
    HAS_PYARROW = True
needs_pyarrow = pytest.mark.skipif(not HAS_PYARROW, reason="needs the sweep extra (pyarrow)")


def example() -> dict:
    return tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))


def small(**changes) -> dict:
    """The example made small: 6 patients, 3 trials of 1 s, analysis on short windows."""
    data = example()
    data["population"]["size"] = 6
    data["simulation"].update(trials=3, duration=1.0)
    data["analysis"]["window"] = 20
    data["sweep"]["chunk_patients"] = 2
    for dotted, value in changes.items():
        *path, key = dotted.split(".")
        node = data
        for p in path:
            node = node[p]
        node[key] = value
    return data


# ------------------------------------------------------------------------------------ the file
def test_example_holds_the_paper_scenario_physics() -> None:
    spec = load_sweep(EXAMPLE)
    paper = Scenario.paper()
    assert spec.seed == paper.seed and spec.trials == paper.trials and spec.n_steps == paper.n_steps
    assert spec.dt == paper.dt and spec.alpha == paper.alpha and spec.substeps == paper.substeps
    assert spec.plant is PlantModel.RK4 and paper.plant == "rk4"
    assert spec.disturbance == paper.disturbance
    assert spec.initial_error == paper.initial_error and spec.noise == paper.noise
    assert (spec.amplitude, spec.period) == (paper.amplitude, paper.period)
    cilc = spec.controller("cilc")
    assert (100.0, 70.0) in cilc.grid["L"] and cilc.grid["lam"] == (paper.cilc.lam,)
    assert cilc.fixed == {"rate": paper.cilc.rate, "L2": paper.cilc.L2, "L3": paper.cilc.L3}
    pid = spec.controller("pid").points()[0]
    assert (pid.kp, pid.ki, pid.kd) == (paper.pid.kp, paper.pid.ki, paper.pid.kd)
    assert [p.label for p in spec.points] == [
        "cilc L=[50,25] lam=0.4", "cilc L=[100,70] lam=0.4", "cilc L=[200,140] lam=0.4", "pid kp=360 ki=4000 kd=144",
    ]  # fmt: skip


def test_gain_grid_is_the_product_in_file_order() -> None:
    data = example()
    data["controllers"][0]["lam"] = [0.2, 0.4]
    spec = parse_sweep(data)
    cilc = [p for p in spec.points if p.kind is ControllerKind.CILC]
    assert [(p.l1, p.lam) for p in cilc] == [(50, 0.2), (50, 0.4), (100, 0.2), (100, 0.4), (200, 0.2), (200, 0.4)]
    assert [p.index for p in cilc] == list(range(6))


BAD = [
    ("simulation.plant", "mujoco", 'simulation.plant: expected one of "rk4", "euler"'),
    ("simulation.trials", 0, "simulation.trials: expected a whole number in [1, 10000]"),
    ("simulation.duration", 1.0025, "simulation.duration: expected a whole number"),
    ("simulation.extra", 1, "simulation.extra: expected one of the keys"),
    ("population.kind", "sobol", 'population.kind: expected one of "random", "grid"'),
    ("population.height.low", 0.5, "population.height.low: expected a number in [1, 2.5] m"),
    ("population.height.high", 1.1, "population.height.low: expected a range (low, high) with low < high"),
    ("population.bmi.high", 80.0, "population.bmi: expected a BMI range that with the heights gives body masses"),
    ("population.sex.values", ["male", "other"], 'population.sex.values[1]: expected "male" or "female"'),
    ("population.sex.weights", [1.0], "population.sex.weights: expected a list of 2 weights"),
    (
        "population.disturbance_level.distribution",
        "cauchy",
        "population.disturbance_level.distribution: expected one of",
    ),
    ("disturbance.viscous", -1.0, "disturbance.viscous: expected a number >= 0"),
    ("uncertainty.noise_deg", "x", "uncertainty.noise_deg: expected a finite real number"),
    ("analysis.theory", 1, "analysis.theory: expected true or false"),
    ("outcome.rms_tolerance_deg", 0.0, "outcome.rms_tolerance_deg: expected a number in (0, 90] deg"),
    ("sweep.chunk_patients", 0, "sweep.chunk_patients: expected a whole number in [1, 1000000]"),
    ("seed", -1, "seed: expected a whole number in [0, "),
]


@pytest.mark.parametrize(("field", "value", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_field_is_named_by_its_dotted_path(field: str, value, message: str) -> None:
    data = example()
    *path, key = field.split(".")
    node = data
    for p in path:
        node = node[p]
    node[key] = value
    with pytest.raises(ValidationError) as err:
        parse_sweep(data)
    assert str(err.value).startswith(message), str(err.value)


def test_bad_controllers_are_named_with_their_index() -> None:
    data = example()
    data["controllers"][1]["kp"] = [360.0, -1.0]
    with pytest.raises(ValidationError, match=r"^controllers\[1\]\.kp\[1\]: expected a number in \[0, 1e\+12\]"):
        parse_sweep(data)
    data = example()
    data["controllers"][1]["name"] = "cilc"
    with pytest.raises(ValidationError, match=r"^controllers\[1\]\.name: expected a name no other controller has"):
        parse_sweep(data)
    data = example()
    data["controllers"][0]["kind"] = "mpc"
    with pytest.raises(ValidationError, match=r'^controllers\[0\]\.kind: expected one of "cilc", "pid"'):
        parse_sweep(data)
    data = example()
    data["controllers"][0]["kp"] = [1.0]  # a PID gain on a CILC
    with pytest.raises(ValidationError, match=r"^controllers\[0\]\.kp: expected one of the keys"):
        parse_sweep(data)


def test_missing_and_conflicting_tables() -> None:
    for table in ("simulation", "reference", "disturbance", "uncertainty", "population"):
        data = example()
        del data[table]
        with pytest.raises(ValidationError, match=rf"^{table}: expected a table"):
            parse_sweep(data)
    data = example()
    data["population"]["body_mass"] = {"values": [70.0]}
    with pytest.raises(ValidationError, match=r"^population\.bmi: expected no bmi: body_mass is given"):
        parse_sweep(data)
    data = example()
    data["population"]["kind"] = "grid"
    with pytest.raises(ValidationError, match=r"^population\.size: expected no size"):
        parse_sweep(data)
    del data["population"]["size"]
    with pytest.raises(ValidationError, match=r"^population\.sex\.weights: expected no weights in a grid"):
        parse_sweep(data)
    del data["population"]["sex"]["weights"]
    with pytest.raises(
        ValidationError, match=r'^population\.bmi\.values: expected a list of values \(population\.kind = "grid"\)'
    ):
        parse_sweep(data)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("unknown-plant", 'simulation.plant: expected one of "rk4", "euler", got \'mujoco\''),
        ("not-toml", "file: expected valid TOML"),
        ("missing", "file: expected an existing TOML file"),
    ],
)
def test_bad_sweep_file_is_one_line_and_exit_2(tmp_path: Path, capsys, content: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    source = EXAMPLE.read_text(encoding="utf-8")
    if content == "unknown-plant":
        assert 'plant = "rk4"' in source
        path.write_text(source.replace('plant = "rk4"', 'plant = "mujoco"', 1))
    elif content == "not-toml":
        path.write_text(source + "\n[simulation\n")
    code = main(["sweep", str(path), "--out", str(tmp_path / "out")])
    _out, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"tractionlab sweep: error: {message}"), err
    assert not (tmp_path / "out").exists()  # nothing is written for a bad file


def test_importing_tractionlab_and_the_sweep_does_not_import_dask() -> None:
    code = (
        "import sys, tractionlab, tractionlab.app.cli, tractionlab.app.sweep_cli, tractionlab.sweep.cluster, "
        "tractionlab.sweep.store, tractionlab.sweep.summary, tractionlab.sweep.figures\n"
        "bad = sorted({m.split('.')[0] for m in sys.modules} & {'dask', 'distributed', 'pyarrow'})\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------------------------------ population
def test_random_population_is_seeded_and_inside_its_ranges() -> None:
    spec = parse_sweep(small(**{"population.size": 2000}))
    a, b = draw_population(spec.population), draw_population(spec.population)
    assert np.array_equal(a.body_mass, b.body_mass) and np.array_equal(a.sex, b.sex)
    h = spec.population.factors["height"]
    assert np.all((a.height >= h.low) & (a.height <= h.high))
    bmi = a.body_mass / a.height**2
    assert np.all((bmi >= 14.0 - 1e-9) & (bmi <= 40.0 + 1e-9))
    assert abs(np.mean(a.sex == "female") - 0.5) < 0.05
    # a truncated normal: mean near the untruncated one (the truncation is nearly symmetric), sd a bit smaller
    assert abs(np.mean(a.height) - 1.65) < 0.02 and 0.13 < np.std(a.height) < 0.17
    c = draw_population(parse_sweep(small(**{"population.size": 2000, "population.seed": 8})).population)
    assert not np.array_equal(a.height, c.height)


def test_grid_population_is_every_combination() -> None:
    data = small()
    data["population"] = {
        "kind": "grid", "seed": 0,
        "sex": {"values": ["male", "female"]}, "body_mass": {"values": [50.0, 90.0]},
        "height": {"values": [1.5, 1.7, 1.9]}, "spine_stiffness": {"values": [2e4]},
        "disturbance_level": {"values": [1.0, 2.0]},
    }  # fmt: skip
    spec = parse_sweep(data)
    pop = draw_population(spec.population)
    assert spec.population.size == pop.size == 24
    combos = set(zip(pop.sex, pop.body_mass, pop.height, pop.disturbance_level, strict=True))
    assert len(combos) == 24
    assert list(pop.disturbance_level[:2]) == [1.0, 2.0] and list(pop.sex[:12]) == ["male"] * 12


def test_legs_are_de_levas() -> None:
    spec = parse_sweep(small())
    pop = draw_population(spec.population)
    runs = chunk_runs(spec, pop.take(1, 2))
    patient = Patient(float(pop.body_mass[1]), float(pop.height[1]), str(pop.sex[1]))
    leg = runs.systems[0].plant.robot.leg
    assert leg == patient.leg
    assert runs.disturbances[0] == scaled_disturbance(spec.disturbance, float(pop.disturbance_level[1]))
    assert runs.disturbances[0].viscous == pytest.approx(0.5 * pop.disturbance_level[1], rel=1e-15)


# ---------------------------------------------------------------------------------- chunks
def test_chunks_cover_the_population_once_and_depend_on_the_file_only() -> None:
    data = example()
    data["population"]["size"] = 1001
    data["analysis"]["theory"] = False
    data["sweep"].pop("chunk_patients", None)
    spec = parse_sweep(data)
    n = chunk_size(spec)
    assert n == round(10_000_000 / (4 * 10 * 6000))
    bounds = chunk_bounds(spec)
    assert bounds[0] == (0, n) and bounds[-1][1] == 1001
    assert all(a[1] == b[0] for a, b in itertools.pairwise(bounds))


def test_a_chunk_equals_run_batch_and_analyze_convergence() -> None:
    spec = parse_sweep(small())
    pop = draw_population(spec.population)
    result = run_chunk(spec, pop.take(2, 4), 1)
    c = result.columns
    G, T = len(spec.points), spec.trials
    assert result.rows == 2 * G * T and list(c["patient"][:: G * T]) == [2, 3]
    # patient 3, the PID (last gain point): run_batch alone
    i, g = 3, G - 1
    plant = chunk_runs(spec, pop.take(i, i + 1)).systems[0]
    ctrl = spec.controller("pid").build(spec.points[g], spec.dt)
    alone = run_batch(plant, ctrl, reference_of(spec), T, seeds=spec.seed + i,
                      x0_bound=np.asarray(spec.initial_error), noise_bound=np.asarray(spec.noise))  # fmt: skip
    rows = slice((G + g) * T, (G + g + 1) * T)
    assert np.array_equal(c["mse_x1"][rows], alone.tracking_mse[0, :, 0])
    assert np.array_equal(c["measured_mse_x2"][rows], alone.mse[0, :, 1])
    assert np.all(c["theory"][rows] == "") and np.all(np.isnan(c["spectral_radius"][rows]))
    # patient 2, CILC L=[100, 70]: the analysis of its model
    g = 1
    model = robot_system(
        pop.robot(2), alpha=spec.alpha, dt=spec.dt, disturbance=chunk_runs(spec, pop.take(2, 3)).disturbances[0]
    )
    rep = analyze_convergence(model, spec.controller("cilc").build(spec.points[g], spec.dt), reference_of(spec),
                              trials=T, window=spec.window, windows=spec.windows)  # fmt: skip
    rows = slice(g * T, (g + 1) * T)
    assert np.all(c["theory"][rows] == rep.code) and np.all(c["spectral_radius"][rows] == rep.spectral_radius)
    assert np.all(c["seed"][: G * T] == spec.seed + 2)


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="VmHWM is Linux's")
def test_peak_rss_of_a_spawned_process_is_its_own() -> None:
    """getrusage's ru_maxrss survives execve: a child would report the parent's larger peak."""
    held = np.ones(400 * 2**20 // 8)  # 400 MiB in this process
    code = (
        "from tractionlab.sweep.work import peak_rss; import resource; "
        "print(peak_rss(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)"
    )
    own, inherited = map(
        int, subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    )
    assert held.sum() > 0 and inherited >= 400 * 2**20 > own > 20 * 2**20


# ----------------------------------------------------------------------------------- store
@needs_pyarrow
def test_chunk_files_are_atomic_and_checked(tmp_path: Path, monkeypatch) -> None:
    spec = parse_sweep(small(**{"analysis.theory": False}))
    pop = draw_population(spec.population)
    folder = store.open_folder(tmp_path / "out", spec)
    r0 = run_chunk(spec, pop.take(0, 2), 0)
    folder.write_chunk(r0)
    assert folder.done() == {0}

    import pyarrow.parquet as pq

    class Killed(BaseException):
        """Stands for a kill in the middle of a write."""

    def broken(table, fh, **kw):
        fh.write(b"PAR1 half a file")
        raise Killed

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(Killed):
        folder.write_chunk(run_chunk(spec, pop.take(2, 4), 1))
    monkeypatch.undo()
    assert not folder.chunk_path(1).exists() and folder.done() == {0}
    assert list((tmp_path / "out" / "chunks").glob(".*")) == []
    folder.chunk_path(2).write_bytes(b"not parquet")  # a damaged file does not count as done
    assert folder.done() == {0}
    short = {k: c[:-1] for k, c in r0.columns.items()}
    with pytest.raises(ValidationError, match="rows"):
        folder.write_chunk(r0.__class__(index=1, columns=short, wall_time=0, simulate_time=0, max_rss=0))


def test_a_folder_of_another_sweep_is_refused(tmp_path: Path) -> None:
    spec = parse_sweep(small())
    store.open_folder(tmp_path / "out", spec)
    store.open_folder(tmp_path / "out", parse_sweep(small()))  # the same sweep: resumed
    with pytest.raises(ValidationError, match=r"^--out: .*another sweep's results"):
        store.open_folder(tmp_path / "out", parse_sweep(small(**{"simulation.trials": 4})))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValidationError, match=r"^--out: expected an empty or new folder"):
        store.open_folder(tmp_path / "other", spec)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


# --------------------------------------------------------------------------------- summary
def test_outcomes_and_trials_to_converge() -> None:
    tol = deg(0.05)
    t2 = tol**2
    mse = np.array([
        [10 * t2, 2 * t2, 0.5 * t2, 0.4 * t2],   # converged from trial 3
        [0.5 * t2, 2 * t2, 0.5 * t2, 0.5 * t2],  # converged from trial 3 (it left the band in trial 2)
        [10 * t2, 5 * t2, 3 * t2, 2 * t2],       # not converged
        [t2, 2 * t2, 3 * t2, 5 * t2],            # diverged: last > 4 x first
        [t2, t2, np.inf, np.nan],                # diverged: not finite
        [0.1 * t2, 0.1 * t2, 0.1 * t2, t2],      # converged from trial 1 (at the tolerance counts)
    ])  # fmt: skip
    n, T = mse.shape
    cols = {k: np.repeat(np.arange(n), T) for k in ("patient",)}
    zeros = ("body_mass", "height", "spine_stiffness", "disturbance_level", "leg_mass", "leg_inertia",
             "spectral_radius", "norm_2", "rho_max")  # fmt: skip
    cols |= {k: np.zeros(n * T) for k in zeros}
    cols |= {"sex": np.array(["male"] * n * T), "controller": np.array(["c"] * n * T), "gain": np.zeros(n * T, int),
             "gain_label": np.array(["c"] * n * T), "trial": np.tile(np.arange(1, T + 1), n),
             "theory": np.repeat(["transient", "transient", "diverges", "diverges", "", "monotonic"], T),
             "mse_x1": mse.reshape(-1)}  # fmt: skip
    perm = np.random.default_rng(0).permutation(n * T)  # row order does not matter
    table = run_table({k: c[perm] for k, c in cols.items()}, tol)
    assert list(table.outcome) == ["converged", "converged", "not_converged", "diverged", "diverged", "converged"]
    assert list(table.trials_to_converge) == [3, 3, 0, 0, 0, 1]
    assert list(table.predicted) == [1, 1, 0, 0, -1, 1]
    assert table.final_rms[0] == pytest.approx(math.sqrt(0.4) * tol)
    assert Outcome.CONVERGED == "converged"


@needs_pyarrow
def test_summary_of_a_folder(tmp_path: Path) -> None:
    spec = parse_sweep(small(**{"outcome.rms_tolerance_deg": 0.2}))
    pop = draw_population(spec.population)
    folder = store.open_folder(tmp_path, spec)
    for i, (lo, hi) in enumerate(folder.bounds):
        folder.write_chunk(run_chunk(spec, pop.take(lo, hi), i))
    summary = summarize(spec, tmp_path, worst=2)
    assert summary.patients == 6 and [g.label for g in summary.gains] == [p.label for p in spec.points]
    g = summary.gains[1]
    table = summary.table
    mask = table.columns["gain_label"] == g.label
    assert g.runs == 6 and g.converged == pytest.approx(np.mean(table.outcome[mask] == "converged"))
    assert g.analysed == 6 and summary.gains[-1].analysed == 0 and math.isnan(summary.gains[-1].theory_right)
    assert g.final_rms_deg_max == pytest.approx(np.max(np.degrees(table.final_rms[mask])))
    assert [w["final_rms_deg"] for w in g.worst] == sorted((w["final_rms_deg"] for w in g.worst), reverse=True)
    assert sum(sum(v.values()) for v in g.confusion.values()) == 6
    paths = summary.write(tmp_path)
    assert "| " + g.label + " | 6 |" in paths[0].read_text()
    from tractionlab.sweep.figures import plot_sweep

    assert all(p.stat().st_size > 1000 for p in plot_sweep(summary, tmp_path / "figures"))
    assert copy.deepcopy(summary.to_dict())["gains"][0]["label"] == spec.points[0].label
