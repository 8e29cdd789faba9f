"""POST /api/images/{iid}/snap on a real server: the editor's snap tool moves rows onto the photo's plants."""

from __future__ import annotations

import numpy as np
from fields import line, plant_row, soil
from users import user_token

from rowdetr.geometry import RowCurve
from rowdetr.inference import encode_image

WIDTH, HEIGHT = 960, 540
ROWS = [line(300, 420, HEIGHT), line(520, 520, HEIGHT), line(740, 620, HEIGHT)]


def field_png() -> bytes:
    image = soil(WIDTH, HEIGHT)
    for seed, row in enumerate(ROWS):
        plant_row(image, row, radius=9, step=18, seed=seed)
    return encode_image(image)


def vertices(row: np.ndarray, dx: float) -> list[list[float]]:
    return [[float(x + dx), float(y)] for x, y in row[::13]]  # both ends and two between


def max_error_px(snapped: dict, truth: np.ndarray) -> float:
    ys = np.linspace(truth[:, 1].min() + 3, truth[:, 1].max() - 3, 40)
    curve_x = RowCurve(np.array([snapped["u"], snapped["v"]]), WIDTH, HEIGHT).x_at_y(ys)[:, 0]
    return float(np.max(np.abs(curve_x - np.interp(ys, truth[::-1, 1], truth[::-1, 0]))))


def uploaded_field(admin) -> tuple[int, int]:
    project = admin.post("/api/projects", json={"name": f"snap{np.random.randint(1 << 30)}"}).json()
    images = admin.post(f"/api/projects/{project['id']}/images",
                        files=[("files", ("field.png", field_png(), "image/png"))]).json()
    return project["id"], images[0]["id"] if isinstance(images, list) else images["images"][0]["id"]


def test_a_row_a_little_off_snaps_onto_its_plants(server, admin):
    pid, iid = uploaded_field(admin)
    with server.client(user_token(admin, "snapper", "labeler", projects=(pid,))) as labeler:
        offsets = (9, -7, 0)
        answer = labeler.post(f"/api/images/{iid}/snap", json={
            "rows": [{"points": vertices(r, dx)} for r, dx in zip(ROWS, offsets, strict=True)], "snap": [0, 1]})
    assert answer.status_code == 200, answer.text
    rows = answer.json()["rows"]
    assert [r["index"] for r in rows] == [0, 1], "only the rows asked for come back"
    for snapped in rows:
        assert snapped["moved"]
        assert max_error_px(snapped, ROWS[snapped["index"]]) < 1.0
        assert snapped["evidence"] > 0.3, "plants all along the row (bare soil scores under 0.05)"
    assert [round(r["shift_px"]) for r in rows] == [9, 7]
    assert len(rows[0]["points"]) >= 2, "editable vertices, like a pre-label's"


def test_bad_rows_and_indices_are_refused_by_name(server, admin):
    pid, iid = uploaded_field(admin)
    with server.client(user_token(admin, "snapbad", "labeler", projects=(pid,))) as labeler:
        far = labeler.post(f"/api/images/{iid}/snap", json={"rows": [{"points": vertices(ROWS[0], 0)},
                                                                    {"points": [[5000, 10], [5200, 300]]}]})
        index = labeler.post(f"/api/images/{iid}/snap", json={"rows": [{"points": vertices(ROWS[0], 0)}],
                                                             "snap": [3]})
        empty = labeler.post(f"/api/images/{iid}/snap", json={"rows": []})
    assert far.status_code == 422
    assert far.json()["detail"].startswith("rows[1].points: point 0 (5000, 10) lies far outside")
    assert index.status_code == 422
    assert index.json()["detail"] == "snap[0]: 3 is not a row index (0..0)"
    assert empty.status_code == 422
    assert "rows" in str(empty.json()["detail"])


def test_a_non_member_cannot_snap(server, admin):
    _, iid = uploaded_field(admin)
    with server.client(user_token(admin, "outsider", "labeler")) as outsider:
        answer = outsider.post(f"/api/images/{iid}/snap", json={"rows": [{"points": vertices(ROWS[0], 0)}]})
    assert answer.status_code == 403
