"""Exact ground truth: each row's planting line, projected and cut to what can be labelled.

A row is sampled densely along t (denser near the camera, where a metre spans many pixels), every
sample is an exact projection, and the row is kept from the camera end while it is
  - in front of the camera and within `max_gt_distance_m` on the ground,
  - at least `horizon_margin_px` below the horizon,
  - at least `min_row_separation_px` from both neighbouring rows (perpendicular to the row in the
    image): beyond that a labeller could not tell the rows apart either.
  - where its plants grow: from the row's start (rows may begin ahead of the camera), and only for
    rows that were sown (tramlines are not),
  - while it climbs the image (a row bending back towards the camera stops where it turns).
The kept part is clipped to [0, W-1] × [0, H-1], with the crossing point of the border interpolated on
the segment that crosses it, and resampled at even image arc length. Rows left with fewer than 4 dense
samples or less than `min_row_extent_px` of vertical extent are dropped. Between dense samples the
polyline is linear; samples are about a pixel apart or closer, which keeps label points within a few
hundredths of a pixel of the exact projected curve (tests check this by back-projection).
"""

from __future__ import annotations

import math

import numpy as np

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.synthetic.scene import RowField, SceneParams, nearest_ground_t
from rowdetr.geometry import clip_polyline

_DENSE_SAMPLES = 400
_POINT_STEP_PX = 12.0  # output points per row: one per this many pixels (at 640 px width) ...
_MIN_POINTS, _MAX_POINTS = 8, 48  # ... within these bounds
_MIN_DEPTH_M = 0.05


def near_parameter(camera: PinholeCamera) -> float:
    """Where rows are first sampled: just in front of the camera, or nearer where the image shows
    ground closer than that (steep views, whose bottom edge may look behind the camera's foot)."""
    h = camera.height_m
    return min(0.1 * h, nearest_ground_t(camera) - 0.05 * h)


def dense_parameters(
    camera: PinholeCamera, t_far: float, count: int = _DENSE_SAMPLES, t_near: float | None = None
) -> np.ndarray:
    """Row parameters t (count,) from t_near (default `near_parameter`) to t_far, evenly spaced in
    1/(t + h): roughly even in image rows, since a ground point's angle below the horizon goes as
    h / distance."""
    h = camera.height_m
    t_near = near_parameter(camera) if t_near is None else t_near
    inv = np.linspace(1.0 / (t_near + h), 1.0 / (t_far + h), count)
    return 1.0 / inv - h


def _first_run(mask: np.ndarray) -> tuple[int, int] | None:
    """[start, stop) of the first run of True in a 1-D mask, or None."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return None
    start = int(idx[0])
    off = np.flatnonzero(~mask[start:])
    stop = start + int(off[0]) if off.size else mask.size
    return start, stop


def resample_polyline(points: np.ndarray, count: int) -> np.ndarray:
    """`count` points (count, 2) at even arc length along a polyline, keeping both ends exactly."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 0])  # np.interp needs increasing abscissae
    cum, pts = cum[keep], points[keep]
    target = np.linspace(0.0, cum[-1], count)
    out = np.stack([np.interp(target, cum, pts[:, 0]), np.interp(target, cum, pts[:, 1])], axis=-1)
    out[0], out[-1] = pts[0], pts[-1]
    return out


def _separation_ok(uv: np.ndarray, depth: np.ndarray, min_px: float, grown: np.ndarray) -> np.ndarray:
    """(rows, n) mask: both neighbouring rows (same t) are at least min_px away, measured perpendicular
    to this row's image tangent. The first and last row lack a neighbour, and a neighbour whose plants
    have not begun yet (grown False) is no neighbour there: that side counts as clear."""
    tangent = np.gradient(uv, axis=1)  # (rows, n, 2)
    tangent /= np.maximum(np.hypot(tangent[..., 0], tangent[..., 1]), 1e-12)[..., None]
    delta = uv[1:] - uv[:-1]  # (rows-1, n, 2): from row k to row k+1
    ok = np.ones(depth.shape, dtype=bool)
    for this, other in ((slice(0, -1), slice(1, None)), (slice(1, None), slice(0, -1))):
        t = tangent[this]
        sep = t[..., 0] * delta[..., 1] - t[..., 1] * delta[..., 0]
        ok[this] &= (np.abs(sep) >= min_px) | (depth[other] <= _MIN_DEPTH_M) | ~grown[other]
    return ok


def ground_truth_rows(camera: PinholeCamera, scene: SceneParams, height_m: float = 0.0) -> list[np.ndarray]:
    """Every labellable row as (n, 2) float64 pixels [x, y], ordered from the camera end, left to right.

    Rows are returned in increasing lateral offset, which is left to right in the image because the
    camera looks along the rows (yaw of a few degrees). The line is the planting line, or with
    `height_m` the line that far above it: plants with height show their row's centre line there, on
    a row that leans in the image beside the planting line (both meet at the vanishing point).
    """
    field = RowField(scene)
    t_far = scene.max_gt_distance_m + 1.0
    starts = np.asarray(scene.row_starts_m, dtype=np.float64) if scene.row_starts_m else None

    def valid_points(ground: np.ndarray, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        return _labellable(camera, scene, ground, uv, depth)

    def sample(t: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ground = field.points_3d(camera, t, field.offsets[rows], height_m)  # (rows, n, 3)
        uv, depth = camera.project(ground)  # (rows, n, 2), (rows, n)
        grown = np.ones(depth.shape, dtype=bool) if starts is None else t[None, :] >= starts[rows, None]
        return uv, depth, valid_points(ground, uv, depth) & grown, grown

    # A coarse pass finds the rows that come near the image; only those (and their neighbours, for
    # the separation test) are sampled densely. Unsown rows are no rows at all.
    unsown = set(scene.unsown_rows)
    all_rows = np.array([k for k in range(len(field.offsets)) if k not in unsown], dtype=np.int64)
    uv, _, valid, _ = sample(dense_parameters(camera, t_far, 96), all_rows)
    margin = 0.1 * max(camera.width, camera.height)
    near_image = (
        valid
        & (uv[..., 0] > -margin)
        & (uv[..., 0] < camera.width + margin)
        & (uv[..., 1] > -margin)
        & (uv[..., 1] < camera.height + margin)
    ).any(axis=1)
    candidates = np.flatnonzero(near_image)
    if candidates.size == 0:
        return []
    lo, hi = max(0, int(candidates[0]) - 1), min(len(all_rows), int(candidates[-1]) + 2)
    t = dense_parameters(camera, t_far)
    uv, depth, valid, grown = sample(t, all_rows[lo:hi])
    valid &= _separation_ok(uv, depth, scene.min_row_separation_px, grown)
    scale = camera.width / 640.0
    rows: list[np.ndarray] = []
    for k in candidates - lo:
        run = _first_run(valid[k])
        if run is None or run[1] - run[0] < 2:
            continue
        line = uv[k, run[0] : run[1]]
        climbing = np.flatnonzero(np.diff(line[:, 1]) >= 0)  # the row turns back towards the camera
        if climbing.size:
            line = line[: int(climbing[0]) + 1]
        row = int(all_rows[lo + k])
        if starts is not None and run[0] > 0 and t[run[0] - 1] < starts[row]:
            line = _from_start(camera, scene, field, row, float(starts[row]), line, height_m)
        piece = clip_polyline(line, camera.width, camera.height)
        if piece is None or len(piece) < 4:
            continue
        if piece[:, 1].max() - piece[:, 1].min() < scene.min_row_extent_px:
            continue
        length = float(np.linalg.norm(np.diff(piece, axis=0), axis=1).sum())
        count = int(np.clip(math.ceil(length / (_POINT_STEP_PX * scale)) + 1, _MIN_POINTS, _MAX_POINTS))
        rows.append(resample_polyline(piece, count))
    return rows


def _labellable(
    camera: PinholeCamera, scene: SceneParams, ground: np.ndarray, uv: np.ndarray, depth: np.ndarray
) -> np.ndarray:
    """Mask of row points (ground (..., 3), their pixels and depths) in front of the camera, within
    the ground-truth distance and clear of the horizon."""
    foot = camera.center[:2]
    return (
        (depth > _MIN_DEPTH_M)
        & (np.hypot(ground[..., 0] - foot[0], ground[..., 1] - foot[1]) <= scene.max_gt_distance_m)
        & (camera.below_horizon_px(uv) >= scene.horizon_margin_px)
    )


def _from_start(
    camera: PinholeCamera, scene: SceneParams, field: RowField, row: int, start: float, line: np.ndarray,
    height_m: float = 0.0,
) -> np.ndarray:
    """The row's samples with the exact point where its plants begin put first (the dense samples
    only bracket it), when that point itself may be labelled and lies below the first sample."""
    ground = field.points_3d(camera, np.array([start]), field.offsets[[row]], height_m)
    uv, depth = camera.project(ground)
    if _labellable(camera, scene, ground, uv, depth)[0, 0] and uv[0, 0, 1] > line[0, 1]:
        return np.concatenate([uv[0], line])
    return line


def row_vanishing_point(camera: PinholeCamera, scene: SceneParams) -> tuple[float, float] | None:
    """Where straight rows meet in the image: the projection of their direction (0, 1, gy) on the
    ground plane. None for curved rows, which have no common vanishing point."""
    if not scene.straight:
        return None
    return camera.vanishing_point(np.array([0.0, 1.0, camera.ground_slope[1]]))
