"""rerun recordings of the model's view of an image: one image's bytes, or many frames streamed.

Entity layout (pixels of the original image, see `rowdetr.inspect.frames` for the conventions):

    image                      the image (JPEG)
    ground_truth               annotated rows, white (only when the image has them)
    encoder/proposals          the top-M encoder proposals, labeled "q<id> #rank score stride"
    decoder/layer_{i}/rows     every query's curve after decoder layer i, labeled "q<id> score"
    decoder/final/rows         the rows above the threshold (duplicates removed), as the API returns them
    sampler/points             the last layer's PolySampler points (S_p per query)
    sampler/offsets            arrows from each sampler point to its N_p reference points
    attention/level_{l}        the last layer's deformable-attention sampling locations on feature level
                               l (stride 8, 16, 32): M x heads x points each, radius proportional to
                               the attention weight

Every entity carries the query id as class id, and one annotation context at the root gives each
class its colour and name: a query keeps its colour in every view, and selecting a class in the viewer
isolates one query. Attention points go in one entity per level, not per query: one entity per query
makes files several times bigger. Time is the `frame` sequence (0 for a single image); the wall-clock
timeline and recording properties are off, so the same input gives the same file.
"""

from __future__ import annotations

import uuid
from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rowdetr.inference import encode_image
from rowdetr.visualize import GROUND_TRUTH

from .frames import ATTENTION_RADIUS, LEVEL_STRIDES, InspectFrame, curve_points, query_color

APPLICATION_ID = "rowdetr_inspect"
FRAME_TIMELINE = "frame"
JPEG_QUALITY = 90
SAMPLER_RADIUS_UI = 3.5  # PolySampler points, in UI points (constant on screen)


def new_recording(recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream of our own (never the global one): one per request or per CLI run."""
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or uuid.uuid4().hex, send_properties=False)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def make_blueprint(num_layers: int, width: int, height: int, timeline: bool = False) -> rrb.Blueprint:
    """Four views over the image: proposals, per-layer rows (tabs), final rows, sampler and attention.

    Each view's bounds are the image, so a curve that leaves the image does not zoom the view out;
    `timeline`: show the time panel (several frames).
    """
    bounds = rrb.VisualBounds2D(x_range=[0.0, float(width)], y_range=[0.0, float(height)])

    def view(name: str, *contents: str) -> rrb.Spatial2DView:
        return rrb.Spatial2DView(name=name, origin="/", contents=["+ /image", *contents], visual_bounds=bounds)

    layers = [view(f"Decoder layer {i}", f"+ /decoder/layer_{i}/**") for i in range(num_layers)]
    return rrb.Blueprint(
        rrb.Grid(
            view("Encoder proposals (top-M, by rank)", "+ /encoder/**", "+ /ground_truth"),
            rrb.Tabs(*layers, active_tab=num_layers - 1, name="Decoder layers"),
            view("Final rows (above threshold)", "+ /decoder/final/**", "+ /ground_truth"),
            view("PolySampler and attention (last layer)", "+ /sampler/**", "+ /attention/**"),
            grid_columns=2,
        ),
        rrb.TimePanel(state="expanded" if timeline else "collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )


def log_context(rec: rr.RecordingStream, num_queries: int) -> None:
    """Class id = query id: its colour and name, for every entity below the root."""
    classes = [rr.ClassDescription(info=(q, f"query {q}", query_color(q))) for q in range(num_queries)]
    rec.log("/", rr.AnnotationContext(classes), static=True)


def log_frame(rec: rr.RecordingStream, frame: InspectFrame, index: int = 0, queries: np.ndarray | None = None
              ) -> None:
    """Log one image's entities at `frame = index`. queries: ids to include (None: all M).

    Entities that are empty in this frame (no ground truth, no row above threshold) are logged empty,
    so that a scrubbed timeline never shows the previous frame's.
    """
    inter = frame.inter
    shown = np.arange(frame.num_queries) if queries is None else np.asarray(queries, dtype=np.int64)
    keep = set(shown.tolist())
    scale = frame.scale()  # normalized -> pixels
    rec.set_time(FRAME_TIMELINE, sequence=index)

    rec.log("image", rr.EncodedImage(contents=encode_image(frame.image, ".jpg", JPEG_QUALITY), media_type="image/jpeg"))
    rec.log("ground_truth", rr.LineStrips2D([np.asarray(p, np.float32) for p in frame.ground_truth],
                                            colors=GROUND_TRUTH, labels=None))

    scores = inter.encoder_scores
    rank = np.empty(len(scores), dtype=np.int64)
    rank[np.argsort(-scores, kind="stable")] = np.arange(len(scores))
    rec.log("encoder/proposals", rr.LineStrips2D(
        curve_points(inter.encoder_curves[shown]) * scale, class_ids=shown,
        labels=[f"q{q} #{rank[q]} {scores[q]:.2f} s{LEVEL_STRIDES[int(inter.encoder_level[q])]}" for q in shown]))

    for i, (curves, layer_scores) in enumerate(zip(inter.layer_curves, inter.layer_scores, strict=True)):
        rec.log(f"decoder/layer_{i}/rows", rr.LineStrips2D(
            curve_points(curves[shown]) * scale, class_ids=shown,
            labels=[f"q{q} {layer_scores[q]:.2f}" for q in shown]))

    rows = [r for r in frame.prediction.rows if r.query in keep]
    rec.log("decoder/final/rows", rr.LineStrips2D(
        [r.polyline.astype(np.float32) for r in rows], class_ids=[r.query for r in rows],
        labels=[f"q{r.query} {r.score:.2f}" for r in rows]))

    points = inter.sampler_points[shown] * scale  # (Q, S_p, 2)
    offsets = inter.sampler_offsets[shown] * scale  # (Q, S_p, N_p, 2)
    S, Np = offsets.shape[1:3]
    rec.log("sampler/points", rr.Points2D(points.reshape(-1, 2), class_ids=np.repeat(shown, S),
                                          radii=rr.components.Radius.ui_points(SAMPLER_RADIUS_UI), show_labels=False))
    rec.log("sampler/offsets", rr.Arrows2D(
        origins=np.repeat(points[:, :, None, :], Np, axis=2).reshape(-1, 2), vectors=offsets.reshape(-1, 2),
        class_ids=np.repeat(shown, S * Np), show_labels=False))

    locations = inter.attention_locations[shown] * scale  # (Q, heads, L, P, 2)
    weights = inter.attention_weights[shown]  # (Q, heads, L, P)
    Q, heads, L, P = weights.shape
    per_level = heads * P
    for level in range(L):
        w = weights[:, :, level].reshape(-1)
        rec.log(f"attention/level_{level}", rr.Points2D(
            locations[:, :, level].reshape(-1, 2), radii=w * (ATTENTION_RADIUS * frame.width),
            class_ids=np.repeat(shown, per_level), show_labels=False))


def recording_bytes(frame: InspectFrame, queries: np.ndarray | None = None, recording_id: str | None = None
                    ) -> bytes:
    """One image's complete .rrd (blueprint included), built in memory: what the server sends."""
    rec = new_recording(recording_id)
    stream = rr.binary_stream(recording=rec)
    rec.send_recording_name(frame.name)
    rec.send_blueprint(make_blueprint(frame.num_layers, frame.width, frame.height))
    log_context(rec, frame.num_queries)
    log_frame(rec, frame, 0, queries)
    data = stream.read(flush=True)
    rec.disconnect()
    return data or b""


def grpc_url(address: str) -> str:
    """"127.0.0.1:9876" (or a full rerun+http://.../proxy URL) -> the URL `connect_grpc` wants."""
    if "://" in address:
        return address
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"expected HOST:PORT (e.g. 127.0.0.1:9876), got {address!r}")
    return f"rerun+http://{host}:{port}/proxy"


class RecordingWriter:
    """Many frames (images, or a video's frames) on one `frame` timeline: to a .rrd file or a viewer.

    The blueprint and the colours are sent with the first frame, when the image size and the
    model's number of layers and queries are known.
    """

    def __init__(self, path: Path | str | None = None, connect: str | None = None, recording_id: str | None = None,
                 name: str = "rowdetr predict"):
        if (path is None) == (connect is None):
            raise ValueError("give exactly one of path (a .rrd file) and connect (HOST:PORT of a viewer)")
        self.rec = new_recording(recording_id)
        self.count = 0
        if path is not None:
            self.rec.save(path)
        else:
            self.rec.connect_grpc(grpc_url(str(connect)))
        self.rec.send_recording_name(name)

    def write(self, frame: InspectFrame) -> None:
        if self.count == 0:
            self.rec.send_blueprint(make_blueprint(frame.num_layers, frame.width, frame.height, timeline=True))
            log_context(self.rec, frame.num_queries)
        log_frame(self.rec, frame, self.count)
        self.count += 1

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
