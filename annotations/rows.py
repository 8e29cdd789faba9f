"""Turning a row's points into a stored row: the one rule shared by the HTTP API and the importers.

A row is what a labeler clicked (or the model drew), in pixels. The server keeps those points exactly and fits
U(λ), V(λ) to them with `rowdetr.geometry.fit_row`, so a saved annotation, a /api/fit preview and an imported
file all give the same curve for the same points. The rules here are stricter than `fit_row`'s:

- every point lies inside the image, 0 <= x <= width and 0 <= y <= height (the model's loose margin is for its
  own overshooting curves; a person's click outside the image is a mistake worth reporting);
- two distinct points are enough: with fewer than degree + 1 the highest degree the points allow is fitted and
  the coefficients are padded with leading zeros, so a 2-click straight row is a valid degree-2 row and every
  stored row has the same number of coefficients.
"""

from __future__ import annotations

import math
import numbers
import uuid
from collections.abc import Sequence

import numpy as np

from annotations.schemas import MAX_ROWS_PER_IMAGE, FitRequest, FitResponse, Row, RowInput
from rowdetr.geometry import DEFAULT_DEGREE, RowFit, RowGeometryError, fit_row

ID_LENGTH = 12  # hex digits of a new row id: short enough to read, 48 bits against collisions in one image


class RowError(ValueError):
    """A row that cannot be stored. `index` says which row of a request (None: not known at this level)."""

    def __init__(self, reason: str, index: int | None = None):
        self.reason = reason
        self.index = index
        super().__init__(f"rows[{index}]: {reason}" if index is not None else reason)

    def at(self, index: int) -> RowError:
        """The same error, naming row `index` (fit_points does not know which row it fits)."""
        return RowError(self.reason, index)


def _check_size(width: int, height: int) -> None:
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
            raise RowError(f"image {name} must be a positive integer, got {value!r}")


def _check_points(points: Sequence[Sequence[float]], width: int, height: int) -> np.ndarray:
    """Each point finite and inside the image; the first bad one is named with its index and coordinates."""
    for i, point in enumerate(points):
        if len(point) != 2:
            raise RowError(f"point {i} must be [x, y], got {list(point)!r}")
        x, y = point
        # Floats (what JSON and the API's schema give) pass at once, before the much slower ABC check.
        if not (type(x) is float and type(y) is float) and not all(
                isinstance(c, numbers.Real) and not isinstance(c, bool | np.bool_) for c in (x, y)):
            raise RowError(f"point {i} must be two numbers, got {list(point)!r}")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise RowError(f"point {i} is not finite: [{x!r}, {y!r}]")
        if not (0 <= x <= width and 0 <= y <= height):
            raise RowError(f"point {i} [{x!r}, {y!r}] lies outside the {width}x{height} image")
    return np.asarray(points, dtype=np.float64).reshape(-1, 2)


def fit_points(points: list[list[float]], width: int, height: int, degree: int = DEFAULT_DEGREE) -> RowFit:
    """Fit a row to pixel points inside a width x height image; coefficients always have degree + 1 columns.

    Raises RowError (index None) for points outside the image, non-finite numbers or fewer than 2 distinct
    points, and for anything `fit_row` refuses.
    """
    if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 1:
        raise RowError(f"degree must be an integer >= 1, got {degree!r}")
    _check_size(width, height)
    try:
        return fit_row(_check_points(points, width, height), int(width), int(height), int(degree), lower_degree=True)
    except RowGeometryError as error:
        raise RowError(str(error)) from error


def answer_fit(request: FitRequest) -> FitResponse:
    """/api/fit's answer to a request (RowError where the points cannot be fitted)."""
    return fit_response(fit_points(request.points, request.width, request.height, request.degree))


def fit_response(fit: RowFit) -> FitResponse:
    """What /api/fit returns: the curve, each point's λ, the curve drawn in pixels and how well it fits.

    Built unvalidated (`model_construct`): every value is a float numpy just made, and validating the
    few hundred numbers again would add a noticeable share to the fit itself.
    """
    return FitResponse.model_construct(
        u=fit.coeffs[0].tolist(),
        v=fit.coeffs[1].tolist(),
        lambdas=fit.lambdas.tolist(),
        polyline=fit.resample_px().tolist(),
        rms_px=float(fit.rms_px),
    )


def new_row_id() -> str:
    return uuid.uuid4().hex[:ID_LENGTH]


def make_rows(inputs: list[RowInput], width: int, height: int) -> list[Row]:
    """Fit every row of one image and give new rows an id; the stored points are exactly the given ones.

    Raises RowError naming the row: a row that cannot be fitted, an empty id, an id used twice in one request.
    """
    if len(inputs) > MAX_ROWS_PER_IMAGE:
        raise RowError(f"{len(inputs)} rows in one image, the limit is {MAX_ROWS_PER_IMAGE}")
    given: dict[str, int] = {}
    for index, row in enumerate(inputs):
        if row.id is None:
            continue
        if not row.id.strip():
            raise RowError("id must not be empty (leave it out to get a new one)", index)
        if row.id in given:
            raise RowError(f"duplicate id {row.id!r} (also rows[{given[row.id]}])", index)
        given[row.id] = index
    used = set(given)
    rows: list[Row] = []
    for index, row in enumerate(inputs):
        try:
            fit = fit_points(row.points, width, height)
        except RowError as error:
            raise error.at(index) from error
        row_id = row.id
        if row_id is None:
            row_id = new_row_id()
            while row_id in used:
                row_id = new_row_id()
            used.add(row_id)
        rows.append(
            Row(
                id=row_id,
                label=row.label,
                points=[list(point) for point in row.points],
                u=fit.coeffs[0].tolist(),
                v=fit.coeffs[1].tolist(),
                source=row.source,
                score=row.score,
            )
        )
    return rows
