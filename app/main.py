"""The FastAPI application: `create_app(settings)` wires the store, the model and the job runner.

Start it with `rowdetr serve` (see app/cli.py), which serves `create_server(settings)`: the app behind
the request guard (app/guard.py: host, credential, origin and size checked before a body is read).
Everything long-lived is made in the lifespan and
kept on `app.state`, so tests can start as many independent servers as they like.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline

from annotations.registry import ModelRegistry
from annotations.store import Store
from annotations.train_jobs import TrainJobStore, TrainRequest
from rowdetr import compiled
from rowdetr.weights import default_checkpoint

from .auth import Authenticator
from .bootstrap import ensure_admin, seed_demo_project
from .config import Settings
from .errors import install_error_handlers
from .guard import RequestGuard
from .jobs import PrelabelRunner
from .ls_backend import PREFIX as LABEL_STUDIO_PREFIX
from .ls_backend import LabelStudioBackend, Options
from .ls_backend import router as label_studio_router
from .model_service import ModelService
from .routes import (
    fit,
    images,
    inspect,
    jobs,
    models,
    projects,
    system,
    training,
    transfer,
    transfer_rules,
    users,
    viser,
)
from .routes.models import register_shipped
from .training import TrainRunner

log = logging.getLogger("rowdetr.server")

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"


def load_model(settings: Settings, store: Store) -> ModelService:
    return ModelService(settings.model_path or default_checkpoint(), store, settings.torch_threads,
                        refine=settings.refine, field_prior=settings.field_prior, runtime=settings.runtime,
                        with_classical=settings.with_classical)


def prelabel_runner(settings: Settings, store: Store, model: ModelService, registry: ModelRegistry) -> PrelabelRunner:
    """The pre-label jobs' runner: on the model's thread, or with its forward passes on Ray (imported only then)."""
    options = {"batch_size": settings.prelabel_batch, "lease_seconds": settings.job_lease_seconds}
    if settings.prelabel_ray is None:
        return PrelabelRunner(store, model, **options)
    from .ray_prelabel import RayPrelabelRunner

    return RayPrelabelRunner(store, model, settings.prelabel_ray or None, registry.path_of, refine=settings.refine,
                             field_prior=settings.field_prior, runtime=settings.runtime,
                             with_classical=settings.with_classical,
                             threads=settings.torch_threads, **options)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.check_secrets()
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        store = Store(settings.database_url, settings.image_dir, max_bytes=settings.max_upload_bytes,
                      max_pixels=settings.max_pixels)
        new_token = ensure_admin(store, settings)
        if new_token:
            # The link's fragment never reaches a server, so no access log or proxy sees the token.
            print(f"admin token (shown once): {new_token}\nlog in: {settings.public_url}/#token={new_token}",
                  flush=True)
        seed_demo_project(store, settings)
        model = load_model(settings, store)
        registry = ModelRegistry(store.engine, settings.data_dir / "models")
        register_shipped(registry, settings.model_path or default_checkpoint(), model.network_version)
        model.use_registry(registry.path_of, registry.active_version)
        train_jobs = TrainJobStore(store.engine)
        trainer = TrainRunner(train_jobs, registry, store, settings.data_dir / "training",
                              lease_seconds=settings.job_lease_seconds)
        app.state.registry, app.state.train_jobs, app.state.trainer = registry, train_jobs, trainer
        runner = prelabel_runner(settings, store, model, registry)
        app.state.settings, app.state.store, app.state.model, app.state.runner = settings, store, model, runner
        app.state.auth = Authenticator(store, idle_seconds=settings.session_idle_seconds,
                                       token_cache_seconds=settings.token_cache_seconds)
        app.state.label_studio = LabelStudioBackend(
            store, model, Options.from_environment(settings.allow_remote), own_url=settings.public_url,
            start_training=lambda pid: trainer.start_job(pid, TrainRequest(base_model_version=model.version_for(pid)),
                                                         "label-studio"))
        # The compiled kernels load from their cache now (or compile, which takes a while, if it is missing
        # or stale), not during a labeler's first fit, save or pre-label.
        compiled.warm_up()
        runner.start()
        trainer.start()
        log.info("serving model %s on %s (%s)", model.model_version, store.kind, settings.data_dir)
        try:
            yield
        finally:
            for view in getattr(app.state, "viser_views", {}).values():
                view.stop()
            trainer.stop()
            runner.stop()
            app.state.label_studio.close()
            model.close()
            store.close()

    # FastAPIOffline: FastAPI whose /docs and /redoc pages load Swagger UI and ReDoc from the installed
    # package instead of a CDN, so the API description works on a field laptop with no internet.
    app = FastAPIOffline(title="RowDetr labeling server", version="0.1.0", lifespan=lifespan,
                         description="Model-assisted crop-row labeling: projects, images, annotations with "
                                     "revisions, pre-label jobs, export and import.")
    install_error_handlers(app)
    # Routes are matched in order, one regular expression after another: the ones called many times a
    # second (fits, the image's own routes) go first.
    for module in (fit, images, system, projects, jobs, users, transfer, transfer_rules, inspect, viser, models,
                   training):
        app.include_router(module.router)
    # Label Studio's ML-backend protocol, for teams labeling there (app/ls_backend.py).
    app.include_router(label_studio_router, prefix=LABEL_STUDIO_PREFIX)

    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def index() -> Response:
        page = STATIC_DIR / "index.html"
        return FileResponse(page) if page.is_file() else RedirectResponse("/docs")

    return app


def create_server(settings: Settings | None = None) -> RequestGuard:
    """What `rowdetr serve` runs: the app behind the request guard."""
    settings = settings or Settings()
    return RequestGuard(create_app(settings), settings)
