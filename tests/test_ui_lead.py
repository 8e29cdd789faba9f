"""The project lead's page: a reviewer creates a project, adds images (files, a folder, a drop), exports,
imports and pre-labels, all from the browser.

Playwright drives Debian's Chromium against a real `rowdetr serve` (SQLite, demo model), with the fixtures
of tests/test_ui.py. What the page says is checked against what the server stored (the API) and what
the server itself answers for the same file, never against numbers written into the test.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from playwright.sync_api import Page, expect
from samples import synthetic_png
from test_ui import chromium, open_page  # noqa: F401 - fixtures
from test_ui_messages import finished_job
from users import new_user

from annotations.formats import import_annotations

RESULT = ".upload-result"
REFUSED = ".upload-refused li"
QUEUE_ROWS = "tr[data-image-id]"


def png(name: str, seed: int, size: tuple[int, int] = (96, 64)) -> dict:
    """A file for Playwright's set_input_files: a seeded synthetic field photo."""
    return {"name": name, "mimeType": "image/png", "buffer": synthetic_png(seed, size)}


def new_project(admin, prefix: str) -> int:
    response = admin.post("/api/projects", json={"name": f"{prefix}-{time.monotonic_ns()}"})
    assert response.status_code == 201, response.text
    return response.json()["id"]


def stored_images(admin, pid: int) -> list[dict]:
    response = admin.get(f"/api/projects/{pid}/images", params={"limit": 1000})
    assert response.status_code == 200, response.text
    return response.json()["items"]


def stored_rows(admin, image_id: int) -> list[dict]:
    response = admin.get(f"/api/images/{image_id}/annotation")
    assert response.status_code == 200, response.text
    return response.json()["rows"]


def server_refusal(admin, pid: int, file: dict) -> str:
    """What the server answers for this one file alone, without its "files[0] (name): " prefix."""
    upload = ("files", (file["name"], file["buffer"], file["mimeType"]))
    response = admin.post(f"/api/projects/{pid}/images", files=[upload])
    assert response.status_code in (413, 422), response.text
    return response.json()["detail"].removeprefix(f"files[0] ({file['name']}): ")


def queue_of_reviewer(admin, open_page, pid: int) -> Page:  # noqa: F811
    reviewer = new_user(admin, "reviewer", projects=[pid])
    page = open_page(reviewer, f"#/p/{pid}")
    expect(page.locator(".upload-files")).to_be_attached()
    return page


def with_human_rows(admin, image: dict, offset: float, status: str = "in_progress") -> None:
    rows = [{"points": [[offset + 10.0 * k, image["height"] - 1.0], [offset + 12.0 * k, 1.0]]} for k in (1, 3)]
    saved = admin.put(f"/api/images/{image['id']}/annotation", json={"base_version": 0, "rows": rows, "status": status})
    assert saved.status_code == 200, saved.text


# ------------------------------------------------------------------------------------------------
# New project


def test_a_reviewer_creates_a_project_from_the_projects_page_and_a_refusal_says_why(admin, open_page):  # noqa: F811
    taken = admin.get(f"/api/projects/{new_project(admin, 'taken')}").json()["name"]
    reviewer = new_user(admin, "reviewer")
    page = open_page(reviewer)
    form = page.locator("form.new-project")
    projects_before = admin.get("/api/projects").json()

    for name in ("", taken):  # no name, a taken name: the server's reason, and nothing made
        refusal = admin.post("/api/projects", json={"name": name, "description": ""})
        assert refusal.status_code in (409, 422), refusal.text
        form.get_by_label("project name").fill(name)
        form.get_by_role("button", name="Create project").click()
        expect(form.locator(".new-project-result")).to_have_text(f"Not created: {refusal.json()['detail']}")
    assert admin.get("/api/projects").json() == projects_before

    name = f"Feld Süd {time.monotonic_ns()}"
    form.get_by_label("project name").fill(name)
    form.get_by_label("project description").fill("north block, May")
    form.get_by_role("button", name="Create project").click()
    expect(page.locator("h1")).to_have_text(name)  # the new project's queue
    [made] = [p for p in admin.get("/api/projects").json() if p["name"] == name]
    assert page.url.endswith(f"#/p/{made['id']}") and made["description"] == "north block, May"
    expect(page.locator(".upload-files")).to_be_attached()  # its creator may add images at once


def test_a_labeler_gets_no_lead_tools(admin, open_page):  # noqa: F811
    pid = new_project(admin, "labeler-view")
    labeler = new_user(admin, projects=[pid])
    page = open_page(labeler)
    expect(page.locator(f"tr[data-project-id='{pid}']")).to_be_visible()
    expect(page.locator("form.new-project")).to_have_count(0)
    page.goto(page.url.split("#")[0] + f"#/p/{pid}")
    expect(page.locator(".message")).to_have_text("No images yet: a reviewer adds them.")
    expect(page.locator(".lead-tools")).to_have_count(0)


# ------------------------------------------------------------------------------------------------
# Upload


def test_files_and_a_folder_are_uploaded_and_refused_files_are_listed_with_the_servers_reason(
        admin, open_page, tmp_path):  # noqa: F811
    pid = new_project(admin, "upload")
    page = queue_of_reviewer(admin, open_page, pid)
    good = [png(f"field_{i}.png", 300 + i) for i in range(3)]
    truncated = {"name": "cut.png", "mimeType": "image/png", "buffer": synthetic_png(310)[:400]}
    notes = {"name": "notes.txt", "mimeType": "text/plain", "buffer": b"north block"}
    reason = server_refusal(admin, pid, truncated)

    page.locator(".upload-files").set_input_files([good[0], truncated, good[1], notes, good[2]])
    expect(page.locator(RESULT)).to_have_text("Upload: 3 images added, 2 refused")
    expect(page.locator(REFUSED)).to_have_text([
        f"cut.png: {reason}",
        "notes.txt: not an image (text/plain); PNG, JPEG, BMP, TIFF or WebP expected",
    ])
    assert sorted(image["filename"] for image in stored_images(admin, pid)) == [f["name"] for f in good]
    expect(page.locator(QUEUE_ROWS)).to_have_count(3)  # the queue reloaded
    expect(page.locator(".counts a[data-status=unlabeled] strong")).to_have_text("3")

    folder = tmp_path / "block_b"
    (folder / "row_3").mkdir(parents=True)
    (folder / "row_3" / "far.png").write_bytes(synthetic_png(320, (96, 64)))
    page.locator(".upload-folder").set_input_files(folder)
    expect(page.locator(RESULT)).to_have_text("Upload: 1 image added")
    expect(page.locator(REFUSED)).to_have_count(0)
    expect(page.locator(QUEUE_ROWS)).to_have_count(4)
    assert "far.png" in [image["filename"] for image in stored_images(admin, pid)]

    page.locator(".upload-files").set_input_files([good[1]])  # the same bytes again are the same image
    expect(page.locator(RESULT)).to_have_text("Upload: 0 images added, 1 already in the project")
    assert len(stored_images(admin, pid)) == 4


def test_an_upload_the_server_refuses_as_a_whole_stops_and_says_why(admin, open_page):  # noqa: F811
    pid = new_project(admin, "deleted")
    page = queue_of_reviewer(admin, open_page, pid)
    assert admin.delete(f"/api/projects/{pid}").status_code == 204  # an admin removes it meanwhile
    files = [png(f"late_{i}.png", 450 + i) for i in range(3)]
    refusal = admin.post(f"/api/projects/{pid}/images", files=[("files", (f["name"], f["buffer"])) for f in files])
    assert refusal.status_code == 404, refusal.text
    page.locator(".upload-files").set_input_files(files)
    expect(page.locator(RESULT)).to_have_text(f"Upload: 0 images added, stopped: {refusal.json()['detail']}; "
                                              "3 not sent")
    expect(page.locator(RESULT)).to_have_attribute("data-kind", "error")


def test_many_files_go_in_batches_with_progress_and_all_arrive(admin, open_page):  # noqa: F811
    pid = new_project(admin, "batches")
    page = queue_of_reviewer(admin, open_page, pid)
    uploads = []
    page.on("request", lambda r: uploads.append(r) if r.method == "POST" and r.url.endswith("/images") else None)
    progress_texts = []
    page.expose_function("seen", progress_texts.append)
    page.evaluate("""() => new MutationObserver(() => seen(document.querySelector('.upload-progress span').textContent))
        .observe(document.querySelector('.upload-progress'), {subtree: true, childList: true, characterData: true})""")
    files = [png(f"tile_{i:02d}.png", 400 + i, (48, 32)) for i in range(45)]

    page.locator(".upload-files").set_input_files(files)
    expect(page.locator(RESULT)).to_have_text("Upload: 45 images added", timeout=60_000)
    assert len(uploads) == 3  # 45 files, at most 20 a request
    assert sorted(image["filename"] for image in stored_images(admin, pid)) == [f["name"] for f in files]
    assert any(text.startswith("Uploading: 20 of 45 images done") for text in progress_texts), progress_texts
    assert any(text.startswith("Uploading: 40 of 45 images done") for text in progress_texts), progress_texts
    expect(page.locator(".upload-progress")).to_be_hidden()


def test_the_servers_limits_are_read_and_a_file_over_them_is_refused_before_sending(
        server, admin, open_page, tmp_path):  # noqa: F811
    rules = admin.get("/api/transfer-rules")
    assert rules.status_code == 200, rules.text
    limit = rules.json()["max_image_bytes"]
    assert server.client(None).get("/api/transfer-rules").status_code == 401  # a login, like every route
    pid = new_project(admin, "too-large")
    page = queue_of_reviewer(admin, open_page, pid)
    uploads = []
    page.on("request", lambda r: uploads.append(r) if r.method == "POST" and r.url.endswith("/images") else None)
    huge = tmp_path / "drone_mosaic.png"
    with huge.open("wb") as file:  # sparse: its size is all that matters, it is never read
        file.truncate(limit + 2**20)

    page.locator(".upload-files").set_input_files([huge])
    expect(page.locator(RESULT)).to_have_text("Upload: 0 images added, 1 refused")
    expect(page.locator(REFUSED)).to_have_text(
        [f"drone_mosaic.png: {(limit + 2**20) / 2**20:.0f} MB, larger than the limit of {limit / 2**20:.0f} MB "
         "per image"])
    assert uploads == [] and stored_images(admin, pid) == []


DROP_FILES_JS = """async (files) => {
  const transfer = new DataTransfer();
  for (const {name, type, base64} of files) {
    const bytes = Uint8Array.from(atob(base64), (c) => c.charCodeAt(0));
    transfer.items.add(new File([bytes], name, {type}));
  }
  const at = {bubbles: true, cancelable: true, dataTransfer: transfer};
  const target = document.querySelector('table.queue');
  target.dispatchEvent(new DragEvent('dragenter', at));
  const over = new DragEvent('dragover', at);
  target.dispatchEvent(over);
  const dropping = 'dropping' in document.body.dataset;
  const drop = new DragEvent('drop', at);
  target.dispatchEvent(drop);
  return {overTaken: over.defaultPrevented, dropping, dropTaken: drop.defaultPrevented};
}"""


def test_files_dropped_on_the_page_are_uploaded(admin, open_page):  # noqa: F811
    import base64

    pid = new_project(admin, "drop-files")
    page = queue_of_reviewer(admin, open_page, pid)
    dropped = [png("drop_a.png", 500), png("drop_b.png", 501), {"name": "plan.pdf", "mimeType": "application/pdf",
                                                                "buffer": b"%PDF-1.4"}]
    outcome = page.evaluate(DROP_FILES_JS, [{"name": f["name"], "type": f["mimeType"],
                                             "base64": base64.b64encode(f["buffer"]).decode()} for f in dropped])
    assert outcome == {"overTaken": True, "dropping": True, "dropTaken": True}  # the tab does not open the file
    expect(page.locator(RESULT)).to_have_text("Upload: 2 images added, 1 refused")
    expect(page.locator(REFUSED)).to_have_text(["plan.pdf: not an image (application/pdf); PNG, JPEG, BMP, TIFF or "
                                                "WebP expected"])
    assert sorted(image["filename"] for image in stored_images(admin, pid)) == ["drop_a.png", "drop_b.png"]
    expect(page.locator(QUEUE_ROWS)).to_have_count(2)

    page.get_by_role("link", name="Projects").click()  # elsewhere, a drop is no longer taken for this project
    expect(page.locator("table.projects")).to_be_visible()
    taken = page.evaluate("""() => {
      const transfer = new DataTransfer();
      transfer.items.add(new File(['x'], 'late.png', {type: 'image/png'}));
      const over = new DragEvent('dragover', {bubbles: true, cancelable: true, dataTransfer: transfer});
      document.body.dispatchEvent(over);
      return over.defaultPrevented;
    }""")
    assert taken is False


def test_a_folder_dropped_on_the_page_is_walked_with_its_subfolders(admin, open_page, tmp_path):  # noqa: F811
    pid = new_project(admin, "drop-folder")
    page = queue_of_reviewer(admin, open_page, pid)
    folder = tmp_path / "field_7"
    (folder / "east" / "late").mkdir(parents=True)
    (folder / "a.png").write_bytes(synthetic_png(600, (96, 64)))
    (folder / "east" / "b.png").write_bytes(synthetic_png(601, (96, 64)))
    (folder / "east" / "late" / "c.png").write_bytes(synthetic_png(602, (96, 64)))
    (folder / "east" / "readme.txt").write_text("taken on a cloudy day")
    box = page.locator("table.queue").bounding_box() or page.locator("h1").bounding_box()
    # Chromium's own drag input (DevTools protocol) with a real folder: the page gets the folder's entries,
    # as from a file manager.
    cdp = page.context.new_cdp_session(page)
    data = {"items": [], "files": [str(folder)], "dragOperationsMask": 1}
    for kind in ("dragEnter", "dragOver", "drop"):
        cdp.send("Input.dispatchDragEvent", {"type": kind, "x": box["x"] + 5, "y": box["y"] + 5, "data": data})
    expect(page.locator(RESULT)).to_have_text("Upload: 3 images added, 1 refused")
    expect(page.locator(REFUSED)).to_have_text([
        "readme.txt: not an image (text/plain); PNG, JPEG, BMP, TIFF or WebP expected"])
    assert [image["filename"] for image in stored_images(admin, pid)] == ["a.png", "b.png", "c.png"]


# ------------------------------------------------------------------------------------------------
# Export and import


@pytest.fixture()
def labeled_project(admin) -> dict:
    """A project of three images: two with people's rows (one submitted), one untouched."""
    pid = new_project(admin, "export")
    files = [("files", (f"plot_{i}.png", synthetic_png(700 + i, (320, 192)), "image/png")) for i in range(3)]
    uploaded = admin.post(f"/api/projects/{pid}/images", files=files)
    assert uploaded.status_code == 201, uploaded.text
    images = uploaded.json()
    with_human_rows(admin, images[0], 20.0)
    with_human_rows(admin, images[1], 40.0, status="submitted")
    return {"id": pid, "images": images, "files": files}


def download(page: Page, format_: str) -> tuple[str, bytes]:
    page.get_by_label("export format").select_option(format_)
    with page.expect_download() as info:
        page.get_by_role("link", name="Download").click()
    path = info.value.path()
    return info.value.suggested_filename, Path(path).read_bytes()


def test_export_downloads_the_projects_rows_in_each_format(admin, open_page, labeled_project):  # noqa: F811
    pid = labeled_project["id"]
    page = queue_of_reviewer(admin, open_page, pid)
    formats = page.get_by_label("export format").locator("option")
    expect(formats).to_have_count(4)
    assert [o.get_attribute("value") for o in formats.all()] == ["rowdetr", "labelme", "cvat", "label-studio"]
    expected = {image["filename"]: stored_rows(admin, image["id"]) for image in labeled_project["images"]}
    project_name = admin.get(f"/api/projects/{pid}").json()["name"]
    for format_ in ("rowdetr", "labelme", "cvat", "label-studio"):
        name, content = download(page, format_)
        assert name.startswith(project_name)
        exported = {item.filename: [row.model_dump(mode="json") for row in item.rows]
                    for item in import_annotations(format_, content)}
        assert {k: [(r["id"], r["points"]) for r in v] for k, v in exported.items()} == \
            {k: [(r["id"], r["points"]) for r in v] for k, v in expected.items()}, format_


def test_an_exported_file_imports_into_another_project_and_a_refused_one_says_why(
        admin, open_page, labeled_project):  # noqa: F811
    page = queue_of_reviewer(admin, open_page, labeled_project["id"])
    _, exported = download(page, "labelme")

    copy = new_project(admin, "import")  # the same photos, no rows yet
    assert admin.post(f"/api/projects/{copy}/images", files=labeled_project["files"]).status_code == 201
    page = queue_of_reviewer(admin, open_page, copy)
    expect(page.locator(".counts a[data-status=submitted] strong")).to_have_text("0")
    page.get_by_label("import format").select_option("labelme")
    page.get_by_label("file to import").set_input_files({"name": "labelme.zip", "mimeType": "application/zip",
                                                         "buffer": exported})
    page.get_by_role("button", name="Import", exact=True).click()
    originals = {image["filename"]: stored_rows(admin, image["id"]) for image in labeled_project["images"]}
    rows = sum(len(r) for r in originals.values())
    expect(page.locator(".import-result")).to_have_text(f"Imported labelme.zip: {rows} rows on 3 images")
    copied = {image["filename"]: stored_rows(admin, image["id"]) for image in stored_images(admin, copy)}
    assert {k: [(r["id"], r["points"], r["source"]) for r in v] for k, v in copied.items()} == \
        {k: [(r["id"], r["points"], r["source"]) for r in v] for k, v in originals.items()}
    expect(page.locator(".counts a[data-status=submitted] strong")).to_have_text("1")  # the queue reloaded

    elsewhere = new_project(admin, "import-refused")  # has none of these images
    assert admin.post(f"/api/projects/{elsewhere}/images", files=[labeled_project["files"][0]]).status_code == 201
    before = [stored_rows(admin, image["id"]) for image in stored_images(admin, elsewhere)]
    page = queue_of_reviewer(admin, open_page, elsewhere)
    page.get_by_label("import format").select_option("labelme")
    page.get_by_label("file to import").set_input_files({"name": "labelme.zip", "mimeType": "application/zip",
                                                         "buffer": exported})
    page.get_by_role("button", name="Import", exact=True).click()
    refusal = admin.post(f"/api/projects/{elsewhere}/import", params={"format": "labelme"},
                         files={"file": ("labelme.zip", exported)})
    assert refusal.status_code == 422 and "plot_1.png, plot_2.png" in refusal.json()["detail"], refusal.text
    expect(page.locator(".import-result")).to_have_text(f"Not imported: {refusal.json()['detail']}")
    assert [stored_rows(admin, image["id"]) for image in stored_images(admin, elsewhere)] == before


# ------------------------------------------------------------------------------------------------
# Pre-label options


def test_pre_label_all_visits_images_people_worked_on_and_keeps_their_rows(
        admin, open_page, labeled_project):  # noqa: F811
    pid = labeled_project["id"]
    page = queue_of_reviewer(admin, open_page, pid)
    human = {image["id"]: stored_rows(admin, image["id"]) for image in labeled_project["images"][:2]}
    scope = page.get_by_label("images to pre-label")
    expect(scope.locator("option")).to_have_text(["unlabeled", "unlabeled and pre-labeled", "all (people's rows kept)"])

    scope.select_option("all")
    page.get_by_role("button", name="Pre-label all").click()
    job_line = page.locator(".job")
    expect(job_line).to_contain_text(" done: ", timeout=90_000)
    job = finished_job(admin, pid)
    assert job["params"]["overwrite_human"] is True and job["total"] == 3
    expect(job_line).to_have_text(f"Pre-label job {job['id']} done: pre-labeled 3 images")
    for image_id, rows in human.items():
        after = stored_rows(admin, image_id)
        assert [r for r in after if r["source"] == "human"] == rows  # people's rows as they were
        assert any(r["source"] == "model" for r in after)  # and the model's beside them

    scope.select_option("unlabeled")  # the default again: now nothing is left unlabeled
    page.get_by_role("button", name="Pre-label unlabeled").click()
    expect(job_line).to_contain_text("nothing to pre-label: every image is labeled", timeout=60_000)
