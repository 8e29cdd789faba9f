"""Refinement moves predicted rows onto the plants of the photo (`rowdetr.refine`).

Each test renders a field by hand (round green plants centred on known lines over textured brown
soil, so the truth is exact), gives the refinement a wrong prior and checks where the row ends up.
"""

from __future__ import annotations

import numpy as np
import pytest

from rowdetr.geometry import RowCurve, fit_row
from rowdetr.refine import RefineSettings, refine_curves
from rowdetr.vegetation import plant_evidence
from tests.fields import PLANT_RGB, line, plant_row, soil


def curve_of(points: np.ndarray, width: int, height: int) -> np.ndarray:
    return fit_row(points, width, height).coeffs


def max_error_px(coeffs: np.ndarray, truth: np.ndarray, width: int, height: int) -> float:
    """The largest horizontal distance between a curve and a straight truth row, over the truth's rows.

    The curve must span them: a row moved sideways along its normals ends a pixel higher or lower.
    """
    ys = np.linspace(truth[:, 1].min() + 3, truth[:, 1].max() - 3, 50)
    curve_x = RowCurve(coeffs, width, height).x_at_y(ys)[:, 0]
    assert np.isfinite(curve_x).all(), "the refined row no longer spans its plants"
    truth_x = np.interp(ys, truth[::-1, 1], truth[::-1, 0])
    return float(np.max(np.abs(curve_x - truth_x)))


def shifted(coeffs: np.ndarray, dx_px: float, width: int) -> np.ndarray:
    moved = coeffs.copy()
    moved[0, -1] += dx_px / width
    return moved


@pytest.mark.parametrize("offset_px", [-10.0, -4.0, 3.0, 8.0])
def test_a_row_offset_by_k_pixels_comes_back_within_one_pixel(offset_px: float) -> None:
    width, height = 640, 384
    image = soil(width, height)
    rows = [line(200, 280, height), line(330, 330, height), line(460, 380, height)]
    for i, row in enumerate(rows):
        plant_row(image, row, radius=7, step=14, seed=i)
    priors = [shifted(curve_of(row, width, height), offset_px, width) for row in rows]

    refined = refine_curves(plant_evidence(image), priors, (width, height))

    errors = [max_error_px(r.coeffs, row, width, height) for r, row in zip(refined, rows, strict=True)]
    assert max(errors) < 1.0, f"max |Δx| per row after refining a {offset_px:+} px offset: {errors}"
    assert all(r.moved for r in refined)
    assert min(r.evidence for r in refined) > 0.5


def test_a_large_photo_is_refined_in_its_own_pixels() -> None:
    """A 1920×1080 photo whose prior is 18 px off (what a 320-px model's error becomes there)."""
    width, height = 1920, 1080
    image = soil(width, height)
    rows = [line(700, 860, height), line(1200, 1040, height)]
    for i, row in enumerate(rows):
        plant_row(image, row, radius=16, step=34, seed=i)
    priors = [shifted(curve_of(row, width, height), 18.0, width) for row in rows]

    refined = refine_curves(plant_evidence(image), priors, (width, height))

    errors = [max_error_px(r.coeffs, row, width, height) for r, row in zip(refined, rows, strict=True)]
    assert max(errors) < 1.5, errors
    assert [round(r.shift_px) for r in refined] == [18, 18]


def test_a_gap_in_the_plants_does_not_bend_the_row() -> None:
    width, height = 640, 384
    image = soil(width, height)
    row = line(300, 340, height)
    plant_row(image, row, radius=7, step=14, gap=(0.35, 0.75))
    weed_rng = np.random.default_rng(5)  # weeds in the gap, off the row, on one side
    yy, xx = np.mgrid[:height, :width]
    for _ in range(6):
        y = weed_rng.uniform(0.3, 0.6) * height
        x = np.interp(y, row[::-1, 1], row[::-1, 0]) + weed_rng.uniform(9, 13)
        image[(xx - x) ** 2 + (yy - y) ** 2 <= 4.0**2] = PLANT_RGB
    prior = shifted(curve_of(row, width, height), 6.0, width)

    refined = refine_curves(plant_evidence(image), [prior], (width, height))[0]

    assert refined.moved
    assert max_error_px(refined.coeffs, row, width, height) < 1.0


def test_a_row_never_crosses_its_neighbour() -> None:
    """Two rows 24 px apart; the left prior lies 14 px right of its plants, close to the right row's."""
    width, height = 640, 384
    image = soil(width, height)
    left, right = line(300, 300, height), line(324, 324, height)
    plant_row(image, left, radius=5, step=10, seed=1)
    plant_row(image, right, radius=5, step=10, seed=2)
    priors = [shifted(curve_of(left, width, height), 14.0, width), curve_of(right, width, height)]

    refined = refine_curves(plant_evidence(image), priors, (width, height))

    ys = np.linspace(5, height - 5, 60)
    left_x = RowCurve(refined[0].coeffs, width, height).x_at_y(ys)[:, 0]
    right_x = RowCurve(refined[1].coeffs, width, height).x_at_y(ys)[:, 0]
    assert np.all(right_x - left_x > 5.0), "the rows met"
    prior_gap = 24.0 - 14.0
    assert np.all(left_x >= 300 + 14.0 - RefineSettings().neighbour_share * prior_gap - 0.5), (
        "the left row moved further than its bound")
    assert max_error_px(refined[1].coeffs, right, width, height) < 1.0


def test_bare_soil_leaves_rows_untouched_and_scores_them_low() -> None:
    width, height = 640, 384
    image = soil(width, height, seed=7)
    priors = [curve_of(line(200, 260, height), width, height), curve_of(line(420, 380, height), width, height)]

    refined = refine_curves(plant_evidence(image), priors, (width, height))

    for prior, result in zip(priors, refined, strict=True):
        assert not result.moved
        np.testing.assert_array_equal(result.coeffs, prior)
        assert result.evidence < 0.05


def test_a_refined_row_keeps_the_chord_length_parameter() -> None:
    """U(λ), V(λ) of a refined row: refitting its own points at equal λ steps gives it back."""
    width, height = 640, 384
    image = soil(width, height)
    row = line(250, 330, height)
    plant_row(image, row, radius=7, step=14)
    refined = refine_curves(plant_evidence(image), [shifted(curve_of(row, width, height), 5.0, width)],
                            (width, height))[0]

    curve = RowCurve(refined.coeffs, width, height)
    again = fit_row(curve.resample_px(4.0), width, height)
    np.testing.assert_allclose(again.coeffs, refined.coeffs, atol=2e-3)
    assert curve.points_px(np.array([0.0]))[0, 1] > curve.points_px(np.array([1.0]))[0, 1], "camera end first"


def test_plants_on_part_of_a_row_shift_the_whole_row_without_bending_it() -> None:
    """Plants on the near 40 % only: the rest of the row follows the same shift, not an extrapolated curve."""
    width, height = 640, 384
    image = soil(width, height)
    row = line(280, 360, height)
    plant_row(image, row, radius=7, step=14, gap=(0.4, 1.0), seed=3)
    yy, xx = np.mgrid[:height, :width]
    for y, dx in ((330, 9.0), (300, 10.0)):  # two weeds beside the near plants tempt a bend
        x = np.interp(y, row[::-1, 1], row[::-1, 0]) + dx
        image[(xx - x) ** 2 + (yy - y) ** 2 <= 3.0**2] = PLANT_RGB
    prior = shifted(curve_of(row, width, height), -6.0, width)

    refined = refine_curves(plant_evidence(image), [prior], (width, height))[0]

    assert refined.moved
    assert max_error_px(refined.coeffs, row, width, height) < 1.0


def test_a_degree_3_refinement_follows_an_s_curve_a_quadratic_cannot() -> None:
    width, height = 640, 384
    image = soil(width, height)
    ys = np.linspace(height - 1, 0, 80)
    s_row = np.stack([320 + 8 * np.sin(2 * np.pi * (height - 1 - ys) / (height - 1)), ys], axis=1)
    plant_row(image, s_row, radius=6, step=12)
    prior = shifted(curve_of(s_row, width, height), 4.0, width)  # the best quadratic, a little off
    evidence = plant_evidence(image)

    quadratic = refine_curves(evidence, [prior], (width, height))[0]
    cubic = refine_curves(evidence, [prior], (width, height), RefineSettings(degree=3))[0]

    best_cubic = max_error_px(fit_row(s_row, width, height, degree=3).coeffs, s_row, width, height)
    assert cubic.coeffs.shape == (2, 4)
    assert max_error_px(cubic.coeffs, s_row, width, height) < best_cubic + 1.0
    assert max_error_px(quadratic.coeffs, s_row, width, height) > best_cubic + 3.0, "a quadratic cannot follow an S"
