"""Render a synthetic field image: ground, sky, plants, clutter, then the camera's imperfections.

Order of work (each step reads the scene, never the ground truth):
  1. per-pixel ground map (which ground point each pixel sees, its footprint and distance),
  2. soil from perspective-correct tiled textures (clods, grain, moisture patches), crack or clod
     relief, wheel ruts, residue streaks, a green tint where weeds are too small to draw,
  3. mid- and far-range crop plants painted per pixel (`canopy`), sky and treeline above the horizon,
  4. near weeds and crop plants as leaf polygons, far to near,
  5. haze with distance, soft shadows and the vehicle's, exposure / white balance / colour cast /
     vignetting, saturation,
  6. motion or defocus blur, sensor noise, the camera's tone curve, JPEG round trip.
Colour is kept as three float32 planes until the polygons are drawn: per-plane numpy arithmetic is
several times faster than broadcasting over an interleaved (H, W, 3) array.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.synthetic import canopy, marks
from rowdetr.data.synthetic.plants import SHIFT, Polygons, crop_plants, weed_polygons
from rowdetr.data.synthetic.relief import relief_tile
from rowdetr.data.synthetic.scene import LookParams, SceneParams
from rowdetr.data.synthetic.textures import (
    GroundMap,
    GroundTexture,
    bank_noise,
    ground_map,
    row_chunks,
    sample,
)

Planes = list[np.ndarray]  # three (H, W) float32 arrays: R, G, B


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - np.float32(lo)) * np.float32(1.0 / (hi - lo)), 0.0, 1.0)
    return t * t * (np.float32(3.0) - np.float32(2.0) * t)


def _blend(planes: Planes, weight: np.ndarray, rgb: tuple[float, float, float] | Planes, rows: slice) -> None:
    """planes += weight · (rgb − planes) on the given image rows, in place."""
    for c in range(3):
        p = planes[c][rows]
        target = rgb[c] if isinstance(rgb, tuple) else rgb[c][rows]
        p += weight * (np.float32(target) - p) if isinstance(rgb, tuple) else weight * (target - p)


def _residue_tile(rng: np.random.Generator, density_per_m2: float, size: int, texel_m: float) -> np.ndarray:
    """Straw streaks (float32 coverage in [0, 1]) on a tile: mostly along the rows (harvest direction)."""
    tile = np.zeros((size, size), np.uint8)
    count = int(rng.poisson(density_per_m2 * (size * texel_m) ** 2))
    centre = rng.uniform(0, size, size=(count, 2))
    along = rng.random(count) < 0.6
    angle = np.where(along, math.pi / 2 + rng.normal(0, 0.3, count), rng.uniform(0, math.pi, count))
    half = rng.uniform(0.02, 0.14, count) / texel_m
    d = np.stack([np.cos(angle), np.sin(angle)], axis=1) * half[:, None]
    ends = np.round(np.stack([centre - d, centre + d], axis=1) * (1 << SHIFT)).astype(np.int32)  # (n, 2, 2)
    # A few shades and widths, each drawn as one batch of segments (one OpenCV call, not one per straw).
    shade = rng.integers(0, 4, count)
    thick = rng.integers(1, 4, count)
    for value in range(4):
        for width in (1, 2, 3):
            sel = (shade == value) & (thick == width)
            if sel.any():
                cv2.polylines(tile, list(ends[sel]), False, 120 + 40 * value, width, cv2.LINE_AA, SHIFT)
    return tile.astype(np.float32) * np.float32(1.0 / 255.0)


def _soil(
    scene: SceneParams, look: LookParams, gmap: GroundMap, rng: np.random.Generator
) -> tuple[Planes, np.ndarray, GroundTexture, tuple[float, float]]:
    """Ground colour planes, the fine soil noise (reused to fray plant outlines), the weed-patch map
    and the offset all textures are laid with.

    gmap may be at a lower resolution than the image: soil has little detail at the pixel scale.
    """
    offset = tuple(rng.uniform(0, 100, size=2))
    # Two scales of soil in one tile: metre-sized light/dark patches, centimetre clods and grain.
    soil = GroundTexture(bank_noise(rng, 512, (1.8, 0.9), (0.6, 0.8)), 0.004, rng.uniform(0, 2 * math.pi))
    coarse_angle = rng.uniform(0, 2 * math.pi)
    moisture = GroundTexture(bank_noise(rng, 64, 3.2), 0.35, coarse_angle)
    patch_tile = _smoothstep(bank_noise(rng, 64, 3.0)[0], -0.3, 1.0)
    patches = GroundTexture.from_tile(patch_tile, 0.35, coarse_angle)
    (f,) = sample([soil], gmap, offset)
    c, patch = sample([moisture, patches], gmap, offset)
    planes = [np.empty_like(f) for _ in range(3)]
    warm = (0.04, 0.0, -0.06)  # drier clods read slightly warmer
    weeds = np.float32(min(0.45, 0.05 * scene.weed_density_per_m2))
    for rows in row_chunks(0, f.shape[0], f.shape[1]):
        clods = np.tanh(f[rows])
        lum = np.float32(1.0) + np.float32(look.soil_contrast) * clods
        lum += np.float32(look.moisture) * np.tanh(c[rows])
        for i in range(3):
            planes[i][rows] = (
                lum * np.float32(look.soil_rgb[i]) * (np.float32(1.0) + np.float32(warm[i]) * clods)
            )
        if weeds > 0:
            # Weed patches where the map is high; far away, where single weeds are not drawn, a tint.
            tint = patch[rows] * weeds * _smoothstep(gmap.distance_m[rows], 4.0, 10.0)
            _blend(planes, tint, look.weed_rgb, rows)
    return planes, f, patches, offset


def _soil_detail(
    planes: Planes,
    scene: SceneParams,
    look: LookParams,
    gmap: GroundMap,
    small: GroundMap,
    offset: tuple[float, float],
    rng: np.random.Generator,
) -> None:
    """Crack or clod relief, pixel-scale grain and wheel ruts, multiplied into the soil in place.

    Relief and grain are sampled at full resolution (cracks are a pixel or two wide); ruts, smooth
    across, at half. Ruts are compacted: darker, with less relief and grain.
    """
    H, W = gmap.X.shape
    textures = []
    if look.relief > 0:
        tile = relief_tile(look.soil_texture, rng)
        textures.append((GroundTexture(tile, look.relief_texel_m, rng.uniform(0, 2 * math.pi)), look.relief))
    if look.grain > 0:
        grain = GroundTexture(bank_noise(rng, 256, 1.0), 0.004, rng.uniform(0, 2 * math.pi))
        textures.append((grain, look.grain))
    detail = [sample([tex], gmap, offset)[0] for tex, _ in textures]
    rut = shading = None
    if scene.ruts:
        rut, shading = (
            cv2.resize(m, (W, H), interpolation=cv2.INTER_LINEAR) for m in marks.ruts(scene, small)
        )
    for rows in row_chunks(0, H, W):
        relief = np.zeros((rows.stop - rows.start, W), np.float32)
        for (_, strength), values in zip(textures, detail, strict=True):
            relief += np.float32(strength) * np.tanh(values[rows])
        lum = np.float32(1.0) + relief
        if rut is not None:
            lum -= np.float32(0.7) * rut[rows] * relief
            lum *= np.float32(1.0) - np.float32(look.rut_darkness) * (rut[rows] - np.float32(0.5) * shading[rows])
        for c in range(3):
            planes[c][rows] *= lum


def _sky(look: LookParams, gmap: GroundMap, planes: Planes, rng: np.random.Generator) -> None:
    """Fill the pixels above the horizon: a gradient from haze to blue, clouds, a treeline."""
    H, W = gmap.X.shape
    reach = np.float32(1.5 * H / 384.0)  # trees cover the haze line where the field meets the sky
    sky_rows = np.flatnonzero(gmap.below_horizon_px.min(axis=1) < reach)
    if sky_rows.size == 0:
        return
    clouds = cv2.resize(bank_noise(rng, 64, 2.6)[0], (W, H), interpolation=cv2.INTER_CUBIC)
    tree_h = None
    if look.treeline:
        line = int(rng.integers(64))
        crowns = bank_noise(rng, 256, 1.2)[0][line : line + 1]
        profile = cv2.resize(crowns, (W, 1), interpolation=cv2.INTER_LINEAR)[0]
        scale = np.float32(H * rng.uniform(0.01, 0.04))
        tree_h = (scale * (np.float32(1.0) + np.float32(0.3) * np.tanh(profile)))[None, :]
        tree_rgb = np.asarray((55.0, 72.0, 50.0), np.float32) * np.float32(rng.uniform(0.8, 1.2))
    for rows in row_chunks(0, int(sky_rows[-1]) + 1, W):
        below = gmap.below_horizon_px[rows]
        sky = below <= 0
        up = np.clip(-below / np.float32(0.6 * H), 0.0, 1.0) ** np.float32(0.6)
        cloud = _smoothstep(clouds[rows], 0.0, 1.5) * np.float32(0.7)
        if tree_h is not None:
            trees = (-below < tree_h) & (below < reach)
            sky |= trees
        for c in range(3):
            haze, blue = np.float32(look.haze_rgb[c]), np.float32(look.sky_rgb[c])
            value = haze + up * (blue - haze)
            value += cloud * (np.float32(245.0) - value)
            if tree_h is not None:
                tree = tree_rgb[c]
                np.copyto(value, tree + np.float32(0.45) * (haze - tree), where=trees)
            np.copyto(planes[c][rows], value, where=sky)


def _shadow_mask(rng: np.random.Generator, count: int, size: tuple[int, int]) -> np.ndarray:
    """(H, W) float32 soft mask in [0, 1] of `count` blotchy shadows (drawn small, blurred, enlarged)."""
    W, H = size
    w, h = max(8, W // 4), max(8, H // 4)
    mask = np.zeros((h, w), np.float32)
    for _ in range(count):
        centre = rng.uniform([0, 0.3 * h], [w, 1.2 * h])
        radius = rng.uniform(0.15, 0.5) * w
        angle = np.sort(rng.uniform(0, 2 * math.pi, int(rng.integers(7, 14))))
        r = radius * rng.uniform(0.5, 1.0, angle.size)
        pts = centre + np.stack([r * np.cos(angle), 0.6 * r * np.sin(angle)], axis=1)
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 1.0, cv2.LINE_8)
    mask = cv2.GaussianBlur(mask, (0, 0), max(1.0, 0.02 * w))
    return cv2.resize(mask, (W, H), interpolation=cv2.INTER_LINEAR)


def _motion_kernel(length: float, angle_deg: float) -> np.ndarray:
    n = int(math.ceil(length)) | 1
    k = np.zeros((n, n), np.float32)
    c = (n - 1) / 2.0
    dx, dy = math.cos(math.radians(angle_deg)) * length / 2, math.sin(math.radians(angle_deg)) * length / 2
    one = 1 << SHIFT
    p = (round((c - dx) * one), round((c - dy) * one))
    q = (round((c + dx) * one), round((c + dy) * one))
    cv2.line(k, p, q, 1.0, 1, cv2.LINE_AA, SHIFT)
    if k.sum() <= 0:
        k[int(c), int(c)] = 1.0
    return k / k.sum()


def _paint_rows(
    camera: PinholeCamera, scene: SceneParams, gmap: GroundMap, leaf_px: float
) -> tuple[int, int]:
    """Image rows that can hold painted plants: those that see far enough for a plant to be smaller
    than leaf_px (nearer plants are all drawn as leaves)."""
    nearest = camera.focal_px * scene.plant_radius_m * math.exp(-0.7) / leaf_px
    threshold = np.float32(max(0.0, 0.8 * nearest - camera.height_m))
    ground_rows = np.flatnonzero(gmap.ground.any(axis=1))
    far_rows = np.flatnonzero(gmap.distance_m.max(axis=1) >= threshold)
    if ground_rows.size == 0 or far_rows.size == 0:
        return 0, 0
    return int(ground_rows[0]), int(far_rows[-1]) + 1


def render(
    camera: PinholeCamera, scene: SceneParams, look: LookParams, rng: np.random.Generator
) -> np.ndarray:
    """The image (H, W, 3) uint8 RGB of a scene seen by a camera."""
    return _render(camera, scene, look, rng, want_mask=False)[0]


def render_with_plant_mask(
    camera: PinholeCamera, scene: SceneParams, look: LookParams, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The same image, and an (H, W) bool mask of the pixels a crop plant covers (weeds that grow over
    a plant hide it). The mask costs no random draws, so the image is the one `render` makes."""
    image, mask = _render(camera, scene, look, rng, want_mask=True)
    return image, mask


def _render(
    camera: PinholeCamera, scene: SceneParams, look: LookParams, rng: np.random.Generator, want_mask: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    W, H = camera.width, camera.height
    gmap = ground_map(camera.image_to_ground, camera.horizon, camera.center[:2], (W, H))
    # Soil at half resolution: G maps half-resolution pixel (i, j) from full-resolution (2i+½, 2j+½).
    half = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
    hw, hh = (W + 1) // 2, (H + 1) // 2
    small = ground_map(camera.image_to_ground @ half, camera.horizon @ half, camera.center[:2], (hw, hh))
    soil, soil_noise, patches, offset = _soil(scene, look, small, rng)
    planes = [cv2.resize(p, (W, H), interpolation=cv2.INTER_LINEAR) for p in soil]
    ragged = cv2.resize(np.tanh(soil_noise * np.float32(1.5)), (W, H), interpolation=cv2.INTER_LINEAR)
    if look.relief > 0 or look.grain > 0 or scene.ruts:
        _soil_detail(planes, scene, look, gmap, small, offset, rng)
    if scene.residue_density_per_m2 > 0:  # at full resolution: straws are thin
        tile = _residue_tile(rng, scene.residue_density_per_m2, 768, 0.006)
        (residue,) = sample([GroundTexture.from_tile(tile, 0.006)], gmap, offset)  # unrotated: along Y
        for rows in row_chunks(0, H, W):
            shade = np.float32(0.85) + np.float32(0.15) * ragged[rows]
            straw = [shade * np.float32(c) for c in look.straw_rgb]
            for c in range(3):
                p = planes[c][rows]
                p += residue[rows] * (straw[c] - p)
    near_crops, table, leaf_px = crop_plants(camera, scene, look, rng)
    region = _paint_rows(camera, scene, gmap, leaf_px)
    cover = np.zeros((H, W), np.float32) if want_mask else None
    canopy.paint(planes, gmap, small, camera, scene, table, look.crop_rgb, ragged, region, cover)
    _sky(look, gmap, planes, rng)
    image = cv2.merge([np.clip(p, 0, 255).astype(np.uint8) for p in planes])
    weeds = weed_polygons(camera, scene, look, patches, offset, rng)
    polygons = Polygons.concat([near_crops, weeds])
    polygons.draw(image)
    mask = None
    if cover is not None:
        mask = ((cover >= 0.5) & gmap.ground).astype(np.uint8) * np.uint8(255)
        is_crop = np.concatenate([np.ones(len(near_crops.depth)), np.zeros(len(weeds.depth))])
        polygons.draw(mask, values=255.0 * is_crop)
        mask = mask >= 128

    # Haze, shadows, exposure, white balance and vignetting: one blend and one gain per plane.
    # Haze is capped: at full strength it would draw a bright line along the horizon. It varies
    # slowly, so it is computed at half resolution.
    haze = np.float32(1.0) - np.exp(-small.distance_m * np.float32(1.0 / look.visibility_m))
    haze = cv2.resize(np.minimum(haze, np.float32(0.5)), (W, H), interpolation=cv2.INTER_LINEAR)
    shadow = _shadow_mask(rng, scene.shadow_count, (W, H)) if scene.shadow_count > 0 else None
    vehicle = None
    if scene.vehicle_shadow is not None:
        vehicle = cv2.resize(
            marks.vehicle_shadow(scene.vehicle_shadow, small), (W, H), interpolation=cv2.INTER_LINEAR
        )
    # Shadows keep some blue (skylight) unless the look says otherwise; a neutral look keeps the
    # first presets' arithmetic exactly.
    tinted = vehicle is not None or look.shadow_rgb != (1.0, 1.0, 1.0)
    u2 = ((np.arange(W, dtype=np.float32) - np.float32((W - 1) / 2)) / np.float32(W / 2)) ** 2
    v2 = ((np.arange(H, dtype=np.float32) - np.float32((H - 1) / 2)) / np.float32(W / 2)) ** 2
    gains = [np.float32(look.exposure * look.white_balance[c] * look.cast_rgb[c]) for c in range(3)]
    planes = [p.astype(np.float32) for p in cv2.split(image)]
    for rows in row_chunks(0, H, W):
        h = haze[rows] * gmap.ground[rows]
        light = np.float32(1.0) - np.float32(look.vignette * 0.5) * (u2[None, :] + v2[rows, None])
        shade = None
        if tinted:
            lit = np.ones(light.shape, np.float32)
            if shadow is not None:
                lit -= np.float32(scene.shadow_strength) * shadow[rows] * gmap.ground[rows]
            if vehicle is not None:
                lit *= np.float32(1.0) - np.float32(scene.vehicle_shadow.strength) * vehicle[rows]
            shade = np.float32(1.0) - lit
        elif shadow is not None:
            light *= np.float32(1.0) - np.float32(scene.shadow_strength) * shadow[rows] * gmap.ground[rows]
        for c in range(3):
            p = planes[c][rows]
            p += h * (np.float32(look.haze_rgb[c]) - p)
            if shade is None:
                p *= light * gains[c]
            else:
                p *= light * (np.float32(1.0) - shade * np.float32(look.shadow_rgb[c])) * gains[c]
        if look.saturation != 1.0:
            r, g, b = (planes[c][rows] for c in range(3))
            grey = np.float32(0.299) * r + np.float32(0.587) * g + np.float32(0.114) * b
            for p in (r, g, b):
                p -= np.float32(1.0 - look.saturation) * (p - grey)
    scale = W / 640.0
    if look.motion_blur_px > 0:
        kernel = _motion_kernel(look.motion_blur_px * scale, look.motion_blur_angle_deg)
        planes = [cv2.filter2D(p, -1, kernel) for p in planes]
    elif look.defocus_sigma_px > 0:
        planes = [cv2.GaussianBlur(p, (0, 0), look.defocus_sigma_px * scale) for p in planes]
    # Sensor noise: luminance at full resolution, colour noise (blotchier on real sensors, after
    # demosaicing) at half resolution. Uniform deviates scaled to the drawn sigma: as good as normal
    # ones to the eye, and several times cheaper.
    sigma = np.float32(look.noise_sigma * math.sqrt(12.0))
    luma = rng.random((H, W), dtype=np.float32)
    chroma = rng.random((3, (H + 1) // 2, (W + 1) // 2), dtype=np.float32)
    chroma = [cv2.resize(plane, (W, H), interpolation=cv2.INTER_LINEAR) for plane in chroma]
    bgr = np.empty((H, W, 3), np.uint8)
    for rows in row_chunks(0, H, W):
        n = (luma[rows] - np.float32(0.5)) * sigma + np.float32(0.5)  # + 0.5: round, not truncate
        for c in range(3):
            value = planes[c][rows] + n + (chroma[c][rows] - np.float32(0.5)) * (sigma * np.float32(0.6))
            bgr[rows, :, 2 - c] = np.clip(value, 0.0, 255.0)
    if look.gamma != 1.0:
        levels = np.arange(256, dtype=np.float64) / 255.0
        bgr = cv2.LUT(bgr, np.round(255.0 * levels**look.gamma).astype(np.uint8))
    ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(look.jpeg_quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), mask
