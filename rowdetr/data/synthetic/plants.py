"""Near plants and weeds as 3-D leaf polygons, projected into the image; the plant table for the rest.

Every leaf is built in world coordinates (a curved strip rising from the stem and drooping at the tip)
and projected, so perspective shrinks and foreshortens it exactly; a plant's stem stands on its row's
planting line, which is what the ground truth follows. Only plants large enough in the image for
their leaves to matter are drawn this way (convex polygons, far to near, anti-aliased with sub-pixel
vertices); the thousands further away are painted per pixel by `canopy.paint` from a `PlantTable`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.synthetic.canopy import PlantTable
from rowdetr.data.synthetic.scene import LookParams, RowField, SceneParams, nearest_ground_t
from rowdetr.data.synthetic.textures import GroundTexture, lookup

SHIFT = 4  # sub-pixel bits for cv2 drawing
_ONE = float(1 << SHIFT)
LEAF_PX = 10.0  # plants whose leaf reach spans at least this many pixels are drawn leaf by leaf ...
LEAF_BUDGET = 2400  # ... up to about this many polygons (at 640×384; scaled with the image's diagonal)
WEED_PX = 4.0  # weeds smaller than this are left to the soil's weed tint
_LEAF_T = np.array([0.0, 0.15, 0.35, 0.55, 0.75, 0.9, 1.0])  # samples along a leaf, base to tip
_SIDES = 2 * len(_LEAF_T)  # vertices of every polygon


@dataclass
class Polygons:
    """Convex polygons to draw: fixed-point vertices, colours, and depth for painter's order."""

    points: np.ndarray  # (n, P, 2) int32, pixel coordinates × 2**SHIFT
    colors: np.ndarray  # (n, 3) float, RGB
    depth: np.ndarray  # (n,) metres

    @staticmethod
    def empty() -> Polygons:
        return Polygons(np.zeros((0, _SIDES, 2), np.int32), np.zeros((0, 3)), np.zeros(0))

    @staticmethod
    def concat(parts: list[Polygons]) -> Polygons:
        parts = [p for p in parts if len(p.depth)]
        if not parts:
            return Polygons.empty()
        return Polygons(
            np.concatenate([p.points for p in parts]),
            np.concatenate([p.colors for p in parts]),
            np.concatenate([p.depth for p in parts]),
        )

    def draw(self, image: np.ndarray, values: np.ndarray | None = None) -> None:
        """Far to near, so nearer leaves cover farther ones. values (n,): one grey level per polygon
        instead of the colours, for a one-channel image (a mask)."""
        order = np.argsort(-self.depth, kind="stable")
        source = self.colors if values is None else np.asarray(values, dtype=np.float64)[:, None]
        colors = np.clip(source[order], 0, 255).round().tolist()
        for pts, color in zip(self.points[order], colors, strict=True):
            cv2.fillConvexPoly(image, pts, color, cv2.LINE_AA, SHIFT)


def _project_polygons(camera: PinholeCamera, world: np.ndarray, colors: np.ndarray) -> Polygons:
    """world (n, P, 3) → the polygons wholly in front of the camera and partly in the image.

    Vertices far outside the image are fine (OpenCV clips while it fills), up to a bound that keeps
    fixed-point coordinates well inside int32.
    """
    uv, z = camera.project(world)
    w, h = camera.width, camera.height
    far = 16 * max(w, h)
    keep = (z > 0.02).all(axis=1) & (np.abs(uv) < far).all(axis=(1, 2))
    # ... and at least partly inside the image.
    keep &= (uv[..., 0].max(axis=1) >= 0) & (uv[..., 0].min(axis=1) <= w - 1)
    keep &= (uv[..., 1].max(axis=1) >= 0) & (uv[..., 1].min(axis=1) <= h - 1)
    pts = np.round(uv[keep] * _ONE).astype(np.int32)
    return Polygons(pts, colors[keep], z[keep].mean(axis=1))


def leaf_polygons(
    camera: PinholeCamera,
    base: np.ndarray,
    reach: np.ndarray,
    height: np.ndarray,
    color: np.ndarray,
    kind: str,
    leaves: int,
    rng: np.random.Generator,
) -> Polygons:
    """Leaves of plants standing at base (n, 3), with leaf reach (n,) and height (n,) in metres and
    plant colours (n, 3).

    "corn": long narrow leaves alternating in two ranks; "broadleaf": round leaves on short petioles;
    "grass": many thin upright blades (weeds). Corn and broadleaf plants also get a stem from the
    ground to their highest leaf: it marks the planting line, where the ground truth runs, even when
    the leaves (seen from above and aside) spread around it.
    """
    n = len(base)
    if n == 0:
        return Polygons.empty()
    shape = (n, leaves)
    if kind == "corn":
        rank = rng.uniform(0, 2 * math.pi, size=(n, 1))
        azimuth = rank + math.pi * (np.arange(leaves) % 2) + rng.normal(0, 0.35, size=shape)
        length = reach[:, None] * rng.uniform(0.55, 1.1, size=shape)
        width = length * rng.uniform(0.07, 0.12, size=shape)
        attach = height[:, None] * rng.uniform(0.1, 0.8, size=shape)
        rise, droop = rng.uniform(0.3, 0.9, size=shape), rng.uniform(0.5, 1.1, size=shape)
        profile = np.sin(np.pi * _LEAF_T) ** 0.6 * (1.0 - 0.4 * _LEAF_T)
    elif kind == "grass":
        azimuth = rng.uniform(0, 2 * math.pi, size=shape)
        length = reach[:, None] * rng.uniform(0.6, 1.0, size=shape)
        width = length * rng.uniform(0.05, 0.09, size=shape)
        attach = np.zeros(shape)
        rise, droop = rng.uniform(0.6, 1.4, size=shape), rng.uniform(0.3, 0.8, size=shape)
        profile = (1.0 - _LEAF_T) ** 0.8
    else:  # broadleaf
        azimuth = rng.uniform(0, 2 * math.pi, size=(n, 1)) + np.linspace(
            0, 2 * math.pi, leaves, endpoint=False
        )
        azimuth = azimuth + rng.normal(0, 0.3, size=shape)
        length = reach[:, None] * rng.uniform(0.6, 1.0, size=shape)
        width = length * rng.uniform(0.3, 0.42, size=shape)
        attach = height[:, None] * rng.uniform(0.3, 0.8, size=shape)
        rise, droop = rng.uniform(0.0, 0.3, size=shape), rng.uniform(0.0, 0.4, size=shape)
        profile = np.sin(np.pi * _LEAF_T**0.7) ** 0.8
    # Centre line (n, leaves, T, 3) and the horizontal direction across the leaf.
    t = _LEAF_T
    ca, sa = np.cos(azimuth)[..., None], np.sin(azimuth)[..., None]
    r = length[..., None] * t
    z = attach[..., None] + length[..., None] * (rise[..., None] * t - droop[..., None] * t**2)
    z = np.maximum(z, 0.005)
    centre = np.stack([r * ca, r * sa, z], axis=-1) + base[:, None, None, :]
    across = np.stack([-sa, ca, np.zeros_like(ca)], axis=-1) * (width[..., None] * profile)[..., None] / 2.0
    left, right = centre + across, centre - across
    world = np.concatenate([left, right[:, :, ::-1]], axis=2).reshape(n * leaves, 2 * len(t), 3)
    # Upper leaves catch more light; each leaf varies a little around its plant's colour.
    light = 0.85 + 0.3 * np.clip(z.mean(axis=-1) / np.maximum(height[:, None], 1e-3), 0, 1.5)
    light = light * rng.uniform(0.88, 1.12, size=shape)
    colors = (color[:, None, :] * light[..., None]).reshape(n * leaves, 3)
    if kind != "grass":
        world = np.concatenate([_stems(camera, base, 0.85 * attach.max(axis=1), reach), world])
        colors = np.concatenate([color * 0.85, colors])
    return _project_polygons(camera, world, colors)


def _stems(camera: PinholeCamera, base: np.ndarray, top: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """Vertical stems (n, _SIDES, 3) from each base up to `top` metres: thin quads facing the camera."""
    right = camera.R[0].copy()
    right[2] = 0.0
    right /= max(float(np.linalg.norm(right)), 1e-9)
    half = (0.002 + 0.02 * reach)[:, None] * right  # (n, 3)
    up = np.zeros_like(base)
    up[:, 2] = np.maximum(top, 0.01)
    corners = np.stack([base - half, base - half + up, base + half + up, base + half], axis=1)  # (n, 4, 3)
    # Spread the 4 corners over _SIDES vertices (repeats change nothing in a filled polygon).
    return corners[:, np.minimum(np.arange(_SIDES) * 4 // _SIDES, 3)]


def _gap_test(scene: SceneParams) -> tuple[np.ndarray, np.ndarray]:
    """Sorted gap starts and the running maximum of their ends, keyed by row * 1e4 + t, so that one
    searchsorted tells whether (row, t) is in a gap (overlapping gaps included)."""
    if not scene.gaps:
        return np.zeros(0), np.zeros(0)
    g = np.asarray(scene.gaps, dtype=np.float64)
    start = g[:, 0] * 1e4 + g[:, 1]
    end = g[:, 0] * 1e4 + g[:, 2]
    order = np.argsort(start)
    return start[order], np.maximum.accumulate(end[order])


def in_gap(scene: SceneParams, rows: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Mask (same shape as t): the plant position t of row `rows` falls in one of the scene's gaps."""
    starts, ends = _gap_test(scene)
    if starts.size == 0:
        return np.zeros(np.shape(t), dtype=bool)
    key = np.asarray(rows, dtype=np.float64) * 1e4 + t
    i = np.searchsorted(starts, key, side="right") - 1
    return (i >= 0) & (key <= ends[np.maximum(i, 0)])


def _begin_rows(starts: np.ndarray, t: np.ndarray, present: np.ndarray) -> None:
    """Rows begin at their start (in place on the plant positions t and the presence mask): nothing
    before it, and the first plant moved onto it and always present, so that a row's first plant
    stands exactly where its ground truth begins."""
    grown = t >= starts[:, None]
    present &= grown
    rows = np.flatnonzero(grown.any(axis=1) & ~grown[:, 0])  # rows cut short, not begun out of view
    first = np.argmax(grown[rows], axis=1)
    t[rows, first] = starts[rows]
    present[rows, first] = True


def crop_plants(
    camera: PinholeCamera, scene: SceneParams, look: LookParams, rng: np.random.Generator
) -> tuple[Polygons, PlantTable, float]:
    """Every crop plant of every row: the near ones as leaf polygons, the rest in a table for
    `canopy.paint`, and the reach in pixels from which plants were drawn leaf by leaf.

    A plant is near when its leaf reach spans at least LEAF_PX pixels, or more where that would make
    more polygons than LEAF_BUDGET (large plants seen from low down): drawing costs per polygon, so
    the budget keeps every image fast, and the painter handles the rest at any size."""
    field = RowField(scene)
    n_rows = len(field.offsets)
    spacing = scene.plant_spacing_m
    t0 = min(-0.3 * camera.height_m, nearest_ground_t(camera) - 0.1 * camera.height_m)
    # Beyond about where a pixel spans a plant spacing, painted plants have merged into a band and
    # their positions no longer matter: straight ahead, the footprint along the rows is about
    # (D/f)·sqrt(D/h) at distance D; looking aside it is shorter, hence the margin.
    f = camera.focal_px
    merged = (spacing * f * math.sqrt(camera.height_m)) ** (2.0 / 3.0)
    t_table = min(scene.render_distance_m, 2.5 * merged + 2.0)
    n_plants = int(math.ceil((t_table - t0) / spacing)) + 2
    shape = (n_rows, n_plants)
    t = t0 + spacing * (np.arange(n_plants)[None, :] + rng.uniform(-0.3, 0.3, size=shape))
    rows = np.broadcast_to(np.arange(n_rows)[:, None], shape)
    present = ~in_gap(scene, rows, t) & (rng.random(shape) >= scene.missing_plant_prob)
    if scene.row_starts_m:
        _begin_rows(np.asarray(scene.row_starts_m, dtype=np.float64), t, present)
    if scene.unsown_rows:
        present[list(scene.unsown_rows)] = False
    size = np.exp(np.clip(rng.normal(0.0, scene.plant_size_jitter, size=shape), -0.7, 0.5))
    shade = rng.uniform(0.8, 1.15, size=shape)
    reach = scene.plant_radius_m * size

    # Near plants: only rows and stretches that can be close to the camera are worth projecting.
    near_limit = f * scene.plant_radius_m * 1.7 / LEAF_PX  # beyond, no plant reaches LEAF_PX
    close = (
        present & (t < near_limit) & (np.abs(field.offsets - camera.lateral_offset_m)[:, None] < near_limit)
    )
    kk, jj = np.nonzero(close)
    xy = field.at(t[kk, jj], field.offsets[kk]) + rng.normal(0.0, 0.01, size=(kk.size, 2))
    base = np.column_stack([xy, camera.ground_z(xy[:, 0], xy[:, 1])])
    uv, z = camera.project(base)
    reach_px = np.where(z > 0.05, f * reach[kk, jj] / np.maximum(z, 1e-6), 0.0)
    m = 1.6 * reach_px
    in_view = (
        (uv[:, 0] > -m) & (uv[:, 0] < camera.width + m) & (uv[:, 1] > -m) & (uv[:, 1] < camera.height + m)
    )
    leaves = 7 if scene.crop_kind == "corn" else 5
    scale = math.hypot(camera.width, camera.height) / math.hypot(640, 384)
    budget = int(LEAF_BUDGET * scale / (leaves + 1))  # plants, at their full leaf count and a stem
    leaf_px = LEAF_PX
    visible_px = reach_px[in_view]
    if np.count_nonzero(visible_px >= leaf_px) > budget:
        leaf_px = float(np.partition(visible_px, visible_px.size - budget)[visible_px.size - budget])
    leafy = reach_px >= leaf_px
    present[kk[leafy], jj[leafy]] = False  # drawn as leaves, not painted
    leafy &= in_view  # leaves are built only for plants that can reach into the image
    kk, jj, base, reach_px = kk[leafy], jj[leafy], base[leafy], reach_px[leafy]
    crop = np.asarray(look.crop_rgb)
    tint = crop * shade[kk, jj][:, None] * rng.uniform(0.95, 1.05, size=(kk.size, 3))
    # Fewer, larger-looking leaves where a plant is small in the image: the count of polygons, not of
    # pixels, is what costs.
    big = reach_px >= 3 * leaf_px
    parts = []
    for sel, count in ((big, leaves), (~big, leaves - 3)):
        parts.append(
            leaf_polygons(
                camera,
                base[sel],
                reach[kk[sel], jj[sel]],
                scene.plant_height_m * size[kk[sel], jj[sel]],
                tint[sel],
                scene.crop_kind,
                count,
                rng,
            )
        )
    table = PlantTable(
        t0=t0,
        spacing=spacing,
        t=t.astype(np.float32),
        reach=np.where(present, reach, 0.0).astype(np.float32),
        shade=shade.astype(np.float32),
    )
    return Polygons.concat(parts), table, leaf_px


def weed_polygons(
    camera: PinholeCamera,
    scene: SceneParams,
    look: LookParams,
    patches: GroundTexture,
    offset: tuple[float, float],
    rng: np.random.Generator,
) -> Polygons:
    """Weeds scattered over the visible ground, thinned by a patch map so they grow in clusters.

    patches is the ground texture (values in [0, 1], laid with this offset) that also tints the soil
    where weeds are too small to draw. A weed survives with probability 0.3 + 0.7 × the map's value at
    its position: clustered, yet never absent from a weedy view. Weeds too small to see are never made.
    """
    if scene.weed_density_per_m2 <= 0:
        return Polygons.empty()
    f = camera.focal_px
    min_reach, max_reach = scene.weed_reach_m
    far = min(25.0, f * max_reach / WEED_PX)
    half = far * math.tan(math.atan(camera.width / 2 / f) + math.radians(abs(camera.yaw_deg) + 3)) + 1.0
    area = 2 * half * far
    count = int(rng.poisson(scene.weed_density_per_m2 * area * 2.0))
    x = camera.lateral_offset_m + rng.uniform(-half, half, size=count)
    y = rng.uniform(0.0, far, size=count)
    keep = rng.random(count) < 0.3 + 0.7 * lookup(patches, x, y, offset)
    x, y = x[keep], y[keep]
    base = np.column_stack([x, y, camera.ground_z(x, y)])
    uv, z = camera.project(base)
    inside = (z > 0.05) & (uv[:, 0] > -30) & (uv[:, 0] < camera.width + 30) & (uv[:, 1] > -30)
    inside &= uv[:, 1] < camera.height + 30
    base, z = base[inside], z[inside]
    m = len(base)
    reach = rng.uniform(min_reach, max_reach, size=m)
    height = reach * rng.uniform(0.2, 0.8, size=m)
    reach_px = f * reach / z
    weed = np.asarray(look.weed_rgb)
    tint = weed * rng.uniform(0.75, 1.2, size=(m, 1)) * rng.uniform(0.9, 1.1, size=(m, 3))
    grass = rng.random(m) < 0.4
    parts = []
    for is_grass, kind, leaves in ((False, "broadleaf", 4), (True, "grass", 7)):
        sel = (grass == is_grass) & (reach_px >= WEED_PX)
        parts.append(leaf_polygons(camera, base[sel], reach[sel], height[sel], tint[sel], kind, leaves, rng))
    return Polygons.concat(parts)
