"""A live viser view of the model's intermediates, with a GUI: `rowdetr inspect --viser IMAGES...`.

viser has no 2-D view, so the image is a textured plane and the overlays are 3-D lines and points on
it: pixel (u, v) maps to ((u - W/2) s, (v - H/2) s, -z) with s = 2 / max(W, H), and the camera looks
from -Z with up = -y (image rows run down, as in the image). The GUI:

- image chooser; threshold slider (queries whose score at the chosen stage is below it are hidden);
- stage dropdown: the encoder's proposals or one decoder layer (its curves, PolySampler points,
  offsets and attention points: each layer samples around the curve it started from);
- query selector: all, or one query (then shown whatever its score);
- one checkbox per feature level for the attention points; a point-size scale.

Each browser tab has its own `ClientView` on `client.scene` / `client.gui`: its own state, nothing
shared but the cache of predictions. `point_size` is one per point cloud, so attention points are
bucketed by weight (`WEIGHT_BUCKETS` clouds per level), each bucket's size proportional to its
mid weight. The server binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import re
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from rowdetr.inference import Predictor, decode_image

from .frames import ATTENTION_RADIUS, LEVEL_STRIDES, InspectFrame, curve_points, query_colors

WEIGHT_BUCKETS = 6
OVERLAY_Z = -0.002  # overlays float just in front of the image plane (the camera is at -Z)
CACHE_FRAMES = 16
CAMERA_POSITION = (0.0, 0.0, -1.7)  # the image spans [-1, 1] on its longer side
ALL_QUERIES = "all"
ENCODER_STAGE = "encoder proposals"


def stage_names(num_layers: int) -> list[str]:
    """The stage dropdown's options: the encoder, then each decoder layer (the last is the output)."""
    return [ENCODER_STAGE] + [f"decoder layer {i}" + (" (final)" if i == num_layers - 1 else "")
                              for i in range(num_layers)]


@dataclass(frozen=True)
class StageData:
    """What one stage shows, for every query; sampler and attention are None for the encoder."""

    curves: np.ndarray  # (M, 2, k+1) normalized
    scores: np.ndarray  # (M,)
    sampler_points: np.ndarray | None = None  # (M, S_p, 2) normalized
    sampler_offsets: np.ndarray | None = None  # (M, S_p, N_p, 2)
    attention_locations: np.ndarray | None = None  # (M, heads, L, P, 2)
    attention_weights: np.ndarray | None = None  # (M, heads, L, P)


def stage_data(frame: InspectFrame, stage: int) -> StageData:
    """stage 0 = encoder proposals, stage i >= 1 = decoder layer i - 1."""
    inter = frame.inter
    if stage == 0:
        return StageData(inter.encoder_curves, inter.encoder_scores)
    i = stage - 1
    per_layer = len(inter.layer_attention_weights) == frame.num_layers
    last = i == frame.num_layers - 1
    if not (per_layer or last):
        return StageData(inter.layer_curves[i], inter.layer_scores[i])
    return StageData(
        inter.layer_curves[i], inter.layer_scores[i],
        inter.layer_sampler_points[i] if per_layer else inter.sampler_points,
        inter.layer_sampler_offsets[i] if per_layer else inter.sampler_offsets,
        inter.layer_attention_locations[i] if per_layer else inter.attention_locations,
        inter.layer_attention_weights[i] if per_layer else inter.attention_weights,
    )


class FrameCatalog:
    """The images a view can choose from: name -> a loader giving its `InspectFrame`.

    Frames are loaded on first use and the last `CACHE_FRAMES` kept; loading is serialized, since
    it runs the model. Names can be added while clients are connected (the server does).
    """

    def __init__(self, loaders: dict[str, Callable[[], InspectFrame]] | None = None):
        self._loaders: dict[str, Callable[[], InspectFrame]] = dict(loaders or {})
        self._cache: OrderedDict[str, InspectFrame] = OrderedDict()
        self._lock = threading.Lock()
        self.on_change: list[Callable[[], None]] = []

    def names(self) -> list[str]:
        return list(self._loaders)

    def add(self, name: str, loader: Callable[[], InspectFrame]) -> None:
        is_new = name not in self._loaders
        self._loaders[name] = loader
        if is_new:
            for callback in list(self.on_change):
                callback()

    def get(self, name: str) -> InspectFrame:
        with self._lock:
            if name in self._cache:
                self._cache.move_to_end(name)
                return self._cache[name]
            frame = self._loaders[name]()
            self._cache[name] = frame
            while len(self._cache) > CACHE_FRAMES:
                self._cache.popitem(last=False)
            return frame


class ClientView:
    """One browser tab's GUI and scene. `scene` / `gui` are a client's (or, in tests, the server's)."""

    def __init__(self, scene: viser.SceneApi, gui: viser.GuiApi, catalog: FrameCatalog, threshold: float = 0.5,
                 initial_image: str | None = None):
        self.scene, self.gui, self.catalog = scene, gui, catalog
        names = catalog.names()
        if not names:
            raise ValueError("the catalog has no images")
        self.nodes: dict[str, Any] = {}  # scene name -> handle, for what is shown now
        self._image_shown: str | None = None
        self._render_lock = threading.RLock()
        self.counts: dict[str, int] = {}

        gui.add_markdown("**RowDetr inspector**: curves, PolySampler points and attention points "
                         "(size = attention weight); one colour per query.")
        self.image = gui.add_dropdown("Image", names, initial_value=initial_image or names[-1])
        self.threshold = gui.add_slider("Threshold", min=0.0, max=1.0, step=0.01, initial_value=threshold)
        frame = catalog.get(self.image.value)
        stages = stage_names(frame.num_layers)
        self.stage = gui.add_dropdown("Stage", stages, initial_value=stages[-1])
        self.query = gui.add_dropdown("Query", self._query_options(frame), initial_value=ALL_QUERIES)
        with gui.add_folder("Attention levels"):
            self.levels = [gui.add_checkbox(f"level {level} (stride {stride})", initial_value=True)
                           for level, stride in enumerate(LEVEL_STRIDES)]
        self.show_sampler = gui.add_checkbox("PolySampler points and offsets", initial_value=True)
        self.point_scale = gui.add_slider("Point size", min=0.1, max=5.0, step=0.1, initial_value=1.0)
        self.summary = gui.add_markdown("")

        self.image.on_update(lambda _: self._image_changed())
        for handle in (self.threshold, self.stage, self.query, *self.levels, self.show_sampler, self.point_scale):
            handle.on_update(lambda _: self.render())
        catalog.on_change.append(self._catalog_changed)
        self.render()

    # --------------------------------------------------------------------------------------------
    def _query_options(self, frame: InspectFrame) -> list[str]:
        scores = frame.inter.layer_scores[-1]
        order = np.argsort(-scores, kind="stable")
        return [ALL_QUERIES] + [f"q{q}  ({scores[q]:.2f})" for q in order]

    def selected_query(self) -> int | None:
        match = re.match(r"q(\d+)", self.query.value)
        return int(match.group(1)) if match else None

    def _image_changed(self) -> None:
        frame = self.catalog.get(self.image.value)
        self.query.options = self._query_options(frame)  # resets to "all" when the old one is gone
        self.query.value = ALL_QUERIES
        self.render()

    def _catalog_changed(self) -> None:
        names = self.catalog.names()
        self.image.options = names

    def _set(self, name: str, handle: Any) -> None:
        self.nodes[name] = handle

    # --------------------------------------------------------------------------------------------
    def render(self) -> None:
        """Rebuild the overlays from the GUI state (the image plane only when the image changed)."""
        with self._render_lock:
            frame = self.catalog.get(self.image.value)
            W, H = frame.width, frame.height
            s = 2.0 / max(W, H)

            def world(points_px: np.ndarray, z: float = OVERLAY_Z) -> np.ndarray:
                """(..., 2) pixels -> (..., 3) scene coordinates."""
                xy = (points_px - np.array([W / 2, H / 2], np.float32)) * s
                return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z, np.float32)], axis=-1)

            if self._image_shown != self.image.value:
                self.scene.add_image("/image", frame.image, render_width=W * s, render_height=H * s,
                                     format="jpeg", jpeg_quality=90)
                self._image_shown = self.image.value

            stage = self.stage.options.index(self.stage.value)
            data = stage_data(frame, stage)
            one = self.selected_query()
            shown = (np.array([one]) if one is not None
                     else np.flatnonzero(data.scores >= self.threshold.value)).astype(np.int64)
            colors = query_colors(shown)
            scale_px = frame.scale()
            wanted: dict[str, Callable[[], Any]] = {}

            # Curves: one line-segment node for all shown queries.
            if len(shown):
                pts = world(curve_points(data.curves[shown]) * scale_px)  # (Q, n, 3)
                segments = np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)
                seg_colors = np.repeat(colors, pts.shape[1] - 1, axis=0)[:, None, :].repeat(2, axis=1)
                wanted["/curves"] = lambda: self.scene.add_line_segments(
                    "/curves", segments, seg_colors, thickness=2.5, thickness_units="screen")
            self.counts = {"queries": len(shown), "curves": len(shown), "sampler_points": 0, "attention_points": 0}

            if data.sampler_points is not None and self.show_sampler.value and len(shown):
                sp = world(data.sampler_points[shown] * scale_px, 2 * OVERLAY_Z)  # (Q, S, 3)
                S = sp.shape[1]
                ref = world((data.sampler_points[shown][:, :, None] + data.sampler_offsets[shown]) * scale_px,
                            2 * OVERLAY_Z)  # (Q, S, N_p, 3)
                Np = ref.shape[2]
                sp_flat, sp_colors = sp.reshape(-1, 3), np.repeat(colors, S, axis=0)
                arrows = np.stack([np.repeat(sp[:, :, None], Np, axis=2), ref], axis=3).reshape(-1, 2, 3)
                arrow_colors = np.repeat(colors, S * Np, axis=0)[:, None, :].repeat(2, axis=1)
                size = 0.012 * self.point_scale.value
                wanted["/sampler/points"] = lambda: self.scene.add_point_cloud(
                    "/sampler/points", sp_flat, sp_colors, point_size=size, point_shape="diamond")
                wanted["/sampler/offsets"] = lambda: self.scene.add_line_segments(
                    "/sampler/offsets", arrows, arrow_colors, thickness=1.5, thickness_units="screen")
                self.counts["sampler_points"] = len(sp_flat)

            if data.attention_weights is not None and len(shown):
                locations = world(data.attention_locations[shown] * scale_px, 3 * OVERLAY_Z)  # (Q, h, L, P, 3)
                weights = data.attention_weights[shown]  # (Q, h, L, P)
                Q, heads, L, P = weights.shape
                point_colors = np.repeat(colors, heads * P, axis=0)  # per level: (Q*h*P, 3)
                top = float(weights.max()) or 1.0
                edges = np.linspace(0.0, top, WEIGHT_BUCKETS + 1)
                for level in range(L):
                    if not self.levels[level].value:
                        continue
                    w = weights[:, :, level].reshape(-1)
                    xyz = locations[:, :, level].reshape(-1, 3)
                    bucket = np.clip(np.searchsorted(edges, w, side="right") - 1, 0, WEIGHT_BUCKETS - 1)
                    for b in range(WEIGHT_BUCKETS):
                        picked = bucket == b
                        if not picked.any():
                            continue
                        mid = 0.5 * (edges[b] + edges[b + 1])
                        # diameter in scene units: 2 * weight * ATTENTION_RADIUS * W pixels, as in rerun
                        size = 2.0 * mid * ATTENTION_RADIUS * W * s * self.point_scale.value
                        name = f"/attention/level_{level}/w{b}"
                        wanted[name] = (lambda name=name, p=xyz[picked], c=point_colors[picked], size=size:
                                        self.scene.add_point_cloud(name, p, c, point_size=size,
                                                                   point_shape="circle"))
                        self.counts["attention_points"] += int(picked.sum())

            for name in [n for n in self.nodes if n not in wanted]:
                self.nodes.pop(name).remove()
            for name, make in wanted.items():
                self.nodes[name] = make()  # adding under the same name replaces the node
            stage_name = self.stage.value
            self.summary.content = (
                f"{frame.name}: **{self.counts['queries']}** queries shown at *{stage_name}* "
                f"({'one query' if one is not None else f'score >= {self.threshold.value:.2f}'}), "
                f"{self.counts['attention_points']} attention points.")


class ViserInspector:
    """A viser server whose every client gets its own `ClientView` over a shared `FrameCatalog`."""

    def __init__(self, catalog: FrameCatalog, host: str = "127.0.0.1", port: int = 8080, threshold: float = 0.5,
                 verbose: bool = False):
        self.catalog = catalog
        self.threshold = threshold
        self.server = viser.ViserServer(host=host, port=port, label="RowDetr inspector", verbose=verbose)
        # Look at the image plane from -Z, image rows running down the screen (see the module docstring).
        self.server.initial_camera.up = (0.0, -1.0, 0.0)
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.views: dict[int, ClientView] = {}
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}/"

    def _connect(self, client: viser.ClientHandle) -> None:
        self.views[client.client_id] = ClientView(client.scene, client.gui, self.catalog, self.threshold)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        view = self.views.pop(client.client_id, None)
        if view is not None and view._catalog_changed in self.catalog.on_change:
            self.catalog.on_change.remove(view._catalog_changed)

    def stop(self) -> None:
        self.server.stop()


def image_loader(predictor: Predictor, path: Path, name: str | None = None) -> Callable[[], InspectFrame]:
    """A loader for `FrameCatalog`: decode the file and predict with intermediates, when first shown."""

    def load() -> InspectFrame:
        image = decode_image(path)
        return InspectFrame(name or path.name, image, predictor.predict(image, intermediates=True))

    return load
