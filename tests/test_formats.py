"""Rows from points (annotations.rows) and the export/import formats (annotations.formats)."""

from __future__ import annotations

import io
import json
import re
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest
from samples import zip_of

from annotations import formats
from annotations.formats import FORMATS, FormatError, ImageAnnotation, export_annotations, import_annotations
from annotations.rows import RowError, fit_points, fit_response, make_rows
from annotations.schemas import FitResponse, RowInput, RowSource, Status
from rowdetr.data.labels import ImageLabels, RowLabel, parse_labels, read_label_dir
from rowdetr.geometry import fit_row

W, H = 640, 480
CURLED = [[300.0, 470.0], [320.0, 200.0], [400.0, 60.0], [480.0, 200.0], [500.0, 330.5]]


def sample_images() -> list[ImageAnnotation]:
    """Awkward values: inexact floats, tiny floats, points on the border, a curl, unicode, no score, no rows."""
    field = make_rows(
        [
            RowInput(points=[[0.1 + 0.2, 480.0], [1e-7, 240.5], [640.0, 0.0]], score=0.1 + 0.2, source="model"),
            RowInput(points=CURLED, label="rangée 🌱 «courbe»", source="edited", score=1e-7),
            RowInput(points=[[10.0, 470.0], [100.0, 10.0]], label="行", id="given-id-1"),
            RowInput(points=[[1 / 3, 2 / 3], [123.456789012345678, 400.0000000000001], [200.0, 0.0], [213.0, 0.0]],
                     label='quote " & <tag>', score=0.9999999999999999),
            RowInput(points=[[-0.0, 5.0], [5.0, 5.0], [5.0, 5.0]], source="human"),  # a double click
        ],
        W,
        H,
    )
    wide = make_rows([RowInput(points=[[1919.999, 1079.5], [960.25, 0.0]], label="row", score=0.5)], 1920, 1080)
    return [
        ImageAnnotation("field 01.jpg", W, H, field, Status.submitted),
        ImageAnnotation("champ_ü.png", W, H, [], None),
        ImageAnnotation("field 01.png", 1920, 1080, wide, Status.prelabeled),  # same stem as the first
    ]




def zip_members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


# ------------------------------------------------------------------------------------------------
# fit_points / make_rows


def test_two_clicks_make_a_straight_degree_2_row():
    fit = fit_points([[10.0, 470.0], [100.0, 10.0]], W, H)
    assert fit.coeffs.shape == (2, 3)
    assert np.all(fit.coeffs[:, 0] == 0.0)  # padded leading zeros: a straight line
    assert fit.lambdas.tolist() == [0.0, 1.0]  # the camera end (larger y) is λ = 0
    np.testing.assert_allclose(fit.points_px(np.array([0.0, 0.5, 1.0])), [[10, 470], [55, 240], [100, 10]])
    assert fit.rms_px == pytest.approx(0.0, abs=1e-9)


def test_fewer_distinct_points_than_degree_plus_one_fit_the_highest_degree_they_allow():
    points = [[10.0, 400.0], [60.0, 200.0], [30.0, 20.0]]
    padded = fit_points(points, W, H, degree=4)
    exact = fit_row(np.array(points), W, H, degree=2)
    assert padded.coeffs.shape == (2, 5)
    assert np.array_equal(padded.coeffs[:, 2:], exact.coeffs)
    assert np.all(padded.coeffs[:, :2] == 0.0)
    assert np.array_equal(padded.lambdas, exact.lambdas)
    # A double click counts once: 3 points, 2 distinct, still a straight row.
    assert np.all(fit_points([[5.0, 5.0], [5.0, 5.0], [50.0, 60.0]], W, H).coeffs[:, 0] == 0.0)


@pytest.mark.parametrize(
    ("points", "degree"),
    [(CURLED, 2), (CURLED, 3), (CURLED, 4), ([[0.0, 480.0], [320.0, 240.0], [640.0, 0.0]], 2),
     ([[5, 470], [9, 300], [30, 20]], 2), (CURLED[::-1] + [[310.0, 350.0]], 3)],
)
def test_fit_points_equals_fit_row_when_there_are_enough_points(points, degree):
    ours, reference = fit_points(points, W, H, degree), fit_row(np.array(points, dtype=float), W, H, degree)
    assert np.array_equal(ours.coeffs, reference.coeffs)
    assert np.array_equal(ours.lambdas, reference.lambdas)
    assert np.array_equal(ours.order, reference.order)
    assert ours.rms_px == reference.rms_px


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([[5.0, 5.0], [5.0, 5.0]], "needs at least 2 distinct points, got 1"),
        ([[5.0, 5.0]], "needs at least 2 distinct points, got 1"),
        ([], "needs at least 2 distinct points, got 0"),
        ([[5.0, 5.0], [float("nan"), 5.0]], "point 1 is not finite: [nan, 5.0]"),
        ([[5.0, 5.0], [6.0, float("inf")]], "point 1 is not finite"),
        ([[5.0, 5.0], [10.0, 20.0], [640.0001, 3.0]], "point 2 [640.0001, 3.0] lies outside the 640x480 image"),
        ([[5.0, -0.5], [10.0, 20.0]], "point 0 [5.0, -0.5] lies outside the 640x480 image"),
        ([[5.0, 5.0, 1.0], [10.0, 20.0]], "point 0 must be [x, y]"),
        ([[5.0, True], [10.0, 20.0]], "point 0 must be two numbers"),
    ],
)
def test_fit_points_refuses_bad_points(points, message):
    with pytest.raises(RowError) as caught:
        fit_points(points, W, H)
    assert message in str(caught.value)
    assert caught.value.index is None


def test_fit_points_refuses_a_bad_degree_or_size():
    with pytest.raises(RowError, match="degree"):
        fit_points([[1.0, 1.0], [2.0, 2.0]], W, H, degree=0)
    with pytest.raises(RowError, match="width"):
        fit_points([[1.0, 1.0], [2.0, 2.0]], 0, H)


def test_fit_response_is_the_fit_in_pixels():
    fit = fit_points(CURLED, W, H)
    response = fit_response(fit)
    assert isinstance(response, FitResponse)
    assert response.u == fit.coeffs[0].tolist()
    assert response.v == fit.coeffs[1].tolist()
    assert response.lambdas == fit.lambdas.tolist()
    assert response.rms_px == fit.rms_px
    assert response.polyline == fit.resample_px().tolist()
    assert len(response.polyline) > 10


def test_make_rows_fits_keeps_and_makes_ids():
    inputs = [
        RowInput(points=[[1, 470], [3, 20]], id="keep-me", label="row", source="model", score=0.25),
        RowInput(points=CURLED, label="curl"),
        RowInput(points=[[100.5, 10.25], [110.125, 400.0]]),
    ]
    rows = make_rows(inputs, W, H)
    assert rows[0].id == "keep-me"
    assert rows[0].source is RowSource.model
    assert rows[0].score == 0.25
    assert [row.id for row in rows[1:] if not re.fullmatch(r"[0-9a-f]{12}", row.id)] == []
    assert rows[1].id != rows[2].id
    assert rows[1].label == "curl"
    assert rows[1].source is RowSource.human
    assert rows[1].score is None
    assert [row.points for row in rows] == [row.points for row in inputs]  # stored exactly as given
    fit = fit_points(CURLED, W, H)
    assert rows[1].u == fit.coeffs[0].tolist()
    assert rows[1].v == fit.coeffs[1].tolist()
    assert len(rows[0].u) == len(rows[0].v) == 3


def test_make_rows_names_the_bad_row():
    good = RowInput(points=[[1, 470], [3, 20]])
    with pytest.raises(RowError) as caught:
        make_rows([good, RowInput(points=[[5, 5], [5, 5]])], W, H)
    assert str(caught.value) == "rows[1]: needs at least 2 distinct points, got 1"
    assert caught.value.index == 1
    with pytest.raises(RowError, match=r"^rows\[0\]: point 1 \[700.0, 5.0\] lies outside"):
        make_rows([RowInput(points=[[5, 5], [700, 5]]), good], W, H)
    with pytest.raises(RowError, match=r"^rows\[2\]: duplicate id 'a' \(also rows\[0\]\)"):
        make_rows([RowInput(points=good.points, id="a"), good, RowInput(points=good.points, id="a")], W, H)
    with pytest.raises(RowError, match=r"^rows\[0\]: id must not be empty"):
        make_rows([RowInput(points=good.points, id=" ")], W, H)


# ------------------------------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize("fmt", FORMATS)
def test_export_then_import_gives_the_same_rows(fmt):
    images = sample_images()
    content, media_type, filename = export_annotations(fmt, images)
    assert media_type in ("application/zip", "application/xml", "application/json")
    assert filename
    assert import_annotations(fmt, content) == images  # points, labels, ids, source, score, u, v: all exact
    assert export_annotations(fmt, images)[0] == content  # deterministic bytes


def test_rowdetr_export_is_read_by_the_reference_reader(tmp_path):
    images = sample_images()
    members = zip_members(export_annotations("rowdetr", images)[0])
    assert list(members) == ["labels/field 01.json", "labels/champ_ü.json", "labels/field 01_2.json"]
    for (name, content), image in zip(members.items(), images, strict=True):
        labels = parse_labels(json.loads(content), name)
        assert (labels.width, labels.height) == (image.width, image.height), name
        assert len(labels.rows) == len(image.rows), name
        for label, row in zip(labels.rows, image.rows, strict=True):
            assert label.points.tolist() == row.points, name
            assert label.name == row.label, name
            assert label.score == row.score, name
            assert label.coeffs.tolist() == [row.u, row.v]
        (tmp_path / name.split("/")[1]).write_bytes(content)
    assert len(read_label_dir(tmp_path)) == 3  # img_ids are unique


def test_labelme_export_follows_labelme_rules():
    images = sample_images()
    members = zip_members(export_annotations("labelme", images)[0])
    assert list(members) == ["field 01.json", "champ_ü.json", "field 01_2.json"]
    document = json.loads(members["field 01.json"])
    assert document["imagePath"] == "field 01.jpg"
    assert document["imageData"] is None
    assert (document["imageWidth"], document["imageHeight"]) == (W, H)
    for shape, row in zip(document["shapes"], images[0].rows, strict=True):
        # What labelme/_label_file.py checks when it loads a shape.
        assert shape["shape_type"] == "linestrip"
        assert shape["label"] == row.label
        assert [p for p in shape["points"] if not (isinstance(p, list) and len(p) == 2)] == []
        assert isinstance(shape["flags"], dict)
        assert {k: v for k, v in shape["flags"].items() if not isinstance(v, bool)} == {}
        assert shape["group_id"] is None
        assert isinstance(shape["description"], str)
        assert shape["score"] == row.score


def test_cvat_export_is_cvat_for_images_1_1():
    images = sample_images()
    root = ElementTree.fromstring(export_annotations("cvat", images)[0])
    assert root.tag == "annotations"
    assert root.findtext("version") == "1.1"
    assert {label.findtext("type") for label in root.iter("label")} == {"polyline"}
    image = root.findall("image")[0]
    assert image.attrib["name"] == "field 01.jpg"
    assert (image.attrib["width"], image.attrib["height"]) == ("640", "480")
    polyline = image.findall("polyline")[0]
    assert polyline.attrib["points"] == "0.30000000000000004,480.0;1e-07,240.5;640.0,0.0"
    assert polyline.attrib["source"] == "auto"
    assert polyline.attrib["occluded"] == "0"
    assert {a.attrib["name"]: a.text for a in polyline.findall("attribute")}["score"] == "0.30000000000000004"
    assert image.findall("polyline")[2].find("attribute[@name='score']") is None  # no score: no attribute


# ------------------------------------------------------------------------------------------------
# Files written by the tools themselves

LABELME_FILE = r"""{
  "version": "5.2.1",
  "flags": {},
  "shapes": [
    {
      "label": "crop_row",
      "points": [[101.5, 479.0], [180.25, 300.0], [240.0, 120.75], [262, 3]],
      "group_id": null,
      "description": "",
      "shape_type": "linestrip",
      "flags": {}
    },
    {
      "label": "crop_row",
      "points": [[400.0, 470.0], [420.0, 100.0]],
      "group_id": 2,
      "description": null,
      "shape_type": "line",
      "flags": {"occluded": false},
      "mask": null
    }
  ],
  "imagePath": "..\\images\\field_0001.jpg",
  "imageData": null,
  "imageHeight": 480,
  "imageWidth": 640
}
"""

CVAT_FILE = """<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta>
    <task>
      <id>7</id>
      <name>maize rows</name>
      <size>2</size>
      <mode>annotation</mode>
      <overlap>0</overlap>
      <created>2025-05-02 09:14:11.520512+00:00</created>
      <labels>
        <label>
          <name>row</name>
          <color>#fa3253</color>
          <type>polyline</type>
          <attributes>
            <attribute>
              <name>weedy</name>
              <mutable>False</mutable>
              <input_type>checkbox</input_type>
              <default_value>false</default_value>
              <values>false</values>
            </attribute>
          </attributes>
        </label>
      </labels>
    </task>
    <dumped>2025-05-03 11:02:40.187004+00:00</dumped>
  </meta>
  <image id="0" name="plot_a/IMG_0001.JPG" width="1280" height="720">
    <polyline label="row" source="manual" occluded="0" points="601.45,719.00;630.20,410.87;655.00,80.10" z_order="0">
      <attribute name="weedy">false</attribute>
    </polyline>
    <polyline label="row" source="auto" occluded="1" points="900.00,700.00;1000.50,100.25" z_order="1" group_id="1">
    </polyline>
  </image>
  <image id="1" name="plot_a/IMG_0002.JPG" width="1280" height="720">
  </image>
</annotations>
"""


def test_import_a_labelme_file_written_by_labelme():
    [image] = import_annotations("labelme", zip_of({"ann/field_0001.json": LABELME_FILE, "ann/": ""}))
    assert image.filename == "field_0001.jpg"
    assert (image.width, image.height) == (640, 480)
    assert image.status is None
    assert [row.points for row in image.rows] == [[[101.5, 479.0], [180.25, 300.0], [240.0, 120.75], [262, 3]],
                                                  [[400.0, 470.0], [420.0, 100.0]]]
    assert [row.label for row in image.rows] == ["crop_row", "crop_row"]
    assert [row for row in image.rows if not (row.source is RowSource.human and row.score is None)] == []
    assert [row.id for row in image.rows if not re.fullmatch(r"[0-9a-f]{12}", row.id)] == []
    assert image.rows[0].u == fit_points(image.rows[0].points, W, H).coeffs[0].tolist()


def test_import_a_cvat_file_written_by_cvat():
    images = import_annotations("cvat", CVAT_FILE.encode())
    assert [(i.filename, i.width, i.height, len(i.rows)) for i in images] == [
        ("plot_a/IMG_0001.JPG", 1280, 720, 2), ("plot_a/IMG_0002.JPG", 1280, 720, 0)]
    first, second = images[0].rows
    assert first.points == [[601.45, 719.0], [630.2, 410.87], [655.0, 80.1]]
    assert second.points == [[900.0, 700.0], [1000.5, 100.25]]
    assert second.u[0] == 0.0
    assert [row for row in images[0].rows
            if not (row.source is RowSource.human and row.score is None and len(row.id) == 12)] == []
    # CVAT exports a zip holding annotations.xml (and the images, when asked): the same rows come out.
    zipped = import_annotations("cvat", zip_of({"annotations.xml": CVAT_FILE, "images/IMG_0001.JPG": b"\xff\xd8"}))
    assert [[row.points for row in i.rows] for i in zipped] == [[first.points, second.points], []]


def test_import_a_reference_label_file():
    """Files of the reference code (and RowDetr's own predictions) carry no id, source or filename."""
    labels = ImageLabels("0001", W, H, [
        RowLabel(points=np.array([[10.0, 470.0], [60.5, 250.25], [90.0, 15.0]]), score=0.875,
                 coeffs=np.zeros((2, 3))),
        RowLabel(points=np.array([[300.0, 470.0], [310.0, 12.0]]), name="row"),
    ])
    [image] = import_annotations("rowdetr", zip_of({"labels/0001.json": json.dumps(labels.to_json())}))
    assert image.filename == "0001"
    assert (image.width, image.height) == (W, H)
    assert image.status is None
    assert image.rows[0].points == [[10.0, 470.0], [60.5, 250.25], [90.0, 15.0]]
    assert image.rows[0].score == 0.875
    assert image.rows[0].u == fit_points(image.rows[0].points, W, H).coeffs[0].tolist()  # refitted, not the file's
    assert [row for row in image.rows if not (row.source is RowSource.human and len(row.id) == 12)] == []


def test_fit_points_takes_numpy_numbers():
    points = np.array(CURLED, dtype=np.float32)
    assert np.array_equal(fit_points(list(points), W, H).coeffs, fit_row(points.astype(np.float64), W, H).coeffs)


# ------------------------------------------------------------------------------------------------
# Bad uploads: every one is a FormatError naming the file (and the row)


def rowdetr_file(**changes) -> str:
    document = {"img_id": "img3", "width": W, "height": H, "labels": [{"name": "row", "x": [1, 2], "y": [470, 20]}]}
    document.update(changes)
    return json.dumps(document)


LABELME_GOOD = json.loads(LABELME_FILE)


def labelme_file(shapes=None, **changes) -> str:
    document = dict(LABELME_GOOD, **changes)
    if shapes is not None:
        document["shapes"] = shapes
    return json.dumps({k: v for k, v in document.items() if v != "DROP"})


@pytest.mark.parametrize(
    ("fmt", "data", "message"),
    [
        ("rowdetr", b"not a zip", "not a zip archive"),
        ("rowdetr", zip_of({"readme.txt": "x"}), "the archive holds no .json file"),
        ("rowdetr", zip_of({"labels/img3.json": '{\n "img_id": "img3",\n "width": 640\n "height": 4}'}),
         "labels/img3.json:4: invalid JSON: Expecting ',' delimiter"),
        ("rowdetr", zip_of({"labels/img3.json": b'{"img_id": "\xff"}'}), "labels/img3.json: not UTF-8 text"),
        ("rowdetr", zip_of({"labels/img3.json": '{"img_id": NaN}'}), "labels/img3.json: NaN is not a number"),
        ("rowdetr", zip_of({"labels/img3.json": json.dumps({"img_id": "a", "height": 4, "labels": []})}),
         "labels/img3.json: missing key 'width'"),
        ("rowdetr", zip_of({"labels/img3.json": rowdetr_file(width=10**6)}), "labels/img3.json: 'width' must be"),
        ("rowdetr", zip_of({"labels/img3.json": rowdetr_file(labels=[{"x": [5, 5], "y": [5, 5]}])}),
         "labels/img3.json: labels[0]: needs at least 2 distinct points, got 1"),
        ("rowdetr", zip_of({"labels/img3.json": rowdetr_file(labels=[{"x": [1, 2], "y": [3, 4]},
                                                                     {"x": [5, 700], "y": [5, 6]}])}),
         "labels/img3.json: labels[1]: point 1 [700.0, 6.0] lies outside the 640x480 image"),
        ("rowdetr", zip_of({"labels/img3.json": rowdetr_file(labels=[{"x": [1, 2], "y": [3, 4], "score": 3}])}),
         "labels/img3.json: labels[0]: score: Input should be less than or equal to 1"),
        ("rowdetr", zip_of({"labels/img3.json": rowdetr_file(labels=[{"x": [1, 2], "y": [3, 4], "source": "me"}])}),
         "labels/img3.json: labels[0].source 'me' is not one of model, human, edited"),
        ("rowdetr", zip_of({"a.json": rowdetr_file(filename="x.jpg"), "b.json": rowdetr_file(filename="x.jpg")}),
         "b.json: image 'x.jpg' is also annotated in a.json"),
        ("rowdetr", zip_of({"../evil.json": rowdetr_file()}), "../evil.json: unsafe path"),
        ("labelme", zip_of({"f.json": labelme_file(imageWidth="DROP")}), "f.json: missing 'imageWidth'"),
        ("labelme", zip_of({"f.json": "[1, 2]"}), "f.json: the top level must be a JSON object"),
        ("labelme", zip_of({"f.json": labelme_file(shapes=[{"label": "row", "points": [[1, 2], [3, 4], [5, 6]],
                                                            "shape_type": "polygon"}])}),
         "f.json: shapes[0]: shape_type 'polygon' is not a row"),
        ("labelme", zip_of({"f.json": labelme_file(shapes=[LABELME_GOOD["shapes"][0],
                                                           {"label": "row", "points": [[9, 9], [9, 9]],
                                                            "shape_type": "linestrip"}])}),
         "f.json: shapes[1]: needs at least 2 distinct points, got 1"),
        ("labelme", zip_of({"f.json": labelme_file(shapes=[{"label": "row", "points": [[1, "2"], [3, 4]],
                                                            "shape_type": "line"}])}),
         "f.json: shapes[0]: point 0 must be [x, y] numbers"),
        ("labelme", zip_of({"f.json": labelme_file(shapes=[{"label": "", "points": [[1, 2], [3, 4]],
                                                            "shape_type": "line"}])}),
         "f.json: shapes[0]: label: String should have at least 1 character"),
        ("labelme", zip_of({"f.json": labelme_file(imagePath="")}), "f.json: 'imagePath' must name the image"),
        ("cvat", b"<annotations>\n<image name='a' width='9' height='9'>\n</annotations>",
         "annotations.xml:3: invalid XML: mismatched tag"),
        ("cvat", b"not xml", "annotations.xml:1: invalid XML: syntax error"),
        ("cvat", b'<?xml version="1.0"?>\n<!DOCTYPE lolz [<!ENTITY lol "lol">]>\n<annotations>&lol;</annotations>',
         "annotations.xml:2: DOCTYPE declarations are not allowed"),
        ("cvat", b"<root/>", "annotations.xml:1: the root element is <root>"),
        ("cvat", b'<annotations>\n  <track id="0" label="row"></track>\n</annotations>',
         "annotations.xml:2: <track> is CVAT for video"),
        ("cvat", b'<annotations><image name="a" width="9" height="9">\n<box label="r" xtl="1"/></image></annotations>',
         "annotations.xml:2: <box> is a shape we cannot import"),
        ("cvat", b'<annotations><image name="a" width="9" height="0"></image></annotations>',
         "annotations.xml:1: image 'a': height must be an integer"),
        ("cvat", b'<annotations><image name="a" width="9" height="9">\n\n<polyline label="r" points="1,1;2"/>'
                 b"</image></annotations>",
         "annotations.xml:3: image 'a', polyline 0: point 1 '2' is not 'x,y'"),
        ("cvat", b'<annotations><image name="a" width="9" height="9">\n<polyline label="r" points="1,1;2,2"/>\n'
                 b'<polyline label="r" points="1,1;20,2"/></image></annotations>',
         "annotations.xml:3: image 'a', polyline 1: point 1 [20.0, 2.0] lies outside the 9x9 image"),
        ("cvat", b'<annotations><image name="a" width="9" height="9">\n<polyline label="r" points="1,1;nan,2"/>'
                 b"</image></annotations>",
         "annotations.xml:2: image 'a', polyline 0: point 1: 'nan' is not a finite number"),
        ("cvat", zip_of({"a.xml": CVAT_FILE, "b.xml": CVAT_FILE}), "expected one annotations.xml in the archive"),
        ("cvat", zip_of({"task/annotations.xml": CVAT_FILE.replace('occluded="1"', "occluded=1")}),
         "task/annotations.xml:35: invalid XML: not well-formed"),
    ],
)
def test_bad_uploads_name_the_file(fmt, data, message):
    with pytest.raises(FormatError) as caught:
        import_annotations(fmt, data)
    assert str(caught.value).startswith(message), str(caught.value)


def test_bad_rowdetr_file_in_a_real_export_names_its_member():
    members = zip_members(export_annotations("rowdetr", sample_images())[0])
    members["labels/champ_ü.json"] = members["labels/champ_ü.json"].replace(b'"width": 640', b'"width": 640,,')
    with pytest.raises(FormatError) as caught:
        import_annotations("rowdetr", zip_of(members))
    assert caught.value.file == "labels/champ_ü.json"
    assert caught.value.line == 3  # "width" is on line 3


def test_archive_limits(monkeypatch):
    files = {f"{i}.json": rowdetr_file(filename=f"{i}.jpg") for i in range(5)}
    assert len(import_annotations("rowdetr", zip_of(files))) == 5
    with monkeypatch.context() as patch:
        patch.setattr(formats, "MAX_ARCHIVE_MEMBERS", 4)
        with pytest.raises(FormatError, match="5 entries in the archive, the limit is 4"):
            import_annotations("rowdetr", zip_of(files))
    with monkeypatch.context() as patch:
        patch.setattr(formats, "MAX_MEMBER_BYTES", 50)
        with pytest.raises(FormatError, match=r"^0\.json: \d+ bytes uncompressed, the limit is 50"):
            import_annotations("rowdetr", zip_of(files))
    with monkeypatch.context() as patch:
        patch.setattr(formats, "MAX_TOTAL_BYTES", 3 * len(files["0.json"]))
        with pytest.raises(FormatError, match=r"^3\.json: the archive unpacks to more than"):
            import_annotations("rowdetr", zip_of(files))
    # Folders, macOS resource forks and other files are skipped.
    extra = dict(files, **{"__MACOSX/._0.json": "junk", "sub/": "", "img.jpg": b"\xff", ".hidden.json": "{"})
    assert len(import_annotations("rowdetr", zip_of(extra))) == 5


@pytest.mark.parametrize("fmt", FORMATS)
def test_an_import_is_limited_in_points_for_all_its_images_together(fmt, monkeypatch):
    """Each image within its own limits can still add up to millions of points: the import is refused first."""
    [row] = make_rows([RowInput(points=[[1, 2], [3, 4], [5, 6]])], W, H)
    images = [ImageAnnotation(f"{i}.jpg", W, H, [row]) for i in range(4)]
    exported = export_annotations(fmt, images)[0]
    monkeypatch.setattr(formats, "MAX_IMPORT_POINTS", 4 * 3)
    assert len(import_annotations(fmt, exported)) == 4  # at the limit
    monkeypatch.setattr(formats, "MAX_IMPORT_POINTS", 4 * 3 - 1)
    with pytest.raises(FormatError, match="more than 11 points in one import"):
        import_annotations(fmt, exported)


def test_unknown_format():
    with pytest.raises(ValueError, match="unknown format 'coco'"):
        export_annotations("coco", [])
    with pytest.raises(ValueError, match="unknown format"):
        import_annotations("coco", b"")


def test_export_refuses_a_label_xml_cannot_hold():
    """Saves and imports refuse such labels (tests/test_text_safety.py); one stored before then still cannot
    make an unreadable file."""
    [row] = make_rows([RowInput(points=[[1, 2], [3, 4]])], W, H)
    stored = [ImageAnnotation("a.jpg", W, H, [row.model_copy(update={"label": "bell\x07"})])]
    with pytest.raises(ValueError, match="control character"):
        export_annotations("cvat", stored)
    with pytest.raises(FormatError, match=r"^a\.json: shapes\[0\]: label: contains control character U\+0007$"):
        import_annotations("labelme", export_annotations("labelme", stored)[0])
