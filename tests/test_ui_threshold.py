"""The editor's confidence threshold: it never hides every pre-label without saying so, it is
remembered per project and resettable, and it means the same for a job's pre-labels as for the editor's.

Playwright drives Debian's Chromium against a real `rowdetr serve` (demo model), with the fixtures of
tests/test_ui.py. Scores come from the server (`/predict`, stored annotations), never from the test.
"""

from __future__ import annotations

import math
import time

from playwright.sync_api import Page, expect
from samples import synthetic_png
from test_ui import (  # noqa: F401 - fixtures
    ROWS,
    VISIBLE_MODEL_ROWS,
    annotation,
    chromium,
    labeler,
    open_image,
    open_page,
    predicted_scores,
    project,
    scored_rows,
)
from users import new_user

from annotations.formats import import_annotations

SLIDER_VALUE = ".threshold-value"
BANNER = ".stage .all-hidden"
JOB_THRESHOLD = "input[aria-label='pre-label threshold']"


def set_slider(page: Page, value: float) -> None:
    """Move the threshold slider as a mouse drag does (an input event)."""
    page.eval_on_selector(".threshold-slider", "(el, t) => { el.value = t; el.dispatchEvent(new Event('input', "
                          "{bubbles: true})); }", value)


def image_id_of(page: Page) -> int:
    return int(page.url.split("#/i/")[1].split("?")[0])


def prelabel(admin, pid: int, threshold: float) -> dict:
    """Run a pre-label job through the API to its end."""
    started = admin.post(f"/api/projects/{pid}/prelabel", json={"threshold": threshold})
    assert started.status_code == 202, started.text
    return finished(admin, started.json()["id"])


def finished(admin, job_id: int) -> dict:
    deadline = time.monotonic() + 120
    while True:
        job = admin.get(f"/api/jobs/{job_id}").json()
        if job["status"] not in ("queued", "running"):
            assert job["status"] == "done", job
            return job
        assert time.monotonic() < deadline, job
        time.sleep(0.2)


def model_scores(stored: dict) -> list[float]:
    return sorted(row["score"] for row in stored["rows"] if row["source"] == "model")


# ------------------------------------------------------------------------------------------------
# 1. A threshold that hides every pre-label says so over the canvas


def test_a_banner_on_the_canvas_says_when_every_pre_label_is_hidden_and_shows_them(
        admin, project, labeler, open_page):  # noqa: F811 - fixtures
    page = open_image(open_page, labeler, project["images"][0]["id"])
    scores = [score for score, _ in scored_rows(page)]
    assert scores and max(scores) < 1.0
    banner = page.locator(BANNER)
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.5 for s in scores))
    expect(banner).to_be_hidden()

    set_slider(page, 1.0)  # above the best score: nothing of the model is left on the canvas
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(0)
    expect(banner).to_be_visible()
    expect(banner).to_contain_text(f"All {len(scores)} pre-labels are below 1.00")
    stage, box = page.locator(".stage").bounding_box(), banner.bounding_box()
    assert stage["x"] <= box["x"] and box["x"] + box["width"] <= stage["x"] + stage["width"]
    assert stage["y"] <= box["y"] and box["y"] + box["height"] <= stage["y"] + stage["height"]

    # "Show them" lowers the threshold to the best hidden score (to the cent below): that row shows again.
    lowered = math.floor(max(scores) * 100) / 100
    banner.get_by_role("button").click()
    expect(page.locator(SLIDER_VALUE)).to_have_text(f"{lowered:.2f}")
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= lowered for s in scores))
    expect(page.locator(f"[data-row-id='{max(scored_rows(page))[1]}']")).to_be_visible()
    expect(banner).to_be_hidden()

    page.keyboard.press("9")  # a key that hides some but not all: no banner
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.9 for s in scores))
    expect(banner).to_be_hidden()

    # A person's row on the canvas: it is not empty, so no banner, even with every pre-label hidden.
    page.keyboard.press("Tab")
    page.keyboard.press("a")  # accept one pre-label: it is the labeler's now, and never hidden
    set_slider(page, 1.0)
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(0)
    expect(page.locator("svg.canvas [data-row-id][data-source=edited]")).to_have_count(1)
    expect(banner).to_be_hidden()


# ------------------------------------------------------------------------------------------------
# 2. The threshold is the project's, remembered per project, and resettable


def test_the_threshold_is_remembered_per_project_and_resets_to_the_projects_own(
        admin, project, labeler, open_page):  # noqa: F811 - fixtures
    prelabel(admin, project["id"], 0.3)  # the job's threshold becomes the project's
    assert admin.get(f"/api/projects/{project['id']}").json()["threshold"] == 0.3
    other = admin.post("/api/projects", json={"name": f"other-{time.monotonic_ns()}"}).json()
    upload = admin.post(f"/api/projects/{other['id']}/images",
                        files=[("files", ("else.png", synthetic_png(77), "image/png"))])
    assert upload.status_code == 201, upload.text
    member = admin.put(f"/api/projects/{other['id']}/members/{labeler['name']}", json={"role": "labeler"})
    assert member.status_code == 200, member.text
    first = project["images"][0]["id"]

    page = open_image(open_page, labeler, first)
    value = page.locator(SLIDER_VALUE)
    expect(value).to_have_text("0.30")  # the project's, before the labeler set any
    scores = model_scores(annotation(admin, first))
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.3 for s in scores))
    reset = page.get_by_role("button", name="Reset threshold")
    expect(reset).to_be_disabled()  # nothing to reset yet

    page.keyboard.press("8")
    expect(value).to_have_text("0.80")
    expect(reset).to_be_enabled()
    page.reload()
    page.wait_for_selector(ROWS, state="attached")
    expect(value).to_have_text("0.80")  # kept across a reload
    page.get_by_role("button", name="Skip").click()  # the next image of the same project
    page.wait_for_url(lambda url: f"#/i/{first}" not in url)
    page.wait_for_selector(ROWS, state="attached")
    expect(value).to_have_text("0.80")

    page.goto(f"{page.url.split('#')[0]}#/i/{upload.json()[0]['id']}")  # another project: its own default
    page.wait_for_selector(ROWS, state="attached")
    expect(page.locator(".image-title .title")).to_contain_text("else.png")
    expect(value).to_have_text("0.50")
    page.keyboard.press("6")  # a threshold of this project does not move the first one's
    expect(value).to_have_text("0.60")

    page.goto(f"{page.url.split('#')[0]}#/i/{first}")
    page.wait_for_selector(ROWS, state="attached")
    expect(page.locator(".image-title .title")).to_contain_text(project["images"][0]["filename"])
    expect(value).to_have_text("0.80")
    page.keyboard.press("t")  # the key resets to the project's threshold ...
    expect(value).to_have_text("0.30")
    expect(page.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.3 for s in scores))
    expect(reset).to_be_disabled()
    page.reload()
    page.wait_for_selector(ROWS, state="attached")
    expect(value).to_have_text("0.30")  # ... and forgets the labeler's own
    page.keyboard.press("7")
    expect(value).to_have_text("0.70")
    reset.click()  # so does the button
    expect(value).to_have_text("0.30")
    page.keyboard.press("?")
    expect(page.locator(".help-overlay")).to_contain_text("Reset the threshold to the project's")


# ------------------------------------------------------------------------------------------------
# 3. A job's pre-labels are every candidate with its score; its threshold is the project's display threshold


def test_a_reviewer_sets_the_jobs_threshold_and_its_pre_labels_hide_like_the_editors(
        admin, project, labeler, open_page):  # noqa: F811 - fixtures
    pid = project["id"]
    queue = open_page(labeler, f"#/p/{pid}")
    expect(queue.locator("tr[data-image-id]")).to_have_count(3)
    expect(queue.locator(JOB_THRESHOLD)).to_have_count(0)  # labelers start no job

    reviewer = new_user(admin, "reviewer", projects=[pid])
    page = open_page(reviewer, f"#/p/{pid}")
    field = page.locator(JOB_THRESHOLD)
    expect(field).to_have_value("0.50")
    field.fill("2")  # refused by the server, naming the field; nothing starts, nothing changes
    page.get_by_role("button", name="Pre-label unlabeled").click()
    expect(page.locator(".page .message")).to_contain_text("threshold: Input should be less than or equal to 1")
    assert admin.get(f"/api/projects/{pid}/jobs").json() == []
    assert admin.get(f"/api/projects/{pid}").json()["threshold"] == 0.5
    refused = admin.post(f"/api/projects/{pid}/prelabel", json={"threshold": 0.01})
    assert refused.status_code == 422 and refused.json()["detail"].startswith("threshold: "), refused.text

    field.fill("0.7")
    page.get_by_role("button", name="Pre-label unlabeled").click()
    expect(page.locator(".counts a[data-status=prelabeled] strong")).to_have_text("3", timeout=60_000)
    [job] = admin.get(f"/api/projects/{pid}/jobs").json()
    assert job["params"]["threshold"] == 0.7
    assert admin.get(f"/api/projects/{pid}").json()["threshold"] == 0.7
    expect(page.locator(JOB_THRESHOLD)).to_have_value("0.70")

    # The job stored every candidate the editor would have made (>= 0.05), with its score, not only those >= 0.7.
    first, second = (image["id"] for image in project["images"][:2])
    stored = model_scores(annotation(admin, first))
    candidates = sorted(predicted_scores(admin, first, 0.05))
    assert len(stored) == len(candidates) and all(abs(a - b) < 1e-3 for a, b in zip(stored, candidates, strict=True))
    assert min(stored) < 0.7

    editor = open_image(open_page, labeler, first)
    expect(editor.locator(SLIDER_VALUE)).to_have_text("0.70")  # the job's threshold
    expect(editor.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.7 for s in stored))
    set_slider(editor, 0.3)  # lower: the pre-labels below 0.7 are there to show, as in the editor's own
    expect(editor.locator(VISIBLE_MODEL_ROWS)).to_have_count(sum(s >= 0.3 for s in candidates))
    editor.keyboard.press("Control+Enter")  # submitted = what the labeler saw at 0.3
    editor.wait_for_url(lambda url: f"#/i/{first}" not in url)
    submitted = annotation(admin, first)
    assert submitted["status"] == "submitted"
    assert model_scores(submitted) == [s for s in stored if s >= 0.3]

    # An export leaves out the untouched pre-labels below the project's threshold where nobody submitted yet;
    # the submitted image keeps what its labeler saw.
    exported = admin.get(f"/api/projects/{pid}/export", params={"format": "rowdetr"})
    assert exported.status_code == 200, exported.text
    by_name = {item.filename: item for item in import_annotations("rowdetr", exported.content)}
    untouched = model_scores(annotation(admin, second))
    assert min(untouched) < 0.7
    names = {image["id"]: image["filename"] for image in project["images"]}
    assert sorted(r.score for r in by_name[names[second]].rows) == [s for s in untouched if s >= 0.7]
    assert sorted(r.score for r in by_name[names[first]].rows) == model_scores(submitted)
