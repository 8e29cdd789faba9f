"""Export and import a project's annotations: the RowDetr reference format, LabelMe, CVAT for images 1.1
and Label Studio's JSON.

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
- label-studio: one JSON list of Label Studio tasks, a `vectorlabels` region per row (annotations.label_studio
  says what it keeps where and how other Label Studio exports are read).

Floats are written with repr (JSON does too), never rounded. Imports fit every row again with
`annotations.rows.make_rows` (the fit is deterministic, so u and v come out identical). Files written by
LabelMe or CVAT themselves import too: their rows get new ids and source "human".

Every problem in an upload is a FormatError naming the file inside the archive, the line for syntax errors
(and for CVAT, the line of the element) and the row, so a user finds the bad file among thousands at once.

An upload costs what it holds, not what it claims: files are unpacked and parsed piece by piece, and the
row and point limits (annotations.schemas) are counted as the pieces come, so a small zip that unpacks to
millions of points is refused at the first row past a limit, before any of its numbers are built.
"""

from __future__ import annotations

import io
import json
import math
import re
import zipfile
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from enum import StrEnum
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any, TypeVar
from xml.etree import ElementTree
from xml.parsers import expat

from pydantic import ValidationError

from annotations import label_studio
from annotations.rows import RowError, make_rows
from annotations.schemas import MAX_POINTS_PER_ROW, MAX_ROWS_PER_IMAGE, Row, RowInput, RowSource, Status
from rowdetr.data.labels import LabelFileError, parse_labels

FORMATS = ("rowdetr", "labelme", "cvat", "label-studio")

E = TypeVar("E", bound=StrEnum)

# Limits on an upload: they bound what an import decompresses and parses, whatever the archive claims.
MAX_ARCHIVE_MEMBERS = 100_000
MAX_MEMBER_BYTES = 64 * 1024 * 1024  # one JSON or XML file
MAX_TOTAL_BYTES = 512 * 1024 * 1024  # every file read from one archive
MAX_IMAGE_SIDE = 65535
# Limits that refuse a file while it is read, before its numbers are built. A real polyline of the most points
# a row may have takes tens of kB of XML; one JSON file holds one image, so its values are bounded by the most
# rows of the most points, their two coordinates and room for everything else.
MAX_XML_TAG_BYTES = 1024 * 1024
MAX_JSON_VALUES = 4 * MAX_ROWS_PER_IMAGE * MAX_POINTS_PER_ROW
#: Points in one import, all images together: every image within its own limits can still add up to
#: millions. 2 M is a project of 20 000 images of 10 rows of 10 vertices; larger ones import in parts.
MAX_IMPORT_POINTS = 2_000_000
MAX_JSON_DEPTH = 32  # the formats nest 5 levels
_MAX_CVAT_ATTRIBUTE_TEXT = 1024  # a row id, source or score
_READ_CHUNK = 64 * 1024  # what is unpacked and parsed at a time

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
    url: str | None = None  # where our server serves the image (Label Studio tasks link to it)
    model_version: str | None = None  # the model that made its pre-labels, if any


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
    if fmt == "label-studio":
        tasks = [label_studio.TaskImage(image.filename, image.width, image.height, image.rows, image.status,
                                        image.url, image.model_version) for image in images]
        return label_studio.tasks_json(tasks), "application/json", "label-studio-tasks.json"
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
    """Every image's rows in an uploaded export, fitted; raises FormatError naming the bad file and row.

    Files are read from the archive in pieces and checked against the row and point limits as the pieces
    come, so an upload is refused at the first row past a limit, before the rest of it is unpacked.
    """
    _check_format(fmt)
    if fmt == "cvat":
        return _import_cvat_upload(data)
    if fmt == "label-studio":
        return _import_label_studio(data)
    parse, shape = (_import_rowdetr, _ROWDETR_SHAPE) if fmt == "rowdetr" else (_import_labelme, _LABELME_SHAPE)
    found = _ImageSet()
    with _open_zip(data) as archive:
        infos = _zip_members(archive, ".json")
        if not infos:
            raise FormatError(None, "the archive holds no .json file")
        total = 0
        for info in infos:
            content = _read_json_member(archive, info, min(MAX_MEMBER_BYTES, MAX_TOTAL_BYTES - total), shape)
            total += len(content)
            found.add(info.filename, parse(info.filename, content))
    return found.images


class _ImageSet:
    """The images read so far. Two files (or <image>s) for one image would leave it to chance which one wins,
    so the second is refused as soon as it is read; past MAX_IMPORT_POINTS in all, the import is refused."""

    def __init__(self) -> None:
        self.images: list[ImageAnnotation] = []
        self._file_of: dict[str, str] = {}
        self._points = 0

    def add(self, name: str, image: ImageAnnotation) -> None:
        if image.filename in self._file_of:
            raise FormatError(name, f"image {image.filename!r} is also annotated in {self._file_of[image.filename]}")
        self._points += sum(len(row.points) for row in image.rows)
        if self._points > MAX_IMPORT_POINTS:
            raise FormatError(name, f"more than {MAX_IMPORT_POINTS} points in one import, the limit for all its "
                                    f"images together; import the project in parts")
        self._file_of[image.filename] = name
        self.images.append(image)


def _points_error(where: str, count: str) -> str:
    return f"{where}: {count} points, the limit is {MAX_POINTS_PER_ROW} per row"


def _rows_error(where: str, count: str) -> str:
    return f"{where}: {count} rows, the limit is {MAX_ROWS_PER_IMAGE} per image"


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


def _member_chunks(archive: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int) -> Iterator[bytes]:
    """The member's bytes piece by piece, never more than `limit` whatever its header claims (a zip bomb can lie)."""
    read = 0
    try:
        stream = archive.open(info)
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, EOFError, OSError) as error:
        raise FormatError(info.filename, f"cannot read it from the archive: {error}") from error
    with stream:
        while True:
            try:
                chunk = stream.read(_READ_CHUNK)
            except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, EOFError, OSError) as error:
                raise FormatError(info.filename, f"cannot read it from the archive: {error}") from error
            if not chunk:
                return
            read += len(chunk)
            if read > limit:
                if limit < MAX_MEMBER_BYTES:
                    raise FormatError(info.filename, f"the archive unpacks to more than {MAX_TOTAL_BYTES} bytes")
                raise FormatError(info.filename, f"more than {MAX_MEMBER_BYTES} bytes uncompressed")
            yield chunk


def _pieces(data: bytes) -> Iterator[memoryview]:
    view = memoryview(data)
    for start in range(0, len(view), _READ_CHUNK):
        yield view[start:start + _READ_CHUNK]


# --- JSON limits


@dataclass(frozen=True)
class _JsonShape:
    """Where a format's JSON keeps its rows and each row's points: paths of keys, None standing for any index."""

    rows: tuple[str, ...]
    points: tuple[tuple[str | None, ...], ...]

    def limit(self, path: tuple[str | int | None, ...]) -> tuple[int, str] | None:
        """(most commas, the error when there are more) for the array at `path`; None: no limit of its own."""
        if path == self.rows:
            return MAX_ROWS_PER_IMAGE - 1, _rows_error(".".join(self.rows), f"more than {MAX_ROWS_PER_IMAGE}")
        if any(_matches(path, pattern) for pattern in self.points):
            return MAX_POINTS_PER_ROW - 1, _points_error(f"{path[0]}[{path[1]}]", f"more than {MAX_POINTS_PER_ROW}")
        return None

    def limits_elements(self, path: tuple[str | int | None, ...]) -> bool:
        """Whether an element of the array at `path` may have a limit of its own."""
        return any(len(pattern) == len(path) + 1 and _matches(path, pattern[:-1])
                   for pattern in (self.rows, *self.points))


def _matches(path: tuple[str | int | None, ...], pattern: tuple[str | None, ...]) -> bool:
    return len(path) == len(pattern) and all((want is None and isinstance(part, int)) or want == part
                                             for part, want in zip(path, pattern, strict=True))


_ROWDETR_SHAPE = _JsonShape(rows=("labels",), points=(("labels", None, "x"), ("labels", None, "y")))
_LABELME_SHAPE = _JsonShape(rows=("shapes",), points=(("shapes", None, "points"),))

_JSON_MARK = re.compile(rb'[][{}":]')  # commas are counted between marks, a whole run at a time
_JSON_STRING_BODY = re.compile(rb"(?:[^\"\\]++|\\[\s\S])*+")  # up to the closing quote (or a split escape)
# More elements of an array, each an array of plain values ([x, y] points): read a run of them in one match
# instead of one container each.
_JSON_FLAT_ELEMENTS = re.compile(rb'(?:\s*+,\s*+\[[^][{}"]*+\])++')
_MAX_KEY_BYTES = 256  # longer strings are never one of the keys a shape names


@dataclass
class _JsonContainer:
    path: tuple[str | int | None, ...]
    is_array: bool
    limit: tuple[int, str] | None  # (most commas, the error past them)
    commas: int = 0  # in an array: the index of the element being read
    key: str | None = None  # in an object: the key whose value is being read
    flat_runs: bool = False  # an array whose elements have no limits: runs of flat ones are counted at once


class _JsonLimits:
    """Follows a JSON file's structure as its bytes arrive and refuses it at the first array past its limit.

    It sees only brackets, braces, keys and commas (strings are skipped whole), so it is cheap, and it
    counts exactly what json.loads would build: an array with n commas holds n + 1 values. Everything
    else is left to json.loads, which runs only on files within the limits.
    """

    def __init__(self, name: str, shape: _JsonShape):
        self.name = name
        self.shape = shape
        self.stack: list[_JsonContainer] = []
        self.values = 0  # commas in the whole file, outside strings
        self.in_string = False
        self.escape_pending = False  # the last piece ended in the middle of a string's backslash escape
        self.string: bytearray | None = None  # the string being read, while it is short enough to be a key
        self.last_string: bytes | None = None  # the string just read: a key if a colon follows

    def feed(self, data: bytes) -> None:
        pos = self._string_end(data, 0) if self.in_string else 0
        while pos < len(data):
            mark = _JSON_MARK.search(data, pos)
            end = len(data) if mark is None else mark.start()
            self._count(data.count(b",", pos, end))
            if mark is None:
                return
            char, pos = data[end], end + 1
            if char == ord('"'):
                self.in_string, self.string = True, bytearray()
                pos = self._string_end(data, pos)
                continue
            key, self.last_string = self.last_string, None
            if char == ord(":"):
                self._set_key(key)
            elif char in b"[{":
                self._open(is_array=char == ord("["))
            elif self.stack:
                self.stack.pop()
                if self.stack and self.stack[-1].flat_runs and (run := _JSON_FLAT_ELEMENTS.match(data, pos)):
                    self._count(run.group().count(b","), elements=run.group().count(b"]"))
                    pos = run.end()

    def _string_end(self, data: bytes, pos: int) -> int:
        """Skips string bytes from `pos`; the position after the closing quote, or len(data) if it is not there."""
        if self.escape_pending and pos < len(data):
            self._keep(data, pos, pos + 1)
            self.escape_pending, pos = False, pos + 1
        body = _JSON_STRING_BODY.match(data, pos)
        end = pos if body is None else body.end()
        self._keep(data, pos, end)
        if end == len(data):
            return end
        if data[end] == ord("\\"):  # the last byte: its escaped character comes with the next piece
            self._keep(data, end, end + 1)
            self.escape_pending = True
            return end + 1
        self.in_string = False
        self.last_string = None if self.string is None else bytes(self.string)
        return end + 1

    def _keep(self, data: bytes, start: int, end: int) -> None:
        if self.string is None:
            return
        if len(self.string) + end - start > _MAX_KEY_BYTES:
            self.string = None
        else:
            self.string += data[start:end]

    def _set_key(self, raw: bytes | None) -> None:
        if not self.stack or self.stack[-1].is_array:
            return
        try:
            key = json.loads(b'"' + raw + b'"') if raw is not None else None
        except ValueError:  # json.loads will say what is wrong with it
            key = None
        self.stack[-1].key = key if isinstance(key, str) else None

    def _open(self, is_array: bool) -> None:
        if len(self.stack) >= MAX_JSON_DEPTH:
            raise FormatError(self.name, f"nested more than {MAX_JSON_DEPTH} levels deep")
        parent = self.stack[-1] if self.stack else None
        if parent is None:
            path: tuple[str | int | None, ...] = ()
        else:
            path = (*parent.path, parent.commas if parent.is_array else parent.key)
        if not is_array:
            self.stack.append(_JsonContainer(path, is_array=False, limit=None))
            return
        flat_runs = len(self.stack) + 1 < MAX_JSON_DEPTH and not self.shape.limits_elements(path)
        self.stack.append(_JsonContainer(path, is_array=True, limit=self.shape.limit(path), flat_runs=flat_runs))

    def _count(self, commas: int, elements: int | None = None) -> None:
        """Counts `commas` in the file and adds `elements` (default: one per comma) to the array being read."""
        if not commas:
            return
        self.values += commas
        if self.values > MAX_JSON_VALUES:
            raise FormatError(self.name, f"more than {MAX_JSON_VALUES} values (an image at the limits, "
                                         f"{MAX_ROWS_PER_IMAGE} rows of {MAX_POINTS_PER_ROW} points, needs fewer)")
        if self.stack and self.stack[-1].is_array:
            container = self.stack[-1]
            container.commas += commas if elements is None else elements
            if container.limit is not None and container.commas > container.limit[0]:
                raise FormatError(self.name, container.limit[1])


def _read_json_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int, shape: _JsonShape) -> bytearray:
    limits = _JsonLimits(info.filename, shape)
    content = bytearray()
    for chunk in _member_chunks(archive, info, limit):
        limits.feed(chunk)
        content += chunk
    return content


# --- shared checks


def _load_json(name: str, content: bytes | bytearray) -> object:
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
            reason = first["msg"].removeprefix("Value error, ")
            raise FormatError(name, f"{where}: {field}: {reason}", line) from error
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


def _import_rowdetr(name: str, content: bytes | bytearray) -> ImageAnnotation:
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


def _import_labelme(name: str, content: bytes | bytearray) -> ImageAnnotation:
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


# --- label-studio


def _import_label_studio(data: bytes) -> list[ImageAnnotation]:
    """Label Studio's JSON export (one file, all tasks); errors name the task and its region."""
    name = "tasks.json"
    if len(data) > MAX_MEMBER_BYTES:
        raise FormatError(name, f"{len(data)} bytes, the limit is {MAX_MEMBER_BYTES}")
    try:
        tasks = label_studio.read_tasks(_load_json(name, data))
    except label_studio.LabelStudioError as error:
        raise FormatError(name, str(error)) from error
    found = _ImageSet()
    for task in tasks:
        if len(task.rows) > MAX_ROWS_PER_IMAGE:
            raise FormatError(name, _rows_error(task.where, str(len(task.rows))))
        rows = [(where, None, fields) for where, fields in task.rows]
        fitted = _fit_rows(name, rows, task.width, task.height) if rows else []
        found.add(name, ImageAnnotation(task.filename, task.width, task.height, fitted, task.status))
    return found.images


# --- cvat


def _import_cvat_upload(data: bytes) -> list[ImageAnnotation]:
    """The images of an upload's XML: the file itself, or annotations.xml of a zip as CVAT exports it."""
    if not _is_zip(data):
        if len(data) > MAX_MEMBER_BYTES:
            raise FormatError("annotations.xml", f"{len(data)} bytes, the limit is {MAX_MEMBER_BYTES}")
        return _CvatReader("annotations.xml").read(_pieces(data))
    with _open_zip(data) as archive:
        infos = _zip_members(archive, ".xml")
        named = [info for info in infos if PurePosixPath(info.filename).name == "annotations.xml"]
        candidates = named or infos
        if len(candidates) != 1:
            found = ", ".join(info.filename for info in candidates) or "none"
            raise FormatError(None, f"expected one annotations.xml in the archive, found {found}")
        info = candidates[0]
        return _CvatReader(info.filename).read(_member_chunks(archive, info, min(MAX_MEMBER_BYTES, MAX_TOTAL_BYTES)))


@dataclass
class _CvatImage:
    filename: str
    width: int
    height: int
    status: Status | None
    rows: list[tuple[str, int | None, dict[str, Any]]]  # (where, line, RowInput fields) of its polylines


@dataclass
class _CvatPolyline:
    where: str
    line: int
    fields: dict[str, Any]
    attributes: dict[str, list[str]]  # the text pieces of our <attribute>s (others are not kept)


class _CvatReader:
    """Reads CVAT XML as it streams in and fits each image's rows at its </image>.

    A polyline's points are counted before they are split, and its tag is refused while it is still
    arriving once it outgrows any real one, so a file with an endless polyline or endless rows is refused
    at the first one past a limit. expat directly (not ElementTree) for the line of every element, and
    to refuse DOCTYPEs: no entity can expand (billion laughs) or reach outside the file.
    """

    def __init__(self, name: str):
        self.name = name
        self.parser = expat.ParserCreate()
        self.parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
        self.parser.StartElementHandler = self._start
        self.parser.EndElementHandler = self._end
        self.parser.CharacterDataHandler = self._text
        self.parser.StartDoctypeDeclHandler = self._doctype
        self.parser.EntityDeclHandler = self._doctype
        self.found = _ImageSet()
        self.path: list[str] = []
        self.image: _CvatImage | None = None
        self.polyline: _CvatPolyline | None = None
        self.attribute: list[str] | None = None  # the text pieces of the <attribute> being read, if ours
        self.attribute_name = ""
        self.unparsed = bytearray()  # what expat holds back: the start of a tag it has not seen the end of
        self.unparsed_at = 0  # its offset in the file

    def read(self, chunks: Iterable[bytes | memoryview]) -> list[ImageAnnotation]:
        for chunk in chunks:
            self._parse(chunk, final=False)
            self._check_unparsed(chunk)
        self._parse(b"", final=True)
        return self.found.images

    def _parse(self, chunk: bytes | memoryview, final: bool) -> None:
        try:
            self.parser.Parse(chunk, final)
        except expat.ExpatError as error:
            raise FormatError(self.name, f"invalid XML: {expat.errors.messages[error.code]}", error.lineno) from error

    def _check_unparsed(self, chunk: bytes | memoryview) -> None:
        """Keep the bytes from where expat stopped (it waits for the end of a tag) and refuse a tag too long."""
        self.unparsed += chunk
        stopped = max(self.parser.CurrentByteIndex, self.unparsed_at)
        del self.unparsed[:stopped - self.unparsed_at]
        self.unparsed_at = stopped
        if len(self.unparsed) <= MAX_XML_TAG_BYTES:
            return
        line = self.parser.CurrentLineNumber
        if self.image is not None and len(self.path) == 2 and re.match(rb"<polyline\s", self.unparsed):
            where = f"image {self.image.filename!r}, polyline {len(self.image.rows)}"
            points = re.search(rb"""\spoints\s*=\s*(["'])""", self.unparsed)
            if points is not None:
                end = self.unparsed.find(points.group(1), points.end())
                count = self.unparsed.count(b";", points.end(), len(self.unparsed) if end < 0 else end) + 1
                if count > MAX_POINTS_PER_ROW:
                    raise FormatError(self.name, _points_error(where, f"at least {count}"), line)
        raise FormatError(self.name, f"a tag (or comment) longer than {MAX_XML_TAG_BYTES} bytes", line)

    def _start(self, tag: str, attrib: dict[str, str]) -> None:
        line = self.parser.CurrentLineNumber
        depth = len(self.path)
        self.path.append(tag)
        if depth == 0 and tag != "annotations":
            raise FormatError(self.name, f"the root element is <{tag}>, not <annotations> (CVAT for images 1.1)", line)
        if depth == 1 and tag == "track":
            raise FormatError(self.name, "<track> is CVAT for video; export the task as 'CVAT for images 1.1'", line)
        if depth == 1 and tag == "image":
            self.image = self._new_image(attrib, line)
        elif depth == 2 and self.image is not None:
            if tag != "polyline":
                what = "a shape" if tag in CVAT_SHAPES else "an element"
                raise FormatError(self.name, f"<{tag}> is {what} we cannot import: rows are <polyline>s", line)
            self.polyline = self._new_polyline(self.image, attrib, line)
        elif depth == 3 and self.polyline is not None and tag == "attribute":
            self.attribute_name = attrib.get("name", "")
            ours = self.attribute_name in (CVAT_ID_ATTRIBUTE, CVAT_SOURCE_ATTRIBUTE, CVAT_SCORE_ATTRIBUTE)
            self.attribute = self.polyline.attributes.setdefault(self.attribute_name, []) if ours else None

    def _end(self, tag: str) -> None:
        self.path.pop()
        depth = len(self.path)
        if depth == 3:
            self.attribute = None
        elif depth == 2 and self.image is not None and self.polyline is not None:
            self.image.rows.append(self._row(self.polyline))
            self.polyline = None
        elif depth == 1 and self.image is not None:
            image = self.image
            self.found.add(self.name, ImageAnnotation(image.filename, image.width, image.height,
                                                      _fit_rows(self.name, image.rows, image.width, image.height),
                                                      image.status))
            self.image = None

    def _text(self, data: str) -> None:
        if self.attribute is not None and len(self.path) == 4:
            self.attribute.append(data)
            if sum(map(len, self.attribute)) > _MAX_CVAT_ATTRIBUTE_TEXT and self.polyline is not None:
                raise FormatError(self.name, f"{self.polyline.where}: {self.attribute_name} holds more "
                                             f"than {_MAX_CVAT_ATTRIBUTE_TEXT} characters",
                                  self.parser.CurrentLineNumber)

    def _doctype(self, *_: object) -> None:
        raise FormatError(self.name, "DOCTYPE declarations are not allowed", self.parser.CurrentLineNumber)

    def _new_image(self, attrib: dict[str, str], line: int) -> _CvatImage:
        filename = attrib.get("name", "")
        if not filename:
            raise FormatError(self.name, "<image> without a name", line)
        width, height = (_cvat_size(attrib, key, self.name, filename, line) for key in ("width", "height"))
        status = attrib.get(CVAT_STATUS_ATTRIBUTE)
        status = None if status is None else _enum(Status, status, self.name, f"image {filename!r}: status", line)
        return _CvatImage(filename, width, height, status, [])

    def _new_polyline(self, image: _CvatImage, attrib: dict[str, str], line: int) -> _CvatPolyline:
        """Checks the counts before the points are split: a polyline past a limit is never turned into numbers."""
        if len(image.rows) >= MAX_ROWS_PER_IMAGE:
            raise FormatError(self.name, _rows_error(f"image {image.filename!r}", f"more than {MAX_ROWS_PER_IMAGE}"),
                              line)
        where = f"image {image.filename!r}, polyline {len(image.rows)}"
        if "points" not in attrib or "label" not in attrib:
            raise FormatError(self.name, f"{where}: needs 'label' and 'points'", line)
        text = attrib["points"]
        count = text.count(";") + 1 if text.strip() else 0
        if count > MAX_POINTS_PER_ROW:
            raise FormatError(self.name, _points_error(where, str(count)), line)
        fields = {"points": _cvat_points(text, self.name, where, line), "label": attrib["label"]}
        return _CvatPolyline(where, line, fields, {})

    def _row(self, polyline: _CvatPolyline) -> tuple[str, int | None, dict[str, Any]]:
        where, line, fields = polyline.where, polyline.line, dict(polyline.fields)
        values = {key: "".join(parts) for key, parts in polyline.attributes.items()}  # ids kept exactly
        fields["id"] = values.get(CVAT_ID_ATTRIBUTE) or None
        if values.get(CVAT_SCORE_ATTRIBUTE, "").strip():
            fields["score"] = _float(values[CVAT_SCORE_ATTRIBUTE], self.name, f"{where}: score", line)
        if values.get(CVAT_SOURCE_ATTRIBUTE, "").strip():
            fields["source"] = _enum(RowSource, values[CVAT_SOURCE_ATTRIBUTE].strip(), self.name,
                                     f"{where}: row_source", line)
        return where, line, fields


def _cvat_points(text: str, name: str, where: str, line: int) -> list[list[float]]:
    points = []
    for i, pair in enumerate(text.split(";") if text.strip() else []):
        coordinates = pair.split(",")
        if len(coordinates) != 2:
            raise FormatError(name, f"{where}: point {i} {pair!r} is not 'x,y'", line)
        points.append([_float(c.strip(), name, f"{where}: point {i}", line) for c in coordinates])
    return points


def _cvat_size(attrib: dict[str, str], key: str, name: str, filename: str, line: int) -> int:
    text = attrib.get(key, "")
    value = int(text) if re.fullmatch(r"\s*[0-9]{1,10}\s*", text) else text
    return _size(value, name, f"image {filename!r}: {key}", line)
