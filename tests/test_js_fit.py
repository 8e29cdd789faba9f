"""The browser's row geometry (static/js/geometry.js) gives the server's answers, checked in Node, no browser.

The editor fits a row itself while a vertex is dragged and turns a prediction's polylines into vertices;
the server fits the same points on save (`annotations.rows.fit_points`) and makes the same vertices for
pre-labels (`app.jobs.vertices_along`). A labeler sees one curve only if both agree, so each test builds
hard cases here, computes the server's answers and holds tests/js/fit_harness.mjs's answers against them:
the same curve (coefficients, λ, RMS, the curve and the SVG path drawn), the same refusal message, the
same vertices to the last digit.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import struct
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from annotations.rows import RowError, fit_points
from app.jobs import vertices_along

HARNESS = Path(__file__).parent / "js" / "fit_harness.mjs"
NODE_PATHS = ("/usr/bin/node", "/usr/local/bin/node")
W, H = 640, 384
RTOL = 1e-9  # the JS solves by Householder QR, numpy by SVD: they agree to rounding, far inside this
GRID = np.linspace(0.0, 1.0, 33)  # λ at which both curves are evaluated
PATH_ROUNDING_PX = 0.0051  # curvePath writes its numbers to 0.01 px


@dataclass(frozen=True)
class FitCase:
    name: str
    points: list[list[float]]
    width: int = W
    height: int = H
    degree: int = 2


def node() -> str:
    """The Node binary: on PATH or at a fixed place; its absence is a failure, not a reason to skip."""
    found = shutil.which("node") or next((p for p in NODE_PATHS if Path(p).is_file()), None)
    if found is None:
        pytest.fail("Node.js is needed to check static/js/geometry.js against the server's fit, and none was "
                    f"found on PATH or at {', '.join(NODE_PATHS)}: install it (apt-get install nodejs, Node >= 18)")
    return found


def js_number(value: float) -> float | str:
    """A coordinate as JSON can carry it: NaN and infinities travel as the strings Number() reads back."""
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"
    return value


def float_bits(value: float) -> str:
    """A double as the 16 hex digits of its bits, which carry any double (NaN, -0.0) exactly to Node."""
    return struct.pack(">d", value).hex()


def run_js(fits: Sequence[FitCase] = (), vertices: Sequence[tuple[list[list[float]], int]] = (),
           floats: Sequence[float] = ()) -> dict:
    """geometry.js's answers to the cases, from one Node process (`floats` as its pyFloat writes them)."""
    payload = {
        "fits": [{"points": [[js_number(c) for c in p] for p in case.points], "width": case.width,
                  "height": case.height, "degree": case.degree, "lambdas": GRID.tolist()} for case in fits],
        "vertices": [{"polyline": polyline, "count": count} for polyline, count in vertices],
        "floats": [float_bits(x) for x in floats],
    }
    done = subprocess.run([node(), str(HARNESS)], input=json.dumps(payload, allow_nan=False), capture_output=True,
                          text=True, timeout=120, check=False)
    assert done.returncode == 0, f"the harness failed:\n{done.stderr}"
    return json.loads(done.stdout)


def bezier_points(path: str) -> np.ndarray:
    """The pixel points the SVG path data of curvePath passes through, at GRID for a cubic Bézier."""
    numbers = np.array([float(x) for x in re.findall(r"-?[\d.]+(?:e[-+]?\d+)?", path)]).reshape(-1, 2)
    if "C" not in path:
        return numbers  # a sampled path: the curve at λ = i / 64
    p0, p1, p2, p3 = numbers
    t = GRID[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def assert_same_fits(cases: list[FitCase]) -> None:
    """Each case fitted alike by the server and the browser, or refused by both with the same message."""
    answers = run_js(fits=cases)["fits"]
    assert len(answers) == len(cases)
    for case, js in zip(cases, answers, strict=True):
        assert "crash" not in js, f"{case.name}: geometry.js threw {js.get('crash')}"
        try:
            fit = fit_points(case.points, case.width, case.height, case.degree)
        except RowError as error:
            assert js.get("error") == error.reason, f"{case.name}: the server refuses with {error.reason!r}"
            continue
        assert "error" not in js, f"{case.name}: the server fits it, the browser refuses: {js['error']}"
        scale = max(1.0, float(np.abs(fit.coeffs).max()))
        np.testing.assert_allclose(js["u"], fit.coeffs[0], rtol=RTOL, atol=RTOL * scale, err_msg=f"{case.name}: u")
        np.testing.assert_allclose(js["v"], fit.coeffs[1], rtol=RTOL, atol=RTOL * scale, err_msg=f"{case.name}: v")
        np.testing.assert_allclose(js["lambdas"], fit.lambdas, rtol=0, atol=RTOL, err_msg=f"{case.name}: λ")
        size = max(case.width, case.height)
        assert js["rmsPx"] == pytest.approx(fit.rms_px, rel=RTOL, abs=RTOL * size), f"{case.name}: RMS"
        np.testing.assert_allclose(js["curve"], fit.points_px(GRID), rtol=0, atol=RTOL * size,
                                   err_msg=f"{case.name}: the curve")
        drawn = bezier_points(js["path"])
        expected = fit.points_px(GRID if "C" in js["path"] else np.linspace(0.0, 1.0, 65))
        np.testing.assert_allclose(drawn, expected, rtol=0, atol=PATH_ROUNDING_PX,
                                   err_msg=f"{case.name}: the drawn path is not the fitted curve")


def shuffled(points: np.ndarray, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).permutation(points)


def along(t: np.ndarray, x, y) -> np.ndarray:
    return np.stack([x(t), y(t)], axis=1)


# ------------------------------------------------------------------------------------------------
# Fits


def test_curls_fit_alike():
    """Rows that bend back on themselves: the order along the row and λ decide the fit."""
    t = np.linspace(0.0, 1.0, 12)
    theta = 1.6 * np.pi * t
    spiral = along(t, lambda _: 320 + (150 - 80 * t) * np.cos(theta), lambda _: 190 + (150 - 80 * t) * np.sin(theta))
    hook = along(t, lambda s: 120 + 450 * s - 300 * s**2, lambda s: 370 - 340 * s + 250 * s**3)
    s_bend = along(t, lambda s: 320 + 200 * np.sin(2 * np.pi * s), lambda s: 380 - 370 * s)
    cases = [FitCase(f"{name} degree {d}", pts.tolist(), degree=d)
             for name, pts in (("spiral", spiral), ("hook", hook), ("s-bend", s_bend)) for d in (1, 2, 3, 5)]
    cases += [FitCase("spiral drawn from its far end", spiral[::-1].tolist()),
              FitCase("hook shuffled", shuffled(hook, 3).tolist(), degree=3)]
    assert_same_fits(cases)


def test_horizontal_rows_fit_alike():
    """Both ends at the same height: the end with the smaller x is the camera end, in both."""
    xs = np.linspace(600.0, 40.0, 9)
    cases = [
        FitCase("level, right to left", [[x, 200.0] for x in xs]),
        FitCase("level, left to right", [[x, 200.0] for x in xs[::-1]]),
        FitCase("level, shuffled", shuffled(np.stack([xs, np.full(9, 200.0)], 1), 1).tolist()),
        FitCase("on the top border", [[x, 0.0] for x in xs]),
        FitCase("on the bottom border", [[x, float(H)] for x in xs], degree=3),
        FitCase("level, two clicks", [[600.0, 100.0], [20.0, 100.0]]),
        FitCase("almost level", [[x, 200.0 + 0.3 * np.sin(x)] for x in xs]),
        FitCase("level on a tall image", [[10.0 * k, 900.0] for k in range(11)], width=100, height=1000),
    ]
    assert_same_fits(cases)


def test_ties_in_ordering_are_broken_alike():
    """Equal distances (a lattice, a square, evenly spaced clicks) and equally short paths: the lower index
    wins and the drawn order is kept, in both. A square image and steps of 1/8 make the ties exact."""
    size = 400
    lattice = np.array([[100.0 + 50 * i, 100.0 + 50 * j] for j in range(3) for i in range(3)])
    square = np.array([[200.0, 100.0], [300.0, 100.0], [300.0, 200.0], [200.0, 200.0]])
    even = np.stack([np.full(7, 200.0), np.linspace(350.0, 50.0, 7)], axis=1)
    # Drawn orders exactly as short as the greedy walk's, which differs: the drawn one is kept.
    as_short = [[[100.0, 150.0], [250.0, 150.0], [200.0, 250.0], [100.0, 300.0]],
                [[250.0, 300.0], [300.0, 150.0], [200.0, 200.0], [150.0, 100.0]],
                [[300.0, 100.0], [300.0, 200.0], [250.0, 150.0], [250.0, 100.0], [100.0, 100.0]]]
    named = [("lattice", lattice), ("lattice reversed", lattice[::-1]), ("square crossed", square[[0, 2, 1, 3]]),
             ("a V with both arms equal", np.array([[100.0, 100.0], [200.0, 300.0], [300.0, 100.0]]))]
    named += [(f"lattice shuffled {seed}", shuffled(lattice, seed)) for seed in range(6)]
    named += [(f"square from corner {k}", np.roll(square, k, axis=0)) for k in range(4)]
    named += [(f"evenly spaced, shuffled {seed}", shuffled(even, seed)) for seed in range(4)]
    named += [(f"as short as the greedy walk {k}", np.array(points)) for k, points in enumerate(as_short)]
    assert_same_fits([FitCase(name, points.tolist(), size, size) for name, points in named])


def test_shuffled_arches_fit_alike():
    """An arch clicked in any order is put back in path order, the same path in both."""
    t = np.linspace(0.0, 1.0, 15)
    arch = along(t, lambda s: 80 + 480 * s, lambda s: 370 - 1400 * s * (1 - s))
    rng = np.random.default_rng(11)
    noisy = arch + rng.normal(0, 3, arch.shape)
    cases = [FitCase("arch in order", arch.tolist()), FitCase("noisy arch", np.clip(noisy, 0, [W, H]).tolist())]
    cases += [FitCase(f"arch shuffled {seed}", shuffled(arch, seed).tolist(), degree=1 + seed % 4) for seed in range(8)]
    cases += [FitCase(f"noisy arch shuffled {seed}", shuffled(np.clip(noisy, 0, [W, H]), seed).tolist())
              for seed in range(4)]
    assert_same_fits(cases)


def test_500_point_rows_fit_alike():
    """The most points a row may have (the API's limit), drawn, shuffled and on a large image."""
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 1.0, 500)
    row = along(t, lambda s: 300 + 120 * s - 80 * s**2, lambda s: 380 - 360 * s) + rng.normal(0, 2, (500, 2))
    row = np.clip(row, 0, [W, H])
    big = along(t, lambda s: 1900 + 800 * s**2, lambda s: 2990 - 2900 * s)
    cases = [FitCase("500 drawn", row.tolist()), FitCase("500 shuffled", shuffled(row, 2).tolist()),
             FitCase("500 on a 4000x3000 image", big.tolist(), width=4000, height=3000, degree=5),
             FitCase("500 clicks on 20 spots", np.repeat(row[::25], 25, axis=0).tolist())]
    assert_same_fits(cases)


def test_two_point_rows_fit_alike():
    """Two clicks are a straight row at any degree: the leading coefficients are zeros in both."""
    cases = [FitCase(f"{name} degree {d}", pts, degree=d)
             for name, pts in (("vertical", [[320.0, 380.0], [320.0, 10.0]]),
                               ("far end first", [[100.0, 20.0], [500.0, 350.0]]),
                               ("corner to corner", [[0.0, 0.0], [float(W), float(H)]]),
                               ("short", [[10.5, 10.25], [10.75, 10.5]]))
             for d in (1, 2, 5)]
    assert_same_fits(cases)


def test_duplicate_clicks_are_one_point_in_both():
    """A double click (or points closer than a billionth of the image) counts once, wherever it is."""
    close = 1e-10 * W  # within the duplicate tolerance
    cases = [
        FitCase("double click at the end", [[300.0, 380.0], [310.0, 200.0], [330.0, 20.0], [330.0, 20.0]]),
        FitCase("double click in the middle", [[300.0, 380.0], [310.0, 200.0], [310.0, 200.0], [330.0, 20.0]]),
        FitCase("back to the start", [[300.0, 380.0], [310.0, 200.0], [300.0, 380.0], [330.0, 20.0]]),
        FitCase("nearly the same point", [[300.0, 380.0], [310.0, 200.0], [310.0 + close, 200.0], [330.0, 20.0]]),
        FitCase("three clicks, two spots", [[300.0, 380.0], [330.0, 20.0], [300.0, 380.0]], degree=3),
        FitCase("one spot three times", [[300.0, 380.0]] * 3),
        FitCase("one spot and a near twin", [[300.0, 380.0], [300.0 + close, 380.0]]),
    ]
    assert_same_fits(cases)


def test_random_rows_fit_alike():
    """Rows like a labeler's: noisy, any click order, double clicks, several image sizes and degrees."""
    rng = np.random.default_rng(7)
    cases = []
    for k in range(200):
        width, height = [(640, 384), (4000, 3000), (300, 1200)][k % 3]
        n = int(rng.integers(2, 30))
        t = np.sort(rng.uniform(0, 1, n))
        points = np.stack([width * (0.5 + 0.2 * t - 0.15 * t**2) + rng.normal(0, 4, n), height * (0.98 - 0.9 * t)], 1)
        if k % 4 == 1:
            points = shuffled(points, k)
        if k % 4 == 2:
            points[-1] = points[0]
        points = np.clip(points, 0, [width, height]).round(2)
        cases.append(FitCase(f"random {k}", points.tolist(), width, height, degree=1 + k % 5))
    assert_same_fits(cases)


def test_refusals_say_the_same():
    """What the server refuses the browser refuses too, with the message the labeler reads."""
    row = [[300.0, 380.0], [310.0, 200.0], [330.0, 20.0]]
    cases = [
        FitCase("no points", []),
        FitCase("one point", [[300.0, 380.0]]),
        FitCase("right of the image", [*row, [700.0, 10.0]]),
        FitCase("left of the image", [[-0.5, 10.0], *row]),
        FitCase("below the image", [*row[:1], [310.25, 384.25], *row[1:]]),
        FitCase("above the image", [*row, [10.0, -3.0]]),
        FitCase("just outside", [*row, [640.0001, 10.0]]),
        FitCase("the first bad point is named", [*row, [700.0, 10.0], [-1.0, 10.0]]),
    ]
    assert_same_fits(cases)


def test_non_finite_points_are_refused_by_both():
    """NaN and infinity never come from a click, but a row holding one is refused by both, naming the point
    and writing its coordinates as Python does (nan, inf), whatever the other coordinate is."""
    row = [[300.0, 380.0], [310.0, 200.0]]
    bad_points = [[math.nan, 10.0], [10.0, math.nan], [math.inf, 10.0], [-math.inf, 10.0], [10.0, -math.inf],
                  [math.nan, math.inf], [-math.inf, 1e-07], [1e16, math.nan], [-0.0, math.inf], [math.nan, 1.5e300]]
    cases = [FitCase(f"{point} in a row", [*row, point]) for point in bad_points]
    cases.append(FitCase("NaN before a point outside", [[math.nan, 10.0], [700.0, 10.0], *row]))
    assert_same_fits(cases)
    (refused,) = run_js(fits=cases[:1])["fits"]
    assert refused.get("error") == "point 2 is not finite: [nan, 10.0]"  # the message itself, not only agreement


def test_refusals_write_numbers_as_python_does():
    """A point outside the image is named with its coordinates as the server writes them: tiny and huge
    numbers in exponent form (1e-07, 1e+16), negative zero as -0.0, the shortest digits that read back."""
    row = [[300.0, 380.0], [310.0, 200.0], [330.0, 20.0]]
    outside = [[1e-07, 500.0], [-1e-07, 10.0], [-1.234e-05, 10.0], [0.0001, 400.0], [-9.999999999999999e-05, 10.0],
               [1e16, 10.0], [1e17, 10.0], [123456789012345680.0, 10.0], [9999999999999998.0, 10.0],
               [1.0000000000000002e16, 10.0], [1e21, 10.0], [1e22, 10.0], [1.5e300, 10.0], [-1.5e300, 10.0],
               [1.7976931308623157e308, 10.0], [-0.0, 500.0], [700.0, -0.0], [-5e-324, 10.0], [10.0, -1e-300],
               [640.0000000000001, 10.0], [-0.1, 0.30000000000000004], [2.0**60, 2.0**-30]]
    cases = [FitCase(f"{point} outside", [*row, point]) for point in outside]
    # Inside the image, the same kinds of numbers are fitted by both (-0.0 is a point on the border).
    cases += [FitCase("negative zero on the border", [[-0.0, 380.0], [10.0, 200.0], [-0.0, -0.0]]),
              FitCase("tiny coordinates", [[1e-07, 380.0], [5e-324, 200.0], [1e-05, 20.0]]),
              FitCase("outside a huge image", [[1e16, 1e17], [2e17, 5e16]], width=10**17, height=10**17)]
    assert_same_fits(cases)
    # The messages themselves, not only agreement:
    assert [answer.get("error") for answer in run_js(fits=cases[:2])["fits"]] == [
        "point 3 [1e-07, 500.0] lies outside the 640x384 image",
        "point 3 [-1e-07, 10.0] lies outside the 640x384 image"]


def python_repr_cases() -> list[float]:
    """Doubles of every kind: random bit patterns (NaNs, subnormals, huge and tiny numbers), powers of ten
    from 1e-30 to 1e30 with their neighbours (where the exponent form starts and stops), clicks' coordinates."""
    rng = np.random.default_rng(29)
    bits = rng.integers(0, 2**64, size=3000, dtype=np.uint64)
    values = [struct.unpack(">d", int(b).to_bytes(8, "big"))[0] for b in bits]
    for k in range(-30, 31):
        power = float(f"1e{k}")
        for x in (power, math.nextafter(power, 0.0), math.nextafter(power, math.inf), 1.5 * power, 9.5 * power):
            values += [x, -x]
    values += rng.uniform(0, 5000, 500).round(2).tolist() + rng.uniform(-1, 1, 500).tolist()
    values += [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 5e-324, 2.2250738585072014e-308,
               1.7976931308623157e308, 2.0**53, 2.0**53 + 2, 0.1, 0.30000000000000004, 123456789012345680.0]
    return values


def test_browser_writes_floats_as_python_repr():
    """geometry.js's pyFloat is Python's repr(float) for every double, so no refusal can read differently."""
    values = python_repr_cases()
    written = run_js(floats=values)["floats"]
    assert len(written) == len(values)
    differing = [(repr(x), js) for x, js in zip(values, written, strict=True) if js != repr(x)]
    assert differing == [], f"{len(differing)} of {len(values)} differ (Python, JS); first: {differing[:10]}"


# ------------------------------------------------------------------------------------------------
# Vertices of a pre-label


def random_polylines(seed: int, grid: float | None) -> list[list[list[float]]]:
    """Polylines like a row's, with coordinates on a `grid` (None: any float): 0.005 px puts every other
    coordinate on a rounding tie, 0.125 px on one a binary float holds exactly."""
    rng = np.random.default_rng(seed)
    polylines = []
    for _ in range(600):
        steps = rng.normal(size=(int(rng.integers(2, 40)), 2)) * rng.uniform(1, 30)
        steps[rng.random(len(steps)) < 0.1] = 0.0  # repeated points: zero-length segments
        polyline = rng.uniform(-50, 650, 2) + np.cumsum(steps, axis=0)
        if grid is not None:
            polyline = np.round(polyline / grid) * grid
        polylines.append(polyline.tolist())
    return polylines


@pytest.mark.parametrize("grid", [None, 0.01, 0.005, 0.125, 0.001])
def test_vertices_along_are_identical(grid):
    """The browser's vertices for a prediction are the ones a pre-label job stores, to the last bit."""
    cases = [(polyline, count) for k, polyline in enumerate(random_polylines(17, grid)) for count in (8, 2 + k % 11)]
    answers = run_js(vertices=cases)["vertices"]
    differing = [(polyline, count, js, vertices_along(polyline, count))
                 for (polyline, count), js in zip(cases, answers, strict=True) if js != vertices_along(polyline, count)]
    first = differing[0] if differing else None
    assert len(differing) == 0, f"{len(differing)} of {len(cases)} differ; first (input, count, JS, Python): {first}"


def test_vertices_of_real_predictions_are_identical():
    """Polylines as /api/predict sends them: a fitted curve, resampled, rounded to 0.01 px."""
    rng = np.random.default_rng(23)
    polylines = []
    for k in range(100):
        t = np.sort(rng.uniform(0, 1, 6))
        points = np.stack([320 + 200 * rng.uniform(-1, 1) * t**2 + rng.normal(0, 3, 6), 380 - 370 * t], axis=1)
        fit = fit_points(np.clip(points, 0, [W, H]).tolist(), W, H, degree=1 + k % 3)
        polylines.append(np.round(fit.resample_px(), 2).tolist())
    answers = run_js(vertices=[(p, 8) for p in polylines])["vertices"]
    assert answers == [vertices_along(p) for p in polylines]
