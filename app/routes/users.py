"""User management (admins only). A new user's token is shown once; the store keeps only its hash."""

from __future__ import annotations

from fastapi import APIRouter

from annotations.schemas import NewUser, User, UserCreate

from ..deps import AdminDep, StoreDep

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("", response_model=list[User])
def list_users(store: StoreDep, _: AdminDep) -> list[User]:
    return store.list_users()


@router.post("", response_model=NewUser, status_code=201)
def add_user(body: UserCreate, store: StoreDep, _: AdminDep) -> NewUser:
    return store.add_user(body.name, body.role)
