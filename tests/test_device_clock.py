"""The runtime's clock and timing record (``tractionlab.device.clock``): an absolute deadline grid
that a late cycle never shifts, a wait that never ends before its deadline (asleep or spinning),
the timing series and their percentiles against numpy's own, and the settings' validation."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tractionlab.core.validation import ValidationError
from tractionlab.device.clock import SERIES, CycleTimes, DeadlineClock
from tractionlab.device.runtime import RuntimeSettings


@pytest.mark.parametrize("spin", [0.0, 0.0005, 0.002])
def test_the_wait_never_ends_before_its_deadline(spin):
    clock = DeadlineClock(0.003, spin)
    start = clock.start()
    for k in range(1, 21):
        latency = clock.wait()
        now = time.perf_counter_ns()
        assert latency >= 0 and now >= clock.deadline_ns
        assert clock.deadline_ns == start + (k - 1) * clock.period_ns  # the grid, never "now plus a period"
        clock.advance()


def test_a_late_cycle_does_not_shift_the_grid():
    clock = DeadlineClock(0.002, 0.0005)
    start = clock.start()
    clock.wait()
    time.sleep(0.007)  # a cycle three periods long
    clock.advance()
    late = clock.wait()  # the deadline is long past: at once, with its lateness
    assert late >= 4_000_000
    assert clock.deadline_ns == start + clock.period_ns
    for _ in range(3):
        clock.advance()
    assert clock.deadline_ns == start + 4 * clock.period_ns


def test_spinning_ends_close_to_the_deadline():
    """The spin's poll sees its deadline at once: most wake-ups within 100 us (a loose bound for
    a shared machine; the benchmark measures the real figures)."""
    clock = DeadlineClock(0.002, 0.0008)
    clock.start()
    lat = []
    for _ in range(50):
        lat.append(clock.wait())
        clock.advance()
    assert np.median(lat) < 100_000


@pytest.mark.parametrize(("period", "spin"), [(0.005, -1e-4), (0.005, 0.005), (0.005, 0.01), (0.005, float("nan"))])
def test_a_bad_spin_is_refused_by_name(period, spin):
    with pytest.raises(ValidationError, match="spin"):
        DeadlineClock(period, spin)


def test_runtime_settings_validate_the_spin():
    assert RuntimeSettings().spin == 0.0005
    with pytest.raises(ValidationError, match=r"runtime\.spin"):
        RuntimeSettings(spin=-0.001)


def test_cycle_times_series_and_percentiles_are_numpys():
    rng = np.random.default_rng(1)
    n = 1000
    lat, comp, io = (rng.integers(0, 2_000_000, n) for _ in range(3))
    wait = (io * rng.uniform(0, 1, n)).astype(np.int64)
    missed = rng.uniform(0, 1, n) < 0.01
    times = CycleTimes(n)
    for i in range(n):
        times.record(int(lat[i]), int(comp[i]), int(io[i]), bool(missed[i]), int(wait[i]))
    expect = {"latency": lat, "compute": comp, "io": io, "wait": wait, "cycle": comp + io, "busy": comp + io - wait}
    for name in SERIES:
        np.testing.assert_array_equal(times.series(name), expect[name] / 1e3)
        s = times.summary(name)
        p50, p99, p999 = np.percentile(expect[name] / 1e3, [50, 99, 99.9])
        assert (s.p50, s.p99, s.p999, s.max) == (p50, p99, p999, expect[name].max() / 1e3)
        assert sum(times.histogram(name)) == n
    assert times.misses == int(missed.sum())
    report = times.report()
    assert report["cycles"] == n and report["deadline_misses"] == int(missed.sum())
    with pytest.raises(ValidationError, match="timing series"):
        times.series("jitter")


def test_cycles_beyond_the_capacity_are_counted_and_their_misses_too():
    times = CycleTimes(3)
    for i in range(5):
        times.record(i, i, i, i >= 3)
    assert times.count == 5 and times.misses == 2
    np.testing.assert_array_equal(times.series("latency"), np.array([0, 1, 2]) / 1e3)
