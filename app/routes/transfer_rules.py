"""What the browser checks before it sends files: the upload and import limits, and the file formats.

The browser splits a large upload into requests the server accepts and refuses an oversized file
before sending it; it reads these numbers from the server because `Settings` may differ per server.
"""

from __future__ import annotations

from fastapi import APIRouter

from annotations.formats import FORMATS
from annotations.schemas import StrictModel

from ..deps import LabelerDep, SettingsDep
from .projects import MAX_FILES_PER_UPLOAD

router = APIRouter(tags=["transfer"])


class TransferRules(StrictModel):
    max_files_per_upload: int  # files in one POST /api/projects/{pid}/images
    max_image_bytes: int  # one image file
    max_upload_bytes: int  # one upload request's body, all its files together
    max_pixels: int  # one image, width times height
    max_import_bytes: int  # one import file
    formats: list[str]  # what export and import take as ?format=


@router.get("/api/transfer-rules", response_model=TransferRules)
async def transfer_rules(settings: SettingsDep, _: LabelerDep) -> TransferRules:
    """Async: it reads nothing but the settings, so it need not wait for a thread-pool worker."""
    return TransferRules(max_files_per_upload=MAX_FILES_PER_UPLOAD, max_image_bytes=settings.max_upload_bytes,
                         max_upload_bytes=settings.max_upload_total_bytes, max_pixels=settings.max_pixels,
                         max_import_bytes=settings.max_import_bytes, formats=list(FORMATS))
