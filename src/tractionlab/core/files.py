"""Reading and writing files: TOML in, and every write atomic.

Every file tractionlab writes goes through :func:`atomic_open`: a temporary file in the same
folder, flushed to disk, then renamed over the target. A crash or a full disk never leaves half
a file, and an existing file survives a failed write. The new file gets the permissions an
ordinary ``open`` would give it (``0o666`` less the umask), not ``mkstemp``'s ``0o600``.
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
import tomli_w

from tractionlab.core.validation import ValidationError

__all__ = ["atomic_open", "read_toml", "write_npz_atomic", "write_text_atomic", "write_toml_atomic"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open ``path`` for writing so that it appears whole or not at all (see the module docstring)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write a UTF-8 text file atomically."""
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return Path(path)


def write_toml_atomic(path: str | os.PathLike[str], data: dict[str, Any]) -> Path:
    """Write a TOML file atomically."""
    with atomic_open(path, "wb") as fh:
        tomli_w.dump(data, fh)
    return Path(path)


def write_npz_atomic(path: str | os.PathLike[str], arrays: dict[str, np.ndarray], *, compressed: bool = True) -> Path:
    """Write arrays to an ``.npz`` file atomically."""
    with atomic_open(path, "wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **arrays)
    return Path(path)


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file raises :class:`ValidationError` naming it."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ValidationError("file", str(p), "an existing TOML file") from None
    except IsADirectoryError:
        raise ValidationError("file", str(p), "a TOML file, not a folder") from None
    except tomllib.TOMLDecodeError as err:
        raise ValidationError("file", str(p), f"valid TOML ({err})") from None
    except UnicodeDecodeError:
        raise ValidationError("file", str(p), "a UTF-8 text TOML file") from None
