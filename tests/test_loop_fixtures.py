"""The closed loops of issue 10 against the numbers they gave before the loop engine.

``tests/data/loop_*`` were written by this file (``python tests/test_loop_fixtures.py --write``)
at commit 241d6c9, before :mod:`tractionlab.sim.engine` replaced the hand-written loops of
``simulate_traction`` and ``run_session``: a short traction run and a short session with a
fault and a reset as full arrays (``.npz``), and the other cases (model mismatch, capped
traction, clipped feedforward, a resumed run, clean and resumed sessions, every fault kind) as
SHA-256 digests of the same arrays (``loop_digests.json``). The new code must reproduce every
byte (``-0.0`` and ``0.0`` differ here, NaN equals NaN). Whoever changes a number on purpose
regenerates the files and says why in the commit.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from _builders import FAULT_CASES, session_prescription
from tractionlab.clinic.prescription import parse_prescription
from tractionlab.clinic.session import Fault, SessionRecord, run_session
from tractionlab.control.force import ForceController
from tractionlab.control.ilc import CILC, PID, LearningGuard, LearningMemory, NormOptimalILC
from tractionlab.control.traction import ConstantTraction, HarmonicTraction, IntermittentTraction
from tractionlab.core.units import deg
from tractionlab.model.dynamics import Disturbance, LegPlant
from tractionlab.model.hardware import Actuators, LoadCell
from tractionlab.model.robot import Leg, Robot
from tractionlab.model.spine import SpineModel
from tractionlab.model.systems import DiscreteSystem, RobotPlant, robot_system, sine_reference
from tractionlab.sim.traction import TractionRun, simulate_traction
from tractionlab.sim.trials import TrialResults, run_trials

DATA = Path(__file__).parent / "data"

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    ROBOT = Robot.paper()
    TRUE_ROBOT = ROBOT.replace(leg=Leg.slender_rod(15.0, 0.92))

DT = 0.005
REF = sine_reference(deg(15.0), 10.0, DT, 300)
DIST = Disturbance(viscous=0.5, coulomb=0.3, bias=0.2, amplitude=0.5, frequency=0.15)
BOUNDS = {"x0_bound": (deg(0.5), deg(1.0)), "noise_bound": (deg(0.02), deg(0.2))}


def run_trials_case(name: str) -> TrialResults:
    """The run of ``run_trials`` of case ``name``."""
    leg = LegPlant(ROBOT, deg(30.0), DIST)
    ref = sine_reference(deg(15.0), 2.0, DT, 200)
    if name == "robot":  # the paper's controller on the RK4 leg, noise, bounds flagged
        bounds = [[-deg(16.3), deg(16.3)], [-np.inf, np.inf]]
        return run_trials(RobotPlant(leg, DT, "rk4", 2), CILC.paper(DT), ref, 3, seed=5, state_bounds=bounds, **BOUNDS)
    if name == "pid_guard":  # a PID feedback with a guard on the Euler leg, resumed from a memory
        plant = RobotPlant(leg, DT, "euler", 1)
        ctrl = CILC(L=[[80.0, 40.0]], lam=0.3, feedback=PID.robot(200.0, 50.0, 60.0, DT, 40.0), guard=LearningGuard(1))
        first = run_trials(plant, ctrl, ref, 2, seed=2, **BOUNDS)
        return run_trials(plant, ctrl, ref, 2, seed=2, memory=first.memory, noise=False, **BOUNDS)
    if name == "batch":  # a linear system, a batch of initial states, a disturbance function
        system = DiscreteSystem.linear([[1.0, 0.01], [-0.02, 0.98]], [[0.0], [0.01]], [[0.5, 1.0]])
        lin_ref = sine_reference(1.0, 1.0, 0.01, 100).y_d[:, :1]
        from tractionlab.model.systems import Reference

        x0 = np.array([[0.0, 0.0], [0.1, -0.2], [0.3, 0.05]])
        return run_trials(system, CILC(L=[[30.0]], lam=0.2, feedback=PID([[2.0]], [[0.5]], [[0.0]], 0.01)),
                          Reference.from_array(lin_ref, 0.01), 3, x0=x0, x0_bound=0.01, noise_bound=0.001,
                          disturbance=lambda k: np.array([0.0, 1e-4 * math.sin(0.1 * k)]), seed=9)  # fmt: skip
    model = robot_system(ROBOT, alpha=deg(30.0), disturbance=DIST)  # "norm_optimal" on the Euler model
    ctrl = NormOptimalILC.from_model(model, ref, CILC.paper(DT).feedback)
    return run_trials(model, ctrl, ref, 2, seed=4, **BOUNDS)


TRIALS_CASES = ["robot", "pid_guard", "batch", "norm_optimal"]


def _traction_cases() -> dict[str, dict[str, Any]]:
    """Keyword arguments of ``simulate_traction`` for each traction case."""
    harmonic = HarmonicTraction(ramp_up=0.3, hold=0.8, ramp_down=0.3, mean=250.0, amplitude=80.0, frequency=0.5)
    intermittent = IntermittentTraction(
        ramp_up=0.3, hold=0.9, ramp_down=0.2, hold_force=320.0, rest_force=120.0, hold_time=0.3, rest_time=0.2,
        transition=0.1,
    )  # fmt: skip
    common = {"reference": REF, "disturbance": DIST, "seed": 3, **BOUNDS}
    return {
        "harmonic": {"robot": ROBOT, "alpha": deg(30.0), "profile": harmonic, "trials": 2, **common},
        "mismatch_euler": {
            "robot": ROBOT,
            "alpha": deg(20.0),
            "profile": harmonic,
            "trials": 2,
            "true_robot": TRUE_ROBOT,
            "method": "euler",
            "substeps": 1,
            "force_controller": ForceController(kp=0.5, ki=4.0, cutoff=5.0),
            "spine": SpineModel(stiffness=3.0e4, damping=800.0),
            "actuators": Actuators(0.02, (0.95, 1.02)),
            "load_cell": LoadCell(noise=2.0, bias=1.5),
            **common,
        },
        "capped": {
            "robot": ROBOT.replace(tension_max=300.0),
            "alpha": deg(30.0),
            "profile": intermittent,
            "trials": 2,
            **common,
        },
        "clipped": {  # cables too weak for a 2 s swing
            "robot": ROBOT.replace(tension_max=18.0),
            "alpha": deg(50.0),
            "trials": 2,
            "profile": ConstantTraction(ramp_up=0.3, hold=0.8, ramp_down=0.3, set_force=20.0),
            **dict(common, reference=sine_reference(deg(15.0), 2.0, DT, 300)),
        },
    }


def run_traction_case(name: str) -> TractionRun:
    """The traction run of case ``name`` (``"resumed"``: one trial, then one more from its memory)."""
    if name == "resumed":
        kw = dict(_traction_cases()["harmonic"], trials=1)
        first = simulate_traction(controller=CILC.paper(DT), **kw)
        return simulate_traction(controller=CILC.paper(DT), memory=first.memory, **kw)
    return simulate_traction(controller=CILC.paper(DT), **_traction_cases()[name])


TRACTION_CASES = [*_traction_cases(), "resumed"]

BASE: dict[str, Any] = session_prescription(trials=3)
SHORT = copy.deepcopy(BASE)
SHORT["session"] = {"trials": 3, "trial_duration_s": 1.4}
SHORT["traction"].update(ramp_up=0.5, hold=0.4, ramp_down=0.5)


# The faults (FAULT_CASES, tests/_builders.py) are those of tests/test_session.py: there in trial 1, here in trial 0.
def run_session_case(name: str) -> SessionRecord:
    """The session of case ``name``: ``short_*`` on a 1.4 s plan, ``fault_<kind>`` on the test suite's plan."""
    if name == "short_clean":
        return run_session(parse_prescription(SHORT))
    if name == "short_reset":  # a stop in trial 1, an explicit reset, trial 2 from the memory before it
        return run_session(parse_prescription(SHORT), faults=(Fault("tension", 1, 0.5),), reset_after_stop=True)
    if name == "short_stale":  # a stale sensor in the first trial: the session ends there
        return run_session(parse_prescription(SHORT), faults=(Fault("stale", 0, 0.6),))
    if name == "short_memory":  # resumed from a learned memory, a spasm in the last trial
        p = parse_prescription(SHORT)
        first = run_session(p, trials=1)
        return run_session(p, memory=first.memory, trials=2, faults=(Fault("velocity", 1, 0.3, 300.0),))
    kind = name.removeprefix("fault_")
    time, magnitude = FAULT_CASES[kind]
    return run_session(parse_prescription(BASE), trials=1, faults=(Fault(kind, 0, time, magnitude),))


SESSION_CASES = ["short_clean", "short_reset", "short_stale", "short_memory", *(f"fault_{k}" for k in FAULT_CASES)]
#: Cases stored as full arrays (the others as digests).
FULL = {"trials_robot", "traction_harmonic", "session_short_reset"}


# ---------------------------------------------------------------------------- flattening
def _canonical(value: Any) -> np.ndarray:
    """An array as stored: numbers as they are, strings (enums included) as plain ``str``."""
    arr = np.asarray(value)
    if arr.dtype.kind in "UO":
        return np.asarray([str(x) for x in arr.reshape(-1)], dtype=str).reshape(arr.shape)
    return arr


def _memory_arrays(prefix: str, mem: LearningMemory) -> dict[str, np.ndarray]:
    names = ("u_f", "e_prev", "u_b_prev", "best_u_f", "best_score", "last_score", "growth", "stopped")
    out = {f"{prefix}_{n}": np.asarray(getattr(mem, n)) for n in names}
    out[f"{prefix}_trial"] = np.asarray(mem.trial)
    return out


def _events_json(events: Any) -> np.ndarray:
    rows = [[repr(float(ev.time)), str(ev.kind), ev.message, {k: repr(float(x)) for k, x in ev.values.items()}]
            for ev in events]  # fmt: skip
    return np.asarray(json.dumps(rows))


def trials_arrays(res: TrialResults) -> dict[str, np.ndarray]:
    """Every array of a ``run_trials`` result, its draws, memory and parameters (as JSON)."""
    names = ("t", "x", "y", "errors", "tracking_errors", "u", "u_f", "u_b", "mse", "rms", "max_error",
             "tracking_mse", "learning_stopped", "bounds_exceeded", "first_violation", "x0")  # fmt: skip
    out = {n: np.asarray(getattr(res, n)) for n in names}
    out.update(_memory_arrays("memory", res.memory))
    out["draws_x0_error"], out["draws_noise"] = res.draws.x0_error, res.draws.noise
    out["parameters"] = np.asarray(json.dumps(res.parameters, sort_keys=True, default=repr))
    return out


def traction_arrays(run: TractionRun) -> dict[str, np.ndarray]:
    """Every array of a traction run, its memory and its parameters (as JSON)."""
    names = (
        "t", "reference", "x", "errors", "tracking_errors", "mse", "tracking_mse", "u", "u_f", "u_b", "torque",
        "tensions", "tensions_cmd", "traction_set", "traction_spine", "traction_cable", "traction_measured",
        "traction_cmd", "traction_error", "hold", "feasible", "torque_feasible", "binding", "margin", "u_f_clipped",
    )  # fmt: skip
    out = {n: _canonical(getattr(run, n)) for n in names}
    out.update(_memory_arrays("memory", run.memory))
    out["parameters"] = np.asarray(json.dumps(run.parameters, sort_keys=True, default=repr))
    return out


def session_arrays(rec: SessionRecord) -> dict[str, np.ndarray]:
    """Every array of a session record, trial by trial, with its memories and event log."""
    names = ("t", "x", "y", "gamma_d", "u", "u_b", "tensions_command", "tensions", "traction_demand", "traction",
             "traction_supervisor", "mode")  # fmt: skip
    out: dict[str, np.ndarray] = {}
    for tr in rec.trials:
        for n in names:
            out[f"trial{tr.index}_{n}"] = _canonical(getattr(tr, n))
        out[f"trial{tr.index}_stop_index"] = np.asarray(-1 if tr.stop_index is None else tr.stop_index)
        out[f"trial{tr.index}_learned"] = np.asarray(tr.learned)
        out[f"trial{tr.index}_mse"] = np.asarray(tr.mse)
        out[f"trial{tr.index}_events"] = _events_json(tr.events)
    for i, mem in enumerate(rec.memories):
        out.update(_memory_arrays(f"memory{i}", mem))
    out["events"] = _events_json(rec.events)
    out["trial_starts"] = np.asarray(rec.trial_starts)
    out["trials_requested"] = np.asarray(rec.trials_requested)
    return out


def digests(arrays: dict[str, np.ndarray]) -> dict[str, str]:
    """SHA-256 of each array's dtype, shape and bytes."""
    out = {}
    for name, arr in arrays.items():
        a = np.ascontiguousarray(arr)
        h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
        out[name] = h.hexdigest()[:16]
    return out


def _same(name: str, old: np.ndarray, new: np.ndarray) -> list[str]:
    if old.dtype != new.dtype or old.shape != new.shape:
        return [f"{name}: {old.dtype}{old.shape} != {new.dtype}{new.shape}"]
    if old.tobytes() == new.tobytes():
        return []
    if old.dtype.kind == "f":
        bits = old.view(np.uint64) != new.view(np.uint64)
        diff = np.abs(old - new)[bits]
        return [f"{name}: {np.count_nonzero(bits)} values differ, by up to {np.nanmax(diff, initial=0.0)!r}"]
    return [f"{name}: differs"]


def _compare(old: dict[str, np.ndarray], new: dict[str, np.ndarray]) -> list[str]:
    if set(old) != set(new):
        return [f"arrays in one only: {sorted(set(old) ^ set(new))}"]
    return [d for name in sorted(old) for d in _same(name, old[name], new[name])]


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


# ---------------------------------------------------------------------------- the tests
def test_compare_can_fail() -> None:
    a = {"x": np.array([0.0, 1.0]), "s": np.asarray(["run"])}
    assert _compare(a, {"x": np.array([-0.0, 1.0]), "s": np.asarray(["run"])})  # -0.0 is not 0.0 here
    assert _compare(a, {"x": np.array([0.0, 1.0 + 1e-16 * 2]), "s": np.asarray(["run"])})
    assert _compare(a, {"x": np.array([0.0, 1.0]), "s": np.asarray(["stop"])})
    assert _compare(a, {"x": np.array([0.0, 1.0])})
    assert _compare(a, {k: v.copy() for k, v in a.items()}) == []
    assert digests(a) != digests({"x": np.array([0.0, 1.0]), "s": np.asarray(["stop"])})


def _arrays(case: str) -> dict[str, np.ndarray]:
    kind, name = case.split("_", 1)
    if kind == "trials":
        return trials_arrays(run_trials_case(name))
    if kind == "traction":
        return traction_arrays(run_traction_case(name))
    return session_arrays(run_session_case(name))


#: What each case must exercise, so that its agreement means something.
CLAIMS: dict[str, Any] = {
    "trials_robot": lambda a: np.any(a["bounds_exceeded"]) and not np.all(a["bounds_exceeded"]),
    "trials_pid_guard": lambda a: int(a["memory_trial"]) == 4,
    "trials_batch": lambda a: a["x"].shape == (3, 3, 101, 2),
    "traction_capped": lambda a: np.any(a["torque_feasible"] & ~a["feasible"]),  # the limits cap the traction
    "traction_clipped": lambda a: a["u_f_clipped"][-1] > 0 and not np.all(a["torque_feasible"]),
    "traction_resumed": lambda a: int(a["memory_trial"]) == 2,
    "session_short_clean": lambda a: [bool(a[f"trial{i}_learned"]) for i in range(3)] == [True] * 3,
    "session_short_reset": lambda a: [bool(a[f"trial{i}_learned"]) for i in range(3)] == [True, False, True],
    "session_short_stale": lambda a: int(a["trial0_stop_index"]) >= 0 and "trial1_x" not in a,
    "session_short_memory": lambda a: int(a["memory0_trial"]) == 1 and int(a["trial1_stop_index"]) >= 0,
    **{f"session_fault_{k}": (lambda a: int(a["trial0_stop_index"]) >= 0) for k in FAULT_CASES},
}
CASES = [
    *(f"trials_{n}" for n in TRIALS_CASES),
    *(f"traction_{n}" for n in TRACTION_CASES),
    *(f"session_{n}" for n in SESSION_CASES),
]


@pytest.mark.parametrize("case", CASES)
def test_the_loop_reproduces_the_fixture(case: str) -> None:
    new = _arrays(case)
    assert CLAIMS.get(case, lambda a: True)(new)
    if case in FULL:
        assert _compare(_load(DATA / f"loop_{case}.npz"), new) == []
    else:
        old = json.loads((DATA / "loop_digests.json").read_text())[case]
        assert set(old) == set(new)
        assert sorted(k for k, d in digests(new).items() if old[k] != d) == []


def write_fixtures() -> None:
    """Write every fixture from the code as it is (run at commit 241d6c9; see the module docstring)."""
    table = {}
    for case in CASES:
        arrays = _arrays(case)
        if case in FULL:
            np.savez_compressed(DATA / f"loop_{case}.npz", **arrays)
        else:
            table[case] = digests(arrays)
    (DATA / "loop_digests.json").write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_loop_fixtures.py --write  (overwrites tests/data/loop_*)")
    write_fixtures()
