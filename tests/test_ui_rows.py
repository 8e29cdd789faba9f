"""Browser tests of deleting rows and vertices: Delete removes the selected row, one vertex needs a
gesture of its own, and a pre-label stays a pre-label until the labeler changes or accepts it.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py.
"""

from __future__ import annotations

from playwright.sync_api import expect
from test_ui import (  # noqa: F401 - fixtures
    ROWS,
    annotation,
    chromium,
    free_vertex,
    labeler,
    open_image,
    open_page,
    project,
    row_ids,
    settle,
    strongest_row,
    vertices,
    wait_saved,
)


def click_vertex(page, row_id: str) -> int:
    """Click (press and release, no move) a vertex of the row that no other handle covers; its index."""
    index, center = free_vertex(page, row_id)
    page.mouse.click(*center)
    settle(page)
    return index


def test_delete_after_clicking_a_vertex_deletes_the_whole_pre_label(admin, project, labeler, open_page):
    image_id = project["images"][0]["id"]
    page = open_image(open_page, labeler, image_id)
    row_id = strongest_row(page)
    others_before = {rid: vertices(page, rid) for rid in row_ids(page) if rid != row_id}

    click_vertex(page, row_id)
    row = page.locator(f"[data-row-id='{row_id}']")
    expect(row).to_have_class("row src-model selected")  # a click selects; it changes nothing
    page.keyboard.press("Delete")

    expect(row).to_have_count(0)
    assert {rid: vertices(page, rid) for rid in row_ids(page)} == others_before
    page.keyboard.press("Control+z")
    expect(row).to_have_attribute("data-source", "model")  # back as it was: still the model's row


def test_alt_delete_removes_one_vertex_and_only_then_the_pre_label_is_edited(admin, project, labeler,
                                                                              open_page):
    image_id = project["images"][1]["id"]
    page = open_image(open_page, labeler, image_id)
    row_id = strongest_row(page)
    before = vertices(page, row_id)

    index = click_vertex(page, row_id)
    row = page.locator(f"[data-row-id='{row_id}']")
    expect(row).to_have_attribute("data-source", "model")
    page.keyboard.press("Alt+Delete")

    expect(row).to_have_attribute("data-source", "edited")
    assert vertices(page, row_id) == before[:index] + before[index + 1:]
    page.keyboard.press("Control+s")
    wait_saved(page)
    stored = {r["id"]: r for r in annotation(admin, image_id)["rows"]}
    assert stored[row_id]["source"] == "edited"
    assert len(stored[row_id]["points"]) == len(before) - 1


def test_delete_without_a_selection_changes_nothing(admin, project, labeler, open_page):
    image_id = project["images"][2]["id"]
    page = open_image(open_page, labeler, image_id)
    before = {rid: vertices(page, rid) for rid in row_ids(page)}
    page.keyboard.press("Escape")
    page.keyboard.press("Delete")
    expect(page.locator(".statusbar .message")).to_contain_text("Select a row first")
    assert {rid: vertices(page, rid) for rid in row_ids(page, ROWS)} == before
