"""RowDetr as a Label Studio ML backend: `/health`, `/setup`, `/predict` and `/webhook`.

Label Studio gives `/health` 1 s and `/setup` 3 s and calls both before every prediction run, so neither
touches the model: it was loaded when the server started. `/predict` answers one entry per task, in task
order; a task whose image cannot be fetched or read gets an entry with an `error` and no `result`, which
Label Studio skips, so one bad image never shifts the other tasks' predictions. Predictions run on the
server's model thread (app.model_service): a task whose image is one this server serves is answered from
the prediction cache, like the editor's own predict.

Images are fetched by URL, or for Label Studio's uploads (`/data/upload/...`) from the `hostname` that
`/setup` gave, with its `access_token`. Only loopback hosts by default (images and Label Studio itself):
the backend fetches whatever a task or a /setup names, so a wider list (`ROWDETR_LS_IMAGE_HOSTS`) is a
choice of the operator.

`/webhook` answers at once and queues the work: an ANNOTATION_CREATED/UPDATED pulls that annotation (and
its task's image) from Label Studio's API into a project of ours named "Label Studio <id>"; START_TRAINING,
or every `ROWDETR_LS_TRAIN_EVERY` pulled annotations, starts a training job on that project (app.training).
The model it makes is registered; once a reviewer activates it for the project, `/predict` for that Label
Studio project uses it. The backend alone (`rowdetr ls-backend`) has no trainer: it answers 501.

Basic auth is optional (`ROWDETR_LS_USER`, `ROWDETR_LS_PASSWORD`); a server listening beyond loopback
refuses Label Studio's calls without it.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import os
import re
import secrets
from collections import Counter
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Annotated, Any
from urllib.parse import urljoin, urlparse

import httpx
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request, status
from fastapi.responses import JSONResponse
from fastapi.security import HTTPBasic, HTTPBasicCredentials
from pydantic import BaseModel, ConfigDict, Field

from annotations import label_studio
from annotations.images import ImageRejected, inspect_image
from annotations.rows import make_rows
from annotations.schemas import DEFAULT_THRESHOLD, Image, PredictResponse, ProjectCreate, RowInput, Status
from annotations.store import NotFound, Store

from .jobs import model_rows
from .model_service import ModelService

log = logging.getLogger("rowdetr.label_studio")

PREFIX = "/ls"  # where `rowdetr serve` mounts the backend
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
FETCH_TIMEOUT_S = 30.0
MAX_IMAGE_BYTES = 50 * 2**20
FETCHES_AT_ONCE = 4
OWN_IMAGE_PATH = re.compile(r"/api/images/(\d+)/file(?:/[0-9a-f]{64})?")
NO_TRAINER = ("training runs in `rowdetr serve`, which mounts this backend under /ls; the backend alone "
              "(`rowdetr ls-backend`) only collects the annotations in a RowDetr project ('Label Studio <id>')")


@dataclass
class Options:
    """How the backend behaves; `from_environment()` reads what an operator sets."""

    threshold: float = DEFAULT_THRESHOLD  # rows scoring less are not sent as regions
    basic_auth: tuple[str, str] | None = None
    image_hosts: tuple[str, ...] = LOOPBACK_NAMES  # hosts task images may be fetched from; "*": any
    remote: bool = False  # the server listens beyond loopback: basic auth is then required
    train_every: int | None = None  # start a training job after this many pulled annotations (None: on request)

    @classmethod
    def from_environment(cls, remote: bool = False) -> Options:
        user, password = os.environ.get("ROWDETR_LS_USER"), os.environ.get("ROWDETR_LS_PASSWORD")
        hosts = tuple(h.strip().lower() for h in os.environ.get("ROWDETR_LS_IMAGE_HOSTS", "").split(",") if h.strip())
        every = os.environ.get("ROWDETR_LS_TRAIN_EVERY", "").strip()
        if every and not (every.isdigit() and int(every) > 0):
            raise ValueError(f"ROWDETR_LS_TRAIN_EVERY={every!r}: must be a whole number of at least 1")
        return cls(basic_auth=(user, password) if user and password else None,
                   image_hosts=LOOPBACK_NAMES + hosts, remote=remote, train_every=int(every) if every else None)


@dataclass
class Connection:
    """What `/setup` told us about one Label Studio project: where Label Studio is, and its token."""

    hostname: str | None
    access_token: str | None


class ImageUnavailable(Exception):  # noqa: N818
    """A task's image that cannot be fetched or read; the message says which and why."""


@dataclass
class LabelStudioBackend:
    """The backend's state: the model and store it shares with the server, and what each /setup said."""

    store: Store
    model: ModelService
    options: Options
    own_url: str | None = None  # our server's address: task images on it are predicted from the cache
    connections: dict[str, Connection] = field(default_factory=dict)  # Label Studio project id -> connection
    # One worker: pulled annotations are saved one after another, in the order Label Studio sent them.
    queue: ThreadPoolExecutor = field(default_factory=lambda: ThreadPoolExecutor(1, thread_name_prefix="ls-pull"))
    # Starts a training job on one of our projects (the server's trainer); None: the backend runs alone.
    start_training: Callable[[int], Any] | None = None
    pulled_since_training: Counter = field(default_factory=Counter)  # Label Studio project id -> annotations

    def close(self) -> None:
        self.queue.shutdown(wait=True)

    # --- images

    def own_image_id(self, reference: str) -> int | None:
        if self.own_url is None:
            return None
        url, own = urlparse(reference), urlparse(self.own_url)
        match = OWN_IMAGE_PATH.fullmatch(url.path)
        return int(match.group(1)) if match and url.netloc == own.netloc else None

    async def fetch(self, reference: str, connection: Connection | None) -> bytes:
        """The bytes of a task's image: a URL on an allowed host, or a path on the Label Studio that set us up."""
        headers = {}
        if reference.startswith("/"):
            if connection is None or not connection.hostname:
                raise ImageUnavailable(f"{reference!r} is a path on Label Studio, but no /setup gave its address")
            url = urljoin(connection.hostname.rstrip("/") + "/", reference.lstrip("/"))
            if connection.access_token:
                headers["Authorization"] = f"Token {connection.access_token}"
        else:
            url = reference
        parsed = urlparse(url)
        if parsed.scheme not in ("http", "https") or not parsed.hostname:
            raise ImageUnavailable(f"{reference!r} is not an http(s) URL or a Label Studio path")
        if not self._allowed_host(parsed.hostname):
            raise ImageUnavailable(f"{reference!r}: host {parsed.hostname} is not allowed (loopback only, unless "
                                   f"named in ROWDETR_LS_IMAGE_HOSTS)")
        try:
            async with httpx.AsyncClient(timeout=FETCH_TIMEOUT_S) as client, \
                    client.stream("GET", url, headers=headers) as response:
                if response.status_code != 200:
                    raise ImageUnavailable(f"{reference!r}: answered {response.status_code}")
                data = bytearray()
                async for chunk in response.aiter_bytes():
                    data += chunk
                    if len(data) > MAX_IMAGE_BYTES:
                        raise ImageUnavailable(f"{reference!r}: larger than {MAX_IMAGE_BYTES // 2**20} MB")
                return bytes(data)
        except httpx.HTTPError as error:
            raise ImageUnavailable(f"{reference!r}: {type(error).__name__}: {error}") from None

    def _allowed_host(self, host: str) -> bool:
        if "*" in self.options.image_hosts or host.lower() in self.options.image_hosts:
            return True
        try:
            return ipaddress.ip_address(host).is_loopback
        except ValueError:
            return False

    # --- predictions

    async def predict_task(self, task: LsTask, connection: Connection | None, control: label_studio.Control,
                           fetches: asyncio.Semaphore, our_project: int | None = None) -> dict[str, Any]:
        """One task's prediction entry, or `{"error": ...}` (no result: Label Studio skips it)."""
        reference = task.data.get(control.data_key)
        try:
            if not isinstance(reference, str) or not reference:
                raise ImageUnavailable(f"data.{control.data_key} must be the image's URL or path")
            own = self.own_image_id(reference)
            if own is not None:
                prediction, width, height = await self._predict_own(own, our_project)
            else:
                async with fetches:
                    data = await self.fetch(reference, connection)
                prediction, width, height = await self._predict_bytes(reference, data, our_project)
        except ImageUnavailable as error:
            log.warning("Label Studio task %s: %s", task.id, error)
            return {"error": f"task {task.id}: {error}"}
        rows = model_rows(prediction, self.options.threshold)
        return {"result": label_studio.rows_result(rows, width, height, control),
                "score": label_studio.prediction_score(rows), "model_version": prediction.model_version}

    async def _predict_own(self, image_id: int, our_project: int | None) -> tuple[PredictResponse, int, int]:
        try:
            image = await asyncio.to_thread(self.store.get_image, image_id)
            prediction = await self.model.predict_image(image_id, our_project or image.project_id)
            return prediction, image.width, image.height
        except NotFound:
            raise ImageUnavailable(f"image {image_id} is not on this server") from None

    async def _predict_bytes(self, reference: str, data: bytes, our_project: int | None
                             ) -> tuple[PredictResponse, int, int]:
        try:
            info = await asyncio.to_thread(inspect_image, data, MAX_IMAGE_BYTES)
        except ImageRejected as error:
            raise ImageUnavailable(f"{reference!r} is not an image we can read: {error.reason}") from None
        version = None if our_project is None else self.model.version_for(our_project)
        return await asyncio.wrap_future(self.model.predict_bytes(data, version)), info.width, info.height

    # --- annotations pulled from Label Studio

    def pull(self, project_id: str, annotation_id: int, task_id: int) -> None:
        """Queued by the webhook: Label Studio's annotation into our project, as a new revision of its image."""
        connection = self.connections.get(project_id)
        if connection is None or not connection.hostname:
            log.warning("Label Studio project %s: annotation %d not pulled, no /setup gave its address",
                        project_id, annotation_id)
            return
        if not self._allowed_host(urlparse(connection.hostname).hostname or ""):
            log.warning("Label Studio project %s: annotation %d not pulled, %s is not an allowed host (loopback "
                        "only, unless named in ROWDETR_LS_IMAGE_HOSTS)", project_id, annotation_id,
                        connection.hostname)
            return
        try:
            self._pull(project_id, connection, annotation_id, task_id)
        except Exception:  # a background job: the log is where it can say what went wrong
            log.exception("Label Studio project %s: annotation %d could not be pulled", project_id, annotation_id)

    def _pull(self, project_id: str, connection: Connection, annotation_id: int, task_id: int) -> None:
        headers = {"Authorization": f"Token {connection.access_token}"} if connection.access_token else {}
        base = connection.hostname.rstrip("/") if connection.hostname else ""
        with httpx.Client(base_url=base, headers=headers, timeout=FETCH_TIMEOUT_S) as client:
            annotation = client.get(f"/api/annotations/{annotation_id}").raise_for_status().json()
            task = client.get(f"/api/tasks/{task_id}").raise_for_status().json()
        read = label_studio.read_task({"data": task["data"], "file_upload": task.get("file_upload"),
                                       "annotations": [annotation]}, f"task {task_id}")
        pid = self._our_project(project_id)
        image = self._our_image(pid, read.filename, task["data"].get("image"), connection)
        inputs = [RowInput(**fields) for _, fields in read.rows]
        rows = make_rows(inputs, image.width, image.height) if inputs else []
        current = self.store.get_annotation(image.id)
        self.store.save_annotation(image.id, current.version, rows, Status.submitted, "label-studio",
                                   comment=f"Label Studio annotation {annotation_id}")
        log.info("Label Studio project %s: annotation %d saved on image %d (%d rows)", project_id,
                 annotation_id, image.id, len(rows))
        self.pulled_since_training[project_id] += 1
        every = self.options.train_every
        if every is not None and self.start_training is not None and self.pulled_since_training[project_id] >= every:
            self.train(project_id)

    def train(self, project_id: str) -> None:
        """Queued by START_TRAINING (or the annotation count): a training job on our project of it."""
        self.pulled_since_training[project_id] = 0
        pid = self._our_project(project_id)
        try:
            job = self.start_training(pid)
        except Exception as error:  # too few labeled images, a job already running: the log says which
            log.warning("Label Studio project %s: no training started: %s", project_id, error)
            return
        log.info("Label Studio project %s: training job %s started on project %d", project_id, job.id, pid)

    def model_version_for(self, our_project: int | None) -> str:
        """What Label Studio is told predicts for it (a new version makes it predict its tasks again)."""
        if our_project is None:
            return self.model.model_version
        return self.model.prediction_version(self.model.version_for(our_project))

    def our_project_id(self, project_id: str) -> int | None:
        """Our project of a Label Studio project, if its annotations made one: its active model predicts for it."""
        return self.store.project_id_named(our_project_name(project_id))

    def _our_project(self, project_id: str) -> int:
        found = self.our_project_id(project_id)
        if found is not None:
            return found
        return self.store.create_project(ProjectCreate(name=our_project_name(project_id),
                                                       description="annotations pulled from Label Studio's webhook")).id

    def _our_image(self, pid: int, filename: str, reference: object, connection: Connection) -> Image:
        page = self.store.list_images(pid, None, limit=100_000)
        for image in page.items:
            if image.filename == filename:
                return image
        if not isinstance(reference, str):
            raise ImageUnavailable(f"task image {reference!r} is not a URL or path")
        own = self.own_image_id(reference)  # an image of ours, linked by our export: copied, not fetched
        if own is not None:
            data = self.store.image_file(own).read_bytes()
        else:
            data = asyncio.run(self.fetch(reference, connection))
        return self.store.add_image(pid, filename, data)


# ------------------------------------------------------------------------------------------------
# The protocol's bodies (Label Studio sends more fields than these; the others are ignored)


class _LabelStudioBody(BaseModel):
    model_config = ConfigDict(extra="ignore", populate_by_name=True)


class SetupRequest(_LabelStudioBody):
    project: str = Field(max_length=200)
    label_schema: str | None = Field(default=None, alias="schema")
    hostname: str | None = Field(default=None, max_length=2000)
    access_token: str | None = Field(default=None, max_length=500)


class LsTask(_LabelStudioBody):
    id: int
    data: dict[str, Any]


class PredictRequest(_LabelStudioBody):
    tasks: list[LsTask] = Field(max_length=10_000)
    project: str | None = Field(default=None, max_length=200)
    label_config: str | None = None


class WebhookEvent(_LabelStudioBody):
    action: str = Field(max_length=100)
    project: dict[str, Any] | None = None
    annotation: dict[str, Any] | None = None
    task: dict[str, Any] | None = None


class TrainEvent(_LabelStudioBody):
    """POST /train, Label Studio's older way to start training (the webhook's START_TRAINING is the newer)."""

    project: str | int | None = None


def our_project_name(project_id: str) -> str:
    """The RowDetr project a Label Studio project's annotations are collected in."""
    return f"Label Studio {project_id}"


def project_key(project: str | int | None) -> str:
    """Label Studio names a project "<id>.<created unix time>" in /setup and /predict, and by id elsewhere."""
    return str(project).split(".", 1)[0] if project is not None else ""


# ------------------------------------------------------------------------------------------------
# Routes

_basic = HTTPBasic(auto_error=False)


def backend_of(request: Request) -> LabelStudioBackend:
    return request.app.state.label_studio


def check_access(request: Request, credentials: Annotated[HTTPBasicCredentials | None, Depends(_basic)]) -> None:
    options = backend_of(request).options
    if options.basic_auth is None:
        if options.remote:
            raise HTTPException(status.HTTP_403_FORBIDDEN, "authorization: this server listens beyond loopback; "
                                                           "set ROWDETR_LS_USER and ROWDETR_LS_PASSWORD")
        return
    user, password = options.basic_auth
    if credentials is None or not (secrets.compare_digest(credentials.username.encode(), user.encode())
                                   and secrets.compare_digest(credentials.password.encode(), password.encode())):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "authorization: wrong or missing basic-auth user/password",
                            headers={"WWW-Authenticate": "Basic"})


Backend = Annotated[LabelStudioBackend, Depends(backend_of)]
router = APIRouter(tags=["label-studio"], dependencies=[Depends(check_access)])


@router.get("/health")
@router.get("/")
async def health(backend: Backend) -> dict[str, str]:
    return {"status": "UP", "model_class": "RowDetr", "model_version": backend.model.model_version}


@router.post("/setup")
async def setup(body: SetupRequest, backend: Backend) -> dict[str, str]:
    """Remembers where this project's Label Studio is; loads nothing (Label Studio waits 3 s at most)."""
    backend.connections[project_key(body.project)] = Connection(body.hostname, body.access_token)
    ours = await asyncio.to_thread(backend.our_project_id, project_key(body.project))
    return {"model_version": backend.model_version_for(ours)}


@router.post("/predict")
async def predict(body: PredictRequest, backend: Backend) -> dict[str, Any]:
    control = label_studio.control_of(body.label_config)
    connection = backend.connections.get(project_key(body.project))
    fetches = asyncio.Semaphore(FETCHES_AT_ONCE)
    # A model trained on this Label Studio project's annotations predicts for it once a reviewer activated it.
    ours = await asyncio.to_thread(backend.our_project_id, project_key(body.project))
    results = await asyncio.gather(*(backend.predict_task(task, connection, control, fetches, ours)
                                     for task in body.tasks))
    return {"results": list(results), "model_version": backend.model_version_for(ours)}


def _start_training(backend: LabelStudioBackend, project: str) -> JSONResponse:
    if backend.start_training is None:
        return JSONResponse({"status": "not available", "detail": NO_TRAINER}, status.HTTP_501_NOT_IMPLEMENTED)
    backend.queue.submit(backend.train, project)  # after the pulls queued before it
    return JSONResponse({"status": "training queued"}, status.HTTP_200_OK)


@router.post("/train")
async def train(body: TrainEvent, backend: Backend) -> JSONResponse:
    """Training on the annotations the webhook collected (the body's copy of them is not needed)."""
    return _start_training(backend, project_key(body.project))


@router.post("/webhook")
async def webhook(body: WebhookEvent, backend: Backend) -> JSONResponse:
    """Answers at once (Label Studio waits 1 s): the pull runs on the backend's own worker thread."""
    project = project_key((body.project or {}).get("id"))
    if body.action in ("ANNOTATION_CREATED", "ANNOTATION_UPDATED"):
        annotation_id = (body.annotation or {}).get("id")
        task_id = (body.task or {}).get("id") or (body.annotation or {}).get("task")
        if not isinstance(annotation_id, int) or not isinstance(task_id, int):
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, "annotation.id and task.id: must be integers")
        backend.queue.submit(backend.pull, project, annotation_id, task_id)
        return JSONResponse({"status": "queued"}, status.HTTP_200_OK)
    if body.action == "START_TRAINING":
        return _start_training(backend, project)
    return JSONResponse({"status": "ignored", "action": body.action}, status.HTTP_200_OK)


# ------------------------------------------------------------------------------------------------
# `rowdetr ls-backend`: the backend alone


def create_ls_app(settings: Any, options: Options) -> FastAPI:
    """The backend at the root of its own app (Label Studio is given http://host:port), with its own store
    and model; `rowdetr serve` mounts `router` under PREFIX instead and shares the server's."""
    from .errors import install_error_handlers
    from .main import load_model

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        store = Store(settings.database_url, settings.image_dir, max_bytes=settings.max_upload_bytes,
                      max_pixels=settings.max_pixels)
        model = load_model(settings, store)
        app.state.label_studio = LabelStudioBackend(store, model, options)
        log.info("Label Studio backend: model %s", model.model_version)
        try:
            yield
        finally:
            app.state.label_studio.close()
            model.close()
            store.close()

    app = FastAPI(title="RowDetr ML backend for Label Studio", lifespan=lifespan)
    install_error_handlers(app)
    app.include_router(router)
    return app

