"""Fixtures shared by test modules: the PostgreSQL server of the record store's tests (records_pg)."""

from records_pg import pg_server, pg_url  # noqa: F401  (fixtures, started only by the tests that ask)
