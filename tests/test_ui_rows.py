"""Browser tests of the row tools: Delete removes the selected row (one vertex needs a gesture of its
own, and a pre-label stays a pre-label until the labeler changes or accepts it), Shift+drag moves a
row, R simplifies it, a badge shows a row its curve cannot follow, and click-to-row adds a whole row.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py.
"""

from __future__ import annotations

import numpy as np
import test_ui
from playwright.sync_api import expect
from test_snap_route import HEIGHT as FIELD_HEIGHT
from test_snap_route import ROWS as FIELD_ROWS
from test_snap_route import WIDTH as FIELD_WIDTH
from test_snap_route import uploaded_field
from test_ui import (
    ROWS,
    VISIBLE_MODEL_ROWS,
    annotation,
    drag,
    free_vertex,
    open_image,
    row_ids,
    select_row,
    settle,
    strongest_row,
    vertices,
    wait_saved,
)
from users import new_user

# test_ui's fixtures, for pytest to find here by name
chromium, labeler, open_page, project = test_ui.chromium, test_ui.labeler, test_ui.open_page, test_ui.project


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


def draw_row(page, fractions: list[tuple[float, float]]) -> str:
    """Draw a row through points given as fractions of the image (N, clicks, Enter); its id."""
    box = page.locator("svg.canvas image.photo").bounding_box()
    before = set(row_ids(page, "[data-row-id][data-source=human]"))
    page.keyboard.press("n")
    for fx, fy in fractions:
        page.mouse.click(box["x"] + box["width"] * fx, box["y"] + box["height"] * fy)
    page.keyboard.press("Enter")
    (drawn,) = set(row_ids(page, "[data-row-id][data-source=human]")) - before
    return drawn


def test_a_row_its_curve_cannot_follow_shows_its_rms_and_a_straight_one_does_not(admin, project, labeler,
                                                                                   open_page):
    page = open_image(open_page, labeler, project["images"][2]["id"])
    zigzag = draw_row(page, [(0.3, 0.9), (0.45, 0.7), (0.3, 0.5), (0.45, 0.3), (0.3, 0.1)])
    straight = draw_row(page, [(0.7, 0.9), (0.7, 0.5), (0.72, 0.1)])

    badge = page.locator(f"[data-row-id='{zigzag}'] .fit-warning")
    expect(badge).to_be_visible()
    rms = float(page.locator(f"[data-row-id='{zigzag}']").get_attribute("data-misfit-px"))
    assert rms > 3
    shown = badge.text_content()
    assert shown.startswith("rms ") and shown.endswith(" px")
    assert abs(float(shown.split()[1]) - rms) <= 0.051  # one decimal of the same value
    expect(page.locator(f"[data-row-id='{straight}'] .fit-warning")).to_be_hidden()
    assert page.locator(f"[data-row-id='{straight}']").get_attribute("data-misfit-px") is None

    page.keyboard.press("Control+z")  # the straight row goes; undo once more: the zigzag goes too
    page.keyboard.press("Control+z")
    expect(badge).to_have_count(0)


def test_click_to_row_adds_the_whole_row_under_one_click(admin, open_page):
    """C, then one click on a row of plants the labeler deleted: the whole row comes back, on its plants."""
    pid, image_id = uploaded_field(admin)
    labeler = new_user(admin, projects=[pid])
    page = open_image(open_page, labeler, image_id)
    box = page.locator("svg.canvas image.photo").bounding_box()
    truth = FIELD_ROWS[1]
    visible = page.locator(VISIBLE_MODEL_ROWS)
    for _ in range(visible.count()):  # the labeler removes every pre-label it sees
        page.keyboard.press("Tab")
        page.keyboard.press("Delete")
    expect(visible).to_have_count(0)
    before = set(row_ids(page))

    page.keyboard.press("c")
    x, y = truth[len(truth) // 2]
    page.mouse.click(box["x"] + box["width"] * x / FIELD_WIDTH, box["y"] + box["height"] * y / FIELD_HEIGHT)

    expect(page.locator(f"{ROWS}[data-source=edited]")).to_have_count(1)
    (added_id,) = set(row_ids(page)) - before
    added = page.locator(f"[data-row-id='{added_id}']")
    expect(added).to_have_attribute("data-source", "edited")  # the model's candidate, chosen by a person
    curve = curve_pixels(page, added_id)
    assert np.ptp(curve[:, 1]) > 0.8 * FIELD_HEIGHT, "the whole row, not a piece of it"
    order = np.argsort(truth[:, 1])
    gaps = np.abs(curve[:, 0] - np.interp(curve[:, 1], truth[order, 1], truth[order, 0]))
    assert gaps[(curve[:, 1] > 10) & (curve[:, 1] < FIELD_HEIGHT - 10)].max() < 2.0, "on the plants"
    page.keyboard.press("Control+s")
    wait_saved(page)
    stored = {r["id"]: r for r in annotation(admin, image_id)["rows"]}
    assert stored[added_id]["source"] == "edited"
    assert [r["source"] for r in stored.values() if r["source"] != "model"] == ["edited"]


def test_redraw_replaces_the_stretch_between_the_first_and_last_click(admin, project, labeler, open_page):
    image_id = project["images"][0]["id"]
    page = open_image(open_page, labeler, image_id)
    row_id = strongest_row(page)
    select_row(page, row_id)
    before = vertices(page, row_id)
    assert len(before) >= 6
    box = page.locator("svg.canvas image.photo").bounding_box()
    image = project["images"][0]
    to_screen = lambda p: (box["x"] + p[0] * box["width"] / image["width"],  # noqa: E731
                           box["y"] + p[1] * box["height"] / image["height"])
    # Three clicks 12 px beside the row, from its second vertex to its fourth: that stretch is replaced.
    side = 12 if np.mean([v[0] for v in before]) < image["width"] / 2 else -12
    targets = [[before[1][0] + side, before[1][1]], [(before[2][0] + before[3][0]) / 2 + side,
                                                      (before[2][1] + before[3][1]) / 2],
               [before[4][0] + side, before[4][1]]]

    page.keyboard.press("e")
    for target in targets:
        page.mouse.click(*to_screen(target))
    page.keyboard.press("Enter")

    after = vertices(page, row_id)
    assert after[:1] == before[:1] and after[-(len(before) - 5):] == before[5:], "the rest of the row is kept"
    assert np.allclose(after[1:4], targets, atol=0.6), "the clicks replace vertices 1 to 4"
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_attribute("data-source", "edited")
    page.keyboard.press("Control+z")
    assert vertices(page, row_id) == before
