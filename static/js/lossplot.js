/**
 * The training loss per epoch as an inline SVG: a polyline with a dot per epoch, the epoch axis up to
 * the run's planned number of epochs (so the line grows toward the right as the run goes) and the loss
 * axis from the lowest to the highest loss so far. Drawn with SVG elements, not a canvas, so the values
 * are in the page (each dot's title says its epoch and loss).
 */

const SVG = 'http://www.w3.org/2000/svg';
const WIDTH = 420;
const HEIGHT = 180;
/** Room around the plot for the tick labels and the axis titles. */
const MARGIN = { left: 58, right: 12, top: 12, bottom: 36 };

function el(tag, attrs = {}, ...children) {
  const node = document.createElementNS(SVG, tag);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, String(value));
  for (const child of children) node.append(child);
  return node;
}

/** A loss as a tick label: three significant digits, small ones in exponent form. */
const lossText = (loss) => (loss !== 0 && Math.abs(loss) < 0.01 ? loss.toExponential(1) : loss.toPrecision(3));

/** The plot element and `draw(history, plannedEpochs)` (history: the job's epochs, each {epoch, train_loss}). */
export function lossPlot() {
  const node = el('svg', {
    class: 'loss-plot',
    viewBox: `0 0 ${WIDTH} ${HEIGHT}`,
    role: 'img',
    'aria-label': 'training loss per epoch',
  });

  function draw(history, plannedEpochs) {
    const epochs = history.filter((entry) => Number.isFinite(entry.train_loss));
    const lastEpoch = Math.max(plannedEpochs || 0, ...epochs.map((entry) => entry.epoch), 1);
    const losses = epochs.map((entry) => entry.train_loss);
    let low = losses.length ? Math.min(...losses) : 0;
    let high = losses.length ? Math.max(...losses) : 1;
    if (high - low < 1e-9) {
      // one epoch, or a flat loss: a band around it, so the line sits in the middle
      const pad = Math.abs(high) * 0.1 || 0.5;
      low -= pad;
      high += pad;
    }
    const left = MARGIN.left;
    const right = WIDTH - MARGIN.right;
    const top = MARGIN.top;
    const bottom = HEIGHT - MARGIN.bottom;
    // Epoch 1 at the left edge, the last planned one at the right (a one-epoch run: in the middle).
    const x = (epoch) => (lastEpoch > 1 ? left + ((epoch - 1) / (lastEpoch - 1)) * (right - left) : (left + right) / 2);
    const y = (loss) => bottom - ((loss - low) / (high - low)) * (bottom - top);

    const line = el('polyline', {
      class: 'loss-line',
      points: epochs.map((entry) => `${x(entry.epoch).toFixed(1)},${y(entry.train_loss).toFixed(1)}`).join(' '),
    });
    const dots = epochs.map((entry) =>
      el(
        'circle',
        { class: 'loss-dot', cx: x(entry.epoch).toFixed(1), cy: y(entry.train_loss).toFixed(1), r: 3 },
        el('title', {}, `epoch ${entry.epoch}: loss ${lossText(entry.train_loss)}`),
      ),
    );
    const label = (text, attrs) => el('text', { class: 'axis-label', ...attrs }, text);
    node.replaceChildren(
      el('line', { class: 'axis', x1: left, y1: bottom, x2: right, y2: bottom }),
      el('line', { class: 'axis', x1: left, y1: top, x2: left, y2: bottom }),
      label(lossText(high), { x: left - 6, y: top + 4, 'text-anchor': 'end' }),
      label(lossText(low), { x: left - 6, y: bottom, 'text-anchor': 'end' }),
      label('1', { x: x(1), y: bottom + 14, 'text-anchor': 'middle' }),
      ...(lastEpoch > 1 ? [label(String(lastEpoch), { x: right, y: bottom + 14, 'text-anchor': 'end' })] : []),
      label('epoch', { x: (left + right) / 2, y: HEIGHT - 4, 'text-anchor': 'middle', class: 'axis-label axis-title' }),
      label('loss', {
        x: 14,
        y: (top + bottom) / 2,
        'text-anchor': 'middle',
        class: 'axis-label axis-title',
        transform: `rotate(-90 14 ${(top + bottom) / 2})`,
      }),
      line,
      ...dots,
    );
  }

  draw([], 0);
  return { node, draw };
}
