"""Alembic's environment: run the migrations on the connection the store hands over.

The store opens the transaction (and, on PostgreSQL, an advisory lock), so that the whole
upgrade is one transaction: it happens entirely or not at all.
"""

from alembic import context

from tractionlab.clinic.records.schema import VERSION_TABLE

connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError("the tractionlab record store runs its migrations itself (Store.open); use that")
context.configure(connection=connection, version_table=VERSION_TABLE, transactional_ddl=True)
with context.begin_transaction():
    context.run_migrations()
