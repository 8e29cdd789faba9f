"""What a labeling project takes in PostgreSQL per row, and an image file's size: the inputs of docs/scaling.md.

    .venv/bin/python bench/storage.py [--images 200]

A real `rowdetr serve` on a throw-away PostgreSQL database (as bench/scale.py makes one) gets `--images`
synthetic 640x384 JPEGs, predicts each once (a prediction cache row each), pre-labels them in a job (a
revision each, the model's rows) and saves one labeler's edit on each (a second revision: the pre-label's
rows moved by a pixel). Then each table's `pg_total_relation_size` (heap, indexes, TOAST) over its row
count is what one more row costs, dead row versions of the run's updates included as a live database has
them. Synthetic 1920x1080 JPEGs at the server's quality are encoded beside it: smoother than a camera's
photo, so their size is a floor for real frames.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the test suite's live server

import scale  # noqa: E402  (bench/scale.py: the throw-away database)
from live_server import LiveServer  # noqa: E402
from report import aligned  # noqa: E402

TABLES = ("images", "revisions", "predictions", "jobs")
WIDTHS = ("<12", ">7", ">12", ">10")


def measure(live: LiveServer, count: int) -> None:
    from rowdetr.data.synthetic import generate
    from rowdetr.inference import encode_image

    with live.client() as admin:
        pid = admin.post("/api/projects", json={"name": "storage"}).json()["id"]
        files = [("files", (f"{i:04d}.jpg", encode_image(generate("mixed", i, (640, 384)).image, ".jpg"),
                            "image/jpeg")) for i in range(count)]
        uploaded = admin.post(f"/api/projects/{pid}/images", files=files)
        uploaded.raise_for_status()
        ids = [image["id"] for image in uploaded.json()]
        for iid in ids:
            admin.post(f"/api/images/{iid}/predict", json={}).raise_for_status()
        job = admin.post(f"/api/projects/{pid}/prelabel", json={}).json()
        while job["status"] in ("queued", "running"):
            time.sleep(0.5)
            job = admin.get(f"/api/jobs/{job['id']}").json()
        if job["status"] != "done":
            raise RuntimeError(f"the pre-label job ended {job['status']}: {job}")
        row_counts, point_counts = [], []
        for iid in ids:
            current = admin.get(f"/api/images/{iid}/annotation").json()
            rows = [{"points": [[x + 1.0, y] for x, y in row["points"]]} for row in current["rows"]]
            row_counts.append(len(rows))
            point_counts += [len(row["points"]) for row in rows]
            admin.put(f"/api/images/{iid}/annotation",
                      json={"base_version": current["version"], "rows": rows, "status": "submitted"}
                      ).raise_for_status()
    print(f"{count} images; rows per image median {statistics.median(row_counts):g}, "
          f"points per row median {statistics.median(point_counts):g}")


def table_sizes(url: str) -> None:
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    print(aligned(("table", "rows", "total bytes", "bytes/row"), WIDTHS))
    with engine.connect() as connection:
        for table in TABLES:
            rows = connection.exec_driver_sql(f"SELECT count(*) FROM {table}").scalar_one()
            size = connection.exec_driver_sql(f"SELECT pg_total_relation_size('{table}')").scalar_one()
            print(aligned((table, str(rows), str(size), f"{size / rows:.0f}" if rows else "-"), WIDTHS))
    engine.dispose()


def jpeg_sizes(seeds: int) -> None:
    from rowdetr.data.synthetic import generate
    from rowdetr.inference import encode_image

    sizes = [len(encode_image(generate("mixed", seed, (1920, 1080)).image, ".jpg")) for seed in range(seeds)]
    print(f"synthetic 1920x1080 JPEG (quality 92): median {statistics.median(sizes) / 1024:.0f} KiB "
          f"({min(sizes) / 1024:.0f}-{max(sizes) / 1024:.0f}) over {seeds}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=scale.positive_int, default=200)
    parser.add_argument("--jpegs", type=scale.positive_int, default=8, help="synthetic 1920x1080 JPEGs to encode")
    parser.add_argument("--postgres", default=scale.POSTGRES_ADMIN_URL, help="as bench/scale.py's --postgres")
    args = parser.parse_args()
    url, drop = scale.throwaway_database(args.postgres)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            live = LiveServer(Path(tmp) / "data", "--db", url).start()
            try:
                measure(live, args.images)
            finally:
                live.stop()
        table_sizes(url)
    finally:
        drop()
    jpeg_sizes(args.jpegs)


if __name__ == "__main__":
    main()
