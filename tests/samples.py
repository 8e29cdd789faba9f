"""Field images for the server's tests: synthetic, seeded, encoded as an upload would be."""

from __future__ import annotations

import io
import zipfile

from rowdetr.data.synthetic import generate
from rowdetr.inference import encode_image


def synthetic_png(seed: int, size: tuple[int, int] = (640, 384)) -> bytes:
    """A seeded synthetic field image ('mixed' preset) as PNG bytes."""
    return encode_image(generate("mixed", seed, size).image)


def zip_of(files: dict[str, bytes | str]) -> bytes:
    """A zip archive holding `files` (name -> content), as an import's upload."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    return buffer.getvalue()
