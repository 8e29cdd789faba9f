"""Ids are never reused, older databases are upgraded in place, and image files are cached by content."""

from __future__ import annotations

import hashlib
import shutil
import sqlite3

import pytest
import sqlalchemy as sa
from sqlalchemy import event

from annotations.db import Base, RevisionRecord, make_engine
from annotations.migrate import MigrationError, upgrade
from annotations.schemas import JobStatus, PrelabelRequest, ProjectCreate, Row, Status
from annotations.store import Store
from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image


def png(seed: int) -> bytes:
    return encode_image(generate("mixed", seed, (160, 96)).image)


ROWS = [Row(id="r", points=[[10.0, 90.0], [20.0, 5.0]], u=[0.0, 10.0, 10.0], v=[0.0, -85.0, 90.0])]


@pytest.fixture
def store(db_url, tmp_path):
    store = Store(db_url, tmp_path / "images")
    yield store
    store.close()


def fill_project(store: Store, name: str, seed: int) -> dict[str, int]:
    """A project with one image, one saved revision and one finished job: the id of each."""
    pid = store.create_project(ProjectCreate(name=name)).id
    iid = store.add_image(pid, "a.png", png(seed)).id
    store.save_annotation(iid, 0, ROWS, Status.in_progress, "ana")
    job = store.create_job(pid, PrelabelRequest(only_unlabeled=False, overwrite_human=True), "admin", "m1")
    store.set_job_status(job.id, JobStatus.done)
    with store.engine.connect() as connection:
        revision_id = connection.execute(sa.select(sa.func.max(RevisionRecord.id))).scalar_one()
    return {"project": pid, "image": iid, "revision": revision_id, "job": job.id}


def test_ids_after_a_delete_are_never_given_again(store):
    first = fill_project(store, "field", seed=1)
    store.delete_project(first["project"])  # the newest of everything: what SQLite would hand out again
    second = fill_project(store, "field", seed=2)
    for kind in first:
        assert second[kind] > first[kind], kind


def test_every_table_is_declared_to_never_reuse_ids():
    # A table added without it would hand a deleted row's id to the next one on SQLite.
    assert [t.name for t in Base.metadata.sorted_tables if not t.dialect_options["sqlite"]["autoincrement"]] == []


# ------------------------------------------------------------------------------------------------
# A database made by the previous version (`sqlite3 .schema` of a fresh store, and its PostgreSQL DDL)

OLD_SCHEMA = {"sqlite": """
CREATE TABLE users (
    id INTEGER NOT NULL, name VARCHAR(100) NOT NULL, role VARCHAR(16) NOT NULL,
    token_sha256 VARCHAR(64) NOT NULL, created_at DATETIME NOT NULL,
    PRIMARY KEY (id), UNIQUE (name), UNIQUE (token_sha256)
);
CREATE TABLE projects (
    id INTEGER NOT NULL, name VARCHAR(200) NOT NULL, description TEXT NOT NULL, created_at DATETIME NOT NULL,
    PRIMARY KEY (id), UNIQUE (name)
);
CREATE TABLE images (
    id INTEGER NOT NULL, project_id INTEGER NOT NULL, filename TEXT NOT NULL, width INTEGER NOT NULL,
    height INTEGER NOT NULL, sha256 VARCHAR(64) NOT NULL, extension VARCHAR(8) NOT NULL,
    size_bytes INTEGER NOT NULL, status VARCHAR(16) NOT NULL, version INTEGER NOT NULL, held_by VARCHAR(100),
    held_until DATETIME, created_at DATETIME NOT NULL,
    PRIMARY KEY (id), CONSTRAINT uq_images_project_sha256 UNIQUE (project_id, sha256),
    FOREIGN KEY(project_id) REFERENCES projects (id) ON DELETE CASCADE
);
CREATE INDEX ix_images_project_status_id ON images (project_id, status, id);
CREATE TABLE jobs (
    id INTEGER NOT NULL, kind VARCHAR(32) NOT NULL, project_id INTEGER NOT NULL, status VARCHAR(16) NOT NULL,
    done INTEGER NOT NULL, total INTEGER NOT NULL, errors INTEGER NOT NULL, error_messages JSON NOT NULL,
    params JSON NOT NULL, model_version VARCHAR(200), created_by VARCHAR(100), cursor_image_id INTEGER NOT NULL,
    last_image_id INTEGER NOT NULL, created_at DATETIME NOT NULL, updated_at DATETIME NOT NULL,
    PRIMARY KEY (id), FOREIGN KEY(project_id) REFERENCES projects (id) ON DELETE CASCADE
);
CREATE INDEX ix_jobs_project_id ON jobs (project_id);
CREATE UNIQUE INDEX uq_jobs_one_active_per_project ON jobs (project_id) WHERE status IN ('queued', 'running');
CREATE TABLE revisions (
    id INTEGER NOT NULL, image_id INTEGER NOT NULL, version INTEGER NOT NULL, status VARCHAR(16) NOT NULL,
    rows JSON NOT NULL, row_count INTEGER NOT NULL, updated_by VARCHAR(300), updated_at DATETIME NOT NULL,
    comment TEXT, seconds_spent FLOAT, job_id INTEGER, model_version VARCHAR(200),
    PRIMARY KEY (id), CONSTRAINT uq_revisions_image_version UNIQUE (image_id, version),
    FOREIGN KEY(image_id) REFERENCES images (id) ON DELETE CASCADE,
    FOREIGN KEY(job_id) REFERENCES jobs (id) ON DELETE SET NULL
);
CREATE TABLE predictions (
    id INTEGER NOT NULL, image_id INTEGER NOT NULL, model_version VARCHAR(200) NOT NULL, rows JSON NOT NULL,
    elapsed_ms FLOAT NOT NULL, created_at DATETIME NOT NULL,
    PRIMARY KEY (id), CONSTRAINT uq_predictions_image_model UNIQUE (image_id, model_version),
    FOREIGN KEY(image_id) REFERENCES images (id) ON DELETE CASCADE
);
""", "postgresql": """
CREATE TABLE projects (
    id SERIAL NOT NULL, name VARCHAR(200) NOT NULL, description TEXT NOT NULL,
    created_at TIMESTAMP WITH TIME ZONE NOT NULL, PRIMARY KEY (id), UNIQUE (name)
);
CREATE TABLE users (
    id SERIAL NOT NULL, name VARCHAR(100) NOT NULL, role VARCHAR(16) NOT NULL, token_sha256 VARCHAR(64) NOT NULL,
    created_at TIMESTAMP WITH TIME ZONE NOT NULL, PRIMARY KEY (id), UNIQUE (name), UNIQUE (token_sha256)
);
CREATE TABLE images (
    id SERIAL NOT NULL, project_id INTEGER NOT NULL, filename TEXT NOT NULL, width INTEGER NOT NULL,
    height INTEGER NOT NULL, sha256 VARCHAR(64) NOT NULL, extension VARCHAR(8) NOT NULL,
    size_bytes INTEGER NOT NULL, status VARCHAR(16) NOT NULL, version INTEGER NOT NULL, held_by VARCHAR(100),
    held_until TIMESTAMP WITH TIME ZONE, created_at TIMESTAMP WITH TIME ZONE NOT NULL,
    PRIMARY KEY (id), CONSTRAINT uq_images_project_sha256 UNIQUE (project_id, sha256),
    FOREIGN KEY(project_id) REFERENCES projects (id) ON DELETE CASCADE
);
CREATE INDEX ix_images_project_status_id ON images (project_id, status, id);
CREATE TABLE jobs (
    id SERIAL NOT NULL, kind VARCHAR(32) NOT NULL, project_id INTEGER NOT NULL, status VARCHAR(16) NOT NULL,
    done INTEGER NOT NULL, total INTEGER NOT NULL, errors INTEGER NOT NULL, error_messages JSON NOT NULL,
    params JSON NOT NULL, model_version VARCHAR(200), created_by VARCHAR(100), cursor_image_id INTEGER NOT NULL,
    last_image_id INTEGER NOT NULL, created_at TIMESTAMP WITH TIME ZONE NOT NULL,
    updated_at TIMESTAMP WITH TIME ZONE NOT NULL,
    PRIMARY KEY (id), FOREIGN KEY(project_id) REFERENCES projects (id) ON DELETE CASCADE
);
CREATE INDEX ix_jobs_project_id ON jobs (project_id);
CREATE UNIQUE INDEX uq_jobs_one_active_per_project ON jobs (project_id) WHERE status IN ('queued', 'running');
CREATE TABLE predictions (
    id SERIAL NOT NULL, image_id INTEGER NOT NULL, model_version VARCHAR(200) NOT NULL, rows JSON NOT NULL,
    elapsed_ms FLOAT NOT NULL, created_at TIMESTAMP WITH TIME ZONE NOT NULL,
    PRIMARY KEY (id), CONSTRAINT uq_predictions_image_model UNIQUE (image_id, model_version),
    FOREIGN KEY(image_id) REFERENCES images (id) ON DELETE CASCADE
);
CREATE TABLE revisions (
    id SERIAL NOT NULL, image_id INTEGER NOT NULL, version INTEGER NOT NULL, status VARCHAR(16) NOT NULL,
    rows JSON NOT NULL, row_count INTEGER NOT NULL, updated_by VARCHAR(300),
    updated_at TIMESTAMP WITH TIME ZONE NOT NULL, comment TEXT, seconds_spent FLOAT, job_id INTEGER,
    model_version VARCHAR(200),
    PRIMARY KEY (id), CONSTRAINT uq_revisions_image_version UNIQUE (image_id, version),
    FOREIGN KEY(image_id) REFERENCES images (id) ON DELETE CASCADE,
    FOREIGN KEY(job_id) REFERENCES jobs (id) ON DELETE SET NULL
);
"""}

TOKEN = "ana-token-from-before-the-upgrade"
PARAMS = '{"only_unlabeled": true, "overwrite_human": false, "threshold": 0.5}'
OLD_DATA = f"""
INSERT INTO users (name, role, token_sha256, created_at)
    VALUES ('ana', 'labeler', '{hashlib.sha256(TOKEN.encode()).hexdigest()}', {{now}});
INSERT INTO projects (name, description, created_at) VALUES ('kept', '', {{now}});
INSERT INTO projects (name, description, created_at) VALUES ('newest', '', {{now}});
INSERT INTO images (project_id, filename, width, height, sha256, extension, size_bytes, status, version,
                    created_at) VALUES (1, 'a.png', 160, 96, '{"a" * 64}', '.png', 100, 'in_progress', 1, {{now}});
INSERT INTO images (project_id, filename, width, height, sha256, extension, size_bytes, status, version,
                    created_at) VALUES (2, 'b.png', 160, 96, '{"b" * 64}', '.png', 100, 'unlabeled', 0, {{now}});
INSERT INTO jobs (kind, project_id, status, done, total, errors, error_messages, params, model_version, created_by,
                  cursor_image_id, last_image_id, created_at, updated_at)
    VALUES ('prelabel', 2, 'queued', 0, 1, 0, '[]', '{PARAMS}', 'm0', 'ana', 0, 2, {{now}}, {{now}});
INSERT INTO revisions (image_id, version, status, rows, row_count, updated_by, updated_at, job_id)
    VALUES (1, 1, 'in_progress', '[{ROWS[0].model_dump_json()}]', 1, 'ana', {{now}}, 1);
INSERT INTO predictions (image_id, model_version, rows, elapsed_ms, created_at) VALUES (2, 'm0', '[]', 1.5, {{now}});
"""
NOW = {"sqlite": "'2025-05-01 12:00:00.000000'", "postgresql": "'2025-05-01 12:00:00+00'"}


def make_old_database(url: str) -> None:
    """The previous version's tables holding a little of everything, written with its own SQL."""
    engine = sa.create_engine(url)
    try:
        with engine.begin() as connection:
            script = OLD_SCHEMA[engine.dialect.name] + OLD_DATA.replace("{now}", NOW[engine.dialect.name])
            for statement in script.split(";"):
                if statement.strip():
                    connection.exec_driver_sql(statement)
    finally:
        engine.dispose()


def columns(store: Store) -> dict[str, set[str]]:
    inspector = sa.inspect(store.engine)
    return {table: {c["name"] for c in inspector.get_columns(table)} for table in inspector.get_table_names()}


def test_an_old_database_keeps_its_data_and_gains_the_new_columns(db_url, tmp_path):
    make_old_database(db_url)
    engine = sa.create_engine(db_url)
    with engine.begin() as connection:  # as if this index had been added to the models since
        connection.exec_driver_sql("DROP INDEX ix_images_project_status_id")
    engine.dispose()
    store = Store(db_url, tmp_path / "images")
    try:
        assert "ix_images_project_status_id" in {i["name"] for i in sa.inspect(store.engine).get_indexes("images")}
        for table in Base.metadata.sorted_tables:  # every column the models declare, e.g. jobs.skipped
            assert {c.name for c in table.columns} <= columns(store)[table.name], table.name
        job = store.get_job(1)
        assert (job.status, job.total, job.skipped, job.created_by) == (JobStatus.queued, 1, 0, "ana")
        assert store.get_annotation(1).rows == ROWS
        assert [r.job_id for r in store.history(1)] == [1]
        assert store.get_prediction(2, "m0").elapsed_ms == 1.5
        with store.engine.connect() as connection:
            assert connection.execute(sa.text("SELECT name, token_revoked_at FROM users")).all() == [("ana", None)]
        # a job of today runs on the old project: the old one is finished first, then a new one is queued
        store.set_job_status(job.id, JobStatus.done)
        assert store.get_job(job.id).skipped == 1  # it never got to its image
        assert store.create_job(2, PrelabelRequest(), "ana", "m1").id == 2
        store.delete_project(2)  # the newest project, image and job: their ids are not given again
        pid = store.create_project(ProjectCreate(name="after")).id
        iid = store.add_image(pid, "c.png", png(3)).id
        assert (pid, iid, store.create_job(pid, PrelabelRequest(), "ana", "m1").id) == (3, 3, 3)
    finally:
        store.close()
    reopened = Store(db_url, tmp_path / "images")  # a second start has nothing left to upgrade
    reopened.close()


def test_a_column_is_added_with_its_default_or_refused_with_a_reason(db_url):
    engine = make_engine(db_url)
    try:
        with engine.begin() as connection:
            connection.exec_driver_sql("CREATE TABLE gadgets (id INTEGER PRIMARY KEY, name VARCHAR(20))")
            connection.exec_driver_sql("INSERT INTO gadgets (id, name) VALUES (1, 'old')")
        models = sa.MetaData()
        sa.Table("gadgets", models, sa.Column("id", sa.Integer, primary_key=True), sa.Column("name", sa.String(20)),
                 sa.Column("count", sa.Integer, nullable=False, default=3), sa.Column("note", sa.Text),
                 sa.Column("kind", sa.String(8), nullable=False, server_default="plain"))
        assert upgrade(engine, models) == ["added column gadgets.count", "added column gadgets.note",
                                           "added column gadgets.kind"]
        with engine.connect() as connection:
            assert connection.exec_driver_sql("SELECT * FROM gadgets").all() == [(1, "old", 3, None, "plain")]
        assert upgrade(engine, models) == []
        sa.Table("gadgets", models, sa.Column("size", sa.Integer, nullable=False), extend_existing=True)
        with pytest.raises(MigrationError, match="gadgets.size: existing rows need a value"):
            upgrade(engine, models)
        assert "size" not in {c["name"] for c in sa.inspect(engine).get_columns("gadgets")}
    finally:
        engine.dispose()


def sqlite_schema(path) -> tuple[dict, set]:
    """Each table's columns (name, type, not null, primary key) and every (table, index) pair."""
    with sqlite3.connect(path) as connection:
        tables = [name for (name,) in connection.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name != 'sqlite_sequence'")]
        shape = {t: {r[1:4] + r[5:] for r in connection.execute(f"PRAGMA table_info({t})")} for t in tables}
        indexes = set(connection.execute("SELECT tbl_name, name FROM sqlite_master WHERE type = 'index'"))
    return shape, indexes


def test_an_old_sqlite_database_is_rebuilt_with_autoincrement(tmp_path):
    old = tmp_path / "old.db"
    make_old_database(f"sqlite:///{old}")
    fresh = Store(f"sqlite:///{tmp_path / 'fresh.db'}", tmp_path / "images")
    fresh.close()
    store = Store(f"sqlite:///{old}", tmp_path / "images")
    try:
        with store.engine.connect() as connection:
            definitions = dict(connection.exec_driver_sql("SELECT name, sql FROM sqlite_master").all())
            sequence = dict(connection.exec_driver_sql("SELECT name, seq FROM sqlite_sequence").all())
            assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1  # back on after the rebuild
            with pytest.raises(sa.exc.IntegrityError):  # and enforced: no image of a project that is not there
                connection.exec_driver_sql(
                    "INSERT INTO images (project_id, filename, width, height, sha256, extension, size_bytes, "
                    "status, version, created_at) VALUES (99, 'x', 1, 1, 'x', '.png', 1, 'unlabeled', 0, 'now')")
        assert all("AUTOINCREMENT" in definitions[t.name] for t in Base.metadata.sorted_tables)
        assert {k: sequence[k] for k in ("users", "projects", "images", "jobs", "revisions")} == {
            "users": 1, "projects": 2, "images": 2, "jobs": 1, "revisions": 1}
        assert sqlite_schema(old) == sqlite_schema(tmp_path / "fresh.db")  # the tables a fresh store makes
        # the one-active-job index came back with its table: a second active job is refused
        job_columns = ("kind, project_id, status, done, total, errors, error_messages, params, cursor_image_id, "
                       "last_image_id, created_at, updated_at")
        with pytest.raises(sa.exc.IntegrityError), store.engine.begin() as connection:
            connection.exec_driver_sql(f"INSERT INTO jobs ({job_columns}) SELECT {job_columns} FROM jobs")
        with store.engine.begin() as connection:  # the rebuilt tables' ON DELETE actions still fire
            connection.exec_driver_sql("DELETE FROM jobs")
            assert connection.exec_driver_sql("SELECT job_id FROM revisions").all() == [(None,)]
            connection.exec_driver_sql("DELETE FROM projects WHERE id = 1")
            assert connection.exec_driver_sql("SELECT count(*) FROM revisions").scalar() == 0
    finally:
        store.close()


def test_an_interrupted_upgrade_leaves_the_old_database_as_it_was(tmp_path):
    """Interrupt the upgrade after n steps of SQLite's virtual machine, for ever larger n: each try leaves the
    database exactly as it was before the upgrade or after a whole one, never in between."""
    original, upgraded = tmp_path / "old.db", tmp_path / "upgraded.db"
    make_old_database(f"sqlite:///{original}")
    shutil.copy(original, upgraded)
    engine = make_engine(f"sqlite:///{upgraded}")
    upgrade(engine)
    engine.dispose()
    before, after = dump(original), dump(upgraded)
    assert before != after
    interrupted, steps = 0, 50
    while True:
        attempt = tmp_path / f"attempt-{steps}.db"
        shutil.copy(original, attempt)
        engine = make_engine(f"sqlite:///{attempt}")
        calls = {"n": 0}

        def interrupt_once(limit=steps, calls=calls) -> int:
            calls["n"] += 1
            return 1 if calls["n"] == limit else 0  # non-zero: SQLite stops the statement ("interrupted")

        event.listen(engine, "connect", lambda dbapi, _: dbapi.set_progress_handler(interrupt_once, 1))
        try:
            upgrade(engine)
        except sa.exc.OperationalError as error:
            assert "interrupted" in str(error)
            interrupted += 1
        else:
            break
        finally:
            engine.dispose()
        assert dump(attempt) in (before, after), f"interrupted after {steps} steps"
        steps = int(steps * 1.5)
    assert interrupted >= 8  # the interruptions fell all along the upgrade, not only before it began
    assert dump(attempt) == after


def dump(path) -> list[str]:
    with sqlite3.connect(path) as connection:
        return list(connection.iterdump())


# ------------------------------------------------------------------------------------------------
# Image files on a live server


def test_image_files_are_cached_by_content_not_by_id(admin):
    pid = admin.post("/api/projects", json={"name": "cache"}).json()["id"]
    files = {"a.png": png(11), "b.png": png(12)}
    first, second = admin.post(f"/api/projects/{pid}/images",
                               files=[("files", (n, d, "image/png")) for n, d in files.items()]).json()
    by_content = admin.get(f"/api/images/{first['id']}/file/{first['sha256']}")
    assert by_content.status_code == 200 and by_content.content == files["a.png"]
    assert by_content.headers["cache-control"] == "private, max-age=31536000, immutable"
    assert by_content.headers["content-type"] == "image/png"
    wrong = admin.get(f"/api/images/{first['id']}/file/{second['sha256']}")  # another image's bytes: not here
    assert wrong.status_code == 404 and wrong.json()["detail"].startswith("sha256: ")
    by_id = admin.get(f"/api/images/{first['id']}/file")
    assert by_id.status_code == 200 and by_id.content == files["a.png"]
    assert by_id.headers["cache-control"] == "no-cache"
    assert by_id.headers["etag"] == f'"{first["sha256"]}"'
    revalidated = admin.get(f"/api/images/{first['id']}/file", headers={"If-None-Match": by_id.headers["etag"]})
    assert revalidated.status_code == 304 and revalidated.content == b""
    stale = admin.get(f"/api/images/{second['id']}/file", headers={"If-None-Match": by_id.headers["etag"]})
    assert stale.status_code == 200 and stale.content == files["b.png"]  # another image's tag: its own bytes
