/**
 * The SVG view: draws the editor state, and nothing else (input is pointer.js's and keys.js's).
 *
 * Rendering is incremental and batched: a state change schedules one render per animation frame,
 * and a row's elements are touched only when its (immutable) value, its selection or its visibility
 * changed. Dragging a vertex of one row among 60 x 40 therefore costs one path and one circle per
 * frame. Zoom and pan change one transform. Handles and labels keep their screen size through the
 * CSS variable --zoom (see app.css); setting it restyles every handle, which takes longer than a
 * frame with thousands of them, so during a wheel zoom it follows only once the zoom rests for
 * ZOOM_SETTLE_MS (meanwhile the handles scale with the image). Text is laid out again at every change of
 * scale, so the rows' labels rest (`.zooming`) until then too.
 *
 * Every row is a <g data-row-id data-source data-number>, every vertex handle a <circle data-vertex-index>;
 * a locked row has data-locked, a row not drawn data-hidden. Only selected rows show their handles: the
 * others draw their vertices as one path of dots (`.dots`, pointer.js finds the vertex under a press),
 * because thousands of circles on screen cost more than a frame whenever anything moves.
 */

import { api } from './api.js';
import { FitError, curvePath, curvePoint, dotsPath, fitPoints, polylinePath } from './geometry.js';
import { isConcealed, rowNumbers, selectedIds } from './editor.js';

const SVG = 'http://www.w3.org/2000/svg';
const ZOOM_SETTLE_MS = 150;

function el(tag, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, tag);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, value);
  if (parent) parent.appendChild(node);
  return node;
}

/** The layers of the canvas; `svg` is the <svg> element the page made. */
export function buildCanvas(svg) {
  const viewport = el('g', { class: 'viewport' }, svg);
  const photo = el('image', { class: 'photo', preserveAspectRatio: 'none' }, viewport);
  const theirs = el('g', { class: 'theirs' }, viewport);
  const rows = el('g', { class: 'rows' }, viewport);
  const draft = el('g', { class: 'draft' }, viewport);
  const draftLine = el('path', { class: 'draft-line' }, draft);
  const draftCurve = el('path', { class: 'draft-curve' }, draft);
  const draftPoints = el('g', {}, draft);
  const box = el('rect', { class: 'select-box' }, viewport);
  const pins = el('g', { class: 'pins' }, viewport); // reviewers' comments on points (pins.js draws them)
  return { svg, viewport, photo, theirs, rows, draft, draftLine, draftCurve, draftPoints, box, pins };
}

/**
 * Where a row's score label goes: near the camera end of its curve (λ = LABEL_AT), where rows are
 * far apart, rather than at the horizon where they converge and the labels would overlap.
 */
const LABEL_AT = 0.12;
function labelPosition(row, size) {
  if (row.fit) return curvePoint(row.fit, LABEL_AT, size.width, size.height);
  return row.points[0] || [0, 0];
}

function scoreText(row) {
  if (row.score === null || row.score === undefined) return row.error ? '!' : '';
  return row.source === 'model' ? row.score.toFixed(2) : `✓ ${row.score.toFixed(2)}`;
}

/** A fitted row further than this (RMS, px) from the points its labeler placed gets a warning badge. */
export const MISFIT_PX = 3;

/**
 * The warning a row's fit earns: its RMS distance and where the worst-fitted point is, or null. A
 * degree-2 curve cannot follow an S-shaped or kinked row, and the labeler should see where.
 */
function misfit(row, size) {
  if (!row.fit || row.fit.rmsPx <= MISFIT_PX) return null;
  let worst = 0;
  let worstDistance = -1;
  row.points.forEach(([x, y], i) => {
    const [cx, cy] = curvePoint(row.fit, row.fit.lambdas[i], size.width, size.height);
    const d = Math.hypot(cx - x, cy - y);
    if (d > worstDistance) [worst, worstDistance] = [i, d];
  });
  return { rmsPx: row.fit.rmsPx, at: row.points[worst] };
}

/** One row's elements, kept between renders. */
class RowElement {
  constructor(parent) {
    this.g = el('g', { class: 'row' }, parent);
    this.hit = el('path', { class: 'hit' }, this.g);
    this.curve = el('path', { class: 'curve' }, this.g);
    this.label = el('text', { class: 'score' }, this.g);
    this.warning = el('text', { class: 'fit-warning' }, this.g);
    this.number = el('text', { class: 'row-number' }, this.g);
    this.dots = el('path', { class: 'dots' }, this.g); // black rims, and where a press reaches a vertex
    this.dotFills = el('path', { class: 'dot-fills' }, this.g);
    this.handles = el('g', { class: 'handles' }, this.g);
    this.row = null;
    this.flags = '';
  }

  update(row, size, { selected, vertex, hidden, locked, number }) {
    if (row !== this.row) {
      const previous = this.row;
      this.g.dataset.rowId = row.id;
      this.g.dataset.source = row.source;
      if (row.score === null || row.score === undefined) delete this.g.dataset.score;
      else this.g.dataset.score = String(row.score);
      const d = row.fit ? curvePath(row.fit, size.width, size.height) : polylinePath(row.points);
      this.curve.setAttribute('d', d);
      this.hit.setAttribute('d', d);
      const [lx, ly] = labelPosition(row, size);
      this.label.setAttribute('x', lx.toFixed(1));
      this.label.setAttribute('y', ly.toFixed(1));
      // The label reads from its point toward the image's centre, so a row at an edge keeps it inside.
      this.label.setAttribute('text-anchor', lx > size.width / 2 ? 'end' : 'start');
      this.label.setAttribute('dominant-baseline', ly < size.height / 2 ? 'text-before-edge' : 'text-after-edge');
      this.label.textContent = scoreText(row);
      this.showMisfit(misfit(row, size), size);
      // The list's number at the camera end of the curve, where the list's order is taken.
      const [nx, ny] = row.fit ? curvePoint(row.fit, 0, size.width, size.height) : row.points[0] || [0, 0];
      this.number.setAttribute('x', nx.toFixed(1));
      this.number.setAttribute('y', ny.toFixed(1));
      const dots = dotsPath(row.points);
      this.dots.setAttribute('d', dots);
      this.dotFills.setAttribute('d', dots);
      this.updateHandles(row.points, previous ? previous.points : []);
      this.row = row;
    }
    const flags = `${row.source}|${row.error ? 1 : 0}|${selected}|${vertex}|${hidden}|${locked}|${number}`;
    if (flags !== this.flags) {
      this.g.setAttribute('class', `row src-${row.source}${row.error ? ' invalid' : ''}${selected ? ' selected' : ''}`);
      this.g.dataset.number = String(number);
      this.number.textContent = String(number);
      if (locked) this.g.dataset.locked = 'true';
      else delete this.g.dataset.locked;
      this.g.style.display = hidden ? 'none' : '';
      if (hidden) this.g.dataset.hidden = 'true';
      else delete this.g.dataset.hidden;
      const old = this.handles.querySelector('.active');
      if (old) old.classList.remove('active');
      const current = selected && vertex !== null ? this.handles.children[vertex] : null;
      if (current) current.classList.add('active');
      this.flags = flags;
    }
  }

  /** The red RMS badge beside the worst-fitted point, or nothing. */
  showMisfit(warning, size) {
    if (!warning) {
      this.warning.style.display = 'none';
      delete this.g.dataset.misfitPx;
      return;
    }
    const [x, y] = warning.at;
    this.warning.style.display = '';
    this.warning.setAttribute('x', x.toFixed(1));
    this.warning.setAttribute('y', y.toFixed(1));
    this.warning.setAttribute('text-anchor', x > size.width / 2 ? 'end' : 'start');
    this.warning.textContent = `rms ${warning.rmsPx.toFixed(1)} px`;
    this.g.dataset.misfitPx = warning.rmsPx.toFixed(2);
  }

  /** Reuse circles; only the vertices whose point object changed are written (a drag: one). */
  updateHandles(points, previous) {
    const circles = this.handles.children;
    while (circles.length > points.length) this.handles.lastChild.remove();
    for (let i = 0; i < points.length; i++) {
      let circle = circles[i];
      if (!circle) {
        circle = el('circle', { class: 'vertex' }, this.handles);
        circle.dataset.vertexIndex = String(i);
      } else if (previous[i] === points[i]) {
        continue;
      }
      circle.setAttribute('cx', String(points[i][0]));
      circle.setAttribute('cy', String(points[i][1]));
    }
    if (points.length !== previous.length) this.flags = ''; // the active handle may be another circle now
  }

  remove() {
    this.g.remove();
  }
}

/**
 * Render `store`'s state into the canvas from now on.
 * @returns {{ render: () => void, destroy: () => void }}
 */
export function attachView(canvas, store) {
  const elements = new Map(); // row id -> RowElement
  let last = null; // the state drawn last
  let frame = 0;
  let zoomTimer = 0;
  const setZoomVariable = (zoom) => {
    zoomTimer = 0;
    canvas.svg.style.setProperty('--zoom', String(zoom));
    canvas.svg.classList.remove('zooming');
  };

  function renderRows(state) {
    const seen = new Set();
    const { rowId, vertex } = state.selection;
    const selected = new Set(selectedIds(state.selection));
    const numbers = rowNumbers(state.rows, state.size);
    for (const row of state.rows) {
      seen.add(row.id);
      let element = elements.get(row.id);
      if (!element) {
        element = new RowElement(canvas.rows);
        elements.set(row.id, element);
      }
      element.update(row, state.size, {
        selected: selected.has(row.id),
        vertex: row.id === rowId ? vertex : null,
        hidden: isConcealed(state, row),
        locked: state.lockedRows.has(row.id),
        number: numbers.get(row.id),
      });
    }
    for (const [id, element] of elements) {
      if (!seen.has(id)) {
        element.remove();
        elements.delete(id);
      }
    }
    // The selected row on top, so its handles win over its neighbours'.
    const top = rowId && elements.get(rowId);
    if (top && canvas.rows.lastChild !== top.g) canvas.rows.appendChild(top.g);
  }

  function renderDraft(state) {
    const points = state.draft || [];
    canvas.draft.style.display = state.draft ? '' : 'none';
    canvas.draftLine.setAttribute('d', polylinePath(points));
    canvas.draftPoints.replaceChildren(...points.map(([x, y]) => el('circle', { class: 'vertex', cx: x, cy: y })));
    let curve = '';
    try {
      if (points.length >= 2)
        curve = curvePath(fitPoints(points, state.size.width, state.size.height), state.size.width, state.size.height);
    } catch (error) {
      if (!(error instanceof FitError)) throw error;
    }
    canvas.draftCurve.setAttribute('d', curve);
  }

  function renderBox(box) {
    canvas.box.style.display = box ? '' : 'none';
    if (!box) return;
    const [x0, y0] = box.from;
    const [x1, y1] = box.to;
    canvas.box.setAttribute('x', String(Math.min(x0, x1)));
    canvas.box.setAttribute('y', String(Math.min(y0, y1)));
    canvas.box.setAttribute('width', String(Math.abs(x1 - x0)));
    canvas.box.setAttribute('height', String(Math.abs(y1 - y0)));
  }

  function renderTheirs(state) {
    canvas.theirs.replaceChildren();
    if (!state.theirs) return;
    for (const row of state.theirs.rows) {
      const d = row.fit ? curvePath(row.fit, state.size.width, state.size.height) : polylinePath(row.points);
      const path = el('path', { class: 'their-row', d }, canvas.theirs);
      path.dataset.theirRowId = row.id;
      path.dataset.source = row.source;
    }
  }

  function render() {
    frame = 0;
    const state = store.state;
    const previous = last || {};
    if (state.image !== previous.image && state.image) {
      canvas.photo.setAttribute('href', api.imageUrl(state.image));
      canvas.photo.setAttribute('width', state.size.width);
      canvas.photo.setAttribute('height', state.size.height);
    }
    if (state.view !== previous.view) {
      const { zoom, x, y } = state.view;
      canvas.viewport.setAttribute('transform', `translate(${x} ${y}) scale(${zoom})`);
      if (!previous.view || previous.view.zoom !== zoom) {
        clearTimeout(zoomTimer);
        if (!previous.view || state.image !== previous.image) setZoomVariable(zoom);
        else {
          canvas.svg.classList.add('zooming');
          zoomTimer = setTimeout(setZoomVariable, ZOOM_SETTLE_MS, zoom);
        }
      }
    }
    if (
      state.rows !== previous.rows ||
      state.selection !== previous.selection ||
      state.threshold !== previous.threshold ||
      state.hiddenRows !== previous.hiddenRows ||
      state.lockedRows !== previous.lockedRows
    ) {
      renderRows(state);
    }
    if (state.box !== previous.box) renderBox(state.box);
    if (state.showRows !== previous.showRows) canvas.rows.style.display = state.showRows ? '' : 'none';
    if (state.draft !== previous.draft) renderDraft(state);
    if (state.theirs !== previous.theirs) renderTheirs(state);
    canvas.svg.classList.toggle('drawing', Boolean(state.draft));
    canvas.svg.classList.toggle('dragging', Boolean(state.drag));
    canvas.svg.classList.toggle('picking', Boolean(state.picking));
    last = state;
  }

  const unsubscribe = store.subscribe(() => {
    if (!frame) frame = requestAnimationFrame(render);
  });
  render();
  return {
    render,
    destroy() {
      unsubscribe();
      if (frame) cancelAnimationFrame(frame);
      clearTimeout(zoomTimer);
    },
  };
}

/** The zoom and offset that fit a width x height image in the canvas, centred. */
export function fitView(svg, size) {
  const box = svg.getBoundingClientRect();
  const zoom = Math.min(box.width / size.width, box.height / size.height) * 0.98 || 1;
  return { zoom, x: (box.width - size.width * zoom) / 2, y: (box.height - size.height * zoom) / 2 };
}

/** Client (screen) coordinates to image pixels under the current view. */
export function toImage(svg, view, clientX, clientY) {
  const box = svg.getBoundingClientRect();
  return [(clientX - box.left - view.x) / view.zoom, (clientY - box.top - view.y) / view.zoom];
}
