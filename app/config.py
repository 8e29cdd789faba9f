"""One settings object for the server: where data lives, which model, which limits.

`rowdetr serve` fills it from its flags; `ROWDETR_ADMIN_TOKEN` from the environment. Every default is
an embedded one (SQLite file and image folder under the data folder, the shipped demo model), so a
first start needs no configuration at all.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

DEFAULT_DATA_DIR = Path("rowdetr-data")


@dataclass
class Settings:
    data_dir: Path = DEFAULT_DATA_DIR
    db_url: str | None = None  # default: SQLite file <data_dir>/rowdetr.db (WAL mode)
    model_path: Path | None = None  # default: the shipped demo checkpoint
    admin_token: str | None = None  # default: $ROWDETR_ADMIN_TOKEN, else generated on first start
    seed_demo: bool = True  # a "demo" project of synthetic images on first start
    demo_images: int = 12
    max_upload_bytes: int = 50 * 2**20  # per image file
    max_pixels: int = 40_000_000  # per image
    max_import_bytes: int = 200 * 2**20  # an import archive
    prelabel_batch: int = 8  # images per predictor batch in pre-label jobs
    hold_seconds: float = 600.0  # how long "next image" keeps an image for one labeler
    torch_threads: int | None = None  # None: torch's default
    public_url: str = "http://127.0.0.1:8000"  # for the login link printed at first start

    def __post_init__(self) -> None:
        self.data_dir = Path(self.data_dir)
        if self.admin_token is None:
            self.admin_token = os.environ.get("ROWDETR_ADMIN_TOKEN") or None

    @property
    def database_url(self) -> str:
        return self.db_url or f"sqlite:///{(self.data_dir / 'rowdetr.db').resolve()}"

    @property
    def image_dir(self) -> Path:
        return self.data_dir / "images"
