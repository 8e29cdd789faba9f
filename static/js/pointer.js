/**
 * Mouse and pen input on the canvas, turned into editor actions:
 *
 * - wheel: zoom around the cursor; drag on empty space, middle-drag or Space+drag: pan;
 * - click a row: select it; drag a vertex: move it; Alt+click a vertex: delete it;
 * - Ctrl+click a row: add it to the selection or take it out; Ctrl+drag on empty space: select the
 *   rows whose curve passes through the box (Ctrl+Shift: add them to the selection);
 * - Shift+drag any part of a row: move the whole row (one undo step);
 * - click the selected row's curve: insert a vertex there, and keep dragging to place it (one undo step);
 * - while drawing a new row: every click adds a point;
 * - after C (click-to-row): the next click asks for the whole row there.
 *
 * The only state kept here is the gesture in progress (a pan, whether Space is held); what the
 * gesture does to the rows goes through the store.
 */

import { rowWithInsertedVertex } from './editor.js';
import { typing } from './keys.js';
import { nearestPoint } from './geometry.js';
import { toImage } from './view.js';

export const MIN_ZOOM = 0.05;
export const MAX_ZOOM = 40;

/** Zoom by `factor` keeping the screen point (px, py), relative to the canvas, where it is. */
export function zoomedView(view, factor, px, py) {
  const zoom = Math.min(Math.max(view.zoom * factor, MIN_ZOOM), MAX_ZOOM);
  const scale = zoom / view.zoom;
  return { zoom, x: px - (px - view.x) * scale, y: py - (py - view.y) * scale };
}

/**
 * @param {SVGSVGElement} svg
 * @param {{state: object, dispatch: Function}} store
 * @param {() => void} onActivity  called on every input (the time-spent clock counts active time)
 * @param {(point: number[]) => void} onPick  a click on the image while click-to-row waits for one
 */
export function attachPointer(svg, store, onActivity = () => {}, onPick = () => {}) {
  let spaceDown = false;
  let pan = null; // { x, y, view } at the start of a pan

  const imagePoint = (event) => toImage(svg, store.state.view, event.clientX, event.clientY);

  function capture(event) {
    svg.setPointerCapture(event.pointerId);
    event.preventDefault();
  }

  function startPan(event) {
    pan = { x: event.clientX, y: event.clientY, view: store.state.view };
    svg.classList.add('panning');
    capture(event);
  }

  /** The vertex a press reaches: a selected row's handle, or the dot of another row's nearest to the press. */
  function vertexAt(event, rowElement) {
    const handle = event.target.closest('[data-vertex-index]');
    if (handle) return Number(handle.dataset.vertexIndex);
    if (!rowElement || !event.target.closest('.dots')) return null;
    const row = store.state.rows.find((r) => r.id === rowElement.dataset.rowId);
    return row ? nearestPoint(row.points, imagePoint(event)) : null;
  }

  function onPointerDown(event) {
    onActivity();
    // preventDefault below keeps the browser from moving focus: give the keys back to the editor.
    if (document.activeElement instanceof HTMLElement && document.activeElement !== document.body) {
      document.activeElement.blur();
    }
    const state = store.state;
    if (!state.image) return;
    if (event.button === 1 || (event.button === 0 && spaceDown)) {
      startPan(event);
      return;
    }
    if (event.button !== 0) return;
    if (state.picking) {
      onPick(imagePoint(event));
      event.preventDefault();
      return;
    }
    if (state.draft) {
      store.dispatch({ type: 'drawAdd', point: imagePoint(event) });
      event.preventDefault();
      return;
    }
    const rowElement = event.target.closest('[data-row-id]');
    const vertex = vertexAt(event, rowElement);
    if (event.ctrlKey || event.metaKey) {
      if (rowElement) store.dispatch({ type: 'selectToggle', rowId: rowElement.dataset.rowId });
      else store.dispatch({ type: 'boxStart', point: imagePoint(event), add: event.shiftKey });
      capture(event);
      return;
    }
    if (rowElement && event.shiftKey) {
      store.dispatch({ type: 'moveRowStart', rowId: rowElement.dataset.rowId, point: imagePoint(event) });
      capture(event);
      return;
    }
    if (rowElement && vertex !== null) {
      const rowId = rowElement.dataset.rowId;
      if (event.altKey) {
        store.dispatch({ type: 'edit', edit: 'deleteVertex', rowId, vertex });
        event.preventDefault();
        return;
      }
      store.dispatch({ type: 'dragStart', rowId, vertex });
      capture(event);
      return;
    }
    if (rowElement) {
      const rowId = rowElement.dataset.rowId;
      if (state.selection.rowId === rowId) {
        const row = state.rows.find((r) => r.id === rowId);
        const { row: inserted, vertex } = rowWithInsertedVertex(row, imagePoint(event), state.size);
        store.dispatch({ type: 'dragStart', rowId, vertex, row: inserted });
        capture(event);
      } else {
        store.dispatch({ type: 'select', rowId, vertex: null });
        event.preventDefault();
      }
      return;
    }
    store.dispatch({ type: 'select', rowId: null });
    startPan(event);
  }

  function onPointerMove(event) {
    if (store.state.drag) {
      store.dispatch({ type: 'dragMove', point: imagePoint(event) });
    } else if (store.state.box) {
      store.dispatch({ type: 'boxMove', point: imagePoint(event) });
    } else if (pan) {
      const { view } = pan;
      store.dispatch({ type: 'view', view: { x: view.x + event.clientX - pan.x, y: view.y + event.clientY - pan.y } });
    }
  }

  function onPointerUp(event) {
    if (store.state.drag) store.dispatch({ type: 'dragEnd' });
    if (store.state.box) store.dispatch({ type: event.type === 'pointercancel' ? 'boxCancel' : 'boxEnd' });
    if (pan) {
      pan = null;
      svg.classList.remove('panning');
    }
    if (svg.hasPointerCapture(event.pointerId)) svg.releasePointerCapture(event.pointerId);
  }

  function onWheel(event) {
    event.preventDefault();
    onActivity();
    const box = svg.getBoundingClientRect();
    const pixels = event.deltaMode === 1 ? event.deltaY * 16 : event.deltaY;
    const view = zoomedView(
      store.state.view,
      Math.exp(-pixels * 0.0015),
      event.clientX - box.left,
      event.clientY - box.top,
    );
    store.dispatch({ type: 'view', view });
  }

  function onKey(event) {
    if (event.code !== 'Space' || typing(event.target) || event.target instanceof HTMLButtonElement) return;
    spaceDown = event.type === 'keydown';
    svg.classList.toggle('grab', spaceDown);
    event.preventDefault();
  }

  const blur = () => {
    spaceDown = false;
    svg.classList.remove('grab');
  };
  svg.addEventListener('pointerdown', onPointerDown);
  svg.addEventListener('pointermove', onPointerMove);
  svg.addEventListener('pointerup', onPointerUp);
  svg.addEventListener('pointercancel', onPointerUp);
  svg.addEventListener('wheel', onWheel, { passive: false });
  svg.addEventListener('contextmenu', (event) => event.preventDefault());
  window.addEventListener('keydown', onKey);
  window.addEventListener('keyup', onKey);
  window.addEventListener('blur', blur);
  return () => {
    window.removeEventListener('keydown', onKey);
    window.removeEventListener('keyup', onKey);
    window.removeEventListener('blur', blur);
  };
}
