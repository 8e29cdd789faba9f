"""POST /api/fit answered in front of FastAPI, for the requests that succeed.

A tool that previews rows through the server (the browser fits locally, static/js/geometry.js) sends
a fit per few frames of a drag; sixteen of them at once send hundreds a second. The fit itself (compiled,
rowdetr/row_kernels.py) and its JSON are a few tenths of a millisecond on this machine; FastAPI's
middleware, routing and dependency solving around it cost ~0.5 ms more (health, a route that does
nothing, costs ~0.3 ms in-app, and uvicorn alone ~0.2 ms a request). `FastFit` wraps the whole FastAPI app
(uvicorn serves `FastFit(app)`, see `app.main.create_server`) and answers a fit that succeeds straight
from the request: user, body, fit, answer, with the same code the route uses (the user the guard in
front found, app/guard.py; `FitRequest`, `answer_fit`). Anything else, a missing token, a body that does not validate,
points that cannot be fitted, is handed on to the FastAPI route with its body replayed, so every error is
the route's own, in the API's one error format, and the route (app/routes/fit.py) is what /docs describes.
"""

from __future__ import annotations

from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from annotations.rows import answer_fit
from annotations.schemas import FitRequest, Role

from .responses import JSON_MEDIA_TYPE

FIT_PATH = "/api/fit"
FIT_ROLE = Role.labeler  # as the route's LabelerDep
#: A fit body this size or larger goes the long way (500 points of two long floats are ~25 kB).
MAX_FAST_BODY_BYTES = 256 * 1024
JSON_HEADERS = [(b"content-type", JSON_MEDIA_TYPE.encode())]


class FastFit:
    """`FastFit(app)`: the app's own ASGI callable with the fast path in front; other requests pass untouched.

    It stands outside FastAPI (not `app.add_middleware`), so a fit skips Starlette's error, body-limit
    and telemetry layers too: ~0.1 ms in an in-process probe, too little to show against this VM's noise
    in the server benchmark. The user is the one the request guard put in the request's state.
    """

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] != FIT_PATH or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        messages, body = await _read_body(receive, MAX_FAST_BODY_BYTES)
        answer = _answer(scope, body) if body is not None else None
        if answer is None:  # the route answers: an error, or a body too big to take here
            await self.app(scope, _replay(messages, receive), send)
            return
        await send({"type": "http.response.start", "status": 200,
                    "headers": [*JSON_HEADERS, (b"content-length", str(len(answer)).encode())]})
        await send({"type": "http.response.body", "body": answer})


def _answer(scope: Scope, body: bytes) -> bytes | None:
    """The JSON of a successful fit, or None where the route must answer (it gives the error)."""
    request = Request(scope)
    if not request.headers.get("content-type", "").startswith(JSON_MEDIA_TYPE):
        return None
    user = scope.get("state", {}).get("user")
    if user is None or user.role.rank < FIT_ROLE.rank:  # the route's own check gives the 401 or 403
        return None
    try:
        fit = FitRequest.model_validate_json(body)
        return answer_fit(fit).model_dump_json().encode()
    except Exception:  # a bad request (ValidationError, RowError) or a bug: the route answers it, in the
        return None  # API's error format or, for a bug, with the server's 500 and its log line


async def _read_body(receive: Receive, limit: int) -> tuple[list[Message], bytes | None]:
    """The messages read, and the whole body (None: it is `limit` bytes or more, or the client left)."""
    messages: list[Message] = []
    size = 0
    while True:
        message = await receive()
        messages.append(message)
        if message["type"] != "http.request":
            return messages, None
        size += len(message.get("body", b""))
        if size >= limit:
            return messages, None
        if not message.get("more_body", False):
            return messages, b"".join(m.get("body", b"") for m in messages)


def _replay(messages: list[Message], receive: Receive) -> Receive:
    """A receive that gives the messages already read again, then what the client sends after them."""
    pending = list(messages)

    async def replayed() -> Message:
        return pending.pop(0) if pending else await receive()

    return replayed
