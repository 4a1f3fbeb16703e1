"""Benchmarks of the fast core (``make bench``): figures and ratios measured side by side in one run.

Compared on the paper's scenario (``tractionlab/data/paper.toml``: RK4 plant with 2 substeps,
6000 steps a trial, 10 trials, noise and initial errors on) and on the paper's own Euler model
(eq. 48):

* ``fast``       -- ``tractionlab.sim.fast`` (numba), end to end: ``run_trials_fast`` as a user
  calls it (packing, the draws, the compiled loop, the ``TrialResults``);
* ``fast kernel`` -- the compiled loop alone, one run, per-trial summaries (it draws its random
  numbers itself, as it does end to end);
* ``C floor``    -- the same loop in C, ``cc -O2``, single thread (``c_floor.py``);
* ``plain``      -- a plain-Python loop, scalar floats (``plain.py``);
* ``control``    -- python-control: ``NonlinearIOSystem`` plant and controller, ``interconnect``,
  ``input_output_response`` per trial (``pycontrol.py``); timed on 2 trials and scaled to 10;
* ``reference``  -- ``tractionlab.run_trials`` (plain numpy); timed on 1 trial and scaled to 10;
  for the batch also with a numpy batch axis (``run_trials`` batches over ``x0``), the
  vectorised alternative to a compiled loop.

Cases: one 10-trial run; a batch of 1000 such runs (different seeds, per-trial summaries only,
all cores); the latency of one controller step (median and p99). Every implementation's MSE is
checked against the fast core's. Also what compilation costs: ``warm_up()`` in a fresh process
with an empty numba cache and again with the cache, and ``tractionlab reproduce`` (if the
command exists) cold (empty numba cache: what a first run after ``pip install`` pays) and warm,
each in wall time and CPU time (the machine may be shared: CPU time is the steadier figure).

Timings are the best of several repeats (the machine may be shared; the compiled loops and the
C floor are timed in three interleaved rounds). Results are printed and written to
``benchmarks/_build/results.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import c_floor  # noqa: E402
from plain import PlainInputs, run_plain  # noqa: E402
from pycontrol import run_pycontrol  # noqa: E402
from tractionlab.control.ilc import CILC  # noqa: E402
from tractionlab.model.dynamics import LegPlant  # noqa: E402
from tractionlab.model.robot import AnthropometryWarning  # noqa: E402
from tractionlab.model.systems import RobotPlant, sine_reference  # noqa: E402
from tractionlab.paper.scenario import Scenario  # noqa: E402
from tractionlab.sim import _fast_kernels, fast  # noqa: E402
from tractionlab.sim._fast_records import (  # noqa: E402
    Memory,
    Outputs,
    Record,
    controller_spec,
    pack_runs,
    plant_spec,
    streams,
    time_table,
)
from tractionlab.sim.trials import run_trials, trial_draws  # noqa: E402

warnings.simplefilter("ignore", AnthropometryWarning)


# ---------------------------------------------------------------------------------------------
def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    import numba
    import numpy

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import control

        control_version = control.__version__
    except ImportError:  # pragma: no cover
        control_version = "not installed"
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "numba": numba.__version__,
        "control": control_version,
        "numba_threads": numba.get_num_threads(),
        "load_average_at_start": os.getloadavg(),
        "platform": platform.platform(),
    }


def best_of(fn: Any, repeats: int) -> tuple[float, Any]:
    """The shortest wall time of ``repeats`` calls, and the last result."""
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def best_cpu_of(fn: Any, repeats: int) -> float:
    """The shortest CPU time of ``repeats`` calls (the steadier figure on a shared machine)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def rel_diff(a: Any, b: Any) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


# ---------------------------------------------------------------------------------------------
class Case:
    """One scenario: the objects of run_trials and the same inputs for the other implementations."""

    def __init__(self, method: str) -> None:
        sc = Scenario.paper()
        self.name = f"{method}" + (f" x{sc.substeps}" if method == "rk4" else " (eq. 48)")
        self.method = method
        self.trials = sc.trials
        self.plant = RobotPlant(
            LegPlant(sc.robot, alpha=sc.alpha, disturbance=sc.disturbance), dt=sc.dt, method=method,
            substeps=sc.substeps,
        )  # fmt: skip
        g = sc.cilc
        self.ctrl = CILC.paper(sc.dt, L=g.L, lam=g.lam, L2=g.L2, L3=g.L3, rate=g.rate)
        self.ref = sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
        self.bounds = {"x0_bound": np.array(sc.initial_error), "noise_bound": np.array(sc.noise)}
        self.seed = sc.seed
        n = self.ref.n_steps
        self.n = n
        spec = plant_spec(self.plant)
        cs = controller_spec(self.ctrl, n)
        self.spec, self.cs = spec, cs
        self.l2 = np.array([cs.feedback["l2_0"], cs.feedback["l2_1"]])
        self.l3 = np.array([cs.feedback["l3_0"], cs.feedback["l3_1"]])
        self.row = np.array([spec.row[f] for f in spec.row.dtype.names])  # I, m g d sin(alpha), T_d terms
        draws = trial_draws(self.seed, self.trials, 2, 2, n, **self.bounds)
        x_nom = self.ref.states(np.eye(2))[0]
        self.x0 = x_nom + draws.x0_error
        self.noise = draws.noise
        self.td_table = time_table(spec.integrator, spec.substeps, spec.dt, spec.td_key, n)
        dist = self.plant.plant.disturbance
        r = self.row
        self.plain_inputs = PlainInputs(
            method=method, substeps=spec.substeps, dt=spec.dt, inertia=r[0], mgs=r[1], viscous=r[2], coulomb=r[3],
            coulomb_velocity=r[4], bias=r[5], amplitude=dist.amplitude, omega=2.0 * math.pi * dist.frequency,
            phase=dist.phase, L2=(self.l2[0], self.l2[1]), L3=(self.l3[0], self.l3[1]),
            y_d=[tuple(r) for r in self.ref.y_d.tolist()], L=[tuple(r) for r in cs.L.tolist()], lam=cs.lam.tolist(),
            x0=[tuple(r) for r in self.x0.tolist()], noise=[[tuple(r) for r in tr] for tr in self.noise.tolist()],
        )  # fmt: skip

    @property
    def steps(self) -> int:
        return self.n * self.trials

    def run_fast(self) -> Any:
        return fast.run_trials_fast(self.plant, self.ctrl, self.ref, self.trials, seed=self.seed, **self.bounds)


def _kernel(case: Case) -> Any:
    """The compiled loop alone: one run, its draws inside, per-trial summaries (returns the outputs)."""
    packed = pack_runs([case.plant], [case.ctrl], case.ref.y_d[:1], case.n, None)
    plan = fast._plan(packed, case.ref, case.trials, Record.SUMMARY, **case.bounds)
    seed_stream = streams([case.seed])

    def kernel() -> Any:
        out = Outputs.allocate(1, case.trials, case.n, Record.SUMMARY)
        _fast_kernels.run_lanes(seed_stream.copy(), plan, packed.runs, packed.gains, Memory.fresh(1, case.n), out)
        return out

    return kernel


def compiled_rounds(case: Case, exe: Path, compiler: str, reps: int, rounds: int = 3) -> dict[str, Any]:
    """The fast core (end to end, kernel) and the C floor, in ``rounds`` interleaved rounds of ``reps`` repeats.

    Each figure is the best over all rounds, in wall time and in CPU time: on a shared machine each
    implementation then gets several time windows, so a busy moment does not bias one ratio.
    """
    kernel = _kernel(case)
    best: dict[str, float] = {}
    for _ in range(rounds):
        for name, fn in (("fast", case.run_fast), ("fast_kernel", kernel)):
            best[f"{name}_s"] = min(best.get(f"{name}_s", math.inf), best_of(fn, reps)[0])
            best[f"{name}_cpu_s"] = min(best.get(f"{name}_cpu_s", math.inf), best_cpu_of(fn, reps))
        floor = c_floor.run(
            exe, method=int(case.spec.integrator), substeps=case.spec.substeps, dt=case.spec.dt, plant_row=case.row,
            L2=case.l2, L3=case.l3, y_d=case.ref.y_d, L=case.cs.L, lam=case.cs.lam, x0=case.x0,
            noise=case.noise, td_table=case.td_table, repeats=reps, compiler=compiler,
        )  # fmt: skip
        best["c_s"] = min(best.get("c_s", math.inf), floor.best)
        best["c_cpu_s"] = min(best.get("c_cpu_s", math.inf), floor.best_cpu)
    mse_fast = case.run_fast().mse
    return {**best, "c_step_median_s": floor.step_median, "c_step_p99_s": floor.step_p99,
            "c_mse_rel_diff": rel_diff(floor.mse, mse_fast),
            "fast_kernel_mse_rel_diff": rel_diff(kernel().mse[0], mse_fast)}  # fmt: skip


def single_run(case: Case, exe: Path, compiler: str, quick: bool) -> dict[str, Any]:
    """One 10-trial run with every implementation."""
    out: dict[str, Any] = {"case": case.name, "steps": case.steps}
    out.update(compiled_rounds(case, exe, compiler, 5 if quick else 15))
    mse_fast = case.run_fast().mse
    t_plain, mse_plain = best_of(lambda: run_plain(case.plain_inputs), 1)
    out["plain_s"] = t_plain
    out["plain_mse_rel_diff"] = rel_diff(mse_plain, mse_fast)
    n_pc = 2
    t_pc, mse_pc = best_of(lambda: run_pycontrol(case.plain_inputs, n_pc), 1)
    out["control_s"] = t_pc * case.trials / n_pc
    out["control_timed_trials"] = n_pc
    out["control_mse_rel_diff"] = rel_diff(mse_pc, mse_fast[:n_pc])
    t_ref, ref_res = best_of(lambda: run_trials(case.plant, case.ctrl, case.ref, 1, seed=case.seed, **case.bounds), 1)
    out["reference_s"] = t_ref * case.trials
    out["reference_mse_rel_diff"] = rel_diff(ref_res.mse, mse_fast[:1])
    return out


def batch_run(case: Case, runs: int) -> dict[str, Any]:
    """``runs`` 10-trial runs (seeds 0 .. runs-1), per-trial summaries, all cores."""
    small = fast.run_batch(case.plant, case.ctrl, case.ref, case.trials, seeds=list(range(8)), **case.bounds)
    del small  # first call of the kernel in this process (compiled or loaded from the cache)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    res = fast.run_batch(case.plant, case.ctrl, case.ref, case.trials, seeds=list(range(runs)), **case.bounds)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    # the memory figures from a second, traced run (tracemalloc slows the Python side a little)
    traced = fast.run_batch(
        case.plant, case.ctrl, case.ref, case.trials, seeds=list(range(runs)), trace_memory=True, **case.bounds
    )
    # the alternative to a compiled loop: numpy with a batch axis (run_trials batches over x0), 1 trial, scaled
    x0 = np.tile(case.ref.y_d[0], (runs, 1))
    t0 = time.perf_counter()
    run_trials(case.plant, case.ctrl, case.ref, 1, x0=x0, seed=case.seed, **case.bounds)
    numpy_batch = (time.perf_counter() - t0) * case.trials
    return {
        "numpy_batch_s": numpy_batch,
        "cpu_s": cpu,
        "wall_untraced_s": wall,
        "case": case.name,
        "runs": runs,
        "plant_steps": runs * case.steps,
        "wall_s": min(res.wall_time, traced.wall_time),
        "peak_traced_bytes": traced.peak_memory,
        "max_rss_bytes": traced.max_rss,
        "threads": res.parameters["threads"],
        "mse_x1_last_trial_median": float(np.median(res.mse[:, -1, 0])),
    }


def latency(case: Case, exe_result: dict[str, Any]) -> dict[str, Any]:
    """One controller step as a 200 Hz loop pays it: median and p99 over many calls."""
    ctrl = case.ctrl
    stepper = fast.fast_stepper(ctrl)
    memory = ctrl.init_memory(case.n, 2, 1)
    u_f = memory.u_f[:, 0]
    rng = np.random.default_rng(0)
    errs = rng.uniform(-0.01, 0.01, size=(20000, 2))

    def measure(step: Any, count: int) -> tuple[float, float]:
        times = np.empty(count)
        clock = time.perf_counter_ns
        for k in range(count):
            t0 = clock()
            step(k)
            times[k] = clock() - t0
        times = times[count // 10 :] * 1e-9  # drop the first tenth (warm-up)
        return float(np.median(times)), float(np.percentile(times, 99))

    z = [stepper.start()]

    def fast_step(k: int) -> None:
        z[0] = stepper.step(u_f[k % case.n], errs[k], z[0]).z

    state = [ctrl.start_trial(memory)]

    def ref_step(k: int) -> None:
        state[0] = ctrl.step(k % case.n, errs[k], memory, state[0]).state

    out = {}
    out["fast_median_s"], out["fast_p99_s"] = measure(fast_step, 20000)
    out["reference_median_s"], out["reference_p99_s"] = measure(ref_step, 5000)
    out["c_median_s"], out["c_p99_s"] = exe_result["c_step_median_s"], exe_result["c_step_p99_s"]
    return out


def _timed_child(cmd: list[str], env: dict[str, str]) -> tuple[float, float, subprocess.CompletedProcess[str]]:
    """Run ``cmd``: its wall time, its CPU time (user + system of the child) and the completed process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), run


def compile_cost() -> dict[str, Any]:
    """``warm_up()`` in a fresh process with an empty numba cache (compilation) and in the next one (cache load)."""
    code = "import tractionlab.sim.fast as f; f.warm_up()"
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for name in ("first_process", "cached_process"):
            wall, cpu, run = _timed_child([sys.executable, "-c", code], env)
            run.check_returncode()
            out[f"{name}_s"], out[f"{name}_cpu_s"] = wall, cpu
    return out


def reproduce_times() -> dict[str, Any]:
    """``tractionlab reproduce`` (default scenario, figures): cold (empty numba cache), then twice warm."""
    exe = Path(sys.executable).with_name("tractionlab")
    probe = subprocess.run([str(exe), "reproduce", "--help"], capture_output=True, text=True)
    if probe.returncode != 0:
        return {"available": False}
    walls, cpus = [], []
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, MPLBACKEND="Agg", NUMBA_CACHE_DIR=cache)
        for _ in range(3):
            wall, cpu, run = _timed_child([str(exe), "reproduce", "--out", out], env)
            walls.append(wall)
            cpus.append(cpu)
            if run.returncode != 0:
                return {"available": True, "error": run.stderr[-2000:], "times_s": walls}
    return {"available": True, "times_s": walls, "cpu_s": cpus, "cold_s": walls[0], "cold_cpu_s": cpus[0],
            "warm_s": walls[1:], "warm_cpu_s": cpus[1:]}  # fmt: skip


# ---------------------------------------------------------------------------------------------
def fmt_time(s: float) -> str:
    if s >= 1.0:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.2f} ms"
    if s >= 1e-6:
        return f"{s * 1e6:.2f} us"
    return f"{s * 1e9:.0f} ns"


def report(results: dict[str, Any]) -> str:
    m = results["machine"]
    lines = [
        "tractionlab benchmarks",
        f"machine: {m['nproc']} CPUs ({m['cpu']}), Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}, "
        f"python-control {m['control']}, {results['compiler']}",
        f"load average at start: {', '.join(f'{x:.2f}' for x in m['load_average_at_start'])}",
        "",
        f"compile: warm_up() in a first process, empty numba cache: {results['compile']['first_process_s']:.1f} s wall "
        f"({results['compile']['first_process_cpu_s']:.1f} s CPU); next process (cache): "
        f"{results['compile']['cached_process_s']:.2f} s ({results['compile']['cached_process_cpu_s']:.2f} s CPU)",
        "",
        "One 10-trial run (6000 steps a trial): wall time, ns per plant step, ratio to fast",
        f"{'plant':<15}{'impl':<13}{'wall':>11}{'ns/step':>10}{'x fast':>10}  numbers vs fast (max rel. diff of MSE)",
    ]
    for r in results["single"]:
        steps = r["steps"]
        rows = [
            ("fast", r["fast_s"], "end to end: packing, draws, kernel, TrialResults"),
            ("fast kernel", r["fast_kernel_s"], f"{r['fast_kernel_mse_rel_diff']:.1e} (summaries, its own draws)"),
            ("C floor", r["c_s"], f"{r['c_mse_rel_diff']:.1e}"),
            ("plain", r["plain_s"], f"{r['plain_mse_rel_diff']:.1e}"),
            ("control", r["control_s"], f"{r['control_mse_rel_diff']:.1e} (timed {r['control_timed_trials']} trials)"),
            ("reference", r["reference_s"], f"{r['reference_mse_rel_diff']:.1e} (timed 1 trial)"),
        ]
        for name, s, note in rows:
            lines.append(
                f"{r['case']:<15}{name:<13}{fmt_time(s):>11}{s / steps * 1e9:>10.0f}{s / r['fast_s']:>10.2f}  {note}"
            )
        lines.append(
            f"{'':<14}-> fast / C floor = {r['fast_s'] / r['c_s']:.2f} end to end (target <= 1.5), "
            f"{r['fast_kernel_s'] / r['c_s']:.2f} kernel; in CPU time {r['fast_cpu_s'] / r['c_cpu_s']:.2f} and "
            f"{r['fast_kernel_cpu_s'] / r['c_cpu_s']:.2f} ({fmt_time(r['fast_cpu_s'])}, "
            f"{fmt_time(r['fast_kernel_cpu_s'])}, C {fmt_time(r['c_cpu_s'])}); "
            f"python-control / fast = {r['control_s'] / r['fast_s']:.0f} (target >= 1000); "
            f"plain / fast = {r['plain_s'] / r['fast_s']:.0f}"
        )
    lines += ["", "Batch of 10-trial runs (per-trial summaries only, all cores)"]
    for b in results["batch"]:
        single = next(r for r in results["single"] if r["case"] == b["case"])
        c_ideal = single["c_s"] * b["runs"] / m["nproc"]
        lines.append(
            f"{b['case']:<15}{b['runs']} runs, {b['plant_steps'] / 1e6:.0f} M plant steps: {b['wall_s']:.2f} s wall "
            f"(target <= 10 s), CPU time {b['cpu_s']:.2f} s over {b['threads']} threads "
            f"(= {b['cpu_s'] / b['threads']:.2f} s on idle cores); C floor x{b['runs']} / {m['nproc']} cores (ideal): "
            f"{c_ideal:.2f} s; numpy batch axis (run_trials, 1 trial timed, x10): {b['numpy_batch_s']:.1f} s; "
            f"python-control (extrapolated): {single['control_s'] * b['runs'] / 3600:.1f} h; "
            f"peak traced memory {b['peak_traced_bytes'] / 1e6:.1f} MB, max RSS {b['max_rss_bytes'] / 1e6:.0f} MB"
        )
    lat = results["latency"]
    lines += [
        "",
        "One controller step (u(k) from e(k)), as a 200 Hz loop pays it",
        f"  fast (FastStepper.step from Python): median {fmt_time(lat['fast_median_s'])}, "
        f"p99 {fmt_time(lat['fast_p99_s'])} (target p99 <= 20 us)",
        f"  reference (CILC.step, numpy):        median {fmt_time(lat['reference_median_s'])}, "
        f"p99 {fmt_time(lat['reference_p99_s'])}",
        f"  C (inline, incl. clock overhead):    median {fmt_time(lat['c_median_s'])}, p99 {fmt_time(lat['c_p99_s'])}",
    ]
    return "\n".join([*lines, "", *report_compilation(results)])


def report_compilation(results: dict[str, Any]) -> list[str]:
    """What a first and a later ``tractionlab reproduce`` cost, side by side with the ratios to the C floor."""
    rep = results["reproduce"]
    if not rep.get("available"):
        return ["tractionlab reproduce: not available in this checkout"]
    if "error" in rep:
        return [f"tractionlab reproduce: failed after {rep['times_s'][-1]:.1f} s: {rep['error'][-300:]}"]
    warm = ", ".join(f"{w:.2f} s ({c:.2f} s CPU)" for w, c in zip(rep["warm_s"], rep["warm_cpu_s"], strict=True))
    lines = [f"tractionlab reproduce (default scenario, figures): cold, empty numba cache {rep['cold_s']:.2f} s "
             f"wall ({rep['cold_cpu_s']:.2f} s CPU; target <= 20 s); warm {warm} (target < 5 s)"]  # fmt: skip
    for r in results["single"]:
        e2e, kernel = r["fast_s"] / r["c_s"], r["fast_kernel_s"] / r["c_s"]
        e2e_cpu, kernel_cpu = r["fast_cpu_s"] / r["c_cpu_s"], r["fast_kernel_cpu_s"] / r["c_cpu_s"]
        lines.append(f"  {r['case']}: end to end / C floor {e2e:.2f} ({e2e_cpu:.2f} in CPU time), "
                     f"kernel / C floor {kernel:.2f} ({kernel_cpu:.2f})")  # fmt: skip
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=1000, help="runs in the batch case (default 1000)")
    parser.add_argument("--quick", action="store_true", help="fewer repeats, batch of 100")
    parser.add_argument("--no-reproduce", action="store_true", help="skip timing tractionlab reproduce")
    parser.add_argument("--out", default=str(HERE / "_build" / "results.json"), help="JSON results file")
    args = parser.parse_args(argv)
    runs = 100 if args.quick else args.runs

    results: dict[str, Any] = {"machine": machine()}
    exe, compiler = c_floor.build()
    results["compiler"] = compiler
    results["compile"] = compile_cost()
    fast.warm_up()
    cases = [Case("rk4"), Case("euler")]
    results["single"] = [single_run(c, exe, compiler, args.quick) for c in cases]
    results["batch"] = [batch_run(c, runs) for c in cases]
    results["latency"] = latency(cases[0], results["single"][0])
    results["reproduce"] = {"available": False} if args.no_reproduce else reproduce_times()
    results["load_average_at_end"] = os.getloadavg()
    text = report(results)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, default=float), encoding="utf-8")
    print(f"\nresults written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
