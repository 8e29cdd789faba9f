"""Export and import a project's annotations: the RowDetr reference format, LabelMe and CVAT for images 1.1.

Each format carries what the others' tools understand plus our extras (row id, source, score, image status)
in places those tools tolerate, so that export then import gives back the same rows, bit for bit:

- rowdetr: a zip of reference per-image JSON files (`labels/<stem>.json`, read by
  `rowdetr.data.labels.parse_labels`), each label extended with "id" and "source", the file with "filename"
  and "status".
- labelme: a zip of LabelMe JSON files (`<stem>.json`, beside the images when unzipped), one "linestrip" per
  row. LabelMe checks `flags` (str -> bool), `group_id` (int) and `description` (free text the user edits), so
  none of them can hold a row id; it keeps unknown shape and file keys as-is (`other_data`), so the score goes
  in the shape's "score" (where X-AnyLabeling puts it too) and id/source in a "rowdetr" object.
- cvat: one "CVAT for images 1.1" XML file, a <polyline> per row; score, id and our source are <attribute>
  children (declared in <meta> so CVAT can map them), the image status an attribute of <image>.

Floats are written with repr (JSON does too), never rounded. Imports fit every row again with
`annotations.rows.make_rows` (the fit is deterministic, so u and v come out identical). Files written by
LabelMe or CVAT themselves import too: their rows get new ids and source "human".

Every problem in an upload is a FormatError naming the file inside the archive, the line for syntax errors
(and for CVAT, the line of the element) and the row, so a user finds the bad file among thousands at once.
"""

from __future__ import annotations

import io
import json
import math
import re
import zipfile
import zlib
from dataclasses import dataclass
from enum import StrEnum
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any, TypeVar
from xml.etree import ElementTree
from xml.parsers import expat

from pydantic import ValidationError

from annotations.rows import RowError, make_rows
from annotations.schemas import Row, RowInput, RowSource, Status
from rowdetr.data.labels import LabelFileError, parse_labels

FORMATS = ("rowdetr", "labelme", "cvat")

E = TypeVar("E", bound=StrEnum)

# Limits on an upload: they bound what an import decompresses and parses, whatever the archive claims.
MAX_ARCHIVE_MEMBERS = 100_000
MAX_MEMBER_BYTES = 64 * 1024 * 1024  # one JSON or XML file
MAX_TOTAL_BYTES = 512 * 1024 * 1024  # every file read from one archive
MAX_IMAGE_SIDE = 65535

LABELME_VERSION = "5.4.1"  # the LabelMe file layout we write (imageData null, shapes with flags/description/mask)
CVAT_ID_ATTRIBUTE = "row_id"
CVAT_SOURCE_ATTRIBUTE = "row_source"
CVAT_SCORE_ATTRIBUTE = "score"
CVAT_STATUS_ATTRIBUTE = "rowdetr_status"  # on <image>
CVAT_SHAPES = ("box", "polygon", "points", "cuboid", "ellipse", "mask", "skeleton", "tag")

# Characters XML 1.0 cannot hold at all (not even escaped): a label with one would make an unreadable file.
_XML_ILLEGAL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")
_UNSAFE_NAME_CHARS = re.compile(r'[\x00-\x1f\x7f/\\:*?"<>|]')


@dataclass
class ImageAnnotation:
    """One image's current rows, as exported or as read from a file (rows already fitted)."""

    filename: str
    width: int
    height: int
    rows: list[Row]
    status: Status | None = None


class FormatError(ValueError):
    """An uploaded file that cannot be imported. `file` is the name inside the archive (None: the archive)."""

    def __init__(self, file: str | None, reason: str, line: int | None = None):
        self.file = file
        self.reason = reason
        self.line = line
        where = file if line is None or file is None else f"{file}:{line}"
        super().__init__(f"{where}: {reason}" if where is not None else reason)


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")


# ------------------------------------------------------------------------------------------------
# Export


def export_annotations(fmt: str, images: list[ImageAnnotation]) -> tuple[bytes, str, str]:
    """(content, media type, suggested file name) of `images` in format `fmt`."""
    _check_format(fmt)
    if fmt == "rowdetr":
        members = _member_names(images, "labels/")
        files = [(name, _json_bytes(_rowdetr_document(image, PurePosixPath(name).stem)))
                 for name, image in zip(members, images, strict=True)]
        return _zip(files), "application/zip", "rowdetr-labels.zip"
    if fmt == "labelme":
        members = _member_names(images, "")
        files = [(name, _json_bytes(_labelme_document(image))) for name, image in zip(members, images, strict=True)]
        return _zip(files), "application/zip", "labelme.zip"
    return _cvat_xml(images), "application/xml", "annotations.xml"


def _safe_stem(filename: str) -> str:
    """The image's name without folders and extension, usable as a file name on any system."""
    stem = PurePosixPath(PureWindowsPath(filename).name).stem if filename else ""
    stem = _UNSAFE_NAME_CHARS.sub("_", stem).strip()
    return stem or "image"


def _member_names(images: list[ImageAnnotation], folder: str) -> list[str]:
    """One `<stem>.json` per image; images whose stems clash (a.jpg, a.png) get `a_2.json` and so on."""
    taken: set[str] = set()
    names = []
    for image in images:
        stem = _safe_stem(image.filename)
        candidate, n = stem, 1
        while candidate.casefold() in taken:  # case-insensitive: the archive may be unzipped on Windows/macOS
            n += 1
            candidate = f"{stem}_{n}"
        taken.add(candidate.casefold())
        names.append(f"{folder}{candidate}.json")
    return names


def _json_bytes(document: dict) -> bytes:
    return json.dumps(document, ensure_ascii=False, indent=1, allow_nan=False).encode("utf-8")


def _zip(files: list[tuple[str, bytes]]) -> bytes:
    """A deflated zip with a fixed timestamp, so the same annotations always give the same bytes."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, content in files:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, content)
    return buffer.getvalue()


def _rowdetr_document(image: ImageAnnotation, img_id: str) -> dict:
    labels = []
    for row in image.rows:
        entry: dict[str, Any] = {"name": row.label, "x": [p[0] for p in row.points], "y": [p[1] for p in row.points]}
        if row.score is not None:
            entry["score"] = row.score
        entry.update(u=list(row.u), v=list(row.v), source=row.source.value, id=row.id)
        labels.append(entry)
    document: dict[str, Any] = {"img_id": img_id, "width": image.width, "height": image.height, "labels": labels,
                                "filename": image.filename}
    if image.status is not None:
        document["status"] = image.status.value
    return document


def _labelme_document(image: ImageAnnotation) -> dict:
    shapes = [
        {
            "label": row.label,
            "points": [list(p) for p in row.points],
            "group_id": None,
            "description": "",
            "shape_type": "linestrip",
            "flags": {},
            "mask": None,
            "score": row.score,
            "rowdetr": {"id": row.id, "source": row.source.value},
        }
        for row in image.rows
    ]
    document: dict[str, Any] = {
        "version": LABELME_VERSION,
        "flags": {},
        "shapes": shapes,
        "imagePath": image.filename,
        "imageData": None,
        "imageHeight": image.height,
        "imageWidth": image.width,
    }
    if image.status is not None:
        document["rowdetr"] = {"status": image.status.value}
    return document


def _xml_text(value: str, what: str) -> str:
    if _XML_ILLEGAL.search(value):
        raise ValueError(f"{what} {value!r} holds a control character that an XML file cannot carry")
    return value


def _cvat_xml(images: list[ImageAnnotation]) -> bytes:
    root = ElementTree.Element("annotations")
    ElementTree.SubElement(root, "version").text = "1.1"
    task = ElementTree.SubElement(ElementTree.SubElement(root, "meta"), "task")
    ElementTree.SubElement(task, "name").text = "RowDetr export"
    ElementTree.SubElement(task, "size").text = str(len(images))
    ElementTree.SubElement(task, "mode").text = "annotation"
    labels = ElementTree.SubElement(task, "labels")
    for name in dict.fromkeys(row.label for image in images for row in image.rows):
        label = ElementTree.SubElement(labels, "label")
        ElementTree.SubElement(label, "name").text = _xml_text(name, "label")
        ElementTree.SubElement(label, "type").text = "polyline"
        attributes = ElementTree.SubElement(label, "attributes")
        for attribute_name in (CVAT_SCORE_ATTRIBUTE, CVAT_ID_ATTRIBUTE, CVAT_SOURCE_ATTRIBUTE):
            attribute = ElementTree.SubElement(attributes, "attribute")
            for key, text in (("name", attribute_name), ("mutable", "False"), ("input_type", "text"),
                              ("default_value", ""), ("values", "")):
                ElementTree.SubElement(attribute, key).text = text
    for index, image in enumerate(images):
        attrib = {"id": str(index), "name": _xml_text(image.filename, "file name"),
                  "width": str(image.width), "height": str(image.height)}
        if image.status is not None:
            attrib[CVAT_STATUS_ATTRIBUTE] = image.status.value
        element = ElementTree.SubElement(root, "image", attrib)
        for row in image.rows:
            polyline = ElementTree.SubElement(element, "polyline", {
                "label": _xml_text(row.label, "label"),
                "source": "auto" if row.source is RowSource.model else "manual",
                "occluded": "0",
                "points": ";".join(f"{x!r},{y!r}" for x, y in row.points),
                "z_order": "0",
            })
            values = [] if row.score is None else [(CVAT_SCORE_ATTRIBUTE, repr(row.score))]
            values += [(CVAT_ID_ATTRIBUTE, _xml_text(row.id, "row id")), (CVAT_SOURCE_ATTRIBUTE, row.source.value)]
            for name, value in values:
                ElementTree.SubElement(polyline, "attribute", {"name": name}).text = value
    ElementTree.indent(root, space="  ")
    return ElementTree.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


# ------------------------------------------------------------------------------------------------
# Import


def import_annotations(fmt: str, data: bytes) -> list[ImageAnnotation]:
    """Every image's rows in an uploaded export, fitted; raises FormatError naming the bad file and row."""
    _check_format(fmt)
    if fmt == "rowdetr":
        return _unique_images([(name, _import_rowdetr(name, content)) for name, content in _read_zip(data, ".json")])
    if fmt == "labelme":
        return _unique_images([(name, _import_labelme(name, content)) for name, content in _read_zip(data, ".json")])
    name, content = _cvat_file(data)
    return _unique_images([(name, image) for image in _import_cvat(name, content)])


def _unique_images(found: list[tuple[str, ImageAnnotation]]) -> list[ImageAnnotation]:
    """Two files for one image would leave it to chance which one wins: refuse them."""
    seen: dict[str, str] = {}
    for name, image in found:
        if image.filename in seen:
            raise FormatError(name, f"image {image.filename!r} is also annotated in {seen[image.filename]}")
        seen[image.filename] = name
    return [image for _, image in found]


# --- archives


def _is_zip(data: bytes) -> bool:
    return data[:4] in (b"PK\x03\x04", b"PK\x05\x06")  # a local file header, or the end record of an empty zip


def _safe_member(info: zipfile.ZipInfo) -> bool:
    """False for entries to skip (folders, macOS resource forks, hidden files); FormatError for unsafe paths."""
    name = info.filename
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or ".." in parts:
        raise FormatError(name, "unsafe path in the archive (absolute, or leading out of it with '..')")
    if info.is_dir() or not parts:
        return False
    return not (parts[0] == "__MACOSX" or parts[-1].startswith("."))


def _open_zip(data: bytes) -> zipfile.ZipFile:
    if not _is_zip(data):
        raise FormatError(None, "not a zip archive")
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError) as error:
        raise FormatError(None, f"not a readable zip archive: {error}") from error
    if len(archive.infolist()) > MAX_ARCHIVE_MEMBERS:
        raise FormatError(None, f"{len(archive.infolist())} entries in the archive, the limit is {MAX_ARCHIVE_MEMBERS}")
    return archive


def _zip_members(archive: zipfile.ZipFile, suffix: str) -> list[zipfile.ZipInfo]:
    infos = [info for info in archive.infolist() if _safe_member(info) and info.filename.lower().endswith(suffix)]
    for info in infos:
        if info.flag_bits & 0x1:
            raise FormatError(info.filename, "the file is encrypted")
        if info.file_size > MAX_MEMBER_BYTES:
            raise FormatError(info.filename, f"{info.file_size} bytes uncompressed, the limit is {MAX_MEMBER_BYTES}")
    return infos


def _read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, budget: int) -> bytes:
    """The member's bytes, reading at most the limits whatever its header claims (a zip bomb can lie)."""
    limit = min(MAX_MEMBER_BYTES, budget)
    try:
        with archive.open(info) as stream:
            content = stream.read(limit + 1)
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, EOFError, OSError) as error:
        raise FormatError(info.filename, f"cannot read it from the archive: {error}") from error
    if len(content) > limit:
        if limit < MAX_MEMBER_BYTES:
            raise FormatError(info.filename, f"the archive unpacks to more than {MAX_TOTAL_BYTES} bytes")
        raise FormatError(info.filename, f"more than {MAX_MEMBER_BYTES} bytes uncompressed")
    return content


def _read_zip(data: bytes, suffix: str) -> list[tuple[str, bytes]]:
    """(name, bytes) of every `suffix` file of a zip, in archive order; other files are ignored."""
    with _open_zip(data) as archive:
        infos = _zip_members(archive, suffix)
        if not infos:
            raise FormatError(None, f"the archive holds no {suffix} file")
        files, total = [], 0
        for info in infos:
            content = _read_member(archive, info, MAX_TOTAL_BYTES - total)
            total += len(content)
            files.append((info.filename, content))
    return files


# --- shared checks


def _load_json(name: str, content: bytes) -> object:
    try:
        text = content.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise FormatError(name, f"not UTF-8 text: {error}") from error

    def refuse_constant(constant: str) -> float:
        raise FormatError(name, f"{constant} is not a number JSON allows")

    try:
        return json.loads(text, parse_constant=refuse_constant)
    except json.JSONDecodeError as error:
        raise FormatError(name, f"invalid JSON: {error.msg}", line=error.lineno) from error
    except RecursionError as error:
        raise FormatError(name, "invalid JSON: nested too deeply") from error


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _size(value: object, name: str, what: str, line: int | None = None) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 < value <= MAX_IMAGE_SIDE:
        raise FormatError(name, f"{what} must be an integer from 1 to {MAX_IMAGE_SIDE}, got {value!r}", line)
    return value


def _json_points(value: object, name: str, where: str) -> list[list[float]]:
    if not isinstance(value, list):
        raise FormatError(name, f"{where}: 'points' must be a list of [x, y]")
    points = []
    for i, point in enumerate(value):
        if not (isinstance(point, list) and len(point) == 2 and all(_is_number(c) for c in point)):
            raise FormatError(name, f"{where}: point {i} must be [x, y] numbers, got {point!r}")
        points.append([_float(c, name, where) for c in point])
    return points


def _float(value: int | float | str, name: str, where: str, line: int | None = None) -> float:
    try:
        number = float(value)
    except (OverflowError, ValueError) as error:
        raise FormatError(name, f"{where}: {value!r} is not a number", line) from error
    if not math.isfinite(number):
        raise FormatError(name, f"{where}: {value!r} is not a finite number", line)
    return number


def _enum(enum: type[E], value: object, name: str, what: str, line: int | None = None) -> E:
    try:
        return enum(value)
    except ValueError as error:
        choices = ", ".join(member.value for member in enum)
        raise FormatError(name, f"{what} {value!r} is not one of {choices}", line) from error


def _fit_rows(name: str, rows: list[tuple[str, int | None, dict[str, Any]]], width: int, height: int) -> list[Row]:
    """Check and fit one image's rows; rows are (where, line, RowInput fields). Errors name the row."""
    inputs = []
    for where, line, fields in rows:
        try:
            inputs.append(RowInput(**fields))
        except ValidationError as error:
            first = error.errors()[0]
            field = ".".join(str(part) for part in first["loc"])
            raise FormatError(name, f"{where}: {field}: {first['msg']}", line) from error
    try:
        return make_rows(inputs, width, height)
    except RowError as error:
        if error.index is None:
            raise FormatError(name, error.reason) from error
        where, line, _ = rows[error.index]
        raise FormatError(name, f"{where}: {error.reason}", line) from error


def _optional_str(container: dict, key: str, name: str, what: str) -> str | None:
    value = container.get(key)
    if value is not None and not isinstance(value, str):
        raise FormatError(name, f"{what} must be a string, got {value!r}")
    return value


# --- rowdetr


def _import_rowdetr(name: str, content: bytes) -> ImageAnnotation:
    document = _load_json(name, content)
    try:
        labels = parse_labels(document, name)
    except LabelFileError as error:
        raise FormatError(name, error.reason) from error
    except OverflowError as error:
        raise FormatError(name, "a number is too large") from error
    if not isinstance(document, dict):  # parse_labels refuses it first; this tells the type checker
        raise FormatError(name, "the top level must be a JSON object")
    width = _size(labels.width, name, "'width'")
    height = _size(labels.height, name, "'height'")
    filename = _optional_str(document, "filename", name, "'filename'")
    if filename is not None and not filename.strip():
        raise FormatError(name, "'filename' must not be empty")
    status = document.get("status")
    status = None if status is None else _enum(Status, status, name, "'status'")
    rows = []
    for index, entry in enumerate(document["labels"]):
        where = f"labels[{index}]"
        fields: dict[str, Any] = {
            "points": [[float(x), float(y)] for x, y in zip(entry["x"], entry["y"], strict=True)],
            "label": labels.rows[index].name,
            "score": labels.rows[index].score,
            "id": _optional_str(entry, "id", name, f"{where}.id"),
        }
        if entry.get("source") is not None:
            fields["source"] = _enum(RowSource, entry["source"], name, f"{where}.source")
        rows.append((where, None, fields))
    return ImageAnnotation(filename=filename if filename is not None else labels.img_id, width=width, height=height,
                           rows=_fit_rows(name, rows, width, height), status=status)


# --- labelme


def _import_labelme(name: str, content: bytes) -> ImageAnnotation:
    document = _load_json(name, content)
    if not isinstance(document, dict):
        raise FormatError(name, "the top level must be a JSON object (a LabelMe file)")
    for key in ("shapes", "imagePath", "imageWidth", "imageHeight"):
        if document.get(key) is None:
            raise FormatError(name, f"missing '{key}' (LabelMe writes it when it saves the file)")
    image_path = document["imagePath"]
    filename = PureWindowsPath(image_path).name if isinstance(image_path, str) else ""
    if not filename:
        raise FormatError(name, f"'imagePath' must name the image file, got {image_path!r}")
    width = _size(document["imageWidth"], name, "'imageWidth'")
    height = _size(document["imageHeight"], name, "'imageHeight'")
    ours = document.get("rowdetr", {})
    if not isinstance(ours, dict):
        raise FormatError(name, "'rowdetr' must be an object")
    status = ours.get("status")
    status = None if status is None else _enum(Status, status, name, "rowdetr.status")
    if not isinstance(document["shapes"], list):
        raise FormatError(name, "'shapes' must be a list")
    rows = []
    for index, shape in enumerate(document["shapes"]):
        where = f"shapes[{index}]"
        if not isinstance(shape, dict):
            raise FormatError(name, f"{where} must be an object")
        if shape.get("shape_type") not in ("linestrip", "line"):
            raise FormatError(name, f"{where}: shape_type {shape.get('shape_type')!r} is not a row "
                                    "(rows are 'linestrip' or 'line' shapes)")
        label = shape.get("label")
        if not isinstance(label, str):
            raise FormatError(name, f"{where}: 'label' must be a string, got {label!r}")
        score = shape.get("score")
        if score is not None and not _is_number(score):
            raise FormatError(name, f"{where}: 'score' must be a number, got {score!r}")
        fields: dict[str, Any] = {"points": _json_points(shape.get("points"), name, where), "label": label,
                                  "score": None if score is None else _float(score, name, f"{where}.score")}
        extra = shape.get("rowdetr")
        if extra is not None:
            if not isinstance(extra, dict):
                raise FormatError(name, f"{where}: 'rowdetr' must be an object")
            fields["id"] = _optional_str(extra, "id", name, f"{where}: rowdetr.id")
            if extra.get("source") is not None:
                fields["source"] = _enum(RowSource, extra["source"], name, f"{where}: rowdetr.source")
        rows.append((where, None, fields))
    return ImageAnnotation(filename=filename, width=width, height=height, rows=_fit_rows(name, rows, width, height),
                           status=status)


# --- cvat


def _cvat_file(data: bytes) -> tuple[str, bytes]:
    """The XML of an upload: the file itself, or annotations.xml of a zip as CVAT exports it."""
    if not _is_zip(data):
        if len(data) > MAX_MEMBER_BYTES:
            raise FormatError("annotations.xml", f"{len(data)} bytes, the limit is {MAX_MEMBER_BYTES}")
        return "annotations.xml", data
    with _open_zip(data) as archive:
        infos = _zip_members(archive, ".xml")
        named = [info for info in infos if PurePosixPath(info.filename).name == "annotations.xml"]
        candidates = named or infos
        if len(candidates) != 1:
            found = ", ".join(info.filename for info in candidates) or "none"
            raise FormatError(None, f"expected one annotations.xml in the archive, found {found}")
        return candidates[0].filename, _read_member(archive, candidates[0], MAX_TOTAL_BYTES)


@dataclass
class _CvatImage:
    attrib: dict[str, str]
    line: int
    polylines: list[_CvatPolyline]


@dataclass
class _CvatPolyline:
    attrib: dict[str, str]
    line: int
    attributes: dict[str, list[str]]  # <attribute name=...> text pieces


def _parse_cvat(name: str, content: bytes) -> list[_CvatImage]:
    """Stream the XML, keeping only images, their polylines and the polylines' attributes.

    expat directly (not ElementTree) for the line of every element, and to refuse DOCTYPEs: no entity can
    expand (billion laughs) or reach outside the file.
    """
    parser = expat.ParserCreate()
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    images: list[_CvatImage] = []
    path: list[str] = []
    attribute: list[str] | None = None

    def start(tag: str, attrib: dict[str, str]) -> None:
        nonlocal attribute
        line = parser.CurrentLineNumber
        depth = len(path)
        path.append(tag)
        if depth == 0 and tag != "annotations":
            raise FormatError(name, f"the root element is <{tag}>, not <annotations> (CVAT for images 1.1)", line)
        if depth == 1 and tag == "track":
            raise FormatError(name, "<track> is CVAT for video; export the task as 'CVAT for images 1.1'", line)
        if depth == 1 and tag == "image":
            images.append(_CvatImage(attrib, line, []))
        elif depth == 2 and path[1] == "image":
            if tag != "polyline":
                what = "a shape" if tag in CVAT_SHAPES else "an element"
                raise FormatError(name, f"<{tag}> is {what} we cannot import: rows are <polyline>s", line)
            images[-1].polylines.append(_CvatPolyline(attrib, line, {}))
        elif depth == 3 and path[1] == "image" and tag == "attribute":
            attribute = images[-1].polylines[-1].attributes.setdefault(attrib.get("name", ""), [])

    def end(tag: str) -> None:
        nonlocal attribute
        path.pop()
        if len(path) == 3:
            attribute = None

    def text(data: str) -> None:
        if attribute is not None and len(path) == 4:
            attribute.append(data)

    def doctype(*_: object) -> None:
        raise FormatError(name, "DOCTYPE declarations are not allowed", parser.CurrentLineNumber)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = text
    parser.StartDoctypeDeclHandler = doctype
    parser.EntityDeclHandler = doctype
    try:
        parser.Parse(content, True)
    except expat.ExpatError as error:
        raise FormatError(name, f"invalid XML: {expat.errors.messages[error.code]}", error.lineno) from error
    return images


def _cvat_points(text: str, name: str, where: str, line: int) -> list[list[float]]:
    points = []
    for i, pair in enumerate(text.split(";") if text.strip() else []):
        coordinates = pair.split(",")
        if len(coordinates) != 2:
            raise FormatError(name, f"{where}: point {i} {pair!r} is not 'x,y'", line)
        points.append([_float(c.strip(), name, f"{where}: point {i}", line) for c in coordinates])
    return points


def _cvat_size(image: _CvatImage, key: str, name: str, filename: str) -> int:
    text = image.attrib.get(key, "")
    value = int(text) if re.fullmatch(r"\s*[0-9]{1,10}\s*", text) else text
    return _size(value, name, f"image {filename!r}: {key}", image.line)


def _import_cvat(name: str, content: bytes) -> list[ImageAnnotation]:
    result = []
    for image in _parse_cvat(name, content):
        filename = image.attrib.get("name", "")
        if not filename:
            raise FormatError(name, "<image> without a name", image.line)
        width, height = (_cvat_size(image, key, name, filename) for key in ("width", "height"))
        status = image.attrib.get(CVAT_STATUS_ATTRIBUTE)
        status = None if status is None else _enum(Status, status, name, f"image {filename!r}: status", image.line)
        rows = []
        for index, polyline in enumerate(image.polylines):
            where = f"image {filename!r}, polyline {index}"
            if "points" not in polyline.attrib or "label" not in polyline.attrib:
                raise FormatError(name, f"{where}: needs 'label' and 'points'", polyline.line)
            values = {key: "".join(parts) for key, parts in polyline.attributes.items()}  # ids kept exactly
            fields: dict[str, Any] = {
                "points": _cvat_points(polyline.attrib["points"], name, where, polyline.line),
                "label": polyline.attrib["label"],
                "id": values.get(CVAT_ID_ATTRIBUTE) or None,
            }
            if values.get(CVAT_SCORE_ATTRIBUTE, "").strip():
                fields["score"] = _float(values[CVAT_SCORE_ATTRIBUTE], name, f"{where}: score", polyline.line)
            if values.get(CVAT_SOURCE_ATTRIBUTE, "").strip():
                fields["source"] = _enum(RowSource, values[CVAT_SOURCE_ATTRIBUTE].strip(), name,
                                         f"{where}: row_source", polyline.line)
            rows.append((where, polyline.line, fields))
        result.append(ImageAnnotation(filename=filename, width=width, height=height,
                                      rows=_fit_rows(name, rows, width, height), status=status))
    return result
