"""One settings object for the server: where data lives, which model, which limits.

`rowdetr serve` fills it from its flags; `ROWDETR_ADMIN_TOKEN` from the environment. Every default is
an embedded one (SQLite file and image folder under the data folder, the shipped demo model), so a
first start needs no configuration at all.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_DATA_DIR = Path("rowdetr-data")
#: An admin token a person chose must be at least this long (a generated one has 32 characters).
MIN_ADMIN_TOKEN_LENGTH = 16


class WeakSecret(ValueError):  # noqa: N818
    """ROWDETR_ADMIN_TOKEN is too short to stand against guessing."""


def default_torch_threads() -> int:
    """The model's torch threads when `--threads` is not given: half the cores this process may use, at least 1.

    A torch operator waits for the slowest of its OpenMP threads, so on a machine shared with other work
    a team as large as the machine stalls whenever a neighbour takes one of its cores; a smaller team
    also leaves the web server's own threads a core (bench/threads.py compares thread counts beside busy neighbours).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // 2)


@dataclass
class Settings:
    data_dir: Path = DEFAULT_DATA_DIR
    db_url: str | None = None  # default: SQLite file <data_dir>/rowdetr.db (WAL mode)
    model_path: Path | str | None = None  # a checkpoint or "classical"; default: the shipped demo checkpoint
    refine: bool = True  # pre-labels moved onto the plants of each photo (`rowdetr.refine`)
    with_classical: bool = False  # ... and merged with the classical detector's rows (`rowdetr.fusion`)
    field_prior: bool = False  # ... and filled, extended and dropped by the field's spacing law
    runtime: str = "torch"  # what runs the network: "torch", "onnx" or "onnx-int8" (`rowdetr serve --runtime`)
    admin_token: str | None = None  # default: $ROWDETR_ADMIN_TOKEN, else generated on first start
    seed_demo: bool = True  # a "demo" project of synthetic images on first start
    demo_images: int = 12
    max_upload_bytes: int = 50 * 2**20  # per image file
    max_pixels: int = 40_000_000  # per image
    max_import_bytes: int = 200 * 2**20  # an import archive
    max_upload_total_bytes: int = 512 * 2**20  # all the files of one upload request together
    prelabel_batch: int = 8  # images per predictor batch in pre-label jobs
    #: Where pre-label jobs predict: None on the model's thread, "" on a local Ray, else on the Ray cluster at
    #: this address (`rowdetr serve --prelabel-backend ray[=ADDRESS]`, app.ray_prelabel)
    prelabel_ray: str | None = None
    hold_seconds: float = 600.0  # how long "next image" keeps an image for one labeler
    torch_threads: int = field(default_factory=default_torch_threads)  # `rowdetr serve --threads`
    public_url: str = "http://127.0.0.1:8000"  # for the login link printed at first start
    host: str = "127.0.0.1"  # the address it listens on; also a name requests may carry in Host
    allow_remote: bool = False  # listening beyond loopback: the API description then needs a login too
    allowed_hosts: tuple[str, ...] = ()  # further names clients reach the server by (Host header)
    session_idle_seconds: float = 12 * 3600  # a browser session ends after this long without a request
    session_max_seconds: float = 7 * 24 * 3600  # ... and this long after its login, whatever the activity
    #: A bearer token's user is read again after this long: another process's revocation is refused within it.
    token_cache_seconds: float = 1.0
    login_attempts_per_minute: int = 10  # failed logins per client address, then 429 for the minute
    #: How long a job's lease lasts unless renewed: a dead server process's job goes on elsewhere after it.
    job_lease_seconds: float = 30.0

    def __post_init__(self) -> None:
        self.data_dir = Path(self.data_dir)
        if self.admin_token is None:
            self.admin_token = os.environ.get("ROWDETR_ADMIN_TOKEN") or None

    def check_secrets(self) -> None:
        """WeakSecret for an admin token a guesser could find; the server checks before it starts."""
        if self.admin_token is not None and len(self.admin_token) < MIN_ADMIN_TOKEN_LENGTH:
            raise WeakSecret(f"ROWDETR_ADMIN_TOKEN: {len(self.admin_token)} characters is too short to log in "
                             f"with; use at least {MIN_ADMIN_TOKEN_LENGTH}, e.g. the output of "
                             f"python -c 'import secrets; print(secrets.token_urlsafe(24))'")

    @property
    def database_url(self) -> str:
        return self.db_url or f"sqlite:///{(self.data_dir / 'rowdetr.db').resolve()}"

    @property
    def image_dir(self) -> Path:
        return self.data_dir / "images"
