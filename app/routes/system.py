"""Health, login and the current user."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response, status
from fastapi.responses import RedirectResponse
from pydantic import Field

from annotations.schemas import Health, StrictModel, User

from ..deps import TOKEN_COOKIE, LabelerDep, ModelDep, StoreDep

router = APIRouter()


class LoginRequest(StrictModel):
    token: str = Field(min_length=1, max_length=200)


@router.get("/api/health", response_model=Health, tags=["system"])
async def health(store: StoreDep, model: ModelDep) -> Health:
    """The only route open without a token: for load balancers and for checking which model runs.

    Async: it reads nothing from the database, so it need not wait for a thread-pool worker."""
    return Health(status="ok", model_version=model.model_version, database=store.kind)


def _set_cookie(response: Response, token: str, request: Request) -> None:
    response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict", max_age=30 * 24 * 3600,
                        secure=request.url.scheme == "https")


@router.post("/api/login", response_model=User, tags=["system"])
def login(body: LoginRequest, request: Request, response: Response, store: StoreDep) -> User:
    """Check a token and keep it in an HTTP-only cookie, so the browser UI never handles it again."""
    user = store.user_for_token(body.token)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "token: unknown token")
    _set_cookie(response, body.token, request)
    return user


@router.get("/login", include_in_schema=False)
def login_link(token: str, request: Request, store: StoreDep) -> Response:
    """The login URL printed at first start: sets the cookie and opens the UI."""
    if store.user_for_token(token) is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "token: unknown token")
    response = RedirectResponse("/", status_code=303)
    _set_cookie(response, token, request)
    return response


@router.post("/api/logout", status_code=204, tags=["system"])
def logout(response: Response) -> Response:
    response.delete_cookie(TOKEN_COOKIE)
    response.status_code = 204
    return response


@router.get("/api/me", response_model=User, tags=["system"])
def me(user: LabelerDep) -> User:
    return user
