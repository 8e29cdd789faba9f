"""Label Studio: the format in and out of our server, and our ML backend used by a real Label Studio 1.23.2.

The end-to-end tests run Label Studio from .lsvenv (scripts/setup.sh installs it) on 127.0.0.1 with strict
prediction validation, so a region it would not draw is refused there, not passed silently. One of them opens
Label Studio's own labeling view in Chromium and checks that it draws our rows where our editor draws them.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlencode

import httpx
import pytest
import test_ui
from browser import log_in
from label_studio import PASSWORD as LS_PASSWORD
from label_studio import USER as LS_USER
from label_studio import LabelStudio
from live_server import LiveServer, free_port
from models import tiny_checkpoint
from samples import synthetic_png
from test_formats import sample_images

from annotations.formats import FormatError, ImageAnnotation, export_annotations, import_annotations
from annotations.label_studio import CONFIG_TEMPLATE, control_of
from annotations.rows import make_rows
from annotations.schemas import DEFAULT_THRESHOLD, RowInput, RowSource, Status
from app.jobs import vertices_along

TRAIN_EVERY = 4  # our server starts a training job after this many annotations pulled from one Label Studio project
PERCENT_TOLERANCE = 0.5  # the bound: Label Studio's vertices within 0.5 % of our polyline's
SIZE = (640, 384)

chromium = test_ui.chromium  # the module's headless Chromium (a fixture)
VIEWPORT, settle = test_ui.VIEWPORT, test_ui.settle


# ------------------------------------------------------------------------------------------------
# The format, without Label Studio


def test_export_then_import_gives_the_same_rows_sources_and_statuses():
    images = sample_images()
    content, media_type, _ = export_annotations("label-studio", images)
    assert media_type == "application/json"
    back = import_annotations("label-studio", content)
    assert [(i.filename, i.width, i.height, i.status) for i in back] == \
        [(i.filename, i.width, i.height, i.status) for i in images]
    assert [i.rows for i in back] == [i.rows for i in images]  # ids, points bit for bit, labels, sources, scores


def test_export_writes_percent_vertices_with_the_image_size_and_prediction_scores():
    images = sample_images()
    tasks = json.loads(export_annotations("label-studio", images)[0])
    submitted, empty, prelabeled = tasks
    region = submitted["annotations"][0]["result"][0]
    row = images[0].rows[0]
    assert region["type"] == "vectorlabels" and region["id"] == row.id
    assert (region["original_width"], region["original_height"]) == (640, 480)
    assert [[v["x"], v["y"]] for v in region["value"]["vertices"]] == \
        [[x / 640 * 100, y / 480 * 100] for x, y in row.points]
    assert region["value"]["closed"] is False and region["score"] == row.score
    assert empty["annotations"] == [] and empty["predictions"] == []
    # only the model has drawn on it: a prediction with its model's version, not an annotation
    assert prelabeled["annotations"] == [] and prelabeled["predictions"][0]["model_version"] == "unknown"
    assert prelabeled["predictions"][0]["score"] == pytest.approx(0.5)


def test_a_vertex_moved_in_label_studio_is_read_from_the_vertices_as_an_edited_row():
    images = sample_images()
    tasks = json.loads(export_annotations("label-studio", images)[0])
    region = tasks[0]["annotations"][0]["result"][0]  # a model row
    region["value"]["vertices"][1]["x"] = 50.0
    back = import_annotations("label-studio", json.dumps(tasks).encode())
    row = back[0].rows[0]
    assert row.source == RowSource.edited
    assert row.points[1] == [50.0 * 640 / 100, region["value"]["vertices"][1]["y"] * 480 / 100]
    assert row.id == images[0].rows[0].id and back[0].rows[1:] == images[0].rows[1:]


def label_studio_task(result: list, image: str = "/data/upload/3/0a1b2c3d-field.png") -> dict:
    """A task as Label Studio's own export writes it (no data of ours)."""
    return {"id": 7, "data": {"image": image}, "annotations": [{"id": 1, "result": result, "was_cancelled": False}],
            "predictions": [3]}


def test_polygons_and_keypoints_of_other_configs_are_read_as_rows():
    def size(region: dict) -> dict:
        return {"original_width": 200, "original_height": 100, **region}

    result = [
        size({"type": "polygonlabels", "value": {"points": [[10, 90], [20, 50], [30, 10]], "polygonlabels": ["row"]}}),
        size({"type": "keypointlabels", "parentID": "r2", "value": {"x": 50, "y": 90, "keypointlabels": ["row"]}}),
        size({"type": "keypointlabels", "parentID": "r2", "value": {"x": 60, "y": 10, "keypointlabels": ["row"]}}),
    ]
    [image] = import_annotations("label-studio", json.dumps([label_studio_task(result)]).encode())
    assert image.filename == "field.png"  # Label Studio's upload prefix dropped
    assert (image.width, image.height) == (200, 100)
    assert [row.points for row in image.rows] == [[[20.0, 90.0], [40.0, 50.0], [60.0, 10.0]],
                                                  [[100.0, 90.0], [120.0, 10.0]]]
    assert all(row.source == RowSource.human for row in image.rows)


@pytest.mark.parametrize(("document", "message"), [
    ({"data": {}}, "must be a JSON list of tasks"),
    ([{"annotations": []}], "task 0: must be an object with a 'data' object"),
    ([label_studio_task([{"type": "rectanglelabels", "value": {}}])],
     "task 0 (field.png), annotation, result[0]: type 'rectanglelabels' is not a row"),
    ([label_studio_task([{"type": "vectorlabels", "original_width": 200, "original_height": 100,
                          "value": {"vertices": [{"x": "1", "y": 2}]}}])], "point 0.x: '1' is not a number"),
    ([label_studio_task([{"type": "vectorlabels", "value": {"vertices": []}}])],
     "original_width must be the image's size in pixels, got None"),
    ([label_studio_task([{"type": "vectorlabels", "original_width": 200, "original_height": 100,
                          "value": {"vertices": [{"x": 1, "y": 2}, {"x": 101, "y": 2}]}}])],
     "result[0]: "),
])
def test_bad_label_studio_files_name_the_task_and_region(document, message):
    with pytest.raises(FormatError, match="^tasks.json: ") as raised:
        import_annotations("label-studio", json.dumps(document).encode())
    assert message in str(raised.value)


def test_the_config_template_names_what_the_backend_writes():
    control = control_of(CONFIG_TEMPLATE.read_text())
    assert (control.from_name, control.to_name, control.labels, control.data_key) == ("row", "image", ("row",), "image")


# ------------------------------------------------------------------------------------------------
# Our server and a real Label Studio


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    """(Label Studio, our server), started side by side: Label Studio's first start migrates its database."""
    label_studio = LabelStudio(tmp_path_factory.mktemp("label-studio"))
    label_studio.launch()
    os.environ["ROWDETR_LS_TRAIN_EVERY"] = str(TRAIN_EVERY)  # read by the server as it starts
    try:
        ours = LiveServer(tmp_path_factory.mktemp("server") / "data").start()
    except BaseException:
        label_studio.stop()
        raise
    finally:
        del os.environ["ROWDETR_LS_TRAIN_EVERY"]
    try:
        label_studio.wait_ready()
        yield label_studio, ours
    finally:
        label_studio.stop()
        ours.stop()


@pytest.fixture(scope="module")
def project(servers):
    """Our project of two images: 'a.png' labeled by hand, 'b.png' not labeled."""
    _, ours = servers
    with ours.client() as admin:
        pid = admin.post("/api/projects", json={"name": "ls"}).json()["id"]
        images = admin.post(f"/api/projects/{pid}/images", files=[
            ("files", (name, synthetic_png(seed, SIZE), "image/png")) for name, seed in (("a.png", 3), ("b.png", 5))])
        assert images.status_code == 201, images.text
        a, b = images.json()
        # a.png's rows, set through our own import: a model row, one a labeler edited, one a labeler drew
        rows = make_rows([RowInput(points=[[100.0, 380.0], [140.5, 190.25], [170.0, 3.0]], source="model",
                                   score=0.9),
                          RowInput(points=[[400.0, 384.0], [1 / 3, 0.0]], source="edited", score=0.7),
                          RowInput(points=[[600.0, 384.0], [590.0, 0.0]], label="other")], *SIZE)
        file = export_annotations("label-studio", [ImageAnnotation("a.png", *SIZE, rows, Status.submitted)])[0]
        imported = admin.post(f"/api/projects/{pid}/import", params={"format": "label-studio"},
                              files={"file": ("a.json", file, "application/json")})
        assert imported.status_code == 200, imported.text
        saved = admin.get(f"/api/images/{a['id']}/annotation").json()
        assert [(r["points"], r["source"]) for r in saved["rows"]] == [(r.points, r.source.value) for r in rows]
        yield {"id": pid, "a": a, "b": b, "a_rows": saved["rows"]}


def ls_project(ls: httpx.Client, title: str) -> int:
    created = ls.post("/api/projects", json={"title": title, "label_config": CONFIG_TEMPLATE.read_text()})
    assert created.status_code == 201, created.text
    return created.json()["id"]


def connect_backend(ls: httpx.Client, lsid: int, ours: LiveServer) -> None:
    connected = ls.post("/api/ml", json={"url": f"{ours.url}/ls", "project": lsid, "title": "RowDetr"})
    assert connected.status_code == 201, connected.text
    assert connected.json()["state"] == "CO"


def our_predicted_rows(ours: LiveServer, iid: int) -> list[list[list[float]]]:
    """The rows our editor shows for an image: its prediction at the default threshold, as editable vertices."""
    with ours.client() as admin:
        prediction = admin.post(f"/api/images/{iid}/predict", json={"threshold": DEFAULT_THRESHOLD}).json()
    return [vertices_along(row["polyline"]) for row in prediction["rows"] if len(row["polyline"]) >= 2]


def test_label_studio_stores_our_predictions_one_per_readable_task(servers, project):
    label_studio, ours = servers
    with label_studio.client() as ls, ours.client() as admin:
        lsid = ls_project(ls, "predictions")
        exported = admin.get(f"/api/projects/{project['id']}/export", params={"format": "label-studio"})
        imported = ls.post(f"/api/projects/{lsid}/import", content=exported.content,
                           headers={"Content-Type": "application/json"})
        assert imported.status_code == 201, imported.text
        uploaded = ls.post(f"/api/projects/{lsid}/import",  # b.png's bytes again, as a Label Studio upload
                           files={"file": ("upload.png", synthetic_png(5, SIZE), "image/png")})
        assert uploaded.status_code == 201, uploaded.text
        broken = ls.post(f"/api/projects/{lsid}/import", json=[{"data": {"image": f"{ours.url}/static/none.png"}}])
        assert broken.status_code == 201, broken.text
        connect_backend(ls, lsid, ours)
        started = time.monotonic()
        action = ls.post("/api/dm/actions", params={"id": "retrieve_tasks_predictions", "project": lsid},
                         json={"selectedItems": {"all": True, "excluded": []}})
        assert action.status_code == 200, action.text
        assert time.monotonic() - started < 60
        tasks = {t["id"]: t for t in ls.get("/api/tasks", params={"project": lsid, "page_size": 100}).json()["tasks"]}
        predictions = ls.get("/api/predictions", params={"project": lsid}).json()
        version = admin.get("/api/health").json()["model_version"]

    by_task: dict[int, list[dict]] = {}
    for prediction in predictions:
        by_task.setdefault(prediction["task"], []).append(prediction)
    names = {task_id: task["data"].get("filename") or task["data"]["image"] for task_id, task in tasks.items()}
    broken_task = next(i for i, name in names.items() if name.endswith("none.png"))
    assert broken_task not in by_task  # an unreadable image: no prediction, and no other task's in its place
    assert sorted(len(p) for p in by_task.values()) == [1, 1, 1]
    expected = {"a.png": our_predicted_rows(ours, project["a"]["id"]),
                "b.png": our_predicted_rows(ours, project["b"]["id"])}
    assert expected["a.png"] and expected["b.png"]
    for task_id, [prediction] in by_task.items():
        name = names[task_id]
        rows = expected["b.png"] if name.startswith("/data/upload/") else expected[name]
        assert prediction["model_version"] == version
        result = prediction["result"]
        assert len(result) == len(rows), name
        for region, vertices in zip(result, rows, strict=True):
            assert region["type"] == "vectorlabels" and region["value"]["vectorlabels"] == ["row"]
            assert (region["original_width"], region["original_height"]) == SIZE
            for vertex, (x, y) in zip(region["value"]["vertices"], vertices, strict=True):
                assert abs(vertex["x"] - x / SIZE[0] * 100) <= PERCENT_TOLERANCE
                assert abs(vertex["y"] - y / SIZE[1] * 100) <= PERCENT_TOLERANCE
            assert 0 < region["score"] <= 1
        assert prediction["score"] == pytest.approx(sum(r["score"] for r in result) / len(result))


#: Where Label Studio's canvas draws each region, as percent of its drawn image: {region id: [[x, y], ...]}.
#: Label Studio draws on Konva, which puts itself on window.Konva; a region is a Konva Group named
#: "<region id>#<annotation id>" whose Path is the line a labeler sees. Each of the path's points is taken
#: to the screen and from there into the drawn Image's own pixels, so a zoom or pan of the stage cancels out.
LS_DRAWN_JS = """() => {
  const stage = Konva.stages.find((s) => s.findOne('Image'));
  const image = stage.findOne('Image');
  const intoImage = image.getAbsoluteTransform().copy().invert();
  const drawn = {};
  for (const group of stage.find((node) => /^[^#]+#[^#]+$/.test(node.name()))) {
    if (!group.isVisible()) continue;
    const path = group.findOne('Path');
    drawn[group.name().split('#')[0]] = path.dataArray.map((segment) => {
      const onScreen = path.getAbsoluteTransform().point({x: segment.points[0], y: segment.points[1]});
      const { x, y } = intoImage.point(onScreen);
      return [x / image.width() * 100, y / image.height() * 100];
    });
  }
  return drawn;
}"""

#: Label Studio has drawn: its image has loaded and its canvas holds regions.
LS_READY_JS = """() => {
  const stage = window.Konva && Konva.stages.find((s) => s.findOne('Image'));
  const photo = stage && stage.findOne('Image').image();
  return Boolean(photo && photo.complete && photo.naturalWidth
                 && stage.findOne((node) => /^[^#]+#[^#]+$/.test(node.name())));
}"""

#: Where our editor draws each visible row's vertex handles, as percent of its drawn image: [[[x, y], ...]].
OURS_DRAWN_JS = """() => {
  const photo = document.querySelector('svg.canvas image.photo').getBoundingClientRect();
  return Array.from(document.querySelectorAll('[data-row-id]:not([data-hidden])'), (row) =>
    Array.from(row.querySelectorAll('[data-vertex-index]'), (handle) => {
      const m = row.querySelector('.curve').getScreenCTM();  // a row not selected hides its handles
      const [cx, cy] = [handle.cx.baseVal.value, handle.cy.baseVal.value];
      return [(cx * m.a + cy * m.c + m.e - photo.left) / photo.width * 100,
              (cx * m.b + cy * m.d + m.f - photo.top) / photo.height * 100];
    }));
}"""

DRAWN_TOLERANCE = 1.0  # percent of the image's width (x) and height (y): the two canvases draw a row here


def farthest_apart(one: list[list[float]], other: list[list[float]]) -> float:
    """The largest x or y distance between two drawings' vertices, in order; infinite if their counts differ."""
    if len(one) != len(other):
        return math.inf
    return max(max(abs(a - b) for a, b in zip(p, q, strict=True)) for p, q in zip(one, other, strict=True))


def test_label_studio_draws_our_rows_where_our_editor_draws_them(servers, chromium):
    """The same image, predicted once for Label Studio and once in our editor: both canvases draw its rows at
    the same places on the image, as many in one as in the other."""
    label_studio, ours = servers
    image_bytes = synthetic_png(7, SIZE)
    with label_studio.client() as ls, ours.client() as admin:
        lsid = ls_project(ls, "drawn rows")
        uploaded = ls.post(f"/api/projects/{lsid}/import", files={"file": ("field.png", image_bytes, "image/png")})
        assert uploaded.status_code == 201, uploaded.text
        connect_backend(ls, lsid, ours)
        action = ls.post("/api/dm/actions", params={"id": "retrieve_tasks_predictions", "project": lsid},
                         json={"selectedItems": {"all": True, "excluded": []}})
        assert action.status_code == 200, action.text
        [task] = ls.get("/api/tasks", params={"project": lsid}).json()["tasks"]
        created = admin.post("/api/projects", json={"name": "drawn rows"})
        assert created.status_code == 201, created.text
        added = admin.post(f"/api/projects/{created.json()['id']}/images",
                           files=[("files", ("field.png", image_bytes, "image/png"))])
        assert added.status_code == 201, added.text
        [image] = added.json()

    # Label Studio's labeling view of the task, where its login form sends its user on.
    ls_page = chromium.new_context(viewport=VIEWPORT).new_page()
    labeling_view = f"/projects/{lsid}/data?task={task['id']}"
    ls_page.goto(f"{label_studio.url}/user/login/?{urlencode({'next': labeling_view})}")
    ls_page.fill("input[name=email]", LS_USER)
    ls_page.fill("input[name=password]", LS_PASSWORD)
    ls_page.click("button[type=submit]")
    ls_page.wait_for_url(lambda url: url == f"{label_studio.url}{labeling_view}")
    ls_page.wait_for_function(LS_READY_JS, timeout=60_000)
    settle(ls_page)
    ls_rows = list(ls_page.evaluate(LS_DRAWN_JS).values())
    ls_page.context.close()

    # Our editor on the same image: it predicts on opening and draws the rows at the project's threshold.
    context = chromium.new_context(viewport=VIEWPORT)
    log_in(context, ours.url, ours.admin_token)
    page = context.new_page()
    page.goto(f"{ours.url}/#/i/{image['id']}")
    page.wait_for_selector("[data-row-id]", state="attached")
    settle(page)
    our_rows = page.evaluate(OURS_DRAWN_JS)
    context.close()

    assert len(our_rows) >= 2
    assert len(ls_rows) == len(our_rows), f"Label Studio draws {len(ls_rows)} rows, our editor {len(our_rows)}"
    matched = set()
    for ls_row in ls_rows:
        nearest = min(range(len(our_rows)), key=lambda index: farthest_apart(ls_row, our_rows[index]))
        apart = farthest_apart(ls_row, our_rows[nearest])
        assert apart <= DRAWN_TOLERANCE, f"Label Studio draws a row {apart:.2f} % of the image from our nearest " \
                                         f"one:\n{ls_row}\nours:\n{our_rows[nearest]}"
        matched.add(nearest)
    assert len(matched) == len(our_rows)  # each of our rows is drawn once in Label Studio


def test_round_trip_through_label_studio_and_its_annotations_reach_us_by_webhook(servers, project):
    label_studio, ours = servers
    with label_studio.client() as ls, ours.client() as admin:
        lsid = ls_project(ls, "round trip")
        connect_backend(ls, lsid, ours)
        exported = admin.get(f"/api/projects/{project['id']}/export", params={"format": "label-studio"})
        assert ls.post(f"/api/projects/{lsid}/import", content=exported.content,
                       headers={"Content-Type": "application/json"}).status_code == 201
        tasks = ls.get("/api/tasks", params={"project": lsid}).json()["tasks"]
        task_b = next(t for t in tasks if t["data"]["filename"] == "b.png")
        # A labeler draws a row on b.png in Label Studio (its UI writes percent vertices and no data of ours).
        drawn = [{"id": "ls-drawn1", "from_name": "row", "to_name": "image", "type": "vectorlabels",
                  "original_width": SIZE[0], "original_height": SIZE[1], "image_rotation": 0,
                  "value": {"vertices": [{"x": 25.0, "y": 100.0}, {"x": 30.0, "y": 50.0}, {"x": 40.0, "y": 0.0}],
                            "closed": False, "vectorlabels": ["row"]}}]
        created = ls.post(f"/api/tasks/{task_b['id']}/annotations", json={"result": drawn})
        assert created.status_code == 201, created.text
        drawn_points = [[160.0, 384.0], [192.0, 192.0], [256.0, 0.0]]

        # The webhook pulled it into our project "Label Studio <id>", image and all.
        deadline, pulled = time.monotonic() + 30, None
        while time.monotonic() < deadline and pulled is None:
            ours_projects = {p["name"]: p["id"] for p in admin.get("/api/projects").json()}
            if f"Label Studio {lsid}" in ours_projects:
                images = admin.get(f"/api/projects/{ours_projects[f'Label Studio {lsid}']}/images").json()["items"]
                named_b = [image for image in images if image["filename"] == "b.png"]
                if named_b:
                    pulled = admin.get(f"/api/images/{named_b[0]['id']}/annotation").json()
            time.sleep(0.2)
        assert pulled is not None, ours.log()[-2000:]
        assert [(r["points"], r["source"], r["id"]) for r in pulled["rows"]] == [(drawn_points, "human", "ls-drawn1")]
        assert pulled["status"] == "submitted"

        # Label Studio's own export, imported into our project: a.png exactly as it left, b.png as drawn there.
        export = ls.get(f"/api/projects/{lsid}/export", params={"exportType": "JSON", "download_all_tasks": "true"})
        assert export.status_code == 200, export.text
        imported = admin.post(f"/api/projects/{project['id']}/import", params={"format": "label-studio"},
                              files={"file": ("export.json", export.content, "application/json")})
        assert imported.status_code == 200, imported.text
        a = admin.get(f"/api/images/{project['a']['id']}/annotation").json()
        b = admin.get(f"/api/images/{project['b']['id']}/annotation").json()
    assert a["rows"] == project["a_rows"] and a["status"] == "submitted"
    assert [(r["points"], r["source"], r["label"]) for r in b["rows"]] == [(drawn_points, "human", "row")]


def wait_for(check, what: str, ours: LiveServer, seconds: float = 60):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        found = check()
        if found:
            return found
        time.sleep(0.3)
    raise AssertionError(f"{what} did not happen:\n{ours.log()[-2000:]}")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("models"), seed=5)


def test_start_training_in_label_studio_trains_on_the_annotations_its_labelers_made(servers, project, tiny):
    label_studio, ours = servers
    drawn = [{"id": "row1", "from_name": "row", "to_name": "image", "type": "vectorlabels",
              "original_width": SIZE[0], "original_height": SIZE[1], "image_rotation": 0,
              "value": {"vertices": [{"x": 40.0, "y": 100.0}, {"x": 45.0, "y": 0.0}], "closed": False,
                        "vectorlabels": ["row"]}}]
    with label_studio.client() as ls, ours.client() as admin:
        lsid = ls_project(ls, "training")
        connect_backend(ls, lsid, ours)
        for seed in range(4):
            uploaded = ls.post(f"/api/projects/{lsid}/import",
                               files={"file": (f"t{seed}.png", synthetic_png(60 + seed, SIZE), "image/png")})
            assert uploaded.status_code == 201, uploaded.text
        for task in ls.get("/api/tasks", params={"project": lsid}).json()["tasks"]:
            assert ls.post(f"/api/tasks/{task['id']}/annotations", json={"result": drawn}).status_code == 201

        def labeled_project():
            named = {p["name"]: p for p in admin.get("/api/projects").json()}.get(f"Label Studio {lsid}")
            return named if named and named["counts"].get("submitted") == 4 else None

        ours_project = wait_for(labeled_project, f"the webhook pulling {TRAIN_EVERY} annotations", ours)
        jobs_of = lambda: admin.get(f"/api/projects/{ours_project['id']}/train-jobs").json()  # noqa: E731
        # the TRAIN_EVERY-th annotation started a training job by itself
        [by_count] = wait_for(jobs_of, "a training job after the annotation count", ours)
        admin.post(f"/api/train-jobs/{by_count['id']}/cancel")  # the run itself is tested in test_train_jobs.py
        [backend] = ls.get("/api/ml", params={"project": lsid}).json()
        started = ls.post(f"/api/ml/{backend['id']}/train")  # the project page's "Start Training"
        assert started.status_code < 300, started.text
        by_request, _ = wait_for(lambda: len(jobs_of()) == 2 and jobs_of(), "a training job on request", ours)
        admin.post(f"/api/train-jobs/{by_request['id']}/cancel")
        images = {image["id"] for image in admin.get(f"/api/projects/{ours_project['id']}/images").json()["items"]}
        for job in (by_count, by_request):
            assert job["created_by"] == "label-studio"
            assert {image["image_id"] for image in job["snapshot"]["images"]} == images

        # A reviewer activates a model for that project: Label Studio's next predictions come from it.
        trained = admin.post("/api/models", files={"file": ("tiny.pt", tiny.read_bytes(),
                                                            "application/octet-stream")}).json()["model_version"]
        assert admin.put(f"/api/projects/{ours_project['id']}/model",
                         json={"model_version": trained}).status_code == 200
        action = ls.post("/api/dm/actions", params={"id": "retrieve_tasks_predictions", "project": lsid},
                         json={"selectedItems": {"all": True, "excluded": []}})
        assert action.status_code == 200, action.text
        predictions = ls.get("/api/predictions", params={"project": lsid}).json()
        tasks = {task["id"] for task in ls.get("/api/tasks", params={"project": lsid}).json()["tasks"]}
    by_trained = {p["task"] for p in predictions if p["model_version"].split("+")[0] == trained}
    assert by_trained == tasks, [(p["task"], p["model_version"]) for p in predictions]


def test_bad_label_studio_calls_are_refused_naming_the_field(servers, project):
    _, ours = servers
    with httpx.Client(base_url=f"{ours.url}/ls", timeout=30) as backend, ours.client() as admin:
        assert backend.get("/health").json()["status"] == "UP"
        refused = backend.post("/predict", json={"tasks": [{"data": {"image": "x"}}]})
        assert refused.status_code == 422 and "tasks[0].id" in refused.json()["detail"]
        answer = backend.post("/predict", json={"tasks": [{"id": 1, "data": {}},
                                                          {"id": 2, "data": {"image": "http://10.0.0.1/x.png"}}]})
        assert answer.status_code == 200
        errors = [entry["error"] for entry in answer.json()["results"]]
        assert "data.image must be" in errors[0] and "host 10.0.0.1 is not allowed" in errors[1]

        before = admin.get(f"/api/images/{project['a']['id']}/annotation").json()
        bad = json.dumps([{"data": {"image": "x", "filename": "a.png"},
                           "annotations": [{"result": [{"type": "brush", "value": {}}]}]}])
        imported = admin.post(f"/api/projects/{project['id']}/import", params={"format": "label-studio"},
                              files={"file": ("export.json", bad.encode(), "application/json")})
        assert imported.status_code == 422
        assert "task 0 (a.png), annotation, result[0]: type 'brush' is not a row" in imported.json()["detail"]
        assert admin.get(f"/api/images/{project['a']['id']}/annotation").json() == before


def test_exported_rows_fit_the_same_in_our_importer():
    rows = make_rows([RowInput(points=[[1.5, 2.5], [600.0, 300.0]], source="model", score=0.4)], 640, 480)
    content = export_annotations("label-studio", [ImageAnnotation("x.png", 640, 480, rows, Status.prelabeled,
                                                                  model_version="m1")])[0]
    assert json.loads(content)[0]["predictions"][0]["model_version"] == "m1"
    assert import_annotations("label-studio", content)[0].rows == rows


def test_ls_backend_alone_with_basic_auth(tmp_path):
    """`rowdetr ls-backend` on its own port: basic auth when set, and no foreign Host (DNS rebinding)."""
    port = free_port()
    env = dict(os.environ, ROWDETR_LS_USER="label-studio", ROWDETR_LS_PASSWORD="a-long-backend-password",
               OMP_NUM_THREADS="1")
    process = subprocess.Popen([sys.executable, "-m", "app.cli", "ls-backend", "--data", str(tmp_path / "data"),
                                "--port", str(port), "--threads", "1", "--log-level", "warning"],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url, auth = f"http://127.0.0.1:{port}", ("label-studio", "a-long-backend-password")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and process.poll() is None:
            try:
                if httpx.get(f"{url}/health", auth=auth, timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.2)
        assert httpx.get(f"{url}/health", auth=auth).json()["status"] == "UP"
        refused = httpx.post(f"{url}/setup", json={"project": "1.2"}, auth=("label-studio", "wrong"))
        assert refused.status_code == 401 and "basic-auth" in refused.json()["detail"]
        assert httpx.post(f"{url}/setup", json={"project": "1.2"}).status_code == 401
        assert httpx.get(f"{url}/health", auth=auth, headers={"Host": "rebound.example"}).status_code == 400
        setup = httpx.post(f"{url}/setup", json={"project": "1.2", "schema": "<View/>"}, auth=auth)
        assert setup.status_code == 200 and setup.json()["model_version"].startswith("demo-")
        for path, body in (("/webhook", {"action": "START_TRAINING", "project": {"id": 1}}), ("/train", {})):
            training = httpx.post(f"{url}{path}", json=body, auth=auth)
            assert training.status_code == 501 and "rowdetr serve" in training.json()["detail"], path
    finally:
        process.terminate()
        process.wait(timeout=30)
