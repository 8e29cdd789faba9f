"""Job leases: which server process runs a job, so that exactly one does however many share the database.

A process claims an active job whose lease is free, expired or already its own: the row is read with
SELECT ... FOR UPDATE SKIP LOCKED, so on PostgreSQL two processes claiming at once never get the same
job and neither waits for the other (on SQLite, BEGIN IMMEDIATE lets one write run at a time). The
claimer writes itself as the owner until now + the lease, and renews the lease while it runs the job.
A process that dies stops renewing; once its lease has expired another process claims the job and goes
on from what was committed. A lease time is written by the clock of the process that claims it, so
servers sharing one database keep their clocks in step (NTP).

A SQLite database has one server process (`rowdetr serve` refuses more), so there every lease but
this process's own is a dead process's: its leases are `exclusive`, and a restarted server resumes its
jobs at once instead of after the lease.
"""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Collection
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from sqlalchemy import or_, select, update
from sqlalchemy.orm import sessionmaker

from .db import ACTIVE_JOB_STATUSES, JobRecord, TrainJobRecord

DEFAULT_LEASE_SECONDS = 30.0


def process_name() -> str:
    """This process among all servers on the database: host, process id and a random tail (pids are reused)."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


@dataclass(frozen=True)
class Claim:
    job_id: int
    previous_owner: str | None  # who held it before (None: nobody yet); another name means a take-over


@dataclass(frozen=True)
class Leases:
    """The leases of one job table (pre-label or training jobs), as taken by one process (`owner`)."""

    table: type[JobRecord] | type[TrainJobRecord]
    sessions: sessionmaker  # write sessions (BEGIN IMMEDIATE on SQLite)
    owner: str
    seconds: float = DEFAULT_LEASE_SECONDS
    exclusive: bool = False  # the only process on the database: any other owner's lease is void

    def claim(self, exclude: Collection[int] = ()) -> Claim | None:
        """Take the oldest active job nobody else holds a live lease on; None when there is none."""
        table, now = self.table, _now()
        query = select(table).where(table.status.in_(ACTIVE_JOB_STATUSES))
        if not self.exclusive:
            query = query.where(or_(table.lease_owner.is_(None), table.lease_owner == self.owner,
                                    table.lease_expires_at.is_(None), table.lease_expires_at <= now))
        if exclude:
            query = query.where(table.id.notin_(list(exclude)))
        with self.sessions.begin() as s:
            record = s.scalars(query.order_by(table.id).limit(1).with_for_update(skip_locked=True)).first()
            if record is None:
                return None
            claim = Claim(record.id, record.lease_owner)
            record.lease_owner, record.lease_expires_at = self.owner, now + timedelta(seconds=self.seconds)
            return claim

    def renew(self, job_id: int) -> bool:
        """Extend this process's lease on an active job; False when it is no longer ours (or no longer active)."""
        table = self.table
        with self.sessions.begin() as s:
            result = s.execute(update(table)
                               .where(table.id == job_id, table.lease_owner == self.owner,
                                      table.status.in_(ACTIVE_JOB_STATUSES))
                               .values(lease_expires_at=_now() + timedelta(seconds=self.seconds))
                               .execution_options(synchronize_session=False))
            return result.rowcount == 1

    def release(self, job_id: int) -> None:
        """Give an unfinished job back at once (a server stopping cleanly): another process may claim it now."""
        table = self.table
        with self.sessions.begin() as s:
            s.execute(update(table).where(table.id == job_id, table.lease_owner == self.owner)
                      .values(lease_expires_at=None).execution_options(synchronize_session=False))


def _now() -> datetime:
    return datetime.now(UTC)
