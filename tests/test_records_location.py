"""Where the store is and who can read it: --db, TRACTIONLAB_DB, the default; file modes; credentials never shown."""

from __future__ import annotations

import logging
import os
import re
import stat
import subprocess
import sys

import pytest

from tractionlab.clinic.records import PatientInfo, Store, resolve_location
from tractionlab.clinic.records.location import default_path
from tractionlab.core.validation import ValidationError


def test_db_then_the_environment_then_the_users_data_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert default_path() == tmp_path / "data" / "tractionlab" / "records.sqlite"
    here = resolve_location(None, env={})
    assert (here.origin, here.path, here.backend) == ("default", default_path(), "sqlite")
    env = {"TRACTIONLAB_DB": str(tmp_path / "env.sqlite")}
    assert resolve_location(None, env=env).path == tmp_path / "env.sqlite"
    assert resolve_location(str(tmp_path / "cli.sqlite"), env=env).path == tmp_path / "cli.sqlite"
    url = resolve_location("postgresql://clinic-db/records", env=env)
    assert (url.origin, url.backend, url.url.drivername, url.path) == ("--db", "postgresql", "postgresql+psycopg", None)
    assert resolve_location(f"sqlite:///{tmp_path}/u.sqlite", env={}).path == tmp_path / "u.sqlite"


def test_a_password_on_the_command_line_is_refused_without_being_shown():
    with pytest.raises(ValidationError) as err:
        resolve_location("postgresql://therapist:s3cret-pw@clinic-db/records", env={})
    assert err.value.field == "--db" and "s3cret-pw" not in str(err.value) and "PGPASSWORD" in str(err.value)
    from_env = resolve_location(None, env={"TRACTIONLAB_DB": "postgresql://therapist:s3cret-pw@clinic-db/records"})
    assert "s3cret-pw" not in from_env.shown and "***" in from_env.shown
    with pytest.raises(ValidationError) as err:
        resolve_location("postgresql://therapist:s3cret-pw@[broken/records", env={})
    assert "s3cret-pw" not in str(err.value)


@pytest.mark.parametrize(
    ("value", "expected"),
    [("mysql://h/db", "one of the backends ['postgresql', 'sqlite']"), ("sqlite://", "not a memory database"),
     ("  ", "a file path or a database URL")],
)  # fmt: skip
def test_unusable_locations_are_refused(value, expected):
    with pytest.raises(ValidationError, match=re.escape(expected)):
        resolve_location(value, env={})


def test_the_sqlite_file_is_readable_by_its_owner_only(tmp_path):
    old = os.umask(0)  # whatever the umask: 0o600 and 0o700
    try:
        with Store.open(tmp_path / "new" / "records.sqlite") as store:
            store.add_patient(PatientInfo("P-1"))
            assert store.warnings == ()
            files = sorted(p.name for p in (tmp_path / "new").iterdir())
            assert files == ["records.sqlite", "records.sqlite-shm", "records.sqlite-wal"]
            for name in files:
                assert stat.S_IMODE((tmp_path / "new" / name).stat().st_mode) == 0o600, name
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new").stat().st_mode) == 0o700
    with Store.open(tmp_path / "new" / "records.sqlite") as store:
        with store.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
    (tmp_path / "new" / "records.sqlite").chmod(0o644)
    with Store.open(tmp_path / "new" / "records.sqlite") as store:
        assert len(store.warnings) == 1 and "can be read by other users (mode 644)" in store.warnings[0]


def test_a_file_that_is_not_a_database_is_a_clear_error(tmp_path):
    bad = tmp_path / "notes.sqlite"
    bad.write_text("not a database, just text " * 100)
    with pytest.raises(ValidationError, match="db: expected a database that can be opened"):
        Store.open(bad)


def test_importing_tractionlab_and_its_command_line_loads_no_database_package():
    code = (
        "import sys, tractionlab\nfrom tractionlab.app import cli\ncli.build_parser()\n"
        "heavy = {'sqlalchemy', 'alembic', 'psycopg', 'pandas', 'pyarrow', 'fhir', 'platformdirs'}\n"
        "loaded = sorted(heavy & {m.split('.')[0] for m in sys.modules})\nassert not loaded, loaded\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# ---------------------------------------------------------------------------- PostgreSQL credentials
def test_postgresql_credentials_from_a_service_file_and_pgpass(pg_server, tmp_path, monkeypatch):
    pg_server.admin('CREATE DATABASE "service_db"')
    service = tmp_path / "pg_service.conf"
    service.write_text(f"[clinic]\nhost={pg_server.socket_dir}\nport={pg_server.port}\ndbname=service_db\n"
                       "user=tractionlab\n")  # fmt: skip
    pgpass = tmp_path / "pgpass"
    pgpass.write_text(f"*:{pg_server.port}:service_db:tractionlab:{pg_server.password}\n")
    pgpass.chmod(0o600)
    monkeypatch.delenv("PGPASSWORD")
    monkeypatch.setenv("PGSERVICEFILE", str(service))
    monkeypatch.setenv("PGPASSFILE", str(pgpass))
    with Store.open("postgresql:///?service=clinic") as store:
        store.add_patient(PatientInfo("S-1"))
        assert [p.id for p in store.patients()] == ["S-1"] and store.revision() == "0002"
        assert "tractionlab" not in store.location.shown  # the URL names the service only
    monkeypatch.setenv("PGPASSFILE", str(tmp_path / "missing"))
    with pytest.raises(ValidationError, match="db: expected a database that can be opened"):
        Store.open("postgresql:///?service=clinic")


def test_a_password_in_the_environment_is_never_logged_nor_shown(pg_server, pg_url, caplog, monkeypatch):
    database = pg_url.split("/")[3].split("?")[0]
    with_password = (f"postgresql://tractionlab:{pg_server.password}@/{database}"
                     f"?host={pg_server.socket_dir}&port={pg_server.port}")  # fmt: skip
    monkeypatch.delenv("PGPASSWORD")
    monkeypatch.setenv("TRACTIONLAB_DB", with_password)
    for name in ("sqlalchemy", "alembic"):
        logging.getLogger(name).setLevel(logging.DEBUG)
    try:
        with caplog.at_level(logging.DEBUG), Store.open() as store:
            store.add_patient(PatientInfo("E-1"))
            assert pg_server.password not in store.location.shown
        assert caplog.records and pg_server.password not in caplog.text
        wrong = with_password.replace(pg_server.password, "wrong-" + pg_server.password[:6])
        monkeypatch.setenv("TRACTIONLAB_DB", wrong)
        with pytest.raises(ValidationError) as err:
            Store.open()
        assert "password authentication failed" in str(err.value) and "wrong-" not in str(err.value)
    finally:
        for name in ("sqlalchemy", "alembic"):
            logging.getLogger(name).setLevel(logging.NOTSET)
