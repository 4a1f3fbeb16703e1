"""Real-time support of the control loop: an absolute deadline clock, the process set up for a
trial (garbage collector, scheduling, CPU affinity) and per-cycle timing statistics.

:class:`DeadlineClock` keeps the loop on an absolute grid of ``time.perf_counter_ns``: the next
deadline is the last one plus the period, never "now plus the period", so a late cycle does not
shift every later one (it is counted as a deadline miss instead). :func:`realtime` freezes and
disables the garbage collector for a trial (no collection pause inside the loop; objects made
before the trial are moved out of the collector's reach, until the caller's ``gc.unfreeze()``),
and asks for ``SCHED_FIFO`` and one CPU when the OS permits, saying in one line what it got.
:class:`CycleTimes` records, per cycle, the wake-up latency (how late the loop woke after its
deadline), the compute time (the control blocks), the bus I/O time (writing the targets, the
RPDOs and SYNC, waiting for the answers, reading the PDOs), the part of it spent waiting for the
answers (the device's and the bus's time, not the loop's) and whether the cycle ended after its
next deadline (a deadline miss). Derived: ``cycle`` (compute + bus I/O) and ``busy`` (the loop's
own time: compute + bus I/O less the wait).
"""

from __future__ import annotations

import gc
import os
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError

__all__ = ["SERIES", "CycleTimes", "DeadlineClock", "RealtimeSetup", "TimingSummary", "realtime"]


class DeadlineClock:
    """An absolute deadline grid: ``deadline(k) = start + k * period`` (ns of ``perf_counter_ns``).

    Parameters
    ----------
    period : float
        s (> 0).
    spin : float
        The last part of each wait, s, in ``[0, period)``, spent polling the clock instead of
        asleep: the OS wakes a sleeper late by tens to hundreds of microseconds (more on a virtual
        machine, whose idle CPU the host takes back), a poller sees its deadline within a
        microsecond, and the loop starts on a CPU that did not go idle (its caches warm). It
        costs that share of one CPU. 0: sleep all the way.
    """

    def __init__(self, period: float, spin: float = 0.0) -> None:
        self.period_ns = round(v.positive("period", period) * 1e9)
        spin = v.nonnegative("spin", spin)
        if not spin < period:
            raise ValidationError("spin", spin, f"a part of the period in [0, {period:g}) s")
        self.spin_ns = round(spin * 1e9)
        self.deadline_ns = 0

    def start(self) -> int:
        """Put the first deadline one period from now; returns it (ns)."""
        self.deadline_ns = time.perf_counter_ns() + self.period_ns
        return self.deadline_ns

    def wait(self) -> int:
        """Sleep until the current deadline; returns the wake-up latency, ns (>= 0 if it slept).

        A deadline already past returns at once with the (positive) lateness.
        """
        clock, deadline = time.perf_counter_ns, self.deadline_ns
        asleep = deadline - self.spin_ns - clock()
        if asleep > 0:
            time.sleep(asleep * 1e-9)
        now = clock()
        while now < deadline:  # the spin (none when spin_ns is 0: the sleep ended at the deadline)
            now = clock()
        return now - deadline

    def advance(self) -> int:
        """The next deadline: the last one plus the period (ns)."""
        self.deadline_ns += self.period_ns
        return self.deadline_ns


@dataclass(frozen=True)
class RealtimeSetup:
    """What :func:`realtime` obtained from the OS.

    Attributes
    ----------
    scheduler : str
        ``"SCHED_FIFO 80"`` or ``""`` (normal scheduling).
    cpus : tuple of int
        The CPUs the loop may run on after the setup.
    gc_frozen : bool
    notes : tuple of str
        One line per thing that was not permitted.
    threads : int
        Other threads raised to ``SCHED_FIFO``.
    """

    scheduler: str
    cpus: tuple[int, ...]
    gc_frozen: bool
    notes: tuple[str, ...]
    threads: int = 0

    def line(self) -> str:
        """One line for a terminal."""
        sched = self.scheduler or "normal scheduling"
        text = f"real time: {sched}, CPU {','.join(map(str, self.cpus))}, garbage collector frozen and off"
        if self.threads:
            text += f", {self.threads} receive thread(s) at SCHED_FIFO"
        return text + ("; " + "; ".join(self.notes) if self.notes else "")


@contextmanager
def realtime(
    priority: int = 80, cpu: int | None = None, enable: bool = True, threads: Sequence[threading.Thread] = ()
) -> Iterator[RealtimeSetup]:
    """Set the calling thread up for a trial, and restore it afterwards.

    The garbage collector is disabled and every object alive is frozen (moved out of its reach;
    no collection runs here: a full one may take long on a big heap, so a caller collects before
    the device is enabled, and unfreezes when the session ends). With ``enable``, the thread
    asks for ``SCHED_FIFO`` at ``priority`` and to run on ``cpu`` (default the last CPU it may
    use), and ``threads`` (the bus's receive threads, which the loop waits for) for
    ``SCHED_FIFO`` one level below; what the OS refuses (no ``CAP_SYS_NICE`` or ``rtprio``
    limit, a container) is said in :attr:`RealtimeSetup.notes`, and the loop runs at normal
    priority.
    """
    notes: list[str] = []
    gc.disable()
    gc.freeze()
    old_policy = old_param = old_cpus = None
    scheduler = ""
    cpus: tuple[int, ...] = ()
    linux = sys.platform.startswith("linux")
    if linux:
        old_cpus = os.sched_getaffinity(0)
        cpus = tuple(sorted(old_cpus))
    if enable and linux:
        target = max(old_cpus or {0}) if cpu is None else int(cpu)
        try:
            os.sched_setaffinity(0, {target})
            cpus = (target,)
        except OSError as err:
            notes.append(f"CPU affinity not permitted ({err.strerror})")
        try:
            old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            scheduler = f"SCHED_FIFO {priority}"
        except OSError as err:
            old_policy = None
            notes.append(f"real-time scheduling not permitted ({err.strerror}): normal priority")
    elif enable:
        notes.append("real-time scheduling and CPU affinity: Linux only")
    raised = _raise_threads(threads, priority - 1, notes) if enable and linux and scheduler else []
    try:
        yield RealtimeSetup(scheduler, cpus, True, tuple(notes), len(raised))
    finally:
        for tid, policy, param in raised:
            try:
                os.sched_setscheduler(tid, policy, param)
            except OSError:
                pass  # the thread ended
        if old_policy is not None and old_param is not None:
            os.sched_setscheduler(0, old_policy, old_param)
        if old_cpus is not None:
            os.sched_setaffinity(0, old_cpus)
        gc.enable()


def _raise_threads(threads: Sequence[threading.Thread], priority: int, notes: list[str]) -> list[tuple]:
    """``SCHED_FIFO`` at ``priority`` for each live thread; returns what to restore."""
    raised = []
    for thread in threads:
        tid = thread.native_id
        if tid is None or not thread.is_alive():
            continue
        try:
            old = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid))
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(max(priority, 1)))
            raised.append(old)
        except OSError as err:
            notes.append(f"thread {thread.name}: real-time scheduling not permitted ({err.strerror})")
    return raised


@dataclass(frozen=True)
class TimingSummary:
    """Percentiles of one timing series, µs.

    Attributes
    ----------
    p50, p99, p999, max : float
    """

    p50: float
    p99: float
    p999: float
    max: float

    def as_dict(self) -> dict[str, float]:
        """``{"p50_us": ..., "p99_us": ..., "p999_us": ..., "max_us": ...}``."""
        return {"p50_us": self.p50, "p99_us": self.p99, "p999_us": self.p999, "max_us": self.max}


#: Histogram bin edges of the timing series, µs (the last bin is open).
HISTOGRAM_EDGES_US = (0, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 1e12)


#: The timing series of :class:`CycleTimes` (:meth:`CycleTimes.series`).
SERIES = ("latency", "compute", "io", "wait", "cycle", "busy")


class CycleTimes:
    """Per-cycle timings, preallocated for ``capacity`` cycles (ns, int64): see the module docstring."""

    def __init__(self, capacity: int) -> None:
        n = v.integer("capacity", capacity, minimum=1)
        self.latency = np.zeros(n, dtype=np.int64)
        self.compute = np.zeros(n, dtype=np.int64)
        self.io = np.zeros(n, dtype=np.int64)
        self.wait = np.zeros(n, dtype=np.int64)
        self.missed = np.zeros(n, dtype=bool)
        self.count = 0
        self._misses = 0

    def record(self, latency: int, compute: int, io: int, missed: bool, wait: int = 0) -> None:
        """Add one cycle (ns; ``wait``: the part of ``io`` spent waiting for the answers); beyond the
        capacity the oldest are kept and the rest counted only."""
        k = self.count
        if k < self.latency.size:
            self.latency[k], self.compute[k], self.io[k], self.missed[k] = latency, compute, io, missed
            self.wait[k] = wait
        self.count += 1
        self._misses += bool(missed)

    def series(self, name: str) -> np.ndarray:
        """One of :data:`SERIES` for the cycles recorded, µs; an unknown name is a ValidationError."""
        n = min(self.count, self.latency.size)
        stored = {"latency": self.latency, "compute": self.compute, "io": self.io, "wait": self.wait}
        if name in stored:
            ns = stored[name][:n]
        elif name == "cycle":
            ns = self.compute[:n] + self.io[:n]
        elif name == "busy":
            ns = self.compute[:n] + self.io[:n] - self.wait[:n]
        else:
            raise ValidationError("timing series", name, f"one of {list(SERIES)}")
        return ns / 1e3

    @property
    def misses(self) -> int:
        """Cycles that ended after their next deadline (all of them, beyond the capacity too)."""
        return self._misses

    def summary(self, name: str) -> TimingSummary:
        """Percentiles of one of :data:`SERIES`, µs."""
        series = self.series(name)
        if series.size == 0:
            return TimingSummary(0.0, 0.0, 0.0, 0.0)
        p50, p99, p999 = np.percentile(series, [50.0, 99.0, 99.9])
        return TimingSummary(float(p50), float(p99), float(p999), float(series.max()))

    def histogram(self, name: str, edges: Sequence[float] = HISTOGRAM_EDGES_US) -> list[int]:
        """Counts of one of :data:`SERIES` in the bins ``edges`` (µs)."""
        return [int(c) for c in np.histogram(self.series(name), bins=np.asarray(edges, dtype=float))[0]]

    def report(self) -> dict[str, object]:
        """Everything for a session record: cycles, misses, percentiles and histograms."""
        out: dict[str, object] = {"cycles": self.count, "deadline_misses": self.misses,
                                  "histogram_edges_us": [float(e) for e in HISTOGRAM_EDGES_US[:-1]]}  # fmt: skip
        for name in SERIES:
            out[name] = {**self.summary(name).as_dict(), "histogram": self.histogram(name)}
        return out
