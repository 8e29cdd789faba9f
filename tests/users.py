"""Test users made through the API (POST /api/users), shared by the server, UI and fit tests."""

from __future__ import annotations

import time

import httpx


def new_user(admin: httpx.Client, role: str = "labeler", name: str | None = None, projects: tuple[int, ...] = ()
             ) -> dict:
    """A new user of `role` (a unique name unless one is given), a member of `projects`: {"name", "token"}."""
    response = admin.post("/api/users", json={"name": name or f"{role}{time.monotonic_ns()}", "role": role,
                                              "projects": list(projects)})
    assert response.status_code == 201, response.text
    return {"name": response.json()["user"]["name"], "token": response.json()["token"]}


def user_token(admin: httpx.Client, name: str, role: str, projects: tuple[int, ...] = ()) -> str:
    """The token of a new user named `name` plus a unique suffix, a member of `projects`."""
    return new_user(admin, role, f"{name}{time.monotonic_ns()}", projects)["token"]
