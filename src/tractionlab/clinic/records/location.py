"""Where the record store lives: one SQLite file by default, or a PostgreSQL server.

The database is chosen, first found first:

1. ``--db`` on the command line (the ``db`` argument of :func:`resolve_location`);
2. the environment variable ``TRACTIONLAB_DB``;
3. ``records.sqlite`` in the user's data folder (``platformdirs``: on Linux
   ``~/.local/share/tractionlab``).

A value is a file path (SQLite) or a URL: ``sqlite:///path`` or ``postgresql://...``
(driven by psycopg 3). A PostgreSQL URL names the server and the database, never a password
on the command line: the password comes from the environment (``PGPASSWORD``, or a
``TRACTIONLAB_DB`` that the shell never echoes), from ``~/.pgpass``, or from a libpq service
file (``postgresql:///?service=clinic`` with ``PGSERVICEFILE`` or ``~/.pg_service.conf``).
Every place that shows the URL shows it with the password masked.

A new SQLite file is created readable and writable by its owner only (``0o600``, in a folder
created ``0o700``); SQLite gives its ``-wal`` and ``-shm`` files the same mode.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError

from tractionlab.core.validation import ValidationError

__all__ = ["DB_ENV", "Location", "default_path", "prepare_sqlite_file", "resolve_location"]

#: The environment variable that names the database.
DB_ENV = "TRACTIONLAB_DB"
_BACKENDS = {"sqlite": "sqlite+pysqlite", "postgresql": "postgresql+psycopg"}


@dataclass(frozen=True)
class Location:
    """A resolved database.

    Attributes
    ----------
    url : sqlalchemy.engine.URL
        With its driver (``sqlite+pysqlite`` or ``postgresql+psycopg``).
    origin : str
        Where it was named: ``"--db"``, ``"TRACTIONLAB_DB"`` or ``"default"``.
    path : pathlib.Path or None
        The SQLite file (None for PostgreSQL).
    """

    url: URL
    origin: str
    path: Path | None = None

    @property
    def backend(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return self.url.get_backend_name()

    @property
    def shown(self) -> str:
        """The URL as it may be printed or logged (any password masked)."""
        return self.url.render_as_string(hide_password=True)


def default_path() -> Path:
    """``records.sqlite`` in the user's data folder.

    Returns
    -------
    pathlib.Path
        The default SQLite file (it may not exist yet).
    """
    import platformdirs

    return Path(platformdirs.user_data_path("tractionlab", appauthor=False)) / "records.sqlite"


def resolve_location(db: str | os.PathLike[str] | None = None, *, env: Mapping[str, str] | None = None) -> Location:
    """The database ``db`` names, else ``TRACTIONLAB_DB`` of ``env`` (default ``os.environ``), else the default.

    Parameters
    ----------
    db : str or os.PathLike, optional
        A SQLite file path or a database URL (the ``--db`` flag).
    env : mapping, optional
        The environment to read ``TRACTIONLAB_DB`` from.

    Returns
    -------
    Location
        The URL, where it came from and, for SQLite, the file.
    """
    env = os.environ if env is None else env
    if db is not None:
        text, origin = os.fspath(db), "--db"
    elif env.get(DB_ENV):
        text, origin = env[DB_ENV], DB_ENV
    else:
        return Location(url=URL.create("sqlite+pysqlite", database=str(default_path())), origin="default",
                        path=default_path())  # fmt: skip
    field = "--db" if origin == "--db" else DB_ENV
    if not text.strip():
        raise ValidationError(field, text, "a file path or a database URL")
    if "://" not in text:
        path = Path(text).expanduser().absolute()
        return Location(url=URL.create("sqlite+pysqlite", database=str(path)), origin=origin, path=path)
    try:
        url = make_url(text)
    except ArgumentError:
        raise ValidationError(field, _masked(text), "a database URL such as postgresql://host/dbname") from None
    backend = url.get_backend_name()
    if backend not in _BACKENDS:
        raise ValidationError(field, url.render_as_string(), f"a URL of one of the backends {sorted(_BACKENDS)}")
    url = url.set(drivername=_BACKENDS[backend])
    if backend == "sqlite":
        if not url.database or url.database == ":memory:":
            raise ValidationError(
                field, url.render_as_string(), "a SQLite file (sqlite:///path), not a memory database"
            )
        path = Path(url.database).expanduser().absolute()
        return Location(url=url.set(database=str(path)), origin=origin, path=path)
    if url.password is not None and origin == "--db":
        raise ValidationError(
            field,
            url.render_as_string(hide_password=True),
            "a URL without a password (a command line is visible to every user of the machine): put the password "
            "in PGPASSWORD, ~/.pgpass or a service file (postgresql:///?service=NAME)",
        )
    return Location(url=url, origin=origin)


def _masked(text: str) -> str:
    """``text`` with anything between ``:`` and ``@`` of its authority masked (for an unparsable URL)."""
    head, sep, rest = text.partition("://")
    auth, at, tail = rest.rpartition("@")
    if not at or ":" not in auth:
        return text
    return f"{head}{sep}{auth.split(':', 1)[0]}:***@{tail}"


def prepare_sqlite_file(path: Path) -> tuple[str, ...]:
    """Create the SQLite file owner-only if it does not exist; return warnings about an existing one.

    Parameters
    ----------
    path : pathlib.Path
        The SQLite file.

    Returns
    -------
    tuple of str
        Warnings for the operator (empty: none).
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o077:
            return (f"{path} can be read by other users (mode {mode:o}); chmod 600 it unless they should",)
        return ()
    except OSError as err:
        raise ValidationError("db", str(path), f"a file that can be created ({err.strerror or err})") from None
    os.close(fd)
    os.chmod(path, 0o600)  # whatever the umask
    return ()
