"""What every request passes before any of its body is read: host, credential, origin, size; and the
security headers every answer leaves with.

`RequestGuard` is the outermost ASGI layer of `rowdetr serve` (app.main.create_server). In order:

1. **Host.** A Host header that is not one of the server's own names is refused (400): a page whose
   DNS name was rebound to this machine cannot talk to it.
2. **Credential.** Every route but the public ones (health, login, the UI's static files, and the API
   description unless the server is remote) needs a valid bearer token or session cookie, checked
   here from the headers alone (a token on the event loop, a session in the thread pool). A request
   without one is answered 401 at once and its body is never read (the connection is closed instead),
   so an anonymous 1.5 GB upload costs the server nothing. The user found is left in the request's
   state for the routes.
3. **Origin.** A browser sends the session cookie with requests that other sites' pages make too.
   A state-changing request authenticated by the cookie must come from this server's own origin
   (its `Origin` header, or `Sec-Fetch-Site: same-origin`); otherwise 403. Bearer tokens are never
   sent by a browser on its own, so their clients are unaffected.
4. **Size.** Each route has a body limit (`body_limits`): a Content-Length over it is refused with a
   413 naming the limit before a byte is read, and a body that streams past it (chunked) is cut off
   with the same 413.

bench/server.py: behind the thread pool, this token lookup made /api/fit miss its p99 target (docs/benchmarks.md).
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import re
from dataclasses import dataclass

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.types import Message, Receive, Scope, Send

from annotations.schemas import User

from .auth import Authenticator, Credential, CredentialKind, FailedLogins, request_credential
from .config import Settings

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")
KB, MB = 1024, 1024 * 1024
DEFAULT_BODY_LIMIT = 64 * KB  # any route not named in body_limits (their bodies are a few fields)
MULTIPART_OVERHEAD = 1 * MB  # part headers and boundaries around an import file

#: Answered without a credential (the UI's own files, the health check, logging in and out).
PUBLIC_EXACT = frozenset({("GET", "/"), ("HEAD", "/"), ("GET", "/api/health"), ("HEAD", "/api/health"),
                          ("GET", "/login"), ("POST", "/api/login"), ("POST", "/api/logout")})
#: Label Studio's ML-backend calls (/ls/...) carry no token of ours: the backend checks its own basic auth.
PUBLIC_PREFIXES = ("/static/", "/inspect/viewer/", "/ls/")
#: The API description: public on loopback, behind a login when the server is remote.
DOCS_PATHS = ("/docs", "/redoc", "/openapi.json", "/static-offline-docs/")

# Pages are this server's own files: scripts from this origin only, never inline, never framed.
PAGE_POLICY = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
               "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
# The rerun web viewer runs WebAssembly and is shown in an iframe of our inspect page; Swagger UI and
# ReDoc style themselves inline. Their inline scripts are allowed by hash, one page at a time.
VIEWER_POLICY = ("default-src 'self'; script-src 'self' 'wasm-unsafe-eval'{hashes}; style-src 'self' 'unsafe-inline'; "
                 "img-src 'self' data: blob:; connect-src 'self' data: blob:; worker-src 'self' blob:; "
                 "object-src 'none'; base-uri 'none'; frame-ancestors 'self'")
# The viser view's page is viser's own: a packed bundle that unpacks itself into a second inline script at
# run time (and evaluates strings), so no hash can name it beforehand. It alone runs such script; it is
# still never framed, and reachable only with a login.
VISER_POLICY = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval'; "
                "style-src 'self' 'unsafe-inline'; "
                "img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self' data: blob:; "
                "worker-src 'self' blob:; object-src 'none'; base-uri 'none'; frame-ancestors 'none'")
DOCS_POLICY = ("default-src 'self'; script-src 'self'{hashes}; style-src 'self' 'unsafe-inline'; "
               "img-src 'self' data:; connect-src 'self'; worker-src 'self' blob:; object-src 'none'; "
               "base-uri 'none'; frame-ancestors 'none'")
# An inline script's text: its attributes may hold quoted '>' (viser packs its bundle into one).
INLINE_SCRIPT = re.compile(rb"<script((?:\s+[^\s=>]+(?:=\"[^\"]*\"|='[^']*'|=[^\s>]*)?)*)\s*>(.*?)</script>",
                           re.DOTALL | re.IGNORECASE)


@dataclass(frozen=True)
class BodyLimit:
    method: str
    path: re.Pattern[str]
    limit: int
    what: str  # how the 413 names the request


def body_limits(settings: Settings) -> list[BodyLimit]:
    """Every route that takes more than a few fields, with the most its body may weigh."""
    return [
        BodyLimit("POST", re.compile(r"/api/fit"), 256 * KB, "a fit"),
        BodyLimit("POST", re.compile(r"/ls/(predict|webhook)"), 16 * MB, "a Label Studio call"),
        BodyLimit("POST", re.compile(r"/api/images/\d+/snap"), 2 * MB, "a snap"),
        BodyLimit("PUT", re.compile(r"/api/images/\d+/annotation"), 8 * MB, "an annotation"),
        BodyLimit("POST", re.compile(r"/api/projects/\d+/images"), settings.max_upload_total_bytes, "an upload"),
        BodyLimit("POST", re.compile(r"/api/projects/\d+/import"), settings.max_import_bytes + MULTIPART_OVERHEAD,
                  "an import"),
        BodyLimit("POST", re.compile(r"/api/models"), settings.max_import_bytes + MULTIPART_OVERHEAD,
                  "a checkpoint upload"),
    ]


DEFAULT_LIMIT = BodyLimit("*", re.compile(".*"), DEFAULT_BODY_LIMIT, "a request to this route")


class BodyTooLarge(Exception):  # noqa: N818
    """A body streamed past its route's limit."""


def _size(limit: int) -> str:
    return f"{limit / MB:.3g} MB" if limit >= MB else f"{limit / KB:.3g} kB"


def _script_hashes(html: bytes) -> str:
    digests = [base64.b64encode(hashlib.sha256(script).digest()).decode()
               for attributes, script in INLINE_SCRIPT.findall(html) if not re.search(rb"\bsrc=", attributes)]
    return "".join(f" 'sha256-{digest}'" for digest in digests)


class RequestGuard:
    """`RequestGuard(app, settings)`: the app behind the checks above (`app.state.auth` is set at its start)."""

    def __init__(self, app: FastAPI, settings: Settings):
        self.app = app
        self.settings = settings
        self.limits = body_limits(settings)
        self.hosts = {host.lower() for host in (*LOOPBACK_HOSTS, settings.host, *settings.allowed_hosts)}
        self.failed_logins = FailedLogins(settings.login_attempts_per_minute)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        method, path = scope["method"], scope["path"]
        host = headers.get("host", "").lower()
        if self._host_name(host) not in self.hosts:
            await _refuse(send, 400, f"host: {host or '(none)'} is not a name of this server "
                                     f"(start it with --allowed-host {self._host_name(host) or 'NAME'})")
            return
        credential = request_credential(headers)
        cookie_only = credential is not None and credential.kind == CredentialKind.session
        # A login needs no proof (a script logs in with its token), but one from a foreign page is refused:
        # it would log the browser in as someone else.
        if (method not in SAFE_METHODS and (cookie_only or path == "/api/login")
                and not self._same_origin(headers, scope, proof_needed=cookie_only)):
            await _refuse(send, 403, "origin: a request with the login cookie must come from this server's own pages")
            return
        state = scope.setdefault("state", {})
        state["failed_logins"] = self.failed_logins
        if not self._public(method, path):
            user = None if credential is None else await self._user(credential)
            if user is None:
                await _refuse(send, 401, _unauthenticated(credential), {"www-authenticate": "Bearer"})
                return
            state["user"] = user
        limit = self._limit(method, path)
        declared = headers.get("content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit.limit):
            await _refuse(send, 413, f"body: {limit.what} may be at most {_size(limit.limit)}"
                                     + (f", this one is {_size(int(declared))}" if declared.isdigit() else ""))
            return
        if declared is None and "transfer-encoding" not in headers:  # no body at all: nothing to count
            await self._secured_app(scope, receive, send)
            return
        await self._within(limit, scope, receive, send)

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        """A websocket needs a credential and, from a browser, this server's own Origin: browsers open
        websockets to any site with its cookies, and no CORS rule stops a foreign page's socket."""
        headers = Headers(scope=scope)
        credential = request_credential(headers)
        user = None if credential is None else await self._user(credential)
        same_origin = headers.get("origin") in (None, f"http://{headers.get('host', '')}",
                                                f"https://{headers.get('host', '')}")
        if (self._host_name(headers.get("host", "").lower()) not in self.hosts or user is None
                or not (same_origin or credential.kind == CredentialKind.bearer)):
            await send({"type": "websocket.close", "code": 1008})  # before accepting: the handshake gets a 403
            return
        scope.setdefault("state", {})["user"] = user
        await self.app(scope, receive, send)

    async def _user(self, credential: Credential) -> User | None:
        """A token's user is remembered, or one indexed read made on the loop: the thread pool's hop alone
        took /api/fit past its p99 target in bench/server.py. A session may be renewed (a write, which can
        wait for SQLite's lock), so it is looked up in the thread pool."""
        if credential.kind == CredentialKind.bearer:
            return self._auth().user(credential)
        return await run_in_threadpool(self._auth().user, credential)

    def _auth(self) -> Authenticator:
        return self.app.state.auth

    @staticmethod
    def _host_name(host: str) -> str:
        """"127.0.0.1:8000" -> "127.0.0.1", "[::1]:8000" -> "[::1]"."""
        if host.startswith("["):
            return host.split("]")[0] + "]"
        return host.rsplit(":", 1)[0] if host.count(":") == 1 else host

    def _public(self, method: str, path: str) -> bool:
        if (method, path) in PUBLIC_EXACT or path.startswith(PUBLIC_PREFIXES):
            return True
        return not self.settings.allow_remote and path.startswith(DOCS_PATHS)

    @staticmethod
    def _same_origin(headers: Headers, scope: Scope, proof_needed: bool) -> bool:
        """Whether the browser says the request comes from this server's own page (or, without
        `proof_needed`, does not say it comes from another)."""
        origin, fetch_site = headers.get("origin"), headers.get("sec-fetch-site")
        if origin is not None:
            return origin == f"{scope.get('scheme', 'http')}://{headers.get('host', '')}"
        if fetch_site is not None:
            return fetch_site in ("same-origin", "none")  # "none": typed by the user, not sent by a page
        return not proof_needed

    def _limit(self, method: str, path: str) -> BodyLimit:
        for rule in self.limits:
            if rule.method == method and rule.path.fullmatch(path):
                return rule
        return DEFAULT_LIMIT

    async def _within(self, limit: BodyLimit, scope: Scope, receive: Receive, send: Send) -> None:
        """Run the app, counting the body as it streams in; past the limit, the app's answer becomes a 413."""
        received = 0
        overflowed = False
        started = False

        async def counted() -> Message:
            nonlocal received, overflowed
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit.limit:
                    overflowed = True
                    raise BodyTooLarge
            return message

        async def secured(message: Message) -> None:
            nonlocal started
            if overflowed:
                return  # the app's answer to a cut-off body (its parser's error) is replaced by the 413
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        with contextlib.suppress(BodyTooLarge):  # the app stopped reading: the 413 below answers
            await self._secured_app(scope, counted, secured)
        if overflowed and not started:
            await _refuse(send, 413, f"body: {limit.what} may be at most {_size(limit.limit)}")

    async def _secured_app(self, scope: Scope, receive: Receive, send: Send) -> None:
        """The app, its answers given the security headers (pages with inline scripts get their hashes)."""
        path = scope["path"]
        hashed = {"/docs": DOCS_POLICY, "/redoc": DOCS_POLICY, "/inspect/viewer/index.html": VIEWER_POLICY}
        if path in hashed:
            await self.app(scope, receive, _hashing_sender(send, hashed[path]))
            return
        if path.startswith("/inspect/viewer/"):
            policy = VIEWER_POLICY.format(hashes="")
        else:
            policy = VISER_POLICY if path.startswith("/inspect/viser/") else PAGE_POLICY

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = _with_security_headers(message, policy)
            await send(message)

        await self.app(scope, receive, with_headers)


def _hashing_sender(send: Send, template: str) -> Send:
    """Hold a page back until it is complete, then send it with a policy that allows its own inline scripts."""
    held: list[Message] = []

    async def sender(message: Message) -> None:
        held.append(message)
        if message["type"] == "http.response.body" and not message.get("more_body", False):
            body = b"".join(m.get("body", b"") for m in held if m["type"] == "http.response.body")
            start = next(m for m in held if m["type"] == "http.response.start")
            await send(_with_security_headers(start, template.format(hashes=_script_hashes(body))))
            await send({"type": "http.response.body", "body": body})

    return sender


def _with_security_headers(message: Message, policy: str) -> Message:
    framed = "frame-ancestors 'self'" in policy
    headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"content-security-policy"]
    headers += [(b"content-security-policy", policy.encode()), (b"x-content-type-options", b"nosniff"),
                (b"x-frame-options", b"SAMEORIGIN" if framed else b"DENY"), (b"referrer-policy", b"same-origin")]
    return {**message, "headers": headers}


def _unauthenticated(credential: Credential | None) -> str:
    if credential is None:
        return "authentication required: send 'Authorization: Bearer <token>' or log in"
    if credential.kind == CredentialKind.session:
        return "session ended or expired: log in again"
    return "invalid token"


async def _refuse(send: Send, status: int, detail: str, extra: dict[str, str] | None = None) -> None:
    """An error in the API's format, closing the connection: a body the client may still be sending is
    never read."""
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               (b"connection", b"close")]
    headers += [(k.encode(), v.encode()) for k, v in (extra or {}).items()]
    await send(_with_security_headers({"type": "http.response.start", "status": status, "headers": headers},
                                      PAGE_POLICY))
    await send({"type": "http.response.body", "body": body})
