"""The database tables of the annotation store, and the engine that works on SQLite and PostgreSQL alike.

One table per thing the store keeps: users, projects, images, annotation revisions (every saved
version of every image), cached predictions and jobs. An image row carries its current annotation
version and status, so listing and "next image" never read the revisions. Enumerations are stored as
their string values; rows and job parameters as JSON.

SQLite runs in WAL mode (readers never wait for the writer) and every write transaction starts with
BEGIN IMMEDIATE: it takes the write lock up front, so two writers queue on busy_timeout instead of one
failing halfway with "database is locked".
"""

from __future__ import annotations

from datetime import UTC, datetime

import pydantic_core
import sqlalchemy as sa
from sqlalchemy import JSON, Float, ForeignKey, Index, String, Text, UniqueConstraint, event
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

SQLITE_BUSY_TIMEOUT_S = 10.0

#: Execution option that marks an engine's transactions as writes (BEGIN IMMEDIATE on SQLite).
WRITE_OPTION = "rowdetr_write"
#: Execution option of a connection whose statements each commit on their own (no BEGIN on SQLite).
AUTOCOMMIT_OPTION = "rowdetr_autocommit"


class UTCDateTime(sa.TypeDecorator):
    """A timezone-aware UTC datetime on both databases (SQLite keeps no zone: it stores naive UTC)."""

    impl = sa.DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: sa.Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value} (the store keeps timezone-aware UTC times)")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: sa.Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    type_annotation_map = {datetime: UTCDateTime()}


#: Every table's __table_args__ carry this: SQLite otherwise hands a deleted row's id (the largest) to the
#: next insert, and a client still holding that id (a URL, a cached file, a job it polls) would reach the
#: new row. PostgreSQL's sequences never reuse an id. annotations.migrate upgrades older tables.
NEVER_REUSE_IDS = {"sqlite_autoincrement": True}


class UserRecord(Base):
    __tablename__ = "users"
    __table_args__ = NEVER_REUSE_IDS

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)  # never the token itself
    created_at: Mapped[datetime]
    token_revoked_at: Mapped[datetime | None]  # set: the token no longer logs in (a new one replaces it)


class SessionRecord(Base):
    """A browser's login: the cookie holds a random session id, the table only its hash."""

    __tablename__ = "sessions"
    __table_args__ = NEVER_REUSE_IDS

    id: Mapped[int] = mapped_column(primary_key=True)
    sid_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime]
    last_seen_at: Mapped[datetime]  # renewed at most once a minute: the idle limit counts from here
    expires_at: Mapped[datetime]  # the absolute limit, whatever the activity


class MembershipRecord(Base):
    """Who may work in a project, and as what (admins see every project without one)."""

    __tablename__ = "memberships"
    __table_args__ = (UniqueConstraint("project_id", "user_id", name="uq_memberships_project_user"), NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    role: Mapped[str] = mapped_column(String(16))  # labeler or reviewer


class ProjectRecord(Base):
    __tablename__ = "projects"
    __table_args__ = NEVER_REUSE_IDS

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime]
    prelabel_threshold: Mapped[float | None] = mapped_column(Float)  # the last pre-label job's; None: the default
    model_version: Mapped[str | None] = mapped_column(String(200))  # the active model (registry); None: the server's


class ImageRecord(Base):
    __tablename__ = "images"
    __table_args__ = (
        UniqueConstraint("project_id", "sha256", name="uq_images_project_sha256"),
        Index("ix_images_project_status_id", "project_id", "status", "id"),
        NEVER_REUSE_IDS,
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    filename: Mapped[str] = mapped_column(Text)
    width: Mapped[int]
    height: Mapped[int]
    sha256: Mapped[str] = mapped_column(String(64))  # the file is <image_root>/<sha256[:2]>/<sha256><extension>
    extension: Mapped[str] = mapped_column(String(8))
    size_bytes: Mapped[int]
    status: Mapped[str] = mapped_column(String(16))  # of the current annotation
    version: Mapped[int] = mapped_column(default=0)  # the current annotation version, 0: none
    held_by: Mapped[str | None] = mapped_column(String(100))
    held_until: Mapped[datetime | None]
    created_at: Mapped[datetime]
    # What a reviewer is shown: who last submitted it, and the active seconds its saves brought while it
    # was with its labelers (kept here, summed once per save, so the review needs no pass over the history).
    submitted_by: Mapped[str | None] = mapped_column(String(100))
    active_seconds: Mapped[float] = mapped_column(Float, default=0.0, server_default="0")


class RevisionRecord(Base):
    __tablename__ = "revisions"
    __table_args__ = (UniqueConstraint("image_id", "version", name="uq_revisions_image_version"), NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(primary_key=True)
    image_id: Mapped[int] = mapped_column(ForeignKey("images.id", ondelete="CASCADE"))
    version: Mapped[int]
    status: Mapped[str] = mapped_column(String(16))
    rows: Mapped[list] = mapped_column(JSON)  # [Row.model_dump(mode="json"), ...]
    row_count: Mapped[int]  # so that the history needs no rows
    updated_by: Mapped[str | None] = mapped_column(String(300))
    updated_at: Mapped[datetime]
    comment: Mapped[str | None] = mapped_column(Text)
    seconds_spent: Mapped[float | None] = mapped_column(Float)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    model_version: Mapped[str | None] = mapped_column(String(200))
    pins: Mapped[list | None] = mapped_column(JSON)  # [Pin.model_dump(mode="json"), ...]; None: none


class PredictionRecord(Base):
    __tablename__ = "predictions"
    __table_args__ = (UniqueConstraint("image_id", "model_version", name="uq_predictions_image_model"),
                      NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(primary_key=True)
    image_id: Mapped[int] = mapped_column(ForeignKey("images.id", ondelete="CASCADE"))
    model_version: Mapped[str] = mapped_column(String(200))
    rows: Mapped[list] = mapped_column(JSON)  # [PredictedRow.model_dump(mode="json"), ...]
    elapsed_ms: Mapped[float] = mapped_column(Float)
    created_at: Mapped[datetime]


class UncertaintyRecord(Base):
    """How unsure a model is about an image (rowdetr.uncertainty), computed once per model version: the order
    of the uncertainty-first queue, which must not run the model for every "next"."""

    __tablename__ = "uncertainties"
    __table_args__ = (UniqueConstraint("image_id", "model_version", name="uq_uncertainties_image_model"),
                      NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(primary_key=True)
    image_id: Mapped[int] = mapped_column(ForeignKey("images.id", ondelete="CASCADE"))
    model_version: Mapped[str] = mapped_column(String(200))  # the prediction version (with post-processes)
    threshold: Mapped[float] = mapped_column(Float)  # the project threshold it was measured at
    uncertainty: Mapped[float] = mapped_column(Float)
    created_at: Mapped[datetime]


ACTIVE_JOB_STATUSES = ("queued", "running")


class JobRecord(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        # At most one queued or running job per project, whatever the number of servers or threads.
        Index("uq_jobs_one_active_per_project", "project_id", unique=True,
              sqlite_where=sa.text("status IN ('queued', 'running')"),
              postgresql_where=sa.text("status IN ('queued', 'running')")),
        NEVER_REUSE_IDS,
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(32))
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    status: Mapped[str] = mapped_column(String(16))
    done: Mapped[int] = mapped_column(default=0)
    total: Mapped[int] = mapped_column(default=0)
    errors: Mapped[int] = mapped_column(default=0)
    skipped: Mapped[int] = mapped_column(default=0, server_default="0")  # passed over: people saved them first
    error_messages: Mapped[list] = mapped_column(JSON, default=list)
    params: Mapped[dict] = mapped_column(JSON)  # PrelabelRequest.model_dump(mode="json")
    model_version: Mapped[str | None] = mapped_column(String(200))
    created_by: Mapped[str | None] = mapped_column(String(100))
    cursor_image_id: Mapped[int] = mapped_column(default=0)  # every image up to this id has been handled
    last_image_id: Mapped[int] = mapped_column(default=0)  # the newest image when the job was made
    lease_owner: Mapped[str | None] = mapped_column(String(100))  # the server process running it (annotations.leases)
    lease_expires_at: Mapped[datetime | None]  # ... until then, unless it renews the lease
    created_at: Mapped[datetime]
    updated_at: Mapped[datetime]


class ModelRecord(Base):
    """A model the server can predict with (annotations.registry): its file, where it came from, how it did."""

    __tablename__ = "models"
    __table_args__ = NEVER_REUSE_IDS

    id: Mapped[int] = mapped_column(primary_key=True)
    model_version: Mapped[str] = mapped_column(String(200), unique=True)
    parent_version: Mapped[str | None] = mapped_column(String(200))  # the model it was trained from
    source: Mapped[str] = mapped_column(String(16))  # shipped, imported or trained
    path: Mapped[str] = mapped_column(Text)  # the checkpoint file
    sha256: Mapped[str] = mapped_column(String(64))  # of the file
    snapshot: Mapped[dict | None] = mapped_column(JSON)  # what it was trained on: image ids and annotation versions
    metrics: Mapped[dict | None] = mapped_column(JSON)  # on the held-out labeled images: before and after
    created_by: Mapped[str | None] = mapped_column(String(100))
    created_at: Mapped[datetime]


class TrainJobRecord(Base):
    """A training run on a project's labeled images (app.training runs it in a child process)."""

    __tablename__ = "train_jobs"
    __table_args__ = (
        Index("uq_train_jobs_one_active_per_project", "project_id", unique=True,
              sqlite_where=sa.text("status IN ('queued', 'running')"),
              postgresql_where=sa.text("status IN ('queued', 'running')")),
        NEVER_REUSE_IDS,
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    status: Mapped[str] = mapped_column(String(16))
    params: Mapped[dict] = mapped_column(JSON)  # TrainRequest.model_dump(mode="json")
    snapshot: Mapped[dict] = mapped_column(JSON)  # the images and annotation versions it trains on
    epoch: Mapped[int] = mapped_column(default=0)  # epochs finished
    loss: Mapped[float | None] = mapped_column(Float)  # the last finished epoch's training loss
    history: Mapped[list] = mapped_column(JSON, default=list)  # per epoch: loss and validation metrics
    error: Mapped[str | None] = mapped_column(Text)
    model_version: Mapped[str | None] = mapped_column(String(200))  # the model it made, once done
    created_by: Mapped[str | None] = mapped_column(String(100))
    lease_owner: Mapped[str | None] = mapped_column(String(100))  # the server process running it (annotations.leases)
    lease_expires_at: Mapped[datetime | None]  # ... until then, unless it renews the lease
    created_at: Mapped[datetime]
    updated_at: Mapped[datetime]


def _to_json(value: object) -> str:
    return pydantic_core.to_json(value).decode()


#: JSON columns (rows of revisions and predictions) are written and read by pydantic-core's Rust codec:
#: it dumps a revision's rows much faster than the json module, and a pre-label job dumps them for
#: every image. Floats round-trip exactly either way.
JSON_CODEC = {"json_serializer": _to_json, "json_deserializer": pydantic_core.from_json}


def make_engine(url: str) -> Engine:
    """An engine for a SQLite or PostgreSQL URL ("postgresql://" means the psycopg 3 driver)."""
    parsed = make_url(url)
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    if parsed.get_backend_name() == "sqlite":
        if parsed.database in (None, "", ":memory:"):
            # Each pooled connection would be its own empty database, and the server uses several threads.
            raise ValueError("an in-memory SQLite database cannot be shared between threads: use a file, "
                             "e.g. sqlite:///rowdetr.db")
        engine = sa.create_engine(parsed, connect_args={"check_same_thread": False,
                                                        "timeout": SQLITE_BUSY_TIMEOUT_S}, **JSON_CODEC)
        _configure_sqlite(engine)
        return engine
    if parsed.get_backend_name() == "postgresql":
        return sa.create_engine(parsed, pool_pre_ping=True, **JSON_CODEC)
    raise ValueError(f"unsupported database URL {parsed.render_as_string()!r} (sqlite:/// or postgresql+psycopg://)")


def _configure_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def on_connect(dbapi_connection, connection_record) -> None:
        # The driver's own transaction handling is off: SQLAlchemy's "begin" event below emits BEGIN.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
        cursor.execute("PRAGMA synchronous=NORMAL")  # durable at every checkpoint, safe in WAL mode
        cursor.close()

    @event.listens_for(engine, "begin")
    def on_begin(connection: sa.Connection) -> None:
        options = connection.get_execution_options()
        if options.get(AUTOCOMMIT_OPTION, False):
            return  # the driver runs each statement in a transaction of its own (migrate, Store._rows)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if options.get(WRITE_OPTION, False) else "BEGIN")
