"""Every metric on small cases computed by hand: perfect, shifted, missing, extra, curled rows.

The scene: a 640×384 image with four vertical rows at x = 100, 250, 400, 550 from y = 380 up to
y = 80 (11 vertices 30 px apart). The ego rows are 250 (left) and 400 (right). lpd_rowdetr has its
own, smaller scene (100×50, described in its section).
"""

from __future__ import annotations

import numpy as np
import pytest

from rowdetr.geometry import curve_from_coeffs
from rowdetr.metrics import crda, lpd, lpd_rowdetr, mpd, tusimple, tusimple_rowdetr
from rowdetr.metrics.lpd import matching_curve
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
    for name, image in (("perfect", PERFECT), ("shifted 10 px", SHIFTED_10)):
        result = tusimple([image])
        assert result.accuracy == 1.0, name
        assert result.fpr == 0.0, name
        assert result.fnr == 0.0, name
        assert result.f1 == 1.0, name


def test_tusimple_shift_beyond_20_px_misses_every_row():
    result = tusimple([SHIFTED_25])
    assert result.accuracy == 0.0
    assert result.fpr == 1.0
    assert result.fnr == 1.0
    assert result.f1 == 0.0


def test_tusimple_missing_and_extra_rows():
    missing = tusimple([MISSING_RIGHT_EGO])
    assert missing.accuracy == pytest.approx(0.75)
    assert missing.fpr == 0.0
    assert missing.fnr == 0.25
    assert missing.f1 == pytest.approx(2 * 0.75 / 1.75)
    extra = tusimple([EXTRA_FAR])
    assert extra.accuracy == 1.0
    assert extra.fpr == pytest.approx(0.2)
    assert extra.fnr == 0.0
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
    assert five_found.accuracy == 1.25
    assert five_found.fp == 0.0
    assert five_found.fn == 0.0
    flooded = tusimple_image(scene([vertical(x) for x in range(20, 620, 80)], gt=[vertical(100)]))
    assert flooded.accuracy == 0.0
    assert flooded.fp == 0.0
    assert flooded.fn == 1.0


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
    # Pairs sharing no vertex are no match.
    assert far.tp == 0
    assert far.fp == 4
    assert far.fn == 4
    missing = tusimple_rowdetr([MISSING_RIGHT_EGO])
    assert missing.tp == 3
    assert missing.fp == 0
    assert missing.fn == 1
    assert missing.precision == 1.0
    assert missing.recall == 0.75
    extra = tusimple_rowdetr([EXTRA_FAR])
    assert extra.tp == 4
    assert extra.fp == 1
    assert extra.fn == 0
    assert extra.f1 == pytest.approx(2 * 0.8 / 1.8)


def test_tusimple_rowdetr_partial_match_is_a_false_positive_not_a_false_negative():
    half = tusimple_rowdetr_counts(scene([vertical(100, top=230)], gt=[vertical(100)]))
    # 6 of 11 vertices: matched, but not a TP.
    assert half.tp == 0
    assert half.fp == 1
    assert half.fn == 0


def test_tusimple_rowdetr_curl():
    arm = tusimple_rowdetr_counts(scene([vertical(250), EvalRow(points=HOOK[:3])], gt=HOOK_GT))
    whole = tusimple_rowdetr_counts(scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT))
    assert whole.tp == 2
    assert arm.tp == 1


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
    assert result.images == 2
    assert result.lpd_px == pytest.approx(5.0)


def test_lpd_on_a_curled_row():
    assert lpd([scene([vertical(250), EvalRow(points=HOOK)], gt=HOOK_GT)]).lpd_px == pytest.approx(0.0)
    # Only the first arm predicted: pixel rows 101..180 of the returning arm are |2y - 200| px
    # from the first arm's diagonal; the hook has 281 + 80 slots.
    expected_right = sum(2 * y - 200 for y in range(101, 181)) / 361
    arm = lpd([scene([vertical(250), EvalRow(points=HOOK[:3])], gt=HOOK_GT)])
    assert arm.lpd_px == pytest.approx(expected_right / 2)


# --- lpd_rowdetr: the reference code's LPD, worked by hand on a 100×50 image ---------------------
#
# Ground-truth rows are vertical polylines with 5 vertices at y = 45, 35, 25, 15, 5 (extent 40 px).
# Predictions are exact curves: `straight(x)` is U(λ) = x/100, V(λ) = 1 − 0.9λ (y = 50 − 45λ), so
# V(λ) = y/50 has the single root λ = (1 − y/50)/0.9 and the curve lies at x at every vertex.
# With both sides present, ego rows are the nearest to x = 50 on either side; a row's value is
# Σ |Δx| px (a missed vertex: W = 100) / 40 px; LPD is the mean over the pooled row values.

RW, RH = 100, 50
RYS = np.array([45.0, 35.0, 25.0, 15.0, 5.0])


def gt_row(x: float) -> EvalRow:
    return EvalRow(points=np.column_stack([np.full(len(RYS), x), RYS]))


def curve_row(u: list[float], v: list[float], score: float | None = None) -> EvalRow:
    curve = curve_from_coeffs(np.array([u, v]), RW, RH)
    return EvalRow(points=curve.sample_px(11), score=score, curve=curve)


def straight(x: float, score: float | None = None) -> EvalRow:
    return curve_row([0.0, 0.0, x / RW], [0.0, -0.9, 1.0], score)


def small(gt_xs: list[float], pred: list[EvalRow]) -> EvalImage:
    return EvalImage("small", RW, RH, gt=[gt_row(x) for x in gt_xs], pred=pred)


def test_lpd_rowdetr_exact_match_is_zero():
    result = lpd_rowdetr([small([30, 70], [straight(30), straight(70)])])
    assert result.lpd == pytest.approx(0.0, abs=1e-9)
    assert result.rows == 2
    assert result.missed_points == 0


def test_lpd_rowdetr_is_pixel_error_over_pixel_height():
    # Left ego row predicted 4 px off: 5 vertices × 4 px = 20 px over 40 px = 0.5; right: 0.
    # Mean of the two rows: 0.25 (as a fraction of W over a fraction of H it would be 0.125).
    assert lpd_rowdetr([small([30, 70], [straight(34), straight(70)])]).lpd == pytest.approx(0.25)


def test_lpd_rowdetr_reproduces_the_issue_figure_on_640x384_polylines():
    # Polyline predictions are fitted first; 11 vertices × 10 px over 300 px, on both ego rows.
    assert lpd_rowdetr([SHIFTED_10]).lpd == pytest.approx(11 * 10 / 300)


def test_lpd_rowdetr_skips_an_unmatched_ego_row():
    # One prediction, at 34: Hungarian gives it to the row at 30 (0.04² against 0.36²); the right
    # ego row at 70 is matched to nothing and skipped: only 20 / 40 = 0.5 is pooled. Were it
    # charged W per vertex (12.5), the mean would be 6.5.
    result = lpd_rowdetr([small([30, 70], [straight(34)])])
    assert result.lpd == pytest.approx(0.5)
    assert result.rows == 1


def test_lpd_rowdetr_misses_a_vertex_unless_v_equals_y_has_one_root():
    # Left prediction: U = 0.32 (x = 32, 2 px off wherever it is counted), y(λ) = 20 + 10(λ − 1.5)²,
    # i.e. V = [0.2, −0.6, 0.85]. Roots of y(λ) = y* in the window [−0.8, 2.5]:
    #   y* = 45: λ = 1.5 ± √2.5 = −0.081, 3.081 → one (−0.081)  → 2 px
    #   y* = 35: λ = 1.5 ± √1.5 =  0.275, 2.725 → one (0.275)   → 2 px
    #   y* = 25: λ = 1.5 ± √0.5 =  0.793, 2.207 → two           → missed, 100 px
    #   y* = 15, 5: above the apex at y = 20 → none              → missed, 100 px each
    # Left row (2 + 2 + 300) / 40 = 7.6, right row 0: mean 3.8. A window of [0, 1] would turn the
    # first vertex into a miss and the third into a hit.
    curl = curve_row([0.0, 0.0, 0.32], [0.2, -0.6, 0.85])
    result = lpd_rowdetr([small([30, 70], [curl, straight(70)])])
    assert result.lpd == pytest.approx(3.8)
    assert result.missed_points == 3


def test_lpd_rowdetr_counts_roots_out_to_lambda_two_and_a_half():
    # Right prediction: U = 0.7, V = 1 − 0.32λ, a row that ends at y = 34 (λ = 1). V(λ) = y*/50
    # has λ = (1 − y*/50) / 0.32 = 0.3125, 0.9375, 1.5625, 2.1875, 2.8125: the first four lie in
    # [−0.8, 2.5] and are exact hits (x = 70), the last is outside: missed, 100 px.
    # Right row 100 / 40 = 2.5, left row 0: mean 1.25 (a window of [0, 1] would miss three: 3.75).
    short = curve_row([0.0, 0.0, 0.7], [0.0, -0.32, 1.0])
    result = lpd_rowdetr([small([30, 70], [straight(30), short])])
    assert result.lpd == pytest.approx(1.25)
    assert result.missed_points == 1


def test_lpd_rowdetr_pairs_ego_rows_by_hungarian_matching():
    # Rows at 10, 30, 70; predictions at 26, 40, 70. The cheapest one-to-one pairing gives 26 to
    # 10 and 40 to 30 (16² + 10² = 356 against 4² + 30² = 916 the other way round), so the left
    # ego row costs 5 × 10 / 40 = 1.25, though 26 lies nearer to it: mean (1.25 + 0) / 2 = 0.625.
    crossed = small([10, 30, 70], [straight(26), straight(40), straight(70)])
    assert lpd_rowdetr([crossed]).lpd == pytest.approx(0.625)
    # Predictions at 8, 31, 45, 70: 31 goes to 30 (45 stays unmatched, though it is the prediction
    # nearest the centre on the left): 5 × 1 / 40 = 0.125, mean 0.0625.
    spare = small([10, 30, 70], [straight(8), straight(31), straight(45), straight(70)])
    assert lpd_rowdetr([spare]).lpd == pytest.approx(0.0625)


def test_lpd_rowdetr_takes_ego_rows_from_the_ground_truth_line_fit_at_y_equals_h():
    # A diagonal row x = y + 0.5 (vertices x = 45.5 ... 5.5) meets y = H = 50 at x = 50.5, right of
    # the centre by 0.5: it is the right ego row, not the row at 80 (at y = H − 1 it would be at
    # 49.5, the left ego row). Its prediction is exact, the one at 30 too: LPD 0, though the row
    # at 80, not ego, is predicted 10 px off.
    diagonal = EvalRow(points=np.column_stack([RYS + 0.5, RYS]))
    image = EvalImage("diagonal", RW, RH, gt=[gt_row(30), diagonal, gt_row(80)],
                      pred=[straight(30), curve_row([0.0, -0.45, 0.505], [0.0, -0.9, 1.0]), straight(90)])
    assert lpd_rowdetr([image]).lpd == pytest.approx(0.0, abs=1e-9)


def test_lpd_rowdetr_image_without_ego_rows_on_both_sides_adds_two_zeros():
    # Image 1 pools 0.5 and 0; image 2 has ground truth on the left only (10, 30): it adds 0 and 0
    # whatever is predicted. Mean 0.5 / 4 = 0.125.
    one_sided = small([10, 30], [straight(45)])
    result = lpd_rowdetr([small([30, 70], [straight(34), straight(70)]), one_sided])
    assert result.lpd == pytest.approx(0.125)
    assert result.images == 2


def test_lpd_rowdetr_batch_without_a_matched_ego_row_counts_two_tens():
    shifted = small([30, 70], [straight(34), straight(70)])  # pools 0.5, 0
    nothing = small([30, 70], [])  # both ego rows unmatched: pools nothing
    # One batch of 20 (the reference's test script): 0.5, 0 → 0.25.
    assert lpd_rowdetr([shifted, nothing]).lpd == pytest.approx(0.25)
    # Batches of one: the empty batch counts as 10, 10 → (0.5 + 0 + 10 + 10) / 4 = 5.125.
    assert lpd_rowdetr([shifted, nothing], batch_size=1).lpd == pytest.approx(5.125)


def test_lpd_rowdetr_keeps_only_predictions_scoring_above_one_half():
    # The prediction at 70 scores exactly 0.5: dropped, so the right ego row is unmatched and
    # skipped; only the left row's 0.5 is pooled (kept, the mean would be 0.25).
    image = small([30, 70], [straight(34, score=0.9), straight(70, score=0.5)])
    assert lpd_rowdetr([image]).lpd == pytest.approx(0.5)


def test_lpd_rowdetr_matching_curve_extends_the_row_to_the_bottom_edge():
    # Vertical row at 30: its line meets y = H at (30, 50), added as the first point; λ runs
    # 0, 1/9, 3/9, 5/9, 7/9, 1 down the y's, so U = 0.3 and V = 1 − 0.9λ.
    np.testing.assert_allclose(matching_curve(gt_row(30), RW, RH, 2), [[0, 0, 0.3], [0, -0.9, 1.0]], atol=1e-12)
    # Row x = 60 + y, vertices listed top first (65, 5) ... (95, 35): its line meets y = H at
    # x = 110, off the image, so the point moves to the side x = 100, at y = 40 on the line; it is
    # nearer the last vertex, so it is appended and the list reversed. Normalized chords 1, 2, 2, 2
    # (× 0.05√5) give λ = 0, 1/7, 3/7, 5/7, 1: U = 1 − 0.35λ, V = 0.8 − 0.7λ.
    ys = np.array([5.0, 15.0, 25.0, 35.0])
    slanted = EvalRow(points=np.column_stack([60 + ys, ys]))
    np.testing.assert_allclose(matching_curve(slanted, RW, RH, 2), [[0, -0.35, 1.0], [0, -0.7, 0.8]], atol=1e-12)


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
