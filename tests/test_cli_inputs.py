"""Every class of bad input to the CLI: one line on stderr, exit 2, never a traceback or a hang.

The classes: input files that are not regular files or cannot be read (a named pipe, a device,
``/proc/self/mem``, a symbolic-link loop, a path through a regular file, a folder, an empty or
oversized file); TOML that is malformed, nested too deeply or holds an integer too large for a
float; output folders that cannot be written (an existing file, a path under a file, an empty
name, an unwritable place), checked before anything runs; runs too large for the memory; and
scenario values beyond the device's physical bounds.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tractionlab.app.cli import main
from tractionlab.core.validation import ValidationError
from tractionlab.paper import studies
from tractionlab.paper.report import render_report
from tractionlab.paper.scenario import Scenario, default_scenario_text

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "prescription.toml"
#: Commands that read one input file, and how to call them on a path.
READERS = {
    "analyze": lambda path: ["analyze", path],
    "simulate": lambda path: ["simulate", path],
    "reproduce": lambda path: ["reproduce", "--scenario", path],
    "check": lambda path: ["check", path],
    "run": lambda path: ["run", path],
}


@contextlib.contextmanager
def _deadline(seconds: int = 30):
    """Fail (instead of hanging) if the body takes longer than ``seconds``."""

    def fail(signum, frame):
        raise TimeoutError(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _refused(capsys, argv: list[str], *, field: str | None = None, contains: str = "") -> str:
    """Run the CLI, assert exit 2 with exactly one error line; return that line."""
    capsys.readouterr()
    with _deadline():
        status = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2, (argv, err)
    errors = [line for line in err if not line.startswith("warning: ")]
    assert len(errors) == 1, err
    line = errors[0]
    assert line.startswith(f"tractionlab {argv[0]}: error: ") and "Traceback" not in line
    if field is not None:
        assert f"error: {field}: expected " in line, line
    assert contains in line, line
    return line


@pytest.fixture
def no_simulation(monkeypatch):
    """Make any simulation, analysis or session fail loudly: a refusal must come before them."""

    def forbidden(*args, **kwargs):
        raise AssertionError("a simulation started before the input was refused")

    from tractionlab.clinic import session

    for name in ("run_variants", "learned_floor", "analysis", "_run_trials", "simulate_scenario_traction"):
        monkeypatch.setattr(studies, name, forbidden)
    monkeypatch.setattr(session, "run_session", forbidden)
    monkeypatch.setattr(session, "check_prescription", forbidden)


# ---------------------------------------------------------------------------------------------
# Input files
# ---------------------------------------------------------------------------------------------
def _special_files(tmp_path: Path) -> dict[str, tuple[str, str]]:
    """Name -> (path, words of the expected message) of every kind of unreadable input."""
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    regular = tmp_path / "regular.toml"
    regular.write_text("seed = 1\n")
    big = tmp_path / "big.toml"
    with big.open("wb") as fh:
        fh.truncate(17 * 2**20)  # sparse: 17 MiB of zeros without writing them
    (tmp_path / "folder.toml").mkdir()
    return {
        "named pipe": (str(fifo), "regular TOML file"),
        "device": ("/dev/zero", "regular TOML file"),
        "proc mem": ("/proc/self/mem", "readable TOML file"),
        "symlink loop": (str(loop), "loop of symbolic links"),
        "through a file": (str(regular / "inner.toml"), "parents are folders"),
        "folder": (str(tmp_path / "folder.toml"), "not a folder"),
        "missing": (str(tmp_path / "missing.toml"), "an existing TOML file"),
        "oversized": (str(big), "at most 16777216 bytes"),
        "empty name": ("", "the name of a TOML file"),
    }


@pytest.mark.parametrize("command", sorted(READERS))
def test_unreadable_input_files_are_one_line(tmp_path, capsys, no_simulation, command):
    for _, (path, words) in _special_files(tmp_path).items():
        argv = READERS[command](path)
        if command in ("simulate", "reproduce", "run"):
            argv = [*argv, "--out", str(tmp_path / "out")]
        _refused(capsys, argv, field="file", contains=words)
    assert not (tmp_path / "out").exists()


def test_a_csv_trajectory_behind_a_pipe_or_a_device_is_refused(tmp_path, capsys):
    fifo = tmp_path / "traj.csv"
    os.mkfifo(fifo)
    for target in (str(fifo), "/dev/zero", "/proc/self/mem"):
        text = EXAMPLE.read_text().replace('type = "pendulum"', f'type = "csv"\nfile = "{target}"\n#', 1)
        text = "\n".join(
            line for line in text.splitlines() if not line.startswith(("amplitude_deg", "period_s", "fade_in_s"))
        )
        path = tmp_path / "p.toml"
        path.write_text(text)
        _refused(capsys, ["check", str(path)], field="motion.file")


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"", "a value"),  # an empty scenario file is valid TOML without a [robot] table
        (b"\xff\xfe\x00 not text", "UTF-8"),
        (b"seed = \n", "valid TOML"),
        (b"x = " + b"[" * 600 + b"]" * 600 + b"\n", "nested"),
        (b"seed = " + b"9" * 5000 + b"\n", "valid TOML"),  # beyond Python's 4300 digits
    ],
)
def test_malformed_toml_is_one_line(tmp_path, capsys, no_simulation, content, words):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    for argv in (["analyze", str(path)], ["check", str(path)]):
        line = _refused(capsys, argv)
        if argv[0] == "analyze":
            assert words in line or "robot" in line, line


# ---------------------------------------------------------------------------------------------
# Numbers too large
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("seed = 2024", "seed = 18446744073709551616", "seed"),
        ("trials = 10 ", "trials = " + "9" * 400 + " ", "simulation.trials"),
        ("mass = 14.0", "mass = " + "1" * 320, "robot.leg.mass"),
        ("L = [100.0, 70.0]", "L = [100, " + "7" * 330 + "]", "cilc.L[1]"),
        (
            "learning_gains = [[50.0, 25.0]",
            "learning_gains = [[5" + "0" * 400 + ", 25.0]",
            "studies.learning_gains[0][0]",
        ),
    ],
)
def test_a_toml_integer_too_large_for_a_float_is_named(tmp_path, capsys, no_simulation, old, new, field):
    path = tmp_path / "huge.toml"
    text = default_scenario_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    _refused(capsys, ["analyze", str(path)], field=field, contains="64-bit integer")


def test_a_huge_integer_in_a_prescription_is_named(tmp_path, capsys, no_simulation):
    path = tmp_path / "p.toml"
    path.write_text(EXAMPLE.read_text().replace("trials = 6", "trials = " + "6" * 500, 1))
    _refused(capsys, ["check", str(path)], field="session.trials", contains="64-bit")


def test_an_api_dict_with_a_huge_integer_is_a_validation_error():
    import tomllib

    data = tomllib.loads(default_scenario_text())
    data["robot"]["leg"]["length"] = 10**400
    with pytest.raises(ValidationError) as info:
        Scenario.from_dict(data)
    assert info.value.field == "robot.leg.length"


@pytest.mark.parametrize("flag", ["--seed", "--trials"])
def test_huge_or_negative_flags_are_one_line(capsys, no_simulation, flag, tmp_path):
    for value in (str(2**70), "-3"):
        _refused(capsys, ["reproduce", flag, value, "--out", str(tmp_path / "o")])


# ---------------------------------------------------------------------------------------------
# Output folders, checked first
# ---------------------------------------------------------------------------------------------
def _outputs(tmp_path: Path) -> dict[str, tuple[str, str]]:
    existing = tmp_path / "results.txt"
    existing.write_text("a user's file\n")
    return {
        "existing file": (str(existing), "it is a file"),
        "under a file": (str(existing / "out"), "parents are folders"),
        "empty": ("", "current folder"),
        "blank": ("  ", "current folder"),
        "unwritable": ("/proc/tractionlab-out/x", "writable place"),
    }


@pytest.mark.parametrize(
    "argv",
    [
        ["reproduce"],
        ["simulate", "{scenario}"],
        ["run", str(EXAMPLE)],
        ["demo"],
    ],
)
def test_output_folders_are_checked_before_anything_runs(tmp_path, capsys, no_simulation, argv):
    scenario = tmp_path / "s.toml"
    scenario.write_text(default_scenario_text())
    for _, (out, words) in _outputs(tmp_path).items():
        cmd = [a.format(scenario=scenario) for a in argv] + ["--out", out]
        _refused(capsys, cmd, field="--out", contains=words)
    assert (tmp_path / "results.txt").read_text() == "a user's file\n"  # untouched


def test_the_library_checks_its_output_folder_too(tmp_path):
    existing = tmp_path / "f"
    existing.write_text("x")
    short = Scenario.paper().replace(trials=1, duration=1.0)
    with pytest.raises(ValidationError) as info:
        studies.reproduce(short, existing)
    assert info.value.field == "out"
    with pytest.raises(ValidationError) as info:
        studies.simulate(short, "")
    assert info.value.field == "out"


def test_scenario_out_refuses_a_folder_and_an_existing_file(tmp_path, capsys):
    _refused(capsys, ["scenario", "--out", str(tmp_path)], field="--out", contains="it is a folder")
    target = tmp_path / "mine.toml"
    target.write_text("mine\n")
    _refused(capsys, ["scenario", "--out", str(target)], field="--out", contains="--force")
    assert target.read_text() == "mine\n"
    _refused(capsys, ["scenario", "--out", str(target / "x.toml")], field="--out", contains="parents are folders")


def test_checking_an_output_creates_nothing(tmp_path):
    from tractionlab.core.files import check_output_folder

    out = tmp_path / "a" / "b"
    assert check_output_folder(out) == out
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# Runs too large for the memory
# ---------------------------------------------------------------------------------------------
def test_a_run_too_large_for_the_memory_is_refused_with_the_figure(tmp_path, capsys, no_simulation, monkeypatch):
    monkeypatch.setattr(studies, "_physical_memory", lambda: 2 * 2**30)
    text = (
        default_scenario_text()
        .replace("trials = 10 ", "trials = 10000 ")
        .replace("duration = 30.0", "duration = 9000.0")
    )
    path = tmp_path / "huge.toml"
    path.write_text(text)
    for argv in (["reproduce", "--scenario", str(path), "--out", str(tmp_path / "o")],
                 ["simulate", str(path), "--out", str(tmp_path / "o")], ["analyze", str(path)]):  # fmt: skip
        line = _refused(capsys, argv, field="scenario", contains="GiB")
        assert "this machine has 2 GiB" in line
    assert not (tmp_path / "o").exists()


def test_the_memory_estimate_is_from_above_and_grows_with_the_run():
    s = Scenario.paper()
    base = studies.memory_estimate(s)
    # Measured peak of the paper's reproduction: 0.24 GB resident (the estimate must not be below).
    assert 0.24e9 < base < 1e9
    assert studies.memory_estimate(s.replace(trials=20)) > base
    assert studies.memory_estimate(s, "simulate") < base
    assert studies.memory_estimate(s, "analyze") < studies.memory_estimate(s, "simulate")
    huge = s.replace(trials=10_000, duration=10_000.0)
    assert studies.memory_estimate(huge) > 100 * 2**30  # hundreds of GiB
    with pytest.raises(ValidationError, match="job"):
        studies.memory_estimate(s, "everything")
    assert studies.check_memory(s, available=2**40) == base
    with pytest.raises(ValidationError):
        studies.check_memory(s, available=base - 1)


# ---------------------------------------------------------------------------------------------
# The device's physical bounds
# ---------------------------------------------------------------------------------------------
BEYOND = [
    ("gamma_limits_deg = [-15.0, 15.0]", "gamma_limits_deg = [-80.0, 80.0]", "robot.gamma_limits_deg"),
    ("tension_max = 1000.0", "tension_max = 1e308", "robot.tension_max"),
    ("alpha_limits_deg = [0.0, 50.0]", "alpha_limits_deg = [0.0, 80.0]", "robot.alpha_limits_deg"),
]


@pytest.mark.parametrize(("old", "new", "field"), BEYOND)
def test_values_beyond_the_device_are_refused_unless_the_file_says_so(tmp_path, capsys, old, new, field):
    text = default_scenario_text().replace(old, new, 1)
    path = tmp_path / "beyond.toml"
    path.write_text(text)
    _refused(capsys, ["analyze", str(path)], field=field, contains="beyond_device_bounds = true")
    path.write_text(text.replace("seed = 2024", "seed = 2024\nbeyond_device_bounds = true", 1))
    s = Scenario.load(path)
    loud = [w for w in s.warnings if w.startswith("BEYOND THE DEVICE'S BOUNDS")]
    assert len(loud) == 1 and field in loud[0]
    assert Scenario.from_dict(s.to_dict()) == s  # the opt-in is saved with the scenario
    capsys.readouterr()
    assert main(["analyze", str(path)]) in (0, 1)
    assert "warning: BEYOND THE DEVICE'S BOUNDS" in capsys.readouterr().err


def test_a_traction_beyond_the_device_is_refused_by_the_profile_even_when_exploring():
    table = {"mode": "constant", "set_force": 950.0, "ramp_up": 1.0, "hold": 1.0}
    for beyond in (False, True):
        with pytest.raises(ValidationError) as info:
            Scenario.paper().replace(traction=table, beyond_device_bounds=beyond)
        assert info.value.field == "traction.set_force" and "900" in str(info.value)


def test_an_amplitude_of_80_deg_needs_limits_beyond_the_device(tmp_path, capsys):
    text = default_scenario_text().replace("amplitude_deg = 15.0", "amplitude_deg = 80.0", 1)
    path = tmp_path / "wide.toml"
    path.write_text(text)
    _refused(capsys, ["analyze", str(path)], field="reference.amplitude_deg")


def test_the_report_is_marked_beyond_the_device():
    results = {
        "scenario": {"seed": 1, "simulation": {"trials": 1, "duration": 1.0, "dt": 0.005, "alpha_deg": 30.0,
                                                "plant": "rk4"}},
        "convergence_analysis": {"rho_max": 0.9},
        "studies": {},
    }  # fmt: skip
    marked = render_report(results, [], {}, choices=[], beyond_device=["side bending to [-80, 80] deg"])
    plain = render_report(results, [], {}, choices=[])
    assert "BEYOND THE DEVICE'S BOUNDS" in marked and "side bending to [-80, 80] deg" in marked
    assert marked.index("BEYOND") < marked.index("## The paper's claims")
    assert "BEYOND" not in plain


# ---------------------------------------------------------------------------------------------
# Any scenario file: accepted, or refused in one line naming a field
# ---------------------------------------------------------------------------------------------
#: Keys of a scenario file and values each may validly take (with the rest of the paper's file).
SCENARIO_VALID = {
    ("simulation", "dt"): st.sampled_from([0.0025, 0.005, 0.01]),
    ("simulation", "duration"): st.integers(2, 4000).map(lambda n: n * 0.01),
    ("simulation", "trials"): st.integers(1, 50),
    ("simulation", "alpha_deg"): st.floats(0.0, 50.0),
    ("simulation", "plant"): st.sampled_from(["rk4", "euler"]),
    ("simulation", "substeps"): st.integers(1, 8),
    ("reference", "amplitude_deg"): st.floats(0.1, 15.0),
    ("reference", "period"): st.floats(0.5, 60.0),
    ("robot", "tension_max"): st.floats(20.0, 1000.0),
    ("robot", "gamma_limits_deg"): st.just([-15.0, 15.0]),
    ("cilc", "lam"): st.floats(-1.0, 1.0),
    ("cilc", "rate"): st.floats(0.01, 5.0),
    ("cilc", "rise"): st.floats(0.01, 5.0),  # the old name, given with the new one: always refused
    ("cilc", "L"): st.lists(st.floats(0.0, 300.0), min_size=2, max_size=2),
    ("uncertainty", "noise_deg"): st.floats(0.0, 1.0),
    ("pid", "kp"): st.floats(0.0, 1000.0),
    ("", "seed"): st.integers(0, 2**63 - 1),
    ("", "beyond_device_bounds"): st.booleans(),
}
scenario_value = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=1e-3, max_value=60.0),
    st.booleans(),
    st.sampled_from(["rk4", "euler", "x", ""]),
    st.lists(st.floats(-100.0, 100.0), min_size=1, max_size=3),
    st.lists(st.integers(min_value=-(2**65), max_value=2**65), min_size=2, max_size=2),
)
#: One change of the paper's file: a valid value for its key, or anything at all.
scenario_mutation = st.one_of(
    st.sampled_from(sorted(SCENARIO_VALID)).flatmap(lambda key: st.tuples(st.just(key), SCENARIO_VALID[key])),
    st.tuples(st.sampled_from(sorted(SCENARIO_VALID)), scenario_value),
)


def test_any_mutated_scenario_is_accepted_or_refused_naming_a_field():
    import tomllib

    base = tomllib.loads(default_scenario_text())
    outcomes: list[bool] = []

    @settings(max_examples=250, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
    @given(st.lists(scenario_mutation, min_size=1, max_size=2))
    def check(mutations):
        data = {k: (dict(x) if isinstance(x, dict) else x) for k, x in base.items()}
        for (table, key), value in mutations:
            (data.setdefault(table, {}) if table else data)[key] = value
        try:
            s = Scenario.from_dict(data)
        except ValidationError as err:
            assert err.field and "\n" not in str(err) and len(str(err)) < 600
            outcomes.append(False)
        else:
            assert s.n_steps >= 2 and math.isfinite(s.dt) and s.robot.tension_max < math.inf
            assert s.beyond_device_bounds or not s.device_excess()
            outcomes.append(True)

    check()
    accepted = sum(outcomes) / len(outcomes)
    assert 0.2 < accepted < 0.9, accepted  # both branches are exercised (0.42 with this seed)


def test_a_diverged_simulation_is_one_line_and_exit_1(tmp_path, capsys, monkeypatch):
    """A simulated plant that diverges (MuJoCo's ``FloatingPointError``) is a failed run, not a traceback."""
    import tractionlab.clinic.session as session

    def diverge(*args, **kwargs):
        raise FloatingPointError("MuJoCo's state diverged at t = 1.2 s")

    monkeypatch.setattr(session, "run_session", diverge)
    root = Path(__file__).resolve().parents[1]
    status = main(["run", str(root / "examples" / "prescription.toml"), "--out", str(tmp_path / "rec")])
    err = capsys.readouterr().err
    assert status == 1 and err.count("\n") == 1
    assert "the simulation diverged (MuJoCo's state diverged at t = 1.2 s)" in err
    assert not (tmp_path / "rec").exists()
