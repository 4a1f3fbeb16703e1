"""A throw-away PostgreSQL server for the record store's tests, started by the test run itself.

It uses Debian's ``postgresql`` package (``initdb`` and ``pg_ctl`` under
``/usr/lib/postgresql/*/bin``; ``.ci/run`` installs the package). The server listens on a
Unix socket in a temporary folder only (no TCP port), with password authentication
(``scram-sha-256``): the tests give the password through ``PGPASSWORD`` or a ``.pgpass`` file,
never in a URL. PostgreSQL refuses to run as root, and CI runs as root: then the server runs
as the unprivileged user ``nobody`` (``runuser``). It is stopped, and its folder removed, when
the session's tests are done.

When PostgreSQL is not installed the fixture raises: the PostgreSQL tests fail, they are
never skipped.
"""

from __future__ import annotations

import glob
import os
import pwd
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

USER = "tractionlab"  # the database role the tests connect as
_SERVER_USER = "nobody"  # the operating-system user the server runs as, when the tests run as root


def bindir() -> Path:
    """The folder of PostgreSQL's server programs (the newest installed version)."""
    found = glob.glob("/usr/lib/postgresql/*/bin/initdb")
    if found:
        return Path(max(found, key=lambda p: int(Path(p).parts[-3]) if Path(p).parts[-3].isdigit() else 0)).parent
    initdb = shutil.which("initdb")
    if initdb:
        return Path(initdb).resolve().parent
    raise RuntimeError(
        "PostgreSQL is not installed (no initdb under /usr/lib/postgresql/*/bin): "
        "apt-get install -y postgresql (.ci/run does it)"
    )


@dataclass
class PgServer:
    """A running server: its socket folder, port, role and password."""

    root: Path
    socket_dir: Path
    port: int
    password: str

    def url(self, database: str) -> str:
        """A URL of ``database`` without the password (it comes from the environment)."""
        return f"postgresql://{USER}@/{database}?host={self.socket_dir}&port={self.port}"

    def admin(self, sql: str) -> None:
        """Run one statement in the maintenance database, outside a transaction."""
        import psycopg

        with psycopg.connect(host=str(self.socket_dir), port=self.port, user=USER, password=self.password,
                             dbname="postgres", autocommit=True) as conn:  # fmt: skip
            conn.execute(sql)


def _as_server_user(cmd: list[str]) -> list[str]:
    return ["runuser", "-u", _SERVER_USER, "--", *cmd] if os.geteuid() == 0 else cmd


def _run(cmd: list[str], log: Path | None = None) -> None:
    out = subprocess.run(_as_server_user(cmd), capture_output=True, text=True, timeout=120, check=False)
    if out.returncode != 0:
        tail = log.read_text()[-2000:] if log is not None and log.exists() else ""
        raise RuntimeError(f"{' '.join(cmd[:2])} failed ({out.returncode}): {out.stderr.strip()}\n{tail}")


def start_server() -> PgServer:
    """initdb and start a server in a new temporary folder (see the module docstring)."""
    bin_dir = bindir()
    root = Path(tempfile.mkdtemp(prefix="tractionlab-pg-"))
    root.chmod(0o755)  # the server's user must reach its folders
    data, sock = root / "data", root / "socket"
    sock.mkdir(mode=0o700)
    password = secrets.token_urlsafe(18)
    pwfile = root / "pwfile"
    pwfile.write_text(password + "\n")
    pwfile.chmod(0o600)
    if os.geteuid() == 0:
        uid = pwd.getpwnam(_SERVER_USER).pw_uid
        for path in (root, sock, pwfile):
            os.chown(path, uid, -1)
    port = 5432 + secrets.randbelow(2000)  # names the socket file only: no TCP port is opened
    _run([str(bin_dir / "initdb"), "-D", str(data), "-U", USER, "--auth=scram-sha-256", f"--pwfile={pwfile}",
          "-E", "UTF8", "--no-sync", "--no-instructions"])  # fmt: skip
    pwfile.unlink()
    log = root / "server.log"
    options = (f"-c listen_addresses='' -c unix_socket_directories='{sock}' -c port={port} -c fsync=off "
               "-c shared_buffers=16MB -c max_connections=30")  # fmt: skip
    _run([str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "60", "-o", options, "start"], log)
    return PgServer(root=root, socket_dir=sock, port=port, password=password)


def stop_server(server: PgServer) -> None:
    """Stop the server and remove its folder."""
    try:
        _run([str(bindir() / "pg_ctl"), "-D", str(server.root / "data"), "-m", "fast", "-w", "stop"])
    finally:
        shutil.rmtree(server.root, ignore_errors=True)


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer]:
    """One server for the test session; ``PGPASSWORD`` set while it runs."""
    server = start_server()
    before = os.environ.get("PGPASSWORD")
    os.environ["PGPASSWORD"] = server.password
    try:
        yield server
    finally:
        if before is None:
            os.environ.pop("PGPASSWORD", None)
        else:
            os.environ["PGPASSWORD"] = before
        stop_server(server)


@pytest.fixture
def pg_url(pg_server: PgServer) -> str:
    """The URL of a new, empty database on the test server (one per test)."""
    name = f"t_{secrets.token_hex(6)}"
    pg_server.admin(f'CREATE DATABASE "{name}"')
    return pg_server.url(name)
