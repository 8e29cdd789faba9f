"""A few database connections kept open for the store's hottest reads, each statement committing on its own.

The reads a server makes most often are one or two indexed statements: the lookup before a predict,
a progress bar's poll of a job, a pre-label batch's next images. Through an ORM session each would
pay more for the session than for the statement, and even a pooled connection's checkout and reset
(a ROLLBACK), the BEGIN every SQLite read starts with, and on PostgreSQL the pre-ping round trip
are most of a one-row read: a connection kept open skips them all.

These connections run in autocommit mode: a read sees the latest commit and holds no transaction
(nor, on PostgreSQL, an "idle in transaction" session) open between calls. A read that needs a
consistent view of several statements belongs in a session, not here.

bench/server.py, uncached-predict and pre-label targets; not yet measured there against the ORM (docs/benchmarks.md).
"""

from __future__ import annotations

import threading

import sqlalchemy as sa
from sqlalchemy.engine import Engine

from .db import AUTOCOMMIT_OPTION

KEEP_OPEN = 4  # connections kept between reads: the event loop, the pre-label thread and a little room


class QuickReads:
    def __init__(self, engine: Engine, keep: int = KEEP_OPEN):
        self.engine = engine
        self.keep = keep
        self._idle: list[sa.Connection] = []
        self._lock = threading.Lock()
        self._closed = False

    def rows(self, statement: sa.Executable, **params: object) -> list[sa.Row]:
        """The rows of `statement` (built once, its values bound by name); once more on a new connection if
        the database dropped the kept one.

        Statements are module constants with `bindparam`s: building one per call (operators, coercions,
        its cache key) would cost about as much as running it.
        """
        for attempt in (1, 2):
            connection = self._take()
            try:
                return connection.execute(statement, params).all()
            except sa.exc.DBAPIError as error:
                if attempt == 2 or not error.connection_invalidated:  # invalidated: e.g. PostgreSQL restarted
                    raise
            finally:
                self._give_back(connection)
        raise AssertionError("unreachable: the second attempt returns or raises")

    def close(self) -> None:
        """Close the kept connections (before the engine is disposed, so that a test can drop its database)."""
        with self._lock:
            self._closed = True
            idle, self._idle = self._idle, []
        for connection in idle:
            connection.close()

    def _take(self) -> sa.Connection:
        with self._lock:
            if self._idle:
                return self._idle.pop()
        options: dict[str, object] = {AUTOCOMMIT_OPTION: True}
        if self.engine.dialect.name != "sqlite":  # SQLite's driver already runs each statement on its own
            options["isolation_level"] = "AUTOCOMMIT"
        return self.engine.connect().execution_options(**options)

    def _give_back(self, connection: sa.Connection) -> None:
        if not connection.invalidated:
            connection.rollback()  # ends SQLAlchemy's own bookkeeping; the database has no transaction open
            with self._lock:
                if not self._closed and len(self._idle) < self.keep:
                    self._idle.append(connection)
                    return
        connection.close()
