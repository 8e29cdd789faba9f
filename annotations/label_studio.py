"""Label Studio's JSON: our rows as its `vectorlabels` regions, and its exports read back as rows.

Label Studio keeps coordinates in percent of the image (0-100, origin top-left) and a region's image size in
`original_width`/`original_height` (its UI needs them to draw before the image has loaded). Percent does not
give pixels back bit for bit, so each region we write also carries a `rowdetr` object with the row's pixel
points and source, and the region's `id` is the row's id. Label Studio stores results as given, so this
survives a trip through it; a region someone moved in its editor is rewritten by its UI, and then the
vertices (no longer matching the kept points) are what is read, as an edited row.

How the other row-like region types are read:
- `polygonlabels`: the polygon's points in order as one row (a polygon's closing edge is not part of it).
- `keypointlabels`: keypoints sharing a `parentID` make one row, in file order; keypoints without a
  `parentID` make one row per label.

A task's rows come from its latest annotation that was not cancelled (by `updated_at`); a task with no
annotation takes those of its first prediction that holds regions (predictions are model rows). The image is
the task's `data.filename` if there is one (our exports write it), else the file name of `data.image`,
without the 8-hex-digit prefix Label Studio gives uploaded files.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlparse
from xml.etree import ElementTree

from annotations.schemas import Row, RowSource, Status

#: The labeling config users paste into their Label Studio project (`rowdetr ls-config` prints it).
CONFIG_TEMPLATE = Path(__file__).with_name("label_studio_config.xml")

REGION_TYPE = "vectorlabels"
ROW_TYPES = ("vectorlabels", "polygonlabels", "keypointlabels")
FROM_NAME, TO_NAME = "row", "image"  # the names in our labeling config template
EXTRA_KEY = "rowdetr"  # region and task-data key for what Label Studio has no field for
FILENAME_KEY, STATUS_KEY = "filename", "rowdetr_status"  # task data keys our exports add beside "image"
_UPLOAD_PREFIX = re.compile(r"^[0-9a-f]{8}-")
_SAME_POINT = 1e-9  # percent: a kept pixel point still matches its vertex


class LabelStudioError(ValueError):
    """A task or region that cannot be read; `where` names it (task index, result index)."""

    def __init__(self, where: str, reason: str):
        self.where = where
        self.reason = reason
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class Control:
    """Where a labeling config puts row regions: its VectorLabels tag's name, its image's name, its labels."""

    from_name: str = FROM_NAME
    to_name: str = TO_NAME
    labels: tuple[str, ...] = ()  # empty: any label
    data_key: str = "image"  # the task data field holding the image's URL (the Image tag's value="$image")

    def label_for(self, label: str) -> str:
        """`label` if the config has it (or names none), else its first label: strict validation refuses others."""
        return label if label in self.labels or not self.labels else self.labels[0]


def control_of(label_config: str | None) -> Control:
    """The first VectorLabels tag of a labeling config; our template's names if it has none or is unreadable."""
    if not label_config:
        return Control()
    try:
        root = ElementTree.fromstring(label_config)
    except ElementTree.ParseError:
        return Control()
    for element in root.iter():
        if element.tag.lower() == "vectorlabels" and element.get("name") and element.get("toName"):
            labels = tuple(label.get("value", "") for label in element if label.tag.lower() == "label")
            to_name = element.get("toName", TO_NAME)
            images = [e for e in root.iter() if e.tag.lower() == "image" and e.get("name") == to_name]
            value = images[0].get("value", "$image") if images else "$image"
            return Control(element.get("name", FROM_NAME), to_name, labels, value.lstrip("$") or "image")
    return Control()


# ------------------------------------------------------------------------------------------------
# Writing


def region(row_id: str, label: str, points: list[list[float]], width: int, height: int, score: float | None,
           source: RowSource, control: Control = Control()) -> dict[str, Any]:
    """One row as a `vectorlabels` region, vertices in percent, with our pixel points and source kept."""
    vertices = []
    for k, (x, y) in enumerate(points):
        vertex: dict[str, Any] = {"id": f"{row_id}_{k}", "x": x / width * 100.0, "y": y / height * 100.0}
        if k:
            vertex["prevPointId"] = f"{row_id}_{k - 1}"
        vertices.append(vertex)
    result: dict[str, Any] = {
        "id": row_id, "from_name": control.from_name, "to_name": control.to_name, "type": REGION_TYPE,
        "original_width": width, "original_height": height, "image_rotation": 0,
        "value": {"vertices": vertices, "closed": False, REGION_TYPE: [control.label_for(label)]},
        EXTRA_KEY: {"points": [list(p) for p in points], "source": source.value},
    }
    if score is not None:
        result["score"] = score
    return result


def rows_result(rows: list[Row], width: int, height: int, control: Control = Control()) -> list[dict[str, Any]]:
    return [region(row.id, row.label, row.points, width, height, row.score, row.source, control) for row in rows]


def prediction_score(rows: list[Row]) -> float:
    """A prediction's own score: the mean of its rows' (Label Studio sorts tasks by it)."""
    scores = [row.score for row in rows if row.score is not None]
    return sum(scores) / len(scores) if scores else 0.0


@dataclass
class TaskImage:
    """What a task export needs of one image (annotations.formats.ImageAnnotation gives it)."""

    filename: str
    width: int
    height: int
    rows: list[Row]
    status: Status | None
    url: str | None
    model_version: str | None


def task(image: TaskImage) -> dict[str, Any]:
    """One image as a Label Studio task: a prediction while only the model has drawn on it, else an annotation."""
    data: dict[str, Any] = {"image": image.url or image.filename, FILENAME_KEY: image.filename,
                            "width": image.width, "height": image.height}
    if image.status is not None:
        data[STATUS_KEY] = image.status.value
    document: dict[str, Any] = {"data": data, "annotations": [], "predictions": []}
    result = rows_result(image.rows, image.width, image.height)
    if image.status == Status.prelabeled:
        document["predictions"].append({"result": result, "score": prediction_score(image.rows),
                                        "model_version": image.model_version or "unknown"})
    elif image.rows or image.status not in (None, Status.unlabeled):
        document["annotations"].append({"result": result, "was_cancelled": False, "ground_truth": False})
    return document


def tasks_json(images: list[TaskImage]) -> bytes:
    tasks = [task(image) for image in images]
    return json.dumps(tasks, ensure_ascii=False, indent=1, allow_nan=False).encode("utf-8")


# ------------------------------------------------------------------------------------------------
# Reading


@dataclass
class TaskRows:
    """One task's rows as RowInput fields (pixels, not yet fitted), and its image."""

    where: str
    filename: str
    width: int  # 0: the file does not say (a task with no regions and no size of ours)
    height: int
    status: Status | None
    rows: list[tuple[str, dict[str, Any]]] = field(default_factory=list)  # (where, RowInput fields)


def read_tasks(document: object) -> list[TaskRows]:
    """Every task of a Label Studio JSON export; LabelStudioError names the task and region at fault."""
    if not isinstance(document, list):
        raise LabelStudioError("the file", "must be a JSON list of tasks (Label Studio's JSON export)")
    return [read_task(entry, f"task {index}") for index, entry in enumerate(document)]


def read_task(entry: object, where: str) -> TaskRows:
    if not isinstance(entry, dict) or not isinstance(entry.get("data"), dict):
        raise LabelStudioError(where, "must be an object with a 'data' object")
    data = entry["data"]
    filename = task_filename(data, entry.get("file_upload"), where)
    where = f"{where} ({filename})"
    status = _status(data.get(STATUS_KEY), where)
    regions, source, origin = chosen_result(entry, where)
    row_regions = rows_of(regions, origin)  # a region that is no row is named before any size is checked
    width, height = _task_size(data, regions, where)
    found = TaskRows(where, filename, width, height, status)
    for index, item in row_regions:
        found.rows.append(_row_fields(item, index, width, height, source, where))
    return found


def task_filename(data: dict[str, Any], file_upload: object, where: str) -> str:
    named = data.get(FILENAME_KEY)
    if isinstance(named, str) and named.strip():
        return named
    image = data.get("image")
    if not isinstance(image, str) or not image.strip():
        raise LabelStudioError(where, "data.image must be the image's URL or path")
    name = file_upload if isinstance(file_upload, str) and file_upload.strip() else \
        PurePosixPath(unquote(urlparse(image).path)).name
    name = _UPLOAD_PREFIX.sub("", name)
    if not name:
        raise LabelStudioError(where, f"data.image {image!r} names no file")
    return name


def _status(value: object, where: str) -> Status | None:
    if value is None:
        return None
    try:
        return Status(value)
    except ValueError:
        raise LabelStudioError(where, f"data.{STATUS_KEY} {value!r} is not one of "
                                      f"{', '.join(s.value for s in Status)}") from None


def chosen_result(entry: dict[str, Any], where: str) -> tuple[list[Any], RowSource, str]:
    """The regions a task's rows come from, who made a region that carries no source of ours, and which
    annotation or prediction they are (for errors)."""
    annotations = entry.get("annotations") or []
    if not isinstance(annotations, list):
        raise LabelStudioError(where, "'annotations' must be a list")
    kept = [a for a in annotations if isinstance(a, dict) and not a.get("was_cancelled")]
    if kept:
        latest = max(kept, key=lambda a: str(a.get("updated_at") or a.get("created_at") or ""))
        return _result_list(latest, f"{where}, annotation"), RowSource.human, f"{where}, annotation"
    predictions = entry.get("predictions") or []
    if not isinstance(predictions, list):
        raise LabelStudioError(where, "'predictions' must be a list")
    for prediction in predictions:  # Label Studio's own export lists prediction ids only: nothing to read
        if isinstance(prediction, dict) and prediction.get("result"):
            return _result_list(prediction, f"{where}, prediction"), RowSource.model, f"{where}, prediction"
    return [], RowSource.human, where


def _result_list(container: dict[str, Any], where: str) -> list[Any]:
    result = container.get("result") or []
    if not isinstance(result, list):
        raise LabelStudioError(where, "'result' must be a list of regions")
    return result


def _task_size(data: dict[str, Any], regions: list[Any], where: str) -> tuple[int, int]:
    sizes = {(r.get("original_width"), r.get("original_height")) for r in regions if isinstance(r, dict)}
    if not sizes:
        sizes = {(data.get("width"), data.get("height"))} if "width" in data else {(0, 0)}
    if len(sizes) > 1:
        raise LabelStudioError(where, f"regions give different image sizes: {sorted(map(str, sizes))}")
    width, height = sizes.pop()
    if (width, height) == (0, 0) and not regions:
        return 0, 0
    for name, value in (("original_width", width), ("original_height", height)):
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise LabelStudioError(where, f"{name} must be the image's size in pixels, got {value!r}")
    return width, height


def rows_of(regions: list[Any], where: str) -> list[tuple[str, dict[str, Any]]]:
    """(where, region) for each row; a row of keypoints becomes one region-like dict holding all of them."""
    rows: list[tuple[str, dict[str, Any]]] = []
    keypoint_rows: dict[str, tuple[str, dict[str, Any]]] = {}
    for index, item in enumerate(regions):
        at = f"{where}, result[{index}]"
        if not isinstance(item, dict) or not isinstance(item.get("value"), dict):
            raise LabelStudioError(at, "must be a region object with a 'value' object")
        kind = item.get("type")
        if kind not in ROW_TYPES:
            raise LabelStudioError(at, f"type {kind!r} is not a row (rows are {', '.join(ROW_TYPES)})")
        if kind != "keypointlabels":
            rows.append((at, item))
            continue
        value = item["value"]
        labels = value.get("keypointlabels") or ["row"]
        key = str(item.get("parentID") or f"label:{labels[0]}")
        if key not in keypoint_rows:
            keypoint_rows[key] = (at, {"type": "keypointlabels", "id": item.get("parentID"),
                                       "value": {"points": [], "keypointlabels": labels}})
            rows.append(keypoint_rows[key])
        keypoint_rows[key][1]["value"]["points"].append([value.get("x"), value.get("y")])
    return rows


def _percent(value: object, at: str) -> float:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise LabelStudioError(at, f"{value!r} is not a number (percent of the image)")
    return float(value)


def _row_fields(item: dict[str, Any], at: str, width: int, height: int, default_source: RowSource, where: str
                ) -> tuple[str, dict[str, Any]]:
    kind, value = item["type"], item["value"]
    if kind == "vectorlabels":
        vertices = value.get("vertices")
        if not isinstance(vertices, list):
            raise LabelStudioError(at, "value.vertices must be a list of {x, y}")
        pairs = [(v.get("x"), v.get("y")) if isinstance(v, dict) else (None, None) for v in vertices]
    else:
        points = value.get("points")
        if not isinstance(points, list):
            raise LabelStudioError(at, "value.points must be a list of [x, y]")
        pairs = [tuple(p) if isinstance(p, list) and len(p) == 2 else (None, None) for p in points]
    percent = [[_percent(x, f"{at}, point {k}.x"), _percent(y, f"{at}, point {k}.y")]
               for k, (x, y) in enumerate(pairs)]
    labels = value.get(kind)
    label = labels[0] if isinstance(labels, list) and labels and isinstance(labels[0], str) else "row"
    score = item.get("score")
    fields: dict[str, Any] = {"label": label, "source": default_source,
                              "score": score if isinstance(score, int | float) and not isinstance(score, bool)
                              else None}
    if isinstance(item.get("id"), str) and item["id"]:
        fields["id"] = item["id"]
    kept = item.get(EXTRA_KEY)
    if isinstance(kept, dict) and _kept_points_match(kept.get("points"), percent, width, height):
        fields["points"] = kept["points"]
        if kept.get("source") in {s.value for s in RowSource}:
            fields["source"] = RowSource(kept["source"])
    else:
        fields["points"] = [[x * width / 100.0, y * height / 100.0] for x, y in percent]
        if isinstance(kept, dict) and kept.get("source") in (RowSource.model.value, RowSource.edited.value):
            fields["source"] = RowSource.edited  # a pre-label someone moved in Label Studio
    return at, fields


def _kept_points_match(points: object, percent: list[list[float]], width: int, height: int) -> bool:
    """Whether our kept pixel points are still the region's vertices (nobody moved one in Label Studio)."""
    if not isinstance(points, list) or len(points) != len(percent):
        return False
    for point, (px, py) in zip(points, percent, strict=True):
        if not (isinstance(point, list) and len(point) == 2
                and all(isinstance(c, int | float) and not isinstance(c, bool) for c in point)):
            return False
        if abs(point[0] / width * 100.0 - px) > _SAME_POINT or abs(point[1] / height * 100.0 - py) > _SAME_POINT:
            return False
    return True
