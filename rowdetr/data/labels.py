"""The reference per-image label format: read, validate, write.

One JSON file per image, coordinates in pixels of the original image::

    {"img_id": "0001", "width": 640, "height": 384,
     "labels": [{"name": "row", "x": [...], "y": [...], "score": 0.93}]}

This is the format of the RowDetr reference code (Labelbox polylines) extended with
`width`/`height` (so a file can be checked without its image) and an optional `score`
for predictions. Predictions written by RowDetr may also carry `u` and `v`, the row's
normalized polynomial coefficients (highest power first), so that metrics can use the
exact curve instead of its sampled polyline.

Every problem is raised as `LabelFileError`, whose message names the file (and the line,
for JSON syntax errors), so a user with thousands of files finds the bad one at once.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class LabelFileError(ValueError):
    """A label file that cannot be read or does not follow the reference format."""

    def __init__(self, path: Path | str, reason: str, line: int | None = None):
        self.path = Path(path)
        self.reason = reason
        self.line = line
        where = f"{self.path}:{line}" if line is not None else str(self.path)
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class RowLabel:
    """One crop row: its polyline in pixels, and what else the file says about it."""

    points: np.ndarray  # (n, 2) float64, pixels, [x, y]
    name: str = "row"
    score: float | None = None
    coeffs: np.ndarray | None = None  # (2, k+1) normalized curve, when the writer had one

    @property
    def xs(self) -> np.ndarray:
        return self.points[:, 0]

    @property
    def ys(self) -> np.ndarray:
        return self.points[:, 1]


@dataclass(frozen=True)
class ImageLabels:
    """Every row of one image, with the image's size in pixels."""

    img_id: str
    width: int
    height: int
    rows: list[RowLabel] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"img_id": self.img_id, "width": self.width, "height": self.height,
                "labels": [row_json(row) for row in self.rows]}


def row_json(row: RowLabel) -> dict:
    """One row of the file: pixels to a thousandth, the score to five places, the curve as it is."""
    entry: dict = {"name": row.name, "x": np.round(row.xs, 3).tolist(), "y": np.round(row.ys, 3).tolist()}
    if row.score is not None:
        entry["score"] = round(float(row.score), 5)
    if row.coeffs is not None:
        entry["u"] = np.asarray(row.coeffs[0], dtype=np.float64).tolist()
        entry["v"] = np.asarray(row.coeffs[1], dtype=np.float64).tolist()
    return entry


def _number_list(value: object, path: Path, what: str) -> list[float]:
    if not isinstance(value, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    ):
        raise LabelFileError(path, f"{what} must be a list of numbers")
    numbers = [float(v) for v in value]
    if not all(math.isfinite(v) for v in numbers):
        raise LabelFileError(path, f"{what} holds a non-finite number")
    return numbers


def _positive_int(value: object, path: Path, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value) or value <= 0:
        raise LabelFileError(path, f"'{what}' must be a positive integer, got {value!r}")
    return int(value)


def parse_labels(document: object, path: Path | str = "<memory>") -> ImageLabels:
    """Validate a decoded JSON document and turn it into `ImageLabels`."""
    path = Path(path)
    if not isinstance(document, dict):
        raise LabelFileError(path, "the top level must be a JSON object")
    for key in ("img_id", "width", "height", "labels"):
        if key not in document:
            raise LabelFileError(path, f"missing key '{key}'")
    img_id = document["img_id"]
    if not isinstance(img_id, str | int) or isinstance(img_id, bool):
        raise LabelFileError(path, "'img_id' must be a string or an integer")
    width = _positive_int(document["width"], path, "width")
    height = _positive_int(document["height"], path, "height")
    if not isinstance(document["labels"], list):
        raise LabelFileError(path, "'labels' must be a list")
    rows: list[RowLabel] = []
    for index, entry in enumerate(document["labels"]):
        what = f"labels[{index}]"
        if not isinstance(entry, dict):
            raise LabelFileError(path, f"{what} must be an object")
        if "x" not in entry or "y" not in entry:
            raise LabelFileError(path, f"{what} needs both 'x' and 'y'")
        xs = _number_list(entry["x"], path, f"{what}.x")
        ys = _number_list(entry["y"], path, f"{what}.y")
        if len(xs) != len(ys):
            raise LabelFileError(path, f"{what}: 'x' has {len(xs)} values but 'y' has {len(ys)}")
        score = entry.get("score")
        if score is not None:
            if isinstance(score, bool) or not isinstance(score, int | float) or not math.isfinite(score):
                raise LabelFileError(path, f"{what}.score must be a finite number")
            score = float(score)
        coeffs = None
        if "u" in entry or "v" in entry:
            u = _number_list(entry.get("u"), path, f"{what}.u")
            v = _number_list(entry.get("v"), path, f"{what}.v")
            if len(u) != len(v) or len(u) < 2:
                raise LabelFileError(path, f"{what}: 'u' and 'v' need the same length, at least 2")
            coeffs = np.array([u, v], dtype=np.float64)
        name = entry.get("name", "row")
        if not isinstance(name, str):
            raise LabelFileError(path, f"{what}.name must be a string")
        points = np.column_stack([xs, ys]).astype(np.float64).reshape(-1, 2)
        rows.append(RowLabel(points=points, name=name, score=score, coeffs=coeffs))
    return ImageLabels(img_id=str(img_id), width=width, height=height, rows=rows)


def read_labels(path: Path | str) -> ImageLabels:
    """Read one reference-format file; every failure names the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise LabelFileError(path, f"cannot read: {error}") from error
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise LabelFileError(path, f"invalid JSON: {error.msg}", line=error.lineno) from error
    return parse_labels(document, path)


def labels_text(labels: ImageLabels) -> str:
    """The file's text, one row a line, so that a process that cannot reach the folder can make it
    (`rowdetr.ray_predict`). Each line comes from json's C encoder: an indented dump takes its pure-Python
    path, which costs more than a tenth of a demo model's prediction."""
    header = json.dumps({"img_id": labels.img_id, "width": labels.width, "height": labels.height})
    rows = ",\n".join(json.dumps(row_json(row)) for row in labels.rows)
    return f'{header[:-1]}, "labels": [\n{rows}\n]}}\n' if rows else f'{header[:-1]}, "labels": []}}\n'



def write_atomically(path: Path | str, data: str | bytes) -> None:
    """Write through a temp file and a rename, so a crash never leaves half a file."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    tmp.replace(path)


def write_labels(path: Path | str, labels: ImageLabels) -> None:
    write_atomically(path, labels_text(labels))


def label_files(directory: Path | str) -> list[Path]:
    """The `*.json` files of a folder, sorted by name."""
    directory = Path(directory)
    if not directory.is_dir():
        raise LabelFileError(directory, "not a folder")
    return sorted(directory.glob("*.json"))


def read_label_dir(directory: Path | str) -> dict[str, tuple[Path, ImageLabels]]:
    """Every label file of a folder by img_id; two files with one img_id is an error."""
    found: dict[str, tuple[Path, ImageLabels]] = {}
    for path in label_files(directory):
        labels = read_labels(path)
        if labels.img_id in found:
            raise LabelFileError(path, f"img_id {labels.img_id!r} is also used by {found[labels.img_id][0]}")
        found[labels.img_id] = (path, labels)
    return found


def rows_from_polylines(polylines: Iterable[np.ndarray], name: str = "row") -> list[RowLabel]:
    return [RowLabel(points=np.asarray(p, dtype=np.float64).reshape(-1, 2), name=name) for p in polylines]
