"""How the learning controllers fare on a robot that is not their model: a first version of issue 12's study.

A stand-in for ``tractionlab robustness`` on today's public API: the rigid plant runs in
``tractionlab.run_trials``, the MuJoCo plant in :func:`block_trials`, the same loop on the plant's
block API (``init_state``/``step``) with the *same* random draws (``tractionlab.trial_draws`` of
the scenario's seed), so that every condition sees the same initial errors and noise. The
closed-loop engine with blocks will replace the plumbing, not the conditions or the table::

    python examples/mujoco_robustness.py [--trials 10] [--jobs 2] [--quick] [--out results/robustness]

For the paper's CILC, feedback only, the scenario's PID and the norm-optimal ILC, on the paper's
scenario (reference, gains, initial errors, noise, ``T_d``), it runs

1. the paper's model (the rigid RK4 plant), and the MuJoCo plant with every non-ideality off;
2. each non-ideality alone, on the ideal MuJoCo plant, at a realistic and a severe level;
3. all of them together (the ``[plant]`` defaults);

and writes, per condition and controller, the true tracking MSE of ``gamma`` per trial, the final
MSE, the trials to converge (the first trial within a factor 2 of the best), the trials that left
the range of motion (+-15 deg plus 5 deg of margin: a stop), and beside each row what
``analyze_convergence`` on the controller's model predicted and whether it was right (converged:
the last trial's MSE below a tenth of the first's). Output: ``robustness.json``, ``robustness.md``
and ``robustness_mse.png`` (MSE over trials per condition) in ``--out``. Not yet here (issue 12):
the boundary search (delay, mass) and what restores convergence.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import tractionlab as tl
from tractionlab.model.mujoco import (
    CableParameters,
    DelayParameters,
    EncoderParameters,
    LegParameters,
    MujocoPlant,
    PlantParameters,
    WinchParameters,
)
from tractionlab.model.systems import robot_system
from tractionlab.paper.scenario import Scenario
from tractionlab.paper.studies import variants

CONTROLLERS = ("cilc", "feedback_only", "pid", "norm_optimal")
IDEAL = PlantParameters.ideal()
#: A winch with the default inertia but no friction, current lag or limit: what the cable's stiffness needs.
_DRUM = WinchParameters(viscous_friction=0.0, coulomb_friction=0.0, torque_limit=math.inf, current_time_constant=0.0)


_FRICTION = replace(_DRUM, viscous_friction=0.02, coulomb_friction=0.1)
_HEAVY = replace(_DRUM, drum_inertia=2e-3, motor_inertia=1.2e-4, viscous_friction=0.08, coulomb_friction=0.4)
_DRIVE = replace(_DRUM, torque_limit=3.0, current_time_constant=2e-4)
_WEAK = replace(_DRUM, torque_limit=0.45, current_time_constant=5e-3)


def _ideal(**changes: Any) -> PlantParameters:
    return IDEAL.replace(**changes)


#: Condition name -> (what it is, the plant's parameters or None for the rigid plant, mass factor, spasm N m).
CONDITIONS: dict[str, tuple[str, PlantParameters | None, float, float]] = {
    "paper model": ("the rigid RK4 plant of the studies", None, 1.0, 0.0),
    "mujoco ideal": ("every non-ideality off", IDEAL, 1.0, 0.0),
    "cable realistic": ("EA 2e5 N, with the drums' inertia", _ideal(winch=_DRUM), 1.0, 0.0),
    "cable severe": ("EA 3e4 N", _ideal(winch=_DRUM, cable=CableParameters(axial_stiffness=3e4)), 1.0, 0.0),
    "drum realistic": ("inertia and friction", _ideal(winch=_FRICTION), 1.0, 0.0),
    "drum severe": ("4 x inertia and friction", _ideal(winch=_HEAVY), 1.0, 0.0),
    "current realistic": ("torque limit 3 N m, 0.2 ms loop", _ideal(winch=_DRIVE), 1.0, 0.0),
    "current severe": ("torque limit 0.45 N m (150 N), 5 ms loop", _ideal(winch=_WEAK), 1.0, 0.0),
    **{
        f"delay {d}": (f"{d} sample(s) on the measurements", _ideal(delay=DelayParameters(0, d)), 1.0, 0.0)
        for d in (1, 2, 3, 4)
    },
    "quantisation realistic": ("10000 counts", _ideal(encoder=EncoderParameters(counts_per_rev=10000)), 1.0, 0.0),
    "quantisation severe": ("500 counts", _ideal(encoder=EncoderParameters(counts_per_rev=500)), 1.0, 0.0),
    "3D leg realistic": ("de Leva chain, knee 300 N m/rad", _ideal(leg=LegParameters()), 1.0, 0.0),
    "3D leg severe": ("knee 40 N m/rad", _ideal(leg=LegParameters(knee_stiffness=40.0, knee_damping=0.5)), 1.0, 0.0),
    "mass 0.5x": ("the patient's leg half the model's", IDEAL, 0.5, 0.0),
    "mass 2x": ("the patient's leg twice the model's", IDEAL, 2.0, 0.0),
    "spasm": ("the leg pulls 30 N m for 0.5 s at t = 12 s in every trial", IDEAL, 1.0, 30.0),
    "all together": ("the [plant] defaults", PlantParameters(), 1.0, 0.0),
}
QUICK = ("paper model", "mujoco ideal", "delay 2", "mass 2x", "all together")


def _scenario() -> Scenario:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        return Scenario.paper()


def _controller(sc: Scenario, name: str, ref: tl.Reference) -> Any:
    if name == "norm_optimal":
        model = robot_system(sc.robot, sc.alpha, sc.dt, sc.disturbance)
        return tl.NormOptimalILC.from_model(model, ref, variants(sc)["cilc"].feedback)
    return variants(sc)[name]


def _plant(sc: Scenario, params: PlantParameters | None, mass: float) -> MujocoPlant | tl.RobotPlant:
    robot = sc.robot
    if mass != 1.0:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tl.AnthropometryWarning)
            robot = robot.replace(leg=tl.Leg.slender_rod(robot.leg.mass * mass, robot.leg.length))
    if params is None:
        return tl.RobotPlant(tl.LegPlant(robot, sc.alpha, sc.disturbance), dt=sc.dt, method="rk4", substeps=4)
    return MujocoPlant(robot, sc.alpha, params, dt=sc.dt, disturbance=sc.disturbance)


def block_trials(
    plant: MujocoPlant, controller: Any, ref: tl.Reference, draws: Any, *, traction: float = 100.0, spasm: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """The trials of ``run_trials`` on the plant's block API, with given draws (common random numbers).

    Each trial starts at rest on the reference's first pose plus the draw's initial error; the
    controller sees the plant's reading plus the draw's output noise; ``u`` becomes tensions at the
    measured ``gamma``. Returns the true ``(gamma, gamma_dot)`` ``(trials, N + 1, 2)`` and, per
    trial, whether the learning guard had stopped learning.
    """
    n, geo = ref.n_steps, plant.geometry
    hip = plant.joint_names.index("hip")  # every joint has one coordinate: its index is its qpos index
    memory = controller.init_memory(n, 2, 1)
    x = np.empty((draws.noise.shape[0], n + 1, 2))
    stopped = np.zeros(draws.noise.shape[0], dtype=bool)
    for j, (e0, v) in enumerate(zip(draws.x0_error, draws.noise, strict=True)):
        g0, w0 = ref.y_d[0] + e0
        state = plant.init_state(g0, w0, plant.hold_tensions(g0, traction))
        trial, errors, u_b = controller.start_trial(memory), np.empty((n + 1, 2)), np.empty((n, 1))
        for k in range(n):
            x[j, k] = state.qpos[hip], state.qvel[hip]
            r = state.reading
            errors[k] = ref.y_d[k] - (r.gamma + v[k, 0], r.gamma_dot + v[k, 1])
            out = controller.step(k, errors[k], memory, trial)
            trial, u_b[k] = out.state, out.u_b
            tensions = geo.tensions(float(out.u[0]), traction, r.gamma)
            _, state = plant.step(state, tensions, hip_torque=0.0 if spasm is None else spasm(k))
        x[j, n] = state.qpos[hip], state.qvel[hip]
        errors[n] = ref.y_d[n] - (state.reading.gamma + v[n, 0], state.reading.gamma_dot + v[n, 1])
        memory = controller.learn(memory, errors, u_b)
        stopped[j] = bool(memory.stopped)
    return x, stopped


def _spasm(torque: float, dt: float) -> Any:
    """A spasm: the leg's own torque about the hip, ``torque`` for 0.5 s from t = 12 s, every trial."""
    k0, k1 = round(12.0 / dt), round(12.5 / dt)
    return lambda k: torque if k0 <= k < k1 else 0.0


def run_condition(task: tuple[str, str, int]) -> dict[str, Any]:
    """One condition under one controller (in a worker process: plants are built there)."""
    condition, controller, trials = task
    sc = _scenario()
    _, params, mass, spasm = CONDITIONS[condition]
    ref = tl.sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    ctl = _controller(sc, controller, ref)
    draws = tl.trial_draws(sc.seed, trials, 2, 2, sc.n_steps, np.asarray(sc.initial_error), np.asarray(sc.noise))
    started = time.process_time()
    plant = _plant(sc, params, mass)
    if isinstance(plant, MujocoPlant):
        x, stopped = block_trials(plant, ctl, ref, draws, spasm=_spasm(spasm, sc.dt) if spasm else None)
    else:  # the rigid plant: run_trials makes the same draws from the same seed
        res = tl.run_trials(plant, ctl, ref, trials, x0_bound=np.asarray(sc.initial_error),
                            noise_bound=np.asarray(sc.noise), seed=sc.seed)  # fmt: skip
        assert np.array_equal(res.draws.noise, draws.noise)
        x, stopped = res.x, res.learning_stopped
    mse = np.mean((ref.y_d[:, 0] - x[..., 0]) ** 2, axis=-1)
    finite = np.where(np.isfinite(mse), mse, np.inf)
    return {
        "condition": condition,
        "controller": controller,
        "mse": [float(m) for m in mse],
        "final_mse": float(mse[-1]),
        "trials_to_converge": int(np.argmax(finite <= 2.0 * finite.min())) + 1,
        "stops": int(np.count_nonzero(np.any(np.abs(x[..., 0]) > math.radians(20.0), axis=-1))),
        "learning_stopped": int(np.count_nonzero(stopped)),
        "converged": bool(mse[-1] < 0.1 * mse[0]),
        "cpu_s": time.process_time() - started,
    }


def predictions(sc: Scenario) -> dict[str, dict[str, Any]]:
    """What analyze_convergence says on the controller's model (the paper's Euler model)."""
    model = robot_system(sc.robot, sc.alpha, sc.dt, sc.disturbance)
    ref = tl.sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    out = {}
    for name in ("cilc", "feedback_only", "pid"):
        rep = tl.analyze_convergence(model, variants(sc)[name], ref)
        out[name] = {"code": rep.code, "converges": rep.code in ("monotonic", "transient"), "verdict": rep.verdict}
    out["norm_optimal"] = {"code": "n/a", "converges": True, "verdict": "norm-optimal: monotone on its model"}
    return out


def _table(rows: list[dict[str, Any]], pred: dict[str, dict[str, Any]]) -> str:
    lines = [
        "| condition | controller | final MSE (rad^2) | first MSE | trials to converge | stops | predicted | right |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        p = pred[r["controller"]]
        right = "yes" if p["converges"] == r["converged"] else "no"
        lines.append(
            f"| {r['condition']} | {r['controller']} | {r['final_mse']:.3g} | {r['mse'][0]:.3g} | "
            f"{r['trials_to_converge']} | {r['stops']} | {p['code']} | {right} |"
        )
    return "\n".join(lines) + "\n"


def _figure(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    fig, axes = plt.subplots(1, len(CONTROLLERS), figsize=(4 * len(CONTROLLERS), 4), sharey=True)
    colors = plt.get_cmap("tab20").colors
    for ax, ctl in zip(axes, CONTROLLERS, strict=True):
        for c, cond in enumerate(conditions):
            style = {"color": colors[c % 20], "linestyle": ("-", "--", ":")[c // 20 % 3], "marker": "."}
            for r in rows:
                if r["condition"] == cond and r["controller"] == ctl:
                    ax.semilogy(range(1, len(r["mse"]) + 1), r["mse"], label=cond, **style)
        ax.set_title(ctl)
        ax.set_xlabel("trial")
    axes[0].set_ylabel("MSE of gamma (rad$^2$)")
    axes[-1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    parser.add_argument("--only", nargs="+", default=None, metavar="CONDITION", help="only these conditions")
    parser.add_argument("--out", default="results/robustness")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = QUICK if args.quick else tuple(CONDITIONS)
    if args.only is not None:
        unknown = sorted(set(args.only) - set(CONDITIONS))
        if unknown:
            parser.error(f"unknown condition {unknown[0]!r}; known: {', '.join(CONDITIONS)}")
        names = tuple(args.only)
    tasks = [(c, ctl, args.trials) for c in names for ctl in CONTROLLERS]
    started = time.perf_counter()
    run: Callable[..., Any] = map
    if args.jobs > 1:
        pool = ProcessPoolExecutor(max_workers=args.jobs)
        run = pool.map
    rows = list(run(run_condition, tasks))
    pred = predictions(_scenario())
    wall = time.perf_counter() - started
    (out / "robustness.json").write_text(json.dumps({"rows": rows, "predictions": pred, "wall_s": wall}, indent=1))
    (out / "robustness.md").write_text(_table(rows, pred))
    _figure(rows, out / "robustness_mse.png")
    print(_table(rows, pred))
    print(f"{len(rows)} runs in {wall:.1f} s wall ({sum(r['cpu_s'] for r in rows):.1f} s CPU); wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
