"""Saves a labeler can trust: the autosave (online, offline, in a conflict), the toast after submit-and-next,
Skip that does not save (it asks about unsaved edits), and Discard.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py. The
autosave runs on its real delay; the tests that need edits to stay unsaved for a while set the user's own delay
preference (localStorage `rowdetr.pref.autosave.delayMs`), as a user could.
"""

# ruff: noqa: F811 - the fixtures imported from test_ui are test arguments of the same names

from __future__ import annotations

import json
import re
import time

from playwright.sync_api import Page, expect
from test_ui import (  # noqa: F401 - fixtures
    ROWS,
    annotation,
    chromium,
    drag,
    free_vertex,
    labeler,
    no_autosave,
    open_image,
    open_page,
    project,
    row_ids,
    strongest_row,
    vertices,
    wait_saved,
)
from users import new_user

DIRTY = ".statusbar .dirty"
MESSAGE = ".statusbar .message"
DRAWN_ROWS = "svg.canvas [data-row-id]"  # the rows on the image (not their entries in a side list)
AUTOSAVE_DELAY_S = 2.0  # session.js's AUTOSAVE_DELAY_MS
ROWS_V1 = [
    {"id": "r0", "points": [[100.0, 380.0], [140.0, 200.0], [170.0, 20.0]]},
    {"id": "r1", "points": [[420.0, 380.0], [450.0, 200.0], [480.0, 20.0]]},
]


def history(admin, image_id: int) -> list[dict]:
    response = admin.get(f"/api/images/{image_id}/history")
    assert response.status_code == 200, response.text
    return response.json()


def draft(page: Page, user: dict, image_id: int) -> dict | None:
    """The local draft this browser keeps of the image (drafts.js), or None."""
    text = page.evaluate("(name) => localStorage.getItem(name)", f"rowdetr.draft.{user['name']}.{image_id}")
    return json.loads(text) if text else None


def saved_image(admin, project) -> int:
    """An image the server has version 1 of, with ROWS_V1 (people's rows: no pre-labels to predict)."""
    image_id = project["images"][0]["id"]
    saved = admin.put(f"/api/images/{image_id}/annotation", json={"base_version": 0, "rows": ROWS_V1})
    assert saved.status_code == 200, saved.text
    return image_id


def points_of(stored: dict) -> dict[str, list]:
    return {row["id"]: row["points"] for row in stored["rows"]}


def shown_points(page: Page) -> dict[str, list]:
    return {row_id: vertices(page, row_id) for row_id in row_ids(page, DRAWN_ROWS)}


def opened_id(page: Page) -> int:
    return int(page.url.split("#/i/")[1].split("?")[0])


# ------------------------------------------------------------------------------------------------
# The autosave


def test_an_edit_reaches_the_server_once_the_labeler_pauses_with_no_key_pressed(admin, project, labeler,
                                                                                open_page):
    image_id = project["images"][1]["id"]
    page = open_image(open_page, labeler, image_id)
    row_id = strongest_row(page)
    before = vertices(page, row_id)
    index, center = free_vertex(page, row_id)
    # Three small drags with short pauses: one save after the last, not one per edit.
    toward_middle = 8 if before[index][0] < 320 else -8
    for step in range(1, 4):
        drag(page, [center[0] + toward_middle * (step - 1), center[1]], [center[0] + toward_middle * step, center[1]])
        time.sleep(AUTOSAVE_DELAY_S / 4)
    moved = vertices(page, row_id)
    assert abs(moved[index][0] - before[index][0]) > 15
    expect(page.locator(DIRTY)).to_contain_text("unsaved")
    assert annotation(admin, image_id)["version"] == 0

    wait_saved(page)  # no key pressed, nothing clicked since the last drag
    expect(page.locator(MESSAGE)).to_contain_text("Autosaved version 1 (in progress)")
    stored = annotation(admin, image_id)
    assert (stored["version"], stored["status"], stored["updated_by"]) == (1, "in_progress", labeler["name"])
    assert points_of(stored)[row_id] == moved
    assert len(history(admin, image_id)) == 1
    assert draft(page, labeler, image_id) is None  # the server has it: nothing left to keep locally


def test_offline_the_edit_stays_in_the_browser_and_reaches_the_server_back_online(admin, project, labeler,
                                                                                 open_page):
    image_id = saved_image(admin, project)
    page = open_image(open_page, labeler, image_id)
    page.wait_for_selector("[data-row-id='r1']")
    page.context.set_offline(True)
    index, center = free_vertex(page, "r0")
    drag(page, center, [center[0] + 30, center[1]])
    moved = vertices(page, "r0")
    expect(page.locator(DIRTY)).to_have_text("● offline — kept in this browser", timeout=AUTOSAVE_DELAY_S * 1000 + 8000)
    assert annotation(admin, image_id)["version"] == 1  # not on the server yet
    kept = draft(page, labeler, image_id)
    assert kept["baseVersion"] == 1 and {r["id"]: r["points"] for r in kept["rows"]}["r0"] == moved

    page.context.set_offline(False)
    wait_saved(page)
    stored = annotation(admin, image_id)
    assert stored["version"] == 2 and stored["updated_by"] == labeler["name"]
    assert points_of(stored) == {"r0": moved, "r1": ROWS_V1[1]["points"]}
    assert draft(page, labeler, image_id) is None


def test_an_autosave_on_a_stale_version_gets_the_conflict_panel_not_an_overwrite(admin, project, labeler,
                                                                                 open_page):
    image_id = project["images"][2]["id"]
    other = new_user(admin, projects=[project["id"]])
    first = open_image(open_page, labeler, image_id)
    second = open_image(open_page, other, image_id)
    first.keyboard.press("Shift+A")
    first.keyboard.press("Control+s")
    wait_saved(first)
    theirs = annotation(admin, image_id)
    assert theirs["updated_by"] == labeler["name"]

    row_id = strongest_row(second)
    index, center = free_vertex(second, row_id)
    drag(second, center, [center[0] + 20, center[1] - 15])
    mine = vertices(second, row_id)
    conflict = second.locator(".conflict")
    expect(conflict).to_be_visible()  # no key pressed: the autosave met the newer version
    expect(conflict).to_contain_text(labeler["name"])
    expect(second.locator(DIRTY)).to_have_text("⚠ conflict")
    assert vertices(second, row_id) == mine
    time.sleep(AUTOSAVE_DELAY_S * 2)  # and it does not try again behind the panel's back
    assert annotation(admin, image_id) == theirs
    expect(conflict).to_be_visible()


# ------------------------------------------------------------------------------------------------
# Submit & next


def test_submit_and_next_says_which_image_it_submitted_on_the_next_one(admin, project, labeler, open_page):
    image = project["images"][0]
    page = open_image(open_page, labeler, image["id"])
    page.get_by_role("button", name="Submit & next").click()
    expect(page).not_to_have_url(re.compile(rf"#/i/{image['id']}(\?.*)?$"))
    page.wait_for_selector(ROWS, state="attached")
    toast = page.locator(".toast")
    expect(toast).to_have_text(f"Submitted {image['filename']} (image {image['id']}).")
    expect(toast).to_be_visible()
    assert opened_id(page) != image["id"]
    assert annotation(admin, image["id"])["status"] == "submitted"
    expect(toast).to_have_count(0)  # it goes by itself after a few seconds


# ------------------------------------------------------------------------------------------------
# Skip and Discard


def test_skip_with_unsaved_edits_asks_and_discard_and_skip_leaves_the_server_version(admin, project, labeler,
                                                                                    open_page):
    image_id = saved_image(admin, project)
    page = open_image(open_page, labeler, image_id)
    page.wait_for_selector("[data-row-id='r1']")
    index, center = free_vertex(page, "r0")
    drag(page, center, [center[0] + 30, center[1]])
    page.get_by_role("button", name="Skip").click()  # at once, before the autosave's pause is over
    ask = page.locator(".confirm")
    expect(ask).to_be_visible()
    expect(ask).to_contain_text("Discard your edits to this image?")
    expect(ask.get_by_role("button")).to_have_text(["Discard & skip", "Save & skip", "Cancel"])
    time.sleep(AUTOSAVE_DELAY_S + 1)  # while it asks, the autosave waits: the edit is still not on the server
    expect(page.locator(DIRTY)).to_contain_text("unsaved")
    assert annotation(admin, image_id)["version"] == 1

    ask.get_by_role("button", name="Discard & skip").click()
    expect(page).not_to_have_url(re.compile(rf"#/i/{image_id}(\?.*)?$"))
    page.wait_for_selector(ROWS, state="attached")
    next_id = opened_id(page)
    assert next_id != image_id
    stored = annotation(admin, image_id)
    assert stored["version"] == 1 and points_of(stored) == {r["id"]: r["points"] for r in ROWS_V1}
    assert len(history(admin, image_id)) == 1
    assert admin.get(f"/api/images/{image_id}").json()["held_by"] is None  # given back
    assert draft(page, labeler, image_id) is None
    expect(page.locator(".toast")).to_contain_text("your edits were discarded")

    # Cancel stays, with the edit, which the autosave then saves as usual.
    row_id = strongest_row(page)
    index, center = free_vertex(page, row_id)
    drag(page, center, [center[0] + 20, center[1]])
    moved = vertices(page, row_id)
    page.get_by_role("button", name="Skip").click()
    page.locator(".confirm").get_by_role("button", name="Cancel").click()
    expect(page.locator(".confirm")).to_be_hidden()
    wait_saved(page)
    assert opened_id(page) == next_id and vertices(page, row_id) == moved
    assert points_of(annotation(admin, next_id))[row_id] == moved


def test_discard_restores_the_server_rows_and_clears_the_draft(admin, project, labeler, open_page):
    image_id = saved_image(admin, project)
    page = open_image(open_page, labeler, image_id)
    page.wait_for_selector("[data-row-id='r1']")
    no_autosave(page)
    index, center = free_vertex(page, "r0")
    drag(page, center, [center[0] + 30, center[1]])
    page.keyboard.press("Escape")
    page.keyboard.press("Tab")
    page.keyboard.press("Tab")  # r1
    page.keyboard.press("Delete")
    assert sorted(row_ids(page, DRAWN_ROWS)) == ["r0"]
    assert draft(page, labeler, image_id) is not None

    page.keyboard.press("d")  # asks first: there are edits
    ask = page.locator(".confirm")
    expect(ask).to_contain_text("Discard your unsaved edits and load the server's version?")
    ask.get_by_role("button", name="Discard", exact=True).click()
    expect(page.locator(MESSAGE)).to_have_text("Discarded your edits to 2 rows: back to version 1")
    page.wait_for_selector("[data-row-id='r1']")
    assert shown_points(page) == {r["id"]: r["points"] for r in ROWS_V1}
    wait_saved(page)
    assert draft(page, labeler, image_id) is None
    assert annotation(admin, image_id)["version"] == 1

    page.reload()  # the edits do not come back
    page.wait_for_selector("[data-row-id='r1']")
    expect(page.locator(".status-badge")).to_contain_text("v1")
    assert shown_points(page) == {r["id"]: r["points"] for r in ROWS_V1}
    expect(page.locator(MESSAGE)).not_to_contain_text("Restored")
    page.keyboard.press("d")  # nothing to lose: no question
    expect(page.locator(MESSAGE)).to_have_text("Nothing to discard: version 1 as the server has it")
    expect(page.locator(".confirm")).to_be_hidden()
