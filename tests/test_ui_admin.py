"""The users page (#/users): an admin adds users and hands out their login links, makes new tokens, revokes
them and edits project memberships in the browser, and what the page did is what the server then lets
those users do.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py;
every user who logs in does so in a browser context of their own.
"""

# ruff: noqa: F811 - the fixtures imported from test_ui are test arguments of the same names

from __future__ import annotations

import re
import time

from playwright.sync_api import Page, expect
from test_ui import VIEWPORT, chromium, labeler, open_page, project  # noqa: F401 - fixtures

STATUS = ".users-page .message"
LINK_FIELD = ".login-link .link-field"


def admin_user(server, admin) -> dict:
    """The server's admin as open_page wants a user: {"name", "token"}."""
    me = admin.get("/api/me")
    assert me.status_code == 200, me.text
    return {"name": me.json()["name"], "token": server.admin_token}


def users_page(open_page, server, admin) -> Page:
    """The users page, reached as an admin would: through the header's Users link."""
    page = open_page(admin_user(server, admin))
    page.locator(".header").get_by_role("link", name="Users").click()
    expect(page.locator(".users-page h1")).to_have_text("Users")
    return page


def user_row(page: Page, name: str):
    return page.locator(f"tr[data-user='{name}']")


def stored_user(admin, name: str) -> dict | None:
    users = admin.get("/api/users")
    assert users.status_code == 200, users.text
    return next((u for u in users.json() if u["name"] == name), None)


def member_roles(admin, pid: int) -> dict[str, str]:
    members = admin.get(f"/api/projects/{pid}/members")
    assert members.status_code == 200, members.text
    return {m["user"]: m["role"] for m in members.json()}


def login_status(server, token: str) -> int:
    with server.client(None) as client:
        return client.post("/api/login", json={"token": token}).status_code


def shown_token(page: Page, server) -> str:
    """The token in the login link the page shows, which must be a link to this server's login form."""
    link = page.locator(LINK_FIELD).input_value()
    match = re.fullmatch(re.escape(server.url) + r"/#token=([^&]+)", link)
    assert match, link
    return match.group(1)


def follow_link(chromium, link: str) -> Page:
    """A browser that never logged in opens the link and presses Log in, as the new user would."""
    page = chromium.new_context(viewport=VIEWPORT).new_page()
    page.goto(link)
    page.get_by_role("button", name="Log in").click()
    return page


def shown_projects(page: Page) -> list[str]:
    expect(page.locator(".page h1")).to_have_text("Projects")
    page.wait_for_selector("table.projects tbody")
    return page.locator("table.projects tbody tr td:first-child a").all_inner_texts()


def new_project(admin) -> dict:
    response = admin.post("/api/projects", json={"name": f"admin-ui-{time.monotonic_ns()}"})
    assert response.status_code == 201, response.text
    return response.json()


# ------------------------------------------------------------------------------------------------


def test_an_added_labeler_logs_in_with_the_shown_link_and_sees_their_project(server, admin, project, chromium,
                                                                             open_page):
    page = users_page(open_page, server, admin)
    page.context.grant_permissions(["clipboard-read", "clipboard-write"], origin=server.url)
    name = f"ana{time.monotonic_ns()}"
    page.get_by_label("Name", exact=True).fill(name)
    page.get_by_label("Role", exact=True).select_option("labeler")
    page.get_by_label("Member of", exact=True).select_option(label=project["name"])
    page.get_by_role("button", name="Add user").click()

    expect(page.locator(STATUS)).to_have_text(f"Added {name} (labeler), a member of {project['name']}.")
    copy = page.locator(".login-link").get_by_role("button", name="Copy")
    expect(copy).to_be_focused()  # the one thing to do next: pass the link on
    token = shown_token(page, server)
    link = page.locator(LINK_FIELD).input_value()
    copy.click()
    expect(page.locator(".login-link .hint")).to_have_text("Copied to the clipboard.")
    assert page.evaluate("() => navigator.clipboard.readText()") == link
    assert stored_user(admin, name)["role"] == "labeler"
    assert member_roles(admin, project["id"])[name] == "labeler"
    row = user_row(page, name)
    expect(row.locator(".token-state")).to_have_text("active")
    expect(row.locator(".member-project")).to_have_text([project["name"]])

    new_project(admin)  # made afterwards: the new labeler must not see it
    newcomer = follow_link(chromium, link)
    expect(newcomer.locator(".header .user")).to_have_text(f"{name} (labeler)")
    assert shown_projects(newcomer) == [project["name"]]
    expect(newcomer.locator(".header").get_by_role("link", name="Users")).to_have_count(0)
    assert login_status(server, token) == 200
    newcomer.context.close()


def test_a_new_token_ends_the_old_one_and_its_sessions(server, admin, labeler, chromium, open_page):
    logged_in_before = open_page(labeler)
    expect(logged_in_before.locator(".header .user")).to_contain_text(labeler["name"])
    page = users_page(open_page, server, admin)
    row = user_row(page, labeler["name"])
    row.get_by_role("button", name="New token").click()
    expect(row).to_contain_text("Their old token stops working")
    expect(row.get_by_role("button", name="Cancel")).to_be_focused()
    row.get_by_role("button", name="Make a new token").click()

    expect(page.locator(STATUS)).to_have_text(f"{labeler['name']} has a new token; the old one no longer logs in.")
    expect(page.locator(".login-link")).to_contain_text("old token and sessions no longer work")
    expect(page.locator(".login-link").get_by_role("button", name="Copy")).to_be_focused()
    new_token = shown_token(page, server)
    assert new_token != labeler["token"]
    assert login_status(server, labeler["token"]) == 401
    logged_in_before.reload()  # the session the old token opened is over too
    expect(logged_in_before.get_by_role("button", name="Log in")).to_be_visible()
    returning = follow_link(chromium, page.locator(LINK_FIELD).input_value())
    expect(returning.locator(".header .user")).to_have_text(f"{labeler['name']} (labeler)")
    returning.context.close()


def test_revoke_asks_first_then_the_user_can_no_longer_log_in(server, admin, labeler, open_page):
    page = users_page(open_page, server, admin)
    row = user_row(page, labeler["name"])
    row.get_by_role("button", name="Revoke").click()
    row.get_by_role("button", name="Cancel").click()  # changed their mind: nothing happens
    expect(row.get_by_role("button", name="Revoke")).to_be_focused()
    assert stored_user(admin, labeler["name"])["token_revoked_at"] is None
    assert login_status(server, labeler["token"]) == 200

    row.get_by_role("button", name="Revoke").click()
    row.get_by_role("button", name=f"Revoke {labeler['name']}").click()
    expect(page.locator(STATUS)).to_contain_text(f"{labeler['name']}'s token is revoked")
    expect(row.locator(".token-state")).to_contain_text("revoked")
    expect(row.get_by_role("button", name="Revoke")).to_have_count(0)
    expect(row.get_by_role("button", name="New token")).to_be_focused()
    assert stored_user(admin, labeler["name"])["token_revoked_at"] is not None
    assert login_status(server, labeler["token"]) == 401


def test_membership_changes_reach_the_users_project_list(server, admin, project, labeler, open_page):
    second = new_project(admin)
    own_view = open_page(labeler)
    assert shown_projects(own_view) == [project["name"]]
    page = users_page(open_page, server, admin)
    row = user_row(page, labeler["name"])

    row.get_by_label(f"project to add {labeler['name']} to").select_option(label=second["name"])
    row.get_by_label(f"{labeler['name']}'s role in that project").select_option("reviewer")
    row.get_by_role("button", name="Add to project").click()
    expect(page.locator(STATUS)).to_have_text(f"{labeler['name']} is now reviewer in {second['name']}.")
    assert member_roles(admin, second["id"])[labeler["name"]] == "reviewer"
    in_second = row.get_by_label(f"{labeler['name']}'s role in {second['name']}")
    expect(in_second).to_have_value("reviewer")
    expect(in_second).to_be_focused()
    own_view.reload()
    assert sorted(shown_projects(own_view)) == sorted([project["name"], second["name"]])

    row.get_by_label(f"{labeler['name']}'s role in {project['name']}").select_option("reviewer")
    expect(page.locator(STATUS)).to_have_text(f"{labeler['name']} is now reviewer in {project['name']}.")
    assert member_roles(admin, project["id"])[labeler["name"]] == "reviewer"

    row.get_by_role("button", name=f"Remove {labeler['name']} from {project['name']}").click()
    expect(page.locator(STATUS)).to_have_text(f"{labeler['name']} is no longer a member of {project['name']}.")
    assert labeler["name"] not in member_roles(admin, project["id"])
    expect(row.locator(".member-project")).to_have_text([second["name"]])
    own_view.reload()
    assert shown_projects(own_view) == [second["name"]]


def test_a_labeler_cannot_reach_the_users_page(labeler, open_page):
    page = open_page(labeler, "#/users")
    expect(page.locator(".page .message")).to_have_text(
        f"Only an admin manages users; you are logged in as {labeler['name']} (labeler).")
    expect(page.locator("table.users")).to_have_count(0)
    expect(page.locator(".header").get_by_role("link", name="Users")).to_have_count(0)


def test_an_empty_or_taken_name_shows_the_servers_reason_and_adds_nobody(server, admin, project, labeler,
                                                                          open_page):
    page = users_page(open_page, server, admin)
    expect(user_row(page, labeler["name"])).to_be_visible()
    users_before = admin.get("/api/users").json()
    members_before = member_roles(admin, project["id"])
    name_field = page.get_by_label("Name", exact=True)

    page.get_by_label("Member of", exact=True).select_option(label=project["name"])
    page.get_by_role("button", name="Add user").click()
    expect(page.locator(STATUS)).to_have_text(
        "Add user (no name): refused: name: String should have at least 1 character")
    expect(page.locator(STATUS)).to_have_attribute("data-kind", "error")
    expect(name_field).to_be_focused()

    name_field.fill(labeler["name"])
    page.get_by_role("button", name="Add user").click()
    expect(page.locator(STATUS)).to_have_text(
        f"Add user {labeler['name']}: refused: name: user '{labeler['name']}' already exists")
    expect(page.locator(".login-link")).to_be_hidden()  # no token to show
    assert admin.get("/api/users").json() == users_before
    assert member_roles(admin, project["id"]) == members_before
