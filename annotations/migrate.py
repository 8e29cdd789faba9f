"""Upgrade an existing database in place to the tables `annotations.db` declares.

`create_all` makes the tables a database lacks but leaves existing ones as they are, so a data folder
made by an earlier version would miss what was added since. `upgrade` closes that gap generically
(every engineer adding a column relies on it), and is a no-op on an up-to-date database:

- a column a model declares that its table lacks is added (ALTER TABLE ADD COLUMN), nullable or with
  the model's default; a NOT NULL column without one is refused with a message that says so;
- an index a model declares that its table lacks is created;
- on SQLite, a table made without AUTOINCREMENT (which hands a deleted row's id to the next insert) is
  rebuilt with it: the new table is created, the rows copied with their ids, the old table dropped and
  the new one renamed, its indexes recreated, and sqlite_sequence starts after the largest id.

Everything happens in one transaction, so a crash or an error leaves the old schema and data intact.
"""

from __future__ import annotations

import logging
import re

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.schema import CreateIndex, CreateTable

from .db import AUTOCOMMIT_OPTION, Base

log = logging.getLogger("rowdetr.migrate")

AUTOINCREMENT = re.compile(r"\bAUTOINCREMENT\b", re.IGNORECASE)
REBUILD_PREFIX = "_rowdetr_rebuild_"  # the new table's name until it replaces the old one
POSTGRES_LOCK_KEY = 0x726F7764  # an advisory lock: servers starting together upgrade one after the other


class MigrationError(RuntimeError):
    """The models declare something an existing database cannot be upgraded to automatically."""


def upgrade(engine: Engine, metadata: sa.MetaData = Base.metadata) -> list[str]:
    """Bring the existing tables up to `metadata` (after `create_all`); what was changed, one line each."""
    with engine.connect() as connection:  # a read first: an up-to-date database is not locked at all
        columns, indexes = _missing(connection, metadata, rebuilt=set())
        if not columns and not indexes and not (engine.dialect.name == "sqlite"
                                                and _tables_without_autoincrement(connection, metadata)):
            return []
    if engine.dialect.name == "sqlite":
        return _upgrade_sqlite(engine, metadata)
    with engine.begin() as connection:
        if engine.dialect.name == "postgresql":
            connection.execute(sa.text("SELECT pg_advisory_xact_lock(:key)"), {"key": POSTGRES_LOCK_KEY})
        changes = _add_columns_and_indexes(connection, metadata, rebuilt=set())
    _log(changes)
    return changes


def _upgrade_sqlite(engine: Engine, metadata: sa.MetaData) -> list[str]:
    """The upgrade in one BEGIN IMMEDIATE transaction, with foreign keys off.

    Foreign keys must be off while a table is dropped and renamed (dropping `jobs` would otherwise set
    every revision's job_id to NULL), and that pragma only takes effect outside a transaction: hence a
    connection whose statements the driver does not wrap, and explicit BEGIN/COMMIT.
    """
    with engine.connect().execution_options(**{AUTOCOMMIT_OPTION: True}) as connection:
        connection.exec_driver_sql("PRAGMA foreign_keys=OFF")
        try:
            connection.exec_driver_sql("BEGIN IMMEDIATE")
            try:
                rebuild = _tables_without_autoincrement(connection, metadata)
                changes = _add_columns_and_indexes(connection, metadata, rebuilt={t.name for t in rebuild})
                for table in rebuild:
                    _rebuild(connection, table, metadata)
                    changes.append(f"rebuilt table {table.name} with AUTOINCREMENT (ids are never reused)")
            except BaseException:
                # SQLite itself ends the transaction on some errors (an interrupt, a full disk): then there
                # is nothing to roll back, and trying would hide the error that matters.
                if connection.connection.dbapi_connection.in_transaction:
                    connection.exec_driver_sql("ROLLBACK")
                raise
            connection.exec_driver_sql("COMMIT")
        finally:
            connection.exec_driver_sql("PRAGMA foreign_keys=ON")
    _log(changes)
    return changes


def _log(changes: list[str]) -> None:
    for change in changes:
        log.info("database upgrade: %s", change)


def _missing(connection: Connection, metadata: sa.MetaData, rebuilt: set[str]
             ) -> tuple[list[sa.Column], list[sa.Index]]:
    """The declared columns and indexes the existing tables lack (a table to be rebuilt gets its indexes
    from the rebuild; a table that is not there at all, from create_all)."""
    inspector = sa.inspect(connection)
    existing = set(inspector.get_table_names())
    columns, indexes = [], []
    for table in metadata.sorted_tables:
        if table.name not in existing:
            continue
        have = {column["name"] for column in inspector.get_columns(table.name)}
        columns += [column for column in table.columns if column.name not in have]
        if table.name not in rebuilt:
            have = {index["name"] for index in inspector.get_indexes(table.name)}
            indexes += [index for index in table.indexes if index.name not in have]
    return columns, indexes


def _add_columns_and_indexes(connection: Connection, metadata: sa.MetaData, rebuilt: set[str]) -> list[str]:
    """Add every declared column and index an existing table lacks."""
    columns, indexes = _missing(connection, metadata, rebuilt)
    for column in columns:
        for statement in _add_column(column, connection.dialect):
            connection.exec_driver_sql(statement)
    for index in indexes:
        connection.execute(CreateIndex(index))
    return ([f"added column {c.table.name}.{c.name}" for c in columns]
            + [f"created index {i.name} on {i.table.name}" for i in indexes])


def _add_column(column: sa.Column, dialect: sa.Dialect) -> list[str]:
    """The statements that add `column` to its existing table: ALTER TABLE, and a unique index if declared.

    Existing rows get the column's default: its server default, else its scalar Python default written
    as the column's DEFAULT. Both databases accept REFERENCES in ADD COLUMN; neither UNIQUE (SQLite), so
    uniqueness becomes an index.
    """
    table = column.table
    preparer = dialect.identifier_preparer
    if column.primary_key:
        raise MigrationError(f"{table.name}.{column.name}: a primary key cannot be added to an existing table")
    default = column.server_default
    if default is None and column.default is not None and column.default.is_scalar:
        literal = sa.literal(column.default.arg, column.type).compile(dialect=dialect,
                                                                     compile_kwargs={"literal_binds": True})
        default = sa.DefaultClause(sa.text(str(literal)))
    if not column.nullable and default is None:
        raise MigrationError(f"{table.name}.{column.name}: existing rows need a value for this NOT NULL column; "
                             f"give it a server_default (or a scalar default), or make it nullable")
    spec = sa.Column(column.name, column.type, nullable=column.nullable, server_default=default)
    sa.Table(table.name, sa.MetaData(), spec)  # the DDL compiler reads a column's table
    statement = (f"ALTER TABLE {preparer.format_table(table)} ADD COLUMN "
                 f"{dialect.ddl_compiler(dialect, None).get_column_specification(spec)}")
    for foreign_key in column.foreign_keys:
        target = foreign_key.column
        statement += f" REFERENCES {preparer.format_table(target.table)} ({preparer.format_column(target)})"
        if foreign_key.ondelete:
            statement += f" ON DELETE {foreign_key.ondelete}"
    statements = [statement]
    if column.unique:
        statements.append(f"CREATE UNIQUE INDEX {preparer.quote(f'uq_{table.name}_{column.name}')} "
                          f"ON {preparer.format_table(table)} ({preparer.format_column(column)})")
    return statements


def _tables_without_autoincrement(connection: Connection, metadata: sa.MetaData) -> list[sa.Table]:
    """The existing tables the models declare AUTOINCREMENT for whose stored definition lacks it."""
    stored = dict(connection.exec_driver_sql("SELECT name, sql FROM sqlite_master WHERE type = 'table'").all())
    return [table for table in metadata.sorted_tables
            if table.dialect_options["sqlite"]["autoincrement"] and table.name in stored
            and not AUTOINCREMENT.search(stored[table.name] or "")]


def _rebuild(connection: Connection, table: sa.Table, metadata: sa.MetaData) -> None:
    """Replace `table` by one made as the model declares it, keeping every row and id (SQLite's own recipe
    for a change ALTER TABLE cannot make: create the new table, copy, drop the old, rename the new)."""
    preparer = connection.dialect.identifier_preparer
    scratch = sa.MetaData()  # the new table's foreign keys must find the tables they refer to
    for other in metadata.sorted_tables:
        other.to_metadata(scratch)
    new = table.to_metadata(scratch, name=REBUILD_PREFIX + table.name)
    connection.execute(CreateTable(new))
    have = {column["name"] for column in sa.inspect(connection).get_columns(table.name)}
    columns = ", ".join(preparer.format_column(c) for c in table.columns if c.name in have)
    old_name, new_name = preparer.format_table(table), preparer.format_table(new)
    connection.exec_driver_sql(f"INSERT INTO {new_name} ({columns}) SELECT {columns} FROM {old_name}")
    connection.exec_driver_sql(f"DROP TABLE {old_name}")
    connection.exec_driver_sql(f"ALTER TABLE {new_name} RENAME TO {old_name}")
    for index in table.indexes:
        connection.execute(CreateIndex(index))
    [key] = table.primary_key.columns
    connection.exec_driver_sql("DELETE FROM sqlite_sequence WHERE name = ?", (table.name,))
    connection.exec_driver_sql(f"INSERT INTO sqlite_sequence (name, seq) SELECT ?, MAX({preparer.format_column(key)}) "
                               f"FROM {old_name} HAVING COUNT(*) > 0", (table.name,))
