"""Imports cost what they weigh: row and point limits hold while a file is read, before its numbers are built.

A zip bomb of a few tens of kB that unpacks to millions of points is refused at the first row past a limit,
in a fraction of a second and a few MB (measured in a fresh process), and a big legitimate import runs off
the server's event loop, which keeps answering other users meanwhile.
"""

from __future__ import annotations

import io
import json
import math
import re
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from samples import zip_of

from annotations import formats
from annotations.formats import FormatError, ImageAnnotation, export_annotations, import_annotations
from annotations.rows import make_rows
from annotations.schemas import MAX_POINTS_PER_ROW, MAX_ROWS_PER_IMAGE, RowInput

W, H = 640, 480
REPO = Path(__file__).resolve().parent.parent




def points(n: int) -> list[list[float]]:
    """n distinct points inside a W x H image."""
    return [[0.5 * i, H - 0.25 * i] for i in range(n)]


# ------------------------------------------------------------------------------------------------
# Files with given row and point counts, written by hand (an export cannot hold one past the limits)


def rowdetr_upload(row_points: list[int]) -> bytes:
    labels = [{"name": "row", "x": [p[0] for p in points(n)], "y": [p[1] for p in points(n)]} for n in row_points]
    return zip_of({"labels/a.json": json.dumps({"img_id": "a", "width": W, "height": H, "labels": labels})})


def labelme_upload(row_points: list[int]) -> bytes:
    shapes = [{"label": "row", "shape_type": "linestrip", "points": points(n)} for n in row_points]
    return zip_of({"a.json": json.dumps({"imagePath": "a.jpg", "imageWidth": W, "imageHeight": H, "shapes": shapes})})


def cvat_upload(row_points: list[int]) -> bytes:
    polylines = "".join(f'\n<polyline label="row" points="{";".join(f"{x!r},{y!r}" for x, y in points(n))}"/>'
                        for n in row_points)
    return f'<annotations>\n<image name="a.jpg" width="{W}" height="{H}">{polylines}\n</image>\n</annotations>'.encode()


UPLOADS = {"rowdetr": rowdetr_upload, "labelme": labelme_upload, "cvat": cvat_upload}


@pytest.mark.parametrize(("fmt", "message"), [
    ("rowdetr", "labels/a.json: labels[3]: more than 500 points, the limit is 500 per row"),
    ("labelme", "a.json: shapes[3]: more than 500 points, the limit is 500 per row"),
    ("cvat", "annotations.xml:6: image 'a.jpg', polyline 3: 501 points, the limit is 500 per row"),
])
def test_a_row_may_have_the_most_points_and_no_more(fmt, message):
    [image] = import_annotations(fmt, UPLOADS[fmt]([2, 3, 2, MAX_POINTS_PER_ROW]))
    assert [len(row.points) for row in image.rows] == [2, 3, 2, MAX_POINTS_PER_ROW]
    with pytest.raises(FormatError) as caught:
        import_annotations(fmt, UPLOADS[fmt]([2, 3, 2, MAX_POINTS_PER_ROW + 1]))
    assert str(caught.value) == message


@pytest.mark.parametrize(("fmt", "message"), [
    ("rowdetr", "labels/a.json: labels: more than 200 rows, the limit is 200 per image"),
    ("labelme", "a.json: shapes: more than 200 rows, the limit is 200 per image"),
    ("cvat", "annotations.xml:203: image 'a.jpg': more than 200 rows, the limit is 200 per image"),
])
def test_an_image_may_have_the_most_rows_and_no_more(fmt, message):
    [image] = import_annotations(fmt, UPLOADS[fmt]([2] * MAX_ROWS_PER_IMAGE))
    assert len(image.rows) == MAX_ROWS_PER_IMAGE
    with pytest.raises(FormatError) as caught:
        import_annotations(fmt, UPLOADS[fmt]([2] * (MAX_ROWS_PER_IMAGE + 1)))
    assert str(caught.value) == message


TRICKY = ['"], "x": [1, 2, 3', "back\\slash\\", '{"labels": [', "]]> &amp; <polyline", "🌱 «rangée»", "\\u0022"]


@pytest.mark.parametrize("fmt", ["rowdetr", "labelme", "cvat"])
def test_limits_hold_wherever_the_file_is_cut_into_pieces(fmt, monkeypatch):
    """Strings holding brackets, commas, quotes and escapes, split anywhere between two pieces read."""
    rows = make_rows([RowInput(points=points(3 + i), label=label, id=f'id "{i}" \\ ,[') for i, label in
                      enumerate(TRICKY)], W, H)
    images = [ImageAnnotation("a.jpg", W, H, rows), ImageAnnotation("b \" ,[.jpg", W, H, rows[:2])]
    exported = export_annotations(fmt, images)[0]
    too_long = UPLOADS[fmt]([2, 3, 2, MAX_POINTS_PER_ROW + 1])
    expected = str(pytest.raises(FormatError, import_annotations, fmt, too_long).value)
    for size in (1, 2, 3, 7, 64):
        monkeypatch.setattr(formats, "_READ_CHUNK", size)
        assert import_annotations(fmt, exported) == images, size
        with pytest.raises(FormatError) as caught:
            import_annotations(fmt, too_long)
        assert str(caught.value) == expected, size


ROWS_201 = ", ".join(['{"x": [1, 2], "y": [3, 4]}'] * 201)
SHAPES_201 = ", ".join(['{"label": "r", "shape_type": "line", "points": [[1, 2], [3, 4]]}'] * 201)


@pytest.mark.parametrize(("fmt", "text", "message"), [
    ("rowdetr", '{"img_id": "a", "width": 640, "height": 480, "filename": "a\\\\", "labels": [' + ROWS_201 + "]}",
     "labels/a.json: labels: more than 200 rows, the limit is 200 per image"),
    ("labelme", '{"imageWidth": 640, "imageHeight": 480, "imagePath": "a\\\\", "shapes": [' + SHAPES_201 + "]}",
     "labels/a.json: shapes: more than 200 rows, the limit is 200 per image"),
])
def test_a_string_cut_inside_an_escape_ends_where_it_ends(fmt, text, message, monkeypatch):
    """The name ends in an escaped backslash, and a piece ends between its two backslashes."""
    monkeypatch.setattr(formats, "_READ_CHUNK", text.index("\\\\") + 1)
    with pytest.raises(FormatError) as caught:
        import_annotations(fmt, zip_of({"labels/a.json": text}))
    assert str(caught.value) == message


def test_a_key_written_with_escapes_is_still_counted():
    document = {"img_id": "a", "width": W, "height": H, "labels": [{"x": [1, 2], "y": [3, 4]}]}
    text = json.dumps(document).replace('"x": [1, 2]', '"\\u0078": [' + ", ".join(["1"] * 501) + "]")
    with pytest.raises(FormatError, match=r"^labels/a\.json: labels\[0\]: more than 500 points"):
        import_annotations("rowdetr", zip_of({"labels/a.json": text}))
    shapes = '[{"label": "row", "shape_type": "line", "p\\u006fints": [' + ", ".join(["[1, 2]"] * 501) + "]}]"
    text = json.dumps({"imagePath": "a.jpg", "imageWidth": W, "imageHeight": H, "shapes": []})
    with pytest.raises(FormatError, match=r"^a\.json: shapes\[0\]: more than 500 points"):
        import_annotations("labelme", zip_of({"a.json": text.replace('"shapes": []', f'"shapes": {shapes}')}))


def test_other_json_is_bounded_too():
    with pytest.raises(FormatError, match=r"^labels/a\.json: nested more than 32 levels deep$"):
        import_annotations("rowdetr", zip_of({"labels/a.json": "[" * 100_000}))
    label = {"x": [1, 2], "y": [3, 4], "u": [0] * (formats.MAX_JSON_VALUES + 1), "v": [0, 0]}  # the curve of a row
    document = {"img_id": "a", "width": W, "height": H, "labels": [label]}
    with pytest.raises(FormatError, match=r"^labels/a\.json: more than 400000 values"):
        import_annotations("rowdetr", zip_of({"labels/a.json": json.dumps(document)}))
    # Numbers elsewhere are not points: a file within the limits imports, whatever its other arrays hold.
    label["u"] = label["v"] = [0] * 5_000
    assert len(import_annotations("rowdetr", zip_of({"labels/a.json": json.dumps(document)}))[0].rows) == 1


def test_cvat_tags_and_texts_are_bounded():
    huge = "x" * (2 * formats.MAX_XML_TAG_BYTES)
    with pytest.raises(FormatError, match=r"^annotations\.xml:2: a tag \(or comment\) longer than 1048576 bytes$"):
        import_annotations("cvat", f"<annotations>\n<!-- {huge} -->\n</annotations>".encode())
    with pytest.raises(FormatError, match=r"^annotations\.xml:2: a tag \(or comment\) longer than"):
        import_annotations("cvat", f'<annotations>\n<image name="{huge}" width="9" height="9"/></annotations>'.encode())
    polyline = f'<polyline label="row" points="1,1;2,2"><attribute name="row_id">{huge}</attribute></polyline>'
    with pytest.raises(FormatError, match=r"^annotations\.xml:1: image 'a', polyline 0: row_id holds more than 1024"):
        import_annotations("cvat", f'<annotations><image name="a" width="9" height="9">{polyline}</image>'
                                   f"</annotations>".encode())
    # Text CVAT keeps in attributes of its own is read past, not kept.
    polyline = f'<polyline label="row" points="1,1;2,2"><attribute name="note">{huge}</attribute></polyline>'
    [image] = import_annotations("cvat", f'<annotations><image name="a" width="9" height="9">{polyline}</image>'
                                         f"</annotations>".encode())
    assert image.rows[0].points == [[1.0, 1.0], [2.0, 2.0]]


# ------------------------------------------------------------------------------------------------
# Zip bombs, measured in a fresh process

MEASURE = """
import json, sys, time
from annotations.formats import FormatError, import_annotations

def status(key):
    with open("/proc/self/status") as file:
        return next(int(line.split()[1]) for line in file if line.startswith(key + ":"))  # kB

fmt, path = sys.argv[1], sys.argv[2]
with open(path, "rb") as file:
    data = file.read()
with open("/proc/self/clear_refs", "w") as file:
    file.write("5")  # the peak resident memory (VmHWM) starts again from what is resident now
before = status("VmRSS")
start = time.perf_counter()
try:
    import_annotations(fmt, data)
    error = None
except FormatError as caught:
    error = str(caught)
seconds = time.perf_counter() - start
print(json.dumps({"error": error, "seconds": seconds, "growth_mb": (status("VmHWM") - before) / 1024}))
"""


def bomb(path: Path, member: str, head: str, unit: str, count: int, tail: str) -> Path:
    """A zip whose one member is head + unit * count + tail, written piece by piece."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive, archive.open(member, "w") as file:
        file.write(head.encode())
        block = unit.encode() * 10_000
        for _ in range(count // 10_000):
            file.write(block)
        file.write(tail.encode())
    return path


ROWDETR_HEAD = '{"img_id": "a", "width": 640, "height": 480, "labels": ['
LABELME_HEAD = '{"imagePath": "a.jpg", "imageWidth": 640, "imageHeight": 480, "shapes": ['
CVAT_HEAD = '<annotations><image name="a.jpg" width="640" height="480">'
BOMBS = {  # (format, member, head, unit, count, tail, points in the file, the error)
    "rowdetr-points": ("rowdetr", "labels/a.json", ROWDETR_HEAD + '{"x": [', "1,", 10**7, '2], "y": [3, 4]}]}',
                       10**7, r"labels/a\.json: labels\[0\]: more than 500 points, the limit is 500 per row"),
    "rowdetr-rows": ("rowdetr", "labels/a.json", ROWDETR_HEAD, '{"x":[1,2,3,4],"y":[5,6,7,8]},', 5 * 10**5,
                     '{"x": [1, 2], "y": [3, 4]}]}', 2 * 10**6,
                     r"labels/a\.json: labels: more than 200 rows, the limit is 200 per image"),
    "labelme-points": ("labelme", "a.json", LABELME_HEAD + '{"label": "row", "shape_type": "line", "points": [',
                       "[1, 2], ", 5 * 10**6, "[3, 4]]}]}", 5 * 10**6,
                       r"a\.json: shapes\[0\]: more than 500 points, the limit is 500 per row"),
    "labelme-rows": ("labelme", "a.json", LABELME_HEAD, '{"label":"r","shape_type":"line","points":[[1,2],[3,4],'
                     "[5,6],[7,8]]},", 5 * 10**5, '{"label": "r", "shape_type": "line", "points": [[1, 2], [3, 4]]}]}',
                     2 * 10**6, r"a\.json: shapes: more than 200 rows, the limit is 200 per image"),
    "cvat-points": ("cvat", "annotations.xml", CVAT_HEAD + '<polyline label="row" points="', "1,2;", 10**7,
                    '3,4"/></image></annotations>', 10**7,
                    r"annotations\.xml:1: image 'a\.jpg', polyline 0: at least \d{6,} points, "
                    r"the limit is 500 per row"),
    "cvat-rows": ("cvat", "annotations.xml", CVAT_HEAD, '<polyline label="r" points="1,2;3,4;5,6;7,8"/>', 5 * 10**5,
                  "</image></annotations>", 2 * 10**6,
                  r"annotations\.xml:1: image 'a\.jpg': more than 200 rows, the limit is 200 per image"),
}


@pytest.mark.parametrize("case", list(BOMBS))
def test_a_zip_bomb_of_millions_of_points_is_refused_at_once(case, tmp_path):
    fmt, member, head, unit, count, tail, point_count, message = BOMBS[case]
    archive = bomb(tmp_path / f"{case}.zip", member, head, unit, count, tail)
    assert archive.stat().st_size < 150_000 and point_count >= 2 * 10**6
    with zipfile.ZipFile(archive) as opened:
        assert opened.getinfo(member).file_size > 10**7  # and under the 64 MB a member may unpack to
    run = subprocess.run([sys.executable, "-c", MEASURE, fmt, str(archive)], cwd=REPO, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["error"] is not None and re.fullmatch(message, result["error"]), result
    assert result["growth_mb"] < 50, result
    assert result["seconds"] < 1.0, result


# ------------------------------------------------------------------------------------------------
# The server keeps answering while a big import and export run


def png(seed: int) -> bytes:
    pixels = np.zeros((H, W, 3), np.uint8)
    pixels[seed % H, :, :] = 255  # distinct bytes: the store keeps one copy of identical images
    return cv2.imencode(".png", pixels)[1].tobytes()


def full_rowdetr_file(filename: str, shift: float) -> str:
    """An image at the limits: the most rows, each of the most points."""
    labels = []
    for r in range(MAX_ROWS_PER_IMAGE):
        xs = [(3 * r + shift + 40 * math.sin(i / 50)) % W for i in range(MAX_POINTS_PER_ROW)]
        ys = [H * (1 - i / (MAX_POINTS_PER_ROW - 1)) for i in range(MAX_POINTS_PER_ROW)]
        labels.append({"name": "row", "x": xs, "y": ys})
    return json.dumps({"img_id": filename, "filename": filename, "width": W, "height": H, "labels": labels})


def test_the_server_answers_others_during_a_big_import_and_export(server, admin):
    project = admin.post("/api/projects", json={"name": f"big import {time.monotonic_ns()}"}).json()
    pid = project["id"]
    names = [f"full_{i}.png" for i in range(3)]  # seconds of work, even on a fast machine
    uploaded = admin.post(f"/api/projects/{pid}/images",
                          files=[("files", (name, png(i), "image/png")) for i, name in enumerate(names)])
    assert uploaded.status_code == 201, uploaded.text
    archive = zip_of({f"labels/{name}.json": full_rowdetr_file(name, i) for i, name in enumerate(names)})

    answers: dict[str, object] = {}

    def heavy_work() -> None:
        with server.client() as client:
            answers["import"] = client.post(f"/api/projects/{pid}/import", params={"format": "rowdetr"},
                                            files={"file": ("labels.zip", archive)})
            answers["export"] = client.get(f"/api/projects/{pid}/export", params={"format": "labelme"})

    worker = threading.Thread(target=heavy_work)
    latencies = []
    with server.client() as other_user:
        worker.start()
        while worker.is_alive():
            start = time.monotonic()
            assert other_user.get("/api/health").status_code == 200
            latencies.append(time.monotonic() - start)
            time.sleep(0.05)
    worker.join()
    imported, exported = answers["import"], answers["export"]
    assert imported.status_code == 200, imported.text
    assert imported.json() == {"images": 3, "rows": 3 * MAX_ROWS_PER_IMAGE}
    assert exported.status_code == 200 and len(zipfile.ZipFile(io.BytesIO(exported.content)).namelist()) == 3
    assert len(latencies) >= 5, latencies  # the health checks ran while the work did
    assert max(latencies) < 2.0, latencies
