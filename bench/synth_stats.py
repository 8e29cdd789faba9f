"""Image statistics of synthetic presets beside those of a set of real crop-row photos.

    .venv/bin/python bench/synth_stats.py [--count 100] [--presets mixed,field,heldout] [--seed 5000000]

Each image is generated at the training size (640x384) and shrunk to 320 px wide with area averaging,
as the real photos were, then measured; the table shows medians over the images:
  saturation, brightness   HSV S and V (0-255), the median over all pixels of an image,
  blob px                  area of a connected piece (8-connected) of the crop-plant mask the
                           renderer returns, the median over an image's pieces,
  blob px (ExG)            the same for excess green 2G-R-B above its Otsu threshold, the only mask
                           a real photo has,
  texture                  std of the Laplacian of the grey image,
  VP above frame           share of images whose rows' vanishing point (their direction at the camera)
                           lies above the top edge: the horizon is out of view,
  min spacing / W          smallest distance between neighbouring sown rows along the bottom image
                           row, over the image width (from the scene, exact).
Then the generation time per image without the mask, best of a few passes over `--time` images.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from rowdetr.data.synthetic import generate, sample_parameters
from rowdetr.data.synthetic.canopy import row_coordinates
from rowdetr.data.synthetic.generator import SyntheticSample
from rowdetr.data.synthetic.scene import RowField

SIZE = (640, 384)
MEASURE_WIDTH = 320
# Medians of the real set (281 photos, measured the same way at 320 px wide).
REAL = {
    "saturation": 72.0,
    "brightness": 141.0,
    "blob px": float("nan"),  # a photo has no plant mask
    "blob px (ExG)": 9.5,
    "texture": 43.0,
    "VP above frame %": 94.0,
    "min spacing / W": 0.058,
}


def _blob_median(mask: np.ndarray) -> float | None:
    count, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    return float(np.median(areas)) if areas.size else None


def _exg_mask(image: np.ndarray) -> np.ndarray:
    f = image.astype(np.float32) / 255.0
    exg = 2.0 * f[..., 1] - f[..., 0] - f[..., 2]
    grey = cv2.normalize(exg, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    _, mask = cv2.threshold(grey, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return mask


def vanishing_point_above(sample: SyntheticSample) -> bool:
    """Whether the rows' direction at the camera vanishes above the image (or never: straight down)."""
    camera = sample.camera
    _, normal = RowField(sample.scene).reference(np.zeros(1))
    tx, ty = -normal[0, 1], normal[0, 0]
    gx, gy = camera.ground_slope
    vp = camera.vanishing_point(np.array([tx, ty, gx * tx + gy * ty]))
    return vp is None or vp[1] < -0.5


def min_bottom_spacing(sample: SyntheticSample) -> float | None:
    """Smallest gap, in image widths, between neighbouring sown rows where they cross the bottom row."""
    camera, scene = sample.camera, sample.scene
    u = np.linspace(0.0, camera.width - 1.0, 4 * camera.width)
    uv = np.column_stack([u, np.full_like(u, camera.height - 1.0)])
    uv = uv[camera.below_horizon_px(uv) > 0]
    if len(uv) < 2:
        return None
    h = camera.image_to_ground @ np.vstack([uv.T, np.ones(len(uv))])
    d, _ = row_coordinates(scene, (h[0] / h[2]).astype(np.float32), (h[1] / h[2]).astype(np.float32))
    d = d.astype(np.float64)
    unsown = set(scene.unsown_rows)
    crossings = []
    for k, offset in enumerate(scene.row_offsets_m):
        if k in unsown:
            continue
        side = np.sign(d - offset)
        hit = np.flatnonzero(side[:-1] * side[1:] < 0)
        crossings.extend(uv[hit, 0].tolist())
    crossings = np.sort(np.asarray(crossings))
    if crossings.size < 2:
        return None
    return float(np.diff(crossings).min()) / camera.width


def measure(preset: str, count: int, seed: int) -> dict[str, float]:
    values: dict[str, list[float]] = {name: [] for name in REAL}
    for i in range(count):
        sample = generate(preset, seed + i, SIZE, plant_mask=True)
        height = round(SIZE[1] * MEASURE_WIDTH / SIZE[0])
        image = cv2.resize(sample.image, (MEASURE_WIDTH, height), interpolation=cv2.INTER_AREA)
        mask = cv2.resize(sample.plant_mask.astype(np.float32), (MEASURE_WIDTH, height), interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
        values["saturation"].append(float(np.median(hsv[..., 1])))
        values["brightness"].append(float(np.median(hsv[..., 2])))
        for name, blobs in (("blob px", mask >= 0.5), ("blob px (ExG)", _exg_mask(image))):
            area = _blob_median(blobs)
            if area is not None:
                values[name].append(area)
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        values["texture"].append(float(cv2.Laplacian(grey, cv2.CV_64F).std()))
        values["VP above frame %"].append(100.0 * vanishing_point_above(sample))
        spacing = min_bottom_spacing(sample)
        if spacing is not None:
            values["min spacing / W"].append(spacing)
    out = {name: float(np.median(v)) if v else float("nan") for name, v in values.items()}
    out["VP above frame %"] = float(np.mean(values["VP above frame %"]))
    return out


def time_per_image(preset: str, count: int, seed: int, passes: int = 2) -> float:
    best = float("inf")
    for _ in range(passes):
        start = time.perf_counter()
        for i in range(count):
            generate(preset, seed + i, SIZE)
        best = min(best, (time.perf_counter() - start) * 1000.0 / count)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100, help="images measured per preset")
    parser.add_argument("--presets", default="mixed,field,heldout")
    parser.add_argument("--seed", type=int, default=5_000_000, help="first seed (away from training seeds)")
    parser.add_argument("--time", type=int, default=30, help="images timed per preset (0: no timing)")
    args = parser.parse_args()
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    for preset in presets:  # noise and relief tile banks are made once per process
        generate(preset, args.seed, SIZE)
        sample_parameters(preset, args.seed, SIZE)
    columns = {preset: measure(preset, args.count, args.seed) for preset in presets}
    columns["real"] = REAL
    names = list(columns)
    print(f"medians over {args.count} images per preset, measured at {MEASURE_WIDTH} px wide")
    print(f"| {'statistic':<18} | " + " | ".join(f"{n:>8}" for n in names) + " |")
    print(f"|{'-' * 20}|" + "|".join("-" * 10 for _ in names) + "|")
    for stat in REAL:
        cells = []
        for n in names:
            value = columns[n][stat]
            if np.isnan(value):
                cells.append(f"{'-':>8}")
            else:
                cells.append(f"{value:8.3f}" if stat == "min spacing / W" else f"{value:8.1f}")
        print(f"| {stat:<18} | " + " | ".join(cells) + " |")
    if args.time > 0:
        cells = [f"{time_per_image(p, args.time, args.seed + 10_000):8.1f}" for p in presets]
        print(f"| {'ms / image 640x384':<18} | " + " | ".join(cells) + f" | {'':>8} |")


if __name__ == "__main__":
    main()
