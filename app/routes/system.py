"""Health, login and the current user."""

from __future__ import annotations

from urllib.parse import quote

from fastapi import APIRouter, HTTPException, Request, Response, status
from fastapi.responses import RedirectResponse
from pydantic import Field

from annotations.schemas import Health, StrictModel, User

from ..auth import SESSION_COOKIE, CredentialKind, FailedLogins, request_credential
from ..deps import LabelerDep, ModelDep, SettingsDep, StoreDep

router = APIRouter()


class LoginRequest(StrictModel):
    token: str = Field(min_length=1, max_length=200)


@router.get("/api/health", response_model=Health, tags=["system"])
async def health(store: StoreDep, model: ModelDep) -> Health:
    """The only route open without a token: for load balancers and for checking which model runs.

    Async: it reads nothing from the database, so it need not wait for a thread-pool worker."""
    return Health(status="ok", model_version=model.model_version, database=store.kind,
                  torch_threads=model.torch_threads, runtime=model.runtime)


def _client_address(request: Request) -> str:
    return request.client.host if request.client else "unknown"


@router.post("/api/login", response_model=User, tags=["system"],
             responses={401: {"description": "unknown or revoked token"}, 429: {"description": "too many failures"}})
def login(body: LoginRequest, request: Request, response: Response, store: StoreDep, settings: SettingsDep) -> User:
    """Check a token and start a browser session: its id goes in an HTTP-only cookie, the token nowhere.

    Failed logins are counted per client address; past the limit a minute, every login from that
    address answers 429 until the minute is over.
    """
    failures: FailedLogins = request.state.failed_logins
    address = _client_address(request)
    wait = failures.retry_after(address)
    if wait is not None:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, f"token: too many failed logins from {address}; "
                            f"try again in {wait} s", headers={"Retry-After": str(wait)})
    user = store.user_for_token(body.token)
    if user is None:
        failures.record(address)
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "token: unknown token")
    session_id = store.create_session(user.id, settings.session_max_seconds)
    response.set_cookie(SESSION_COOKIE, session_id, httponly=True, samesite="strict",
                        max_age=int(settings.session_max_seconds), secure=request.url.scheme == "https")
    return user


@router.get("/login", include_in_schema=False)
def login_link(token: str) -> Response:
    """An old-style login link: it logs nobody in (a foreign page could send a victim here with its own
    token); the token moves to the page's fragment, where the login form offers it and the address
    bar drops it. The access log never shows the query (app.cli redacts it)."""
    return RedirectResponse(f"/#token={quote(token, safe='')}", status_code=303)


@router.post("/api/logout", status_code=204, tags=["system"])
def logout(request: Request, response: Response, store: StoreDep) -> Response:
    """End the browser's session on the server (the cookie alone would no longer log in either)."""
    credential = request_credential(request.headers)
    if credential is not None and credential.kind == CredentialKind.session:
        store.end_session(credential.secret)
    response.delete_cookie(SESSION_COOKIE)
    response.status_code = 204
    return response


@router.get("/api/me", response_model=User, tags=["system"])
def me(user: LabelerDep) -> User:
    return user
