/**
 * Row geometry in the browser: a port of the server's fit (`annotations/rows.fit_points` on top of
 * `rowdetr/geometry.fit_row`), so the curve drawn while a vertex is dragged is the curve the server
 * stores on save, without a round trip per frame. tests/test_js_fit.py checks it against the Python
 * fit in Node, and tests/test_ui.py against POST /api/fit in a browser.
 *
 * A row is the points a person clicked, in image pixels [x, y]. Its curve is u = U(λ), v = V(λ) in
 * normalized coordinates (u = x / W, v = y / H), λ the normalized chord length along the ordered
 * points, camera end (larger v) first; coefficients are highest power first, as in numpy.
 */

export const DEGREE = 2;
const DUPLICATE_TOLERANCE = 1e-9; // normalized units: closer points are one point (a double click)

/** Points that cannot make a row; the message is shown to the labeler as is. */
export class FitError extends Error {}

/**
 * @typedef {object} Fit
 * @property {number[]} u        U(λ) coefficients, highest power first (DEGREE + 1 of them)
 * @property {number[]} v        V(λ) coefficients, highest power first
 * @property {number[]} lambdas  λ of each input point, in input order
 * @property {number} rmsPx      RMS distance in pixels between the points and the curve
 */

/**
 * Fit a row to pixel points inside a width x height image, exactly as POST /api/fit does.
 * With fewer than DEGREE + 1 distinct points the highest degree they allow is fitted and padded
 * with leading zeros (a 2-click row is a straight degree-2 row).
 * @param {number[][]} points
 * @param {number} width
 * @param {number} height
 * @param {number} [degree]
 * @returns {Fit}
 */
export function fitPoints(points, width, height, degree = DEGREE) {
  points.forEach(([x, y], i) => {
    if (!Number.isFinite(x) || !Number.isFinite(y)) {
      throw new FitError(`point ${i} is not finite: [${pyFloat(x)}, ${pyFloat(y)}]`);
    }
    if (!(x >= 0 && x <= width && y >= 0 && y <= height)) {
      throw new FitError(`point ${i} [${pyFloat(x)}, ${pyFloat(y)}] lies outside the ${width}x${height} image`);
    }
  });
  const normalized = points.map(([x, y]) => [x / width, y / height]);
  // Distinct points in the order they first appear (as the server's row_kernels.distinct_points).
  const keyIndex = new Map();
  const distinct = [];
  const inputToPoint = normalized.map((p) => {
    const key = `${Math.round(p[0] / DUPLICATE_TOLERANCE)},${Math.round(p[1] / DUPLICATE_TOLERANCE)}`;
    let index = keyIndex.get(key);
    if (index === undefined) {
      index = distinct.length;
      keyIndex.set(key, index);
      distinct.push(p);
    }
    return index;
  });
  if (distinct.length < 2) throw new FitError(`needs at least 2 distinct points, got ${distinct.length}`);
  const fitted = Math.min(degree, distinct.length - 1);
  const order = orderAlongRow(distinct);
  const ordered = order.map((i) => distinct[i]);
  const lamOrdered = chordLambdas(ordered);
  const lamOfPoint = new Array(distinct.length);
  order.forEach((point, j) => {
    lamOfPoint[point] = lamOrdered[j];
  });
  const [u, v] = leastSquares(lamOrdered, ordered, fitted);
  const pad = new Array(degree - fitted).fill(0);
  const fit = { u: [...pad, ...u], v: [...pad, ...v] };
  const lambdas = inputToPoint.map((k) => lamOfPoint[k]);
  let squares = 0;
  lambdas.forEach((lam, i) => {
    const dx = (polyval(fit.u, lam) - normalized[i][0]) * width;
    const dy = (polyval(fit.v, lam) - normalized[i][1]) * height;
    squares += dx * dx + dy * dy;
  });
  return { ...fit, lambdas, rmsPx: Math.sqrt(squares / lambdas.length) };
}

/**
 * A number as Python's repr(float) writes it (700 -> "700.0", 1e-7 -> "1e-07", NaN -> "nan"), so a
 * refusal reads exactly as the server's. Both languages pick the same shortest round-trip digits;
 * they differ only in where the exponent form starts and how the exponent and specials are spelled.
 * @param {number} x
 * @returns {string}
 */
export function pyFloat(x) {
  if (Number.isNaN(x)) return 'nan';
  if (!Number.isFinite(x)) return x > 0 ? 'inf' : '-inf';
  if (x === 0) return Object.is(x, -0) ? '-0.0' : '0.0';
  const sign = x < 0 ? '-' : '';
  const [mantissa, exponentText] = Math.abs(x).toExponential().split('e'); // shortest digits, d.ddde±n
  const digits = mantissa.replace('.', '');
  const exponent = Number(exponentText);
  if (exponent < -4 || exponent >= 16) {
    const fraction = digits.length > 1 ? `.${digits.slice(1)}` : '';
    const power = String(Math.abs(exponent)).padStart(2, '0');
    return `${sign}${digits[0]}${fraction}e${exponent < 0 ? '-' : '+'}${power}`;
  }
  if (exponent < 0) return `${sign}0.${'0'.repeat(-exponent - 1)}${digits}`;
  const whole = exponent + 1; // digits before the decimal point
  if (digits.length <= whole) return `${sign}${digits}${'0'.repeat(whole - digits.length)}.0`;
  return `${sign}${digits.slice(0, whole)}.${digits.slice(whole)}`;
}

/** Horner evaluation, coefficients highest power first. */
export function polyval(coeffs, lam) {
  let result = 0;
  for (const c of coeffs) result = result * lam + c;
  return result;
}

function distance(a, b) {
  const dx = a[0] - b[0];
  const dy = a[1] - b[1];
  return Math.sqrt(dx * dx + dy * dy); // as np.linalg.norm, so ties break the same way
}

function pathLength(points) {
  let total = 0;
  for (let i = 1; i < points.length; i++) total += distance(points[i - 1], points[i]);
  return total;
}

/** Nearest-neighbour path from one end of the diameter (first maximum, as np.argmax). */
function greedyPath(points) {
  const n = points.length;
  let start = 0;
  let best = -1;
  for (let i = 0; i < n; i++) {
    for (let j = 0; j < n; j++) {
      const d = distance(points[i], points[j]);
      if (d > best) {
        best = d;
        start = i;
      }
    }
  }
  const visited = new Array(n).fill(false);
  const order = [start];
  visited[start] = true;
  for (let step = 1; step < n; step++) {
    const last = points[order[order.length - 1]];
    let next = -1;
    let nearest = Infinity;
    for (let j = 0; j < n; j++) {
      if (visited[j]) continue;
      const d = distance(last, points[j]);
      if (d < nearest) {
        nearest = d;
        next = j;
      }
    }
    order.push(next);
    visited[next] = true;
  }
  return order;
}

/**
 * Indices putting distinct points in order along the row, camera end first: the given order when it
 * is as short a path as the greedy one (a labeler's polyline), else the greedy order.
 */
export function orderAlongRow(points) {
  const given = points.map((_, i) => i);
  const greedy = greedyPath(points);
  let order = pathLength(points) <= pathLength(greedy.map((i) => points[i])) * (1 + 1e-9) ? given : greedy;
  const first = points[order[0]];
  const last = points[order[order.length - 1]];
  if (last[1] > first[1] || (last[1] === first[1] && -last[0] > -first[0])) order = order.slice().reverse();
  return order;
}

function chordLambdas(ordered) {
  const cumulative = [0];
  for (let i = 1; i < ordered.length; i++) cumulative.push(cumulative[i - 1] + distance(ordered[i - 1], ordered[i]));
  const total = cumulative[cumulative.length - 1];
  if (!(total > 0)) throw new FitError('the row has zero length');
  return cumulative.map((c) => c / total);
}

/**
 * Least squares for u and v on the Vandermonde matrix of λ (highest power first), by Householder
 * QR: as accurate as numpy's SVD-based lstsq for these full-rank, well-scaled problems.
 * @returns {number[][]} [u coefficients, v coefficients]
 */
function leastSquares(lam, targets, degree) {
  const n = lam.length;
  const m = degree + 1;
  const A = lam.map((l) => {
    const row = new Array(m);
    let power = 1;
    for (let j = m - 1; j >= 0; j--) {
      row[j] = power;
      power *= l;
    }
    return row;
  });
  const B = targets.map((t) => [t[0], t[1]]);
  for (let j = 0; j < m; j++) {
    let norm = 0;
    for (let i = j; i < n; i++) norm += A[i][j] * A[i][j];
    norm = Math.sqrt(norm);
    if (norm === 0) continue;
    const alpha = A[j][j] > 0 ? -norm : norm;
    const w = new Array(n).fill(0);
    for (let i = j; i < n; i++) w[i] = A[i][j];
    w[j] -= alpha;
    let ww = 0;
    for (let i = j; i < n; i++) ww += w[i] * w[i];
    if (ww === 0) continue;
    const reflect = (get, set) => {
      let dot = 0;
      for (let i = j; i < n; i++) dot += w[i] * get(i);
      const f = (2 * dot) / ww;
      for (let i = j; i < n; i++) set(i, get(i) - f * w[i]);
    };
    for (let c = j; c < m; c++)
      reflect(
        (i) => A[i][c],
        (i, x) => {
          A[i][c] = x;
        },
      );
    for (let c = 0; c < 2; c++)
      reflect(
        (i) => B[i][c],
        (i, x) => {
          B[i][c] = x;
        },
      );
  }
  const solution = [new Array(m), new Array(m)];
  for (let c = 0; c < 2; c++) {
    for (let j = m - 1; j >= 0; j--) {
      let s = B[j][c];
      for (let k = j + 1; k < m; k++) s -= A[j][k] * solution[c][k];
      solution[c][j] = s / A[j][j];
    }
  }
  return solution;
}

/** The curve's pixel point at λ. */
export function curvePoint(fit, lam, width, height) {
  return [polyval(fit.u, lam) * width, polyval(fit.v, lam) * height];
}

/**
 * SVG path data of the fitted curve over λ ∈ [0, 1] in pixels. Degrees up to 3 are converted to their
 * exact Bézier form (a polynomial curve *is* a Bézier curve), so no sampling is needed; higher
 * degrees are sampled.
 */
export function curvePath(fit, width, height) {
  const degree = Math.max(fit.u.length, fit.v.length) - 1;
  const fmt = (x) => (Math.round(x * 100) / 100).toString();
  const xy = (p) => `${fmt(p[0])} ${fmt(p[1])}`;
  if (degree <= 3) {
    const controls = [0, 1]
      .map((axis) => bezierControls(axis === 0 ? fit.u : fit.v, 3))
      .map((cs, axis) => cs.map((c) => c * (axis === 0 ? width : height)));
    const pts = controls[0].map((x, i) => [x, controls[1][i]]);
    return `M${xy(pts[0])}C${xy(pts[1])} ${xy(pts[2])} ${xy(pts[3])}`;
  }
  const parts = [];
  for (let i = 0; i <= 64; i++) parts.push(xy(curvePoint(fit, i / 64, width, height)));
  return `M${parts.join('L')}`;
}

/** Cubic Bézier control values of a polynomial of degree <= 3 (highest power first) on [0, 1]. */
function bezierControls(coeffs, degree) {
  const [a, b, c, d] = [...new Array(degree + 1 - coeffs.length).fill(0), ...coeffs];
  return [d, d + c / 3, d + (2 * c) / 3 + b / 3, a + b + c + d];
}

/** SVG path data through points (a row that cannot be fitted is drawn as its raw points). */
export function polylinePath(points) {
  return points.length ? `M${points.map((p) => `${p[0]} ${p[1]}`).join('L')}` : '';
}

/** One zero-length subpath per point: with round caps, a path that draws every point as a dot. */
export function dotsPath(points) {
  return points.map((p) => `M${p[0]} ${p[1]}h0`).join('');
}

/** The index of the point nearest `point`, or null for no points. */
export function nearestPoint(points, [x, y]) {
  let nearest = null;
  let best = Infinity;
  points.forEach(([px, py], i) => {
    const d = (px - x) ** 2 + (py - y) ** 2;
    if (d < best) [nearest, best] = [i, d];
  });
  return nearest;
}

/** `count` points evenly spaced by arc length along a polyline, ends included (as app/jobs.vertices_along). */
export function verticesAlong(polyline, count = 8) {
  const round = (x) => Math.round(x * 100) / 100;
  if (polyline.length <= count) return polyline.map(([x, y]) => [round(x), round(y)]);
  const arc = [0];
  for (let i = 1; i < polyline.length; i++) arc.push(arc[i - 1] + distance(polyline[i - 1], polyline[i]));
  const total = arc[arc.length - 1];
  const result = [];
  let segment = 1;
  for (let k = 0; k < count; k++) {
    const target = (total * k) / (count - 1);
    while (segment < polyline.length - 1 && arc[segment] < target) segment++;
    const span = arc[segment] - arc[segment - 1];
    const t = span > 0 ? Math.min(Math.max((target - arc[segment - 1]) / span, 0), 1) : 0;
    const [a, b] = [polyline[segment - 1], polyline[segment]];
    result.push([round(a[0] + t * (b[0] - a[0])), round(a[1] + t * (b[1] - a[1]))]);
  }
  return result;
}

/**
 * Where a new vertex p goes in a row's point list: the position that lengthens the row's path the
 * least. A click on the curve between vertices i-1 and i lands between them, so the row's order
 * (and therefore its fit) stays what the labeler sees.
 */
export function insertionIndex(points, p) {
  if (points.length === 0) return 0;
  let bestIndex = 0;
  let bestCost = distance(p, points[0]);
  for (let i = 1; i < points.length; i++) {
    const cost = distance(points[i - 1], p) + distance(p, points[i]) - distance(points[i - 1], points[i]);
    if (cost < bestCost) {
      bestCost = cost;
      bestIndex = i;
    }
  }
  if (distance(points[points.length - 1], p) < bestCost) bestIndex = points.length;
  return bestIndex;
}

/** A point moved into the image (the server refuses points outside it). */
export function clampToImage([x, y], width, height) {
  const round = (value) => Math.round(value * 100) / 100;
  return [round(Math.min(Math.max(x, 0), width)), round(Math.min(Math.max(y, 0), height))];
}

/** The curve (or, unfitted, the polyline) sampled as pixel points: what a box-select tests. */
export function samplePath(fit, points, width, height, count = 64) {
  if (!fit) return points;
  return Array.from({ length: count + 1 }, (_, i) => curvePoint(fit, i / count, width, height));
}

/** Whether a polyline passes through the box [x0, y0, x1, y1] (x0 <= x1, y0 <= y1): Liang-Barsky per segment. */
export function polylineCrossesBox(points, [x0, y0, x1, y1]) {
  const inside = ([x, y]) => x >= x0 && x <= x1 && y >= y0 && y <= y1;
  if (points.length === 1) return inside(points[0]);
  for (let i = 1; i < points.length; i++) {
    const [ax, ay] = points[i - 1];
    const [dx, dy] = [points[i][0] - ax, points[i][1] - ay];
    let [t0, t1] = [0, 1];
    const clips = [
      [-dx, ax - x0],
      [dx, x1 - ax],
      [-dy, ay - y0],
      [dy, y1 - ay],
    ];
    let crosses = true;
    for (const [p, q] of clips) {
      if (p === 0) {
        if (q < 0) crosses = false;
      } else if (p < 0) {
        t0 = Math.max(t0, q / p);
      } else {
        t1 = Math.min(t1, q / p);
      }
    }
    if (crosses && t0 <= t1) return true;
  }
  return false;
}
