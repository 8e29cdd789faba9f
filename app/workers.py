"""`rowdetr serve --workers N`: N server processes on one port, over one PostgreSQL database.

uvicorn's own supervisor runs them: it binds the port once and hands the socket to each worker (the
kernel spreads connections between them), and starts a worker again if one dies. That is sturdier than
N independent processes sharing the port with SO_REUSEPORT, which would each need their own restart
and shutdown handling. Each worker builds the app from an import string (uvicorn spawns fresh
interpreters), so the settings `rowdetr serve` parsed reach it through one environment variable.

The database is made ready once, in the supervisor, before any worker starts: tables created or
upgraded, the admin token set (a generated one printed once), the demo project seeded, the row fit's
kernels compiled. The workers then find everything in place and race for nothing at start-up.
Everything shared between them lives in the database: job leases (annotations.leases), annotation
versions, sessions and tokens (read on every request), each project's active model.
"""

from __future__ import annotations

import dataclasses
import json
import os

from sqlalchemy.engine import make_url
from starlette.types import ASGIApp

from .config import Settings

SETTINGS_VARIABLE = "ROWDETR_SERVE_SETTINGS"  # the parsed settings, as JSON, for each worker


class SingleProcessDatabase(ValueError):  # noqa: N818
    """`--workers` above 1 on a SQLite database."""


def check_workers(settings: Settings, workers: int) -> None:
    """Refuse several processes where the database cannot be shared by them (before anything starts)."""
    if workers < 1:
        raise SingleProcessDatabase(f"--workers {workers}: must be at least 1")
    if workers > 1 and make_url(settings.database_url).get_backend_name() == "sqlite":
        raise SingleProcessDatabase(
            f"--workers {workers}: the SQLite database serves one server process (it has one writer at a time, "
            f"and a restarted server takes over its jobs at once, which only one process may do); run without "
            f"--workers, or use PostgreSQL: --db postgresql://USER:PASSWORD@HOST/DATABASE")


def settings_for_workers(settings: Settings) -> str:
    """The settings as the environment variable's JSON; the admin token stays in ROWDETR_ADMIN_TOKEN only."""
    values = dataclasses.asdict(settings)
    values.pop("admin_token")
    return json.dumps(values, default=str)


def worker_server() -> ASGIApp:
    """What each worker serves (uvicorn's factory): the app of the settings its supervisor parsed."""
    from .cli import tune_process
    from .main import create_server

    values = json.loads(os.environ[SETTINGS_VARIABLE])
    values["allowed_hosts"] = tuple(values["allowed_hosts"])
    return tune_process(create_server(Settings(**values)))


def prepare_database(settings: Settings) -> None:
    """What every worker's start would otherwise do at the same moment: done here once, in order."""
    from annotations.store import Store
    from rowdetr import compiled

    from .bootstrap import ensure_admin, seed_demo_project

    settings.check_secrets()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    store = Store(settings.database_url, settings.image_dir, max_bytes=settings.max_upload_bytes,
                  max_pixels=settings.max_pixels)
    try:
        new_token = ensure_admin(store, settings)
        if new_token:
            print(f"admin token (shown once): {new_token}\nlog in: {settings.public_url}/#token={new_token}",
                  flush=True)
        seed_demo_project(store, settings)
    finally:
        store.close()
    compiled.warm_up()
