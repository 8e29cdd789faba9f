"""POST /api/fit: the server's row fit, which the browser uses while a vertex is dragged."""

from __future__ import annotations

from fastapi import APIRouter

from annotations.rows import answer_fit
from annotations.schemas import FitRequest, FitResponse

from ..deps import LabelerDep

router = APIRouter(tags=["fit"])


@router.post("/api/fit", response_model=FitResponse)
async def fit(body: FitRequest, _: LabelerDep) -> FitResponse:
    """Async on purpose: a fit is a fraction of a millisecond (compiled), cheaper than a thread hop."""
    return answer_fit(body)
