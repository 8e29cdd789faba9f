"""Who a request comes from: a bearer token (pipelines) or a browser session (the login cookie).

The login cookie holds a random session id, never the token: logging out or revoking a user ends the
session on the server, and a stolen cookie dies with its session (idle and absolute limits). A session is
checked against the database on every request (one indexed read, which may renew it). A bearer token's
user is remembered for `token_cache_seconds` (1 s by default): a pipeline sends tens of requests a
second, and that read on the event loop was what kept /api/fit from its latency target (bench/scale.py).
So a revocation made by another server process or the `rowdetr users` command is refused everywhere
within that bound; one made through this process forgets every remembered token at once. Refusals are
remembered for a few seconds: a client repeating a bad token costs the database nothing.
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
MAX_REMEMBERED = 10_000  # refusals, and tokens' users, remembered at most (then forgotten all at once)


class Authenticator:
    """Credentials to users, with the session limits of the server's settings. A call is at most one indexed
    read, and a session's may renew it (a write); the memories of refusals and of tokens' users are dicts
    the GIL keeps whole, so any thread may call it."""

    def __init__(self, store: Store, idle_seconds: float, token_cache_seconds: float = 0.0):
        self.store = store
        self.idle_seconds = idle_seconds
        self.token_cache_seconds = token_cache_seconds
        self._refused: dict[str, float] = {}  # credential's hash -> when its refusal is forgotten
        self._token_users: dict[str, tuple[User, float]] = {}  # token's hash -> its user, until when

    def user(self, credential: Credential) -> User | None:
        key = hashlib.sha256(f"{credential.kind}:{credential.secret}".encode()).hexdigest()
        now = time.monotonic()
        if self._refused.get(key, 0.0) > now:
            return None
        if credential.kind == CredentialKind.bearer:
            remembered = self._token_users.get(key)
            if remembered is not None and remembered[1] > now:
                return remembered[0]
            user = self.store.user_for_token(credential.secret)
            if user is not None and self.token_cache_seconds > 0:
                _remember(self._token_users, key, (user, now + self.token_cache_seconds))
        else:
            user = self.store.user_for_session(credential.secret, self.idle_seconds)
        if user is None:
            _remember(self._refused, key, now + REFUSED_FOR_S)
        return user

    def forget_tokens(self) -> None:
        """After this process revoked or replaced a token: every token is read again at its next request."""
        self._token_users.clear()


def _remember(memory: dict, key: str, value) -> None:
    if len(memory) >= MAX_REMEMBERED:
        memory.clear()
    memory[key] = value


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
