/**
 * The editor's state: one image's rows, the selection, the undo/redo stacks, the view (zoom, pan,
 * threshold) and what the status bar says. Everything changes through `reduce(state, action)`, a
 * pure function, and the store below is the only holder of the current state; the SVG view and the
 * toolbar render from it.
 *
 * Row provenance (RowSource of the API): "model" is an untouched pre-label, "human" a row a person
 * drew, "edited" a pre-label a person changed *or accepted as is*. Accepting keeps the points and
 * the score and makes the row "edited": it is then a person's row, which a later pre-label job never
 * replaces (the store keeps every non-model row), and the UI draws it as confirmed.
 */

import { plural } from './dom.js';
import { addRow, batch, removeRow, replaceRow } from './commands.js';
import {
  FitError,
  clampToImage,
  curvePoint,
  fitPoints,
  insertionIndex,
  polylineCrossesBox,
  samplePath,
} from './geometry.js';

/** Rows the model scores below this are never shown (the API's MIN_THRESHOLD). */
export const MIN_THRESHOLD = 0.05;
const UNDO_LIMIT = 500;
/** Vertices a simplified row keeps: enough for its degree-2 curve, few enough that one drag bends it smoothly. */
export const SIMPLE_VERTICES = 4;

/**
 * @typedef {object} Row
 * @property {string} id
 * @property {string} label
 * @property {number[][]} points   pixels [x, y], treated as immutable
 * @property {'model'|'human'|'edited'} source
 * @property {number|null} score    the model's confidence (model and edited rows)
 * @property {import('./geometry.js').Fit|null} fit   null when the points cannot make a row
 * @property {string|null} error    why not (such a row is flagged and not sent)
 */

/** A short random row id (the server keeps ids it is given; ours are stable across saves). */
export function newRowId() {
  const bytes = crypto.getRandomValues(new Uint8Array(6));
  return Array.from(bytes, (b) => b.toString(16).padStart(2, '0')).join('');
}

/** A row value with its fit; `points` is kept as given (callers pass fresh arrays). */
export function makeRow({ id = newRowId(), label = 'row', points, source = 'human', score = null }, size) {
  let fit = null;
  let error = null;
  try {
    fit = fitPoints(points, size.width, size.height);
  } catch (caught) {
    if (!(caught instanceof FitError)) throw caught;
    error = caught.message;
  }
  return Object.freeze({ id, label, points, source, score, fit, error });
}

/** A row from the API or a local draft (copies the points, so nothing outside shares them). */
export function importRow(row, size) {
  return makeRow({ ...row, points: row.points.map(([x, y]) => [x, y]) }, size);
}

/** The same row with new points; a pre-label a person changes becomes "edited". */
function withPoints(row, points, size) {
  return makeRow({ ...row, points, source: row.source === 'model' ? 'edited' : row.source }, size);
}

/** What is sent and compared: the row without its derived fit. */
export function plainRow(row) {
  const plain = { id: row.id, label: row.label, points: row.points, source: row.source };
  if (row.score !== null && row.score !== undefined) plain.score = row.score;
  return plain;
}

export function rowsKey(rows) {
  return JSON.stringify(rows.map(plainRow));
}

/** A pre-label the confidence slider hides (people's rows are never hidden). */
export function isHidden(row, threshold) {
  return row.source === 'model' && row.score !== null && row.score < threshold;
}

/**
 * A row the canvas does not draw: below the slider, or hidden by its eye in the row list. Either
 * way it is kept and saved; only the slider's also stays out of a submit.
 */
export function isConcealed(state, row) {
  return state.hiddenRows.has(row.id) || isHidden(row, state.threshold);
}

/**
 * The ids of every selected row. `selection.rowId` is the primary one (keys act on it, its vertices
 * can be selected); `selection.rowIds`, present only while several are selected, holds them all.
 */
export function selectedIds(selection) {
  if (selection.rowIds) return selection.rowIds;
  return selection.rowId ? [selection.rowId] : [];
}

/** The rows the labeler can see, ordered by their numbers: the order Tab selects them in. */
export function visibleInNumberOrder(state) {
  const numbers = rowNumbers(state.rows, state.size);
  return state.rows.filter((r) => !isConcealed(state, r)).sort((a, b) => numbers.get(a.id) - numbers.get(b.id));
}

const cameraEndX = new WeakMap(); // row value -> x where its curve starts at the camera (bottom) end
const numbered = new WeakMap(); // rows array -> Map(row id -> number)

/**
 * The row numbers the list and the canvas show: 1, 2, ... from left to right by where each row's
 * curve starts at the camera end of the image (its bottom, where rows are far apart), ties by id.
 * They follow the rows: deleting row 3 renumbers the rows right of it.
 * @returns {Map<string, number>}
 */
export function rowNumbers(rows, size) {
  let numbers = numbered.get(rows);
  if (numbers) return numbers;
  const startX = (row) => {
    if (!cameraEndX.has(row)) {
      const lowest = row.points.reduce((best, p) => (!best || p[1] > best[1] ? p : best), null);
      const x = row.fit ? curvePoint(row.fit, 0, size.width, size.height)[0] : lowest ? lowest[0] : Infinity;
      cameraEndX.set(row, x);
    }
    return cameraEndX.get(row);
  };
  const order = [...rows].sort((a, b) => startX(a) - startX(b) || (a.id < b.id ? -1 : a.id > b.id ? 1 : 0));
  numbers = new Map(order.map((row, i) => [row.id, i + 1]));
  numbered.set(rows, numbers);
  return numbers;
}


function lockedText(state, rowId) {
  const number = rowNumbers(state.rows, state.size).get(rowId);
  return { text: `Row ${number} is locked: unlock it first (L, or its lock in the row list)`, kind: 'warn' };
}

/** `rows` removed as one undo step; undo puts each back where it was. */
function removeRows(label, state, rows) {
  const removals = rows
    .map((row) => ({ row, index: state.rows.indexOf(row) }))
    .sort((a, b) => b.index - a.index) // reverted last-first, so each goes back at its own index
    .map(({ row, index }) => removeRow(label, row, index));
  return batch(label, removals);
}

/** "Deleted 5 pre-labels", and the locked rows that were left alone. */
function deletedLabel(count, what, locked) {
  const text = `Deleted ${plural(count, what)}`;
  return locked ? `${text} (${locked} locked, kept)` : text;
}

/** The selection with the rows the canvas no longer draws taken out. */
function withoutConcealed(state, selection) {
  const ids = selectedIds(selection).filter((id) => {
    const row = state.rows.find((r) => r.id === id);
    return row && !isConcealed(state, row);
  });
  return selectionOf(ids, selection.rowId, selection.vertex);
}

/** A selection of `ids` with `primary` among them (several: `rowIds` too). */
function selectionOf(ids, primary, vertex = null) {
  if (ids.length === 0) return { rowId: null, vertex: null };
  const rowId = ids.includes(primary) ? primary : ids[ids.length - 1];
  const keep = rowId === primary ? vertex : null;
  return ids.length === 1 ? { rowId, vertex: keep } : { rowId, vertex: keep, rowIds: ids };
}

/** The visible rows whose curve passes through the image box [x0, y0, x1, y1]. */
function rowsThroughBox(state, box) {
  const { width, height } = state.size;
  return state.rows.filter(
    (row) => !isConcealed(state, row) && polylineCrossesBox(samplePath(row.fit, row.points, width, height), box),
  );
}

export function initialState() {
  return {
    image: null, // the API's Image
    annotation: null, // the API's Annotation this editor is based on (version, status, comment, ...)
    size: { width: 1, height: 1 },
    rows: [],
    selection: { rowId: null, vertex: null }, // see selectedIds: several rows when `rowIds` is there
    // This editor session's view of the rows, not saved (the API's rows have no place for them):
    hiddenRows: new Set(), // ids hidden by their eye in the row list: not drawn, not hit, still saved
    lockedRows: new Set(), // ids no edit may change until unlocked
    box: null, // { from, to } image points of a box-select being dragged
    threshold: 0.5,
    showRows: true,
    draft: null, // points of a row being drawn, or null
    picking: false, // click-to-row: the next click on the image asks for the row there
    redraw: null, // id of the row whose stretch the draft replaces, or null for a new row
    drag: null, // { rowId, vertex, before, label } while a vertex is dragged
    undo: [],
    redo: [],
    savedKey: '[]', // rowsKey of what the server has
    dirty: false,
    saving: false,
    theirs: null, // { annotation, rows } after a 409: the version someone else saved
    view: { zoom: 1, x: 0, y: 0 },
    help: false,
    message: { text: '', kind: 'info' },
  };
}

function selectedRow(state) {
  return state.rows.find((row) => row.id === state.selection.rowId) || null;
}

function withRows(state, rows, extra = {}) {
  const next = { ...state, rows, ...extra };
  next.dirty = rowsKey(rows) !== next.savedKey;
  return next;
}

function run(state, command) {
  const rows = command.apply(state.rows);
  const undo = [...state.undo, command].slice(-UNDO_LIMIT);
  const selection =
    command.rowId !== undefined && command.rowId !== null
      ? { rowId: command.rowId, vertex: state.selection.rowId === command.rowId ? state.selection.vertex : null }
      : rows.some((r) => r.id === state.selection.rowId)
        ? selectionOf(
            selectedIds(state.selection).filter((id) => rows.some((r) => r.id === id)),
            state.selection.rowId,
            state.selection.vertex,
          )
        : { rowId: null, vertex: null };
  return withRows(state, rows, { undo, redo: [], selection, message: { text: command.label, kind: 'info' } });
}

function keepSelection(rows, selection, rowId) {
  const id = rowId ?? selection.rowId;
  const row = rows.find((r) => r.id === id);
  if (!row) return { rowId: null, vertex: null };
  const vertex =
    id === selection.rowId && selection.vertex !== null && selection.vertex < row.points.length
      ? selection.vertex
      : null;
  return { rowId: id, vertex };
}

/** Edits the reducer knows how to turn into commands, given the current state. */
const edits = {
  deleteVertex(state, { rowId, vertex }) {
    const row = state.rows.find((r) => r.id === rowId);
    if (!row || vertex === null || vertex === undefined || !row.points[vertex]) return null;
    const points = row.points.filter((_, i) => i !== vertex);
    return { ...replaceRow('Delete vertex', row, withPoints(row, points, state.size)), vertex: null };
  },
  insertVertexAfter(state, { rowId, vertex }) {
    const row = state.rows.find((r) => r.id === rowId);
    if (!row || row.points.length === 0) return null;
    const at = Math.min(vertex ?? row.points.length - 1, row.points.length - 1);
    const [a, b] =
      at + 1 < row.points.length ? [row.points[at], row.points[at + 1]] : [row.points[at - 1], row.points[at]];
    if (!a || !b) return null;
    const mid = clampToImage([(a[0] + b[0]) / 2, (a[1] + b[1]) / 2], state.size.width, state.size.height);
    const index = at + 1 < row.points.length ? at + 1 : at;
    const points = [...row.points.slice(0, index), mid, ...row.points.slice(index)];
    return { ...replaceRow('Insert vertex', row, withPoints(row, points, state.size)), vertex: index };
  },
  nudgeVertex(state, { rowId, vertex, dx, dy }) {
    const row = state.rows.find((r) => r.id === rowId);
    if (!row || !row.points[vertex]) return null;
    const [x, y] = row.points[vertex];
    const moved = clampToImage([x + dx, y + dy], state.size.width, state.size.height);
    const points = row.points.map((p, i) => (i === vertex ? moved : p));
    return { ...replaceRow('Move vertex', row, withPoints(row, points, state.size)), vertex };
  },
  deleteRow(state, { rowId }) {
    const index = state.rows.findIndex((r) => r.id === rowId);
    if (index < 0) return null;
    return removeRow('Delete row', state.rows[index], index);
  },
  accept(state, { rowId }) {
    const row = state.rows.find((r) => r.id === rowId);
    if (!row || row.source !== 'model') return null;
    return replaceRow('Accept pre-label', row, Object.freeze({ ...row, source: 'edited' }));
  },
  applySnap(state, { moves }) {
    // `moves`: [{rowId, before, points}] from the server's snap; a row changed (or locked) since is left alone.
    const commands = [];
    for (const { rowId, before, points } of moves) {
      const row = state.rows.find((r) => r.id === rowId);
      if (!row || row !== before || state.lockedRows.has(rowId)) continue;
      commands.push(replaceRow('Snap', row, withPoints(row, points, state.size)));
    }
    if (commands.length === 0) return null;
    const label = `Snap ${commands.length} row${commands.length === 1 ? '' : 's'} onto the plants`;
    return commands.length === 1 ? { ...commands[0], label } : batch(label, commands);
  },
  simplify(state, { rowId }) {
    const row = state.rows.find((r) => r.id === rowId);
    if (!row || !row.fit || row.points.length <= SIMPLE_VERTICES) return null;
    const points = controlPoints(row.fit, state.size, SIMPLE_VERTICES);
    return replaceRow(`Simplify row to ${SIMPLE_VERTICES} vertices`, row, withPoints(row, points, state.size));
  },
  addPicked(state, { points, score }) {
    // Click-to-row's answer: the model's candidate a person chose is theirs ("edited", with its score);
    // the straight fall-back, which the model had no part in, is a person's own row.
    const row = makeRow({ points, source: score === null ? 'human' : 'edited', score }, state.size);
    return row.error ? null : addRow('Add the row at the click', row);
  },
  acceptVisible(state) {
    const rows = state.rows.filter(
      (r) => r.source === 'model' && !isConcealed(state, r) && !state.lockedRows.has(r.id),
    );
    if (rows.length === 0) return null;
    const label = `Accept ${rows.length} pre-label${rows.length === 1 ? '' : 's'} ≥ ${state.threshold.toFixed(2)}`;
    return batch(
      label,
      rows.map((row) => replaceRow(label, row, Object.freeze({ ...row, source: 'edited' }))),
    );
  },
  deleteSelected(state) {
    const ids = selectedIds(state.selection);
    const rows = state.rows.filter((r) => ids.includes(r.id) && !state.lockedRows.has(r.id));
    if (rows.length === 0) return null;
    if (ids.length === 1) return removeRow('Delete row', rows[0], state.rows.indexOf(rows[0]));
    return removeRows(deletedLabel(rows.length, 'row', ids.length - rows.length), state, rows);
  },
  deletePrelabels(state) {
    const model = state.rows.filter((r) => r.source === 'model');
    const rows = model.filter((r) => !state.lockedRows.has(r.id));
    if (rows.length === 0) return null;
    return removeRows(deletedLabel(rows.length, 'pre-label', model.length - rows.length), state, rows);
  },
  deleteHidden(state) {
    const hidden = state.rows.filter((r) => isConcealed(state, r));
    const rows = hidden.filter((r) => !state.lockedRows.has(r.id));
    if (rows.length === 0) return null;
    return removeRows(deletedLabel(rows.length, 'hidden row', hidden.length - rows.length), state, rows);
  },
};

/** Edits of the one row `action.rowId`: a locked row refuses them. */
const ROW_EDITS = new Set(['deleteVertex', 'insertVertexAfter', 'nudgeVertex', 'deleteRow', 'accept', 'simplify']);

/**
 * The one function every change goes through.
 * @param {ReturnType<typeof initialState>} state
 * @param {{type: string} & Record<string, any>} action
 */
export function reduce(state, action) {
  switch (action.type) {
    case 'loaded': {
      // A fresh image (or a fresh base version of it): history starts over.
      const savedKey = rowsKey(action.savedRows ?? action.rows);
      return withRows(
        {
          ...state,
          image: action.image,
          annotation: action.annotation,
          size: { width: action.image.width, height: action.image.height },
          selection: { rowId: null, vertex: null },
          hiddenRows: new Set(),
          lockedRows: new Set(),
          box: null,
          draft: null,
          drag: null,
          picking: false,
          redraw: null,
          undo: [],
          redo: [],
          savedKey,
          theirs: null,
          saving: false,
          message: action.message ?? state.message,
        },
        action.rows,
      );
    }
    case 'select':
      if (state.draft) return state;
      return { ...state, selection: { rowId: action.rowId ?? null, vertex: action.vertex ?? null } };
    case 'selectToggle': {
      // Ctrl+click (list or canvas): the row joins or leaves the selection.
      if (state.draft) return state;
      const ids = selectedIds(state.selection);
      const next = ids.includes(action.rowId) ? ids.filter((id) => id !== action.rowId) : [...ids, action.rowId];
      const primary = ids.includes(action.rowId) ? state.selection.rowId : action.rowId;
      return { ...state, selection: selectionOf(next, primary) };
    }
    case 'selectRange': {
      // Shift+click in the list: every visible row from the primary one to this one, in list order.
      if (state.draft) return state;
      const numbers = rowNumbers(state.rows, state.size);
      const anchor = state.selection.rowId ?? action.rowId;
      const [from, to] = [numbers.get(anchor), numbers.get(action.rowId)].sort((a, b) => a - b);
      const ids = state.rows
        .filter((r) => !isConcealed(state, r) && numbers.get(r.id) >= from && numbers.get(r.id) <= to)
        .sort((a, b) => numbers.get(a.id) - numbers.get(b.id))
        .map((r) => r.id);
      return { ...state, selection: selectionOf(ids, anchor) };
    }
    case 'boxStart':
      if (state.drag || state.draft) return state;
      return { ...state, box: { from: action.point, to: action.point, add: Boolean(action.add) } };
    case 'boxMove':
      if (!state.box) return state;
      return { ...state, box: { ...state.box, to: action.point } };
    case 'boxEnd': {
      // The rows whose curve passes through the box are selected (Shift: added to the selection).
      if (!state.box) return state;
      const { from, to, add } = state.box;
      const box = [Math.min(from[0], to[0]), Math.min(from[1], to[1])];
      box.push(Math.max(from[0], to[0]), Math.max(from[1], to[1]));
      const through = rowsThroughBox(state, box).map((r) => r.id);
      const before = add ? selectedIds(state.selection) : [];
      const ids = [...before, ...through.filter((id) => !before.includes(id))];
      const text = `${plural(through.length, 'row')} in the box` + (add ? `, ${ids.length} selected` : '');
      const selection = selectionOf(ids, state.selection.rowId);
      return { ...state, box: null, selection, message: { text, kind: 'info' } };
    }
    case 'boxCancel':
      return state.box ? { ...state, box: null } : state;
    case 'hideRows': {
      // The eye in the row list (V): hidden rows leave the canvas and the selection, and stay in the rows.
      const hiddenRows = new Set(state.hiddenRows);
      for (const id of action.rowIds) {
        if (action.hidden) hiddenRows.add(id);
        else hiddenRows.delete(id);
      }
      const next = { ...state, hiddenRows };
      return { ...next, selection: withoutConcealed(next, state.selection) };
    }
    case 'lockRows': {
      const lockedRows = new Set(state.lockedRows);
      for (const id of action.rowIds) {
        if (action.locked) lockedRows.add(id);
        else lockedRows.delete(id);
      }
      return { ...state, lockedRows };
    }
    case 'hideSelected': {
      // V: the selected rows' eyes close; Shift+V (showHidden) opens every eye again.
      const ids = selectedIds(state.selection);
      if (!ids.length) return { ...state, message: { text: 'Select a row to hide first', kind: 'warn' } };
      const next = reduce(state, { type: 'hideRows', rowIds: ids, hidden: true });
      const text = `Hid ${plural(ids.length, 'row')} (kept and saved; Shift+V shows them)`;
      return { ...next, message: { text, kind: 'info' } };
    }
    case 'showHidden': {
      const count = state.hiddenRows.size;
      if (!count) return { ...state, message: { text: 'No row is hidden by its eye', kind: 'info' } };
      const text = `Showing ${plural(count, 'hidden row')} again`;
      return { ...state, hiddenRows: new Set(), message: { text, kind: 'info' } };
    }
    case 'lockSelected': {
      // L: lock the selected rows, or unlock them when all of them are locked already.
      const ids = selectedIds(state.selection);
      if (!ids.length) return { ...state, message: { text: 'Select a row to lock first', kind: 'warn' } };
      const locked = !ids.every((id) => state.lockedRows.has(id));
      const next = reduce(state, { type: 'lockRows', rowIds: ids, locked });
      const text = `${locked ? 'Locked' : 'Unlocked'} ${plural(ids.length, 'row')}`;
      return { ...next, message: { text, kind: 'info' } };
    }
    case 'selectStep': {
      // Tab / Shift+Tab through the rows the labeler can see, in the order of their numbers.
      const visible = visibleInNumberOrder(state);
      if (!visible.length) return state;
      const at = visible.findIndex((r) => r.id === state.selection.rowId);
      const index =
        at < 0 ? (action.step > 0 ? 0 : visible.length - 1) : (at + action.step + visible.length) % visible.length;
      return { ...state, selection: { rowId: visible[index].id, vertex: null } };
    }
    case 'vertexStep': {
      const row = selectedRow(state);
      if (!row || !row.points.length) return state;
      const n = row.points.length;
      const current = state.selection.vertex;
      let vertex = action.step > 0 ? 0 : n - 1; // nothing selected yet: start at an end
      if (current !== null) vertex = (current + action.step + n) % n;
      return { ...state, selection: { rowId: row.id, vertex } };
    }
    case 'edit': {
      if (state.drag || state.draft) return state;
      const ids = selectedIds(state.selection);
      const refused =
        (ROW_EDITS.has(action.edit) && state.lockedRows.has(action.rowId)) ||
        (action.edit === 'deleteSelected' && ids.length > 0 && ids.every((id) => state.lockedRows.has(id)));
      if (refused) return { ...state, message: lockedText(state, action.rowId ?? ids[0]) };
      const command = edits[action.edit](state, action);
      if (!command) return state;
      const next = run(state, command);
      return command.vertex !== undefined
        ? { ...next, selection: { rowId: command.rowId, vertex: command.vertex } }
        : next;
    }
    case 'undo':
    case 'redo': {
      if (state.draft && action.type === 'undo') return reduce(state, { type: 'drawBack' }); // the last click
      if (state.drag || state.draft) return state;
      const [from, to] = action.type === 'undo' ? ['undo', 'redo'] : ['redo', 'undo'];
      const command = state[from][state[from].length - 1];
      if (!command) return { ...state, message: { text: `Nothing to ${action.type}`, kind: 'info' } };
      const rows = action.type === 'undo' ? command.revert(state.rows) : command.apply(state.rows);
      const verb = action.type === 'undo' ? 'Undid' : 'Redid';
      return withRows(state, rows, {
        [from]: state[from].slice(0, -1),
        [to]: [...state[to], command],
        selection: keepSelection(rows, state.selection, command.rowId),
        message: { text: `${verb}: ${command.label}`, kind: 'info' },
      });
    }
    case 'dragStart': {
      // `row` is given when the drag starts by inserting a vertex on the curve.
      const before = state.rows.find((r) => r.id === action.rowId);
      if (!before || state.draft) return state;
      if (state.lockedRows.has(before.id))
        return { ...state, selection: { rowId: before.id, vertex: null }, message: lockedText(state, before.id) };
      const rows = action.row ? state.rows.map((r) => (r.id === before.id ? action.row : r)) : state.rows;
      return {
        ...state,
        rows,
        drag: { rowId: before.id, vertex: action.vertex, before, label: action.row ? 'Insert vertex' : 'Move vertex' },
        selection: { rowId: before.id, vertex: action.vertex },
      };
    }
    case 'moveRowStart': {
      // Shift+drag: the whole row follows the pointer (one undo step, like a vertex drag).
      const before = state.rows.find((r) => r.id === action.rowId);
      if (!before || state.draft) return state;
      if (state.lockedRows.has(before.id))
        return { ...state, selection: { rowId: before.id, vertex: null }, message: lockedText(state, before.id) };
      return {
        ...state,
        drag: { rowId: before.id, vertex: null, before, label: 'Move row', origin: action.point },
        selection: { rowId: before.id, vertex: null },
      };
    }
    case 'dragMove': {
      if (!state.drag) return state;
      if (state.drag.origin) {
        const moved = movedRow(state, action.point);
        return { ...state, rows: state.rows.map((r) => (r.id === moved.id ? moved : r)) };
      }
      const row = state.rows.find((r) => r.id === state.drag.rowId);
      const point = clampToImage(action.point, state.size.width, state.size.height);
      const current = row.points[state.drag.vertex];
      if (current[0] === point[0] && current[1] === point[1]) return state;
      const moved = withPoints(
        row,
        row.points.map((p, i) => (i === state.drag.vertex ? point : p)),
        state.size,
      );
      return { ...state, rows: state.rows.map((r) => (r === row ? moved : r)) };
    }
    case 'dragEnd': {
      if (!state.drag) return state;
      const { before, label } = state.drag;
      const after = state.rows.find((r) => r.id === before.id);
      const dropped = { ...state, drag: null };
      if (after === before) return dropped;
      // The rows already show `after`; record the command without applying it again.
      const command = replaceRow(label, before, after);
      return withRows(dropped, state.rows, {
        undo: [...state.undo, command].slice(-UNDO_LIMIT),
        redo: [],
        message: { text: label, kind: 'info' },
      });
    }
    case 'dragCancel': {
      if (!state.drag) return state;
      const { before } = state.drag;
      return { ...state, drag: null, rows: state.rows.map((r) => (r.id === before.id ? before : r)) };
    }
    case 'pickStart':
      if (state.drag || state.draft) return state;
      return {
        ...state,
        picking: true,
        message: { text: 'Click a row of plants: the whole row is added (Esc cancels)', kind: 'info' },
      };
    case 'pickEnd': {
      if (!state.picking) return state;
      return { ...state, picking: false, message: action.message ? { text: action.message, kind: 'info' } : state.message };
    }
    case 'drawStart':
      if (state.drag) return state;
      return {
        ...state,
        draft: [],
        redraw: null,
        selection: { rowId: null, vertex: null },
        message: {
          text: 'New row: click its points, Enter finishes, Backspace removes the last point, Esc cancels',
          kind: 'info',
        },
      };
    case 'redrawStart': {
      const row = selectedRow(state);
      if (state.drag || state.draft || !row) return state;
      if (state.lockedRows.has(row.id)) return { ...state, message: lockedText(state, row.id) };
      return {
        ...state,
        draft: [],
        redraw: row.id,
        message: {
          text: 'Redraw part of the row: click along it from where it goes wrong to where it is right again, Enter',
          kind: 'info',
        },
      };
    }
    case 'drawAdd':
      if (!state.draft) return state;
      return { ...state, draft: [...state.draft, clampToImage(action.point, state.size.width, state.size.height)] };
    case 'drawBack':
      if (!state.draft) return state;
      return { ...state, draft: state.draft.slice(0, -1) };
    case 'drawCancel':
      if (!state.draft) return state;
      return {
        ...state,
        draft: null,
        redraw: null,
        message: { text: state.redraw ? 'Redraw cancelled' : 'New row cancelled', kind: 'info' },
      };
    case 'drawFinish': {
      if (!state.draft) return state;
      if (state.redraw) return finishRedraw(state);
      const row = makeRow({ points: state.draft, source: 'human' }, state.size);
      if (row.error) return { ...state, message: { text: `Not a row yet: ${row.error}`, kind: 'warn' } };
      return run({ ...state, draft: null }, addRow('Draw row', row));
    }
    case 'threshold': {
      const threshold = Math.min(Math.max(action.value, MIN_THRESHOLD), 1);
      const next = { ...state, threshold };
      const ids = selectedIds(state.selection);
      const stays = ids.every((id) => state.rows.some((r) => r.id === id && !isConcealed(next, r)));
      return stays ? next : { ...next, selection: withoutConcealed(next, state.selection) };
    }
    case 'toggleRows':
      return {
        ...state,
        showRows: !state.showRows,
        message: { text: state.showRows ? 'Rows hidden: H shows them again' : 'Rows shown', kind: 'info' },
      };
    case 'view':
      return { ...state, view: { ...state.view, ...action.view } };
    case 'help':
      return { ...state, help: action.open ?? !state.help };
    case 'message':
      return { ...state, message: { text: action.text, kind: action.kind ?? 'info' } };
    case 'saving':
      return { ...state, saving: action.on };
    case 'saved':
      // The rows may have changed while the request was in flight: compare with what was sent.
      return withRows(
        {
          ...state,
          annotation: action.annotation,
          savedKey: action.sentKey,
          saving: false,
          theirs: null,
          message: { text: action.text, kind: 'ok' },
        },
        state.rows,
      );
    case 'conflict':
      return {
        ...state,
        saving: false,
        theirs: { annotation: action.annotation, rows: action.rows },
        message: { text: action.text, kind: 'error' },
      };
    case 'rebase':
      // Keep mine: the next save goes on top of the version someone else saved (theirs stays in history).
      return {
        ...state,
        theirs: null,
        annotation: { ...state.annotation, version: action.annotation.version, status: action.annotation.status },
      };
    case 'takeTheirs': {
      const { annotation, rows } = state.theirs;
      const next = run({ ...state, annotation, savedKey: rowsKey(rows), theirs: null }, action.command);
      return {
        ...next,
        message: { text: `Took version ${annotation.version}; Ctrl+Z brings your rows back`, kind: 'ok' },
      };
    }
    default:
      throw new Error(`unknown action ${action.type}`);
  }
}

/**
 * A redrawn stretch spliced into its row (CVAT's redraw): the clicks replace the row's vertices
 * between the one nearest the first click and the one nearest the last (clicked from either end).
 */
function finishRedraw(state) {
  const row = state.rows.find((r) => r.id === state.redraw);
  const done = { ...state, draft: null, redraw: null };
  if (!row || state.draft.length === 0) return { ...done, message: { text: 'Nothing redrawn', kind: 'info' } };
  const nearest = (p) => {
    let best = 0;
    row.points.forEach((q, i) => {
      if (Math.hypot(q[0] - p[0], q[1] - p[1]) < Math.hypot(row.points[best][0] - p[0], row.points[best][1] - p[1]))
        best = i;
    });
    return best;
  };
  let clicks = state.draft;
  let [from, to] = [nearest(clicks[0]), nearest(clicks[clicks.length - 1])];
  if (from > to || (from === to && clicks.length > 1 && isReversed(row.points, from, clicks))) {
    [from, to] = [to, from];
    clicks = [...clicks].reverse();
  }
  const points = [...row.points.slice(0, from), ...clicks, ...row.points.slice(to + 1)];
  const redrawn = withPoints(row, points, state.size);
  if (redrawn.error) return { ...done, message: { text: `Not redrawn: ${redrawn.error}`, kind: 'warn' } };
  return run({ ...done, selection: { rowId: row.id, vertex: null } }, replaceRow('Redraw part of row', row, redrawn));
}

/** Whether clicks that start and end at one vertex run against the row's vertex order there. */
function isReversed(points, at, clicks) {
  const next = points[Math.min(at + 1, points.length - 1)];
  const previous = points[Math.max(at - 1, 0)];
  const [first, last] = [clicks[0], clicks[clicks.length - 1]];
  const along = [next[0] - previous[0], next[1] - previous[1]];
  return (last[0] - first[0]) * along[0] + (last[1] - first[1]) * along[1] < 0;
}

/** The dragged row shifted by the pointer's way from where the drag began, kept whole inside the image. */
function movedRow(state, point) {
  const { before, origin } = state.drag;
  const { width, height } = state.size;
  const xs = before.points.map((p) => p[0]);
  const ys = before.points.map((p) => p[1]);
  const dx = Math.min(Math.max(point[0] - origin[0], -Math.min(...xs)), width - Math.max(...xs));
  const dy = Math.min(Math.max(point[1] - origin[1], -Math.min(...ys)), height - Math.max(...ys));
  if (dx === 0 && dy === 0) return before;
  return withPoints(before, before.points.map(([x, y]) => clampToImage([x + dx, y + dy], width, height)), state.size);
}

/**
 * `count` vertices on a fitted row whose own fit draws (nearly) the same curve: points at evenly
 * spaced λ, each nudged twice by what the refit still misses there (the refit's chord-length λ of
 * so few points differs a little from the curve's own).
 */
function controlPoints(fit, size, count) {
  const { width, height } = size;
  const at = Array.from({ length: count }, (_, i) => i / (count - 1));
  const targets = at.map((lam) => curvePoint(fit, lam, width, height));
  let points = targets.map((p) => clampToImage(p, width, height));
  for (let pass = 0; pass < 2; pass++) {
    let refit;
    try {
      refit = fitPoints(points, width, height);
    } catch (caught) {
      if (caught instanceof FitError) break;
      throw caught;
    }
    points = points.map(([x, y], i) => {
      const [rx, ry] = curvePoint(refit, at[i], width, height);
      return clampToImage([x + targets[i][0] - rx, y + targets[i][1] - ry], width, height);
    });
  }
  return points;
}

/** Where a click on the selected row's curve inserts a vertex (for `dragStart`). */
export function rowWithInsertedVertex(row, point, size) {
  const p = clampToImage(point, size.width, size.height);
  const index = insertionIndex(row.points, p);
  const points = [...row.points.slice(0, index), p, ...row.points.slice(index)];
  return { row: withPoints(row, points, size), vertex: index };
}

/**
 * The rows a save sends, and what it leaves out.
 * @param {boolean} finishing  submit / approve: pre-labels hidden below the slider are left out too,
 *   so a submitted annotation is what the labeler saw
 */
export function rowsToSend(state, finishing) {
  const invalid = state.rows.filter((r) => r.error);
  const hidden = finishing ? state.rows.filter((r) => !r.error && isHidden(r, state.threshold)) : [];
  const rows = state.rows.filter((r) => !r.error && !hidden.includes(r));
  return { rows, invalid, hidden };
}

/** A tiny store: holds the state, runs `reduce`, tells subscribers (view, toolbar, persistence). */
export function createStore(state = initialState()) {
  const listeners = new Set();
  return {
    get state() {
      return state;
    },
    dispatch(action) {
      const previous = state;
      state = reduce(state, action);
      if (state !== previous) for (const listener of listeners) listener(state, previous, action);
    },
    subscribe(listener) {
      listeners.add(listener);
      return () => listeners.delete(listener);
    },
  };
}
