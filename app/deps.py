"""What routes get injected: the store, the model, the job runner, and the authenticated user.

A request is authenticated by a bearer token (`Authorization: Bearer <token>`, for pipelines) or by
the `rowdetr_token` cookie the browser UI sets at login. Roles are ordered: an admin may do what a
reviewer may, a reviewer what a labeler may.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, status

from annotations.schemas import Role, User
from annotations.store import Store

from .config import Settings
from .jobs import PrelabelRunner
from .model_service import ModelService

TOKEN_COOKIE = "rowdetr_token"
AUTH_CACHE_SECONDS = 5.0  # a token's user is looked up at most this often (a removed token lives this long)


class TokenCache:
    """Token -> user for a few seconds, so the hottest requests (/api/fit while dragging) skip the database."""

    def __init__(self, store: Store, ttl: float = AUTH_CACHE_SECONDS):
        self.store = store
        self.ttl = ttl
        self._users: dict[str, tuple[float, User]] = {}

    def user(self, token: str) -> User | None:
        now = time.monotonic()
        hit = self._users.get(token)
        if hit is not None and now - hit[0] < self.ttl:
            return hit[1]
        user = self.store.user_for_token(token)
        if user is None:
            self._users.pop(token, None)
        else:
            if len(self._users) > 10_000:  # many distinct tokens: start over rather than grow
                self._users.clear()
            self._users[token] = (now, user)
        return user


# The getters are async on purpose: FastAPI runs a plain `def` dependency in its thread pool, a hop of
# ~0.3 ms on this machine for what is an attribute read.
async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_model(request: Request) -> ModelService:
    return request.app.state.model


async def get_runner(request: Request) -> PrelabelRunner:
    return request.app.state.runner


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def request_token(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() == "bearer" and token.strip():
        return token.strip()
    return request.cookies.get(TOKEN_COOKIE) or None


def current_user(request: Request) -> User:
    """The request's user, or 401. Called on the event loop (no thread hop): a cached lookup is a dict access."""
    token = request_token(request)
    if token is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "authentication required: send 'Authorization: "
                            "Bearer <token>' or log in", headers={"WWW-Authenticate": "Bearer"})
    user = request.app.state.tokens.user(token)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "invalid token", headers={"WWW-Authenticate": "Bearer"})
    return user


def require(role: Role) -> Callable[[Request], Awaitable[User]]:
    """A dependency that lets through users of `role` or above, and answers 403 to the others."""

    async def check(request: Request) -> User:
        # current_user is called, not a sub-dependency: each level of dependencies costs ~50 µs of FastAPI's
        # solving, on every request (a fit per dragged frame).
        user = current_user(request)
        if user.role.rank < role.rank:
            raise HTTPException(status.HTTP_403_FORBIDDEN, f"this needs the {role.value} role; "
                                f"{user.name} is a {user.role.value}")
        return user

    return check


#: A database id in a path: a positive 64-bit integer (a larger one would overflow the database
#: driver and answer 500 instead of 422 or 404).
MAX_ID = 2**63 - 1
Id = Annotated[int, Path(ge=1, le=MAX_ID)]
Version = Annotated[int, Path(ge=1, le=MAX_ID)]

StoreDep = Annotated[Store, Depends(get_store)]
ModelDep = Annotated[ModelService, Depends(get_model)]
RunnerDep = Annotated[PrelabelRunner, Depends(get_runner)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
LabelerDep = Annotated[User, Depends(require(Role.labeler))]
ReviewerDep = Annotated[User, Depends(require(Role.reviewer))]
AdminDep = Annotated[User, Depends(require(Role.admin))]
