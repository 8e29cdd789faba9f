"""Every error the API returns is `{"detail": "<field>: <reason>"}` (plus structured extras).

Domain exceptions from the store, the row fitter and the file formats are mapped to HTTP statuses
here once, so routes stay thin and no route can forget one.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from annotations.formats import FormatError
from annotations.images import ImageRejected
from annotations.rows import RowError
from annotations.store import Duplicate, HeldByOther, JobBusy, NotFound, VersionConflict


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
    ImageRejected: (422, ""),  # its message already names the field: "files[1] (x.png): truncated PNG"
    RowError: (422, ""),  # "rows[3]: needs at least 2 distinct points, got 1"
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


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(VersionConflict, version_conflict)
    app.add_exception_handler(JobBusy, job_busy)
    for error_type in PLAIN_ERRORS:
        app.add_exception_handler(error_type, plain_error)
