"""`rowdetr models list|import|export`: the server's model registry from the command line.

They work on the data folder (or --db) a server uses, with or without that server running: the
registry is in its database and its checkpoints in <data>/models, where `POST /api/models` and
training jobs put theirs. Imports are checked as the API checks an upload (annotations.model_files).
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

from rowdetr.cli import CliError

#: The metrics a table row shows, before -> after training where both are known.
SHOWN_METRICS = (("crda", "CRDA"), ("tusimple_f1", "F1"))
HASH_CHARS = 12  # of the SHA-256: enough to tell files apart at a glance


@contextlib.contextmanager
def opened_registry(args: argparse.Namespace) -> Iterator:
    """The registry of --data / --db; its refusals (an unknown version, a bad file) become one-line CLI errors."""
    from annotations.model_files import ModelFileRefused
    from annotations.registry import ModelRegistry

    from .cli import opened_store

    with opened_store(args) as store:
        try:
            yield ModelRegistry(store.engine, Path(args.data) / "models")
        except ModelFileRefused as error:
            raise CliError(str(error)) from error


def metrics_text(metrics: dict | None) -> str:
    """'CRDA 0.47->0.55 F1 0.60->0.71' from a record's {"before": {...}, "after": {...}}; '-' if none."""
    before, after = (metrics or {}).get("before") or {}, (metrics or {}).get("after") or {}
    parts = []
    for key, label in SHOWN_METRICS:
        if key in after and key in before:
            parts.append(f"{label} {before[key]:.2f}->{after[key]:.2f}")
        elif key in after:
            parts.append(f"{label} {after[key]:.2f}")
    return " ".join(parts) or "-"


def run_models_list(args: argparse.Namespace) -> None:
    with opened_registry(args) as registry:
        models = registry.list()
    if not models:
        print("no models registered (a server registers its own at start; `rowdetr models import CKPT` adds one)")
        return
    table = [("version", "parent", "created", "source", "sha256", "metrics")]
    table += [(m.model_version, m.parent_version or "-", f"{m.created_at:%Y-%m-%d %H:%M}", m.source.value,
               m.sha256[:HASH_CHARS], metrics_text(m.metrics)) for m in models]
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]) - 1)]
    for row in table:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=False)) + "  " + row[-1])


def run_models_import(args: argparse.Namespace) -> None:
    from annotations.model_files import import_checkpoint

    path = Path(args.checkpoint)
    if not path.is_file():
        raise CliError(f"{path}: no such checkpoint file")
    with opened_registry(args) as registry:
        known = {m.model_version for m in registry.list()}
        with open(path, "rb") as data:
            info = import_checkpoint(registry, data, str(path), created_by=None)
    state = "already registered" if info.model_version in known else "registered"
    print(f"{info.model_version}: {state} (sha256 {info.sha256[:HASH_CHARS]}) from {path}")


def run_models_export(args: argparse.Namespace) -> None:
    from annotations.model_files import export_checkpoint

    with opened_registry(args) as registry:
        written = export_checkpoint(registry, args.version, Path(args.out))
    print(f"{args.version}: written to {written}")


def add_models_commands(commands: argparse._SubParsersAction,
                        data_options: Callable[[argparse.ArgumentParser], None]) -> None:
    models = commands.add_parser("models", help="the server's model registry: list, import, export checkpoints")
    models_commands = models.add_subparsers(dest="models_command", required=True)
    listing = models_commands.add_parser("list", help="every registered model: version, parent, created, hash, "
                                                      "metrics")
    data_options(listing)
    listing.set_defaults(handler=run_models_list)
    importing = models_commands.add_parser("import", help="register a checkpoint (refused unless it is a whole "
                                                          "RowDetr checkpoint)")
    importing.add_argument("checkpoint", metavar="CKPT")
    data_options(importing)
    importing.set_defaults(handler=run_models_import)
    exporting = models_commands.add_parser("export", help="copy a registered model's checkpoint out")
    exporting.add_argument("version", metavar="VERSION")
    exporting.add_argument("out", metavar="OUT", help="a file, or a folder to write VERSION.pt in")
    data_options(exporting)
    exporting.set_defaults(handler=run_models_export)
