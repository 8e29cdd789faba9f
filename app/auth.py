"""Who a request comes from: a bearer token (pipelines) or a browser session (the login cookie).

The login cookie holds a random session id, never the token: logging out or revoking a user ends the
session on the server, and a stolen cookie dies with its session (idle and absolute limits). A valid
credential is checked against the database on every request (one indexed read), so a
revocation, made by this process, another server process or the `rowdetr users` command, is refused
at the very next request. Only refusals are remembered, for a few seconds: a client repeating a bad
token costs the database nothing, and no cache can let a revoked one through.
"""

from __future__ import annotations

import hashlib
import time
from collections import deque
from dataclasses import dataclass
from enum import StrEnum
from http.cookies import SimpleCookie

from starlette.datastructures import Headers

from annotations.schemas import User
from annotations.store import Store

SESSION_COOKIE = "rowdetr_session"


class CredentialKind(StrEnum):
    bearer = "bearer"  # Authorization: Bearer <token>
    session = "session"  # the browser's login cookie


@dataclass(frozen=True)
class Credential:
    kind: CredentialKind
    secret: str


def request_credential(headers: Headers) -> Credential | None:
    """The request's bearer token if it sends one, else its session cookie, else None."""
    scheme, _, token = headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and token.strip():
        return Credential(CredentialKind.bearer, token.strip())
    cookie_header = headers.get("cookie")
    if cookie_header:
        cookies = SimpleCookie()
        try:
            cookies.load(cookie_header)
        except Exception:  # a malformed Cookie header is as good as none
            return None
        morsel = cookies.get(SESSION_COOKIE)
        if morsel is not None and morsel.value:
            return Credential(CredentialKind.session, morsel.value)
    return None


REFUSED_FOR_S = 5.0  # how long a refused credential is answered from memory
MAX_REFUSED = 10_000  # refusals remembered at most (then forgotten all at once, rather than grow)


class Authenticator:
    """Credentials to users, with the session limits of the server's settings. Each call is one indexed
    read, and a session's may renew it (a write); the memory of refusals
    is a dict the GIL keeps whole, so any thread may call it."""

    def __init__(self, store: Store, idle_seconds: float):
        self.store = store
        self.idle_seconds = idle_seconds
        self._refused: dict[str, float] = {}  # credential's hash -> when its refusal is forgotten

    def user(self, credential: Credential) -> User | None:
        key = hashlib.sha256(f"{credential.kind}:{credential.secret}".encode()).hexdigest()
        now = time.monotonic()
        if self._refused.get(key, 0.0) > now:
            return None
        if credential.kind == CredentialKind.bearer:
            user = self.store.user_for_token(credential.secret)
        else:
            user = self.store.user_for_session(credential.secret, self.idle_seconds)
        if user is None:
            if len(self._refused) >= MAX_REFUSED:
                self._refused.clear()
            self._refused[key] = now + REFUSED_FOR_S
        return user


class FailedLogins:
    """Failed logins per client address in a sliding window: past `limit` a minute, logins answer 429.

    Only failures count, so a labeler who logs in many times is never locked out; an address that
    guesses is, for the rest of the window, even with a right token.
    """

    def __init__(self, limit: int = 10, window_s: float = 60.0):
        self.limit = limit
        self.window_s = window_s
        self._failures: dict[str, deque[float]] = {}

    def retry_after(self, address: str) -> int | None:
        """Seconds until `address` may try again, or None if it may now."""
        failures = self._recent(address)
        if len(failures) < self.limit:
            return None
        return max(1, int(failures[0] + self.window_s - time.monotonic()) + 1)

    def record(self, address: str) -> None:
        if len(self._failures) > 10_000:  # many addresses: forget the ones that stopped trying
            for key in [k for k, v in self._failures.items() if not self._recent(k)]:
                del self._failures[key]
        self._failures.setdefault(address, deque()).append(time.monotonic())

    def _recent(self, address: str) -> deque[float]:
        failures = self._failures.get(address, deque())
        cutoff = time.monotonic() - self.window_s
        while failures and failures[0] < cutoff:
            failures.popleft()
        return failures
