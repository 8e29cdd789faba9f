"""What the labeling UI says matches what is so: saved only when the server holds it, no user when logged out,
the offline notice while offline, no editor for a missing image, conflict texts that agree, score labels on the
image, and a pre-label job's result line.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py.
"""

from __future__ import annotations

import time

from playwright.sync_api import Page, expect
from samples import synthetic_png
from test_ui import (  # noqa: F401 - fixtures
    ROWS,
    VIEWPORT,
    VISIBLE_MODEL_ROWS,
    annotation,
    chromium,
    labeler,
    open_image,
    open_page,
    predicted_scores,
    project,
    row_ids,
    settle,
    wait_saved,
)
from users import new_user

DIRTY = ".statusbar .dirty"
MESSAGE = ".statusbar .message"


# ------------------------------------------------------------------------------------------------
# 1. Saved means the server holds what is shown


def test_pre_labels_predicted_on_opening_are_not_saved_until_a_save(admin, project, labeler, open_page):  # noqa: F811
    image_id = project["images"][0]["id"]
    page = open_image(open_page, labeler, image_id)
    expect(page.locator(VISIBLE_MODEL_ROWS).first).to_be_visible()
    status = page.locator(DIRTY)
    expect(status).to_have_text("○ pre-labels not saved yet (Ctrl+S saves them)")
    expect(status).to_have_attribute("data-dirty", "true")
    assert annotation(admin, image_id)["version"] == 0  # indeed: the server holds none of them

    page.keyboard.press("Control+s")
    wait_saved(page)
    stored = annotation(admin, image_id)
    assert stored["version"] == 1 and sorted(row["id"] for row in stored["rows"]) == sorted(row_ids(page))
    page.reload()  # the server's rows now: saved, and said so
    page.wait_for_selector(ROWS, state="attached")
    expect(page.locator(".status-badge")).to_contain_text("v1")
    wait_saved(page)


# ------------------------------------------------------------------------------------------------
# 2. Logged out, the header names nobody


def test_the_header_shows_no_user_when_logged_out(server, labeler, chromium):  # noqa: F811
    context = chromium.new_context(viewport=VIEWPORT)
    try:
        page = context.new_page()
        page.goto(server.url)
        header = page.locator("#header")
        expect(page.locator("input[name=token]")).to_be_visible()
        expect(header).to_have_text("RowDetr")  # the brand only: no "null", no user
        expect(header.locator(".user")).to_have_count(0)

        page.fill("input[name=token]", labeler["token"])
        page.click("button[type=submit]")
        expect(header.locator(".user")).to_have_text(f"{labeler['name']} (labeler)")
        page.get_by_role("button", name="Log out").click()
        expect(page.locator(".login .message")).to_have_text("Logged out.")
        expect(header).to_have_text("RowDetr")
        expect(header.locator(".user")).to_have_count(0)
    finally:
        context.close()


# ------------------------------------------------------------------------------------------------
# 3. The queue page's offline notice


def test_the_offline_notice_stays_while_offline_and_goes_when_back(admin, project, labeler, open_page):  # noqa: F811
    pid = project["id"]
    page = open_page(labeler, f"#/p/{pid}")
    expect(page.locator("tr[data-image-id]")).to_have_count(3)
    notice = page.locator(".offline-notice")
    expect(notice).to_be_hidden()

    page.context.set_offline(True)
    expect(notice).to_be_visible()
    expect(notice).to_contain_text("You are offline")
    page.get_by_role("button", name="Next image").click()  # a later message: the notice stays beside it
    expect(page.locator(".page .message")).to_contain_text("the server did not answer")
    expect(notice).to_be_visible()
    page.select_option("select[aria-label='status filter']", "unlabeled")  # a fresh queue page, still offline
    expect(page.locator(".page .message")).to_contain_text("the server did not answer")
    expect(notice).to_be_visible()
    expect(notice).to_contain_text("You are offline")

    files = [("files", ("while_offline.png", synthetic_png(640), "image/png"))]
    assert admin.post(f"/api/projects/{pid}/images", files=files).status_code == 201  # the server goes on
    page.context.set_offline(False)
    expect(notice).to_be_hidden()
    expect(page.locator("tr[data-image-id]")).to_have_count(4)  # the queue reloaded
    expect(page.locator(".counts a[data-status=unlabeled] strong")).to_have_text("4")


# ------------------------------------------------------------------------------------------------
# 4. An image that does not exist


def test_an_image_that_does_not_exist_opens_no_editor(labeler, open_page):  # noqa: F811
    page = open_page(labeler, "#/i/999999")
    expect(page.locator(".page .message")).to_have_text("Image 999999 not found: image 999999 does not exist.")
    expect(page.locator(".editor")).to_have_count(0)
    sent = []
    page.on("request", lambda request: sent.append(request) if request.method != "GET" else None)
    for key in ("n", "Shift+A", "Control+s", "Control+Enter"):
        page.keyboard.press(key)
    settle(page)
    assert sent == []  # no save, no hold, no submit
    expect(page.locator(".editor")).to_have_count(0)
    expect(page.locator(".page .message")).to_contain_text("Image 999999 not found")
    page.get_by_role("link", name="← Projects").click()
    expect(page.locator(".page h1")).to_have_text("Projects")


# ------------------------------------------------------------------------------------------------
# 5. The conflict's texts agree


def conflicting_save(first: Page, second: Page) -> None:
    """The first page saves the image, then the second saves its own edit on the version it opened."""
    first.keyboard.press("Shift+A")
    first.keyboard.press("Control+s")
    wait_saved(first)
    second.keyboard.press("Tab")
    second.keyboard.press("a")  # accept one pre-label: an edit to save
    second.keyboard.press("Control+s")
    expect(second.locator(".conflict")).to_be_visible()


def test_the_conflict_texts_name_the_other_labeler_and_the_panels_choice(admin, project, labeler,  # noqa: F811
                                                                         open_page):  # noqa: F811
    image_id = project["images"][2]["id"]
    other = new_user(admin, projects=[project["id"]])
    first, second = open_image(open_page, labeler, image_id), open_image(open_page, other, image_id)
    conflicting_save(first, second)
    message, panel = second.locator(MESSAGE), second.locator(".conflict")
    expect(message).to_have_text(f'Not saved: version conflict: version 1 was saved by {labeler["name"]} meanwhile. '
                                 'Choose "Keep mine" or "Take theirs"; your edits are kept in this browser')
    expect(second.locator(DIRTY)).to_have_text("⚠ conflict")
    expect(panel.locator("h3")).to_have_text("Someone else saved this image")
    expect(panel).to_contain_text(f"Version 1 by {labeler['name']} (")
    expect(panel.get_by_role("button", name="Keep mine")).to_have_attribute(
        "title", "Save your rows as version 2; theirs stays in the image's history")
    assert annotation(admin, image_id)["version"] == 1


def test_a_conflict_with_ones_own_save_elsewhere_says_you(admin, project, labeler, open_page):  # noqa: F811
    image_id = project["images"][1]["id"]
    first, second = open_image(open_page, labeler, image_id), open_image(open_page, labeler, image_id)
    conflicting_save(first, second)
    message, panel = second.locator(MESSAGE), second.locator(".conflict")
    expect(message).to_contain_text("version 1 was saved by you (in another tab or browser) meanwhile")
    expect(panel.locator("h3")).to_have_text("You saved this image elsewhere")
    expect(panel).to_contain_text("Version 1 by you (in another tab or browser) (")
    expect(panel).not_to_contain_text("Someone else")

    second.get_by_role("button", name="Keep mine").click()
    wait_saved(second)
    expect(message).to_contain_text("Saved version 2")
    expect(panel).to_be_hidden()


# ------------------------------------------------------------------------------------------------
# 6. Score labels stay on the image

LABEL_BOXES_JS = """(selector) => Array.from(document.querySelectorAll(selector), (label) => {
  const box = label.getBoundingClientRect();
  return {row: label.closest('[data-row-id]').dataset.rowId, text: label.textContent,
          x: Number(label.getAttribute('x')), y: Number(label.getAttribute('y')),
          left: box.left, top: box.top, right: box.right, bottom: box.bottom};
})"""


def labels_outside(page: Page, selector: str) -> tuple[list[dict], list[dict]]:
    """(every label of `selector`, those whose box reaches out of the image's box on screen)."""
    settle(page)
    photo = page.locator("svg.canvas image.photo").bounding_box()
    svg = page.locator("svg.canvas").bounding_box()
    assert photo["x"] >= svg["x"] and photo["x"] + photo["width"] <= svg["x"] + svg["width"]  # the image is in view
    labels = page.evaluate(LABEL_BOXES_JS, selector)
    tolerance = 0.5
    outside = [label for label in labels if label["left"] < photo["x"] - tolerance
               or label["top"] < photo["y"] - tolerance
               or label["right"] > photo["x"] + photo["width"] + tolerance
               or label["bottom"] > photo["y"] + photo["height"] + tolerance]
    return labels, outside


def test_score_labels_of_the_models_rows_at_the_edge_stay_inside_the_image(project, labeler, open_page):  # noqa: F811
    at_the_edge = 0
    for image in project["images"]:
        page = open_image(open_page, labeler, image["id"])
        labels, outside = labels_outside(page, f"{VISIBLE_MODEL_ROWS} .score")
        assert labels and outside == [], outside
        at_the_edge += sum(label["x"] > 0.95 * image["width"] for label in labels)
        page.keyboard.press("Shift+A")  # accepted: the longer "✓ 0.93" labels
        labels, outside = labels_outside(page, "[data-row-id][data-source=edited] .score")
        assert labels and all(label["text"].startswith("✓ ") for label in labels) and outside == [], outside
    assert at_the_edge > 0  # the rows leaving the image at its right edge are the case in point


def test_score_labels_in_every_corner_stay_inside_the_image(admin, project, labeler, open_page):  # noqa: F811
    image = project["images"][0]
    w, h = image["width"], image["height"]
    score = max(predicted_scores(admin, image["id"]))  # an accepted pre-label keeps the model's score
    corners = {  # short rows hugging the image's border: the label point is a few pixels from two edges
        "top-left": [[1.0, 1.0], [3.0, 6.0], [5.0, 11.0]],
        "top-right": [[w - 1.0, 1.0], [w - 3.0, 6.0], [w - 5.0, 11.0]],
        "bottom-left": [[5.0, h - 11.0], [3.0, h - 6.0], [1.0, h - 1.0]],
        "bottom-right": [[w - 5.0, h - 11.0], [w - 3.0, h - 6.0], [w - 1.0, h - 1.0]],
    }
    rows = [{"id": name, "points": points, "source": "edited", "score": score} for name, points in corners.items()]
    saved = admin.put(f"/api/images/{image['id']}/annotation", json={"base_version": 0, "rows": rows})
    assert saved.status_code == 200, saved.text
    page = open_image(open_page, labeler, image["id"])
    labels, outside = labels_outside(page, f"{ROWS} .score")
    assert sorted(label["row"] for label in labels) == sorted(corners) and outside == [], outside


# ------------------------------------------------------------------------------------------------
# 7. A pre-label job's result line


def finished_job(admin, pid: int) -> dict:
    """The project's newest pre-label job, once it has ended."""
    deadline = time.monotonic() + 120
    while True:
        [job, *_] = admin.get(f"/api/projects/{pid}/jobs").json()
        if job["status"] not in ("queued", "running"):
            return job
        assert time.monotonic() < deadline, job
        time.sleep(0.2)


def test_a_pre_label_job_leaves_a_result_line_with_its_failures_and_says_when_there_was_nothing_to_do(
        server, admin, open_page):  # noqa: F811
    pid = admin.post("/api/projects", json={"name": f"result-{time.monotonic_ns()}"}).json()["id"]
    files = [("files", (f"result_{i}.png", synthetic_png(700 + i), "image/png")) for i in range(4)]
    uploaded = admin.post(f"/api/projects/{pid}/images", files=files)
    assert uploaded.status_code == 201, uploaded.text
    broken = uploaded.json()[2]
    [path] = (server.data_dir / "images").rglob(f"{broken['sha256']}.*")
    path.write_bytes(b"not a png any more")  # the disk went bad under one image: the job fails it alone
    reviewer = new_user(admin, "reviewer", projects=[pid])
    page = open_page(reviewer, f"#/p/{pid}")
    expect(page.locator("tr[data-image-id]")).to_have_count(4)
    job_line = page.locator(".job")

    page.get_by_role("button", name="Pre-label unlabeled").click()
    expect(page.locator(".counts a[data-status=prelabeled] strong")).to_have_text("3", timeout=60_000)
    job = finished_job(admin, pid)
    assert (job["status"], job["done"], job["errors"]) == ("done", 4, 1)
    expect(job_line).to_have_text(f"Pre-label job {job['id']} done: pre-labeled 3 images, 1 image failed, "
                                  f"last error: {job['error_messages'][-1]}")
    expect(job_line).to_have_attribute("data-kind", "error")
    time.sleep(1.5)  # the line stays: it is not a poll's passing text
    expect(job_line).to_be_visible()
    expect(job_line).to_contain_text("pre-labeled 3 images")

    page.get_by_role("button", name="Pre-label unlabeled").click()  # only the broken image is left unlabeled
    expect(job_line).to_contain_text("pre-labeled 0 images, 1 image failed", timeout=60_000)

    path.write_bytes(synthetic_png(702))  # repaired: the next job pre-labels it, and then nothing is left
    page.get_by_role("button", name="Pre-label unlabeled").click()
    expect(job_line).to_contain_text("done: pre-labeled 1 image", timeout=60_000)
    expect(job_line).to_have_attribute("data-kind", "ok")
    page.get_by_role("button", name="Pre-label unlabeled").click()
    expect(job_line).to_contain_text("nothing to pre-label", timeout=60_000)
    nothing = finished_job(admin, pid)
    assert nothing["total"] == 0
    expect(job_line).to_have_text(f"Pre-label job {nothing['id']} done: nothing to pre-label: every image is labeled")
    expect(page.locator(".counts a[data-status=prelabeled] strong")).to_have_text("4")
