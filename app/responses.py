"""Answers the server builds itself, sent as they are.

bench/server.py, uncached-predict target; not yet measured there against FastAPI's own answer (docs/benchmarks.md).
"""

from __future__ import annotations

from fastapi import Response
from pydantic import BaseModel

JSON_MEDIA_TYPE = "application/json"


def json_response(answer: BaseModel, status_code: int = 200) -> Response:
    """A model the server made, serialized once by pydantic-core, without FastAPI validating it again.

    For the answers that are large or frequent (predictions, fits); the route keeps `response_model`,
    so /docs still describes what it returns.
    """
    return Response(answer.model_dump_json(), status_code=status_code, media_type=JSON_MEDIA_TYPE)
