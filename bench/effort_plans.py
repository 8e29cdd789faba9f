"""The scripted labeler's judgement for bench/effort.py: when a row matches the truth, and which edit fixes one.

Pure numpy, no browser. A row is what the editor holds: its vertices in image pixels, drawn as the degree-2
curve the editor fits to them (`rowdetr.geometry.fit_row`, which static/js/geometry.js ports exactly). The
edits a labeler can make are simulated here the way static/js/editor.js applies them (a vertex dragged, a row
shifted, simplified to 4 vertices, a stretch redrawn), so the labeler can choose the cheapest sequence of
gestures that brings a row within the tolerance before it makes them. Snapping and click-to-row are the
server's and are not simulated: the labeler tries them and looks at what they did.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from rowdetr.geometry import RowCurve, RowFit, RowGeometryError, fit_row, polyline_x_at_y

SAMPLES = 60  # points along each reference curve where the gap is measured
SIMPLE_VERTICES = 4  # what R leaves (editor.js SIMPLE_VERTICES)
ASSOCIATE_PX = 30.0  # median gap up to which an off row counts as its truth row's row, to be fixed, not deleted
NO_GAP = 1e6  # the gap of a row that cannot be fitted


def clamp(points: np.ndarray, width: int, height: int) -> np.ndarray:
    """editor.js clampToImage: inside the image, rounded to hundredths of a pixel."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    clipped = np.stack([np.clip(points[:, 0], 0, width), np.clip(points[:, 1], 0, height)], axis=1)
    return np.round(clipped * 100) / 100


def fitted(points: np.ndarray, width: int, height: int) -> RowFit | None:
    """The editor's fit of a row's vertices, or None where they make no row (it flags such a row)."""
    try:
        return fit_row(np.asarray(points, dtype=np.float64), width, height, 2, lower_degree=True)
    except RowGeometryError:
        return None


@dataclass
class Reference:
    """One ground-truth row and the curve a labeler aims for: the truth's own degree-2 fit.

    The editor stores every row as a degree-2 curve, so that fit is the closest a labeler could come to
    a row the curve cannot follow exactly; `own_gap` says how far it is from the truth itself.
    """

    truth: np.ndarray  # (n, 2) the generator's polyline, camera end first
    curve: RowFit
    samples: np.ndarray  # (SAMPLES, 2) points along `curve`
    extended: np.ndarray  # the curve continued beyond both ends, for targets of vertices beyond them
    own_gap: float

    @classmethod
    def of(cls, truth: np.ndarray, width: int, height: int) -> Reference:
        curve = fit_row(truth, width, height, 2, lower_degree=True)
        samples = curve.points_px(np.linspace(0.0, 1.0, SAMPLES))
        extended = curve.points_px(np.linspace(-0.5, 1.5, 4 * SAMPLES))
        own = horizontal_gaps(RowCurve(coeffs=curve.coeffs, width=width, height=height), truth)
        return cls(truth=truth, curve=curve, samples=samples, extended=extended, own_gap=float(own.max()))

    def clicks(self, count: int) -> np.ndarray:
        """`count` points on the curve, evenly spaced along it, both ends included: where a labeler clicks.

        On the curve rather than on the truth itself: where the truth bends more than a degree-2 curve can,
        clicks on the truth fit a curve further from it than this one, and no number of them gets closer.
        """
        dense = self.curve.points_px(np.linspace(0.0, 1.0, 4 * SAMPLES))
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
        at = np.linspace(0.0, arc[-1], count)
        return np.stack([np.interp(at, arc, dense[:, 0]), np.interp(at, arc, dense[:, 1])], axis=1)

    def target(self, vertex: np.ndarray) -> np.ndarray:
        """Where a vertex goes to lie on this row: sideways onto the curve, at the same height."""
        xs = polyline_x_at_y(self.extended, np.array([vertex[1]]))[0]
        xs = xs[np.isfinite(xs)]
        if xs.size == 0:  # above or below even the continued curve: its nearer end
            ends = self.samples[[0, -1]]
            return ends[np.argmin(np.linalg.norm(ends - vertex, axis=1))]
        return np.array([xs[np.argmin(np.abs(xs - vertex[0]))], vertex[1]])


def horizontal_gaps(curve: RowCurve | None, points: np.ndarray) -> np.ndarray:
    """For each point, the horizontal distance to the curve at its height (the nearest crossing); where the
    curve does not reach that height, the distance to its nearer end."""
    if curve is None:
        return np.full(len(points), NO_GAP)
    crossings = curve.x_at_y(points[:, 1])
    gaps = np.abs(crossings - points[:, :1])
    with np.errstate(invalid="ignore"):
        nearest = np.where(np.isfinite(gaps).any(axis=1), np.nanmin(np.where(np.isfinite(gaps), gaps, np.inf), axis=1),
                           np.inf)
    ends = curve.points_px(np.array([0.0, 1.0]))
    beyond = ~np.isfinite(nearest)
    if beyond.any():
        nearest[beyond] = np.linalg.norm(points[beyond, None] - ends[None], axis=2).min(axis=1)
    return nearest


@dataclass
class Judge:
    """How a row is compared with its reference: `measure` "max" or "mean" of the gaps, within `tolerance` px.

    Plans aim at `tolerance - margin`: the pointer lands a fraction of a pixel from where it was aimed.
    """

    width: int
    height: int
    tolerance: float = 5.0
    measure: str = "max"
    margin: float = 1.0

    def gap(self, points: np.ndarray, ref: Reference) -> float:
        gaps = horizontal_gaps(fitted(points, self.width, self.height), ref.samples)
        return float(gaps.max() if self.measure == "max" else gaps.mean())

    def curve_gap(self, curve: RowCurve | None, ref: Reference) -> float:
        gaps = horizontal_gaps(curve, ref.samples)
        return float(gaps.max() if self.measure == "max" else gaps.mean())

    def fixed(self, points: np.ndarray, ref: Reference) -> bool:
        return self.gap(points, ref) <= self.tolerance - self.margin


@dataclass
class Assessment:
    """An image's rows against its references: matched pairs, pairs to fix, rows to delete, rows to add."""

    matched: list[tuple[int, int]]  # (row index, reference index) within the tolerance
    off: list[tuple[int, int]]  # a row near a reference but not within the tolerance
    extra: list[int]  # rows near no unmatched reference
    missing: list[int]  # references no row is near

    @property
    def done(self) -> bool:
        return not (self.off or self.extra or self.missing)


def match_curves(gaps: np.ndarray, tolerance: float) -> list[tuple[int, int]]:
    """The most (row, reference) pairs within `tolerance`, each row and reference used once."""
    if gaps.size == 0:
        return []
    rows, refs = linear_sum_assignment(np.where(gaps <= tolerance, gaps / (tolerance + 1), 1.0 + gaps * 1e-9))
    return [(int(r), int(j)) for r, j in zip(rows, refs, strict=True) if gaps[r, j] <= tolerance]


def assess(curves: list[RowCurve | None], refs: list[Reference], judge: Judge) -> Assessment:
    """Match rows to references within the tolerance; pair the rest by their median gap (up to ASSOCIATE_PX)."""
    gaps = np.array([[judge.curve_gap(c, ref) for ref in refs] for c in curves]).reshape(len(curves), len(refs))
    matched = match_curves(gaps, judge.tolerance)
    rows_left = [i for i in range(len(curves)) if i not in {r for r, _ in matched}]
    refs_left = [j for j in range(len(refs)) if j not in {j for _, j in matched}]
    off: list[tuple[int, int]] = []
    if rows_left and refs_left:
        medians = np.array([[float(np.median(horizontal_gaps(curves[i], refs[j].samples))) for j in refs_left]
                            for i in rows_left])
        cost = np.where(medians <= ASSOCIATE_PX, medians, NO_GAP)
        for a, b in zip(*linear_sum_assignment(cost), strict=True):
            if medians[a, b] <= ASSOCIATE_PX:
                off.append((rows_left[a], refs_left[b]))
    paired_rows, paired_refs = {r for r, _ in off}, {j for _, j in off}
    return Assessment(matched=matched, off=off, extra=[i for i in rows_left if i not in paired_rows],
                      missing=[j for j in refs_left if j not in paired_refs])


# ------------------------------------------------------------------------------------------------
# The editor's edits, as editor.js applies them


def dragged(points: np.ndarray, index: int, target: np.ndarray, width: int, height: int) -> np.ndarray:
    moved = points.copy()
    moved[index] = clamp(target, width, height)[0]
    return moved


def shifted(points: np.ndarray, dx: float, dy: float, width: int, height: int) -> np.ndarray:
    """editor.js movedRow: the row moved by (dx, dy), kept whole inside the image."""
    dx = min(max(dx, -points[:, 0].min()), width - points[:, 0].max())
    dy = min(max(dy, -points[:, 1].min()), height - points[:, 1].max())
    return clamp(points + [dx, dy], width, height)


def control_points(curve: RowCurve, count: int, width: int, height: int) -> np.ndarray:
    """editor.js controlPoints: `count` points whose fit draws (nearly) `curve`: points at evenly spaced λ,
    each nudged twice by what the refit still misses there."""
    at = np.linspace(0.0, 1.0, count)
    targets = curve.points_px(at)
    result = clamp(targets, width, height)
    for _ in range(2):
        refit = fitted(result, width, height)
        if refit is None:
            break
        result = clamp(result + targets - refit.points_px(at), width, height)
    return result


def simplified(points: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """What R leaves of a row: its curve's 4 control points; None where R does nothing."""
    fit = fitted(points, width, height)
    if fit is None or len(points) <= SIMPLE_VERTICES:
        return None
    return control_points(fit, SIMPLE_VERTICES, width, height)


def redrawn(points: np.ndarray, clicks: np.ndarray, width: int, height: int) -> np.ndarray:
    """editor.js finishRedraw: the clicks replace the vertices from the one nearest the first click to the one
    nearest the last (clicked from either end)."""
    clicks = clamp(clicks, width, height)

    def nearest(p: np.ndarray) -> int:
        return int(np.argmin(np.hypot(points[:, 0] - p[0], points[:, 1] - p[1])))

    start, end = nearest(clicks[0]), nearest(clicks[-1])
    if start > end or (start == end and len(clicks) > 1 and reversed_at(points, start, clicks)):
        start, end = end, start
        clicks = clicks[::-1]
    return np.concatenate([points[:start], clicks, points[end + 1:]])


def reversed_at(points: np.ndarray, at: int, clicks: np.ndarray) -> bool:
    following, previous = points[min(at + 1, len(points) - 1)], points[max(at - 1, 0)]
    return float(np.dot(clicks[-1] - clicks[0], following - previous)) < 0


# ------------------------------------------------------------------------------------------------
# Plans: gestures that bring one row within the tolerance, cheapest first


@dataclass
class Plan:
    """Steps for bench/effort.py's labeler to make, each ("drag", vertex, target), ("shift", dx),
    ("simplify",), ("redraw", clicks) or ("replace", clicks); `cost` counts their actions, a selection
    included where a step needs the row selected."""

    steps: list[tuple] = field(default_factory=list)
    cost: int = 0
    points: np.ndarray | None = None  # the row afterwards, as simulated


def drawing_clicks(ref: Reference, judge: Judge, most: int = 12) -> np.ndarray:
    """The fewest clicks whose row the editor fits within the tolerance (at least 2): evenly spaced along
    the curve, or placed the way R places vertices, a little off it where the curve's speed varies."""
    for count in range(2, most + 1):
        for clicks in (ref.clicks(count), control_points(ref.curve, count, judge.width, judge.height)):
            clicks = clamp(clicks, judge.width, judge.height)
            if judge.fixed(clicks, ref):
                return clicks
    return clamp(ref.clicks(most), judge.width, judge.height)


def closeness(points: np.ndarray, ref: Reference, judge: Judge) -> float:
    """What the drags below minimize: the largest gap, and the mean gap to break its ties (one vertex moved
    often leaves the largest gap where it was while bringing the rest of the row closer)."""
    gaps = horizontal_gaps(fitted(points, judge.width, judge.height), ref.samples)
    return float(gaps.max() + 0.25 * gaps.mean()) if judge.measure == "max" else float(gaps.mean())


def greedy_drags(points: np.ndarray, ref: Reference, judge: Judge, budget: int) -> Plan | None:
    """Vertex drags onto the row, each time the one that brings the curve closest; None if `budget` drags
    do not reach the tolerance."""
    plan = Plan(points=points)
    for _ in range(budget + 1):
        if judge.fixed(plan.points, ref):
            return plan
        if plan.cost >= budget:
            return None
        best = None
        for index in range(len(plan.points)):
            targets = [ref.target(plan.points[index])]
            if index in (0, len(plan.points) - 1):  # an end vertex can also go to the truth's end
                targets += [ref.samples[0], ref.samples[-1]]
            for target in targets:
                if np.allclose(target, plan.points[index], atol=0.05):
                    continue
                moved = dragged(plan.points, index, target, judge.width, judge.height)
                score = closeness(moved, ref, judge)
                if best is None or score < best[0]:
                    best = (score, index, target, moved)
        if best is None or best[0] >= closeness(plan.points, ref, judge) - 1e-6:
            return None
        _, index, target, moved = best
        plan = Plan(steps=[*plan.steps, ("drag", index, target)], cost=plan.cost + 1, points=moved)
    return None


def best_shift(points: np.ndarray, ref: Reference, judge: Judge) -> float:
    """The sideways move that minimizes the largest horizontal gap (the middle of the signed gaps' range)."""
    curve = fitted(points, judge.width, judge.height)
    if curve is None:
        return 0.0
    signed = ref.samples[:, 0, None] - curve.x_at_y(ref.samples[:, 1])  # (samples, crossings), NaN: none
    reached = np.isfinite(signed).any(axis=1)
    if not reached.any():
        return 0.0
    signed = signed[reached]
    nearest = np.argmin(np.where(np.isfinite(signed), np.abs(signed), np.inf), axis=1)
    chosen = signed[np.arange(len(signed)), nearest]
    return float((chosen.max() + chosen.min()) / 2)


def then(first: Plan, second: Plan | None) -> Plan | None:
    if second is None:
        return None
    return Plan(steps=first.steps + second.steps, cost=first.cost + second.cost, points=second.points)


def redraw_plans(points: np.ndarray, ref: Reference, judge: Judge, select_cost: int) -> list[Plan]:
    """E plans: clicks along the truth over the stretch where the row is off, a little beyond it each side."""
    curve = fitted(points, judge.width, judge.height)
    bad = np.flatnonzero(horizontal_gaps(curve, ref.samples) > judge.tolerance - judge.margin)
    if bad.size == 0:
        return []
    plans = []
    for margin in (4, 10, 20):
        lo, hi = max(bad[0] - margin, 0), min(bad[-1] + margin, SAMPLES - 1)
        for count in range(2, 7):
            at = np.linspace(lo, hi, count) / (SAMPLES - 1)
            clicks = clamp(ref.curve.points_px(at), judge.width, judge.height)
            result = redrawn(points, clicks, judge.width, judge.height)
            if judge.fixed(result, ref):
                plans.append(Plan(steps=[("redraw", clicks)], cost=select_cost + 2 + count, points=result))
                break
    return plans


def replace_plan(ref: Reference, judge: Judge, select_cost: int) -> Plan:
    """Delete the row and draw it anew: select, Delete, N, the clicks, Enter."""
    clicks = drawing_clicks(ref, judge)
    return Plan(steps=[("replace", clicks)], cost=select_cost + 3 + len(clicks), points=clicks)


def cheapest_fix(points: np.ndarray, ref: Reference, judge: Judge, row_tools: bool, selected: bool) -> Plan:
    """The cheapest plan for an off row with the basic tools (vertex drags, or delete and redraw) or, with
    `row_tools`, also Shift+drag, R and E (a row shifted or simplified first, then its vertices dragged)."""
    select_cost = 0 if selected else 1
    best = replace_plan(ref, judge, select_cost)
    candidates = [greedy_drags(points, ref, judge, best.cost - 1)]
    if row_tools:
        dx = best_shift(points, ref, judge)
        starts = []
        if abs(dx) > 0.3:
            moved = shifted(points, dx, 0.0, judge.width, judge.height)
            starts.append(Plan(steps=[("shift", dx)], cost=1, points=moved))
        simple = simplified(points, judge.width, judge.height)
        if simple is not None:
            start = Plan(steps=[("simplify",)], cost=select_cost + 1, points=simple)
            starts.append(start)
            dx = best_shift(simple, ref, judge)
            if abs(dx) > 0.3:
                starts.append(Plan(steps=[*start.steps, ("shift", dx)], cost=start.cost + 1,
                                   points=shifted(simple, dx, 0.0, judge.width, judge.height)))
        for start in starts:
            if start.cost < best.cost:
                candidates.append(then(start, greedy_drags(start.points, ref, judge, best.cost - start.cost - 1)))
        candidates += redraw_plans(points, ref, judge, select_cost)
    for plan in candidates:
        if plan is not None and plan.cost < best.cost:
            best = plan
    return best


def pick_point(refs: list[Reference], index: int) -> np.ndarray:
    """Where a labeler clicks for click-to-row: the point of the truth row farthest from its neighbours."""
    candidates = refs[index].clicks(101)[15:86:5]  # from 15 % to 85 % of the way along it
    others = [r.truth for j, r in enumerate(refs) if j != index]
    room = [min((float(np.linalg.norm(o - point, axis=1).min()) for o in others), default=np.inf)
            for point in candidates]
    return candidates[int(np.argmax(room))]
