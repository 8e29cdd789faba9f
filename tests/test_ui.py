"""Browser tests of the labeling UI: Playwright drives Debian's Chromium against a real `rowdetr serve`.

Each test logs in as its own user in a fresh browser context (cookies and localStorage of its own) and
checks what a labeler sees (the DOM: rows carry data-row-id / data-source, handles data-vertex-index)
and what the server stored (the API), never numbers written into the test.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from browser import CHROMIUM, CURVE_POINT_JS, HIT_JS, VERTEX_CENTER_JS, VERTICES_JS, launch_chromium, log_in
from fields import line, plant_row, soil
from playwright.sync_api import Page, expect, sync_playwright
from samples import synthetic_png
from users import new_user

from rowdetr.inference import encode_image

ROOT = Path(__file__).resolve().parent.parent
SCREENSHOT = ROOT / "docs" / "images" / "editor.png"  # rewritten only with ROWDETR_UPDATE_SCREENSHOTS=1
VIEWPORT = {"width": 1280, "height": 800}
ROWS = "[data-row-id]"
VISIBLE_MODEL_ROWS = "[data-row-id][data-source=model]:not([data-hidden])"
expect.set_options(timeout=15_000)  # the machine running the suite may be busy with other tests




# ------------------------------------------------------------------------------------------------
# Fixtures: one server and one browser for the module, a project and users per test


@pytest.fixture(scope="module")
def chromium():
    if not Path(CHROMIUM).exists():  # a failure, not a skip: these are the only tests of the browser UI
        pytest.fail(f"Chromium is not at {CHROMIUM}: run `bash scripts/services.sh` (Debian's chromium package)",
                    pytrace=False)
    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        yield browser
        browser.close()


@pytest.fixture()
def project(admin):
    """A project with three synthetic images."""
    response = admin.post("/api/projects", json={"name": f"ui-{time.monotonic_ns()}"})
    assert response.status_code == 201, response.text
    pid = response.json()["id"]
    files = [("files", (f"field_{i}.png", synthetic_png(40 + i), "image/png")) for i in range(3)]
    uploaded = admin.post(f"/api/projects/{pid}/images", files=files)
    assert uploaded.status_code == 201, uploaded.text
    return {"id": pid, "name": response.json()["name"], "images": uploaded.json()}


@pytest.fixture()
def labeler(admin, project):
    return new_user(admin, projects=[project["id"]])


@pytest.fixture()
def open_page(chromium, server):
    """open_page(user) -> a logged-in page of a new browser context (its own cookies and storage)."""
    contexts = []

    def open_(user: dict, hash_: str = "#/") -> Page:
        context = chromium.new_context(viewport=VIEWPORT)
        contexts.append(context)
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        # the server's Content-Security-Policy allows no inline script or style: a page that needs one breaks
        page.on("console", lambda m: errors.append(m.text) if "Content Security Policy" in m.text else None)
        page.js_errors = errors
        log_in(context, server.url, user["token"])
        page.goto(f"{server.url}/{hash_}")
        return page

    yield open_
    for context in contexts:
        for page in context.pages:
            assert not getattr(page, "js_errors", []), page.js_errors
        context.close()


def open_image(open_page, user: dict, image_id: int, mode: str = "") -> Page:
    page = open_page(user, f"#/i/{image_id}{'?mode=' + mode if mode else ''}")
    page.wait_for_selector(ROWS, state="attached")
    expect(page.locator(".status-badge")).to_contain_text("v")
    return page


def annotation(admin, image_id: int) -> dict:
    response = admin.get(f"/api/images/{image_id}/annotation")
    assert response.status_code == 200, response.text
    return response.json()


def predicted_scores(admin, image_id: int, threshold: float = 0.05) -> list[float]:
    response = admin.post(f"/api/images/{image_id}/predict", json={"threshold": threshold})
    assert response.status_code == 200, response.text
    return [row["score"] for row in response.json()["rows"]]


def settle(page: Page) -> None:
    """Wait until the view has drawn the last input (it renders once per animation frame)."""
    page.evaluate("() => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done)))")


def row_ids(page: Page, selector: str = ROWS) -> list[str]:
    settle(page)
    return page.eval_on_selector_all(selector, "els => els.map(e => e.dataset.rowId)")


def vertices(page: Page, row_id: str) -> list[list[float]]:
    settle(page)
    return page.evaluate(VERTICES_JS, row_id)


def free_vertex(page: Page, row_id: str, avoid_ends: bool = True) -> tuple[int, list[float]]:
    """A vertex of the row whose handle is the topmost element at its centre (not under a neighbour)."""
    count = len(vertices(page, row_id))
    for index in range(1, count - 1) if avoid_ends else range(count):
        center = page.evaluate(VERTEX_CENTER_JS, [row_id, index])
        if page.evaluate(HIT_JS, center) == {"rowId": row_id, "vertex": index, "hit": False}:
            return index, center
    raise AssertionError(f"row {row_id}: every handle is covered")


def free_curve_point(page: Page, row_id: str) -> list[float]:
    """A screen point on the row's curve, between two handles, where a click reaches this row's curve."""
    for fraction in np.linspace(0.2, 0.8, 25):
        point = page.evaluate(CURVE_POINT_JS, [row_id, float(fraction)])
        if page.evaluate(HIT_JS, point) == {"rowId": row_id, "vertex": None, "hit": True}:
            return point
    raise AssertionError(f"row {row_id}: no free point on the curve")


def select_row(page: Page, row_id: str) -> None:
    """Tab through the rows on the canvas until `row_id` is selected (keyboard selection works for any row)."""
    for _ in range(len(row_ids(page)) + 2):
        if page.locator(f"{ROWS}.selected").count() and row_ids(page, f"{ROWS}.selected") == [row_id]:
            return
        if not page.evaluate("document.activeElement.matches('svg.canvas')"):
            page.locator("svg.canvas").focus()  # Tab past the last row went on to the side panel
        page.keyboard.press("Tab")
    raise AssertionError(f"could not select row {row_id}")


def drag(page: Page, start: list[float], end: list[float], steps: int = 8) -> None:
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*end, steps=steps)
    page.mouse.up()


def empty_spot(page: Page, box: dict) -> list[float]:
    """A screen point on the image that no row or handle covers (for drawing clicks)."""
    for fy in np.linspace(0.85, 0.15, 15):
        for fx in np.linspace(0.05, 0.95, 31):
            point = [box["x"] + box["width"] * fx, box["y"] + box["height"] * fy]
            if page.evaluate(HIT_JS, point)["rowId"] is None:
                return point
    raise AssertionError("no empty spot on the image")


def no_autosave(page: Page) -> None:
    """This user's own autosave delay (a preference in this browser), ten minutes: edits wait for Ctrl+S."""
    page.evaluate("() => localStorage.setItem('rowdetr.pref.autosave.delayMs', JSON.stringify(600000))")


def wait_saved(page: Page) -> None:
    expect(page.locator(".statusbar .dirty")).to_have_text("✓ saved")


def scored_rows(page: Page, source: str = "model") -> list[tuple[float, str]]:
    """(score, row id) of the rows of `source` the page shows, visible or hidden."""
    settle(page)
    return [tuple(pair) for pair in page.eval_on_selector_all(
        f"[data-row-id][data-source={source}]", "els => els.map(e => [Number(e.dataset.score), e.dataset.rowId])")]


def strongest_row_of(page: Page, source: str) -> str:
    """The row of `source` with the highest score (the most likely to be a real row, so visible)."""
    scored = scored_rows(page, source)
    assert scored, f"no {source} rows"
    return max(scored)[1]


def strongest_row(page: Page) -> str:
    return strongest_row_of(page, "model")


# ------------------------------------------------------------------------------------------------
# Log in, projects, queue, next image


def test_login_projects_queue_and_next_image_skips_held_ones(server, admin, project, labeler, chromium):
    first_id = project["images"][0]["id"]
    other = new_user(admin, projects=[project["id"]])
    with server.client(other["token"]) as client:  # another labeler takes the first image
        held = client.get(f"/api/projects/{project['id']}/next")
    assert held.status_code == 200 and held.json()["id"] == first_id

    context = chromium.new_context(viewport=VIEWPORT)
    page = context.new_page()
    page.goto(server.url)
    page.fill("input[name=token]", "not-a-token")
    page.click("button[type=submit]")
    expect(page.locator(".login .message")).to_contain_text("unknown token")  # the server's detail
    page.fill("input[name=token]", labeler["token"])
    page.click("button[type=submit]")
    expect(page.locator(".header .user")).to_contain_text(labeler["name"])

    row = page.locator(f"tr[data-project-id='{project['id']}']")
    expect(row.locator("td[data-status=unlabeled]")).to_have_text("3")
    row.get_by_role("link", name=project["name"]).click()
    expect(page.locator("tr[data-image-id]")).to_have_count(3)
    expect(page.locator(f"tr[data-image-id='{first_id}']")).to_contain_text(other["name"])
    page.select_option("select[aria-label='status filter']", "submitted")
    expect(page.locator("tr[data-image-id]")).to_have_count(0)
    page.select_option("select[aria-label='status filter']", "unlabeled")
    expect(page.locator("tr[data-image-id]")).to_have_count(3)

    page.get_by_role("button", name="Next image").click()
    page.wait_for_selector(ROWS, state="attached")
    opened = int(page.url.split("#/i/")[1].split("?")[0])
    assert opened != first_id  # held by the other labeler
    assert admin.get(f"/api/images/{opened}").json()["held_by"] == labeler["name"]
    # The model's rows at or above the default threshold 0.5 are shown, with their scores.
    scores = predicted_scores(admin, opened)
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.5 for s in scores))
    labels = page.eval_on_selector_all(f"{VISIBLE_MODEL_ROWS} .score", "els => els.map(e => e.textContent)")
    assert sorted(labels) == sorted(f"{s:.2f}" for s in scores if s >= 0.5)

    # Skip gives the image back and opens the next free one after it (the held first one is passed over)
    page.get_by_role("button", name="Skip").click()
    page.wait_for_url(lambda url: f"#/i/{opened}" not in url)
    page.wait_for_selector(ROWS, state="attached")
    skipped_to = int(page.url.split("#/i/")[1].split("?")[0])
    assert skipped_to not in (opened, first_id)
    assert admin.get(f"/api/images/{opened}").json()["held_by"] is None
    assert admin.get(f"/api/images/{skipped_to}").json()["held_by"] == labeler["name"]
    context.close()


# ------------------------------------------------------------------------------------------------
# Editing with the mouse, undo / redo, save, reload


def test_drag_insert_delete_draw_undo_redo_save_reload(admin, project, labeler, open_page):
    image_id = project["images"][0]["id"]
    page = open_image(open_page, labeler, image_id)
    no_autosave(page)  # the save below is the first: version 1
    row_id = strongest_row(page)

    # Drag a vertex: the handle and the curve follow, the pre-label becomes "edited".
    before, curve_before = vertices(page, row_id), page.get_attribute(f"[data-row-id='{row_id}'] .curve", "d")
    index, center = free_vertex(page, row_id)
    toward_middle = 30 if before[index][0] < 320 else -30
    drag(page, center, [center[0] + toward_middle, center[1] + 10])
    after = vertices(page, row_id)
    assert abs(after[index][0] - before[index][0]) > 10
    assert [p for i, p in enumerate(after) if i != index] == [p for i, p in enumerate(before) if i != index]
    assert page.get_attribute(f"[data-row-id='{row_id}'] .curve", "d") != curve_before
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_attribute("data-source", "edited")

    # Click on the (selected) row's curve between two handles: a vertex is inserted there.
    page.mouse.click(*free_curve_point(page, row_id))
    assert len(vertices(page, row_id)) == len(before) + 1
    # Alt+click a handle deletes it.
    index, center = free_vertex(page, row_id)
    page.keyboard.down("Alt")
    page.mouse.click(*center)
    page.keyboard.up("Alt")
    moved = vertices(page, row_id)
    assert len(moved) == len(before)

    # Draw a new row point by point; Enter finishes it.
    box = page.locator("svg.canvas image.photo").bounding_box()
    page.keyboard.press("n")
    clicks = []
    for fy in (0.85, 0.55, 0.25):
        point = empty_spot(page, {**box, "y": box["y"] + box["height"] * (fy - 0.1), "height": box["height"] * 0.2})
        page.mouse.click(*point)
        clicks.append(point)
    page.keyboard.press("Enter")
    human = page.locator("[data-row-id][data-source=human]")
    expect(human).to_have_count(1)
    drawn_id = human.get_attribute("data-row-id")
    drawn = vertices(page, drawn_id)
    assert len(drawn) == 3

    # Undo takes the new row away, redo brings it back; undo twice more restores the deleted vertex.
    page.keyboard.press("Control+z")
    expect(human).to_have_count(0)
    page.keyboard.press("Control+Shift+z")
    expect(human).to_have_count(1)
    page.keyboard.press("Control+z")
    page.keyboard.press("Control+z")
    assert len(vertices(page, row_id)) == len(before) + 1
    page.keyboard.press("Control+Shift+z")
    page.keyboard.press("Control+Shift+z")
    assert vertices(page, row_id) == moved and len(vertices(page, drawn_id)) == 3

    # Save: the server has exactly what the page shows.
    page.keyboard.press("Control+s")
    wait_saved(page)
    stored = annotation(admin, image_id)
    assert stored["version"] == 1 and stored["status"] == "in_progress" and stored["seconds_spent"] > 0
    by_id = {row["id"]: row for row in stored["rows"]}
    assert by_id[row_id]["source"] == "edited" and by_id[row_id]["points"] == moved
    assert by_id[drawn_id]["source"] == "human" and by_id[drawn_id]["points"] == drawn
    assert sorted(by_id) == sorted(row_ids(page))  # every row, also those hidden by the slider

    # Reload: the page shows the stored annotation, the edit included.
    page.reload()
    page.wait_for_selector(f"[data-row-id='{drawn_id}']")
    assert vertices(page, row_id) == moved and vertices(page, drawn_id) == drawn
    expect(page.locator(".status-badge")).to_contain_text("v1")


def test_rows_not_selected_show_dots_and_a_press_on_a_dot_takes_that_vertex(admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][1]["id"])
    model_rows = [row_id for _, row_id in sorted(scored_rows(page), reverse=True)]
    row_id, other_id = model_rows[:2]
    row = page.locator(f"svg.canvas [data-row-id='{row_id}']")

    # Not selected: no handle is drawn, one dot per vertex is.
    before = vertices(page, row_id)
    expect(row.locator("[data-vertex-index]").first).to_be_hidden()
    expect(row.locator(".dots")).to_be_visible()
    assert row.locator(".dots").get_attribute("d").count("h0") == len(before)

    # A press on a dot of a row not selected drags that very vertex, and the row is selected with its handles.
    index, center = free_vertex(page, row_id)
    drag(page, center, [center[0] + 25, center[1] + 15])
    after = vertices(page, row_id)
    assert after[index][0] - before[index][0] > 10
    assert [p for i, p in enumerate(after) if i != index] == [p for i, p in enumerate(before) if i != index]
    expect(row).to_have_class(re.compile(r"\bselected\b"))
    expect(row.locator(f"[data-vertex-index='{index}']")).to_be_visible()
    expect(row.locator(".dots")).to_be_hidden()

    # Alt+click on another row's dot deletes exactly that vertex.
    others = vertices(page, other_id)
    index, center = free_vertex(page, other_id)
    page.keyboard.down("Alt")
    page.mouse.click(*center)
    page.keyboard.up("Alt")
    assert vertices(page, other_id) == others[:index] + others[index + 1:]


def test_labels_rest_while_the_wheel_zooms_and_return_at_the_new_scale(admin, project, labeler, open_page):
    page = open_image(open_page, labeler, project["images"][0]["id"])
    label = page.locator(f"svg.canvas [data-row-id='{strongest_row(page)}'] .score")
    expect(label).to_be_visible()
    size_before = float(label.evaluate("(t) => parseFloat(getComputedStyle(t).fontSize)"))
    # Record whether the label was laid out while the zoom went on (a MutationObserver sees the class come).
    page.evaluate("""(label) => {
      window.__labelWhileZooming = [];
      new MutationObserver(() => {
        const svg = document.querySelector('svg.canvas');
        if (svg.classList.contains('zooming')) window.__labelWhileZooming.push(getComputedStyle(label).display);
      }).observe(document.querySelector('svg.canvas'), {attributes: true, attributeFilter: ['class']});
    }""", label.element_handle())
    box = page.locator("svg.canvas").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    for _ in range(4):
        page.mouse.wheel(0, -120)
        settle(page)
    expect(label).to_be_visible()  # back once the wheel rests
    seen = page.evaluate("() => window.__labelWhileZooming")
    assert seen and set(seen) == {"none"}, seen
    # It came back at its screen size: the font shrinks in image pixels as the image grows.
    zoom = float(page.locator("svg.canvas").evaluate("(svg) => getComputedStyle(svg).getPropertyValue('--zoom')"))
    size_after = float(label.evaluate("(t) => parseFloat(getComputedStyle(t).fontSize)"))
    assert size_after < size_before and size_after * zoom == pytest.approx(12, rel=0.02)


def test_unsaved_edit_survives_reload_and_flagged_rows_are_not_sent(admin, project, labeler, open_page):
    image_id = project["images"][1]["id"]
    page = open_image(open_page, labeler, image_id)
    no_autosave(page)  # the edit stays in the browser only, across the reload
    row_id = strongest_row(page)
    index, center = free_vertex(page, row_id)
    drag(page, center, [center[0] - 25, center[1]])
    moved = vertices(page, row_id)
    expect(page.locator(".statusbar .dirty")).to_contain_text("unsaved")

    page.reload()  # not saved yet: the browser kept it
    page.wait_for_selector(f"[data-row-id='{row_id}']")
    expect(page.locator(".statusbar .message")).to_contain_text("Restored your unsaved edits")
    assert vertices(page, row_id) == moved
    assert annotation(admin, image_id)["version"] == 0

    # Delete vertices down to one: the row is flagged, and a save leaves it out.
    select_row(page, row_id)
    while len(vertices(page, row_id)) > 1:
        page.keyboard.press("]")
        page.keyboard.press("Alt+Delete")
    expect(page.locator(f"[data-row-id='{row_id}']")).to_have_class("row src-edited invalid selected")
    page.keyboard.press("Control+s")
    expect(page.locator(".statusbar .message")).to_contain_text("1 flagged row not sent")
    stored = annotation(admin, image_id)
    assert stored["version"] == 1 and row_id not in {row["id"] for row in stored["rows"]}
    # Submitting is refused while a row is flagged; a draw with one point is no row either.
    page.keyboard.press("Control+Enter")
    expect(page.locator(".statusbar .message")).to_contain_text("flagged")
    assert annotation(admin, image_id)["status"] == "in_progress"
    page.keyboard.press("n")
    page.mouse.click(*empty_spot(page, page.locator("svg.canvas image.photo").bounding_box()))
    page.keyboard.press("Enter")
    expect(page.locator(".statusbar .message")).to_contain_text("needs at least 2 distinct points")
    page.keyboard.press("Escape")


# ------------------------------------------------------------------------------------------------
# Two labelers, one image


def test_two_pages_editing_the_same_image_get_the_conflict_and_lose_nothing(admin, project, labeler, open_page):
    image_id = project["images"][2]["id"]
    other = new_user(admin, projects=[project["id"]])
    first = open_image(open_page, labeler, image_id)
    second = open_image(open_page, other, image_id)

    first.keyboard.press("Shift+A")  # accept every visible pre-label
    first.keyboard.press("Control+s")
    wait_saved(first)
    theirs = annotation(admin, image_id)
    assert theirs["version"] == 1 and {row["source"] for row in theirs["rows"]} >= {"edited"}

    row_id = strongest_row(second)
    index, center = free_vertex(second, row_id)
    drag(second, center, [center[0] + 20, center[1] - 15])
    mine = vertices(second, row_id)
    second.keyboard.press("Control+s")
    conflict = second.locator(".conflict")
    expect(conflict).to_be_visible()
    expect(second.locator(".statusbar .message")).to_contain_text("version conflict")  # the server's detail
    expect(conflict).to_contain_text(labeler["name"])
    # The other version is drawn; my edit is still there.
    expect(second.locator("[data-their-row-id]")).to_have_count(len(theirs["rows"]))
    assert vertices(second, row_id) == mine
    assert annotation(admin, image_id)["version"] == 1

    second.get_by_role("button", name="Keep mine").click()
    second.get_by_role("button", name="Take over and save").click()  # the first labeler still holds the image
    wait_saved(second)
    expect(conflict).to_be_hidden()
    stored = annotation(admin, image_id)
    assert stored["version"] == 2 and stored["updated_by"] == other["name"]
    assert {row["id"]: row for row in stored["rows"]}[row_id]["points"] == mine
    history = admin.get(f"/api/images/{image_id}/history").json()
    assert [(r["version"], r["updated_by"]) for r in history] == [(2, other["name"]), (1, labeler["name"])]

    # The first page saves again on its old version: it is told, and may take the other version (undoable).
    own_ids = sorted(row_ids(first))
    own_row = strongest_row_of(first, "edited")
    index, center = free_vertex(first, own_row)
    drag(first, center, [center[0] - 10, center[1] + 10])
    first.keyboard.press("Control+s")
    expect(first.locator(".conflict")).to_be_visible()
    first.get_by_role("button", name="Take theirs").click()
    expect(first.locator(".conflict")).to_be_hidden()
    assert sorted(row_ids(first)) == sorted(row["id"] for row in stored["rows"]) and vertices(first, row_id) == mine
    first.keyboard.press("Control+z")  # my rows are back
    assert sorted(row_ids(first)) == own_ids
    expect(first.locator(".statusbar .dirty")).to_contain_text("unsaved")


# ------------------------------------------------------------------------------------------------
# The confidence slider


def test_queue_page_follows_a_pre_label_job_started_elsewhere(admin, open_page):
    pid = admin.post("/api/projects", json={"name": f"job-{time.monotonic_ns()}"}).json()["id"]
    files = [("files", (f"tiny_{i}.png", synthetic_png(900 + i, (64, 64)), "image/png")) for i in range(150)]
    assert admin.post(f"/api/projects/{pid}/images", files=files).status_code == 201
    job = admin.post(f"/api/projects/{pid}/prelabel", json={}).json()  # a pipeline starts it, not this page
    reviewer = new_user(admin, "reviewer", projects=[pid])
    page = open_page(reviewer, f"#/p/{pid}")
    expect(page.locator(".job")).to_contain_text(f"Pre-label job {job['id']}: ")
    # when it ends the queue reloads with the new counts
    expect(page.locator(".counts a[data-status=prelabeled] strong")).to_have_text("150", timeout=60_000)


def test_confidence_slider_hides_low_score_rows_live(admin, project, labeler, open_page):
    image_id = project["images"][0]["id"]
    scores = predicted_scores(admin, image_id)
    page = open_image(open_page, labeler, image_id)
    assert len(row_ids(page)) == len(scores)
    for threshold in (0.05, 0.3, 0.75, 0.95):
        page.eval_on_selector(".threshold-slider", "(el, t) => { el.value = t; el.dispatchEvent(new Event('input', "
                              "{bubbles: true})); }", threshold)
        expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= threshold for s in scores))
        expect(page.locator(".threshold-value")).to_have_text(f"{threshold:.2f}")
    expect(page.locator(f"[data-row-id='{min(scored_rows(page))[1]}']")).to_be_hidden()
    expect(page.locator(f"[data-row-id='{max(scored_rows(page))[1]}']")).to_be_visible()
    page.keyboard.press("2")  # keys set it too
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.2 for s in scores))

    # Accepted rows stay visible at any threshold; people's rows have no score to hide them by.
    page.keyboard.press("Shift+A")
    page.keyboard.press("9")
    expect(page.locator("[data-row-id][data-source=edited]:not([data-hidden])")).to_have_count(
        sum(s >= 0.2 for s in scores))
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(0)


# ------------------------------------------------------------------------------------------------
# The keyboard-only path


def test_keyboard_only_next_select_accept_move_insert_delete_save_submit(server, admin, project, labeler, open_page):
    page = open_page(labeler, f"#/p/{project['id']}")
    expect(page.locator("tr[data-image-id]")).to_have_count(3)
    page.keyboard.press("n")  # next image
    page.wait_for_selector(ROWS, state="attached")
    image_id = int(page.url.split("#/i/")[1].split("?")[0])

    page.keyboard.press("?")
    expect(page.locator(".help-overlay")).to_be_visible()
    expect(page.locator(".help-overlay")).to_contain_text("Ctrl+Shift+Z")
    page.keyboard.press("Escape")
    expect(page.locator(".help-overlay")).to_be_hidden()

    page.keyboard.press("Tab")
    selected = page.locator(f"{ROWS}.selected")
    expect(selected).to_have_count(1)
    row_id = selected.get_attribute("data-row-id")
    source = selected.get_attribute("data-source")
    page.keyboard.press("a")
    if source == "model":
        expect(selected).to_have_attribute("data-source", "edited")
    count = len(vertices(page, row_id))
    page.keyboard.press("]")
    page.keyboard.press("]")  # vertex 1: inside the image, free to move
    start = vertices(page, row_id)[1]
    for key in ("ArrowLeft", "ArrowLeft", "ArrowLeft", "ArrowUp", "Shift+ArrowUp"):
        page.keyboard.press(key)
    moved = vertices(page, row_id)[1]
    assert moved == [round(start[0] - 3, 2), round(start[1] - 11, 2)]
    page.keyboard.press("i")  # insert after vertex 1, then delete it again
    assert len(vertices(page, row_id)) == count + 1
    page.keyboard.press("Alt+Delete")
    assert len(vertices(page, row_id)) == count
    page.keyboard.press("Control+s")
    wait_saved(page)
    assert {r["id"]: r for r in annotation(admin, image_id)["rows"]}[row_id]["points"][1] == moved

    page.keyboard.press("Control+Enter")  # submit and next
    expect(page).not_to_have_url(re.compile(rf"#/i/{image_id}(\?.*)?$"))  # polled from here: the page's policy
    # allows no script from elsewhere, a test's included
    page.wait_for_selector(ROWS, state="attached")
    submitted = annotation(admin, image_id)
    assert submitted["status"] == "submitted" and submitted["updated_by"] == labeler["name"]
    # Submitted = what the labeler saw: no pre-label below the threshold.
    assert all(r["score"] >= 0.5 for r in submitted["rows"] if r["source"] == "model")
    assert admin.get(f"/api/images/{image_id}").json()["held_by"] is None


def test_snap_moves_the_selected_row_onto_its_plants_and_undo_takes_it_back(admin, open_page):
    """S on a row drawn 9 px beside its plants puts it on them (one undo step); S with no selection snaps all."""
    width, height = 960, 540
    field = soil(width, height)
    truth = [line(300, 420, height), line(620, 560, height)]
    for seed, row in enumerate(truth):
        plant_row(field, row, radius=9, step=18, seed=seed)
    created = admin.post("/api/projects", json={"name": f"snap-{time.monotonic_ns()}"}).json()
    image = admin.post(f"/api/projects/{created['id']}/images",
                       files=[("files", ("field.png", encode_image(field), "image/png"))]).json()[0]
    off = [{"id": f"r{i}", "points": [[float(x + 9), float(y)] for x, y in row[::13]]} for i, row in enumerate(truth)]
    saved = admin.put(f"/api/images/{image['id']}/annotation", json={"base_version": 0, "rows": off})
    assert saved.status_code == 200, saved.text
    labeler = new_user(admin, projects=[created["id"]])
    page = open_image(open_page, labeler, image["id"])

    def off_by(row_id: str, index: int) -> float:
        """The largest |x - true x| of the row's vertices."""
        row = truth[index]
        return max(abs(x - float(np.interp(y, row[::-1, 1], row[::-1, 0]))) for x, y in vertices(page, row_id))

    def until(check, what: str) -> None:
        deadline = time.monotonic() + 15
        while not check():
            assert time.monotonic() < deadline, what
            time.sleep(0.1)

    assert off_by("r0", 0) > 8.0
    before = vertices(page, "r0")
    page.mouse.click(*free_curve_point(page, "r0"))  # a click on an unselected row's curve selects it
    assert row_ids(page, f"{ROWS}.selected") == ["r0"]
    assert vertices(page, "r0") == before
    page.keyboard.press("s")
    until(lambda: off_by("r0", 0) < 1.5, "the selected row reached its plants")
    expect(page.locator(".message")).to_contain_text("Snap 1 row onto the plants")
    assert off_by("r1", 1) > 8.0, "only the selected row moved"

    page.keyboard.press("Control+z")
    until(lambda: vertices(page, "r0") == before, "undo gave the row's vertices back")

    page.keyboard.press("Escape")  # nothing selected: every visible row
    page.locator("button", has_text="Snap").click()
    until(lambda: off_by("r0", 0) < 1.5 and off_by("r1", 1) < 1.5, "both rows reached their plants")
    expect(page.locator(".message")).to_contain_text("Snap 2 rows onto the plants")


# ------------------------------------------------------------------------------------------------
# Review mode


def test_review_mode_approves_and_rejects_with_a_comment_and_the_labeler_sees_it(admin, project, labeler, open_page):
    approved_id, image_id = project["images"][0]["id"], project["images"][1]["id"]
    for iid in (approved_id, image_id):
        submitted = admin.put(f"/api/images/{iid}/annotation", json={
            "base_version": 0, "status": "submitted",
            "rows": [{"points": [[100.0, 380.0], [140.0, 200.0], [170.0, 20.0]]}]})
        assert submitted.status_code == 200, submitted.text
    reviewer = new_user(admin, "reviewer", projects=[project["id"]])
    page = open_page(reviewer, f"#/p/{project['id']}")
    page.get_by_role("button", name="Review queue").click()
    page.wait_for_selector(ROWS, state="attached")
    expect(page.locator(".editor")).to_have_attribute("data-mode", "review")
    assert page.url.endswith(f"#/i/{approved_id}?mode=review")
    page.keyboard.press("Control+Enter")  # approve, and on to the next submitted image
    expect(page).to_have_url(re.compile(rf"#/i/{image_id}\?mode=review$"))
    page.wait_for_selector(ROWS, state="attached")
    assert annotation(admin, approved_id)["status"] == "reviewed"
    page.get_by_role("button", name="Reject…").click()
    page.get_by_role("button", name="Reject & next").click()
    expect(page.locator(".statusbar .message")).to_contain_text("needs a comment")
    page.fill("textarea[aria-label='reject comment']", "the left row stops short")
    page.keyboard.press("Control+Enter")  # in the comment: rejects (and does not approve)
    expect(page.locator(".page .message")).to_contain_text("no image left with status submitted")
    stored = annotation(admin, image_id)
    assert (stored["status"], stored["comment"], stored["updated_by"]) == \
        ("rejected", "the left row stops short", reviewer["name"])

    page = open_image(open_page, labeler, image_id)
    expect(page.locator(".previous-comment")).to_contain_text("the left row stops short")
    expect(page.get_by_role("button", name="Approve")).to_have_count(0)  # labelers cannot review


# ------------------------------------------------------------------------------------------------
# The client-side fit is the server's


def test_client_fit_matches_api_fit(server, admin, labeler, open_page):
    page = open_page(labeler)
    page.wait_for_selector(".header .user")
    rng = np.random.default_rng(7)
    cases = []
    for k in range(40):
        n = int(rng.integers(2, 15))
        t = np.sort(rng.uniform(0, 1, n))
        points = np.stack([300 + 120 * t - 80 * t**2 + rng.normal(0, 4, n), 380 - 360 * t], axis=1)
        if k % 3 == 1:
            rng.shuffle(points)  # clicked in any order
        if k % 3 == 2:
            points[-1] = points[0]  # a double click
        cases.append(np.clip(points, 0, [640, 384]).round(2).tolist())
    cases += [[[10.0, 10.0], [10.0, 10.0]], [[0.0, 0.0], [700.0, 10.0]]]  # refused by both, for the same reason
    mine = page.evaluate("""async (cases) => {
      const { fitPoints } = await import('/static/js/geometry.js');
      return cases.map((points) => {
        try { return fitPoints(points, 640, 384); } catch (error) { return { error: error.message }; }
      });
    }""", cases)
    for points, fit in zip(cases, mine, strict=True):
        response = admin.post("/api/fit", json={"points": points, "width": 640, "height": 384})
        theirs = response.json()
        if "error" in fit:
            assert response.status_code == 422 and theirs["detail"] == fit["error"]
            continue
        assert response.status_code == 200, (fit, theirs)
        for key in ("u", "v", "lambdas"):
            np.testing.assert_allclose(fit[key], theirs[key], rtol=0, atol=1e-9)
        assert fit["rmsPx"] == pytest.approx(theirs["rms_px"], abs=1e-7)


# ------------------------------------------------------------------------------------------------
# The README screenshot


def test_readme_screenshot_of_the_editor_with_pre_labels(admin, project, open_page, tmp_path):
    """The README's picture of the editor. A test run leaves the checked-in file alone (a run in a fresh
    clone would otherwise end with a modified file); `ROWDETR_UPDATE_SCREENSHOTS=1` rewrites it."""
    path = SCREENSHOT if os.environ.get("ROWDETR_UPDATE_SCREENSHOTS") == "1" else tmp_path / SCREENSHOT.name
    page = open_image(open_page, new_user(admin, name="ana", projects=[project["id"]]), project["images"][0]["id"])
    page.wait_for_load_state("networkidle")
    page.keyboard.press("Tab")
    page.keyboard.press("a")  # one confirmed row beside the pre-labels, selected, a vertex active
    page.keyboard.press("]")
    page.keyboard.press("]")
    expect(page.locator(f"{ROWS}.selected[data-source=edited]")).to_have_count(1)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    saved = cv2.imread(str(path))
    assert saved.shape[:2] == (VIEWPORT["height"], VIEWPORT["width"])
