"""POST /api/fit: the server's row fit, for clients that preview rows without fitting them themselves.

The browser editor runs the same fit in JavaScript (static/js/geometry.js); this route is for scripts
and other tools, and answers exactly what a save would store.
"""

from __future__ import annotations

from fastapi import APIRouter

from annotations.rows import answer_fit
from annotations.schemas import FitRequest, FitResponse

from ..deps import LabelerDep

router = APIRouter(tags=["fit"])


@router.post("/api/fit", response_model=FitResponse)
async def fit(body: FitRequest, _: LabelerDep) -> FitResponse:
    """Async: a fit is a fraction of a millisecond of compiled code and reads nothing, less than a thread hop."""
    return answer_fit(body)
