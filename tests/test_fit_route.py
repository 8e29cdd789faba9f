"""POST /api/fit on a real server: the fit a save would store, and the API's errors for everything else."""

from __future__ import annotations

import json

import pytest
from users import user_token

from annotations.rows import fit_points, fit_response

FIT_LIMIT = 256 * 1024  # the most a fit's body may weigh

ROW = [[120.0, 380.0], [150.5, 250.25], [200.0, 120.0], [260.0, 10.0]]


def expected(points, width=640, height=384, degree=2) -> dict:
    return fit_response(fit_points(points, width, height, degree)).model_dump()


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_a_labeler_gets_the_fit_of_the_points(server, admin, degree):
    with server.client(user_token(admin, "fitter", "labeler")) as labeler:
        answer = labeler.post("/api/fit", json={"points": ROW, "width": 640, "height": 384, "degree": degree})
    assert answer.status_code == 200 and answer.headers["content-type"] == "application/json"
    assert answer.json() == expected(ROW, degree=degree)
    assert len(answer.json()["u"]) == degree + 1


def test_the_browser_session_is_enough(server, admin):
    with server.client(token=None) as browser:
        browser.headers["origin"] = server.url  # what a browser sends from the server's own page
        assert browser.post("/api/login", json={"token": user_token(admin, "cookie", "labeler")}).status_code == 200
        answer = browser.post("/api/fit", json={"points": ROW, "width": 640, "height": 384})
    assert answer.status_code == 200 and answer.json() == expected(ROW)


def test_a_body_sent_in_chunks_gets_the_same_answer_and_one_past_the_limit_a_413(admin):
    body = json.dumps({"points": ROW, "width": 640, "height": 384}).encode()

    def chunks():
        for start in range(0, len(body), 7):  # Transfer-Encoding: chunked, several ASGI messages
            yield body[start:start + 7]

    chunked = admin.post("/api/fit", content=chunks(), headers={"content-type": "application/json"})
    assert chunked.status_code == 200 and chunked.json() == expected(ROW)
    padded = body[:-1] + b" " * (FIT_LIMIT - len(body)) + b"}"  # exactly at the limit
    big = admin.post("/api/fit", content=padded, headers={"content-type": "application/json"})
    assert big.status_code == 200 and big.json() == expected(ROW)
    too_big = admin.post("/api/fit", content=padded + b" ", headers={"content-type": "application/json"})
    assert too_big.status_code == 413 and "256 kB" in too_big.json()["detail"]


def test_errors_are_the_routes_own_and_the_connection_stays_usable(server, admin):
    with server.client(token=None) as anonymous:
        missing = anonymous.post("/api/fit", json={"points": ROW, "width": 640, "height": 384})
        assert missing.status_code == 401 and missing.headers["www-authenticate"] == "Bearer"
        assert "authentication required" in missing.json()["detail"]
    with server.client(token="not-a-token") as stranger:
        assert stranger.post("/api/fit", json={"points": ROW, "width": 640, "height": 384}).json() == {
            "detail": "invalid token"}
    cases = [
        ({"points": ROW, "width": 640, "height": 384, "colour": "red"}, "colour: unknown field"),
        ({"points": ROW, "width": 640}, "height: Field required"),
        ({"points": [[1.0, 1.0], [900.0, 5.0]], "width": 640, "height": 384}, "outside the 640x384 image"),
        ({"points": [[1.0, 1.0], [1.0, 1.0]], "width": 640, "height": 384}, "needs at least 2 distinct points"),
        ({"points": [[1.0, "a"], [5.0, 5.0]], "width": 640, "height": 384}, "points[0][1]"),
    ]
    for body, reason in cases:
        answer = admin.post("/api/fit", json=body)
        assert answer.status_code == 422 and reason in answer.json()["detail"], (body, answer.text)
        assert admin.post("/api/fit", json={"points": ROW, "width": 640, "height": 384}).json() == expected(ROW)
    broken = admin.post("/api/fit", content=b'{"points": [[1, 2], ', headers={"content-type": "application/json"})
    assert broken.status_code == 422 and "JSON" in broken.json()["detail"], broken.text
    as_text = admin.post("/api/fit", content=json.dumps({"points": ROW, "width": 640, "height": 384}),
                         headers={"content-type": "text/plain"})
    assert as_text.status_code == 422, as_text.text  # FastAPI's rule: a JSON body is sent as JSON
