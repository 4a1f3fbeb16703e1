"""Benchmark (not a test) of the compute of one control period: the supervisor's step alone, and
the blocks of a whole period.

The inputs are recorded from ``tractionlab run``'s simulation of one trial of
``examples/prescription.toml`` (5 ms period, 20 s, 4000 samples): a clean trial, and a trial with a
traction-rate fault at 10 s (its protective stop then holds the leg for the 2 s ramp: the
supervisor's hold, 400 samples). Each recorded call is then replayed ``--repeats`` times
(``Supervisor.step`` on the recorded state, time, measurement, command and request; and
``Engine.control``, the sensors, the CILC, the traction demand and tension distribution and the
supervisor, on the recorded loop state), timed one call at a time with ``time.perf_counter_ns``
and reported as p50 / p99 / mean per call (µs) for the normal samples (mode ``run``) and the hold
samples (mode ``stopping``) apart. The replayed outputs are compared with the recorded ones
(tensions, traction, torque, mode: they must be equal to the bit), and each case's recorded
outputs are summed up in a SHA-256 digest: two versions that give the same numbers give the same
digests.

Run it against any tree (``PYTHONPATH=/path/to/other/src python benchmarks/supervisor_step.py``) to
compare two versions in the same conditions; the machine's load average is reported (a shared
machine's figures are not figures). Written to ``benchmarks/_build/supervisor_step.json``.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _prescription() -> Any:
    from tractionlab.clinic.prescription import parse_prescription
    from tractionlab.core.files import read_toml

    data = read_toml(ROOT / "examples" / "prescription.toml")
    data["session"]["trials"] = 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_prescription(data, base_dir=ROOT / "examples", source="examples/prescription.toml")


def _record(p: Any, faults: tuple) -> tuple[list, list]:
    """The supervisor's calls and the engine's calls of one simulated trial, with their outputs."""
    from tractionlab.clinic.session import run_session
    from tractionlab.control.safety import Supervisor
    from tractionlab.sim.engine import Engine

    sup_calls: list = []
    eng_calls: list = []
    step, control = Supervisor.step, Engine.control

    def recording_step(self: Any, state: Any, t: Any, m: Any, c: Any, request: Any = None) -> Any:
        out = step(self, state, t, m, c, request)
        sup_calls.append((self, (state, t, m, c, request), out))
        return out

    def recording_control(self: Any, state: Any, tick: Any) -> Any:
        out = control(self, state, tick)
        eng_calls.append((self, (state, tick), out))
        return out

    Supervisor.step, Engine.control = recording_step, recording_control  # type: ignore[method-assign]
    try:
        run_session(p, faults=faults, require_check=False)
    finally:
        Supervisor.step, Engine.control = step, control  # type: ignore[method-assign]
    # the engine's calls also recorded the supervisor's: only the engine's own are timed there
    return sup_calls, eng_calls


def _same(a: Any, b: Any) -> bool:
    """The supervisor outputs ``a`` and ``b`` agree to the bit (tensions, traction, torque, mode)."""
    return (
        np.array_equal(np.asarray(a.tensions).view(np.int64), np.asarray(b.tensions).view(np.int64))
        and np.float64(a.traction).tobytes() == np.float64(b.traction).tobytes()
        and np.float64(a.torque).tobytes() == np.float64(b.torque).tobytes()
        and a.mode == b.mode
    )


def _time(calls: list, fn: Any, repeats: int) -> tuple[np.ndarray, int]:
    """Per-call times (ns, the best of ``repeats`` for each call) and the number of mismatches."""
    best = np.full(len(calls), np.iinfo(np.int64).max, dtype=np.int64)
    clock, mismatches = time.perf_counter_ns, 0
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeats):
            for i, (owner, args, recorded) in enumerate(calls):
                t0 = clock()
                out = fn(owner, args)
                dt = clock() - t0
                if dt < best[i]:
                    best[i] = dt
                mismatches += 0 if _same(_applied(out), _applied(recorded)) else 1
    finally:
        gc.enable()
    return best, mismatches


def _applied(out: Any) -> Any:
    """The supervisor's output of a supervisor call or of an engine call."""
    return out[0].applied if isinstance(out, tuple) else out


def _digest(calls: list) -> str:
    """SHA-256 of the supervisor's outputs of ``calls`` (tensions, traction, torque, mode), in order."""
    h = hashlib.sha256()
    for _, _, out in calls:
        a = _applied(out)
        h.update(np.asarray(a.tensions, dtype=float).tobytes() + np.float64(a.traction).tobytes())
        h.update(np.float64(a.torque).tobytes() + str(a.mode).encode())
    return h.hexdigest()


def _stats(ns: np.ndarray) -> dict[str, float]:
    us = ns / 1e3
    p50, p99 = np.percentile(us, [50.0, 99.0])
    return {"n": int(us.size), "p50_us": float(p50), "p99_us": float(p99), "mean_us": float(us.mean())}


def run(repeats: int) -> dict[str, Any]:
    """Record, replay and time (see the module docstring)."""
    import tractionlab
    from tractionlab.clinic.session import Fault, FaultKind

    p = _prescription()
    results: dict[str, Any] = {"tractionlab": str(Path(tractionlab.__file__).parent), "load_before": os.getloadavg()}
    cases = {"clean": (), "stop": (Fault(FaultKind.TRACTION_RATE, 0, 10.0),)}
    for case, faults in cases.items():
        sup_calls, eng_calls = _record(p, faults)
        results[f"{case} digest"] = _digest(sup_calls)
        for name, calls, fn in (
            ("supervisor.step", sup_calls, lambda owner, a: owner.step(*a)),
            ("engine.control", eng_calls, lambda owner, a: owner.control(*a)),
        ):
            ns, bad = _time(calls, fn, repeats)
            modes = np.array([str(_applied(c[2]).mode) for c in calls])
            for mode in ("run", "stopping"):
                if np.any(modes == mode):
                    results[f"{case} {name} {mode}"] = {**_stats(ns[modes == mode]), "mismatches": bad}
    results["load_after"] = os.getloadavg()
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="replays of every recorded call (the best counts)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "_build" / "supervisor_step.json"))
    args = parser.parse_args(argv)
    result = run(args.repeats)
    print(f"tractionlab from {result['tractionlab']}; load average {result['load_before'][0]:.2f} before, "
          f"{result['load_after'][0]:.2f} after")  # fmt: skip
    for name, s in result.items():
        if name.endswith("digest"):
            print(f"  {name:<36} {s}")
        elif isinstance(s, dict):
            print(f"  {name:<36} n {s['n']:5d}  p50 {s['p50_us']:7.1f} us  p99 {s['p99_us']:7.1f} us  "
                  f"mean {s['mean_us']:7.1f} us  mismatches {s['mismatches']}")  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2), encoding="utf-8")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
