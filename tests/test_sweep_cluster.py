"""The sweep on a real Dask LocalCluster of 2 processes: equal to run_batch run serially, bit for bit;
a sweep killed in the middle resumes to the result of an uninterrupted one.

The workers' numba caches live in one folder of the system's temporary files kept from one test
run to the next (the first run on a machine compiles the kernels once per worker slot).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from tractionlab import run_batch
from tractionlab.app.cli import main
from tractionlab.sweep.cluster import run_sweep
from tractionlab.sweep.population import draw_population
from tractionlab.sweep.spec import parse_sweep
from tractionlab.sweep.store import COLUMNS, read_results
from tractionlab.sweep.work import chunk_runs, reference_of, run_chunk

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sweep.toml"
CACHE = Path(tempfile.gettempdir()) / f"tractionlab-test-numba-{os.getuid()}"


def sweep_data(patients: int, trials: int, duration: float, chunk: int, theory: bool) -> dict:
    data = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))
    data["population"]["size"] = patients
    data["simulation"].update(trials=trials, duration=duration)
    data["analysis"].update(theory=theory, window=20)
    data["sweep"]["chunk_patients"] = chunk
    return data


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal element by element, bit for bit for floats (NaN equal to NaN)."""
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        return np.array_equal(np.asarray(a, float).view(np.int64), np.asarray(b, float).view(np.int64))
    return np.array_equal(np.asarray(a).astype(str), np.asarray(b).astype(str))


def test_a_sweep_on_a_local_cluster_equals_run_batch_serially(tmp_path: Path) -> None:
    spec = parse_sweep(sweep_data(patients=8, trials=3, duration=1.0, chunk=3, theory=True))
    run = run_sweep(spec, tmp_path / "out", workers=2, cache=CACHE)
    assert run.workers == 2 and run.chunks == 3 and run.skipped == 0 and len(run.ran) == 3
    cols = read_results(tmp_path / "out")
    assert sorted(cols) == sorted(COLUMNS) and cols["mse_x1"].size == 8 * 4 * 3

    pop = draw_population(spec.population)
    runs = chunk_runs(spec, pop)  # every run of the sweep, in one serial batch
    batch = run_batch(runs.systems, runs.controllers, reference_of(spec), spec.trials, seeds=runs.seeds,
                      x0_bound=np.asarray(spec.initial_error), noise_bound=np.asarray(spec.noise))  # fmt: skip
    for name, arr in (("mse", batch.tracking_mse), ("measured_mse", batch.mse), ("max_error", batch.max_error)):
        assert same(cols[f"{name}_x1"], arr[..., 0].reshape(-1)) and same(cols[f"{name}_x2"], arr[..., 1].reshape(-1))
    assert same(cols["learning_stopped"], batch.learning_stopped.reshape(-1))
    serial = run_chunk(spec, pop)  # and every other column (the analysis too), made in this process
    for name in COLUMNS:
        assert same(cols[name], serial.columns[name]), name
    assert set(cols["theory"][cols["controller"] == "cilc"]) <= {"monotonic", "transient", "diverges"}
    # each worker compiled into, or loaded from, its own numba cache
    for slot in ("worker-0", "worker-1"):
        assert list((CACHE / slot).rglob("*.nbi")), slot


def test_a_killed_sweep_resumes_to_the_result_of_an_uninterrupted_one(tmp_path: Path, capsys) -> None:
    data = sweep_data(patients=48, trials=20, duration=30.0, chunk=4, theory=False)
    spec = parse_sweep(data)
    file = tmp_path / "sweep.toml"
    file.write_bytes(tomli_w.dumps(data).encode())
    out = tmp_path / "out"
    chunks = out / "chunks"
    cmd = [sys.executable, "-m", "tractionlab.app.cli", "sweep", str(file), "--out", str(out), "--workers", "2",
           "--numba-cache", str(CACHE)]  # fmt: skip
    with (tmp_path / "log").open("w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            deadline = time.monotonic() + 600
            while len(list(chunks.glob("chunk-*.parquet"))) < 2:
                assert proc.poll() is None, (tmp_path / "log").read_text()
                assert time.monotonic() < deadline, "the sweep wrote no chunk in time"
                time.sleep(0.02)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)  # the command and its workers (its process group)
            proc.wait()
    written = {p.name: p.read_bytes() for p in chunks.glob("chunk-*.parquet")}
    assert 2 <= len(written) < 12, f"{len(written)} of 12 chunks were written before the kill"

    capsys.readouterr()
    assert main(["sweep", str(file), "--out", str(out), "--workers", "2", "--numba-cache", str(CACHE)]) == 0
    printed = capsys.readouterr().out
    assert f"ran {12 - len(written)} chunks on 2 workers" in printed
    assert f"{len(written)} chunks were already done" in printed
    for name, content in written.items():  # the chunks written before the kill were kept as they were
        assert (chunks / name).read_bytes() == content
    assert list(chunks.glob(".*")) == []  # no temporary file left by the kill

    whole = run_sweep(spec, tmp_path / "whole", workers=2, cache=CACHE)
    assert whole.skipped == 0 and len(whole.ran) == 12
    a, b = read_results(out), read_results(tmp_path / "whole")
    for name in COLUMNS:
        assert same(a[name], b[name]), name
    assert (out / "summary.md").is_file() and (out / "figures" / "convergence.png").is_file()


def _worker_logs(dask_worker) -> tuple[int, int]:
    import dask

    return dask.config.get("distributed.admin.low-level-log-length"), dask_worker.state.stimulus_log.maxlen


def test_the_local_workers_keep_a_short_log_of_their_tasks() -> None:
    """A Dask worker keeps its last task events with their arguments (1000 by default: up to about
    200 MB over a long sweep); the local cluster's workers keep 20, whatever the client's setting."""
    import dask

    from tractionlab.sweep._dask import local_cluster

    assert dask.config.get("distributed.admin.low-level-log-length") == 1000  # Dask's default, here
    with local_cluster(1, CACHE) as client:
        assert list(client.run(_worker_logs).values()) == [(20, 20)]
    assert dask.config.get("distributed.admin.low-level-log-length") == 1000  # restored after the cluster
