"""Benchmark (not a test) of the real-time runtime: a 200 Hz session against simulated drives.

The prescription is ``examples/prescription.toml`` (5 ms period, 20 s trials) run through
``tractionlab.device.runtime.run_device_session`` against the simulated device
(:class:`tractionlab.device.simdrive.SimulatedRig`, lock-step with SYNC): by default in this
process on python-can's ``virtual`` bus (its simulation then shares the interpreter and its lock
with the loop), with ``--device-process`` in another process (``tractionlab device sim --bus
udp_multicast:PORT --realtime``) over the ``udp_multicast`` bus between the processes of this
machine, as real drives are other devices. ``--quick`` runs 3 trials (1 minute), the default 30
(10 minutes). Reported: the wake-up latency p50 / p99 / p99.9, the compute time (the control
blocks), the bus I/O time (writing the targets, RPDOs and SYNC, waiting for the answers, reading
the PDOs), the wait for the answers alone (the device's and the bus's time: with a simulated
device in lock-step, its simulation of the period), compute + I/O, the loop's own time (compute +
I/O less the wait), the simulated device's own time per SYNC (from the SYNC's arrival to its
last TPDO sent, wall and CPU: ``device sim --timing``, ``SimulatedRig.sync_timing``), and the
deadline misses, with the machine (CPUs, model, load average before
and after: the machine may be shared). Targets (issue 13): no missed 5 ms deadline, compute p99
under 1 ms including bus I/O. The run is lock-step without deadline faults
(``RuntimeSettings(deadlines=False)``), so that the whole duration is measured: a late cycle is
counted, and so are the cycles whose answers came after the 0.8-period window (each would be a
stale-PDO protective stop with deadlines on). ``--spins 0,0.0005`` runs the session once per
value of the loop's spin (``RuntimeSettings.spin``: the last part of each wait spent polling the
clock), one after the other, and shows the runs side by side. Written to
``benchmarks/_build/device_loop.json``. ``--floor`` first measures the machine's floor: a loop that
only waits for its deadlines (the same clock and real-time set-up, no work) for as many periods;
the deadlines it alone would miss are the machine's, not the loop's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import time
import uuid
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _machine() -> dict[str, Any]:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpus": os.cpu_count(), "cpu_model": model, "python": platform.python_version(),
            "platform": platform.platform()}  # fmt: skip


def _prescription(trials: int) -> Any:
    from tractionlab.clinic.prescription import parse_prescription
    from tractionlab.core.files import read_toml

    data = read_toml(ROOT / "examples" / "prescription.toml")
    data["session"]["trials"] = trials
    return parse_prescription(data, base_dir=ROOT / "examples", source="examples/prescription.toml")


class _DeviceProcess:
    """``tractionlab device sim`` in another process, on ``udp_multicast:PORT`` (a context manager)."""

    def __init__(self, port: int, realtime: bool) -> None:
        self.timing_file = Path(tempfile.mkdtemp(prefix="tractionlab-bench-")) / "device_timing.json"
        cmd = [sys.executable, "-c", "import sys; from tractionlab.app.cli import main; sys.exit(main())",
               "device", "sim", "--bus", f"udp_multicast:{port}", "--prescription",
               str(ROOT / "examples" / "prescription.toml"), "--sync-loss-cycles", "400",
               "--timing", str(self.timing_file)]  # fmt: skip
        self.proc = subprocess.Popen([*cmd, *(["--realtime"] if realtime else [])], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)  # fmt: skip
        assert self.proc.stdout is not None
        self.line = self.proc.stdout.readline().strip()
        if "simulated drives" not in self.line:
            self.proc.kill()
            raise RuntimeError(f"tractionlab device sim did not start: {self.line}")

    def __enter__(self) -> _DeviceProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()

    def sync_timing(self) -> dict[str, Any] | None:
        """The device's own time per SYNC, as ``device sim --timing`` wrote it when it stopped."""
        try:
            return json.loads(self.timing_file.read_text(encoding="utf-8"))["device_sync"]
        except (OSError, ValueError, KeyError):
            return None


def run(trials: int, realtime: bool, device_process: bool = False, spin: float | None = None) -> dict[str, Any]:
    """One session of ``trials`` trials on the simulated device; its timing report and the machine
    (``spin``: the loop's :attr:`RuntimeSettings.spin`, s; None: its default)."""
    from tractionlab.device.config import default_drives
    from tractionlab.device.master import BusSpec, DriveMaster
    from tractionlab.device.runtime import RuntimeSettings, plan_session, run_device_session
    from tractionlab.device.simdrive import SimulatedRig

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = _prescription(trials)
    rig = rig_net = device = None
    if device_process:
        port = random.randint(40000, 60000)
        device = _DeviceProcess(port, realtime)
        bus = BusSpec.parse(f"udp_multicast:{port}")
    else:
        bus = BusSpec.parse(f"virtual:bench-{uuid.uuid4().hex[:8]}")
        # a drive quick-stops after 400 periods without SYNC (2 s), not 10: lock-step on a shared machine
        rig = SimulatedRig.for_prescription(p, default_drives(), sync_loss_cycles=400)
        rig_net = bus.network()
        rig.start(rig_net)
    net = bus.network()
    master = DriveMaster(net, p.robot, default_drives(), period=p.session.dt)
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    try:
        master.connect()
        # Lock-step (no fault on lateness) so that the whole run is measured: a late cycle is
        # counted (deadline misses, late answers), not ended by its protective stop.
        settings = RuntimeSettings(deadlines=False, realtime=realtime)
        if spin is not None:
            settings = replace(settings, spin=spin)
        threads = rig.threads() if rig is not None else []
        session = run_device_session(plan_session(p), master, settings=settings, simulated=True, threads=threads)
    finally:
        master.take_over()
        master.disable()
        master.close()
        net.disconnect()
        if rig is not None and rig_net is not None:
            rig.stop()
            rig_net.disconnect()
        if device is not None:
            device.__exit__()
    wall = time.perf_counter() - t0
    device_sync = rig.sync_timing().to_dict() if rig is not None else device.sync_timing() if device else None
    times = session.times
    n = min(times.count, times.io.size)
    window = 0.8 * p.session.dt * 1e9  # the answer window of a run with deadlines (RuntimeSettings.answer_wait)
    late = int(((times.latency[:n] + times.compute[:n] + times.io[:n]) > window).sum())
    return {
        "late_answers": late,
        "machine": _machine(), "load_average_before": load_before, "load_average_after": os.getloadavg(),
        "trials": len(session.record.trials), "stopped": session.record.stopped, "wall_s": wall,
        "realtime": session.realtime, "device_events": [f"{e.kind}: {e.message}" for e in session.events],
        "bus": str(bus), "device": device.line if device is not None else "in this process (virtual bus)",
        "spin_s": settings.spin, "timing": session.timing(), "device_sync": device_sync,
    }  # fmt: skip


def floor(cycles: int, period: float, spin: float, realtime: bool) -> dict[str, Any]:
    """The machine's floor: a loop that only waits for its deadlines (the runtime's clock and real-time
    set-up, no work), ``cycles`` periods; its wake-up latency and the cycles it alone would make late."""
    import numpy as np

    from tractionlab.device.clock import DeadlineClock
    from tractionlab.device.clock import realtime as realtime_setup

    latency = np.zeros(cycles, dtype=np.int64)
    with realtime_setup(enable=realtime) as rt:
        clock = DeadlineClock(period, spin)
        clock.start()
        for k in range(cycles):
            latency[k] = clock.wait()
            clock.advance()
    us = latency / 1e3
    p50, p99, p999 = (float(x) for x in np.percentile(us, [50.0, 99.0, 99.9]))
    return {"cycles": cycles, "spin_s": spin, "realtime": rt.line(), "p50_us": p50, "p99_us": p99, "p999_us": p999,
            "max_us": float(us.max()), "over_period": int((us > period * 1e6).sum()),
            "over_period_less_1_5ms": int((us > period * 1e6 - 1500.0).sum())}  # fmt: skip


def _report_floor(f: dict[str, Any]) -> None:
    print(f"the machine's floor: a loop that only waits (spin {f['spin_s'] * 1e3:g} ms; {f['realtime']}), "
          f"{f['cycles']} periods: wake-up latency p50 {f['p50_us']:.1f} us, p99 {f['p99_us']:.1f} us, "
          f"p99.9 {f['p999_us']:.1f} us, max {f['max_us']:.1f} us; {f['over_period']} wake-ups later than a "
          f"period (a missed deadline with no work at all), {f['over_period_less_1_5ms']} later than a period "
          "less 1.5 ms (missed with a cycle of 1.5 ms)")  # fmt: skip


ROWS = (("latency", "wake-up latency"), ("compute", "compute"), ("io", "bus I/O"), ("wait", "  of it the answers"),
        ("cycle", "compute + bus I/O"), ("busy", "the loop's own"))  # fmt: skip


def _report(results: list[dict[str, Any]]) -> None:
    """The runs side by side: one column per run (its spin), one row per figure."""
    first = results[0]
    print(f"bus {first['bus']}; the simulated device: {first['device']}")
    print(f"machine: {first['machine']['cpus']} CPUs, {first['machine']['cpu_model']}")
    heads = [f"spin {r['spin_s'] * 1e3:g} ms" for r in results]
    print(f"{'':<36}" + "".join(f"{h:>22}" for h in heads))
    print(f"{'load average before / after':<36}" + "".join(
        f"{r['load_average_before'][0]:>14.2f} / {r['load_average_after'][0]:<5.2f}" for r in results))  # fmt: skip
    print(f"{'cycles':<36}" + "".join(f"{r['timing']['cycles']:>22}" for r in results))
    for name, label in ROWS:
        for q in ("p50", "p99", "p999", "max"):
            cells = "".join(f"{r['timing'][name][f'{q}_us']:>19.1f} us" for r in results)
            print(f"{label + ' ' + q.replace('p999', 'p99.9'):<36}{cells}")
    for key, label in (("wall_s", "the device's time per SYNC"), ("cpu_s", "  of it CPU")):
        for q in ("p50", "p99", "p99.9", "max"):
            cells = "".join(
                f"{1e6 * r['device_sync'][key][q]:>19.1f} us" if r.get("device_sync") else f"{'-':>22}" for r in results
            )
            print(f"{label + ' ' + q:<36}{cells}")
    print(f"{'deadline misses (target 0)':<36}" + "".join(f"{r['timing']['deadline_misses']:>22}" for r in results))
    print(f"{'answers after 0.8 of the period':<36}" + "".join(f"{r['late_answers']:>22}" for r in results))
    for r in results:
        if r["device_events"]:
            print(f"  device events (spin {r['spin_s'] * 1e3:g} ms): " + "; ".join(r["device_events"][:5]))
    print("targets: no missed deadline; compute + bus I/O p99 under 1000 us")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 trials (1 minute) instead of 30 (10 minutes)")
    parser.add_argument("--no-realtime", action="store_true", help="normal scheduling, any CPU")
    parser.add_argument(
        "--device-process",
        action="store_true",
        help="the simulated device in another process, over udp_multicast (default: in this one)",
    )
    parser.add_argument(
        "--spins",
        default=None,
        metavar="S[,S...]",
        help="the loop's spin (RuntimeSettings.spin, s) of each run, one after the other, shown side by side "
        "(default: one run with the runtime's default); e.g. 0,0.0005",
    )
    parser.add_argument(
        "--floor",
        action="store_true",
        help="first the machine's floor: a loop that only waits for its deadlines, as many periods as the session",
    )
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "_build" / "device_loop.json"))
    args = parser.parse_args(argv)
    spins: list[float | None] = [None] if args.spins is None else [float(x) for x in args.spins.split(",")]
    trials = 3 if args.quick else 30
    machine_floor = None
    if args.floor:
        from tractionlab.device.runtime import RuntimeSettings

        spin = RuntimeSettings().spin if spins[0] is None else spins[0]
        machine_floor = floor(trials * 4000, 0.005, spin, not args.no_realtime)  # examples/prescription.toml's
        _report_floor(machine_floor)
    results = []
    for spin in spins:
        results.append(run(trials, not args.no_realtime, args.device_process, spin))
        r = results[-1]
        print(f"{r['trials']} trials, {r['timing']['cycles']} cycles in {r['wall_s']:.1f} s; {r['realtime']}",
              flush=True)  # fmt: skip
    _report(results)
    if machine_floor is not None:
        _report_floor(machine_floor)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    data: Any = results if len(results) > 1 else results[0]
    if machine_floor is not None:
        data = {"floor": machine_floor, "runs": results}
    out.write_text(json.dumps(data, indent=2), encoding="utf-8")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
