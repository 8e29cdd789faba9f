"""GET /api/projects/{pid}/changes on a real server: per model version, what labelers did to its rows."""

from __future__ import annotations

import time

import pytest
import test_ui
from playwright.sync_api import expect
from samples import synthetic_png
from test_server import wait_for_job
from users import new_user, user_token

chromium, open_page = test_ui.chromium, test_ui.open_page

THRESHOLD = 0.5
SHIFT_PX = 10.0


def upload(admin, pid: int, seeds: list[int]) -> list[int]:
    files = [("files", (f"field{seed}.png", synthetic_png(seed), "image/png")) for seed in seeds]
    answer = admin.post(f"/api/projects/{pid}/images", files=files)
    assert answer.status_code == 201, answer.text
    return [image["id"] for image in answer.json()]


def as_sent(row: dict, dx: float = 0.0) -> dict:
    """A stored or predicted row as the editor sends it back (shifted right by dx when edited)."""
    points = row.get("points") or row["polyline"][::4] + [row["polyline"][-1]]
    return {"points": [[x + dx, y] for x, y in points], "score": row["score"],
            "source": "edited" if dx else "model", **({"id": row["id"]} if "id" in row else {})}


def save(labeler, iid: int, rows: list[dict], seconds: float) -> None:
    base = labeler.get(f"/api/images/{iid}/annotation").json()["version"]
    answer = labeler.put(f"/api/images/{iid}/annotation", json={
        "base_version": base, "rows": rows, "status": "submitted", "seconds_spent": seconds})
    assert answer.status_code == 200, answer.text


@pytest.fixture()
def project(admin) -> int:
    return admin.post("/api/projects", json={"name": f"changes{time.monotonic_ns()}"}).json()["id"]


def test_accepted_moved_deleted_and_added_rows_are_counted_per_model_version(server, admin, project):
    edited_iid, job_iid, scratch_iid = upload(admin, project, [11, 12, 13])
    with server.client(user_token(admin, "changer", "labeler", projects=(project,))) as labeler:
        predicted = labeler.post(f"/api/images/{edited_iid}/predict", json={"threshold": THRESHOLD}).json()
        shown = [row for row in predicted["rows"] if row["score"] >= THRESHOLD]
        assert len(shown) >= 4, "the demo model finds the rows of a mixed image"
        human = {"points": [[20.0, 380.0], [60.0, 200.0]]}
        # first accepted, second moved right, the rest deleted, one drawn; 40 s on it
        save(labeler, edited_iid, [as_sent(shown[0]), as_sent(shown[1], SHIFT_PX), human], 40.0)

        wait_for_job(admin, admin.post(f"/api/projects/{project}/prelabel",
                                       json={"threshold": THRESHOLD, "only_unlabeled": True}).json()["id"])
        job_rows = labeler.get(f"/api/images/{job_iid}/annotation").json()["rows"]
        kept = [row for row in job_rows if row["score"] >= THRESHOLD]
        save(labeler, job_iid, [as_sent(row) for row in kept], 10.0)  # every shown pre-label accepted
        # the third image holds the job's pre-labels too: the labeler drew over them instead
        save(labeler, scratch_iid, [human], 30.0)
        refused = labeler.get(f"/api/projects/{project}/changes")

    assert refused.status_code == 403, "a labeler does not see the project's statistics"
    answer = admin.get(f"/api/projects/{project}/changes")
    assert answer.status_code == 200, answer.text
    [changes] = answer.json()
    assert changes["model_version"] == predicted["model_version"]
    assert changes["images"] == 3
    scratch_offered = sum(row["score"] >= THRESHOLD for row in admin.get(
        f"/api/images/{scratch_iid}/history/1").json()["rows"])
    assert changes["offered"] == len(shown) + len(kept) + scratch_offered
    assert changes["accepted"] == 1 + len(kept)
    assert changes["moved"] == 1
    assert changes["deleted"] == len(shown) - 2 + scratch_offered
    assert changes["added"] == 2
    # a horizontal shift of a steep row moves its vertices a little less than the shift from the curve
    assert 0.6 * SHIFT_PX < changes["mean_displacement_px"] <= SHIFT_PX + 0.01
    assert changes["active_seconds_per_image"] == pytest.approx((40 + 10 + 30) / 3)


def test_images_labeled_without_pre_labels_are_their_own_group(server, admin, project):
    [iid] = upload(admin, project, [14])
    with server.client(user_token(admin, "drawer", "labeler", projects=(project,))) as labeler:
        save(labeler, iid, [{"points": [[20.0, 380.0], [60.0, 200.0]]}], 25.0)
        in_progress = upload(admin, project, [15])[0]
        base = labeler.get(f"/api/images/{in_progress}/annotation").json()["version"]
        labeler.put(f"/api/images/{in_progress}/annotation", json={
            "base_version": base, "rows": [{"points": [[5.0, 5.0], [9.0, 90.0]]}], "status": "in_progress"})
    [changes] = admin.get(f"/api/projects/{project}/changes").json()
    assert changes == {"model_version": None, "images": 1, "offered": 0, "accepted": 0, "moved": 0, "deleted": 0,
                       "added": 1, "mean_displacement_px": None, "active_seconds_per_image": 25.0}


def test_the_project_page_shows_reviewers_what_labelers_changed(server, admin, project, open_page):
    [iid] = upload(admin, project, [16])
    labeler = new_user(admin, "labeler", projects=(project,))
    with server.client(labeler["token"]) as client:
        shown = [row for row in client.post(f"/api/images/{iid}/predict", json={"threshold": THRESHOLD}).json()["rows"]
                 if row["score"] >= THRESHOLD]
        save(client, iid, [as_sent(row) for row in shown[1:]], 75.0)  # one row deleted
    reviewer = new_user(admin, "reviewer", projects=(project,))
    page = open_page(reviewer, f"#/p/{project}")
    line = page.locator(".model-changes tbody tr")
    expect(line).to_have_count(1)
    cells = line.locator("td")
    expect(cells.nth(1)).to_have_text("1")
    expect(cells.nth(2)).to_have_text(str(len(shown)))
    expect(cells.nth(3)).to_have_text(f"{len(shown) - 1} ({round(100 * (len(shown) - 1) / len(shown))} %)")
    expect(cells.nth(5)).to_have_text(f"1 ({round(100 / len(shown))} %)")
    expect(cells.nth(8)).to_have_text("1 min 15 s")
    labeler_page = open_page(labeler, f"#/p/{project}")
    expect(labeler_page.locator(".counts")).to_contain_text("submitted 1")
    expect(labeler_page.locator(".model-changes-panel")).to_have_count(0)
