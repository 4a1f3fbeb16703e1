"""Alembic migrations of the record store (run by :meth:`tractionlab.clinic.records.Store.open`).

Each revision in ``versions`` is frozen once released: it builds its tables with plain
SQLAlchemy constructs and never imports the package's current schema, so that a database of
any earlier revision upgrades the same way in every later version of tractionlab.
"""
