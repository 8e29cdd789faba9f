/**
 * The row list beside the canvas (after CVAT's objects sidebar): one entry per row, numbered 1, 2, ...
 * from left to right where the rows start at the bottom of the image (editor.js rowNumbers, the same
 * numbers the canvas shows), with its source, score and fit error, and whether it is drawn.
 *
 * - click an entry: select the row (the canvas's selection); Ctrl+click: add it or take it out;
 *   Shift+click: every visible row from the selected one to this one;
 * - the eye hides a row from the canvas (kept and saved), the lock keeps every edit off it; both are
 *   this editor session's view of the rows, not saved (the API's rows have no place for them);
 * - the buttons delete the selected rows, every pre-label, or the hidden rows, each one undo step.
 *
 * The list renders when the rows, the selection, the threshold, an eye or a lock change, and never
 * while a vertex or a row is dragged: the drag's end renders it once.
 */

import { h, toolButton } from './dom.js';
import { isConcealed, isHidden, rowNumbers, selectedIds } from './editor.js';
import { MISFIT_PX } from './view.js';

const SOURCES = {
  model: ['pre-label', "the model's pre-label, untouched"],
  edited: ['edited', 'a pre-label a person changed or accepted'],
  human: ['drawn', 'drawn by a person'],
};
const SESSION_ONLY = 'only in this editor, not saved';

const SVG = 'http://www.w3.org/2000/svg';

/** A small line icon: an eye (struck through when the row is hidden) or a padlock (open when unlocked). */
function icon(kind, on) {
  const svg = document.createElementNS(SVG, 'svg');
  svg.setAttribute('viewBox', '0 0 16 16');
  svg.setAttribute('class', 'icon');
  const shapes =
    kind === 'eye'
      ? ['M1 8 Q8 1 15 8 Q8 15 1 8 Z', 'M6 8 a2 2 0 1 0 4 0 a2 2 0 1 0 -4 0', on ? '' : 'M2 14 L14 2']
      : ['M3 7 h10 v7 h-10 Z', on ? 'M5 7 V5 a3 3 0 0 1 6 0 V7' : 'M5 7 V5 a3 3 0 0 1 6 0 V3'];
  for (const d of shapes.filter(Boolean)) {
    const path = document.createElementNS(SVG, 'path');
    path.setAttribute('d', d);
    svg.append(path);
  }
  return svg;
}

/**
 * Show `store`'s rows in `container` from now on.
 * @param {HTMLElement} container
 * @param {{state: object, dispatch: Function, subscribe: Function}} store
 * @param {(name: string) => void} edit  the editor's edit (it says why when there is nothing to do)
 * @returns {() => void} detaches the list
 */
export function attachRowList(container, store, edit) {
  const summary = h('p', { class: 'row-list-summary' });
  const buttons = {
    deleteSelected: toolButton('Delete selected', 'Delete every selected row, one undo step (Delete)', () =>
      edit('deleteSelected'),
    ),
    deletePrelabels: toolButton('Delete pre-labels', 'Delete every pre-label, one undo step (Shift+X)', () =>
      edit('deletePrelabels'),
    ),
    deleteHidden: toolButton(
      'Delete hidden',
      'Delete the rows not drawn: below the threshold or hidden by their eye, one undo step (X)',
      () => edit('deleteHidden'),
    ),
  };
  const list = h('ol', { class: 'row-list', 'aria-label': 'rows' });
  container.append(summary, h('div', { class: 'row-list-tools' }, ...Object.values(buttons)), list);

  // Clicks are the list's: no focus moves here, so the editor's keys keep working.
  list.addEventListener('mousedown', (event) => event.preventDefault());
  list.addEventListener('click', (event) => {
    const entry = event.target.closest('li[data-entry-id]');
    if (!entry) return;
    const rowId = entry.dataset.entryId;
    const state = store.state;
    const row = state.rows.find((r) => r.id === rowId);
    if (!row) return;
    if (event.target.closest('.eye')) {
      store.dispatch({ type: 'hideRows', rowIds: [rowId], hidden: !state.hiddenRows.has(rowId) });
    } else if (event.target.closest('.lock')) {
      store.dispatch({ type: 'lockRows', rowIds: [rowId], locked: !state.lockedRows.has(rowId) });
    } else if (isConcealed(state, row)) {
      const why = state.hiddenRows.has(rowId)
        ? 'its eye hides it: click the eye to show it'
        : `its score is below the threshold ${state.threshold.toFixed(2)}`;
      store.dispatch({ type: 'message', text: `Row ${entry.dataset.number} is not drawn: ${why}`, kind: 'warn' });
    } else if (event.ctrlKey || event.metaKey) {
      store.dispatch({ type: 'selectToggle', rowId });
    } else if (event.shiftKey) {
      store.dispatch({ type: 'selectRange', rowId });
    } else {
      store.dispatch({ type: 'select', rowId });
    }
  });

  function entry(row, state, number, selected) {
    const [source, sourceTitle] = SOURCES[row.source];
    const belowThreshold = isHidden(row, state.threshold);
    const eyeShut = state.hiddenRows.has(row.id);
    const locked = state.lockedRows.has(row.id);
    const misfit = row.fit && row.fit.rmsPx > MISFIT_PX;
    const classes = ['row-entry', `src-${row.source}`];
    if (selected) classes.push('selected');
    if (belowThreshold || eyeShut) classes.push('concealed');
    if (locked) classes.push('locked');
    return h(
      'li',
      {
        class: classes.join(' '),
        dataset: { entryId: row.id, number: String(number) },
        'aria-selected': String(selected),
      },
      h('span', { class: 'number' }, `#${number}`),
      h('span', { class: 'source', title: sourceTitle }, source),
      h('span', { class: 'score', title: "the model's confidence" }, row.score === null ? '—' : row.score.toFixed(2)),
      row.fit
        ? h(
            'span',
            {
              class: misfit ? 'fit misfit' : 'fit',
              title: `RMS distance from the placed points to the curve${misfit ? `: over ${MISFIT_PX} px` : ''}`,
            },
            `${row.fit.rmsPx.toFixed(1)} px`,
          )
        : h('span', { class: 'fit invalid', title: `flagged, not saved: ${row.error}` }, 'flagged'),
      h(
        'span',
        { class: 'below', title: 'below the threshold: not drawn, and left out of a submit' },
        belowThreshold ? `< ${state.threshold.toFixed(2)}` : '',
      ),
      h(
        'button',
        {
          type: 'button',
          class: 'eye',
          'aria-pressed': String(eyeShut),
          'aria-label': `${eyeShut ? 'Show' : 'Hide'} row ${number}`,
          title: `${eyeShut ? 'Show' : 'Hide'} it on the canvas (V); ${SESSION_ONLY}: the row is kept and saved`,
        },
        icon('eye', !eyeShut),
      ),
      h(
        'button',
        {
          type: 'button',
          class: 'lock',
          'aria-pressed': String(locked),
          'aria-label': `${locked ? 'Unlock' : 'Lock'} row ${number}`,
          title: `${locked ? 'Unlock it' : 'Lock it: no drag, move, delete or snap'} (L); ${SESSION_ONLY}`,
        },
        icon('lock', locked),
      ),
    );
  }

  let drawn = null;
  function render() {
    frame = 0;
    const state = store.state;
    const last = drawn || {};
    if (state.drag) return; // the drag's end renders
    const changed =
      state.rows !== last.rows ||
      state.selection !== last.selection ||
      state.threshold !== last.threshold ||
      state.hiddenRows !== last.hiddenRows ||
      state.lockedRows !== last.lockedRows;
    if (!changed) return;
    const numbers = rowNumbers(state.rows, state.size);
    const ids = selectedIds(state.selection);
    const selected = new Set(ids);
    const ordered = [...state.rows].sort((a, b) => numbers.get(a.id) - numbers.get(b.id));
    list.replaceChildren(...ordered.map((row) => entry(row, state, numbers.get(row.id), selected.has(row.id))));
    const concealed = state.rows.filter((r) => isConcealed(state, r)).length;
    summary.textContent =
      `${state.rows.length} row${state.rows.length === 1 ? '' : 's'}` +
      (ids.length ? ` · ${ids.length} selected` : '') +
      (concealed ? ` · ${concealed} not drawn` : '');
    buttons.deleteSelected.disabled = ids.length === 0;
    buttons.deletePrelabels.disabled = !state.rows.some((r) => r.source === 'model');
    buttons.deleteHidden.disabled = concealed === 0;
    if (state.selection !== last.selection && state.selection.rowId) {
      const current = list.querySelector(`li[data-entry-id="${CSS.escape(state.selection.rowId)}"]`);
      if (current) current.scrollIntoView({ block: 'nearest' });
    }
    drawn = state;
  }

  let frame = 0;
  const unsubscribe = store.subscribe(() => {
    if (!frame) frame = requestAnimationFrame(render);
  });
  render();
  return () => {
    unsubscribe();
    if (frame) cancelAnimationFrame(frame);
  };
}
