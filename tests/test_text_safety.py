"""Text that would break an export is refused where it is saved; text at the edge of what is allowed survives
every export format and comes back the same.

Names (row labels and ids, project names, image file names) may hold any character but controls, lone
surrogates and U+FFFE/U+FFFF; free text (comments, project descriptions) also keeps tab, newline and
carriage return, which every format can carry.
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from urllib.parse import unquote
from xml.etree import ElementTree

import cv2
import httpx
import numpy as np
import pytest
from samples import zip_of

from annotations.formats import FormatError, import_annotations

W, H = 640, 480
ROW = {"points": [[10.0, 470.0], [60.0, 240.0], [90.0, 10.0]]}


def png(seed: int) -> bytes:
    pixels = np.zeros((H, W, 3), np.uint8)
    pixels[seed % H, :, :] = 255  # distinct bytes: the store keeps one copy of identical images
    return cv2.imencode(".png", pixels)[1].tobytes()


def send_json(client: httpx.Client, method: str, url: str, body: object) -> httpx.Response:
    """JSON with every non-ASCII character escaped, so that a lone surrogate can be sent."""
    return client.request(method, url, content=json.dumps(body), headers={"Content-Type": "application/json"})


def upload(client: httpx.Client, pid: int, filename: str, data: bytes) -> httpx.Response:
    """An image upload whose file name reaches the server byte for byte (httpx would escape controls in it)."""
    boundary = "rowdetr-text-safety"
    body = (f'--{boundary}\r\nContent-Disposition: form-data; name="files"; filename="{filename}"\r\n'
            f"Content-Type: image/png\r\n\r\n").encode() + data + f"\r\n--{boundary}--\r\n".encode()
    return client.post(f"/api/projects/{pid}/images", content=body,
                       headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})


def new_project(admin: httpx.Client, name: str = "", description: str = "") -> int:
    response = admin.post("/api/projects", json={"name": name or f"text {time.monotonic_ns()}",
                                                 "description": description})
    assert response.status_code == 201, response.text
    return response.json()["id"]




# ------------------------------------------------------------------------------------------------
# Refused where it is saved


def test_projects_refuse_control_characters_in_their_name_and_description(admin):
    name = f"Feld {time.monotonic_ns()}"
    for body, detail in [({"name": name + "\x00"}, "name: contains control character U+0000"),
                         ({"name": name + "\nSüd"}, "name: contains control character U+000A"),
                         ({"name": name + "\x85"}, "name: contains control character U+0085"),
                         ({"name": name, "description": "red \x1b[31m"}, "description: contains control character "
                                                                         "U+001B"),
                         ({"name": name, "description": "\ud83c"}, "description: Input should be a valid string, "
                                                                  "unable to parse raw data as a unicode string")]:
        response = send_json(admin, "POST", "/api/projects", body)
        assert (response.status_code, response.json()["detail"]) == (422, detail)
    assert not [p for p in admin.get("/api/projects").json() if p["name"].startswith(name)]  # nothing stored
    # Free text keeps its lines and tabs.
    pid = new_project(admin, name, "first line\n\tsecond line\r\n")
    assert admin.get(f"/api/projects/{pid}").json()["description"] == "first line\n\tsecond line\r\n"


def test_uploads_refuse_control_characters_in_file_names(admin):
    pid = new_project(admin)
    for filename, code in [("field\x01.png", "0001"), ("field\x1f.png", "001F"), ("\x7ffield.png", "007F"),
                           ("field\x85.png", "0085")]:
        response = upload(admin, pid, filename, png(1))
        assert response.status_code == 422, response.text
        assert response.json()["detail"] == f"files[0]: file name contains control character U+{code}"
    assert admin.get(f"/api/projects/{pid}/images").json()["total"] == 0
    response = upload(admin, pid, "field «1» & <2> 🌱.png", png(1))
    assert response.status_code == 201, response.text
    assert response.json()[0]["filename"] == "field «1» & <2> 🌱.png"


def test_saves_and_imports_refuse_control_characters_in_rows_and_comments(admin):
    pid = new_project(admin)
    [image] = upload(admin, pid, "field.png", png(2)).json()
    url = f"/api/images/{image['id']}/annotation"
    cases = [
        ([ROW, ROW, dict(ROW, label="a\x00b")], None, "rows[2].label: contains control character U+0000"),
        ([dict(ROW, label="tab\there")], None, "rows[0].label: contains control character U+0009"),
        ([dict(ROW, label="\ufffe")], None, "rows[0].label: contains noncharacter U+FFFE"),
        ([dict(ROW, id="x\x1f")], None, "rows[0].id: contains control character U+001F"),
        ([ROW], "bell\x07", "comment: contains control character U+0007"),
        ([ROW], "half an emoji \ud83c", "comment: Input should be a valid string, unable to parse raw data as a "
                                         "unicode string"),
    ]
    for rows, comment, detail in cases:
        response = send_json(admin, "PUT", url, {"base_version": 0, "rows": rows, "comment": comment})
        assert (response.status_code, response.json()["detail"]) == (422, detail)
    assert admin.get(url).json()["version"] == 0  # nothing stored

    document = {"img_id": "field", "filename": "field.png", "width": W, "height": H,
                "labels": [{"name": "row", "x": [10, 90], "y": [470, 10]}, {"name": "bad\u0007", "x": [5, 9],
                                                                              "y": [470, 10]}]}
    response = admin.post(f"/api/projects/{pid}/import", params={"format": "rowdetr"},
                          files={"file": ("labels.zip", zip_of({"labels/field.json": json.dumps(document)}))})
    assert response.status_code == 422
    assert response.json()["detail"] == "file: labels/field.json: labels[1]: label: contains control character U+0007"
    assert admin.get(url).json()["version"] == 0

    response = send_json(admin, "PUT", url, {"base_version": 0, "rows": [ROW], "comment": "two\nlines\tand a tab"})
    assert response.status_code == 200, response.text
    assert response.json()["comment"] == "two\nlines\tand a tab"


def labelme(label: str) -> str:
    return json.dumps({"imagePath": "a.jpg", "imageWidth": W, "imageHeight": H,
                       "shapes": [{"label": label, "shape_type": "line", "points": ROW["points"]}]})


def cvat(label: str, row_id: str = "") -> bytes:
    attribute = f'<attribute name="row_id">{row_id}</attribute>' if row_id else ""
    return (f'<annotations>\n<image name="a.jpg" width="{W}" height="{H}">\n<polyline label="{label}" '
            f'points="10,470;90,10">{attribute}</polyline></image></annotations>').encode()


@pytest.mark.parametrize(("fmt", "data", "message"), [
    ("rowdetr", zip_of({"labels/a.json": json.dumps({"img_id": "a", "width": W, "height": H, "labels": [
        {"name": "row", "x": [1, 2], "y": [3, 4], "id": "\u0000"}]})}),
     "labels/a.json: labels[0]: id: contains control character U+0000"),
    ("labelme", zip_of({"a.json": labelme("\u001b[1m")}),
     "a.json: shapes[0]: label: contains control character U+001B"),
    ("labelme", zip_of({"a.json": labelme("\ud800")}),
     "a.json: shapes[0]: label: Input should be a valid string, unable to parse raw data as a unicode string"),
    ("cvat", cvat("a&#9;b"), "annotations.xml:3: image 'a.jpg', polyline 0: label: contains control character U+0009"),
    ("cvat", cvat("c1 \u0085"), "annotations.xml:3: image 'a.jpg', polyline 0: label: contains control character "
                                "U+0085"),
    ("cvat", cvat("row", "id&#10;2"), "annotations.xml:3: image 'a.jpg', polyline 0: id: contains control character "
                                      "U+000A"),
])
def test_every_import_format_refuses_such_labels_and_ids(fmt, data, message):
    with pytest.raises(FormatError) as caught:
        import_annotations(fmt, data)
    assert str(caught.value) == message


# ------------------------------------------------------------------------------------------------
# Text at the edge of what is allowed, through every export


EDGE_LABELS = ['rangée 🌱 «courbe»', 'quote " & <tag> \'apos\'', "]]> &amp; \\back\\slash", "行 ; , [x]", " spaced "]
EDGE_FILES = ["champ «été» & <1> 🌱.png", "rangée 'b' ; [x].png"]


def test_text_at_the_edge_survives_every_export(admin):
    name = f'Feld "Süd" <Nord> & 🌱 \'{time.monotonic_ns()}\''
    pid = new_project(admin, name, "line 1\n\tline 2 & <b>\r\n\"quoted\" 🌱")
    images = [upload(admin, pid, filename, png(10 + i)).json()[0] for i, filename in enumerate(EDGE_FILES)]
    assert [image["filename"] for image in images] == EDGE_FILES
    saved = {}
    for n, image in enumerate(images):
        rows = [dict(ROW, label=label, id=f'id "{n}.{i}" & <{label[:3]}>') for i, label in enumerate(EDGE_LABELS)]
        response = admin.put(f"/api/images/{image['id']}/annotation",
                             json={"base_version": 0, "rows": rows, "status": "submitted",
                                   "comment": "tab\there & <b>\n\"quoted\" 🌱"})
        assert response.status_code == 200, response.text
        saved[image["filename"]] = response.json()["rows"]

    keys = ("id", "label", "points", "u", "v", "source", "score")
    for fmt in ("rowdetr", "labelme", "cvat"):
        exported = admin.get(f"/api/projects/{pid}/export", params={"format": fmt})
        assert exported.status_code == 200, exported.text
        disposition = exported.headers["content-disposition"]
        assert unquote(disposition.split("filename*=UTF-8''")[1]).startswith(f"{name}-")
        if fmt == "cvat":
            root = ElementTree.fromstring(exported.content)
            assert [image.get("name") for image in root.iter("image")] == EDGE_FILES
            assert [p.get("label") for p in root.iter("polyline")] == EDGE_LABELS * 2
        else:
            with zipfile.ZipFile(io.BytesIO(exported.content)) as archive:
                documents = [json.loads(archive.read(member)) for member in archive.namelist()]
            labels = [s["label"] for d in documents for s in d["shapes"]] if fmt == "labelme" else \
                [label["name"] for d in documents for label in d["labels"]]
            assert labels == EDGE_LABELS * 2

        copy = new_project(admin, f"{name} {fmt}")
        for i, filename in enumerate(EDGE_FILES):
            assert upload(admin, copy, filename, png(10 + i)).status_code == 201
        imported = admin.post(f"/api/projects/{copy}/import", params={"format": fmt},
                              files={"file": ("export", exported.content)})
        assert imported.status_code == 200, imported.text
        for image in admin.get(f"/api/projects/{copy}/images").json()["items"]:
            back = admin.get(f"/api/images/{image['id']}/annotation").json()["rows"]
            assert [{k: r[k] for k in keys} for r in back] == [{k: r[k] for k in keys}
                                                               for r in saved[image["filename"]]], fmt
