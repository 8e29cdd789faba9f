"""POST /api/fit through the fast path in front of FastAPI (app/fast_fit.py), on a real server.

A fit that succeeds is answered by the middleware; everything else must reach the FastAPI route with
its body intact and get the route's own error. These tests hold both halves to the same contract.
"""

from __future__ import annotations

import asyncio
import json

import pytest
from users import user_token

from annotations.rows import fit_points, fit_response
from annotations.schemas import Role
from annotations.store import Store
from app.fast_fit import MAX_FAST_BODY_BYTES, FastFit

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


def test_a_body_sent_in_chunks_or_too_big_for_the_fast_path_gets_the_same_answer(admin):
    body = json.dumps({"points": ROW, "width": 640, "height": 384}).encode()

    def chunks():
        for start in range(0, len(body), 7):  # Transfer-Encoding: chunked, several ASGI messages
            yield body[start:start + 7]

    chunked = admin.post("/api/fit", content=chunks(), headers={"content-type": "application/json"})
    assert chunked.status_code == 200 and chunked.json() == expected(ROW)
    padded = body[:-1] + b" " * (MAX_FAST_BODY_BYTES - len(body)) + b"}"  # at the fast path's limit: the route answers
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


def test_a_successful_fit_is_answered_without_the_app_behind_and_an_error_reaches_it(tmp_path):
    """The point of the fast path: FastAPI's layers only see the requests that fail."""
    store = Store(f"sqlite:///{tmp_path / 'rowdetr.db'}", tmp_path / "images")
    user = store.add_user("ana", Role.labeler).user
    reached: list[bytes] = []

    async def behind(scope, receive, send):  # stands where the FastAPI app would be
        body = b""
        while True:
            message = await receive()
            body += message.get("body", b"")
            if not message.get("more_body"):
                break
        reached.append(body)
        await send({"type": "http.response.start", "status": 418, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    async def post(body: bytes, in_pieces: int = 1) -> tuple[int, bytes]:
        size = -(-len(body) // in_pieces)
        messages = [{"type": "http.request", "body": body[i:i + size], "more_body": i + size < len(body)}
                    for i in range(0, len(body), size)]
        sent: list[dict] = []

        async def receive():
            return messages.pop(0) if messages else {"type": "http.disconnect"}

        async def send(message):
            sent.append(message)

        scope = {"type": "http", "method": "POST", "path": "/api/fit", "query_string": b"",
                 "headers": [(b"content-type", b"application/json")],
                 "state": {"user": user}}  # what the request guard in front leaves
        await FastFit(behind)(scope, receive, send)
        return sent[0]["status"], sent[1]["body"]

    good = json.dumps({"points": ROW, "width": 640, "height": 384}).encode()
    status, body = asyncio.run(post(good, in_pieces=3))
    assert status == 200 and json.loads(body) == expected(ROW) and reached == []
    bad = json.dumps({"points": ROW[:1], "width": 640, "height": 384}).encode()
    assert asyncio.run(post(bad, in_pieces=2))[0] == 418 and reached == [bad]  # replayed whole
    store.close()
