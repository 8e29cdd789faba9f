"""The `rowdetr` command: the library's sub-commands plus the server's (`serve`, `users add`)."""

from __future__ import annotations

import argparse
import contextlib
import copy
import gc
import importlib.util
import logging
import os
import re
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rowdetr import cli as library_cli
from rowdetr.cli import CliError
from rowdetr.predictors import CLASSICAL

if TYPE_CHECKING:
    from annotations.store import Store

from . import workers
from .config import DEFAULT_DATA_DIR, Settings, WeakSecret, default_torch_threads
from .models_cli import add_models_commands

HOURS, DAYS = 3600.0, 24 * 3600.0
SECRET_IN_QUERY = re.compile(r"([?&]token=)[^&\s\"]*")


class RedactTokens(logging.Filter):
    """Access-log lines keep no token: an old login link's `?token=` is written as `?token=***`."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(SECRET_IN_QUERY.sub(r"\1***", a) if isinstance(a, str) else a for a in record.args)
        return True


def run_serve(args: argparse.Namespace) -> None:
    import uvicorn

    try:  # first: a refusal costs no model load
        workers.check_workers(Settings(data_dir=Path(args.data), db_url=args.db), args.workers)
    except workers.SingleProcessDatabase as error:
        raise CliError(str(error)) from None
    from .main import create_server

    if args.host not in ("127.0.0.1", "localhost", "::1") and not args.allow_remote:
        raise CliError(f"--host {args.host}: only loopback by default; add --allow-remote to listen on "
                       f"{args.host} (put TLS in front of it)")
    if args.allow_remote and not args.allowed_host:
        raise CliError("--allow-remote: name the host names clients use with --allowed-host NAME (repeatable), "
                       "so that a page whose DNS name points at this machine cannot reach the server")
    if args.session_idle_hours <= 0 or args.session_max_days <= 0:
        raise CliError("--session-idle-hours and --session-max-days must be positive")
    if args.token_cache_seconds < 0:
        raise CliError(f"--token-cache-seconds {args.token_cache_seconds}: must be at least 0")
    if args.prelabel_batch < 1:
        raise CliError(f"--prelabel-batch {args.prelabel_batch}: must be at least 1")
    if args.threads < 1:
        raise CliError(f"--threads {args.threads}: must be at least 1")
    if args.job_lease <= 0:
        raise CliError(f"--job-lease {args.job_lease}: must be positive")
    if args.model not in (None, CLASSICAL) and not Path(args.model).is_file():
        raise CliError(f"--model {args.model}: no such checkpoint file (or {CLASSICAL!r} for the training-free "
                       "detector)")
    library_cli.check_runtime(args)
    settings = Settings(data_dir=Path(args.data), db_url=args.db, model_path=args.model,
                        seed_demo=not args.no_demo, public_url=f"http://{args.host}:{args.port}",
                        torch_threads=args.threads, prelabel_batch=args.prelabel_batch, refine=args.refine,
                        field_prior=args.field_prior, runtime=args.runtime, with_classical=args.with_classical)
    settings.host, settings.allow_remote = args.host, args.allow_remote
    settings.allowed_hosts = tuple(args.allowed_host)
    settings.session_idle_seconds = args.session_idle_hours * HOURS
    settings.session_max_seconds = args.session_max_days * DAYS
    settings.token_cache_seconds = args.token_cache_seconds
    settings.job_lease_seconds = args.job_lease
    from .ray_prelabel import parse_prelabel_backend

    try:
        settings.prelabel_ray = parse_prelabel_backend(args.prelabel_backend)
    except ValueError as error:
        raise CliError(f"--prelabel-backend {error}") from None
    if settings.prelabel_ray is not None and importlib.util.find_spec("ray") is None:
        raise CliError(f"--prelabel-backend {args.prelabel_backend}: needs Ray: pip install 'rowdetr[ray]'")
    try:
        settings.check_secrets()
    except WeakSecret as error:
        raise CliError(str(error)) from None
    # Access lines are logged at info: below that level uvicorn would still format each one's fields.
    access_log = args.log_level.lower() in ("trace", "debug", "info")
    if args.workers == 1:
        uvicorn.run(tune_process(create_server(settings)), host=args.host, port=args.port,
                    log_level=args.log_level, access_log=access_log, log_config=_log_config())
        return
    workers.prepare_database(settings)
    os.environ[workers.SETTINGS_VARIABLE] = workers.settings_for_workers(settings)
    uvicorn.run("app.workers:worker_server", factory=True, workers=args.workers, host=args.host, port=args.port,
                log_level=args.log_level, access_log=access_log, log_config=_log_config())


#: How long a thread may hold the GIL before another may take it (CPython's default is 5 ms).
GIL_SWITCH_INTERVAL_S = 0.0005


def tune_process(app: ASGIApp) -> ASGIApp:
    """`app` for a process that is only this server: its start-up objects frozen, a shorter GIL switch.

    Settings of the whole process, so `rowdetr serve` makes them and not the app (tests and other hosts
    start apps in processes of their own). Torch releases the GIL inside each operator and takes it back
    between them; with another thread running Python (a job's writes, a request) the model thread would
    wait up to the switch interval after every operator. Everything made at start (torch, the model, the
    app) lives as long as the server: frozen, the collector's full passes no longer walk it.
    """
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)

    async def tuned(scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "lifespan":
            await app(scope, receive, send)
            return

        async def started(message: Message) -> None:
            if message["type"] == "lifespan.startup.complete":
                gc.collect()
                gc.freeze()
            await send(message)

        await app(scope, receive, started)

    return tuned


def run_ls_backend(args: argparse.Namespace) -> None:
    """The Label Studio ML backend alone, on its own port (Label Studio is given http://HOST:PORT)."""
    import uvicorn
    from starlette.middleware.trustedhost import TrustedHostMiddleware

    from .ls_backend import LOOPBACK_NAMES, Options, create_ls_app

    options = Options.from_environment(remote=args.host not in LOOPBACK_NAMES)
    if options.remote and options.basic_auth is None:
        raise CliError(f"--host {args.host}: beyond loopback the backend needs basic auth; set ROWDETR_LS_USER and "
                       "ROWDETR_LS_PASSWORD (and the same in Label Studio's model settings)")
    if args.model not in (None, CLASSICAL) and not Path(args.model).is_file():
        raise CliError(f"--model {args.model}: no such checkpoint file (or {CLASSICAL!r})")
    library_cli.check_runtime(args)
    settings = Settings(data_dir=Path(args.data), db_url=args.db, model_path=args.model, torch_threads=args.threads,
                        refine=args.refine, field_prior=args.field_prior, runtime=args.runtime,
                        with_classical=args.with_classical)
    # A page whose DNS name was rebound to this machine must not reach the backend: Host is checked.
    hosts = [*LOOPBACK_NAMES, args.host, *args.allowed_host]
    app = TrustedHostMiddleware(create_ls_app(settings, options), allowed_hosts=hosts)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)


def run_ls_config(args: argparse.Namespace) -> None:
    from annotations.label_studio import CONFIG_TEMPLATE

    print(CONFIG_TEMPLATE.read_text(encoding="utf-8"), end="")


def _log_config() -> dict:
    """uvicorn's own logging set-up, with tokens redacted from its access lines."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_tokens"] = {"()": RedactTokens}
    config["loggers"]["uvicorn.access"]["filters"] = ["redact_tokens"]
    return config


@contextlib.contextmanager
def opened_store(args: argparse.Namespace) -> Iterator[Store]:
    """The store of --data / --db, closed afterwards; the store's own refusals become one-line CLI errors."""
    from annotations.store import Store, StoreError

    settings = Settings(data_dir=Path(args.data), db_url=args.db)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    store = Store(settings.database_url, settings.image_dir)
    try:
        yield store
    except StoreError as error:  # NotFound, Duplicate: "user 'ana' does not exist"
        raise CliError(str(error)) from error
    finally:
        store.close()


def run_users_add(args: argparse.Namespace) -> None:
    """Add a user (printing their token once), or give an existing user more projects."""
    from annotations.schemas import Role

    try:
        role = Role(args.role)
    except ValueError:
        raise CliError(f"--role {args.role}: choose one of {', '.join(r.value for r in Role)}") from None
    with opened_store(args) as store:
        projects = {p.name: p.id for p in store.list_projects()}
        for name in args.project:
            if name not in projects and not (name.isdigit() and int(name) in projects.values()):
                raise CliError(f"--project {name}: no such project (projects: {', '.join(projects) or 'none'})")
        existing = {u.name for u in store.list_users()}
        if args.name in existing and not args.project:
            raise CliError(f"user {args.name!r} already exists (add --project P to give them a project, or "
                           f"`rowdetr users new-token {args.name}`)")
        if args.name not in existing:
            created = store.add_user(args.name, role)
            print(f"user {created.user.name} ({created.user.role.value}) token: {created.token}")
            print(f"log in: {login_link(args.url, created.token)}")
        for name in args.project:
            member = store.set_member(projects.get(name) or int(name), args.name, role)
            print(f"user {args.name} is a {member.role.value} of project {name}")


def run_users_revoke(args: argparse.Namespace) -> None:
    """Revoke a user's token and end their sessions: every server refuses them from the next request."""
    with opened_store(args) as store:
        user = store.revoke_token(args.name)
    print(f"user {user.name}: token revoked and sessions ended (`rowdetr users new-token {user.name}` gives a new one)")


def run_users_new_token(args: argparse.Namespace) -> None:
    with opened_store(args) as store:
        created = store.new_token(args.name)
    print(f"user {created.user.name} ({created.user.role.value}) token: {created.token}")
    print(f"log in: {login_link(args.url, created.token)}")


def login_link(server_url: str, token: str) -> str:
    """The link that opens the login form with the token filled in (the fragment never reaches a server)."""
    return f"{server_url.rstrip('/')}/#token={token}"


def run_users_list(args: argparse.Namespace) -> None:
    with opened_store(args) as store:
        for user in store.list_users():
            state = f"revoked {user.token_revoked_at:%Y-%m-%d %H:%M}" if user.token_revoked_at else "token active"
            print(f"{user.name}\t{user.role.value}\t{state}\t{store.count_sessions(user.id)} sessions")


def add_server_commands(commands: argparse._SubParsersAction) -> None:
    def data_options(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--data", default=str(DEFAULT_DATA_DIR),
                            help=f"data folder: SQLite database and image files (default ./{DEFAULT_DATA_DIR})")
        parser.add_argument("--db", help="database URL instead of the data folder's SQLite file, e.g. "
                                         "postgresql+psycopg://user:password@127.0.0.1/rowdetr")

    def url_option(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--url", default="http://127.0.0.1:8000",
                            help="the server's address, for the printed login link (default http://127.0.0.1:8000)")

    serve = commands.add_parser("serve", help="run the labeling server (API at /docs)")
    data_options(serve)
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--model", help="checkpoint, or 'classical' for the training-free baseline detector "
                                       "(default: the shipped demo model)")
    serve.add_argument("--no-demo", action="store_true", help="do not seed a demo project on first start")
    library_cli.add_postprocess_arguments(serve)
    library_cli.add_runtime_argument(serve)
    serve.add_argument("--threads", type=int, default=default_torch_threads(),
                       help="torch (or ONNX Runtime) threads for the model (default: half the cores, at least 1: "
                            "%(default)s here); a smaller team stays fast beside other busy processes")
    serve.add_argument("--prelabel-batch", type=int, default=8, help="images per model batch in pre-label jobs")
    serve.add_argument("--prelabel-backend", default="model", metavar="model|ray[=ADDRESS]",
                       help="where pre-label jobs predict: the server's model thread (default), or Ray (needs "
                            "rowdetr[ray]): a local one, or the cluster at ADDRESS; rows are written here either way")
    serve.add_argument("--workers", type=int, default=1,
                       help="server processes on the port, each with its own model (more than 1 needs PostgreSQL)")
    serve.add_argument("--job-lease", type=float, default=30.0, metavar="SECONDS",
                       help="a job's lease: how soon another server process takes over the job of one that died "
                            "(default 30)")
    serve.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --host")
    serve.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                       help="a host name clients reach the server by (repeatable; needed with --allow-remote)")
    serve.add_argument("--session-idle-hours", type=float, default=12.0,
                       help="a browser session ends after this long without a request (default 12)")
    serve.add_argument("--session-max-days", type=float, default=7.0,
                       help="... and this long after its login, whatever the activity (default 7)")
    serve.add_argument("--token-cache-seconds", type=float, default=Settings.token_cache_seconds, metavar="S",
                       help="a token revoked by another server process or `rowdetr users` is refused within S "
                            "seconds (default 1; 0 reads every request's token from the database)")
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(handler=run_serve)

    backend = commands.add_parser("ls-backend", help="run the Label Studio ML backend alone (serve has it at /ls)")
    data_options(backend)
    backend.add_argument("--host", default="127.0.0.1",
                         help="beyond loopback it needs ROWDETR_LS_USER and ROWDETR_LS_PASSWORD (basic auth)")
    backend.add_argument("--port", type=int, default=9090)
    backend.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                         help="a further host name Label Studio reaches the backend by (repeatable)")
    backend.add_argument("--model", help="checkpoint, or 'classical' (default: the shipped demo model)")
    library_cli.add_postprocess_arguments(backend)
    library_cli.add_runtime_argument(backend)
    backend.add_argument("--threads", type=int, default=default_torch_threads(), help="torch threads for the model")
    backend.add_argument("--log-level", default="info")
    backend.set_defaults(handler=run_ls_backend)
    config = commands.add_parser("ls-config", help="print the Label Studio labeling config for crop rows")
    config.set_defaults(handler=run_ls_config)

    users = commands.add_parser("users", help="manage users")
    users_commands = users.add_subparsers(dest="users_command", required=True)
    add = users_commands.add_parser("add", help="add a user and print their token, or give them projects")
    add.add_argument("name")
    add.add_argument("--role", default="labeler", help="admin, reviewer or labeler (also their role in --project)")
    add.add_argument("--project", action="append", default=[], metavar="P",
                     help="a project (name or id) the user works in (repeatable)")
    data_options(add)
    url_option(add)
    add.set_defaults(handler=run_users_add)
    for name, handler, help_text in (
            ("revoke", run_users_revoke, "revoke a user's token and end their sessions at once"),
            ("new-token", run_users_new_token, "give a user a new token (the old one stops working)")):
        command = users_commands.add_parser(name, help=help_text)
        command.add_argument("name")
        data_options(command)
        if name == "new-token":
            url_option(command)
        command.set_defaults(handler=handler)
    listing = users_commands.add_parser("list", help="every user, their token's state and live sessions")
    data_options(listing)
    listing.set_defaults(handler=run_users_list)

    add_models_commands(commands, data_options)


def main(argv: Sequence[str] | None = None) -> int:
    return library_cli.main(argv, extend=add_server_commands)


if __name__ == "__main__":
    sys.exit(main())
