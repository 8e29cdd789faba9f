"""The editor's review mode and its history, in a real browser: who submitted an image and the labeler's active
time on it, earlier rejection comments on a re-review, the reject key, comments pinned to points of the image,
and the revision history panel with restore.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py.
"""

from __future__ import annotations

import math
import re

from playwright.sync_api import expect
from test_ui import (  # noqa: F401 - fixtures
    ROWS,
    annotation,
    chromium,
    labeler,
    open_image,
    open_page,
    project,
    settle,
)
from users import new_user

ROW = {"points": [[100.0, 380.0], [140.0, 200.0], [170.0, 20.0]]}
OTHER_ROW = {"points": [[400.0, 380.0], [420.0, 200.0], [430.0, 20.0]]}


def put(client, iid: int, base: int, rows: list[dict], **fields) -> dict:
    response = client.put(f"/api/images/{iid}/annotation", json={"base_version": base, "rows": rows, **fields})
    assert response.status_code == 200, response.text
    return response.json()


def shown_seconds(seconds: float) -> int:
    """Seconds as the editor rounds them (half up, as JavaScript's Math.round)."""
    return math.floor(seconds + 0.5)


def image_of(admin, iid: int) -> dict:
    response = admin.get(f"/api/images/{iid}")
    assert response.status_code == 200, response.text
    return response.json()


def test_reviewer_sees_who_submitted_and_the_active_time_rejects_by_key_and_sees_it_again_on_re_review(
        server, admin, project, labeler, open_page):  # noqa: F811
    worked, quick = project["images"][0]["id"], project["images"][1]["id"]
    # One image was labeled elsewhere in 200 active seconds (first: the editor's "next" then passes it over).
    with server.client(labeler["token"]) as client:
        put(client, quick, 0, [ROW], status="submitted", seconds_spent=200.0)
    # The labeler works on one image in the editor: its clock counts the active time sent with the saves.
    page = open_image(open_page, labeler, worked)
    page.keyboard.press("Shift+a")  # accept the pre-labels
    for _ in range(4):  # input every half second: all of it counts as active
        page.wait_for_timeout(500)
        page.keyboard.press("Shift")
    page.keyboard.press("Control+Enter")  # submit and next
    expect(page).not_to_have_url(re.compile(rf"#/i/{worked}$"))
    active = image_of(admin, worked)["active_seconds"]
    assert active >= 2.0

    reviewer = new_user(admin, "reviewer", projects=[project["id"]])
    page = open_image(open_page, reviewer, worked, "review")
    info = page.locator(".review-info")
    expect(info).to_have_text(f"Submitted by {labeler['name']} · active {shown_seconds(active)} s")

    page.keyboard.press("?")
    expect(page.locator(".help-overlay")).to_contain_text("Shift+R")
    page.keyboard.press("Escape")
    page.keyboard.press("Shift+R")  # the reject form, its comment field ready for typing
    comment = page.locator("textarea[aria-label='reject comment']")
    expect(comment).to_be_focused()
    page.keyboard.type("the right rows are missing")
    page.keyboard.press("Control+Enter")  # reject, and on to the next submitted image
    expect(page).to_have_url(re.compile(rf"#/i/{quick}\?mode=review$"))
    expect(page.locator(".review-info")).to_have_text(f"Submitted by {labeler['name']} · active 3 min 20 s")
    stored = annotation(admin, worked)
    assert (stored["status"], stored["comment"]) == ("rejected", "the right rows are missing")

    # The labeler fixes it and submits again: the image is "submitted", its rejection in the history only.
    page = open_image(open_page, labeler, worked)
    expect(page.locator(".previous-comment")).to_contain_text("the right rows are missing")
    page.keyboard.press("Shift+a")
    page.keyboard.press("Control+Enter")
    expect(page).not_to_have_url(re.compile(rf"#/i/{worked}$"))
    assert annotation(admin, worked)["status"] == "submitted"

    page = open_image(open_page, reviewer, worked, "review")
    earlier = page.locator(".review-info .earlier-rejections")
    expect(earlier).to_contain_text("Rejected earlier")
    expect(earlier).to_contain_text("the right rows are missing")
    expect(earlier).to_contain_text(reviewer["name"])
    expect(page.locator(".review-info .submitted-by")).to_have_text(
        f"Submitted by {labeler['name']} · active {shown_seconds(image_of(admin, worked)['active_seconds'])} s")


def test_a_reviewer_pins_a_comment_to_a_point_the_labeler_sees_it_and_the_reviewer_removes_it(
        server, admin, project, labeler, open_page):  # noqa: F811
    iid = project["images"][2]["id"]
    width, height = project["images"][2]["width"], project["images"][2]["height"]
    with server.client(labeler["token"]) as client:
        put(client, iid, 0, [ROW], status="submitted")
    reviewer = new_user(admin, "reviewer", projects=[project["id"]])
    page = open_image(open_page, reviewer, iid, "review")

    page.keyboard.press("p")
    photo = page.locator("svg.canvas image.photo").bounding_box()
    click = [photo["x"] + photo["width"] * 0.7, photo["y"] + photo["height"] * 0.4]
    page.mouse.click(*click)
    expect(page.locator("textarea[aria-label='pin comment']")).to_be_focused()
    page.keyboard.type("a row is missing here")
    page.keyboard.press("Control+Enter")
    expect(page.locator(".statusbar .message")).to_contain_text("Saved version 2")
    stored = annotation(admin, iid)
    assert stored["status"] == "submitted"  # a pin is no verdict
    [pin] = stored["pins"]
    assert (pin["text"], pin["author"]) == ("a row is missing here", reviewer["name"])
    assert abs(pin["x"] - 0.7 * width) < 2 and abs(pin["y"] - 0.4 * height) < 2
    marker = page.locator("[data-pin-index='0'] .pin-dot").bounding_box()
    assert abs(marker["x"] + marker["width"] / 2 - click[0]) < 2
    assert abs(marker["y"] + marker["height"] / 2 - click[1]) < 2
    # Escape while placing a pin places none.
    page.keyboard.press("p")
    page.keyboard.press("Escape")
    page.mouse.click(photo["x"] + photo["width"] * 0.2, photo["y"] + photo["height"] * 0.2)
    expect(page.locator("textarea[aria-label='pin comment']")).to_be_hidden()

    # The labeler sees the marker where the reviewer clicked, its text on hover and in the list, and cannot
    # remove it; the labeler's own save keeps it.
    labeler_page = open_image(open_page, labeler, iid)
    expect(labeler_page.locator("[data-pin-index]")).to_have_count(1)
    expect(labeler_page.locator("[data-pin-index='0'] title")).to_have_text(
        f"a row is missing here ({reviewer['name']})")
    entry = labeler_page.locator(".pin-entry")
    expect(entry).to_contain_text("a row is missing here")
    expect(entry.get_by_role("button")).to_have_count(0)
    entry.hover()
    expect(labeler_page.locator("[data-pin-index='0']")).to_have_class(re.compile(r"\blit\b"))
    labeler_page.keyboard.press("Control+s")
    expect(labeler_page.locator(".statusbar .message")).to_contain_text("Saved version 3")
    assert [p["text"] for p in annotation(admin, iid)["pins"]] == ["a row is missing here"]

    page.reload()
    page.wait_for_selector(ROWS, state="attached")
    page.get_by_role("button", name="Remove pin 1").click()
    expect(page.locator(".statusbar .message")).to_contain_text("Saved version 4")
    expect(page.locator("[data-pin-index]")).to_have_count(0)
    assert annotation(admin, iid)["pins"] == []


def test_history_panel_lists_the_versions_and_restores_one_after_asking(server, admin, project, labeler,  # noqa: F811
                                                                       open_page):  # noqa: F811
    iid = project["images"][0]["id"]
    with server.client(labeler["token"]) as client:
        first = put(client, iid, 0, [ROW], comment="one row")
        second = put(client, iid, 1, [ROW, OTHER_ROW], comment="two rows")
    page = open_image(open_page, labeler, iid)
    settle(page)
    assert len(page.locator(ROWS).all()) == 2

    page.get_by_role("button", name="History").click()
    entries = page.locator(".history-entry")
    expect(entries).to_have_count(2)
    assert [e.get_attribute("data-version") for e in entries.all()] == ["2", "1"]
    expect(entries.nth(0)).to_contain_text("two rows")
    expect(entries.nth(0)).to_contain_text("shown now")
    expect(entries.nth(1)).to_contain_text(labeler["name"])
    expect(entries.nth(1)).to_contain_text("in progress")
    expect(entries.nth(1)).to_contain_text("one row")

    entries.nth(1).get_by_role("button", name="Restore").click()
    confirm = page.locator("section.confirm")
    expect(confirm).to_contain_text("Restore version 1?")
    confirm.get_by_role("button", name="Cancel").click()
    assert annotation(admin, iid)["version"] == second["version"]  # asked, and not restored

    entries.nth(1).get_by_role("button", name="Restore").click()
    confirm.get_by_role("button", name="Restore version 1").click()
    expect(page.locator(".status-badge")).to_contain_text("v3")
    stored = annotation(admin, iid)
    assert stored["version"] == 3 and stored["rows"] == first["rows"]
    settle(page)
    assert page.eval_on_selector_all(ROWS, "els => els.map(e => e.dataset.rowId)") == [r["id"] for r in first["rows"]]
    expect(page.locator(".history-entry")).to_have_count(3)  # the panel follows: v3 is the new first entry
    expect(page.locator(".history-entry").first).to_contain_text("restored version 1")
