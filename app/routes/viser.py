"""The viser view of the model on the user's images, through this server and its login.

`POST /api/images/{iid}/viser` adds the image to the user's own viser view and answers its URL,
`/inspect/viser/`, on this server. viser serves its page and its websocket on a port of its own,
without any login; here it listens on 127.0.0.1 only, and this server passes the page and the
websocket through (`GET /inspect/viser/...`, `WS /inspect/viser/`) for the user whose session or
token the request carries (app/guard.py checks both, and the websocket's Origin). Each user gets a
view of their own, holding only the images they opened, so no one sees another project's image in
the view's chooser, and the view works for a remote browser that cannot reach the server's loopback.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from typing import TYPE_CHECKING

import httpx
from fastapi import APIRouter, HTTPException, Request, Response, WebSocket, status
from pydantic import BaseModel
from starlette.websockets import WebSocketDisconnect

from rowdetr.inference import DEFAULT_THRESHOLD

from ..deps import Id, ImageLabeler, LabelerDep, ModelDep, StoreDep
from .inspect import inspect_frame, require_intermediates

if TYPE_CHECKING:
    from rowdetr.inspect.viser_view import ViserInspector

router = APIRouter(tags=["inspect"])

VIEW_PATH = "/inspect/viser/"
_lock = threading.Lock()


class ViserLaunch(BaseModel):
    url: str  # the user's viser view, on this server
    image: str  # the name the image has in the view's image chooser


def _views(request_or_socket: Request | WebSocket) -> dict[int, ViserInspector]:
    state = request_or_socket.app.state
    if not hasattr(state, "viser_views"):
        state.viser_views = {}
    return state.viser_views


@router.post("/api/images/{iid}/viser", response_model=ViserLaunch,
             responses={409: {"description": "the server's model has no network intermediates (classical)"}})
def launch_viser(iid: Id, request: Request, store: StoreDep, model: ModelDep, access: ImageLabeler) -> ViserLaunch:
    """Add the image to the user's viser view (started on first use, on 127.0.0.1) and give its URL."""
    from rowdetr.inspect.viser_view import FrameCatalog, ViserInspector

    require_intermediates(model)
    name = f"{iid} {access.image.filename}"
    with _lock:
        views = _views(request)
        inspector = views.get(access.user.id)
        if inspector is None:
            inspector = views[access.user.id] = ViserInspector(FrameCatalog(), host="127.0.0.1", port=0)
    inspector.catalog.add(name, lambda: inspect_frame(store, model, iid, DEFAULT_THRESHOLD))
    return ViserLaunch(url=str(request.base_url).rstrip("/") + VIEW_PATH, image=name)


def _inspector_of(views: dict[int, ViserInspector], user_id: int) -> ViserInspector:
    inspector = views.get(user_id)
    if inspector is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "viser: no view yet; open one from an image's Inspect page")
    return inspector


@router.get(VIEW_PATH + "{path:path}", include_in_schema=False)
async def view_file(path: str, request: Request, user: LabelerDep) -> Response:
    """The view's page and files, from the user's viser server on loopback."""
    inspector = _inspector_of(_views(request), user.id)
    async with httpx.AsyncClient(timeout=30) as client:
        upstream = await client.get(f"http://127.0.0.1:{inspector.server.get_port()}/{path}",
                                    headers={"accept-encoding": "identity"})
    media_type = upstream.headers.get("content-type", "application/octet-stream")
    return Response(upstream.content, status_code=upstream.status_code, media_type=media_type,
                    headers={"Cache-Control": "no-store"})


@router.websocket(VIEW_PATH.rstrip("/"))  # the page connects to its own address, less the slash
async def view_socket(socket: WebSocket) -> None:
    """The view's websocket, passed both ways between the browser and the user's viser server."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    user = socket.scope.get("state", {}).get("user")
    inspector = _views(socket).get(user.id) if user is not None else None
    if inspector is None:
        await socket.close(code=4404, reason="no viser view for this user")
        return
    offered = [p.strip() for p in socket.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    async with connect(f"ws://127.0.0.1:{inspector.server.get_port()}", subprotocols=offered or None,
                       max_size=None, compression=None) as upstream:
        await socket.accept(subprotocol=upstream.subprotocol)

        async def to_viser() -> None:
            while True:
                message = await socket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                await upstream.send(message["bytes"] if message.get("bytes") is not None else message["text"])

        async def to_browser() -> None:
            async for message in upstream:
                if isinstance(message, bytes):
                    await socket.send_bytes(message)
                else:
                    await socket.send_text(message)

        tasks = [asyncio.create_task(to_viser()), asyncio.create_task(to_browser())]
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)  # one side left: end the other
        for task in tasks:
            task.cancel()
        for outcome in await asyncio.gather(*tasks, return_exceptions=True):
            if isinstance(outcome, Exception) and not isinstance(outcome, WebSocketDisconnect | ConnectionClosed):
                raise outcome
    with contextlib.suppress(RuntimeError):  # the browser may have gone already
        await socket.close()
