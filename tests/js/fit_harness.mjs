// Runs the browser's row geometry (static/js/geometry.js) on cases read as JSON from stdin and writes
// its answers as JSON to stdout, so tests/test_js_fit.py can hold them against the server's fit without
// a browser. Coordinates may be the strings "NaN", "Infinity" or "-Infinity" (JSON has no such numbers).
import { readFileSync } from 'node:fs';
import { curvePath, curvePoint, FitError, fitPoints, verticesAlong } from '../../static/js/geometry.js';

const number = (c) => (typeof c === 'string' ? Number(c) : c);

/** One fit as the editor sees it, or the message the labeler would read. */
function fit({ points, width, height, degree, lambdas }) {
  try {
    const result = fitPoints(points.map((p) => p.map(number)), width, height, degree);
    return {
      u: result.u,
      v: result.v,
      lambdas: result.lambdas,
      rmsPx: result.rmsPx,
      curve: lambdas.map((lam) => curvePoint(result, lam, width, height)),
      path: curvePath(result, width, height),
    };
  } catch (error) {
    // Only FitError is a refusal meant for the labeler; anything else is a bug the test should show.
    return error instanceof FitError ? { error: error.message } : { crash: `${error.name}: ${error.message}` };
  }
}

const cases = JSON.parse(readFileSync(0, 'utf8'));
const answers = {
  fits: cases.fits.map(fit),
  vertices: cases.vertices.map(({ polyline, count }) => verticesAlong(polyline, count)),
};
process.stdout.write(JSON.stringify(answers));
