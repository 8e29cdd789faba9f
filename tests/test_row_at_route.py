"""POST /api/images/{iid}/row_at on a real server with the demo model: one click gives the whole row."""

from __future__ import annotations

import numpy as np
import pytest
from fields import soil
from test_snap_route import HEIGHT, ROWS, WIDTH, uploaded_field
from users import user_token

from app.row_at import REACH_SHARE, distance_px
from rowdetr.inference import encode_image


def error_along_px(answer: dict, truth: np.ndarray) -> float:
    """The largest horizontal gap between the answered row's polyline and the true row, over its length."""
    polyline = np.asarray(answer["polyline"])
    ys = np.linspace(max(polyline[:, 1].min(), truth[:, 1].min()) + 3,
                     min(polyline[:, 1].max(), truth[:, 1].max()) - 3, 40)
    order, truth_order = np.argsort(polyline[:, 1]), np.argsort(truth[:, 1])
    answered_x = np.interp(ys, polyline[order, 1], polyline[order, 0])
    return float(np.max(np.abs(answered_x - np.interp(ys, truth[truth_order, 1], truth[truth_order, 0]))))


def point_on(row: np.ndarray, share: float, dx: float = 0.0) -> list[float]:
    """The point `share` of the way up a true row, moved dx px sideways."""
    y = HEIGHT * (1 - share)
    order = np.argsort(row[:, 1])
    return [float(np.interp(y, row[order, 1], row[order, 0]) + dx), float(y)]


@pytest.fixture()
def labeled_field(server, admin):
    pid, iid = uploaded_field(admin)
    with server.client(user_token(admin, f"picker{iid}", "labeler", projects=(pid,))) as labeler:
        yield labeler, iid


@pytest.mark.parametrize("dx", [0.0, 6.0])
def test_a_click_on_a_row_gives_the_whole_row_on_its_plants(labeled_field, dx):
    labeler, iid = labeled_field
    predicted = labeler.post(f"/api/images/{iid}/predict", json={"threshold": 0.05}).json()["rows"]
    for index, truth in enumerate(ROWS):
        answer = labeler.post(f"/api/images/{iid}/row_at", json={"point": point_on(truth, 0.6, dx)})
        assert answer.status_code == 200, answer.text
        row = answer.json()
        assert error_along_px(row, truth) < 1.5, f"row {index}: on its plants over its whole length"
        assert np.ptp(np.asarray(row["polyline"])[:, 1]) > 0.8 * HEIGHT, f"row {index}: the whole row"
        assert row["score"] in [r["score"] for r in predicted], "the model's own candidate, with its score"
        assert row["evidence"] > 0.3
        assert len(row["points"]) >= 2


def test_a_click_where_the_model_has_no_row_gives_a_straight_row_through_it(server, admin):
    project = admin.post("/api/projects", json={"name": f"bare{np.random.randint(1 << 30)}"}).json()
    image = admin.post(f"/api/projects/{project['id']}/images",
                       files=[("files", ("bare.png", encode_image(soil(WIDTH, HEIGHT)), "image/png"))]).json()[0]
    with server.client(user_token(admin, f"bare{image['id']}", "labeler", projects=(project["id"],))) as labeler:
        predicted = labeler.post(f"/api/images/{image['id']}/predict", json={"threshold": 0.05}).json()["rows"]
        polylines = [np.asarray(r["polyline"]) for r in predicted if len(r["polyline"]) >= 2]
        grid = [np.array([x, y]) for y in np.linspace(0.3, 0.7, 9) * HEIGHT for x in np.linspace(0.1, 0.9, 33) * WIDTH]
        far = [p for p in grid if all(distance_px(p, line)[0] > 1.5 * REACH_SHARE * WIDTH for line in polylines)]
        assert far, "bare soil leaves room without candidates"
        click = far[len(far) // 2]
        answer = labeler.post(f"/api/images/{image['id']}/row_at", json={"point": click.tolist()})
    assert answer.status_code == 200, answer.text
    row = answer.json()
    assert row["score"] is None, "no candidate: a row of the labeler's own"
    polyline = np.asarray(row["polyline"])
    assert distance_px(click, polyline)[0] < 1.0, "through the click"
    assert np.ptp(polyline[:, 1]) > 0.8 * HEIGHT, "from the bottom of the image to its top"
    direction = polyline[-1] - polyline[0]
    normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
    assert np.max(np.abs((polyline - polyline[0]) @ normal)) < 1.0, "straight"
    assert row["evidence"] < 0.1, "no plants along it"


def test_a_click_outside_the_image_or_not_a_point_is_refused_by_name(labeled_field):
    labeler, iid = labeled_field
    outside = labeler.post(f"/api/images/{iid}/row_at", json={"point": [WIDTH + 5, 10]})
    assert outside.status_code == 422
    assert outside.json()["detail"].startswith("point: ")
    assert f"outside the {WIDTH}x{HEIGHT} image" in outside.json()["detail"]
    short = labeler.post(f"/api/images/{iid}/row_at", json={"point": [5]})
    assert short.status_code == 422
    assert "point" in str(short.json()["detail"])
