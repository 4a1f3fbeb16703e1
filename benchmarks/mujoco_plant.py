"""Benchmark of the MuJoCo plant: one 10-trial run of the paper's scenario, against the rigid plant; the study.

``python benchmarks/mujoco_plant.py [--trials N] [--repeats R] [--study | --quick-study] [--jobs J]`` times,
on the paper's scenario (CILC with the paper's gains, 6000 samples of 5 ms a trial, the scenario's
initial errors and noise, its disturbance ``T_d``):

* the MuJoCo plant with every realistic non-ideality (:class:`PlantParameters` defaults), through
  the closed-loop engine (:func:`tractionlab.sim.mujoco_blocks.run_plant_trials`: what the
  robustness study runs), and through :func:`tractionlab.run_trials` (:class:`MujocoRobotPlant`);
* the MuJoCo plant with none (:meth:`PlantParameters.ideal`), through the engine;
* the rigid RK4 plant on the fast core (:func:`tractionlab.sim.fast.run_trials_fast`).

Also the split of one MuJoCo sample between MuJoCo's own steps and the Python around them, and
the final MSE of each run. With ``--study`` (or ``--quick-study``) the whole robustness study
(``tractionlab robustness``) with ``--jobs`` processes: its wall time and the CPU time of every
process (``time.process_time`` in each). Wall and CPU time are both printed, with the load average:
on a shared machine the CPU time is the better figure. Targets (issue 12): the realistic 10-trial
run within 15 s on this machine, the study within a few minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

import tractionlab as tl
from tractionlab.model.mujoco import MujocoPlant, MujocoRobotPlant, PlantParameters
from tractionlab.paper.scenario import Scenario
from tractionlab.paper.studies import variants
from tractionlab.sim.fast import run_trials_fast
from tractionlab.sim.mujoco_blocks import run_plant_trials

HERE = Path(__file__).resolve().parent


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def _mujoco_run(sc: Scenario, params: PlantParameters, trials: int):
    ref = tl.sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    plant = MujocoRobotPlant(MujocoPlant(sc.robot, sc.alpha, params, dt=sc.dt, disturbance=sc.disturbance))
    x0 = plant.initial_state(*ref.y_d[0])
    bound = plant.x0_bound(*sc.initial_error)
    ctl = variants(sc)["cilc"]
    noise = np.asarray(sc.noise)
    return lambda: tl.run_trials(plant, ctl, ref, trials, x0=x0, x0_bound=bound, noise_bound=noise, seed=sc.seed)


def _engine_run(sc: Scenario, params: PlantParameters, trials: int):
    ref = tl.sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    plant = MujocoPlant(sc.robot, sc.alpha, params, dt=sc.dt, disturbance=sc.disturbance)
    draws = tl.trial_draws(sc.seed, trials, 2, 2, sc.n_steps, np.asarray(sc.initial_error), np.asarray(sc.noise))
    ctl = variants(sc)["cilc"]
    return lambda: run_plant_trials(plant, ctl, ref, draws)


def _study(jobs: int, quick: bool) -> dict[str, float]:
    """The whole robustness study: wall time, and the CPU time of the workers and of this process."""
    from tractionlab.paper.robustness import run_robustness

    load0 = os.getloadavg()[0]
    res = run_robustness(quick=quick, jobs=jobs)
    workers = sum(r.cpu_time for r in res.runs)
    out = {"runs": len(res.runs), "wall_s": res.wall_time, "cpu_s": res.cpu_time, "worker_cpu_s": workers,
           "jobs": jobs, "load_before": load0, "load_after": os.getloadavg()[0]}  # fmt: skip
    print(
        f"robustness study ({'quick' if quick else 'full'}, {jobs} processes): {len(res.runs)} runs in "
        f"{res.wall_time:.0f} s wall; CPU {res.cpu_time:.0f} s ({workers:.0f} s in the workers); "
        f"load average {load0:.1f} before, {out['load_after']:.1f} after"
    )
    return out


def _split(sc: Scenario, params: PlantParameters, samples: int = 2000) -> dict[str, float]:
    """CPU microseconds per sample: the whole plant step, and MuJoCo's steps alone."""
    import mujoco

    plant = MujocoPlant(sc.robot, sc.alpha, params, dt=sc.dt, disturbance=sc.disturbance)
    state = plant.init_state()
    t = plant.hold_tensions(0.0)
    c = time.process_time()
    for k in range(samples):
        _, state = plant.step(state, (t[0] + 0.01 * (k % 5), t[1]))
    step = time.process_time() - c
    plant._load(state)
    c = time.process_time()
    mujoco.mj_step(plant.model, plant._data, samples * plant.substeps)
    engine = time.process_time() - c
    return {"plant_step_us": 1e6 * step / samples, "mujoco_steps_us": 1e6 * engine / samples}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=2, help="best of this many runs")
    parser.add_argument("--study", action="store_true", help="also time the whole robustness study")
    parser.add_argument("--quick-study", action="store_true", help="also time the study's --quick subset")
    parser.add_argument("--jobs", type=int, default=2, help="processes of the study (default 2)")
    args = parser.parse_args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        sc = Scenario.paper()
    ref = tl.sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    rigid = tl.RobotPlant(tl.LegPlant(sc.robot, sc.alpha, sc.disturbance), dt=sc.dt, method="rk4", substeps=4)
    ctl = variants(sc)["cilc"]
    cases = {
        "mujoco realistic (engine)": _engine_run(sc, PlantParameters(), args.trials),
        "mujoco realistic (run_trials)": _mujoco_run(sc, PlantParameters(), args.trials),
        "mujoco ideal (engine)": _engine_run(sc, PlantParameters.ideal(), args.trials),
        "rigid rk4 (fast core)": lambda: run_trials_fast(
            rigid,
            ctl,
            ref,
            args.trials,
            x0_bound=np.asarray(sc.initial_error),
            noise_bound=np.asarray(sc.noise),
            seed=sc.seed,
        ),
    }
    cases["rigid rk4 (fast core)"]()  # compile once
    out: dict[str, dict[str, float | list[float]]] = {}
    for name, fn in cases.items():
        best = None
        for _ in range(args.repeats):
            res, wall, cpu = _timed(fn)
            if best is None or cpu < best[2]:
                best = (res, wall, cpu)
        assert best is not None
        res, wall, cpu = best
        out[name] = {"wall_s": wall, "cpu_s": cpu, "mse_gamma": [float(x) for x in res.tracking_mse[:, 0]]}
        first, last = res.tracking_mse[0, 0], res.tracking_mse[-1, 0]
        print(
            f"{name:30s} {args.trials} trials: wall {wall:6.2f} s, cpu {cpu:6.2f} s; "
            f"MSE of gamma, first/last trial {first:.3g} / {last:.3g} rad^2"
        )
    for label, params in (("realistic", PlantParameters()), ("ideal", PlantParameters.ideal())):
        split = _split(sc, params)
        out[f"split {label}"] = split
        print(
            f"one sample, {label}: plant step {split['plant_step_us']:.1f} us cpu, of which MuJoCo's "
            f"{PlantParameters().timestep * 1e3:g} ms steps {split['mujoco_steps_us']:.1f} us"
        )
    if args.study or args.quick_study:
        out["study"] = _study(args.jobs, quick=not args.study)
    load = os.getloadavg()
    out["load_average"] = {"1min": load[0], "5min": load[1], "15min": load[2]}
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    path = HERE / "_build" / "mujoco_plant.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
