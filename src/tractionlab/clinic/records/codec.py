"""How arrays and learning memories are stored: compressed bytes, no pickles.

An array is numpy's ``.npy`` bytes (dtype and shape kept) compressed with zlib; a learning
memory is an ``.npz`` (compressed) of its arrays with a format number.
"""

from __future__ import annotations

import io
import zlib
from typing import Any

import numpy as np

from tractionlab.control.ilc import LearningMemory
from tractionlab.core.validation import ValidationError

__all__ = ["array_from_bytes", "array_to_bytes", "memory_from_bytes", "memory_to_bytes"]

_MEMORY_FORMAT = 1


def array_to_bytes(array: np.ndarray) -> bytes:
    """An array as zlib-compressed ``.npy`` bytes (dtype and shape kept; no pickles).

    Parameters
    ----------
    array : numpy.ndarray
        Any array of numbers, booleans or fixed-width strings (no objects).

    Returns
    -------
    bytes
        The compressed ``.npy`` bytes.
    """
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return zlib.compress(buf.getvalue(), 6)


def array_from_bytes(data: bytes) -> np.ndarray:
    """The array of :func:`array_to_bytes`.

    Parameters
    ----------
    data : bytes
        Bytes of :func:`array_to_bytes`.

    Returns
    -------
    numpy.ndarray
        The array, its dtype and shape as saved.
    """
    return np.load(io.BytesIO(zlib.decompress(data)), allow_pickle=False)


_MEMORY_ARRAYS = ("u_f", "e_prev", "u_b_prev", "best_u_f", "best_score", "last_score", "growth", "stopped")


def memory_to_bytes(memory: LearningMemory) -> bytes:
    """A learning memory as compressed ``.npz`` bytes (every field, and the format number).

    Parameters
    ----------
    memory : LearningMemory
        The memory.

    Returns
    -------
    bytes
        The compressed ``.npz`` bytes.
    """
    arrays: dict[str, Any] = {name: np.asarray(getattr(memory, name)) for name in _MEMORY_ARRAYS}
    buf = io.BytesIO()
    np.savez_compressed(buf, format=np.array(_MEMORY_FORMAT), trial=np.array(memory.trial), **arrays)
    return buf.getvalue()


def memory_from_bytes(data: bytes) -> LearningMemory:
    """The memory of :func:`memory_to_bytes` (validated again by LearningMemory).

    Parameters
    ----------
    data : bytes
        Bytes of :func:`memory_to_bytes`.

    Returns
    -------
    LearningMemory
        The memory.
    """
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if int(z["format"]) != _MEMORY_FORMAT:
            raise ValidationError("feedforward.memory", int(z["format"]), f"a stored memory of format {_MEMORY_FORMAT}")
        return LearningMemory(
            u_f=z["u_f"], e_prev=z["e_prev"], u_b_prev=z["u_b_prev"], trial=int(z["trial"]), best_u_f=z["best_u_f"],
            best_score=z["best_score"], last_score=z["last_score"], growth=z["growth"], stopped=z["stopped"],
        )  # fmt: skip
