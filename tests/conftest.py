"""Test settings shared by every test module."""

import contextlib
import os
import secrets
import time
from collections.abc import Iterator

import pytest
import sqlalchemy as sa
from hypothesis import settings
from live_server import LiveServer
from sqlalchemy.pool import NullPool

# Property tests run 60 examples each by default (fast enough for every commit);
# `pytest --hypothesis-profile=thorough` runs 800.
settings.register_profile("default", max_examples=60, deadline=None)
settings.register_profile("thorough", max_examples=800, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


# ------------------------------------------------------------------------------------------------
# Databases: every store test runs on SQLite and on PostgreSQL.

POSTGRES_ADMIN_URL = os.environ.get("ROWDETR_TEST_POSTGRES",
                                    "postgresql+psycopg://rowdetr:rowdetr@127.0.0.1:5432/postgres")


@contextlib.contextmanager
def postgres_database() -> Iterator[str]:
    """The URL of a throw-away PostgreSQL database, dropped afterwards; a failure (not a skip) where PostgreSQL
    is not reachable: these tests are the only ones of the PostgreSQL path."""
    admin_url = sa.make_url(POSTGRES_ADMIN_URL)
    admin = sa.create_engine(admin_url, isolation_level="AUTOCOMMIT", poolclass=NullPool,
                             connect_args={"connect_timeout": 5})
    name = f"rowdetr_test_{secrets.token_hex(6)}"
    unreachable = None
    try:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'CREATE DATABASE "{name}"')
    except sa.exc.OperationalError as error:
        unreachable = str(error.orig).strip()
    if unreachable is not None:
        pytest.fail(f"PostgreSQL is not reachable at {admin_url} ({unreachable}): run `bash scripts/services.sh` "
                    f"(or point ROWDETR_TEST_POSTGRES at a server where the role may CREATE DATABASE)", pytrace=False)
    try:
        yield admin_url.set(database=name).render_as_string(hide_password=False)
    finally:
        _drop_database(admin, name)
        admin.dispose()


def _drop_database(admin: sa.Engine, name: str) -> None:
    """Drops a test database after ending the test role's own sessions on it. Not `WITH (FORCE)`: that also
    tries to end an autovacuum worker's session, which the role may not signal; a plain DROP makes autovacuum
    give way by itself."""
    for attempt in range(20):
        with admin.connect() as connection:
            connection.exec_driver_sql(
                "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                "WHERE datname = %(name)s AND usename = current_user AND pid <> pg_backend_pid()", {"name": name})
            try:
                connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}"')
                return
            except sa.exc.OperationalError:  # 55006 object_in_use: a terminated session is still closing
                if attempt == 19:
                    raise
        time.sleep(0.25)


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    """The URL of an empty database: a SQLite file, or a throw-away PostgreSQL database dropped afterwards."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'store.db'}"
        return
    with postgres_database() as url:
        yield url


# ------------------------------------------------------------------------------------------------
# Browser tests: pytest-playwright's fixtures use Debian's Chromium (tests/browser.py), never a download.

from browser import browser_type_launch_args  # noqa: E402, F401

# ------------------------------------------------------------------------------------------------
# A real `rowdetr serve` per test module (SQLite, demo model, 127.0.0.1), and its admin's client.


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    live = LiveServer(tmp_path_factory.mktemp("server") / "data").start()
    yield live
    live.stop()


@pytest.fixture(scope="module")
def admin(server):
    with server.client() as client:
        yield client


@pytest.fixture
def model(store):
    """The server's model service (the shipped demo model, one torch thread) over the test's `store`."""
    from app.model_service import ModelService
    from rowdetr.weights import default_checkpoint

    model = ModelService(default_checkpoint(), store, torch_threads=1)
    yield model
    model.close()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """$ROWDETR_CACHE_DIR for a module: ONNX files exported or quantized on first use go here (servers and
    commands the tests start inherit it)."""
    folder = tmp_path_factory.mktemp("rowdetr-cache")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("ROWDETR_CACHE_DIR", str(folder))
        yield folder
