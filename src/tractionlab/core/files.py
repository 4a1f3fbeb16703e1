"""Reading and writing files: every input checked and bounded, every write atomic.

Inputs (:func:`open_input`, :func:`read_input`, :func:`read_toml`): a file a user names is opened
without following it into a device or a pipe (``O_NONBLOCK``, then ``fstat``): anything but a
regular file (a folder, ``/dev/zero``, a named pipe, a socket) is refused, and so is a file larger
than the reader's limit, a path through a regular file, a symbolic-link loop or a file that
cannot be read (``/proc/self/mem``). Each refusal is one :class:`ValidationError` naming the file.

Outputs: every file tractionlab writes goes through :func:`atomic_open`: a temporary file in the
same folder, flushed to disk, then renamed over the target. A crash or a full disk never leaves
half a file, and an existing file survives a failed write. The new file gets the permissions an
ordinary ``open`` would give it (``0o666`` less the umask), not ``mkstemp``'s ``0o600``.
:func:`check_output_folder` and :func:`check_output_file` say before any work whether an output
can be written there (without creating anything).
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, BinaryIO

import numpy as np
import tomli_w

from tractionlab.core.toml import check_integers
from tractionlab.core.validation import ValidationError

__all__ = [
    "MAX_TEXT_BYTES",
    "atomic_open",
    "check_output_file",
    "check_output_folder",
    "open_input",
    "read_input",
    "read_toml",
    "write_npz_atomic",
    "write_text_atomic",
    "write_toml_atomic",
]

#: Largest text input (a TOML or CSV file), bytes: 16 MiB, far above any real one.
MAX_TEXT_BYTES = 16 * 2**20


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open ``path`` for writing so that it appears whole or not at all (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The file (its folder is created if missing).
    mode : str
        A writing mode of :func:`open` (``"wb"``, ``"w"``).
    **kwargs : Any
        Passed to :func:`os.fdopen` (e.g. ``encoding``).

    Yields
    ------
    IO
        The temporary file's handle; on a normal exit it is flushed, synced and renamed to
        ``path``, on an exception removed.
    """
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
    """Write a UTF-8 text file atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The file (its folder is created if missing).
    text : str
        The text, written as UTF-8.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return Path(path)


def write_toml_atomic(path: str | os.PathLike[str], data: dict[str, Any]) -> Path:
    """Write a TOML file atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The file (its folder is created if missing).
    data : dict
        The document (tables as dicts).

    Returns
    -------
    pathlib.Path
        The file written.
    """
    with atomic_open(path, "wb") as fh:
        tomli_w.dump(data, fh)
    return Path(path)


def write_npz_atomic(path: str | os.PathLike[str], arrays: dict[str, np.ndarray], *, compressed: bool = True) -> Path:
    """Write arrays to an ``.npz`` file atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The file (its folder is created if missing).
    arrays : dict of str to numpy.ndarray
        The arrays, by name.
    compressed : bool
        Compress (:func:`numpy.savez_compressed`) or not.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    with atomic_open(path, "wb") as fh:
        save: Callable[..., None] = np.savez_compressed if compressed else np.savez
        save(fh, **arrays)
    return Path(path)


# ---------------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------------
def _open_error(field: str, path: str, err: OSError, what: str = "file") -> ValidationError:
    """The ValidationError for a file that cannot be opened or read, by the cause."""
    reasons = {
        errno.ENOENT: f"an existing {what}",
        errno.ENOTDIR: "a path whose parents are folders (a part of it is a file)",
        errno.ELOOP: "a path without a loop of symbolic links",
        errno.EISDIR: f"a {what}, not a folder",
        errno.EACCES: f"a readable {what} (permission denied)",
        errno.EPERM: f"a readable {what} (permission denied)",
        errno.ENAMETOOLONG: "a path of a sensible length",
    }
    expected = reasons.get(err.errno or 0, f"a readable {what} ({err.strerror or type(err).__name__})")
    return ValidationError(field, path, expected)


@contextmanager
def open_input(
    path: str | os.PathLike[str], *, limit: int, field: str = "file", what: str = "file"
) -> Iterator[BinaryIO]:
    """Open an input file for reading: a regular file of at most ``limit`` bytes, or a ValidationError.

    The file is opened non-blocking (a named pipe cannot hang the open) and checked on the open
    descriptor (no race between the check and the read). ``what`` names the kind of file in
    messages (``"TOML file"``).

    Parameters
    ----------
    path : str or os.PathLike
        The input file.
    limit : int
        The most bytes accepted.
    field : str
        The field named in a :class:`ValidationError` (``"file"``, ``"--out"``).
    what : str
        The kind of file in messages (``"TOML file"``).

    Yields
    ------
    BinaryIO
        The file, open for reading in binary mode (closed on exit).
    """
    name = os.fspath(path)
    if name == "" or "\x00" in name:
        raise ValidationError(field, name, f"the name of a {what}")
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(name, flags)
    except OSError as err:
        raise _open_error(field, name, err, what) from None
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise ValidationError(field, name, f"a {what}, not a folder")
        if not stat.S_ISREG(info.st_mode):
            raise ValidationError(field, name, f"a regular {what} (not a device, a named pipe or a socket)")
        if info.st_size > limit:
            raise ValidationError(field, name, f"a {what} of at most {limit} bytes (it has {info.st_size})")
        os.set_blocking(fd, True)
        fh = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with fh:
        yield fh


def read_input(
    path: str | os.PathLike[str], *, limit: int = MAX_TEXT_BYTES, field: str = "file", what: str = "file"
) -> bytes:
    """The bytes of an input file (see :func:`open_input`), at most ``limit`` of them.

    Parameters
    ----------
    path : str or os.PathLike
        The input file.
    limit : int
        The most bytes accepted.
    field : str
        The field named in a :class:`ValidationError` (``"file"``, ``"--out"``).
    what : str
        The kind of file in messages (``"TOML file"``).

    Returns
    -------
    bytes
        The file's content.
    """
    name = os.fspath(path)
    try:
        with open_input(name, limit=limit, field=field, what=what) as fh:
            data = fh.read(limit + 1)  # files of /proc report a size of 0: the read is bounded too
    except OSError as err:
        raise _open_error(field, name, err, what) from None
    if len(data) > limit:
        raise ValidationError(field, name, f"a {what} of at most {limit} bytes")
    return data


def read_toml(path: str | os.PathLike[str], *, field: str = "file") -> dict[str, Any]:
    """Read a TOML file (see :func:`read_input`); a bad file raises one :class:`ValidationError` naming it.

    Integers outside the 64-bit range of TOML are refused, naming their key.

    Parameters
    ----------
    path : str or os.PathLike
        The TOML file.
    field : str
        The field named in a :class:`ValidationError` (``"file"``, ``"--out"``).

    Returns
    -------
    dict
        The document.
    """
    name = os.fspath(path)
    data = read_input(name, field=field, what="TOML file")
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ValidationError(field, name, "a UTF-8 text TOML file") from None
    except ValueError as err:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ValidationError(field, name, f"valid TOML ({err})") from None
    except RecursionError:
        raise ValidationError(field, name, "valid TOML nested at most a few hundred levels deep") from None
    check_integers(doc)
    return doc


# ---------------------------------------------------------------------------------------------
# Outputs, checked before any work
# ---------------------------------------------------------------------------------------------
def _existing_ancestor(field: str, p: Path, shown: Path) -> Path:
    """The nearest existing folder at or above ``p`` (whose parents must all be folders).

    ``shown`` is the output named in messages: ``p`` itself (a folder) or a file in ``p``.
    """
    for candidate in (p, *p.parents):
        try:
            info = os.stat(candidate)
        except FileNotFoundError:
            continue
        except OSError as err:
            raise _open_error(field, str(shown), err) from None
        if not stat.S_ISDIR(info.st_mode):
            if candidate == shown:
                raise ValidationError(field, str(shown), "a folder (it is a file; choose another name)")
            raise ValidationError(field, str(shown), f"a path whose parents are folders ({candidate} is a file)")
        return candidate
    return Path(".")  # pragma: no cover - a relative path always has "." above it


def _probe_writable(field: str, folder: Path, shown: Path) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tractionlab-probe.", dir=folder)
    except OSError as err:
        raise ValidationError(field, str(shown), f"a writable place ({err.strerror or type(err).__name__})") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_folder(path: str | os.PathLike[str], *, field: str = "--out") -> Path:
    """Refuse an output folder that could not be written: empty, a file, under a file, unwritable.

    Nothing is created: the nearest existing folder at or above ``path`` is probed with a
    temporary file, removed at once.

    Parameters
    ----------
    path : str or os.PathLike
        The output folder (it may not exist yet).
    field : str
        The field named in a :class:`ValidationError` (``"file"``, ``"--out"``).

    Returns
    -------
    pathlib.Path
        ``path``, unchanged.

    Raises
    ------
    ValidationError
        Naming ``field`` when the folder could not be written.
    """
    name = os.fspath(path)
    if not name.strip() or "\x00" in name:
        raise ValidationError(field, name, "a folder name (an empty one would write into the current folder)")
    p = Path(name)
    _probe_writable(field, _existing_ancestor(field, p, p), p)
    return p


def check_output_file(path: str | os.PathLike[str], *, field: str = "--out", overwrite: bool = False) -> Path:
    """Refuse an output file that could not be written (or exists, unless ``overwrite``).

    Parameters
    ----------
    path : str or os.PathLike
        The output file.
    field : str
        The field named in a :class:`ValidationError` (``"file"``, ``"--out"``).
    overwrite : bool
        Accept an existing file.

    Returns
    -------
    pathlib.Path
        ``path``, unchanged.

    Raises
    ------
    ValidationError
        Naming ``field`` when the file could not be written or exists.
    """
    name = os.fspath(path)
    if not name.strip() or "\x00" in name:
        raise ValidationError(field, name, "a file name")
    p = Path(name)
    if p.is_dir():
        raise ValidationError(field, name, "a file name (it is a folder)")
    if p.exists() and not overwrite:
        raise ValidationError(field, name, "a file that does not exist yet (or --force to overwrite)")
    _probe_writable(field, _existing_ancestor(field, p.parent, p), p)
    return p
