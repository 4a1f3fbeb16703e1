"""The output folder of a sweep: the sweep file, a manifest, and one Parquet file per chunk.

Layout of ``OUT``::

    sweep.toml              the sweep file's tables, as read
    manifest.json           fingerprint of the sweep, chunk size and count, tractionlab version
    chunks/chunk-000000.parquet, ...   one per chunk, written as the chunk finishes
    summary.md, summary.json, figures   (:mod:`tractionlab.sweep.summary`)

A chunk file is written atomically (:func:`tractionlab.core.files.atomic_open`: a temporary file,
flushed, renamed): a chunk file that exists is complete, and a sweep killed at any moment resumes
by running the chunks whose files are missing. A folder that holds another sweep's results is
refused, never mixed or overwritten. Parquet needs :mod:`pyarrow` (the ``sweep`` extra), imported
only when a file is written or read.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tractionlab.core.files import atomic_open, write_text_atomic, write_toml_atomic
from tractionlab.core.validation import ValidationError
from tractionlab.core.version import __version__
from tractionlab.sweep.spec import SweepSpec
from tractionlab.sweep.work import ChunkResult, chunk_bounds, chunk_size

__all__ = ["COLUMNS", "SweepFolder", "open_folder", "read_results", "require_pyarrow"]

#: The columns of the Parquet files (one row per patient x controller x gain x trial), with units.
COLUMNS: dict[str, str] = {
    "patient": "patient number in the population",
    "sex": '"male" or "female"',
    "body_mass": "kg",
    "height": "m",
    "spine_stiffness": "N/m (recorded; the side-bending loop does not use it)",
    "disturbance_level": "factor on the torques of T_d",
    "leg_mass": "both legs (de Leva), kg",
    "leg_length": "hip to ankle, m",
    "leg_inertia": "about the hip, kg m^2",
    "leg_com": "centre of mass from the hip, m",
    "controller": "controller name",
    "gain": "gain point in the controller's grid",
    "gain_label": "the gain point in words",
    "l1": "CILC L[0] (NaN for PID)",
    "l2": "CILC L[1]",
    "lam": "CILC lambda",
    "kp": "PID kp, N m/rad (NaN for CILC)",
    "ki": "PID ki, N m/(rad s)",
    "kd": "PID kd, N m s/rad",
    "seed": "seed of the run's draws",
    "spectral_radius": "of the lifted map T_u (analyze_convergence; NaN if not analysed)",
    "norm_2": "||T_u||_2",
    "rho_max": "eq. (19) maximum along the reference",
    "transient_growth": "factor by which the feedforward error may first grow",
    "theory": 'analyze_convergence code: "monotonic", "transient", "diverges", "no_learning", "" if not analysed',
    "trial": "trial number, 1 ..",
    "mse_x1": "MSE of the tracking error y_d - X of gamma, rad^2",
    "mse_x2": "of gamma_dot, (rad/s)^2",
    "measured_mse_x1": "MSE of the measured error (noise included), rad^2",
    "measured_mse_x2": "(rad/s)^2",
    "max_error_x1": "max |e| of gamma, rad",
    "max_error_x2": "of gamma_dot, rad/s",
    "learning_stopped": "the learning guard had stopped learning",
}
_CHUNKS = "chunks"


def require_pyarrow() -> Any:
    """The ``pyarrow`` and ``pyarrow.parquet`` modules, or a one-line error naming the ``sweep`` extra.

    Returns
    -------
    pyarrow : module
        The package.
    parquet : module
        ``pyarrow.parquet``.
    """
    try:
        import pyarrow as pa  # type: ignore[import-untyped]
        import pyarrow.parquet as pq  # type: ignore[import-untyped]
    except ImportError:
        raise ValidationError(
            "sweep", "pyarrow missing", "the sweep extra installed: pip install 'tractionlab[sweep]'"
        ) from None
    return pa, pq


@dataclass(frozen=True)
class SweepFolder:
    """The output folder of one sweep (see the module docstring).

    Attributes
    ----------
    path : pathlib.Path
    spec : SweepSpec
    bounds : list of (int, int)
        The chunks, ``(first patient, last + 1)``.
    """

    path: Path
    spec: SweepSpec
    bounds: list[tuple[int, int]]

    def chunk_path(self, index: int) -> Path:
        """The Parquet file of chunk ``index``.

        Parameters
        ----------
        index : int
            The chunk's index.

        Returns
        -------
        pathlib.Path
            ``chunks/chunk-<index>.parquet`` in the folder.
        """
        return self.path / _CHUNKS / f"chunk-{index:06d}.parquet"

    def expected_rows(self, index: int) -> int:
        """Count the rows of chunk ``index``: patients x gain points x trials.

        Parameters
        ----------
        index : int
            The chunk's index.

        Returns
        -------
        int
            The number of rows.
        """
        lo, hi = self.bounds[index]
        return (hi - lo) * len(self.spec.points) * self.spec.trials

    def done(self) -> set[int]:
        """The chunks whose files are complete (readable, with the expected rows).

        Returns
        -------
        set of int
            Their indices.
        """
        _, pq = require_pyarrow()
        out = set()
        for i in range(len(self.bounds)):
            p = self.chunk_path(i)
            if p.is_file():
                try:
                    rows = pq.read_metadata(p).num_rows
                except Exception:  # an unreadable file is not done (it is run again, then replaced)
                    continue
                if rows == self.expected_rows(i):
                    out.add(i)
        return out

    def write_chunk(self, result: ChunkResult) -> Path:
        """Write one chunk's rows as Parquet, atomically.

        Parameters
        ----------
        result : ChunkResult
            The chunk's rows.

        Returns
        -------
        pathlib.Path
            The file written.
        """
        pa, pq = require_pyarrow()
        if result.rows != self.expected_rows(result.index):
            raise ValidationError(f"chunk {result.index}", result.rows, f"{self.expected_rows(result.index)} rows")
        table = pa.table({name: result.columns[name] for name in COLUMNS})
        path = self.chunk_path(result.index)
        with atomic_open(path, "wb") as fh:
            pq.write_table(table, fh, compression="zstd")
        return path


def _manifest(spec: SweepSpec) -> dict[str, Any]:
    bounds = chunk_bounds(spec)
    return {
        "fingerprint": spec.fingerprint, "name": spec.name, "patients": spec.population.size,
        "gain_points": len(spec.points), "trials": spec.trials, "chunk_patients": chunk_size(spec),
        "chunks": len(bounds), "rows": spec.population.size * len(spec.points) * spec.trials,
        "tractionlab": __version__, "columns": COLUMNS,
    }  # fmt: skip


def open_folder(path: str | os.PathLike[str], spec: SweepSpec) -> SweepFolder:
    """The folder of ``spec`` at ``path``: created, or resumed if it holds this same sweep.

    Parameters
    ----------
    path : str or os.PathLike
        The output folder.
    spec : SweepSpec
        The sweep.

    Returns
    -------
    SweepFolder
        The folder, its spec and chunk bounds.

    Raises
    ------
    ValidationError
        If ``path`` is a file, or a folder with other content than this sweep's.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValidationError("--out", str(p), "a folder (it is a file)")
    manifest = p / "manifest.json"
    if manifest.is_file():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise ValidationError("--out", str(p), "a sweep folder whose manifest.json is readable JSON") from None
        if not isinstance(old, dict) or old.get("fingerprint") != spec.fingerprint:
            raise ValidationError(
                "--out", str(p), "a new folder or this same sweep's (it holds another sweep's results: choose another)"
            )
    elif p.is_dir() and any(p.iterdir()):
        raise ValidationError("--out", str(p), "an empty or new folder (it holds other files and no sweep)")
    else:
        write_toml_atomic(p / "sweep.toml", spec.data)
        write_text_atomic(manifest, json.dumps(_manifest(spec), indent=2) + "\n")
    for stale in (p / _CHUNKS).glob(".chunk-*.tmp"):  # a write cut short by a kill (never counted as done)
        stale.unlink(missing_ok=True)
    return SweepFolder(path=p, spec=spec, bounds=chunk_bounds(spec))


def read_results(path: str | os.PathLike[str], columns: list[str] | None = None) -> dict[str, np.ndarray]:
    """All rows of the chunk files of a sweep folder, in chunk order, as numpy columns.

    Parameters
    ----------
    path : str or os.PathLike
        The sweep's output folder.
    columns : list of str, optional
        The columns to read (default all).

    Returns
    -------
    dict of str to numpy.ndarray
        One array per column, all rows.
    """
    pa, pq = require_pyarrow()
    files = sorted((Path(path) / _CHUNKS).glob("chunk-*.parquet"))
    if not files:
        raise ValidationError("folder", str(path), "a sweep folder with at least one chunk file")
    table = pa.concat_tables([pq.read_table(f, columns=columns) for f in files])
    return {name: table.column(name).to_numpy() for name in table.column_names}
