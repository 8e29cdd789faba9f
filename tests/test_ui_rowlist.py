"""Browser tests of the row list beside the canvas: numbered entries with source, score and fit error;
a click selects (the canvas's selection), Ctrl+click builds a multi-selection, Ctrl+drag on the image
box-selects; the eye hides a row (kept and saved), the lock refuses edits; delete selected / all
pre-labels / hidden rows, each one undo step.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py.
"""

from __future__ import annotations

import re

import test_ui
from browser import HIT_JS
from playwright.sync_api import expect
from test_ui import (
    ROWS,
    annotation,
    drag,
    free_curve_point,
    free_vertex,
    open_image,
    row_ids,
    settle,
    strongest_row,
    vertices,
    wait_saved,
)
from test_ui_rows import draw_row

# test_ui's fixtures, for pytest to find here by name
chromium, labeler, open_page, project = test_ui.chromium, test_ui.labeler, test_ui.open_page, test_ui.project

ENTRIES = ".row-list li[data-entry-id]"


def entry(page, row_id: str):
    return page.locator(f".row-list li[data-entry-id='{row_id}']")


def selected_on_canvas(page) -> set[str]:
    return set(row_ids(page, f"{ROWS}.selected"))


def selected_in_list(page) -> set[str]:
    settle(page)
    return set(page.eval_on_selector_all(f"{ENTRIES}.selected", "els => els.map(e => e.dataset.entryId)"))


def visible_rows(page) -> list[str]:
    return row_ids(page, f"{ROWS}:not([data-hidden])")


def message(page):
    return page.locator(".statusbar .message")


def test_the_list_numbers_every_row_left_to_right_and_shares_the_selection_with_the_canvas(
        admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][0]["id"])
    ids = row_ids(page)
    expect(page.locator(ENTRIES)).to_have_count(len(ids))  # hidden pre-labels have their entry too
    listed = page.eval_on_selector_all(ENTRIES, "els => els.map(e => [e.dataset.entryId, Number(e.dataset.number)])")
    assert [number for _, number in listed] == list(range(1, len(ids) + 1))
    # Numbered left to right by where each curve starts at the bottom; the canvas shows the same numbers.
    start_x = {rid: float(re.match(r"M([-\d.]+)", page.get_attribute(f"[data-row-id='{rid}'] .curve", "d"))[1])
               for rid in ids}
    assert [start_x[rid] for rid, _ in listed] == sorted(start_x.values())
    for rid, number in listed:
        expect(page.locator(f"[data-row-id='{rid}'] .row-number")).to_have_text(str(number))
    # The threshold's hidden pre-labels are marked as such.
    hidden = set(row_ids(page, f"{ROWS}[data-hidden]"))
    assert hidden, "the synthetic image has pre-labels below 0.50"
    for rid in hidden:
        expect(entry(page, rid).locator(".below")).to_have_text("< 0.50")
    shown = visible_rows(page)
    expect(entry(page, shown[0]).locator(".below")).to_have_text("")
    score = float(page.get_attribute(f"[data-row-id='{shown[0]}']", "data-score"))
    expect(entry(page, shown[0]).locator(".score")).to_have_text(f"{score:.2f}")
    expect(entry(page, shown[0]).locator(".source")).to_have_text("pre-label")

    first, second = shown[0], shown[-1]
    entry(page, first).click()
    assert selected_on_canvas(page) == {first} and selected_in_list(page) == {first}
    page.mouse.click(*free_curve_point(page, second))  # and the other way round
    assert selected_on_canvas(page) == {second} and selected_in_list(page) == {second}

    # Shift+click: every drawn row from the selected one to the clicked one, in the list's order.
    number = dict(listed)
    by_number = sorted(shown, key=number.get)
    entry(page, by_number[0]).click()
    entry(page, by_number[2]).click(modifiers=["Shift"])
    between = {rid for rid in shown if number[by_number[0]] <= number[rid] <= number[by_number[2]]}
    assert len(between) == 3 and selected_on_canvas(page) == between and selected_in_list(page) == between


def test_ctrl_click_two_entries_and_delete_selected_removes_exactly_them_in_one_undo_step(
        admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][1]["id"])
    page.keyboard.press("1")  # threshold 0.1: more rows to choose from
    shown = visible_rows(page)
    assert len(shown) >= 3
    before = {rid: vertices(page, rid) for rid in row_ids(page)}
    a, b = shown[0], shown[2]

    entry(page, a).click()
    entry(page, b).click(modifiers=["Control"])
    assert selected_on_canvas(page) == {a, b} and selected_in_list(page) == {a, b}
    expect(page.locator(".row-list-summary")).to_contain_text("2 selected")
    page.get_by_role("button", name="Delete selected").click()

    expect(message(page)).to_have_text("Deleted 2 rows")
    assert set(row_ids(page)) == set(before) - {a, b}
    assert {rid: vertices(page, rid) for rid in row_ids(page)} == {k: v for k, v in before.items() if k not in (a, b)}
    expect(page.locator(ENTRIES)).to_have_count(len(before) - 2)
    counts = page.locator(".side p.counts strong")  # the side panel's count follows the edit
    expect(counts).to_have_text(f"{len(before) - 2} rows")
    page.keyboard.press("Control+z")  # one step brings both back
    assert {rid: vertices(page, rid) for rid in row_ids(page)} == before
    expect(counts).to_have_text(f"{len(before)} rows")
    expect(message(page)).to_have_text("Undid: Deleted 2 rows")


def test_the_side_panel_names_every_selected_row_by_its_number_and_the_one_keys_act_on(
        admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][2]["id"])
    shown = visible_rows(page)
    assert len(shown) >= 3
    number = {rid: entry(page, rid).get_attribute("data-number") for rid in shown}
    a, b = shown[0], shown[2]
    entry(page, a).click()
    panel = page.locator(".selected-row")
    expect(panel).to_contain_text(f"Row #{number[a]}")
    expect(panel.locator(".several")).to_have_count(0)
    entry(page, b).click(modifiers=["Control"])
    listed = ", ".join(f"#{n}" for n in sorted(int(number[r]) for r in (a, b)))
    expect(panel.locator(".several")).to_have_text(f"2 rows selected ({listed}); keys act on")
    expect(panel.locator("strong")).to_have_text(f"Row #{number[b]}")


def test_ctrl_drag_on_the_image_selects_the_rows_whose_curve_passes_through_the_box(
        admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][2]["id"])
    page.keyboard.press("Shift+x")  # the pre-labels go: the drawn rows below are all there is
    expect(page.locator(f"{ROWS}[data-source=model]")).to_have_count(0)
    left = draw_row(page, [(0.25, 0.9), (0.25, 0.5), (0.25, 0.1)])
    middle = draw_row(page, [(0.5, 0.9), (0.5, 0.5), (0.5, 0.1)])
    # Its bounding box overlaps the box's right end, its curve passes right of it (x 0.75 at its height).
    diagonal = draw_row(page, [(0.55, 0.9), (0.75, 0.5), (0.95, 0.1)])
    page.keyboard.press("Escape")
    box = page.locator("svg.canvas image.photo").bounding_box()
    at = lambda fx, fy: (box["x"] + box["width"] * fx, box["y"] + box["height"] * fy)  # noqa: E731
    assert page.evaluate(HIT_JS, list(at(0.15, 0.45)))["rowId"] is None  # the drag starts on empty space

    page.keyboard.down("Control")
    drag(page, list(at(0.15, 0.45)), list(at(0.62, 0.55)))
    page.keyboard.up("Control")

    assert selected_on_canvas(page) == {left, middle} and selected_in_list(page) == {left, middle}
    expect(message(page)).to_have_text("2 rows in the box")
    assert diagonal not in selected_on_canvas(page)
    expect(page.locator("svg.canvas .select-box")).to_be_hidden()


def test_a_hidden_row_leaves_the_canvas_but_a_save_keeps_it(admin, project, labeler, open_page):
    image_id = project["images"][0]["id"]
    page = open_image(open_page, labeler, image_id)
    row_id = strongest_row(page)
    on_curve = free_curve_point(page, row_id)
    eye = entry(page, row_id).locator("button.eye")
    expect(eye).to_have_attribute("title", re.compile("only in this editor, not saved"))

    eye.click()
    expect(page.locator(f"[data-row-id='{row_id}']")).to_be_hidden()
    expect(eye).to_have_attribute("aria-pressed", "true")
    assert page.evaluate(HIT_JS, on_curve)["rowId"] != row_id  # not hit-testable either
    page.mouse.click(*on_curve)
    assert row_id not in selected_on_canvas(page)
    page.keyboard.press("Control+s")
    wait_saved(page)
    assert row_id in {r["id"] for r in annotation(admin, image_id)["rows"]}

    eye.click()
    expect(page.locator(f"[data-row-id='{row_id}']")).to_be_visible()


def test_a_locked_row_refuses_a_drag_and_a_delete(admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][1]["id"])
    row_id = strongest_row(page)
    before = vertices(page, row_id)
    number = entry(page, row_id).get_attribute("data-number")
    entry(page, row_id).locator("button.lock").click()
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_attribute("data-locked", "true")

    index, center = free_vertex(page, row_id)
    drag(page, center, [center[0] + 25, center[1] + 10])
    assert vertices(page, row_id) == before
    expect(message(page)).to_have_text(f"Row {number} is locked: unlock it first (L, or its lock in the row list)")
    page.keyboard.down("Shift")  # nor does the whole row move
    drag(page, center, [center[0] + 25, center[1]])
    page.keyboard.up("Shift")
    assert vertices(page, row_id) == before
    entry(page, row_id).click()
    page.keyboard.press("Delete")
    expect(message(page)).to_contain_text(f"Row {number} is locked")
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_attribute("data-source", "model")
    assert vertices(page, row_id) == before

    page.keyboard.press("l")  # unlocked: Delete deletes it
    expect(message(page)).to_have_text("Unlocked 1 row")
    page.keyboard.press("Delete")
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_count(0)


def test_delete_all_pre_labels_leaves_the_rows_people_made(admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][2]["id"])
    accepted = strongest_row(page)
    entry(page, accepted).click()
    page.keyboard.press("a")
    expect(page.locator(f"[data-row-id='{accepted}']")).to_have_attribute("data-source", "edited")
    drawn = draw_row(page, [(0.5, 0.9), (0.52, 0.5), (0.55, 0.1)])
    models = row_ids(page, f"{ROWS}[data-source=model]")  # hidden ones included
    assert len(models) >= 2
    everything = {rid: vertices(page, rid) for rid in row_ids(page)}

    page.get_by_role("button", name="Delete pre-labels").click()

    expect(message(page)).to_have_text(f"Deleted {len(models)} pre-labels")
    assert set(row_ids(page)) == {accepted, drawn}
    expect(entry(page, drawn).locator(".source")).to_have_text("drawn")
    expect(entry(page, accepted).locator(".source")).to_have_text("edited")
    page.keyboard.press("Control+z")
    assert {rid: vertices(page, rid) for rid in row_ids(page)} == everything


def test_delete_hidden_removes_the_rows_below_the_threshold_and_those_hidden_by_their_eye(
        admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][0]["id"])
    below = set(row_ids(page, f"{ROWS}[data-hidden]"))
    eye_hidden = strongest_row(page)
    entry(page, eye_hidden).locator("button.eye").click()
    kept = set(row_ids(page)) - below - {eye_hidden}
    assert below and kept

    page.keyboard.press("x")

    expect(message(page)).to_have_text(f"Deleted {len(below) + 1} hidden rows")
    assert set(row_ids(page)) == kept
    page.keyboard.press("Control+z")
    assert set(row_ids(page)) == kept | below | {eye_hidden}


def test_the_list_highlights_the_rms_of_a_row_its_curve_cannot_follow(admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][1]["id"])
    zigzag = draw_row(page, [(0.3, 0.9), (0.45, 0.7), (0.3, 0.5), (0.45, 0.3), (0.3, 0.1)])
    straight = draw_row(page, [(0.7, 0.9), (0.7, 0.5), (0.72, 0.1)])

    rms = float(page.locator(f"[data-row-id='{zigzag}']").get_attribute("data-misfit-px"))
    assert rms > 3
    misfit = entry(page, zigzag).locator(".fit")
    expect(misfit).to_have_class("fit misfit")
    badge = page.locator(f"[data-row-id='{zigzag}'] .fit-warning").text_content()  # "rms 41.1 px"
    expect(misfit).to_have_text(badge.removeprefix("rms "))
    assert page.eval_on_selector(f".row-list li[data-entry-id='{zigzag}'] .fit",
                                 "e => getComputedStyle(e).color") == "rgb(255, 82, 82)"
    expect(entry(page, straight).locator(".fit")).to_have_class("fit")
    expect(entry(page, straight).locator(".source")).to_have_text("drawn")
    expect(entry(page, straight).locator(".score")).to_have_text("—")
