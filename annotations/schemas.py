"""Typed objects shared by the store, the file formats and the HTTP API.

Every request model forbids unknown fields, so a typo in a client (``"point"`` for ``"points"``) is a
422 naming the field instead of a silently dropped value. Coordinates are pixels of the original
image, ``[x, y]``; curve coefficients are normalized (u = x / W, v = y / H) and highest power first,
as in `rowdetr.geometry`.
"""

from __future__ import annotations

import math
import re
from datetime import datetime
from enum import StrEnum
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, field_validator

MAX_ROWS_PER_IMAGE = 200
MAX_POINTS_PER_ROW = 500
MAX_LABEL_LENGTH = 64
MAX_PINS_PER_IMAGE = 100
MAX_PIN_TEXT_LENGTH = 500
#: The lowest score threshold the API takes. Rows under it are noise; leaving them out keeps cached
#: predictions small (the model makes M rows per image, most of them near zero).
MIN_THRESHOLD = 0.05
#: The score threshold a project shows its pre-labels from until a pre-label job sets its own.
DEFAULT_THRESHOLD = 0.5

# Text every export format can carry, so a save never makes a file that cannot be exported or read back:
# no control characters (XML cannot hold most of them; free text keeps tab, newline and carriage return,
# which XML and JSON both hold), no lone surrogates (not UTF-8) and no U+FFFE/U+FFFF (not XML).
_REFUSED_IN_NAMES = re.compile(r"[\x00-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")
_REFUSED_IN_FREE_TEXT = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")


def text_problem(text: str, free_text: bool = False) -> str | None:
    """Why `text` cannot be stored ("contains control character U+0000"), or None when it can."""
    found = (_REFUSED_IN_FREE_TEXT if free_text else _REFUSED_IN_NAMES).search(text)
    if found is None:
        return None
    code = ord(found.group())
    kind = ("lone surrogate" if 0xD800 <= code <= 0xDFFF else "noncharacter" if code >= 0xFFFE
            else "control character")
    return f"contains {kind} U+{code:04X}"


def _name_text(text: str | None) -> str | None:
    if text is not None and (problem := text_problem(text)) is not None:
        raise ValueError(problem)
    return text


def _free_text(text: str | None) -> str | None:
    if text is not None and (problem := text_problem(text, free_text=True)) is not None:
        raise ValueError(problem)
    return text


class Role(StrEnum):
    """What a user may do. admin > reviewer > labeler (each can do what the ones below can)."""

    admin = "admin"
    reviewer = "reviewer"
    labeler = "labeler"

    @property
    def rank(self) -> int:
        return {"labeler": 0, "reviewer": 1, "admin": 2}[self.value]


class Status(StrEnum):
    """Where an image is in the labeling workflow (the status of its current annotation)."""

    unlabeled = "unlabeled"  # no annotation yet
    prelabeled = "prelabeled"  # only the model's rows, nobody has touched it
    in_progress = "in_progress"
    submitted = "submitted"
    reviewed = "reviewed"
    rejected = "rejected"


#: The statuses a client may set with PUT /annotation (the other two are the server's own).
SETTABLE_STATUSES = (Status.in_progress, Status.submitted, Status.reviewed, Status.rejected)


class RowSource(StrEnum):
    """Who made a row: the model (untouched pre-label), a person, or a person editing a pre-label."""

    model = "model"
    human = "human"
    edited = "edited"


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid")


Point = Annotated[list[float], Field(min_length=2, max_length=2, description="[x, y] in pixels")]


# ------------------------------------------------------------------------------------------------
# Rows and annotations


class Row(StrictModel):
    """One stored crop row: the points a person (or the model) gave, and the server's fit of them."""

    id: str
    label: str = "row"
    points: list[Point]
    u: list[float]  # normalized u(λ) coefficients, highest power first
    v: list[float]  # normalized v(λ) coefficients, highest power first
    source: RowSource = RowSource.human
    score: float | None = None  # the model's confidence, for model and edited rows


class RowInput(StrictModel):
    """A row as a client sends it: points; the server fits u and v (and gives it an id if new)."""

    points: list[Point] = Field(max_length=MAX_POINTS_PER_ROW)
    id: str | None = Field(default=None, max_length=64)
    label: str = Field(default="row", min_length=1, max_length=MAX_LABEL_LENGTH)
    source: RowSource = RowSource.human
    score: float | None = Field(default=None, ge=0.0, le=1.0)

    _exportable = field_validator("label", "id")(_name_text)

    @field_validator("points")
    @classmethod
    def finite(cls, points: list[list[float]]) -> list[list[float]]:
        for i, (x, y) in enumerate(points):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"point {i} is not finite: [{x}, {y}]")
        return points


class Pin(StrictModel):
    """A reviewer's comment pinned to a point of the image, in its pixels."""

    x: float
    y: float
    text: str
    author: str


class PinInput(StrictModel):
    """A pin as a client sends it. The server names the author: a pin the revision saved on already had
    keeps its author, any other is the saver's (so no one can pin a comment in someone else's name)."""

    x: float = Field(allow_inf_nan=False)
    y: float = Field(allow_inf_nan=False)
    text: str = Field(min_length=1, max_length=MAX_PIN_TEXT_LENGTH)
    author: str | None = Field(default=None, max_length=100)

    _exportable = field_validator("text")(_free_text)

    @field_validator("text")
    @classmethod
    def not_blank(cls, text: str) -> str:
        if not text.strip():
            raise ValueError("must not be blank")
        return text


class Annotation(StrictModel):
    """The current annotation of an image. version 0 means none has been saved yet."""

    image_id: int
    version: int
    status: Status
    rows: list[Row]
    updated_by: str | None = None
    updated_at: datetime | None = None
    comment: str | None = None
    seconds_spent: float | None = None  # time the labeler spent on this revision
    model_version: str | None = None  # for pre-labels: the model that made them
    pins: list[Pin] = Field(default_factory=list)  # reviewers' comments on points of the image


class AnnotationUpdate(StrictModel):
    """PUT /api/images/{iid}/annotation. base_version is the version the client edited."""

    base_version: int = Field(ge=0, le=2**63 - 1)
    rows: list[RowInput] = Field(max_length=MAX_ROWS_PER_IMAGE)
    status: Status | None = None
    comment: str | None = Field(default=None, max_length=2000)
    seconds_spent: float | None = Field(default=None, ge=0.0, le=86400.0)
    # Save although another user holds the image (their hold passes to the saver); without it, a 409.
    take_over: bool = False
    # The pins from now on (reviewers only); left out, the pins of base_version are kept as they are.
    pins: list[PinInput] | None = Field(default=None, max_length=MAX_PINS_PER_IMAGE)

    _exportable = field_validator("comment")(_free_text)

    @field_validator("status")
    @classmethod
    def settable(cls, status: Status | None) -> Status | None:
        if status is not None and status not in SETTABLE_STATUSES:
            allowed = ", ".join(s.value for s in SETTABLE_STATUSES)
            raise ValueError(f"status {status.value!r} is set by the server; a client may set {allowed}")
        return status


class Revision(StrictModel):
    """One saved revision of an image's annotation (the history keeps every one)."""

    version: int
    status: Status
    row_count: int
    updated_by: str | None
    updated_at: datetime
    comment: str | None = None
    seconds_spent: float | None = None
    job_id: int | None = None  # set when a pre-label job wrote it


class RestoreRequest(StrictModel):
    """POST /api/images/{iid}/history/{version}/restore: saves that revision's rows as a new one."""

    base_version: int = Field(ge=0, le=2**63 - 1)


# ------------------------------------------------------------------------------------------------
# Projects, images, users


class ProjectCreate(StrictModel):
    name: str = Field(min_length=1, max_length=200)
    description: str = Field(default="", max_length=5000)

    _exportable_name = field_validator("name")(_name_text)
    _exportable_description = field_validator("description")(_free_text)


class Project(StrictModel):
    id: int
    name: str
    description: str
    created_at: datetime
    image_count: int = 0
    counts: dict[Status, int] = Field(default_factory=dict)  # images per status
    # The last pre-label job's threshold: the editor shows pre-labels from it (until a labeler sets their
    # own) and an export leaves out untouched pre-labels below it on images nobody has submitted.
    threshold: float = DEFAULT_THRESHOLD
    # The model its predicts and pre-label jobs use (a registry model_version); None: the server's own.
    model_version: str | None = None


class ModelChanges(StrictModel):
    """How much people changed one model version's rows on a project's submitted and reviewed images."""

    model_version: str | None  # None: images labeled without any pre-label
    images: int
    offered: int  # pre-labels shown (from the project's threshold on)
    accepted: int  # kept unchanged
    moved: int  # edited
    deleted: int
    added: int  # drawn by people
    mean_displacement_px: float | None  # of a moved row's vertices from the model's curve
    active_seconds_per_image: float


class Image(StrictModel):
    id: int
    project_id: int
    filename: str
    width: int
    height: int
    sha256: str
    size_bytes: int
    status: Status
    version: int  # current annotation version (0: none)
    created_at: datetime
    held_by: str | None = None  # the labeler working on it, while the hold lasts
    submitted_by: str | None = None  # who submitted it last
    active_seconds: float = 0.0  # the labelers' active time on it, over all their saves


class ImagePage(StrictModel):
    total: int
    items: list[Image]


class User(StrictModel):
    id: int
    name: str
    role: Role
    created_at: datetime
    token_revoked_at: datetime | None = None  # set: the token no longer logs in


class Member(StrictModel):
    """A user's place in one project: what they may do there (admins need none to see every project)."""

    project_id: int
    user: str
    role: Role


class MemberUpdate(StrictModel):
    role: Role = Role.labeler


class UserCreate(StrictModel):
    name: str = Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.@-]+$")
    role: Role = Role.labeler
    projects: list[int] = Field(default_factory=list, max_length=1000)  # member of these, with `role`

    @field_validator("name")
    @classmethod
    def not_only_dots(cls, name: str) -> str:
        # "." and ".." would be path segments in /api/users/{name}/...: no client could reach that user
        if set(name) == {"."}:
            raise ValueError("a name of dots only cannot be used in URLs")
        return name


class NewUser(StrictModel):
    """The one time a token is shown: it is stored only as a hash."""

    user: User
    token: str


# ------------------------------------------------------------------------------------------------
# Fitting and prediction


class FitRequest(StrictModel):
    points: list[Point] = Field(min_length=1, max_length=MAX_POINTS_PER_ROW)
    width: int = Field(gt=0, le=65535)
    height: int = Field(gt=0, le=65535)
    degree: int = Field(default=2, ge=1, le=5)

    _finite = field_validator("points")(RowInput.finite.__func__)


class FitResponse(StrictModel):
    u: list[float]
    v: list[float]
    lambdas: list[float]  # λ of each input point, in input order
    polyline: list[Point]  # the fitted curve resampled evenly, in pixels
    rms_px: float


class SnapRowInput(StrictModel):
    points: list[Point] = Field(min_length=2, max_length=MAX_POINTS_PER_ROW)

    _finite = field_validator("points")(RowInput.finite.__func__)


class SnapRequest(StrictModel):
    """POST /api/images/{iid}/snap: the image's rows as the editor has them, and which of them to move.

    Every row is sent, since each row's room to move is bounded by where the others are.
    """

    rows: list[SnapRowInput] = Field(min_length=1, max_length=MAX_ROWS_PER_IMAGE)
    snap: list[int] | None = Field(default=None, max_length=MAX_ROWS_PER_IMAGE,
                                   description="indices into rows to move (default: all)")


class SnappedRow(StrictModel):
    index: int  # into the request's rows
    points: list[Point]  # editable vertices along the moved row
    u: list[float]
    v: list[float]
    polyline: list[Point]
    evidence: float  # mean plant evidence along the row, 0 (bare soil) to 1
    moved: bool  # False: too few plants near the row to say where it lies
    shift_px: float


class SnapResponse(StrictModel):
    rows: list[SnappedRow]


class RowAtRequest(StrictModel):
    """POST /api/images/{iid}/row_at: where the labeler clicked, in the image's pixels."""

    point: Point

    @field_validator("point")
    @classmethod
    def finite(cls, point: list[float]) -> list[float]:
        if not all(math.isfinite(v) for v in point):
            raise ValueError("must be finite")
        return point


class RowAtResponse(StrictModel):
    """The whole row through a click: the model's best candidate there, moved onto the plants and
    through the click, or a straight row through it when the model has none there."""

    points: list[Point]  # editable vertices along the row
    score: float | None  # the candidate's score (None: the straight fall-back)
    polyline: list[Point]
    evidence: float  # mean plant evidence along the row, 0 (bare soil) to 1


class PredictRequest(StrictModel):
    threshold: float = Field(default=DEFAULT_THRESHOLD, ge=MIN_THRESHOLD, le=1.0)


class PredictedRow(StrictModel):
    u: list[float]
    v: list[float]
    score: float
    polyline: list[Point]
    evidence: float | None = None  # mean plant evidence along a refined row, 0 (bare soil) to 1


class PredictResponse(StrictModel):
    model_version: str
    rows: list[PredictedRow]
    elapsed_ms: float  # the model's time for this image (from the cache: when it was computed)
    cached: bool = False


# ------------------------------------------------------------------------------------------------
# Jobs


class JobStatus(StrEnum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def active(self) -> bool:
        return self in (JobStatus.queued, JobStatus.running)


class PrelabelRequest(StrictModel):
    """What a pre-label job does.

    only_unlabeled: only images nobody and no model has annotated yet; false also refreshes images
    that hold model rows only. overwrite_human: also visit images people have worked on, replacing
    their model rows while keeping every human and edited row as it is (a person's row is never
    overwritten or deleted by a job). threshold: the project's threshold from now on (see Project); the
    job itself stores every row scoring at least MIN_THRESHOLD, with its score, as the editor's own
    pre-labels are, so that the slider shows and hides a job's pre-labels as it does the editor's.
    """

    only_unlabeled: bool = True
    overwrite_human: bool = False
    threshold: float = Field(default=DEFAULT_THRESHOLD, ge=MIN_THRESHOLD, le=1.0)


class Job(StrictModel):
    id: int
    kind: str  # "prelabel"
    project_id: int
    status: JobStatus
    done: int
    total: int
    errors: int
    # Of `done`, the images passed over because people saved them after the job was queued (a job that
    # may not touch human work leaves them alone), so that a finished job accounts for all of `total`.
    skipped: int = 0
    error_messages: list[str] = Field(default_factory=list)  # the last few, "image 12: reason"
    params: PrelabelRequest
    model_version: str | None = None
    created_by: str | None = None
    runner: str | None = None  # the server process that runs it, or ran it last (host:pid:tag)
    created_at: datetime
    updated_at: datetime


# ------------------------------------------------------------------------------------------------
# Health


class Health(StrictModel):
    status: str
    model_version: str
    database: str  # "sqlite" or "postgresql"
    torch_threads: int  # the model's torch thread count (`rowdetr serve --threads`)
    runtime: str | None = None  # what runs the network: "torch" or "onnx" (`--runtime`); None: the classical detector
