"""The fast core's outputs on a few configurations, saved as ``fast_core_241d6c9.npz``.

``tests/test_fast.py::test_core_matches_the_old_core_bit_for_bit`` recomputes every case with
the current core and asks for the very same bits. The file was written by the core of commit
241d6c9 (before the kernels were rewritten from one source of truth, issue 10)::

    git archive 241d6c9 src | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old/src python tests/data/make_fast_fixtures.py

Run it again only on purpose (a change of the numbers), and say why in the commit.

The cases cover both integrators (Euler, eq. 48; RK4 with 2 and 3 substeps), the three feedback
kinds (eq. 50, PID with saturation, none), the learning guard (firing), an additive w(k), state
bounds that are crossed, a resumed memory, the switches, and batches in both ``keep`` modes
(with a number of runs that is not a multiple of four, and a repeated seed), and the full paper
scenario (its summaries and learned feedforward only, to keep the file small).
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tractionlab.control.ilc import CILC, PID, LearningGuard, LinearFeedback, RampGain
from tractionlab.model.dynamics import Disturbance, LegPlant
from tractionlab.model.robot import AnthropometryWarning, Leg, Robot
from tractionlab.model.systems import RobotPlant, sine_reference
from tractionlab.paper.scenario import Scenario
from tractionlab.sim import fast

FIXTURE = Path(__file__).with_name("fast_core_241d6c9.npz")
SINGLE_FIELDS = ("x", "u", "u_f", "u_b", "mse", "tracking_mse", "max_error", "learning_stopped", "first_violation")
BATCH_FIELDS = ("mse", "tracking_mse", "max_error", "learning_stopped", "first_violation")


def _plant(method: str, substeps: int = 2, *, mass: float = 14.0, alpha: float = 0.52, **dist: float) -> RobotPlant:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        robot = Robot.paper(leg=Leg.slender_rod(mass, 0.9))
    disturbance = Disturbance(**dist) if dist else Disturbance(viscous=0.3, coulomb=0.2, amplitude=0.4, frequency=0.3)
    return RobotPlant(LegPlant(robot, alpha=alpha, disturbance=disturbance), method=method, substeps=substeps)


def _controllers() -> list[CILC]:
    return [
        CILC.paper(),
        CILC.feedback_only(PID.robot(360.0, 600.0, 144.0, 0.005, u_max=2.0)),
        CILC.paper(guard=LearningGuard(patience=1, weights=(1.0, 0.1))),
        CILC(L=RampGain(np.array([[100.0, 70.0]])), lam=0.4, feedback=PID.robot(300.0, 100.0, 120.0, 0.005)),
        CILC(L=[[100.0, 70.0]], lam=0.0, feedback=None),
        CILC.p_type([[200.0, 140.0]], guard=LearningGuard(patience=1)),
        CILC(L=lambda k: np.array([[50.0, 30.0 + 0.01 * k]]), lam=0.2, feedback=LinearFeedback((300.0, 120.0), (9, 3))),
    ]


BOUNDS = {"x0_bound": np.array([0.0087, 0.0175]), "noise_bound": np.array([3.5e-4, 3.5e-3])}


def _singles() -> Iterator[tuple[str, Callable[[], Any]]]:
    ref = sine_reference(n_steps=120)
    w = np.random.default_rng(7).uniform(-1e-4, 1e-4, size=(ref.n_steps, 2))
    limits = np.array([[-0.01, 0.05], [-np.inf, 0.17]])
    rk4, rk4x3, euler = _plant("rk4"), _plant("rk4", 3, mass=20.0, alpha=0.3, viscous=0.8, bias=0.1), _plant("euler")
    for i, ctrl in enumerate(_controllers()):
        for name, plant in (("rk4", rk4), ("euler", euler)):
            yield (
                f"single_{name}_{i}",
                lambda p=plant, c=ctrl, s=5 + i: fast.run_trials_fast(p, c, ref, 3, seed=s, **BOUNDS),
            )
    yield (
        "single_rk4x3_w_bounds",
        lambda: fast.run_trials_fast(
            rk4x3, CILC.paper(), ref, 4, seed=11, disturbance=w, state_bounds=limits, **BOUNDS
        ),
    )
    yield (
        "single_euler_switches",
        lambda: fast.run_trials_fast(
            euler, CILC.paper(), ref, 2, seed=3, noise=False, x0=np.array([0.02, -0.01]), **BOUNDS
        ),
    )
    yield (
        "single_rk4_no_initial_error",
        lambda: fast.run_trials_fast(rk4, _controllers()[2], ref, 2, seed=4, initial_error=False, **BOUNDS),
    )
    first = fast.run_trials_fast(rk4, _controllers()[5], ref, 2, seed=9, **BOUNDS)
    yield (
        "single_rk4_resumed",
        lambda: fast.run_trials_fast(rk4, _controllers()[5], ref, 2, seed=9, memory=first.memory, **BOUNDS),
    )


def _batches() -> Iterator[tuple[str, Callable[[], Any]]]:
    ref = sine_reference(n_steps=100)
    ctrls = _controllers()
    runs = [ctrls[i % len(ctrls)] for i in range(11)]
    seeds = [3, 1, 4, 1, 5, 9, 2, 6, 5, 3, 5]
    w = np.random.default_rng(8).uniform(-1e-5, 1e-5, size=(ref.n_steps, 2))
    limits = np.array([[-0.01, 0.05], [-np.inf, 0.17]])
    for name, method, sub in (("rk4", "rk4", 2), ("euler", "euler", 1), ("rk4x3", "rk4", 3)):
        plants = [
            _plant(method, sub, mass=12.0 + 2 * i, alpha=0.07 * i, viscous=0.05 * i, coulomb=0.1) for i in range(11)
        ]
        for keep in ("summary", "full"):
            yield (
                f"batch_{name}_{keep}",
                lambda p=plants, k=keep: fast.run_batch(
                    p, runs, ref, 3, seeds=seeds, keep=k, chunk=5, disturbance=w, state_bounds=limits, **BOUNDS
                ),
            )
    plant = _plant("rk4")
    yield "batch_one_plant_seeds", lambda: fast.run_batch(plant, ctrls[0], ref, 2, seeds=range(9), **BOUNDS)


def _paper() -> Any:
    sc = Scenario.paper()
    plant = RobotPlant(
        LegPlant(sc.robot, alpha=sc.alpha, disturbance=sc.disturbance), dt=sc.dt, method=sc.plant, substeps=sc.substeps
    )
    g = sc.cilc
    ctrl = CILC.paper(sc.dt, L=g.L, lam=g.lam, L2=g.L2, L3=g.L3, rate=getattr(g, "rate", None) or g.rise)
    ref = sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    bounds = {"x0_bound": np.array(sc.initial_error), "noise_bound": np.array(sc.noise)}
    return fast.run_trials_fast(plant, ctrl, ref, sc.trials, seed=sc.seed, **bounds)


def outputs() -> dict[str, np.ndarray]:
    """Every case's outputs, keyed ``case/field``."""
    out: dict[str, np.ndarray] = {}
    for case, run in _singles():
        res = run()
        for f in SINGLE_FIELDS:
            out[f"{case}/{f}"] = np.asarray(getattr(res, f))
        out[f"{case}/memory.u_f"] = res.memory.u_f
        out[f"{case}/memory.e_prev"] = res.memory.e_prev
    for case, run in _batches():
        res = run()
        for f in BATCH_FIELDS + (("x", "u_f") if res.x is not None else ()):
            out[f"{case}/{f}"] = np.asarray(getattr(res, f))
    res = _paper()
    for f in ("mse", "tracking_mse", "max_error"):
        out[f"paper/{f}"] = res.mse if f == "mse" else getattr(res, f)
    out["paper/memory.u_f"] = res.memory.u_f
    out["paper/x_last"] = res.x[-1]
    return out


def main() -> int:
    np.savez_compressed(FIXTURE, **outputs())
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
