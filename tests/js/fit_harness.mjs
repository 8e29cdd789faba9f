// Runs the browser's row geometry (static/js/geometry.js) on cases read as JSON from stdin and writes
// its answers as JSON to stdout, so tests/test_js_fit.py can hold them against the server's fit without
// a browser. Coordinates may be the strings "NaN", "Infinity" or "-Infinity" (JSON has no such numbers).
// `floats` are doubles as 16 hex digits of their bits, so every double (NaN, -0.0, subnormals) arrives exact.
import { readFileSync } from 'node:fs';
import { curvePath, curvePoint, FitError, fitPoints, pyFloat, verticesAlong } from '../../static/js/geometry.js';

const number = (c) => (typeof c === 'string' ? Number(c) : c);

/** The double whose IEEE 754 bits are the hex string `bits`. */
function fromBits(bits) {
  const view = new DataView(new ArrayBuffer(8));
  view.setBigUint64(0, BigInt(`0x${bits}`));
  return view.getFloat64(0);
}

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
  floats: (cases.floats ?? []).map((bits) => pyFloat(fromBits(bits))),
};
process.stdout.write(JSON.stringify(answers));
