"""The `rowdetr` command: the library's sub-commands plus the server's (`serve`, `users add`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from rowdetr import cli as library_cli
from rowdetr.cli import CliError

from .config import DEFAULT_DATA_DIR, Settings


def run_serve(args: argparse.Namespace) -> None:
    import uvicorn

    from .main import create_server

    if args.host not in ("127.0.0.1", "localhost", "::1") and not args.allow_remote:
        raise CliError(f"--host {args.host}: only loopback by default; add --allow-remote to listen on "
                       f"{args.host} (put TLS in front of it)")
    if args.prelabel_batch < 1:
        raise CliError(f"--prelabel-batch {args.prelabel_batch}: must be at least 1")
    if args.model is not None and not Path(args.model).is_file():
        raise CliError(f"--model {args.model}: no such file")
    settings = Settings(data_dir=Path(args.data), db_url=args.db, model_path=args.model,
                        seed_demo=not args.no_demo, public_url=f"http://{args.host}:{args.port}",
                        torch_threads=args.threads, prelabel_batch=args.prelabel_batch)
    # Access lines are logged at info: below that level uvicorn would still format each one's fields.
    access_log = args.log_level.lower() in ("trace", "debug", "info")
    uvicorn.run(create_server(settings), host=args.host, port=args.port, log_level=args.log_level,
                access_log=access_log)


def run_users_add(args: argparse.Namespace) -> None:
    from annotations.schemas import Role
    from annotations.store import Duplicate, Store

    try:
        role = Role(args.role)
    except ValueError:
        raise CliError(f"--role {args.role}: choose one of {', '.join(r.value for r in Role)}") from None
    settings = Settings(data_dir=Path(args.data), db_url=args.db)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    store = Store(settings.database_url, settings.image_dir)
    try:
        created = store.add_user(args.name, role)
    except Duplicate as error:
        raise CliError(str(error)) from error
    finally:
        store.close()
    print(f"user {created.user.name} ({created.user.role.value}) token: {created.token}")


def add_server_commands(commands: argparse._SubParsersAction) -> None:
    def data_options(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--data", default=str(DEFAULT_DATA_DIR),
                            help=f"data folder: SQLite database and image files (default ./{DEFAULT_DATA_DIR})")
        parser.add_argument("--db", help="database URL instead of the data folder's SQLite file, e.g. "
                                         "postgresql+psycopg://user:password@127.0.0.1/rowdetr")

    serve = commands.add_parser("serve", help="run the labeling server (API at /docs)")
    data_options(serve)
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--model", help="checkpoint (default: the shipped demo model)")
    serve.add_argument("--no-demo", action="store_true", help="do not seed a demo project on first start")
    serve.add_argument("--threads", type=int, help="torch threads for the model")
    serve.add_argument("--prelabel-batch", type=int, default=8, help="images per model batch in pre-label jobs")
    serve.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --host")
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(handler=run_serve)

    users = commands.add_parser("users", help="manage users")
    users_commands = users.add_subparsers(dest="users_command", required=True)
    add = users_commands.add_parser("add", help="add a user and print their token")
    add.add_argument("name")
    add.add_argument("--role", default="labeler", help="admin, reviewer or labeler")
    data_options(add)
    add.set_defaults(handler=run_users_add)


def main(argv: Sequence[str] | None = None) -> int:
    return library_cli.main(argv, extend=add_server_commands)


if __name__ == "__main__":
    sys.exit(main())
