"""Iterative learning controllers: the CILC of eq. (17)-(18), its feedbacks and its baselines.

The controller interface (stable; every simulator in tractionlab drives controllers this way)
---------------------------------------------------------------------------------------------
A controller holds only parameters (frozen). Everything that changes lives in two explicit
values that the caller passes in and gets back:

* :class:`LearningMemory` -- what one trial hands to the next: the feedforward ``u_f`` to apply
  in the coming trial, the last trial's errors ``e_prev`` and feedback ``u_b_prev``, the trial
  count, and the learning guard's bookkeeping. Frozen, with read-only arrays; ``save`` / ``load``
  (``.npz``, atomic write) so a run can be stopped and resumed.
* a per-trial run-time state (:class:`TrialState`: the feedback state ``Z`` of eq. 18, e.g. a
  PID integrator), created by ``start_trial`` and threaded through ``step``.

One trial of any simulator::

    memory = controller.init_memory(n_steps, m, r)          # once per run (or LearningMemory.load)
    state = controller.start_trial(memory)                   # at k = 0 of every trial
    for k in range(n_steps):                                 # k = 0 .. N-1
        e_k = y_d[k] - y[k]                                  # current error, (m,) or (..., m)
        out = controller.step(k, e_k, memory, state)         # out.u, out.u_f, out.u_b, out.state
        state = out.state                                    # (out also unpacks: u, u_f, u_b, state = out)
        ...apply out.u over [k, k+1]...
    memory = controller.learn(memory, errors, u_b)           # errors (N+1, m), u_b (N, r)

Time grid and the index of eq. (17)
-----------------------------------
A trial has ``N`` inputs ``u(0..N-1)`` and ``N + 1`` samples ``X(0..N)``, ``y(0..N)``,
``e(0..N)`` (NOTES.md: dt = 5 ms, N = 6000, T = 30 s). The learning update (eq. 17)

    u_f,i(k) = u_f,i-1(k) + L(k) e_i-1(k+1) + lam(k) u_b,i-1(k),     k = 0 .. N-1

uses ``e(k+1)`` only for ``k + 1 <= N``, inside the horizon: no convention at the end is needed
(``u(N)`` does not exist). The current-iteration part is the feedback ``u_b`` of eq. (18),
computed from the *current* error ``e_i(k)`` (no delay); the feedback state starts at
``Z_i(0) = 0`` in every trial.

Shapes: ``L(k)`` is ``(r, m)``, ``lam(k)`` is ``(r, r)`` (a scalar means ``lam I_r``). Gains can be
constant arrays, tables ``(N, r, m)`` / ``(N, r, r)``, or functions of ``k``. Errors, memory and
state may carry leading batch axes ``(..., ...)``; a batched call equals the single calls.

Controllers here
----------------
* :class:`CILC` -- eq. (17) with any feedback of form (18); ``CILC.paper(...)`` gives the
  paper's gains (section IV) and its variants in one call; ``CILC.feedback_only(fb)`` (no
  learning) and ``CILC.p_type(L)`` (Arimoto P-type ILC, no feedback) are the baselines.
* Feedbacks of form (18): :class:`LinearFeedback` (eq. 50), :class:`GeneralFeedback`
  (``p, q, r, s`` of eq. 18), :class:`PID` (with anti-windup), :class:`NoFeedback`.
* :class:`NormOptimalILC` -- norm-optimal ILC on the lifted (linearised, closed-loop) model,
  implemented by a Riccati recursion instead of the dense lifted matrices; see its docstring.
* :class:`LearningGuard` -- optional: stop learning and fall back to the best feedforward so
  far when the trial error grows several trials in a row.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tractionlab.core import toml
from tractionlab.core import validation as v
from tractionlab.core.files import open_input, write_npz_atomic
from tractionlab.core.validation import ValidationError

__all__ = [
    "CILC",
    "MAX_MEMORY_BYTES",
    "MAX_TRIALS_LEARNED",
    "MEMORY_VALUE_BOUND",
    "PID",
    "CILCGains",
    "ControlStep",
    "Controller",
    "Feedback",
    "FeedbackLinearization",
    "FeedbackStep",
    "GeneralFeedback",
    "LearningGuard",
    "LearningLead",
    "LearningMemory",
    "LinearFeedback",
    "NoFeedback",
    "NormOptimalILC",
    "QFilteredLearning",
    "RampGain",
    "TrialState",
    "gain_table",
]

_MEMORY_FORMAT = 1


# ---------------------------------------------------------------------------------------------
# Gains
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RampGain:
    """A gain that ramps in: ``G(k) = (1 - exp(-rate k dt)) value`` (the paper's L(k), lam(k)).

    Parameters
    ----------
    value : array_like
        The final gain: ``(r, m)`` for ``L``, ``(r, r)`` or a scalar for ``lam``.
    rate : float
        Ramp rate, 1/s (>= 0); the paper uses 0.5. ``rate = inf`` is no ramp at all.
    dt : float
        Sample time, s (> 0).
    """

    value: Any
    rate: float = 0.5
    dt: float = 0.005

    def __post_init__(self) -> None:
        val = v.finite_array("gain.value", self.value)
        val.flags.writeable = False
        object.__setattr__(self, "value", val)
        try:
            rate = float(self.rate) if not isinstance(self.rate, bool) else math.nan
        except (TypeError, ValueError):
            rate = math.nan
        if not (rate >= 0.0):
            raise ValidationError("gain.rate", self.rate, "a rate >= 0 (1/s), or inf for no ramp")
        object.__setattr__(self, "rate", rate)
        object.__setattr__(self, "dt", v.positive("gain.dt", self.dt))

    def envelope(self, k: Any) -> np.ndarray:
        """``1 - exp(-rate k dt)`` at sample(s) ``k``.

        Parameters
        ----------
        k : int or array_like
            Sample index or indices.

        Returns
        -------
        numpy.ndarray
            The envelope in [0, 1), of the shape of ``k`` (0 at ``k = 0``; 1 for ``k > 0`` when ``rate`` is
            inf).
        """
        k = np.asarray(k, dtype=float)
        if math.isinf(self.rate):
            return np.where(k > 0, 1.0, 0.0)
        return -np.expm1(-self.rate * k * self.dt)

    def __call__(self, k: Any) -> np.ndarray:
        """The gain at sample(s) ``k``: shape ``k.shape + value.shape``."""
        env = self.envelope(k)
        return env.reshape(env.shape + (1,) * self.value.ndim) * self.value

    def table(self, n_steps: int) -> np.ndarray:
        """The gain at ``k = 0 .. n_steps - 1``, ``(n_steps, *value.shape)``.

        Parameters
        ----------
        n_steps : int
            Number of samples ``N``.

        Returns
        -------
        numpy.ndarray
            ``G(0) .. G(N - 1)``, ``(N, *value.shape)``, in the units of ``value``.
        """
        return self(np.arange(n_steps))


def gain_table(name: str, gain: Any, n_steps: int, shape: tuple[int, int]) -> np.ndarray:
    """A gain given as a constant, a table or a function of ``k``, as a table ``(n_steps, *shape)``.

    Parameters
    ----------
    name : str
        Field name for error messages (``"L"``, ``"lam"``).
    gain : array_like or callable
        A scalar (times the identity; only for square ``shape``), a ``shape`` array, an
        ``(n_steps, *shape)`` table, a :class:`RampGain`, or a function ``k -> shape``.
    n_steps : int
        Number of inputs per trial, ``N``.
    shape : tuple of int
        ``(r, m)`` for ``L``, ``(r, r)`` for ``lam``.

    Returns
    -------
    numpy.ndarray
        The gain at ``k = 0 .. n_steps - 1``, ``(n_steps, *shape)``, a new array.
    """
    if isinstance(gain, RampGain):
        tab = gain.table(n_steps)
        tab = _square_or_shape(name, tab, n_steps, shape, table=True)
        return tab
    if callable(gain):
        rows = [np.asarray(gain(k), dtype=float) for k in range(n_steps)]
        tab = np.stack(rows) if rows else np.zeros((0, *shape))
        return _square_or_shape(name, tab, n_steps, shape, table=True)
    arr = v.finite_array(name, gain)
    if arr.ndim == len(shape) + 1:
        return _square_or_shape(name, arr, n_steps, shape, table=True)
    return np.broadcast_to(_square_or_shape(name, arr, n_steps, shape, table=False), (n_steps, *shape)).copy()


def _square_or_shape(name: str, arr: np.ndarray, n_steps: int, shape: tuple[int, int], *, table: bool) -> np.ndarray:
    lead = (n_steps,) if table else ()
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, arr, "finite gains")
    if table and (arr.ndim == 0 or arr.shape[0] != n_steps):
        raise ValidationError(name, arr, f"a table of {n_steps} gains, shape ({n_steps}, {shape[0]}, {shape[1]})")
    body = arr.shape[len(lead) :]
    if body == shape:
        return arr
    if shape[0] == shape[1] and body in ((), (1,), (1, 1)):
        scal = arr.reshape(lead)
        return scal.reshape((*lead, 1, 1)) * np.eye(shape[0])
    if shape[0] == 1 and body == (shape[1],):  # a row vector for a single input
        return arr.reshape(lead + shape)
    raise ValidationError(name, arr, f"a gain of shape {shape} (or a table {(n_steps, *shape)}, or a function of k)")


def _matrix(name: str, value: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A constant gain matrix; a 1-D vector is a single-input row ``(1, m)``."""
    arr = v.finite_array(name, value)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2:
        raise ValidationError(name, arr, "a matrix (r, m) or a vector (m,) for one input")
    if shape is not None and arr.shape != shape:
        raise ValidationError(name, arr, f"a matrix of shape {shape}")
    arr = arr.copy()
    arr.flags.writeable = False
    return arr


def _frozen(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=float, copy=True)
    out.flags.writeable = False
    return out


# ---------------------------------------------------------------------------------------------
# Learning memory
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LearningMemory:
    """What one trial hands to the next (explicit, immutable; eq. 17).

    All arrays are copied and made read-only on construction, so two runs never share memory
    by accident. Leading batch axes ``B`` are allowed (the same for every field).

    Attributes
    ----------
    u_f : numpy.ndarray
        Feedforward for the coming trial, ``B + (N, r)``.
    e_prev : numpy.ndarray
        The last trial's errors ``e_i-1(0..N)``, ``B + (N + 1, m)`` (zeros before trial 1).
    u_b_prev : numpy.ndarray
        The last trial's feedback ``u_b,i-1(0..N-1)``, ``B + (N, r)`` (zeros before trial 1).
    trial : int
        Number of trials learned from so far (0 for a fresh memory).
    best_u_f : numpy.ndarray
        Feedforward of the best trial so far (learning guard), ``B + (N, r)``.
    best_score : numpy.ndarray
        That trial's score (RMS error, see :class:`LearningGuard`), ``B`` (inf before trial 1).
    last_score : numpy.ndarray
        The last trial's score, ``B`` (inf before trial 1).
    growth : numpy.ndarray
        How many trials in a row the score has grown, ``B`` (int).
    stopped : numpy.ndarray
        True where the learning guard has stopped learning, ``B`` (bool).
    """

    u_f: np.ndarray
    e_prev: np.ndarray
    u_b_prev: np.ndarray
    trial: int = 0
    # None when built means the default (u_f, inf, inf, 0, False): never None afterwards.
    best_u_f: np.ndarray = None  # type: ignore[assignment]
    best_score: np.ndarray = None  # type: ignore[assignment]
    last_score: np.ndarray = None  # type: ignore[assignment]
    growth: np.ndarray = None  # type: ignore[assignment]
    stopped: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        u_f = v.finite_array("memory.u_f", self.u_f)
        if u_f.ndim < 2:
            raise ValidationError("memory.u_f", u_f, "an array of shape (..., N, r)")
        batch, (n, _r) = u_f.shape[:-2], u_f.shape[-2:]
        e_prev = v.finite_array("memory.e_prev", self.e_prev)
        if e_prev.ndim < 2 or e_prev.shape[:-2] != batch or e_prev.shape[-2] != n + 1:
            raise ValidationError("memory.e_prev", e_prev, f"an array of shape {(*batch, n + 1, 'm')}")
        u_b_prev = v.finite_array("memory.u_b_prev", self.u_b_prev)
        if u_b_prev.shape != u_f.shape:
            raise ValidationError("memory.u_b_prev", u_b_prev, f"an array of shape {u_f.shape} (as u_f)")
        trial = v.integer("memory.trial", self.trial, minimum=0)
        best_u_f = u_f if self.best_u_f is None else v.finite_array("memory.best_u_f", self.best_u_f)
        if best_u_f.shape != u_f.shape:
            raise ValidationError("memory.best_u_f", best_u_f, f"an array of shape {u_f.shape} (as u_f)")

        def per_batch(name: str, value: Any, default: Any, dtype: Any) -> np.ndarray:
            arr = np.full(batch, default, dtype=dtype) if value is None else np.asarray(value, dtype=dtype)
            if arr.shape != batch:
                raise ValidationError(f"memory.{name}", arr, f"an array of the batch shape {batch}")
            out = arr.copy()
            out.flags.writeable = False
            return out

        object.__setattr__(self, "u_f", _frozen(u_f))
        object.__setattr__(self, "e_prev", _frozen(e_prev))
        object.__setattr__(self, "u_b_prev", _frozen(u_b_prev))
        object.__setattr__(self, "trial", trial)
        object.__setattr__(self, "best_u_f", _frozen(best_u_f))
        best = per_batch("best_score", self.best_score, np.inf, float)
        last = per_batch("last_score", self.last_score, np.inf, float)
        if np.any(np.isnan(best)) or np.any(np.isnan(last)):
            raise ValidationError("memory.best_score", best, "scores that are numbers or inf (no NaN)")
        object.__setattr__(self, "best_score", best)
        object.__setattr__(self, "last_score", last)
        growth = per_batch("growth", self.growth, 0, np.int64)
        if np.any(growth < 0):
            raise ValidationError("memory.growth", growth, "counts >= 0")
        object.__setattr__(self, "growth", growth)
        object.__setattr__(self, "stopped", per_batch("stopped", self.stopped, False, bool))

    @classmethod
    def zeros(cls, n_steps: int, m: int, r: int, batch_shape: tuple[int, ...] = ()) -> LearningMemory:
        """A fresh memory: no feedforward, no previous errors, trial 0.

        Parameters
        ----------
        n_steps : int
            Inputs per trial, ``N`` (the errors have ``N + 1`` samples).
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).
        batch_shape : tuple of int
            Leading batch axes of the memory (``()`` for a single run).

        Returns
        -------
        LearningMemory
            ``u_f = 0`` ``B + (N, r)``, ``e_prev = 0`` ``B + (N + 1, m)``, ``u_b_prev = 0``, trial 0.
        """
        n_steps = v.integer("n_steps", n_steps, minimum=1)
        m = v.integer("m", m, minimum=1)
        r = v.integer("r", r, minimum=1)
        batch = tuple(v.integer("batch_shape", b, minimum=1) for b in batch_shape)
        return cls(
            u_f=np.zeros((*batch, n_steps, r)),
            e_prev=np.zeros((*batch, n_steps + 1, m)),
            u_b_prev=np.zeros((*batch, n_steps, r)),
        )

    @property
    def n_steps(self) -> int:
        """``N``, the number of inputs per trial."""
        return self.u_f.shape[-2]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The leading batch axes."""
        return self.u_f.shape[:-2]

    def index(self, i: Any) -> LearningMemory:
        """The memory of batch element(s) ``i`` (numpy indexing on the batch axes).

        Parameters
        ----------
        i : int, slice or array_like
            Numpy index on the batch axes.

        Returns
        -------
        LearningMemory
            The memory of those batch elements (each array indexed as numpy does; the trial count kept).
        """
        return replace(
            self,
            u_f=self.u_f[i],
            e_prev=self.e_prev[i],
            u_b_prev=self.u_b_prev[i],
            best_u_f=self.best_u_f[i],
            best_score=self.best_score[i],
            last_score=self.last_score[i],
            growth=self.growth[i],
            stopped=self.stopped[i],
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the memory to an ``.npz`` file atomically (temporary file and rename).

        Parameters
        ----------
        path : str or os.PathLike
            The ``.npz`` file to write (replaced atomically if it exists).

        Returns
        -------
        pathlib.Path
            The path written.
        """
        p = Path(path)
        write_npz_atomic(
            p,
            {
                "format": np.array(_MEMORY_FORMAT),
                "u_f": self.u_f,
                "e_prev": self.e_prev,
                "u_b_prev": self.u_b_prev,
                "trial": np.array(self.trial),
                "best_u_f": self.best_u_f,
                "best_score": self.best_score,
                "last_score": self.last_score,
                "growth": self.growth,
                "stopped": self.stopped,
            },
            compressed=False,
        )
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LearningMemory:
        """Read a memory written by :meth:`save`, validating it before any data is read.

        The file must be a regular ``.npz`` file holding exactly the arrays :meth:`save` writes.
        Their dtypes (float64, whole numbers, booleans) and shapes (consistent with each other,
        at most :data:`MAX_MEMORY_BYTES` in all) are checked from the headers first; then the
        values: finite, inputs and errors within +-:data:`MEMORY_VALUE_BOUND`, scores >= 0,
        ``trial`` in ``[0, MAX_TRIALS_LEARNED]``, ``growth`` in ``[0, trial]``. Anything else
        raises one :class:`ValidationError` naming the file or the field (``memory.trial``).

        Parameters
        ----------
        path : str or os.PathLike
            A ``.npz`` file written by :meth:`save`.
        """
        source = os.fspath(path)
        limit = MAX_MEMORY_BYTES + 2**20
        try:
            with open_input(source, limit=limit, field="file", what="LearningMemory .npz file") as fh:
                arrays = _read_memory_arrays(fh, source)
        except ValidationError:
            raise
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, zipfile.LargeZipFile) as err:
            raise ValidationError("file", source, f"a readable .npz LearningMemory file ({err})") from None
        return _memory_from_arrays(cls, arrays, source)


# ---------------------------------------------------------------------------------------------
# Reading a memory file
# ---------------------------------------------------------------------------------------------
#: The arrays of a memory file, in the order :meth:`LearningMemory.save` writes them.
_MEMORY_KEYS = ("format", "u_f", "e_prev", "u_b_prev", "trial", "best_u_f", "best_score", "last_score", "growth",
                "stopped")  # fmt: skip
#: Largest memory file that :meth:`LearningMemory.load` reads, bytes of array data (2 GiB).
MAX_MEMORY_BYTES = 2**31
#: Largest magnitude of a loaded feedforward, error or feedback value: no learned value of a
#: real system comes near it, and its square stays far from overflow.
MEMORY_VALUE_BOUND = 1e9
#: Largest trial count of a loaded memory.
MAX_TRIALS_LEARNED = 10**9
#: The dtype kinds of each array: float, whole number, boolean.
_MEMORY_KINDS = {"format": "iu", "trial": "iu", "growth": "iu", "stopped": "b"}


@dataclass(frozen=True)
class _NpyHeader:
    shape: tuple[int, ...]
    fortran: bool
    dtype: np.dtype[Any]
    offset: int


def _npy_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str, source: str) -> _NpyHeader:
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValidationError(f"memory.{key}", version, f"an .npy array of format 1.0 or 2.0 (in {source})")
        return _NpyHeader(tuple(int(n) for n in shape), bool(fortran), dtype, f.tell())


def _check_memory_layout(headers: dict[str, _NpyHeader], source: str) -> None:
    """Dtypes and shapes of every array, consistent with each other, before any data is read."""
    where = f" (in {source})"
    for key, h in headers.items():
        kinds = _MEMORY_KINDS.get(key, "f")
        if h.dtype.kind not in kinds or h.dtype.hasobject or (kinds == "f" and h.dtype.itemsize != 8):
            what = {"iu": "whole numbers", "b": "booleans", "f": "float64 numbers"}[kinds]
            raise ValidationError(f"memory.{key}", str(h.dtype), what + where)
    for key in ("format", "trial"):
        if headers[key].shape != ():
            raise ValidationError(f"memory.{key}", headers[key].shape, "a single whole number" + where)
    u_f = headers["u_f"].shape
    if len(u_f) < 2 or min(u_f) < 1:
        raise ValidationError("memory.u_f", u_f, "an array of shape (..., N, r) with N, r >= 1" + where)
    batch, n = u_f[:-2], u_f[-2]
    e_prev = headers["e_prev"].shape
    if len(e_prev) < 2 or e_prev[:-2] != batch or e_prev[-2] != n + 1 or e_prev[-1] < 1:
        raise ValidationError("memory.e_prev", e_prev, f"an array of shape {(*batch, n + 1, 'm')}" + where)
    expected = {"u_b_prev": u_f, "best_u_f": u_f, "best_score": batch, "last_score": batch, "growth": batch,
                "stopped": batch}  # fmt: skip
    for key, shape in expected.items():
        if headers[key].shape != shape:
            raise ValidationError(f"memory.{key}", headers[key].shape, f"an array of shape {shape}" + where)
    total = sum(math.prod(h.shape) * h.dtype.itemsize for h in headers.values())
    if total > MAX_MEMORY_BYTES:
        raise ValidationError("file", source, f"a LearningMemory of at most {MAX_MEMORY_BYTES} bytes (it has {total})")


def _npy_data(zf: zipfile.ZipFile, info: zipfile.ZipInfo, h: _NpyHeader, key: str, source: str) -> np.ndarray:
    nbytes = math.prod(h.shape) * h.dtype.itemsize
    with zf.open(info) as f:
        f.read(h.offset)
        data = f.read(nbytes)
    if len(data) != nbytes:
        raise ValidationError(f"memory.{key}", len(data), f"{nbytes} bytes of data, as its header says (in {source})")
    if h.dtype.kind == "b" and any(byte > 1 for byte in data):
        raise ValidationError(f"memory.{key}", "bytes other than 0 and 1", f"booleans (in {source})")
    arr = np.frombuffer(data, dtype=h.dtype).reshape(h.shape, order="F" if h.fortran else "C")
    return arr.astype(h.dtype.newbyteorder("="), copy=True)


def _read_memory_arrays(fh: Any, source: str) -> dict[str, np.ndarray]:
    with zipfile.ZipFile(fh) as zf:
        infos = {info.filename.removesuffix(".npy"): info for info in zf.infolist()}
        if sorted(infos) != sorted(_MEMORY_KEYS) or len(infos) != len(zf.infolist()):
            raise ValidationError("file", source, f"a LearningMemory file with exactly the arrays {list(_MEMORY_KEYS)}")
        headers = {key: _npy_header(zf, infos[key], key, source) for key in _MEMORY_KEYS}
        _check_memory_layout(headers, source)
        return {key: _npy_data(zf, infos[key], headers[key], key, source) for key in _MEMORY_KEYS}


def _memory_from_arrays(cls: type[LearningMemory], arrays: dict[str, np.ndarray], source: str) -> LearningMemory:
    """The memory, its values checked: finite, bounded, counts in range."""
    where = f" (in {source})"
    if int(arrays["format"]) != _MEMORY_FORMAT:
        raise ValidationError("memory.format", int(arrays["format"]), f"format {_MEMORY_FORMAT}" + where)
    bound = f"finite numbers within +-{MEMORY_VALUE_BOUND:g}" + where
    for key in ("u_f", "e_prev", "u_b_prev", "best_u_f"):
        a = arrays[key]
        if not np.all(np.isfinite(a)) or np.any(np.abs(a) > MEMORY_VALUE_BOUND):
            raise ValidationError(f"memory.{key}", a, bound)
    for key in ("best_score", "last_score"):
        a = arrays[key]
        if np.any(np.isnan(a)) or np.any(a < 0.0) or np.any(np.isfinite(a) & (a > MEMORY_VALUE_BOUND)):
            raise ValidationError(f"memory.{key}", a, f"scores in [0, {MEMORY_VALUE_BOUND:g}] or inf" + where)
    trial = int(arrays["trial"])
    if not 0 <= trial <= MAX_TRIALS_LEARNED:
        raise ValidationError("memory.trial", trial, f"a trial count in [0, {MAX_TRIALS_LEARNED}]" + where)
    growth = arrays["growth"]
    if np.any(growth < 0) or np.any(growth > trial):
        raise ValidationError("memory.growth", growth, f"counts in [0, trial = {trial}]" + where)
    return cls(
        u_f=arrays["u_f"], e_prev=arrays["e_prev"], u_b_prev=arrays["u_b_prev"], trial=trial,
        best_u_f=arrays["best_u_f"], best_score=arrays["best_score"], last_score=arrays["last_score"],
        growth=growth.astype(np.int64), stopped=arrays["stopped"],
    )  # fmt: skip


@dataclass(frozen=True)
class LearningGuard:
    """Stop learning when the trial error grows ``patience`` trials in a row.

    After each trial its score, the RMS of ``weights * e(1..N)`` over samples and outputs, is
    compared with the previous trial's. When it has grown ``patience`` times in a row the
    guard fires: learning stops for good (for that batch element) and the feedforward falls
    back to the best one so far (the ``u_f`` of the trial with the lowest score).

    Parameters
    ----------
    patience : int
        Number of consecutive growing trials that stops learning (>= 1).
    weights : tuple of float, optional
        Per-output weights of the score (outputs have different units, e.g. rad and rad/s);
        default all ones.
    """

    patience: int = 2
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "patience", v.integer("guard.patience", self.patience, minimum=1))
        if self.weights is not None:
            if isinstance(self.weights, str | bytes) or not hasattr(self.weights, "__len__"):
                raise ValidationError("guard.weights", self.weights, "a sequence of weights, one per output")
            w = tuple(v.nonnegative(f"guard.weights[{i}]", x) for i, x in enumerate(self.weights))
            if not any(w):
                raise ValidationError("guard.weights", self.weights, "at least one weight > 0")
            object.__setattr__(self, "weights", w)

    def score(self, errors: np.ndarray) -> np.ndarray:
        """RMS of the weighted errors ``e(1..N)``, batch shape.

        Parameters
        ----------
        errors : numpy.ndarray
            A trial's errors ``e(0..N)``, ``B + (N + 1, m)``; ``e(0)`` is left out (no input can change it).

        Returns
        -------
        numpy.ndarray
            The RMS of the weighted ``e(1..N)`` per batch element, ``B``, in the outputs' (weighted) units.
        """
        e = errors[..., 1:, :]
        if self.weights is not None:
            if len(self.weights) != e.shape[-1]:
                raise ValidationError("guard.weights", self.weights, f"{e.shape[-1]} weights (one per output)")
            e = e * np.asarray(self.weights)
        return np.sqrt(np.mean(e * e, axis=(-2, -1)))


# ---------------------------------------------------------------------------------------------
# Feedback of form (18)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FeedbackStep:
    """One step of a feedback: ``u_b(k)`` and the next feedback state ``Z(k+1)``."""

    u_b: np.ndarray
    z: np.ndarray


@dataclass(frozen=True, eq=False)
class FeedbackLinearization:
    """A feedback of form (18) linearised at ``Z = 0, e = 0``.

    ``Z(k+1) = P Z(k) + Q e(k)``, ``u_b(k) = R Z(k) + S e(k)``; shapes ``(nz, nz)``, ``(nz, m)``,
    ``(r, nz)``, ``(r, m)``.
    """

    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    S: np.ndarray


@runtime_checkable
class Feedback(Protocol):
    """A feedback controller of the general form (18) with state ``Z`` (``Z(0) = 0``)."""

    def state_size(self, m: int, r: int) -> int:
        """``nz``, the length of the state ``Z``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        int
            ``nz`` (0 for a static feedback).
        """
        ...

    def step(self, k: int, e: np.ndarray, z: np.ndarray) -> FeedbackStep:
        """``u_b(k)`` from the current error ``e(k)`` (``(..., m)``) and ``Z(k)`` (``(..., nz)``).

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e : numpy.ndarray
            The current error ``e(k) = y_d(k) - y(k)``, ``(..., m)``, in the outputs' units (rad, rad/s for the
            robot).
        z : numpy.ndarray
            The feedback state ``Z(k)``, ``(..., nz)``.

        Returns
        -------
        FeedbackStep
            ``u_b(k)`` (``(..., r)``, in the inputs' units, N m for the robot) and ``Z(k+1)``.
        """
        ...

    def linearization(self, m: int, r: int) -> FeedbackLinearization:
        """The linear part at ``Z = 0, e = 0`` (for the convergence analysis).

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        FeedbackLinearization
            ``P``, ``Q``, ``R``, ``S`` of ``Z(k+1) = P Z + Q e``, ``u_b = R Z + S e`` at ``Z = 0, e = 0``.
        """
        ...


@dataclass(frozen=True, eq=False)
class NoFeedback:
    """No feedback: ``u_b = 0`` (pure ILC)."""

    def state_size(self, m: int, r: int) -> int:
        """No state.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        int
            0.
        """
        return 0

    def inputs(self, m: int) -> int | None:
        """The number of inputs this feedback produces, if it fixes it (it does not).

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).

        Returns
        -------
        None
            Any number of inputs.
        """
        return None

    def step(self, k: int, e: np.ndarray, z: np.ndarray) -> FeedbackStep:
        """Not used: a controller with no feedback knows ``r`` and returns ``u_b = 0`` itself.

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e : numpy.ndarray
            The current error ``e(k) = y_d(k) - y(k)``, ``(..., m)``, in the outputs' units (rad, rad/s for the
            robot).
        z : numpy.ndarray
            The feedback state ``Z(k)``, ``(..., nz)``.

        Raises
        ------
        TypeError
            Always: :class:`CILC` gives ``u_b = 0`` itself.
        """
        raise TypeError("NoFeedback has no output of its own; CILC returns u_b = 0 for it")

    def linearization(self, m: int, r: int) -> FeedbackLinearization:
        """All zero.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        FeedbackLinearization
            Empty ``P``, ``Q``, ``R`` (no state) and ``S = 0`` ``(r, m)``.
        """
        return FeedbackLinearization(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((r, 0)), np.zeros((r, m)))


@dataclass(frozen=True, eq=False)
class LinearFeedback:
    """The paper's linear dynamic feedback (eq. 50): ``Z(k+1) = L3 e(k)``, ``u_b(k) = Z(k) + L2 e(k)``.

    A PD law on the current error (for the robot's outputs ``(gamma, gamma_dot)``) plus a term
    in the previous sample's error. Form (18) with ``p = 0``, ``q = L3``, ``r = I``, ``s = L2``.

    Parameters
    ----------
    L2 : array_like
        ``(r, m)``, or ``(m,)`` for one input. The paper: ``[300, 120]`` (N m/rad, N m s/rad).
    L3 : array_like
        ``(r, m)``, or ``(m,)``. The paper: ``[60, 24]``. Zero for a static feedback.
    """

    L2: Any
    L3: Any

    def __post_init__(self) -> None:
        L2 = _matrix("feedback.L2", self.L2)
        L3 = _matrix("feedback.L3", self.L3)
        if L3.shape != L2.shape:
            raise ValidationError("feedback.L3", L3, f"a matrix of the shape of L2, {L2.shape}")
        object.__setattr__(self, "L2", L2)
        object.__setattr__(self, "L3", L3)

    def state_size(self, m: int, r: int) -> int:
        """``nz = r``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        int
            ``r`` (``Z`` holds ``L3 e(k - 1)``).
        """
        self._check(m, r)
        return r

    def inputs(self, m: int) -> int:
        """``r``, the number of inputs.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).

        Returns
        -------
        int
            ``r``, the rows of ``L2``.
        """
        return self.L2.shape[0]

    def _check(self, m: int, r: int) -> None:
        if self.L2.shape != (r, m):
            raise ValidationError("feedback.L2", self.L2, f"a gain of shape (r, m) = ({r}, {m})")

    def step(self, k: int, e: np.ndarray, z: np.ndarray) -> FeedbackStep:
        """``u_b = Z + L2 e``, ``Z' = L3 e``.

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e : numpy.ndarray
            The current error ``e(k) = y_d(k) - y(k)``, ``(..., m)``, in the outputs' units (rad, rad/s for the
            robot).
        z : numpy.ndarray
            The feedback state ``Z(k)``, ``(..., nz)``.

        Returns
        -------
        FeedbackStep
            ``u_b(k)`` (``(..., r)``, in the inputs' units, N m for the robot) and ``Z(k+1)``.
        """
        return FeedbackStep(u_b=z + e @ self.L2.T, z=e @ self.L3.T)

    def linearization(self, m: int, r: int) -> FeedbackLinearization:
        """Exact: ``P = 0, Q = L3, R = I, S = L2``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        FeedbackLinearization
            ``P``, ``Q``, ``R``, ``S`` of ``Z(k+1) = P Z + Q e``, ``u_b = R Z + S e`` at ``Z = 0, e = 0``.
        """
        self._check(m, r)
        return FeedbackLinearization(np.zeros((r, r)), self.L3.copy(), np.eye(r), self.L2.copy())


@dataclass(frozen=True, eq=False)
class GeneralFeedback:
    """Any feedback of form (18): ``Z(k+1) = p(Z) + q(Z) e``, ``u_b(k) = r(Z) + s(Z) e``.

    Parameters
    ----------
    p : callable
        ``Z (..., nz) -> (..., nz)``.
    q : callable
        ``Z (..., nz) -> (..., nz, m)``.
    r : callable
        ``Z (..., nz) -> (..., r)``.
    s : callable
        ``Z (..., nz) -> (..., r, m)``.
    nz : int
        Length of the state ``Z`` (>= 1).
    """

    p: Callable[[np.ndarray], np.ndarray]
    q: Callable[[np.ndarray], np.ndarray]
    r: Callable[[np.ndarray], np.ndarray]
    s: Callable[[np.ndarray], np.ndarray]
    nz: int

    def __post_init__(self) -> None:
        for name in ("p", "q", "r", "s"):
            if not callable(getattr(self, name)):
                raise ValidationError(f"feedback.{name}", getattr(self, name), "a function of Z")
        object.__setattr__(self, "nz", v.integer("feedback.nz", self.nz, minimum=1))

    def state_size(self, m: int, r: int) -> int:
        """``nz``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        int
            ``nz``.
        """
        return self.nz

    def inputs(self, m: int) -> int:
        """``r`` from ``r(0)``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).

        Returns
        -------
        int
            ``r``, the length of ``r(0)``.
        """
        return int(np.asarray(self.r(np.zeros(self.nz))).shape[-1])

    def step(self, k: int, e: np.ndarray, z: np.ndarray) -> FeedbackStep:
        """Eq. (18).

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e : numpy.ndarray
            The current error ``e(k) = y_d(k) - y(k)``, ``(..., m)``, in the outputs' units (rad, rad/s for the
            robot).
        z : numpy.ndarray
            The feedback state ``Z(k)``, ``(..., nz)``.

        Returns
        -------
        FeedbackStep
            ``u_b(k)`` (``(..., r)``, in the inputs' units, N m for the robot) and ``Z(k+1)``.
        """
        u_b = np.asarray(self.r(z)) + np.einsum("...rm,...m->...r", np.asarray(self.s(z)), e)
        z_next = np.asarray(self.p(z)) + np.einsum("...zm,...m->...z", np.asarray(self.q(z)), e)
        return FeedbackStep(u_b=u_b, z=z_next)

    def linearization(self, m: int, r: int) -> FeedbackLinearization:
        """Central differences of ``p``, ``r`` at ``Z = 0``; ``q(0)``, ``s(0)``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        FeedbackLinearization
            ``P``, ``Q``, ``R``, ``S`` of ``Z(k+1) = P Z + Q e``, ``u_b = R Z + S e`` at ``Z = 0, e = 0``.
        """
        z0 = np.zeros(self.nz)
        h = 1e-6
        eye = np.eye(self.nz)
        P = np.stack([(np.asarray(self.p(z0 + h * eye[j])) - np.asarray(self.p(z0 - h * eye[j]))) / (2 * h)
                      for j in range(self.nz)], axis=-1)  # fmt: skip
        R = np.stack([(np.asarray(self.r(z0 + h * eye[j])) - np.asarray(self.r(z0 - h * eye[j]))) / (2 * h)
                      for j in range(self.nz)], axis=-1)  # fmt: skip
        Q = np.asarray(self.q(z0), dtype=float).reshape(self.nz, m)
        S = np.asarray(self.s(z0), dtype=float).reshape(r, m)
        return FeedbackLinearization(P.reshape(self.nz, self.nz), Q, R.reshape(r, self.nz), S)


@dataclass(frozen=True, eq=False)
class PID:
    """A discrete PID feedback with an actuator limit and anti-windup (conditional integration).

    ``u_b(k) = clip(kp e(k) + I(k) + kd (e(k) - e(k-1)) / dt, -u_max, u_max)``, with the
    integrator ``I(k+1) = I(k) + dt ki e(k)``, frozen in each input where the output is
    saturated and the integration would push it further (anti-windup). ``e(-1) = 0``,
    ``I(0) = 0``. State ``Z = (I, e(k-1))`` (form 18, up to the saturation).

    For the robot, whose outputs are ``(gamma, gamma_dot)``, a PID on ``gamma`` is
    ``kp = [Kp, Kd]``, ``ki = [Ki, 0]``, ``kd = 0``: the derivative is the measured velocity, not
    a difference quotient. :meth:`robot` builds that.

    Parameters
    ----------
    kp, ki, kd : array_like
        Gains ``(r, m)`` (or ``(m,)`` for one input).
    dt : float
        Sample time, s.
    u_max : float or array_like
        Limit of the PID's own output ``u_b`` per input (> 0; inf for none), with anti-windup.
        Inside a :class:`CILC` the input is ``u_f + u_b``: the learned feedforward is not limited
        by it (the torque the cable tensions allow is enforced downstream, by the tension
        distribution and the safety supervisor).
    """

    kp: Any
    ki: Any
    kd: Any
    dt: float
    u_max: Any = math.inf

    def __post_init__(self) -> None:
        kp = _matrix("pid.kp", self.kp)
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "ki", _matrix("pid.ki", self.ki, kp.shape))
        object.__setattr__(self, "kd", _matrix("pid.kd", self.kd, kp.shape))
        object.__setattr__(self, "dt", v.positive("pid.dt", self.dt))
        try:
            umax = np.broadcast_to(np.asarray(self.u_max, dtype=float), (kp.shape[0],)).copy()
        except (TypeError, ValueError):
            raise ValidationError(
                "pid.u_max", self.u_max, f"a limit > 0, a scalar or one per input ({kp.shape[0]})"
            ) from None
        if np.any(np.isnan(umax)) or np.any(umax <= 0):
            raise ValidationError("pid.u_max", self.u_max, "a limit > 0 per input (inf for none)")
        umax.flags.writeable = False
        object.__setattr__(self, "u_max", umax)

    @classmethod
    def robot(cls, Kp: float, Ki: float, Kd: float, dt: float, u_max: float = math.inf) -> PID:
        """PID on ``gamma`` for outputs ``(gamma, gamma_dot)``: ``u = Kp e1 + Ki sum(e1) dt + Kd e2``.

        Parameters
        ----------
        Kp : float
            Proportional gain on ``gamma``, N m/rad.
        Ki : float
            Integral gain on ``gamma``, N m/(rad s).
        Kd : float
            Derivative gain, on the measured ``gamma_dot``, N m s/rad.
        dt : float
            Sample time, s.
        u_max : float
            Limit of ``|u_b|``, N m (> 0; inf for none).

        Returns
        -------
        PID
            ``kp = [[Kp, Kd]]``, ``ki = [[Ki, 0]]``, ``kd = 0``.
        """
        return cls(kp=[[Kp, Kd]], ki=[[Ki, 0.0]], kd=[[0.0, 0.0]], dt=dt, u_max=u_max)

    def state_size(self, m: int, r: int) -> int:
        """``nz = r + m``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        int
            ``nz = r + m`` (the integrator and the last error).
        """
        if self.kp.shape != (r, m):
            raise ValidationError("pid.kp", self.kp, f"a gain of shape (r, m) = ({r}, {m})")
        return r + m

    def inputs(self, m: int) -> int:
        """``r``.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).

        Returns
        -------
        int
            ``r``, the rows of ``kp``.
        """
        return self.kp.shape[0]

    def step(self, k: int, e: np.ndarray, z: np.ndarray) -> FeedbackStep:
        """One PID step with conditional integration.

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e : numpy.ndarray
            The current error ``e(k) = y_d(k) - y(k)``, ``(..., m)``, in the outputs' units (rad, rad/s for the
            robot).
        z : numpy.ndarray
            The feedback state ``Z(k)``, ``(..., nz)``.

        Returns
        -------
        FeedbackStep
            ``u_b(k)`` (``(..., r)``, in the inputs' units, N m for the robot) and ``Z(k+1)``.
        """
        r = self.kp.shape[0]
        integ, e_last = z[..., :r], z[..., r:]
        raw = e @ self.kp.T + integ + (e - e_last) @ self.kd.T / self.dt
        u_b = np.clip(raw, -self.u_max, self.u_max)
        d_int = self.dt * (e @ self.ki.T)
        windup = ((raw > self.u_max) & (d_int > 0)) | ((raw < -self.u_max) & (d_int < 0))
        integ_next = integ + np.where(windup, 0.0, d_int)
        return FeedbackStep(u_b=u_b, z=np.concatenate([integ_next, e], axis=-1))

    def linearization(self, m: int, r: int) -> FeedbackLinearization:
        """The unsaturated PID.

        Parameters
        ----------
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        FeedbackLinearization
            ``P``, ``Q``, ``R``, ``S`` of ``Z(k+1) = P Z + Q e``, ``u_b = R Z + S e`` at ``Z = 0, e = 0``.
        """
        self.state_size(m, r)
        P = np.zeros((r + m, r + m))
        P[:r, :r] = np.eye(r)
        Q = np.vstack([self.dt * self.ki, np.eye(m)])
        R = np.hstack([np.eye(r), -self.kd / self.dt])
        S = self.kp + self.kd / self.dt
        return FeedbackLinearization(P, Q, R, S)


# ---------------------------------------------------------------------------------------------
# Controllers
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TrialState:
    """Run-time state of one trial: the feedback state ``Z(k)``, ``(..., nz)``."""

    z: np.ndarray


@dataclass(frozen=True, eq=False)
class ControlStep:
    """The output of ``controller.step``: ``u(k) = u_f(k) + u_b(k)`` and the next state.

    Unpacks as ``u, u_f, u_b, state = controller.step(...)``.
    """

    u: np.ndarray
    u_f: np.ndarray
    u_b: np.ndarray
    state: TrialState

    def __iter__(self) -> Iterator[Any]:
        return iter((self.u, self.u_f, self.u_b, self.state))


@runtime_checkable
class Controller(Protocol):
    """What every simulator needs of a learning controller (see the module docstring)."""

    def init_memory(self, n_steps: int, m: int, r: int, batch_shape: tuple[int, ...] = ()) -> LearningMemory:
        """A fresh memory.

        Parameters
        ----------
        n_steps : int
            Inputs per trial, ``N`` (the errors have ``N + 1`` samples).
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).
        batch_shape : tuple of int
            Leading batch axes of the memory (``()`` for a single run).
        """
        ...

    def start_trial(self, memory: LearningMemory) -> TrialState:
        """The run-time state at ``k = 0``.

        Parameters
        ----------
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).
        """
        ...

    def step(self, k: int, e_k: Any, memory: LearningMemory, state: TrialState) -> ControlStep:
        """``u(k)`` from the current error ``e(k)``.

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e_k : array_like
            The current error ``e(k)``, ``B + (m,)``, in the outputs' units (rad, rad/s for the robot).
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).
        state : TrialState
            The run-time state at sample ``k`` (the feedback state ``Z(k)``).
        """
        ...

    def learn(self, memory: LearningMemory, errors: Any, u_b: Any) -> LearningMemory:
        """The next trial's memory from this trial's errors ``(N+1, m)`` and feedback ``(N, r)``.

        Parameters
        ----------
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).
        errors : array_like
            This trial's errors ``e_i(0..N) = y_d - y_i``, ``B + (N + 1, m)``.
        u_b : array_like
            This trial's feedback ``u_b,i(0..N-1)``, ``B + (N, r)``.
        """
        ...


def _feedback_or_none(feedback: Any) -> Any:
    if feedback is None:
        return NoFeedback()
    if not isinstance(feedback, Feedback):
        raise ValidationError("feedback", feedback, "a feedback of form (18) (LinearFeedback, PID, ...) or None")
    return feedback


def _gain_pair(name: str, value: Any) -> tuple[float, float]:
    x = v.vector(name, value, 2)
    return (x[0], x[1])


@dataclass(frozen=True)
class CILCGains:
    """The gains of the paper's CILC (section IV, eq. 17 and 50) as plain data; defaults the paper's.

    ``L(k) = (1 - exp(-rate k dt)) L``, ``lam(k) = (1 - exp(-rate k dt)) lam``;
    ``Z(k+1) = L3 e(k)``, ``u_b(k) = Z(k) + L2 e(k)``, ``e = (e_gamma, e_gamma_dot)``.
    Scenario files (``[cilc]``) and prescriptions (``[gains]``) hold these;
    :meth:`CILC.from_gains` builds the controller.

    Parameters
    ----------
    L : tuple of 2 floats
        Learning gain vector ``[l1, l2]``, N m/rad and N m s/rad.
    lam : float
        Weight of the last trial's feedback ``u_b`` in the update (dimensionless).
    L2, L3 : tuple of 2 floats
        Feedback gains of eq. (50): ``u_b(k) = Z(k) + L2 e(k)``, ``Z(k+1) = L3 e(k)``.
    rate : float
        Ramp rate of ``L(k)`` and ``lam(k)`` from zero, 1/s, > 0 (the paper's 0.5).
    """

    L: tuple[float, float] = (100.0, 70.0)
    lam: float = 0.4
    L2: tuple[float, float] = (300.0, 120.0)
    L3: tuple[float, float] = (60.0, 24.0)
    rate: float = 0.5

    def __post_init__(self) -> None:
        for name in ("L", "L2", "L3"):
            object.__setattr__(self, name, _gain_pair(f"cilc.{name}", getattr(self, name)))
        object.__setattr__(self, "lam", v.real("cilc.lam", self.lam))
        object.__setattr__(self, "rate", v.positive("cilc.rate", self.rate))


_PAPER_GAINS = CILCGains()


@dataclass(frozen=True, eq=False)
class CILC:
    """Current-iteration iterative learning control, eq. (17) with a feedback of form (18).

    ``u_i(k) = u_f,i(k) + u_b,i(k)``, ``u_f,i(k) = u_f,i-1(k) + L(k) e_i-1(k+1) + lam(k) u_b,i-1(k)``.

    Parameters
    ----------
    L : array_like or callable
        Learning gain ``L(k)``, ``(r, m)``: a constant, a table ``(N, r, m)``, a :class:`RampGain`
        or a function of ``k``. Convergence condition (19): ``||I - L(k) C B(X, k)|| < 1``
        (see :func:`tractionlab.analyze_convergence`).
    lam : array_like or callable
        Gain ``lam(k)`` on the last trial's feedback, ``(r, r)`` or a scalar (times ``I_r``);
        the same forms as ``L``.
    feedback : Feedback or None
        The current-iteration feedback ``u_b`` (eq. 18); None for pure ILC (``u_b = 0``).
    guard : LearningGuard or None
        Optional learning guard.
    """

    L: Any
    lam: Any = 0.0
    feedback: Any = None
    guard: LearningGuard | None = None

    def __post_init__(self) -> None:
        for name in ("L", "lam"):
            value = getattr(self, name)
            if not (callable(value) or isinstance(value, RampGain)):
                arr = v.finite_array(name, value)
                arr = arr.copy()
                arr.flags.writeable = False
                object.__setattr__(self, name, arr)
        object.__setattr__(self, "feedback", _feedback_or_none(self.feedback))
        if self.guard is not None and not isinstance(self.guard, LearningGuard):
            raise ValidationError("guard", self.guard, "a tractionlab.LearningGuard or None")

    # ---------------------------------------------------------------- constructors
    @classmethod
    def paper(
        cls,
        dt: float = 0.005,
        *,
        L: Any = _PAPER_GAINS.L,
        lam: float = _PAPER_GAINS.lam,
        L2: Any = _PAPER_GAINS.L2,
        L3: Any = _PAPER_GAINS.L3,
        rate: float = _PAPER_GAINS.rate,
        scale: float = 1.0,
        guard: LearningGuard | None = None,
    ) -> CILC:
        """The paper's CILC for the robot (section IV, eq. 49-50) and its variants.

        ``L(k) = scale (1 - exp(-rate k dt)) L``, ``lam(k) = lam (1 - exp(-rate k dt))``,
        ``u_b = Z + L2 e``, ``Z(k+1) = L3 e(k)``. Defaults: ``L = [100, 70]``, ``lam = 0.4``,
        ``L2 = [300, 120]``, ``L3 = [60, 24]``, ``rate = 0.5`` 1/s. Study 2 of the paper is
        ``paper(L=(0, 0), L3=(0, 0))``, ``paper(lam=0, L3=(0, 0))``, ``paper(L3=(0, 0))``;
        study 3 is ``paper(L=(50, 25))`` and ``paper(L=(200, 140))``.

        Parameters
        ----------
        dt : float
            Sample time, s.
        L : tuple of 2 floats
            Learning gain ``[l1, l2]``, N m/rad and N m s/rad.
        lam : float
            Weight of the last trial's feedback (dimensionless).
        L2 : tuple of 2 floats
            Feedback gain on ``e(k)``, N m/rad and N m s/rad.
        L3 : tuple of 2 floats
            Feedback gain on ``e(k - 1)``, N m/rad and N m s/rad.
        rate : float
            Ramp rate of ``L(k)`` and ``lam(k)``, 1/s.
        scale : float
            Factor on ``L`` (dimensionless).
        guard : LearningGuard or None
            Optional learning guard.

        Returns
        -------
        CILC
            The controller.
        """
        L_vec = _matrix("L", L) * v.real("scale", scale)
        return cls(
            L=RampGain(L_vec, rate=rate, dt=dt),
            lam=RampGain(np.array([[v.real("lam", lam)]]), rate=rate, dt=dt),
            feedback=LinearFeedback(L2, L3),
            guard=guard,
        )

    @classmethod
    def from_gains(cls, gains: CILCGains, dt: float, *, guard: LearningGuard | None = None) -> CILC:
        """The paper's CILC (:meth:`paper`) with the gains of a scenario or a prescription.

        Parameters
        ----------
        gains : CILCGains
            The gains (a scenario's ``[cilc]``, a prescription's ``[gains]``).
        dt : float
            Sample time, s.
        guard : LearningGuard or None
            Optional learning guard.

        Returns
        -------
        CILC
            The controller.
        """
        if not isinstance(gains, CILCGains):
            raise ValidationError("gains", gains, "a tractionlab.CILCGains")
        return cls.paper(dt, L=gains.L, lam=gains.lam, L2=gains.L2, L3=gains.L3, rate=gains.rate, guard=guard)

    @classmethod
    def feedback_only(cls, feedback: Any) -> CILC:
        """The feedback alone, no learning (``L = 0``, ``lam = 0``): the first trial, repeated.

        Parameters
        ----------
        feedback : Feedback or None
            The feedback of form (18).

        Returns
        -------
        CILC
            The controller.
        """
        return cls(L=0.0, lam=0.0, feedback=feedback)

    @classmethod
    def p_type(cls, L: Any, guard: LearningGuard | None = None) -> CILC:
        """Arimoto's P-type ILC without feedback: ``u_i(k) = u_i-1(k) + L(k) e_i-1(k+1)``.

        Parameters
        ----------
        L : array_like or callable
            Learning gain ``L(k)``, ``(r, m)`` (the forms of :class:`CILC`).
        guard : LearningGuard or None
            Optional learning guard.

        Returns
        -------
        CILC
            The controller.
        """
        return cls(L=L, lam=0.0, feedback=None, guard=guard)

    # ---------------------------------------------------------------- gains
    def gains(self, n_steps: int, m: int, r: int) -> tuple[np.ndarray, np.ndarray]:
        """The tables ``L (N, r, m)`` and ``lam (N, r, r)``.

        Parameters
        ----------
        n_steps : int
            Inputs per trial, ``N``.
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).

        Returns
        -------
        L : numpy.ndarray
            ``L(0..N-1)``, ``(N, r, m)``.
        lam : numpy.ndarray
            ``lam(0..N-1)``, ``(N, r, r)``.
        """
        if not (callable(self.L) or isinstance(self.L, RampGain)) and np.ndim(self.L) == 0 and float(self.L) == 0.0:
            L = np.zeros((n_steps, r, m))  # a scalar 0 means no learning whatever the shape
        else:
            L = gain_table("L", self.L, n_steps, (r, m))
        lam = gain_table("lam", self.lam, n_steps, (r, r))
        return L, lam

    # ---------------------------------------------------------------- the interface
    def init_memory(self, n_steps: int, m: int, r: int, batch_shape: tuple[int, ...] = ()) -> LearningMemory:
        """A fresh :class:`LearningMemory` (``u_f = 0``, trial 0).

        Parameters
        ----------
        n_steps : int
            Inputs per trial, ``N`` (the errors have ``N + 1`` samples).
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).
        batch_shape : tuple of int
            Leading batch axes of the memory (``()`` for a single run).

        Returns
        -------
        LearningMemory
            Fresh, for these sizes.
        """
        self._check_sizes(m, r)
        return LearningMemory.zeros(n_steps, m, r, batch_shape)

    def _check_sizes(self, m: int, r: int) -> None:
        fb_r = self.feedback.inputs(m) if hasattr(self.feedback, "inputs") else None
        if fb_r is not None and fb_r != r:
            raise ValidationError("feedback", self.feedback, f"a feedback with r = {r} inputs (it has {fb_r})")
        if not isinstance(self.feedback, NoFeedback):
            self.feedback.state_size(m, r)

    def start_trial(self, memory: LearningMemory) -> TrialState:
        """``Z(0) = 0`` for every batch element.

        Parameters
        ----------
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).

        Returns
        -------
        TrialState
            ``Z(0) = 0``, ``B + (nz,)``.
        """
        r = memory.u_f.shape[-1]
        m = memory.e_prev.shape[-1]
        nz = self.feedback.state_size(m, r)
        return TrialState(z=np.zeros((*memory.batch_shape, nz)))

    def step(self, k: int, e_k: Any, memory: LearningMemory, state: TrialState) -> ControlStep:
        """``u(k) = u_f(k) + u_b(k)`` with ``u_b`` from the current error ``e_k`` (eq. 17-18).

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e_k : array_like
            The current error ``e(k)``, ``B + (m,)``, in the outputs' units (rad, rad/s for the robot).
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).
        state : TrialState
            The run-time state at sample ``k`` (the feedback state ``Z(k)``).

        Returns
        -------
        ControlStep
            ``u(k) = u_f(k) + u_b(k)``, its two parts (``B + (r,)``, N m for the robot) and the state at ``k +
            1``.
        """
        e_k = np.asarray(e_k, dtype=float)
        u_f = memory.u_f[..., k, :]
        if isinstance(self.feedback, NoFeedback):
            u_b = np.zeros(np.broadcast_shapes(u_f.shape, (*e_k.shape[:-1], u_f.shape[-1])))
            return ControlStep(u=u_f + u_b, u_f=u_f, u_b=u_b, state=state)
        fb = self.feedback.step(k, e_k, state.z)
        return ControlStep(u=u_f + fb.u_b, u_f=u_f, u_b=fb.u_b, state=TrialState(z=fb.z))

    def learn(self, memory: LearningMemory, errors: Any, u_b: Any) -> LearningMemory:
        """Eq. (17): the next trial's feedforward from this trial's ``errors`` and ``u_b``.

        Parameters
        ----------
        memory : LearningMemory
            The memory the trial was run with (its ``u_f`` was applied).
        errors : array_like
            ``e_i(0..N) = y_d - y_i``, ``B + (N + 1, m)``.
        u_b : array_like
            ``u_b,i(0..N-1)``, ``B + (N, r)``.

        Returns
        -------
        LearningMemory
            ``u_f,i+1``, with ``e_prev = errors``, ``u_b_prev = u_b``, ``trial + 1``; if a guard
            is set and fires, learning stops and ``u_f`` falls back to the best so far.
        """
        n, r = memory.u_f.shape[-2:]
        errors = v.finite_array("errors", errors)
        u_b = v.finite_array("u_b", u_b)
        if errors.shape[:-2] != memory.batch_shape or errors.shape[-2] != n + 1:
            raise ValidationError("errors", errors, f"errors of shape {(*memory.batch_shape, n + 1, 'm')}")
        m = errors.shape[-1]
        if u_b.shape != memory.u_f.shape:
            raise ValidationError("u_b", u_b, f"feedback of shape {memory.u_f.shape}")
        L, lam = self.gains(n, m, r)
        u_next = (
            memory.u_f + np.einsum("krm,...km->...kr", L, errors[..., 1:, :]) + np.einsum("krs,...ks->...kr", lam, u_b)
        )
        return _next_memory(self.guard, memory, errors, u_b, u_next)


def _next_memory(
    guard: LearningGuard | None, memory: LearningMemory, errors: np.ndarray, u_b: np.ndarray, u_next: np.ndarray
) -> LearningMemory:
    """Apply the learning guard (if any) and build the next memory."""
    if guard is None:
        return LearningMemory(u_f=u_next, e_prev=errors, u_b_prev=u_b, trial=memory.trial + 1)
    score = guard.score(errors)
    better = score < memory.best_score
    best_score = np.where(better, score, memory.best_score)
    best_u_f = np.where(better[..., None, None], memory.u_f, memory.best_u_f)
    grew = score > memory.last_score
    growth = np.where(grew, memory.growth + 1, 0)
    stopped = memory.stopped | (growth >= guard.patience)
    u_f = np.where(stopped[..., None, None], best_u_f, u_next)
    return LearningMemory(
        u_f=u_f,
        e_prev=errors,
        u_b_prev=u_b,
        trial=memory.trial + 1,
        best_u_f=best_u_f,
        best_score=best_score,
        last_score=score,
        growth=growth,
        stopped=stopped,
    )


def _weights(Q: Any, R: Any, m: int, r: int) -> tuple[np.ndarray, np.ndarray]:
    """The error weight ``(m, m)`` (PSD; default ``I_m``) and the input-change weight ``(r, r)`` (PD)."""
    Qa = v.finite_array("Q", np.ones(m) if Q is None else Q)
    Qw = Qa * np.eye(m) if Qa.ndim == 0 else (np.diag(Qa) if Qa.ndim == 1 else Qa)
    if Qw.shape != (m, m):
        raise ValidationError("Q", Q, f"{m} weights (one per output), a scalar or an ({m}, {m}) matrix")
    Rw = v.finite_array("R", R)
    Rw = Rw * np.eye(r) if Rw.ndim == 0 else (np.diag(Rw) if Rw.ndim == 1 else Rw)
    if Rw.shape != (r, r) or np.any(np.linalg.eigvalsh(0.5 * (Rw + Rw.T)) <= 0):
        raise ValidationError("R", R, f"a positive definite ({r}, {r}) weight (or a scalar > 0)")
    if np.any(np.linalg.eigvalsh(0.5 * (Qw + Qw.T)) < 0):
        raise ValidationError("Q", Q, "a positive semi-definite weight")
    return Qw, Rw


def _closed_loop(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, fl: FeedbackLinearization
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The linearised closed loop ``xi = (dX, Z)``: ``A_cl (N, n, n)``, ``B_cl (N, n, r)``, ``C_cl (m, n)``."""
    N, p, r = B.shape
    m, nz = C.shape[0], fl.P.shape[0]
    n = p + nz
    A_cl = np.zeros((N, n, n))
    A_cl[:, :p, :p] = A - np.einsum("kpr,rm,mq->kpq", B, fl.S, C)
    A_cl[:, :p, p:] = np.einsum("kpr,rz->kpz", B, fl.R)
    A_cl[:, p:, :p] = -fl.Q @ C
    A_cl[:, p:, p:] = fl.P
    B_cl = np.zeros((N, n, r))
    B_cl[:, :p, :] = B
    return A_cl, B_cl, np.hstack([C, np.zeros((m, nz))])


def _lq_tracking_gains(
    A_cl: np.ndarray, B_cl: np.ndarray, CtQC: np.ndarray, Rw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The backward Riccati recursion of the LQ tracking problem: ``K_x``, ``K_g``, ``A_s``."""
    N, n, r = B_cl.shape
    K_x = np.empty((N, r, n))
    K_g = np.empty((N, r, n))
    A_s = np.empty((N, n, n))
    P = np.zeros((n, n))
    for k in range(N - 1, -1, -1):
        M = CtQC + P
        Ak, Bk = A_cl[k], B_cl[k]
        G = np.linalg.inv(Rw + Bk.T @ M @ Bk)
        K_g[k] = G @ Bk.T
        K_x[k] = K_g[k] @ M @ Ak
        A_s[k] = Ak - Bk @ K_x[k]
        P = Ak.T @ M @ A_s[k]
        P = 0.5 * (P + P.T)
    return K_x, K_g, A_s


@dataclass(frozen=True, eq=False)
class NormOptimalILC:
    """Norm-optimal ILC (Amann, Owens & Rogers 1996) on the lifted closed-loop model.

    Between trials, the feedforward change minimises the predicted next-trial error plus an
    input-change penalty on the *model* linearised along the reference, with the feedback
    ``u_b`` (eq. 18, linearised) in the loop::

        du = argmin  sum_k ||e_i(k+1) + (R_e du)(k+1)||_Q^2 + ||du(k)||_R^2
           = -(R_e^T Q R_e + R)^-1 R_e^T Q e_i,        u_f,i+1 = u_f,i + du,

    with ``R_e = -(I + G K)^-1 G`` the lifted closed-loop response of ``e(1..N)`` to ``u_f``.
    The lifted matrices would be ``N m x N r`` (12000 x 6000 for the robot); instead the
    minimisation is solved exactly as a finite-horizon LQ tracking problem of the closed-loop
    state ``xi = (dX, Z)`` (a backward Riccati recursion for the gains, done once at
    construction, then per trial one backward pass for the error-driven term and one forward
    pass): ``O(N (p + nz)^3)``. The current-iteration feedback runs as in :class:`CILC`.

    Build it with :meth:`from_model`. Attributes are the recursion's precomputed arrays.

    Attributes
    ----------
    feedback : Feedback
        The current-iteration feedback (``NoFeedback`` for none).
    A_cl : numpy.ndarray
        Closed-loop model ``xi(k+1) = A_cl(k) xi(k) + B_cl(k) du(k)``, ``(N, n, n)``.
    B_cl : numpy.ndarray
        ``(N, n, r)``.
    C_cl : numpy.ndarray
        ``(m, n)``: the change of ``y`` is ``C_cl xi`` (the error changes by ``-C_cl xi``).
    K_x, K_g, A_s : numpy.ndarray
        Gains of the solution: ``du(k) = K_g(k) g(k) - K_x(k) xi(k)``, ``s(k) = g(k) A_s(k)``.
    CtQ : numpy.ndarray
        ``C_cl^T Q``, ``(n, m)``.
    guard : LearningGuard or None
        Optional learning guard.
    """

    feedback: Any
    A_cl: np.ndarray
    B_cl: np.ndarray
    C_cl: np.ndarray
    K_x: np.ndarray
    K_g: np.ndarray
    A_s: np.ndarray
    CtQ: np.ndarray
    guard: LearningGuard | None = None

    @classmethod
    def from_model(
        cls,
        model: Any,
        reference: Any,
        feedback: Any = None,
        *,
        Q: Any = None,
        R: Any = 1e-6,
        guard: LearningGuard | None = None,
        X_d: Any = None,
        u_d: Any = None,
    ) -> NormOptimalILC:
        """Build the norm-optimal ILC of ``model`` (a DiscreteSystem) along ``reference``.

        Parameters
        ----------
        model : DiscreteSystem
            The controller's model (linearised along the reference; may differ from the plant).
        reference : Reference
            ``y_d (N + 1, m)``.
        feedback : Feedback or None
            Current-iteration feedback, also part of the model's closed loop.
        Q : array_like, optional
            Error weight ``(m, m)`` or ``(m,)`` (diagonal); default ``I_m``.
        R : array_like
            Input-change weight ``(r, r)``, ``(r,)`` or a scalar (> 0). Smaller is faster and
            less robust; for the robot (N m against rad) ``1e-6`` is a fair default.
        guard : LearningGuard or None
            Optional learning guard.
        X_d, u_d : array_like, optional
            The linearisation trajectory (see :func:`tractionlab.model.systems.linearize`).

        Returns
        -------
        NormOptimalILC
            The controller, its recursion's arrays read-only.
        """
        from tractionlab.model.systems import linearize

        lin = linearize(model, reference, X_d=X_d, u_d=u_d)
        fb = _feedback_or_none(feedback)
        r = lin.B.shape[2]
        m = lin.C.shape[0]
        Qw, Rw = _weights(Q, R, m, r)
        A_cl, B_cl, C_cl = _closed_loop(lin.A, lin.B, lin.C, fb.linearization(m, r))
        CtQ = C_cl.T @ Qw
        K_x, K_g, A_s = _lq_tracking_gains(A_cl, B_cl, CtQ @ C_cl, Rw)
        out = cls(feedback=fb, A_cl=A_cl, B_cl=B_cl, C_cl=C_cl, K_x=K_x, K_g=K_g, A_s=A_s, CtQ=CtQ, guard=guard)
        for name in ("A_cl", "B_cl", "C_cl", "K_x", "K_g", "A_s", "CtQ"):
            getattr(out, name).flags.writeable = False
        return out

    @property
    def n_steps(self) -> int:
        """``N`` the controller was built for."""
        return self.A_cl.shape[0]

    def _cilc(self) -> CILC:
        return CILC(L=0.0, lam=0.0, feedback=self.feedback)

    def init_memory(self, n_steps: int, m: int, r: int, batch_shape: tuple[int, ...] = ()) -> LearningMemory:
        """A fresh memory (``n_steps`` must be the model's ``N``).

        Parameters
        ----------
        n_steps : int
            Inputs per trial, ``N`` (the errors have ``N + 1`` samples).
        m : int
            Outputs per sample (the length of the error ``e``).
        r : int
            Inputs per sample (the length of ``u_b``).
        batch_shape : tuple of int
            Leading batch axes of the memory (``()`` for a single run).

        Returns
        -------
        LearningMemory
            Fresh, for these sizes.
        """
        if n_steps != self.n_steps or m != self.C_cl.shape[0] or r != self.B_cl.shape[2]:
            raise ValidationError(
                "n_steps", (n_steps, m, r), f"(N, m, r) = {(self.n_steps, self.C_cl.shape[0], self.B_cl.shape[2])}"
            )
        return self._cilc().init_memory(n_steps, m, r, batch_shape)

    def start_trial(self, memory: LearningMemory) -> TrialState:
        """``Z(0) = 0``.

        Parameters
        ----------
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).

        Returns
        -------
        TrialState
            ``Z(0) = 0``.
        """
        return self._cilc().start_trial(memory)

    def step(self, k: int, e_k: Any, memory: LearningMemory, state: TrialState) -> ControlStep:
        """``u = u_f + u_b`` as in :class:`CILC`.

        Parameters
        ----------
        k : int
            Sample index in the trial, ``0 .. N - 1``.
        e_k : array_like
            The current error ``e(k)``, ``B + (m,)``, in the outputs' units (rad, rad/s for the robot).
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).
        state : TrialState
            The run-time state at sample ``k`` (the feedback state ``Z(k)``).

        Returns
        -------
        ControlStep
            ``u(k) = u_f(k) + u_b(k)``, its two parts (``B + (r,)``, N m for the robot) and the state at ``k +
            1``.
        """
        return self._cilc().step(k, e_k, memory, state)

    def update(self, errors: Any) -> np.ndarray:
        """The optimal feedforward change ``du`` for the trial errors ``errors`` (``B + (N + 1, m)``).

        Parameters
        ----------
        errors : array_like
            The trial's errors ``e_i(0..N)``, ``B + (N + 1, m)``.

        Returns
        -------
        numpy.ndarray
            ``du(0..N-1)``, ``B + (N, r)``, in the inputs' units (N m for the robot).
        """
        e = v.finite_array("errors", errors)
        N = self.n_steps
        if e.ndim < 2 or e.shape[-2] != N + 1:
            raise ValidationError("errors", e, f"errors of shape (..., {N + 1}, m)")
        batch = e.shape[:-2]
        n = self.A_cl.shape[1]
        g = np.empty((*batch, N, n))
        s = np.zeros((*batch, n))
        for k in range(N - 1, -1, -1):
            gk = e[..., k + 1, :] @ self.CtQ.T + s
            g[..., k, :] = gk
            s = gk @ self.A_s[k]
        xi = np.zeros((*batch, n))
        du = np.empty((*batch, N, self.B_cl.shape[2]))
        for k in range(N):
            d = g[..., k, :] @ self.K_g[k].T - xi @ self.K_x[k].T
            du[..., k, :] = d
            xi = xi @ self.A_cl[k].T + d @ self.B_cl[k].T
        return du

    def learn(self, memory: LearningMemory, errors: Any, u_b: Any) -> LearningMemory:
        """``u_f,i+1 = u_f,i + du`` (the lifted norm-optimal update), with the guard if set.

        Parameters
        ----------
        memory : LearningMemory
            The learning memory of this trial (its ``u_f`` is applied).
        errors : array_like
            This trial's errors ``e_i(0..N) = y_d - y_i``, ``B + (N + 1, m)``.
        u_b : array_like
            This trial's feedback ``u_b,i(0..N-1)``, ``B + (N, r)``.

        Returns
        -------
        LearningMemory
            ``u_f,i+1``, with the errors and feedback kept and ``trial + 1``; if a guard fires, ``u_f`` falls
            back to the best so far.
        """
        errors = v.finite_array("errors", errors)
        u_b = v.finite_array("u_b", u_b)
        if u_b.shape != memory.u_f.shape:
            raise ValidationError("u_b", u_b, f"feedback of shape {memory.u_f.shape}")
        u_next = memory.u_f + self.update(errors)
        return _next_memory(self.guard, memory, errors, u_b, u_next)


# ---------------------------------------------------------------------------------------------
# Learning variants: a learning law wrapped around a controller
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class QFilteredLearning:
    """A learning controller whose feedforward is low-pass filtered after every update (a Q-filter).

    ``u_f,i+1 = Q(u_f,i + L e_i + lam u_b,i)`` with ``Q`` a zero-phase (forward-backward)
    Butterworth low-pass of ``order`` and cut-off ``cutoff`` (Hz) along the trial: the learning
    stops amplifying what the model does not describe above the cut-off (Bristow, Tharayil &
    Alleyne 2006, "A survey of iterative learning control", section on robustness), at the price
    of not learning it. A feedforward the guard has frozen is not filtered again.

    Parameters
    ----------
    controller : Controller
        The learning controller wrapped (the robustness study wraps its :class:`CILC`).
    cutoff : float
        Hz, below the Nyquist frequency ``1 / (2 dt)``.
    dt : float
        Sample time, s.
    order : int
        Of the Butterworth filter (1-8).
    """

    controller: Controller
    cutoff: float
    dt: float
    order: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "dt", v.positive("q_filter.dt", self.dt))
        cutoff = v.positive("q_filter.cutoff", self.cutoff)
        if cutoff >= 0.5 / self.dt:
            raise ValidationError("q_filter.cutoff", cutoff, f"below the Nyquist frequency {0.5 / self.dt} Hz")
        object.__setattr__(self, "cutoff", cutoff)
        object.__setattr__(self, "order", toml.whole(1, 8)("q_filter.order", self.order))

    def init_memory(self, n_steps: int, m: int, r: int, batch_shape: tuple[int, ...] = ()) -> LearningMemory:
        """The wrapped controller's fresh memory."""
        return self.controller.init_memory(n_steps, m, r, batch_shape)

    def start_trial(self, memory: LearningMemory) -> TrialState:
        """The wrapped controller's."""
        return self.controller.start_trial(memory)

    def step(self, k: int, e_k: Any, memory: LearningMemory, state: TrialState) -> Any:
        """The wrapped controller's ``u = u_f + u_b``."""
        return self.controller.step(k, e_k, memory, state)

    def learn(self, memory: LearningMemory, errors: Any, u_b: Any) -> LearningMemory:
        """The wrapped update, then ``Q`` on the new feedforward."""
        from scipy.signal import butter, filtfilt

        new = self.controller.learn(memory, errors, u_b)
        b, a = butter(self.order, 2.0 * self.cutoff * self.dt)
        u_f = filtfilt(b, a, new.u_f, axis=-2)
        return replace(new, u_f=np.where(new.stopped[..., None, None], new.u_f, u_f))


@dataclass(frozen=True, eq=False)
class LearningLead:
    """Eq. (17) on the error advanced by the loop's known delay of ``lead`` samples.

    With a transport delay of ``d`` samples, ``u(k)`` first shows in the measured error at
    ``k + 1 + d``, so eq. (17)'s ``e(k + 1)`` sees nothing of it (the first Markov parameter
    ``C B`` of the delayed loop is zero and eq. (19)'s ``rho`` is 1). The lead learns from
    ``e(k + 1 + d)`` and ``u_b(k + d)`` instead (the last ``d`` samples repeat the trial's end);
    the device knows ``d`` (its bus and drive cycles). The memory keeps the advanced errors.

    Parameters
    ----------
    controller : Controller
        The learning controller wrapped (the robustness study wraps its :class:`CILC`).
    lead : int
        Samples (>= 0).
    """

    controller: Controller
    lead: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "lead", toml.whole(0, 1000)("lead", self.lead))

    def init_memory(self, n_steps: int, m: int, r: int, batch_shape: tuple[int, ...] = ()) -> LearningMemory:
        """The wrapped controller's fresh memory."""
        return self.controller.init_memory(n_steps, m, r, batch_shape)

    def start_trial(self, memory: LearningMemory) -> TrialState:
        """The wrapped controller's."""
        return self.controller.start_trial(memory)

    def step(self, k: int, e_k: Any, memory: LearningMemory, state: TrialState) -> Any:
        """The wrapped controller's ``u = u_f + u_b``."""
        return self.controller.step(k, e_k, memory, state)

    def learn(self, memory: LearningMemory, errors: Any, u_b: Any) -> LearningMemory:
        """The wrapped update on ``e(k + d)`` and ``u_b(k + d)``."""
        d = self.lead
        e, ub = np.asarray(errors, dtype=float), np.asarray(u_b, dtype=float)
        if d:
            e = np.concatenate([e[..., d:, :], np.repeat(e[..., -1:, :], d, axis=-2)], axis=-2)
            ub = np.concatenate([ub[..., d:, :], np.repeat(ub[..., -1:, :], d, axis=-2)], axis=-2)
        return self.controller.learn(memory, e, ub)
