"""Gallery of synthetic field images with their ground-truth rows, and generation times.

    .venv/bin/python bench/synth_gallery.py [--out docs/images/synthetic_gallery.jpg] [--size 640x384]

One sample per preset plus a second `mixed` and a second `field` one (`heldout` is shown, never
trained on). Each gallery line shows the image as generated (left)
and the same image with its labelled rows drawn, the camera end marked by a dot (right), so one can
check by eye that the labels sit on the planted rows. The JPEG is kept under 400 KB.

Each image is generated `--repeat` times and the best time printed; every sample is generated once
before timing, since the first call in a process also builds the noise tile banks.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from rowdetr.data.synthetic import PRESETS, generate
from rowdetr.visualize import draw_rows

SAMPLES = [
    ("easy", 18),
    ("curved", 18),
    ("weedy", 3),
    ("mixed", 21),
    ("mixed", 8),
    ("field", 61),  # narrow rows, tramlines, rows starting ahead, the vehicle's shadow
    ("field", 94),  # an S-curve in the far field
    ("heldout", 5),
]
MAX_BYTES = 400_000


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.6, 1)
    cv2.rectangle(out, (0, 0), (w + 14, h + base + 12), (0, 0, 0), -1)
    cv2.putText(out, text, (7, h + 7), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images/synthetic_gallery.jpg"))
    parser.add_argument("--size", default="640x384", help="WIDTHxHEIGHT of each generated image")
    parser.add_argument("--scale", type=float, default=0.75, help="tile scale in the gallery")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per image (the best is shown)")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.lower().split("x"))
    assert set(name for name, _ in SAMPLES) == set(PRESETS), "one sample per preset"

    for name, seed in SAMPLES:  # warm up: noise tile banks are made once per process
        generate(name, seed, size)
    lines = []
    for name, seed in SAMPLES:
        times = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            sample = generate(name, seed, size)
            times.append((time.perf_counter() - start) * 1000.0)
        print(
            f"{name:>7} seed {seed:>3}: {min(times):6.1f} ms (best of {args.repeat}), "
            f"{len(sample.rows):2d} rows, {sample.scene.shape}"
        )
        overlay = draw_rows(sample.image, sample.rows, thickness=2)
        label = f"{name} #{seed}: {sample.scene.shape}, {len(sample.rows)} rows"
        lines.append(np.hstack([_caption(sample.image, label), overlay]))
    gallery = np.vstack(lines)
    gallery = cv2.resize(gallery, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_AREA)
    bgr = cv2.cvtColor(gallery, cv2.COLOR_RGB2BGR)
    for quality in (90, 85, 80, 75, 70, 60, 50):
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok and len(data) <= MAX_BYTES:
            break
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(data.tobytes())
    print(f"wrote {args.out} ({len(data) / 1000:.0f} KB, quality {quality})")


if __name__ == "__main__":
    main()
