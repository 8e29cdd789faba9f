"""Inspecting the model on one image: a rerun recording, the rerun web viewer's files, a viser view.

- `GET /api/images/{iid}/inspect.rrd?threshold=&queries=`: the image's recording (see
  rowdetr.inspect.recording for the entities), built per request in memory (one RecordingStream
  each); not cached, since it is only built when someone looks.
- `GET /inspect/viewer/{file}`: the rerun web viewer, from the installed rerun-sdk's own files (see
  rowdetr.inspect.viewer_assets); public like /static, since they are the package's files.
  static/inspect.html shows it in an iframe: `/inspect/viewer/index.html?url=<rrd url>&renderer=webgl`.
- The viser view of an image is app/routes/viser.py's.

Forward passes go to the model's own thread, like every other prediction of the server.
"""

from __future__ import annotations

from typing import Annotated, TypeVar

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import FileResponse, Response

from annotations.store import Store
from rowdetr.inference import DEFAULT_THRESHOLD, Prediction, decode_image
from rowdetr.inspect.frames import InspectFrame, QuerySelectionError, parse_queries
from rowdetr.predictors import intermediates_refusal

from ..deps import Id, ImageLabeler, ModelDep, StoreDep
from ..model_service import ModelService

router = APIRouter(tags=["inspect"])

RRD_MEDIA_TYPE = "application/octet-stream"
VIEWER_MEDIA_TYPES = {"index.html": "text/html; charset=utf-8", "re_viewer.js": "text/javascript",
                      "re_viewer_bg.wasm": "application/wasm", "favicon.ico": "image/x-icon",
                      "apple-touch-icon.png": "image/png", "sw.js": "text/javascript"}
T = TypeVar("T")


def require_intermediates(model: ModelService) -> None:
    """409 when the server's model has no network inside to show (the classical detector), before any work."""
    reason = intermediates_refusal(model.predictor)
    if reason is not None:
        raise HTTPException(status.HTTP_409_CONFLICT,
                            f"model: {reason}; inspecting needs a server started with a network checkpoint")


def inspect_frame(store: Store, model: ModelService, iid: int, threshold: float) -> InspectFrame:
    """The stored image, predicted with intermediates, with its annotated rows as ground truth."""
    image = store.get_image(iid)
    pixels = decode_image(store.image_file(iid).read_bytes())
    prediction: Prediction = model.run(model.predictor.predict, pixels, threshold, True)
    rows = store.get_annotation(iid).rows
    ground_truth = [np.asarray(row.points, dtype=np.float32) for row in rows if len(row.points) >= 2]
    return InspectFrame(f"{iid} {image.filename}", pixels, prediction, ground_truth)


@router.get("/api/images/{iid}/inspect.rrd", response_class=Response,
            responses={200: {"content": {RRD_MEDIA_TYPE: {}}, "description": "a rerun recording (.rrd)"},
                       409: {"description": "the server's model has no network intermediates (classical)"}})
def inspect_recording(
    iid: Id, store: StoreDep, model: ModelDep, _: ImageLabeler,
    threshold: Annotated[float, Query(ge=0.0, le=1.0, description="final rows scoring at least this")]
    = DEFAULT_THRESHOLD,
    queries: Annotated[str | None, Query(description="comma-separated query ids to include (default: all)")]
    = None,
) -> Response:
    """One image's rerun recording: proposals, every decoder layer, PolySampler and attention points."""
    from rowdetr.inspect.recording import recording_bytes

    require_intermediates(model)
    try:
        selected = parse_queries(queries, model.predictor.config.num_queries)
    except QuerySelectionError as error:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, f"queries: {error}") from None
    frame = inspect_frame(store, model, iid, threshold)
    data = recording_bytes(frame, selected, recording_id=f"image-{iid}")
    return Response(data, media_type=RRD_MEDIA_TYPE, headers={
        "Cache-Control": "private, no-store", "Content-Disposition": f'inline; filename="image-{iid}.rrd"'})


@router.get("/inspect/viewer/{name}", include_in_schema=False)
def viewer_file(name: str, request: Request) -> FileResponse:
    """The rerun web viewer's files; the JS and Wasm gzipped for clients that accept it."""
    from rowdetr.inspect.viewer_assets import GZIPPED, ViewerAssetsError, viewer_dir

    if name not in VIEWER_MEDIA_TYPES:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"{name}: not a file of the rerun web viewer")
    try:
        folder = viewer_dir()
    except ViewerAssetsError as error:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(error)) from error
    path = folder / name
    headers = {"Cache-Control": "no-cache"}  # revalidated (ETag): a new rerun-sdk brings new files
    if name in GZIPPED and "gzip" in request.headers.get("accept-encoding", "").lower():
        # the viewer's loader reads rerun-final-length for its progress bar (the uncompressed size)
        headers.update({"Content-Encoding": "gzip", "Vary": "Accept-Encoding",
                        "rerun-final-length": str(path.stat().st_size)})
        return FileResponse(folder / f"{name}.gz", media_type=VIEWER_MEDIA_TYPES[name], headers=headers)
    return FileResponse(path, media_type=VIEWER_MEDIA_TYPES[name], headers=headers)
