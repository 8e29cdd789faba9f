"""Every error the API returns is `{"detail": "<field>: <reason>"}` (plus structured extras).

Domain exceptions from the store, the row fitter and the file formats are mapped to HTTP statuses
here once, so routes stay thin and no route can forget one.
"""

from __future__ import annotations

import errno
import logging

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError

from annotations.formats import FormatError
from annotations.images import ImageRejected
from annotations.pins import PinError
from annotations.provenance import ProvenanceError
from annotations.rows import RowError
from annotations.store import Duplicate, HeldByOther, JobBusy, NotFound, ReviewLocked, VersionConflict


def _location(loc: tuple) -> str:
    """('body', 'rows', 0, 'points') -> 'rows[0].points' (the request part is dropped for bodies)."""
    parts = list(loc[1:] if loc and loc[0] == "body" else loc)
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "body"


def _reason(error: dict) -> str:
    message = str(error.get("msg", "invalid"))
    if error.get("type") == "extra_forbidden":
        return "unknown field"
    return message.removeprefix("Value error, ")


async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = exc.errors()
    detail = "; ".join(f"{_location(tuple(e.get('loc', ())))}: {_reason(e)}" for e in errors)
    clean = [{"loc": list(e.get("loc", ())), "msg": _reason(e), "type": e.get("type")} for e in errors]
    return JSONResponse(status_code=422, content={"detail": detail, "errors": jsonable_encoder(clean)})


#: Errors whose message is the whole answer: (status, prefix naming the request field).
PLAIN_ERRORS: dict[type[Exception], tuple[int, str]] = {
    NotFound: (404, ""),
    Duplicate: (409, ""),
    HeldByOther: (409, ""),
    ReviewLocked: (403, ""),  # "status: image 5 is reviewed; only a reviewer or an admin may change it (...)"
    ImageRejected: (422, ""),  # its message already names the field: "files[1] (x.png): truncated PNG"
    RowError: (422, ""),  # "rows[3]: needs at least 2 distinct points, got 1"
    ProvenanceError: (422, ""),  # "rows[2].source: the server made no such prediction for this image; ..."
    PinError: (422, ""),  # "pins[0].x: 900 lies outside the 640x480 image (0 to 640)"
    FormatError: (422, "file: "),
}


async def plain_error(request: Request, exc: Exception) -> JSONResponse:
    code, prefix = next(v for cls, v in PLAIN_ERRORS.items() if isinstance(exc, cls))
    return JSONResponse(status_code=code, content={"detail": f"{prefix}{exc}"})


async def version_conflict(request: Request, exc: VersionConflict) -> JSONResponse:
    current = exc.current
    return JSONResponse(status_code=409, content={
        "detail": f"version conflict: the annotation is at version {current.version} "
                  f"(saved by {current.updated_by}); reload it and apply your edit again",
        "current_version": current.version,
        "current": jsonable_encoder(current),
    })


async def job_busy(request: Request, exc: JobBusy) -> JSONResponse:
    return JSONResponse(status_code=409, content={
        "detail": f"project {exc.job.project_id} already has {exc.job.kind} job {exc.job.id} "
                  f"({exc.job.status.value}, {exc.job.done}/{exc.job.total})",
        "job": jsonable_encoder(exc.job),
    })


# ------------------------------------------------------------------------------------------------
# The disk or the database failing under a request: the client did nothing wrong and may retry later.
# Answered here, not by the server's catch-all, which sends a plain-text 500 and resets the keep-alive
# connection, so that the browser's next request on it fails too. Each store write is one transaction
# and each image file is written to a temporary name first, so a failed write leaves nothing behind.

log = logging.getLogger("rowdetr.server")

DISK_FULL = (507, "storage: the server's disk is full, so this was not stored; try again once space is freed")
UNAVAILABLE = (503, "storage: the server's database or disk is read-only or unavailable, so this was not "
                    "stored; try again later")
FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
UNAVAILABLE_ERRNOS = frozenset({errno.EROFS, errno.EIO})
# SQLite result-code names (sqlite3's `sqlite_errorname`, extended codes start with these) and PostgreSQL
# SQLSTATE prefixes: disk full; read-only (a file system remounted read-only reports an I/O error to
# connections opened before), locked, cannot open, read-only transaction, connection lost, out of
# resources, server shutting down.
SQLITE_FULL, PG_FULL = ("SQLITE_FULL",), ("53100",)
SQLITE_UNAVAILABLE = ("SQLITE_READONLY", "SQLITE_IOERR", "SQLITE_CANTOPEN", "SQLITE_BUSY", "SQLITE_LOCKED")
PG_UNAVAILABLE = ("25006", "08", "53", "57P")


def storage_failure(exc: Exception) -> tuple[int, str] | None:
    """(status, detail) for a full or unavailable disk or database under `exc`; None for any other error."""
    if isinstance(exc, DBAPIError):
        name = getattr(exc.orig, "sqlite_errorname", None) or ""
        state = getattr(exc.orig, "sqlstate", None) or ""
        if name.startswith(SQLITE_FULL) or state.startswith(PG_FULL):
            return DISK_FULL
        if name.startswith(SQLITE_UNAVAILABLE) or state.startswith(PG_UNAVAILABLE) or exc.connection_invalidated:
            return UNAVAILABLE
    elif isinstance(exc, OSError):
        if exc.errno in FULL_ERRNOS:
            return DISK_FULL
        if exc.errno in UNAVAILABLE_ERRNOS:
            return UNAVAILABLE
    return None


async def storage_error(request: Request, exc: Exception) -> JSONResponse:
    """507 or 503 for a storage failure; any other database or OS error is a 500, in JSON too."""
    failure = storage_failure(exc)
    if failure is None:
        log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return JSONResponse(status_code=500, content={"detail": "server: internal error (see the server's log)"})
    code, detail = failure
    log.warning("%s %s answered %d: %s", request.method, request.url.path, code, exc)
    return JSONResponse(status_code=code, content={"detail": detail})


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(VersionConflict, version_conflict)
    app.add_exception_handler(JobBusy, job_busy)
    for error_type in PLAIN_ERRORS:
        app.add_exception_handler(error_type, plain_error)
    app.add_exception_handler(DBAPIError, storage_error)
    app.add_exception_handler(OSError, storage_error)
