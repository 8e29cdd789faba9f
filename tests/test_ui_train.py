"""The Train panel of a project's page: a reviewer fine-tunes the project's model from the browser, follows
the run (epoch, loss curve, validation metrics), reads the result card and activates or rolls back.

Playwright drives Debian's Chromium against a real `rowdetr serve` whose own model is a tiny one, so each
run trains for real in seconds on a few synthetic images. What the page shows is checked against what the
server stored (the job, the registry, predict's model_version), never against numbers written here.
"""

from __future__ import annotations

import re
import time

import pytest
from live_server import LiveServer
from models import tiny_checkpoint
from playwright.sync_api import Page, expect
from test_train_jobs import project as labeled_project
from test_ui import chromium, open_page  # noqa: F401 - fixtures
from users import new_user

from rowdetr.checkpoint import read_checkpoint

PANEL = ".train-panel"
STATUS = f"{PANEL} .train-status"
LINE = f"{PANEL} .train-line"
CARD = f"{PANEL} .train-result"
EPOCH = re.compile(r"epoch (\d+) / (\d+)")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("models"), seed=21)


@pytest.fixture(scope="module")
def server(tmp_path_factory, tiny):
    """The server of this module's pages (open_page and admin use it): the tiny model is its own."""
    live = LiveServer(tmp_path_factory.mktemp("ui-train") / "data", "--model", str(tiny)).start()
    yield live
    live.stop()


def panel_of_reviewer(admin, open_page, pid: int) -> Page:  # noqa: F811
    reviewer = new_user(admin, "reviewer", projects=[pid])
    page = open_page(reviewer, f"#/p/{pid}")
    expect(page.locator(f"{PANEL} .active-model")).to_contain_text("Active model: ")
    return page


def newest_job(admin, pid: int) -> dict:
    jobs = admin.get(f"/api/projects/{pid}/train-jobs").json()
    assert jobs, "no training job"
    return jobs[0]


def predicted_version(admin, image_id: int) -> str:
    response = admin.post(f"/api/images/{image_id}/predict", json={"threshold": 0.5})
    assert response.status_code == 200, response.text
    return response.json()["model_version"].split("+")[0]


def active_version(admin, pid: int) -> str:
    return admin.get(f"/api/projects/{pid}").json()["model_version"]


def shown_epoch_and_points(page: Page) -> tuple[int, int]:
    """The epoch the progress line names and the number of points of the loss curve, read at one moment."""
    text, points = page.evaluate("""() => [
        document.querySelector('.train-status').textContent,
        document.querySelector('.loss-plot .loss-line').getAttribute('points')]""")
    match = EPOCH.search(text)
    assert match, text
    return int(match.group(1)), len(points.split())


def fill(page: Page, name: str, value: str) -> None:
    page.locator(f"{PANEL} input[name={name}]").fill(value)


def test_a_run_started_from_the_panel_shows_its_progress_and_a_result_card_whose_model_can_be_activated_and_rolled_back(
        admin, open_page, tiny):  # noqa: F811
    base = read_checkpoint(tiny)["model_version"]
    pid, labeled = labeled_project(admin, "ui-train", 4, 300)
    page = panel_of_reviewer(admin, open_page, pid)
    expect(page.locator(f"{PANEL} select[name=base]")).to_have_value(base)  # the active model by default
    offered = admin.get("/api/train-options").json()["mix_presets"]
    expect(page.locator(f"{PANEL} select[name=mix_preset] option")).to_have_text(offered)  # the server's list

    fill(page, "max_minutes", "2")
    fill(page, "epochs", "3")
    fill(page, "val_fraction", "0.25")
    page.locator(f"{PANEL} input[name=val_fraction]").press("Enter")  # the keyboard starts it
    expect(page.locator(STATUS)).to_contain_text(re.compile(r"Training job \d+: (queued|running), epoch \d / 3"))
    expect(page.locator(f"{PANEL} button", has_text="Cancel training")).to_be_focused()

    expect(page.locator(CARD)).to_be_visible(timeout=150_000)
    job = newest_job(admin, pid)
    assert job["status"] == "done", job
    expect(page.locator(STATUS)).to_contain_text(f"Training job {job['id']}: done, epoch 3 / 3")
    assert shown_epoch_and_points(page) == (3, 3), "a point of the loss curve per epoch"
    last_val = job["history"][-1]["val"]
    expect(page.locator(f"{PANEL} .train-validation tr[data-metric=crda] td")).to_have_text(f"{last_val['crda']:.3f}")

    new = job["model_version"]
    record = {m["model_version"]: m for m in admin.get("/api/models").json()}[new]
    expect(page.locator(f"{CARD} h3")).to_have_text(f"New model {new}")
    expect(page.locator(CARD)).to_contain_text(f"{len(record['metrics']['held_out_images'])} held-out labeled image")
    for key in ("tusimple_f1", "crda"):
        before, after = record["metrics"]["before"][key], record["metrics"]["after"][key]
        row = page.locator(f"{CARD} tr[data-metric={key}]")
        expect(row.locator(".before")).to_have_text(f"{before:.3f}")
        expect(row.locator(".after")).to_have_text(f"{after:.3f}")
        change = abs(after - before)
        expect(row.locator(".change")).to_have_text(re.compile(rf"^[+−±]{change:.3f}$"))
    assert active_version(admin, pid) == base, "nothing is activated before the reviewer says so"

    page.locator(f"{CARD} button.activate").press("Enter")
    expect(page.locator(f"{PANEL} .active-model")).to_have_text(f"Active model: {new}")
    assert active_version(admin, pid) == new
    assert predicted_version(admin, labeled[0]) == new, "the project's next predict uses the new model"

    roll_back = page.locator(f"{CARD} button.roll-back")
    expect(roll_back).to_have_text(f"Roll back to {base}")
    roll_back.press("Enter")
    expect(page.locator(f"{PANEL} .active-model")).to_have_text(f"Active model: {base}")
    assert active_version(admin, pid) == base
    assert predicted_version(admin, labeled[0]) == base, "rolled back"

    # Any registered model can be picked from the list.
    page.locator(f"{PANEL} tr[data-model-version='{new}'] button").press("Enter")
    expect(page.locator(f"{PANEL} tr[data-model-version='{new}']")).to_have_attribute("data-active", "true")
    assert active_version(admin, pid) == new


def test_too_few_labeled_images_are_refused_in_words_and_no_job_is_made(admin, open_page):  # noqa: F811
    pid, _ = labeled_project(admin, "ui-train-few", 2, 400, others=("unlabeled",))
    page = panel_of_reviewer(admin, open_page, pid)
    page.get_by_role("button", name="Start training").click()
    expect(page.locator(LINE)).to_have_attribute("data-kind", "error")
    assert admin.get(f"/api/projects/{pid}/train-jobs").json() == []
    refusal = admin.post(f"/api/projects/{pid}/train", json={"max_minutes": 10, "val_fraction": 0.2, "epochs": 30})
    assert refusal.status_code == 422
    expect(page.locator(LINE)).to_have_text(f"Not started: {refusal.json()['detail']}")
    expect(page.locator(LINE)).to_contain_text("needs at least 4")
    expect(page.locator(LINE)).to_contain_text("has 2")
    expect(page.locator(f"{PANEL} .train-progress")).to_be_hidden()

    fill(page, "val_fraction", "1.5")  # a bad value: the server's reason names the field
    page.get_by_role("button", name="Start training").click()
    expect(page.locator(LINE)).to_contain_text(re.compile(r"^Not started: val_fraction: .*less than 1"))
    assert admin.get(f"/api/projects/{pid}/train-jobs").json() == []


def test_a_page_reloaded_while_a_job_runs_follows_it_again_and_its_cancel_button_stops_it(
        admin, open_page):  # noqa: F811
    pid, _ = labeled_project(admin, "ui-train-reload", 4, 500)
    started = admin.post(f"/api/projects/{pid}/train", json={"epochs": 500, "max_minutes": 3})
    assert started.status_code == 202, started.text
    job = started.json()
    page = panel_of_reviewer(admin, open_page, pid)
    expect(page.locator(STATUS)).to_contain_text(f"Training job {job['id']}: ")
    expect(page.locator(STATUS)).to_contain_text(re.compile(r"running, epoch [1-9]\d* / 500"), timeout=90_000)

    page.reload()
    status = page.locator(STATUS)
    expect(status).to_contain_text(f"Training job {job['id']}: running")
    first, _ = shown_epoch_and_points(page)
    deadline = time.monotonic() + 60
    while shown_epoch_and_points(page)[0] < first + 2:  # the page polls on: the epochs move
        assert time.monotonic() < deadline, f"no progress shown after epoch {first}"
        page.wait_for_timeout(200)
    epoch, points = shown_epoch_and_points(page)
    assert points == epoch, "a point of the loss curve per finished epoch"
    assert admin.get(f"/api/train-jobs/{job['id']}").json()["epoch"] >= epoch
    expect(page.get_by_role("button", name="Start training")).to_be_disabled()

    page.get_by_role("button", name="Cancel training").press("Enter")
    expect(page.locator(LINE)).to_have_text(f"Training job {job['id']} cancelled")
    assert admin.get(f"/api/train-jobs/{job['id']}").json()["status"] == "cancelled"
    expect(page.get_by_role("button", name="Start training")).to_be_enabled()
    expect(page.locator(CARD)).to_be_hidden()
