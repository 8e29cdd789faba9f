"""Browser tests of deleting rows and vertices: Delete removes the selected row, one vertex needs a
gesture of its own, and a pre-label stays a pre-label until the labeler changes or accepts it.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py.
"""

from __future__ import annotations

import numpy as np
from playwright.sync_api import expect
from test_ui import (  # noqa: F401 - fixtures
    ROWS,
    annotation,
    chromium,
    drag,
    free_vertex,
    labeler,
    open_image,
    open_page,
    project,
    row_ids,
    select_row,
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


#: The row's drawn curve as image pixels: `count` points evenly spaced along its SVG path.
CURVE_PIXELS_JS = """([rowId, count]) => {
  const path = document.querySelector(`[data-row-id="${rowId}"] .curve`);
  const length = path.getTotalLength();
  return Array.from({length: count}, (_, i) => {
    const p = path.getPointAtLength(length * i / (count - 1));
    return [p.x, p.y];
  });
}"""


def curve_pixels(page, row_id: str, count: int = 120) -> np.ndarray:
    settle(page)
    return np.array(page.evaluate(CURVE_PIXELS_JS, [row_id, count]))


def farthest_gap(a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance from a point of one curve to the other curve (both densely sampled)."""
    distances = np.linalg.norm(a[:, None] - b[None], axis=2)
    return float(max(distances.min(axis=1).max(), distances.min(axis=0).max()))


def test_shift_drag_moves_the_whole_row_as_one_undo_step(admin, project, labeler, open_page):
    image_id = project["images"][0]["id"]
    page = open_image(open_page, labeler, image_id)
    row_id = strongest_row(page)
    before = np.array(vertices(page, row_id))
    index, center = free_vertex(page, row_id)
    zoom = page.evaluate("(id) => document.querySelector(`[data-row-id='${id}'] .curve`).getScreenCTM().a", row_id)

    width = project["images"][0]["width"]
    sideways = 30 if before[:, 0].max() < width / 2 else -30  # towards the middle: room to move

    page.keyboard.down("Shift")
    drag(page, center, [center[0] + sideways, center[1]])
    page.keyboard.up("Shift")

    after = np.array(vertices(page, row_id))
    shift = after - before
    assert np.allclose(shift, shift[0], atol=0.02), "every vertex moves by the same amount"
    assert np.allclose(shift[0], [sideways / zoom, 0.0], atol=1.0 / zoom + 0.02)
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_attribute("data-source", "edited")
    page.keyboard.press("Control+z")
    assert np.array_equal(np.array(vertices(page, row_id)), before)
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_attribute("data-source", "model")


def test_simplify_keeps_four_vertices_that_draw_the_same_curve(admin, project, labeler, open_page):
    image_id = project["images"][1]["id"]
    page = open_image(open_page, labeler, image_id)
    row_id = strongest_row(page)
    assert len(vertices(page, row_id)) > 4  # pre-labels come with more vertices than a person places
    curve = curve_pixels(page, row_id)
    select_row(page, row_id)

    page.keyboard.press("r")

    assert len(vertices(page, row_id)) == 4
    assert farthest_gap(curve_pixels(page, row_id), curve) < 1.0
    page.keyboard.press("Control+s")
    wait_saved(page)
    stored = {r["id"]: r for r in annotation(admin, image_id)["rows"]}[row_id]
    assert len(stored["points"]) == 4 and stored["source"] == "edited"
