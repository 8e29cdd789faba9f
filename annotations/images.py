"""Uploaded image files: what is accepted, and where the accepted bytes live.

`inspect_image` reads an upload's size from its header before anything is decoded, so a small file
that claims a huge image (a decompression bomb) is refused without allocating it; it refuses truncated
PNG and JPEG files (OpenCV decodes a truncated JPEG without complaint, grey below the cut); and it
decodes the whole image once, the way the predictor will, so a stored image is always one the model
can read. `ImageFiles` keeps the accepted bytes under their SHA-256, written once and atomically.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

MAX_BYTES = 50 * 2**20
MAX_PIXELS = 40_000_000
EXPECTED = "not an image (PNG, JPEG, BMP, TIFF or WebP expected)"

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # C4 DHT, C8 JPG, CC DAC are not frames
JPEG_STANDALONE_MARKERS = frozenset([0x01, *range(0xD0, 0xD8)])  # TEM and RSTn carry no length
JPEG_SOS, JPEG_EOI = 0xDA, b"\xff\xd9"


class ImageRejected(ValueError):  # noqa: N818
    """An upload that is not stored: `field` is the request field, `reason` says why in words."""

    def __init__(self, field: str, reason: str):
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class ImageInfo:
    width: int  # of the decoded image, as the predictor and the browser see it (EXIF orientation applied)
    height: int
    sha256: str  # hex digest of the bytes
    extension: str  # ".png", ".jpg", ".bmp", ".tif" or ".webp"
    size_bytes: int


def inspect_image(data: bytes, max_bytes: int = MAX_BYTES, max_pixels: int = MAX_PIXELS) -> ImageInfo:
    """Accept an upload or raise ImageRejected: size, header, pixel count, completeness, then a full decode."""
    if len(data) > max_bytes:
        raise ImageRejected("file", f"upload is {len(data) / 2**20:.1f} MB, the limit is {max_bytes / 2**20:g} MB")
    extension = _format(data)
    width, height = _header_size(data, extension)
    if width <= 0 or height <= 0:
        raise ImageRejected("file", f"image header gives a size of {width}x{height}")
    if width * height > max_pixels:
        raise ImageRejected("file", f"image is {width}x{height} = {width * height / 1e6:.3g} M pixels, "
                                    f"the limit is {max_pixels / 1e6:.3g} M")
    if extension == ".png":
        _check_png_complete(data)
    elif extension == ".jpg":
        _check_jpeg_complete(data)
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)  # as rowdetr.inference reads it
    if decoded is None:
        raise ImageRejected("file", f"corrupt {extension[1:].upper()} image (it does not decode)")
    height, width = decoded.shape[:2]  # (H, W, 3); EXIF orientation may swap the header's sides
    return ImageInfo(width=width, height=height, sha256=hashlib.sha256(data).hexdigest(), extension=extension,
                     size_bytes=len(data))


def _format(data: bytes) -> str:
    if data.startswith(PNG_SIGNATURE):
        return ".png"
    if data.startswith(b"\xff\xd8\xff"):
        return ".jpg"
    if data.startswith(b"BM") and len(data) >= 26:
        return ".bmp"
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return ".tif"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return ".webp"
    raise ImageRejected("file", EXPECTED)


def _header_size(data: bytes, extension: str) -> tuple[int, int]:
    """(width, height) as the file's header states them, read without decoding any pixel."""
    try:
        return {".png": _png_size, ".jpg": _jpeg_size, ".bmp": _bmp_size, ".tif": _tiff_size,
                ".webp": _webp_size}[extension](data)
    except ImageRejected:
        raise
    except (IndexError, ValueError):
        raise ImageRejected("file", f"truncated or corrupt {extension[1:].upper()} header") from None


def _png_size(data: bytes) -> tuple[int, int]:
    if data[12:16] != b"IHDR" or len(data) < 24:
        raise ImageRejected("file", "corrupt PNG (no IHDR header)")
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _jpeg_segments(data: bytes):
    """(marker, offset) of each JPEG segment up to and including the first start of scan."""
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise ImageRejected("file", f"corrupt JPEG (no marker at byte {pos})")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte before a marker
            pos += 1
            continue
        if marker in JPEG_STANDALONE_MARKERS:
            pos += 2
            continue
        yield marker, pos
        if marker == JPEG_SOS:
            return
        pos += 2 + int.from_bytes(data[pos + 2:pos + 4], "big")
    raise ImageRejected("file", "truncated JPEG (it ends before the image data)")


def _jpeg_size(data: bytes) -> tuple[int, int]:
    for marker, pos in _jpeg_segments(data):
        if marker in JPEG_SOF_MARKERS:
            if pos + 9 > len(data):
                raise ImageRejected("file", "truncated JPEG (in the frame header)")
            return int.from_bytes(data[pos + 7:pos + 9], "big"), int.from_bytes(data[pos + 5:pos + 7], "big")
        if marker == JPEG_SOS:
            break
    raise ImageRejected("file", "corrupt JPEG (no frame header before the image data)")


def _bmp_size(data: bytes) -> tuple[int, int]:
    if int.from_bytes(data[14:18], "little") == 12:  # BITMAPCOREHEADER: 16-bit sides
        return int.from_bytes(data[18:20], "little"), int.from_bytes(data[20:22], "little")
    width = int.from_bytes(data[18:22], "little", signed=True)
    height = int.from_bytes(data[22:26], "little", signed=True)  # negative: stored top-down
    return width, abs(height)


def _tiff_size(data: bytes) -> tuple[int, int]:
    order = "little" if data[:2] == b"II" else "big"
    ifd = int.from_bytes(data[4:8], order)
    sides = {}
    for i in range(int.from_bytes(data[ifd:ifd + 2], order)):
        entry = data[ifd + 2 + 12 * i:ifd + 14 + 12 * i]
        tag, kind = int.from_bytes(entry[0:2], order), int.from_bytes(entry[2:4], order)
        if tag in (256, 257):  # ImageWidth, ImageLength: SHORT (3) or LONG (4)
            sides[tag] = int.from_bytes(entry[8:10] if kind == 3 else entry[8:12], order)
    if len(sides) != 2:
        raise ImageRejected("file", "corrupt TIFF (no image width and length in the first directory)")
    return sides[256], sides[257]


def _webp_size(data: bytes) -> tuple[int, int]:
    chunk, payload = data[12:16], data[20:30]
    if len(payload) < 10:
        raise ValueError("short WebP header")
    if chunk == b"VP8 " and payload[3:6] == b"\x9d\x01\x2a":  # lossy: 14-bit sides after the start code
        return (int.from_bytes(payload[6:8], "little") & 0x3FFF, int.from_bytes(payload[8:10], "little") & 0x3FFF)
    if chunk == b"VP8L" and payload[0] == 0x2F:  # lossless: 14-bit sides minus one
        bits = int.from_bytes(payload[1:5], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8X":  # extended: 24-bit canvas sides minus one
        return int.from_bytes(payload[4:7], "little") + 1, int.from_bytes(payload[7:10], "little") + 1
    raise ImageRejected("file", "corrupt WebP (unknown first chunk)")


def _check_png_complete(data: bytes) -> None:
    """Walk the chunks (their lengths only, nothing is inflated) to the IEND chunk."""
    pos = len(PNG_SIGNATURE)
    while pos + 12 <= len(data):
        if data[pos + 4:pos + 8] == b"IEND":
            return
        pos += 12 + int.from_bytes(data[pos:pos + 4], "big")  # length, type, data, CRC
    raise ImageRejected("file", "truncated PNG (no IEND chunk)")


def _check_jpeg_complete(data: bytes) -> None:
    """The end-of-image marker must follow the image data (in the scans, FF is never followed by D9)."""
    sos = next(pos for marker, pos in _jpeg_segments(data) if marker == JPEG_SOS)
    if data.find(JPEG_EOI, sos) < 0:
        raise ImageRejected("file", "truncated JPEG (no end-of-image marker)")


class ImageFiles:
    """Content-addressed image files: <root>/<sha256[:2]>/<sha256><extension>, each written once."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def path(self, sha256: str, extension: str) -> Path:
        return self.root / sha256[:2] / f"{sha256}{extension}"

    def put(self, data: bytes, info: ImageInfo) -> Path:
        """Write the file unless it is there; a reader never sees half a file (temp file, then os.replace)."""
        path = self.path(info.sha256, info.extension)
        if path.exists():
            return path
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, temp = tempfile.mkstemp(dir=path.parent, prefix=".upload-", suffix=info.extension)
        try:
            with os.fdopen(fd, "wb") as file:
                file.write(data)
                file.flush()
                os.fsync(file.fileno())
            os.replace(temp, path)
        except BaseException:
            Path(temp).unlink(missing_ok=True)
            raise
        return path
