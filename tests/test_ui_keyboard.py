"""Keyboard reach in the editor: Tab goes through the rows by number and then on to the panels with a
visible focus ring, F6 moves between the toolbar, the image and the side panel, and the threshold
slider gives the keys back once it is let go.

Playwright drives Debian's Chromium against a real `rowdetr serve` (demo model), with the fixtures of
tests/test_ui.py.
"""

from __future__ import annotations

import test_ui
from playwright.sync_api import Page, expect
from test_ui import ROWS, open_image, settle

chromium, open_page, project, labeler = test_ui.chromium, test_ui.open_page, test_ui.project, test_ui.labeler

VISIBLE = f"{ROWS}:not([data-hidden])"
FOCUSED = "document.activeElement"


def selected_number(page: Page) -> int | None:
    settle(page)
    numbers = page.eval_on_selector_all(f"{ROWS}.selected", "els => els.map(e => Number(e.dataset.number))")
    return numbers[0] if numbers else None


def focused_region(page: Page) -> str:
    return page.evaluate(f"""() => {{
        const el = {FOCUSED};
        if (el.matches('svg.canvas')) return 'canvas';
        if (el.closest('.toolbar')) return 'toolbar';
        if (el.closest('.side')) return 'side';
        return el.tagName.toLowerCase();
    }}""")


def test_tab_selects_rows_by_number_then_leaves_the_canvas_with_a_focus_ring(open_page, project, labeler):
    page = open_image(open_page, labeler, project["images"][0]["id"])
    visible = page.locator(VISIBLE).count()
    assert visible >= 3, "the demo model shows rows on a mixed image"
    page.locator("svg.canvas").focus()
    numbers = []
    for _ in range(visible):
        page.keyboard.press("Tab")
        numbers.append(selected_number(page))
        assert focused_region(page) == "canvas", "the rows are chosen on the canvas"
    assert numbers == sorted(numbers) and len(set(numbers)) == visible, numbers

    page.keyboard.press("Tab")  # past the last row: on to the side panel, nothing selected
    assert focused_region(page) == "side"
    assert selected_number(page) is None
    style, width = page.evaluate(f"(s => [s.outlineStyle, s.outlineWidth])(getComputedStyle({FOCUSED}))")
    assert style == "solid" and float(width.removesuffix("px")) >= 2, "a ring a keyboard user sees on the dark panel"

    page.keyboard.press("Shift+Tab")  # back onto the canvas, then back through the rows from the last
    assert focused_region(page) == "canvas"
    page.keyboard.press("Shift+Tab")
    assert selected_number(page) == max(numbers)


def test_shift_tab_before_the_first_row_reaches_the_toolbar_whose_buttons_work_by_keyboard(
        open_page, project, labeler):
    page = open_image(open_page, labeler, project["images"][1]["id"])
    page.locator("svg.canvas").focus()
    page.keyboard.press("Tab")
    first = selected_number(page)
    page.keyboard.press("Shift+Tab")  # before the first row: the toolbar's last control
    assert first is not None and focused_region(page) == "toolbar"
    assert selected_number(page) is None
    page.keyboard.press("Shift+Tab")
    # every toolbar button is reachable: walk back to "New row" and press it with Enter
    for _ in range(30):
        if page.evaluate(f"{FOCUSED}.textContent").strip() == "✎ New row":
            break
        page.keyboard.press("Shift+Tab")
    page.keyboard.press("Enter")
    expect(page.locator(".editor")).to_contain_text("New row: click its points")  # drawing a new row


def test_f6_goes_round_toolbar_image_and_side_panel(open_page, project, labeler):
    page = open_image(open_page, labeler, project["images"][2]["id"])
    page.locator("svg.canvas").focus()
    regions = []
    for _ in range(3):
        page.keyboard.press("F6")
        regions.append(focused_region(page))
    assert regions == ["side", "toolbar", "canvas"]
    page.keyboard.press("Shift+F6")
    assert focused_region(page) == "toolbar"
    page.keyboard.press("Shift+F6")
    assert focused_region(page) == "side"


def test_the_slider_gives_the_keys_back_after_a_drag_and_keeps_them_when_tabbed_to(open_page, project, labeler):
    page = open_image(open_page, labeler, project["images"][0]["id"])
    slider = page.locator(".threshold-slider")
    box = slider.bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.3, box["y"] + box["height"] / 2)  # a click is a short drag
    after_drag = slider.input_value()
    assert focused_region(page) == "canvas", "let go, the slider hands the keys to the canvas"
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("Tab")
    assert slider.input_value() == after_drag, "the arrows no longer move the slider"
    assert selected_number(page) is not None, "Tab selects a row again"

    slider.focus()  # reached by keyboard, the slider keeps the arrows
    page.keyboard.press("ArrowRight")
    assert float(slider.input_value()) > float(after_drag)
    assert focused_region(page) == "toolbar"
