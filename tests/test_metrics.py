"""Every metric on small cases computed by hand: perfect, shifted, missing, extra, curled rows.

The scene: a 640×384 image with four vertical rows at x = 100, 250, 400, 550 from y = 380 up to
y = 80 (11 vertices 30 px apart). The ego rows are 250 (left) and 400 (right).
"""

from __future__ import annotations

import numpy as np
import pytest

from rowdetr.metrics import crda, lpd, lpd_rowdetr, mpd, tusimple, tusimple_rowdetr
from rowdetr.metrics.rows import EvalImage, EvalRow
from rowdetr.metrics.tusimple import tusimple_image, tusimple_rowdetr_counts

W, H = 640, 384
XS = (100.0, 250.0, 400.0, 550.0)
YS = np.linspace(380.0, 80.0, 11)


def vertical(x: float, top: float = 80.0, shift: float = 0.0, score: float | None = None) -> EvalRow:
    ys = YS[top <= YS]
    return EvalRow(points=np.column_stack([np.full(len(ys), x + shift), ys]), score=score)


def scene(pred: list[EvalRow], gt: list[EvalRow] | None = None) -> EvalImage:
    return EvalImage("scene", W, H, gt=gt if gt is not None else [vertical(x) for x in XS], pred=pred)


PERFECT = scene([vertical(x) for x in XS])
SHIFTED_10 = scene([vertical(x, shift=10) for x in XS])
SHIFTED_25 = scene([vertical(x, shift=25) for x in XS])
MISSING_RIGHT_EGO = scene([vertical(x) for x in (100, 250, 550)])
EXTRA_FAR = scene([vertical(x) for x in XS] + [vertical(20)])

# A hook: up from the camera at x = 400, bending right over the top and back down to y = 180.
HOOK = np.array([[400, 380], [400, 180], [480, 100], [560, 180]], dtype=float)
HOOK_GT = [vertical(250), EvalRow(points=HOOK)]


# --- TuSimple, official lane.py semantics -------------------------------------------------------


def test_tusimple_perfect_and_within_threshold():
    for image in (PERFECT, SHIFTED_10):
        result = tusimple([image])
        assert (result.accuracy, result.fpr, result.fnr, result.f1) == (1.0, 0.0, 0.0, 1.0)


def test_tusimple_shift_beyond_20_px_misses_every_row():
    result = tusimple([SHIFTED_25])
    assert (result.accuracy, result.fpr, result.fnr, result.f1) == (0.0, 1.0, 1.0, 0.0)


def test_tusimple_missing_and_extra_rows():
    missing = tusimple([MISSING_RIGHT_EGO])
    assert missing.accuracy == pytest.approx(0.75)
    assert (missing.fpr, missing.fnr) == (0.0, 0.25)
    assert missing.f1 == pytest.approx(2 * 0.75 / 1.75)
    extra = tusimple([EXTRA_FAR])
    assert (extra.accuracy, extra.fpr, extra.fnr) == (1.0, pytest.approx(0.2), 0.0)
    assert extra.f1 == pytest.approx(2 * 0.8 / 1.8)


def test_tusimple_threshold_widens_with_the_row_angle():
    slanted = EvalRow(points=np.column_stack([100 + 0.5 * (380 - YS), YS]))  # dx/dy = -0.5
    shifted = EvalRow(points=slanted.points + [21.0, 0.0])  # 21 px < 20 / cos(atan 0.5) = 22.4
    assert tusimple_image(scene([shifted], gt=[slanted])).fn == 0.0
    assert tusimple_image(scene([vertical(100, shift=21)], gt=[vertical(100)])).fn == 1.0


def test_tusimple_counts_both_absent_samples_and_penalizes_overlong_predictions():
    # The short row covers 230..380 of the image's 80..380 band: 16 of 31 sample rows.
    short_gt = [vertical(100), vertical(250, top=230)]
    exact = tusimple_image(scene([vertical(100), vertical(250, top=230)], gt=short_gt))
    assert exact.accuracy == 1.0  # absent in both is correct, as in lane.py
    overlong = tusimple_image(scene([vertical(100), vertical(250)], gt=short_gt))
    assert overlong.fn == pytest.approx(0.5)  # 16/31 < 0.85: that row is a false negative


def test_tusimple_keeps_lane_py_rules_for_many_rows_and_too_many_predictions():
    six = [vertical(x) for x in (50, 150, 250, 350, 450, 550)]
    five_found = tusimple_image(scene(six[:5], gt=six))
    # lane.py: drop the worst accuracy, forgive one FN, normalize by min(4, n_gt).
    assert (five_found.accuracy, five_found.fp, five_found.fn) == (1.25, 0.0, 0.0)
    flooded = tusimple_image(scene([vertical(x) for x in range(20, 620, 80)], gt=[vertical(100)]))
    assert (flooded.accuracy, flooded.fp, flooded.fn) == (0.0, 0.0, 1.0)


def test_tusimple_follows_a_row_that_curls():
    assert tusimple([scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT)]).f1 == 1.0
    first_arm_only = EvalRow(points=HOOK[:3])
    result = tusimple_image(scene([vertical(250), first_arm_only], gt=HOOK_GT))
    assert result.fn == 0.5  # the arm coming back down is missed: the hook is not detected


# --- TuSimple as the RowDetr paper counts it ----------------------------------------------------


def test_tusimple_rowdetr_cases():
    assert tusimple_rowdetr([PERFECT]).f1 == 1.0
    assert tusimple_rowdetr([SHIFTED_10]).f1 == 1.0
    far = tusimple_rowdetr_counts(SHIFTED_25)
    assert (far.tp, far.fp, far.fn) == (0, 4, 4)  # pairs sharing no vertex are no match
    missing = tusimple_rowdetr([MISSING_RIGHT_EGO])
    assert (missing.tp, missing.fp, missing.fn) == (3, 0, 1)
    assert (missing.precision, missing.recall) == (1.0, 0.75)
    extra = tusimple_rowdetr([EXTRA_FAR])
    assert (extra.tp, extra.fp, extra.fn) == (4, 1, 0)
    assert extra.f1 == pytest.approx(2 * 0.8 / 1.8)


def test_tusimple_rowdetr_partial_match_is_a_false_positive_not_a_false_negative():
    half = tusimple_rowdetr_counts(scene([vertical(100, top=230)], gt=[vertical(100)]))
    assert (half.tp, half.fp, half.fn) == (0, 1, 0)  # 6 of 11 vertices: matched, but not a TP


def test_tusimple_rowdetr_curl():
    arm = tusimple_rowdetr_counts(scene([vertical(250), EvalRow(points=HOOK[:3])], gt=HOOK_GT))
    whole = tusimple_rowdetr_counts(scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT))
    assert (whole.tp, arm.tp) == (2, 1)


# --- LPD ----------------------------------------------------------------------------------------


def test_lpd_perfect_shifted_missing_extra():
    assert lpd([PERFECT]).lpd_px == 0.0
    shifted = lpd([SHIFTED_10])
    assert shifted.lpd_px == pytest.approx(10.0)
    assert shifted.lpd_fraction == pytest.approx(10.0 / W)
    # Without the 400 row the robot takes 550 for its right row: 150 px off on that side.
    assert lpd([MISSING_RIGHT_EGO]).lpd_px == pytest.approx(75.0)
    # No right-hand prediction at all: every pixel row of that side costs W.
    assert lpd([scene([vertical(100), vertical(250)])]).lpd_px == pytest.approx(W / 2)
    assert lpd([EXTRA_FAR]).lpd_px == 0.0  # an extra row far from the ego lane costs nothing
    centre = scene([vertical(x) for x in XS] + [vertical(330)])
    assert lpd([centre]).lpd_px == pytest.approx(35.0)  # but one inside the ego lane does


def test_lpd_averages_over_images_with_ground_truth():
    empty = EvalImage("empty", W, H, gt=[], pred=[vertical(100)])
    result = lpd([PERFECT, SHIFTED_10, empty])
    assert result.images == 2 and result.lpd_px == pytest.approx(5.0)


def test_lpd_on_a_curled_row():
    assert lpd([scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT)]).lpd_px == pytest.approx(0.0)
    # Only the first arm predicted: pixel rows 101..180 of the returning arm are |2y - 200| px
    # from the first arm's diagonal; the hook has 281 + 80 slots.
    expected_right = sum(2 * y - 200 for y in range(101, 181)) / 361
    arm = lpd([scene([vertical(250), EvalRow(points=HOOK[:3])], gt=HOOK_GT)])
    assert arm.lpd_px == pytest.approx(expected_right / 2)


def test_lpd_rowdetr_variant():
    assert lpd_rowdetr([PERFECT]).lpd == 0.0
    extent = 300 / H
    assert lpd_rowdetr([SHIFTED_10]).lpd == pytest.approx(11 * (10 / W) / extent)
    nothing = lpd_rowdetr([scene([])])
    assert nothing.lpd == pytest.approx(11 / extent)
    curled = lpd_rowdetr([scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT)])
    assert curled.lpd == pytest.approx(0.0, abs=1e-9)


# --- MPD ----------------------------------------------------------------------------------------


def test_mpd_cases():
    assert mpd([PERFECT]).mpd == pytest.approx(0.0, abs=1e-12)
    assert mpd([SHIFTED_10]).mpd == pytest.approx((10 / W) ** 2)
    assert mpd([MISSING_RIGHT_EGO]).mpd == pytest.approx(2 / 4)
    assert mpd([EXTRA_FAR]).mpd == pytest.approx(2 / 4)
    curled = mpd([scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT)])
    assert curled.mpd == pytest.approx(0.0, abs=1e-12)


def test_mpd_uses_the_exact_curve_when_the_prediction_has_one():
    from rowdetr.geometry import fit_row

    curve = fit_row(vertical(100, shift=10).points, W, H)
    exact = EvalRow(points=np.zeros((2, 2)), curve=curve)  # the polyline is ignored
    assert mpd([scene([exact], gt=[vertical(100)])]).mpd == pytest.approx((10 / W) ** 2)


# --- CRDA ---------------------------------------------------------------------------------------


def test_crda_cases():
    assert crda([PERFECT]).crda == pytest.approx(1.0)
    # Spacing 150 px, σ = 0.1: s = 1 - (10 / 15)².
    assert crda([SHIFTED_10]).crda == pytest.approx(1 - (10 / 15) ** 2)
    # Central rows are 250, 400 and 100; without the 400 prediction that third scores 0.
    assert crda([MISSING_RIGHT_EGO]).crda == pytest.approx(2 / 3)
    assert crda([EXTRA_FAR]).crda == pytest.approx(1.0)
    assert crda([scene([vertical(x, shift=15) for x in XS])]).crda == pytest.approx(0.0)


def test_crda_needs_two_rows_for_a_spacing_and_handles_a_curl():
    assert crda([scene([vertical(100)], gt=[vertical(100)])]).images == 0
    curled = crda([scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT)])
    assert curled.crda == pytest.approx(1.0)
