"""User management (admins only). A new user's token is shown once; the store keeps only its hash."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, status

from annotations.schemas import NewUser, Role, User, UserCreate

from ..deps import AdminDep, StoreDep

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("", response_model=list[User])
def list_users(store: StoreDep, _: AdminDep) -> list[User]:
    """Every user with their token's state (`token_revoked_at`)."""
    return store.list_users()


@router.post("", response_model=NewUser, status_code=201)
def add_user(body: UserCreate, store: StoreDep, _: AdminDep) -> NewUser:
    """A new user, a member with their role of each project in `projects` (checked before anyone is made)."""
    for index, pid in enumerate(body.projects):
        store.get_project(pid)  # 404 names the project before the user exists
        if body.role == Role.admin:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY,
                                f"projects[{index}]: an admin sees every project and is no member of one")
    created = store.add_user(body.name, body.role)
    for pid in body.projects:
        store.set_member(pid, body.name, body.role)
    return created


@router.post("/{name}/revoke", response_model=User)
def revoke(name: str, request: Request, store: StoreDep, admin: AdminDep) -> User:
    """The user's token and every session of theirs stop working: on this server from the next request, on
    the others within their `--token-cache-seconds`."""
    if name == admin.name:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, "name: an admin cannot revoke their own token "
                            "(another admin can, or `rowdetr users revoke`)")
    revoked = store.revoke_token(name)
    request.app.state.auth.forget_tokens()
    return revoked


@router.post("/{name}/token", response_model=NewUser)
def new_token(name: str, request: Request, store: StoreDep, _: AdminDep) -> NewUser:
    """A fresh token for the user, shown once; the old one stops working (as a revoked one does) and their
    sessions end."""
    created = store.new_token(name)
    request.app.state.auth.forget_tokens()
    return created
