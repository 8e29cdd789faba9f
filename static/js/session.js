/**
 * The editor page: wires the state (editor.js), the SVG view, pointer and keyboard input, and the
 * server (api.js) for one image. This is where loading, saving, conflicts, local drafts, the
 * time-spent clock and "next image" live; the modules it wires know nothing of each other.
 *
 * Saving rules, in one place:
 * - Ctrl+S, leaving the image and the autosave save the rows as they are (pre-labels hidden by the
 *   slider too), keeping the image's status (a labeler's edit of a rejected image stays rejected until
 *   submitted). The autosave runs once the labeler has paused (AUTOSAVE_DELAY_MS without an edit, not
 *   while dragging or drawing), through the same version check: a 409 opens the conflict panel;
 * - Skip and Discard never save: with unsaved edits they ask first;
 * - submit / approve also leave out the pre-labels hidden below the slider: what is submitted is
 *   what the labeler saw; they refuse while a row is flagged (fewer than 2 points);
 * - a row that cannot be fitted is flagged in red and never sent; it stays in the local draft;
 * - until the server has an edit, it is kept in localStorage (drafts.js); offline, the autosave
 *   leaves it there and tries again when the browser is back online.
 */

import { ApiError, api } from './api.js';
import { setRows } from './commands.js';
import { createClock } from './clock.js';
import { clearDraft, clearPreference, loadDraft, preference, saveDraft, setPreference } from './drafts.js';
import { fill, focusableIn, formatSeconds, formatTime, h, plural, refill, setText, toolButton } from './dom.js';
import {
  MIN_THRESHOLD,
  createStore,
  importRow,
  isConcealed,
  isHidden,
  makeRow,
  plainRow,
  rowNumbers,
  rowsKey,
  rowsToSend,
  selectedIds,
  visibleInNumberOrder,
} from './editor.js';
import { verticesAlong } from './geometry.js';
import { attachHistory } from './history.js';
import { EDITOR_KEYS, bindKeys, helpTable } from './keys.js';
import { attachPins } from './pins.js';
import { attachPointer, zoomedView } from './pointer.js';
import { attachRowList } from './rowlist.js';
import { queueOrder } from './queue_order.js';
import { renderReviewInfo } from './review.js';
import { showToast } from './toast.js';
import { attachView, buildCanvas, fitView } from './view.js';

/** How often an open editor renews its hold on the image (the server's hold lasts 10 minutes). */
const HOLD_RENEW_MS = 4 * 60 * 1000;
/**
 * How long the labeler pauses before an edit is saved to the server by itself. A user may set their
 * own in this browser: localStorage `rowdetr.pref.autosave.delayMs` (milliseconds).
 */
export const AUTOSAVE_DELAY_MS = 2000;
const AUTOSAVE_PREFERENCE = 'autosave.delayMs';
/** While the server cannot be reached, how often the autosave tries again (besides the browser's "online"). */
const OFFLINE_RETRY_MS = 15 * 1000;

const SETTABLE = ['in_progress', 'submitted', 'reviewed', 'rejected'];
const REVIEWER = new Set(['reviewer', 'admin']);
const HINTS = {
  accept: 'Select a pre-label first (Tab, or click it)',
  acceptVisible: 'No pre-label at or above the threshold to accept',
  deleteRow: 'Select a row first (Tab, or click it)',
  deleteSelected: 'Select a row first (Tab, or click it; Ctrl+click adds one)',
  deletePrelabels: 'No pre-label to delete',
  deleteHidden: 'No hidden row to delete',
  deleteVertex: 'Select a vertex first ([ and ], or click it)',
  insertVertexAfter: 'Select a row and a vertex first (Tab, then ] )',
  nudgeVertex: 'Select a vertex first',
  simplify: 'Select a row with more than 4 vertices first (Tab, or click it)',
};


/** The status a plain save keeps: the current one when this user may set it, else in_progress. */
function keptStatus(status, role) {
  if (!SETTABLE.includes(status)) return 'in_progress';
  if ((status === 'reviewed' || status === 'rejected') && !REVIEWER.has(role)) return 'in_progress';
  return status;
}

/**
 * Open the editor for one image inside `root`.
 * @param {HTMLElement} root
 * @param {{imageId: number, mode: 'label'|'review', user: {name: string, role: string},
 *          navigate: (hash: string, notice?: string) => void, unauthorized: () => void, notice?: string}} options
 * @returns {{leave: () => Promise<string|null>, destroy: () => void}} leave saves, gives the image back
 *   and tears down, answering a notice for the next page when the work could not reach the server
 */
export function openEditor(root, { imageId, mode, user, navigate, unauthorized, notice = null }) {
  const store = createStore();
  const clock = createClock();
  const reviewer = REVIEWER.has(user.role);
  const review = mode === 'review' && reviewer;
  let saveChain = Promise.resolve(true);
  let closed = false;
  let autosaveTimer = 0;
  let offlineRetry = 0;
  let offline = false; // the last save could not reach the server

  // ---------------------------------------------------------------------------------------------
  // The page

  const svg = document.createElementNS('http://www.w3.org/2000/svg', 'svg');
  svg.classList.add('canvas');
  svg.setAttribute('aria-label', 'image and rows: Tab selects the rows in turn, F6 moves to the toolbar and panels');
  // A stop in the page's Tab order: the editor's keys act while it has focus, and Tab past its last row
  // goes on to the side panel.
  svg.setAttribute('tabindex', '0');
  const canvas = buildCanvas(svg);
  const slider = h('input', {
    type: 'range',
    min: MIN_THRESHOLD,
    max: 1,
    step: 0.01,
    class: 'threshold-slider',
    'aria-label': 'confidence threshold',
    oninput: (e) => setThreshold(Number(e.target.value)),
  });
  // Dragged with the pointer, the slider hands the keys back to the canvas when let go (the arrows
  // would otherwise go on moving it); reached with Tab, it keeps them.
  slider.addEventListener('pointerdown', () => {
    slider.dataset.dragged = 'true';
  });
  slider.addEventListener('change', () => {
    if (slider.dataset.dragged !== 'true') return;
    delete slider.dataset.dragged;
    svg.focus({ preventScroll: true });
  });
  const sliderValue = h('output', { class: 'threshold-value' });
  const thresholdReset = toolButton('↺', "Back to this project's threshold (T)", () => resetThreshold(), {
    class: 'threshold-reset',
    'aria-label': 'Reset threshold',
  });
  // Over the canvas while the threshold hides every pre-label: a bare image would look like a model
  // that found nothing.
  const allHidden = h('div', { class: 'all-hidden', role: 'status', hidden: true });
  let projectThreshold = store.state.threshold; // the project's own (its last pre-label job's), once loaded
  const ui = {
    title: h('span', { class: 'title' }),
    status: h('span', { class: 'badge status-badge' }),
    undo: toolButton('↶', 'Undo (Ctrl+Z)', () => store.dispatch({ type: 'undo' })),
    redo: toolButton('↷', 'Redo (Ctrl+Shift+Z)', () => store.dispatch({ type: 'redo' })),
    draw: toolButton('✎ New row', 'Draw a new row (N): click points, Enter finishes, Esc cancels', () =>
      store.dispatch({ type: 'drawStart' }),
    ),
    accept: toolButton('✓ Accept', 'Accept the selected pre-label (A)', () => edit('accept')),
    acceptAll: toolButton('✓ All ≥', 'Accept every pre-label at or above the threshold (Shift+A)', () =>
      edit('acceptVisible'),
    ),
    snap: toolButton('⌖ Snap', 'Snap the selected row, or every visible row, onto the plants (S)', () => snap()),
    pick: toolButton('⊕ Row at click', 'Then click a row of plants: the whole row is added (C)', () => pickRow()),
    save: toolButton('Save', 'Save (Ctrl+S)', () => save()),
    discard: toolButton('Discard', "Throw away the unsaved edits and load the server's version (D)", () => discard()),
    skip: toolButton(
      'Skip',
      'Give this image back without saving and open the next one (asks first if you have unsaved edits)',
      () => skip(),
    ),
    submit: toolButton('Submit & next', 'Submit and open the next image (Ctrl+Enter)', () => finish('submitted'), {
      class: review ? '' : 'primary',
    }),
    approve: reviewer
      ? toolButton(
          'Approve',
          'Approve (reviewed) and open the next submitted image' + (review ? ' (Ctrl+Enter)' : ''),
          () => finish('reviewed'),
          { class: review ? 'primary' : '' },
        )
      : null,
    reject: reviewer
      ? toolButton('Reject…', 'Reject with a comment, then open the next submitted image (Shift+R)', () =>
          openReject(),
        )
      : null,
    pin: review
      ? toolButton('📍 Pin', 'Pin a comment to a point of the image for the labeler (P)', () => pinTool.start())
      : null,
    history: toolButton('History', 'Every saved version of this image; restore one', () => historyPanel.toggle()),
    help: toolButton('?', 'Keyboard shortcuts (?)', () => store.dispatch({ type: 'help' }), { class: 'help-button' }),
    inspect: h(
      'a',
      { class: 'inspect-link', target: '_blank', rel: 'noopener', href: '#' },
      'Inspect the model here ↗',
    ),
    counts: h('p', { class: 'counts' }),
    selected: h('p', { class: 'selected-row' }),
    rowList: h('section', { class: 'row-list-panel', 'aria-label': 'row list' }),
    comment: h('div', { class: 'previous-comment', hidden: true }),
    reviewInfo: h('section', { class: 'review-info', hidden: true, 'aria-label': 'review information' }),
    pins: h('section', { class: 'pins-panel', hidden: true, 'aria-label': 'pinned comments' }),
    historyList: h('section', { class: 'history-panel', hidden: true, 'aria-label': 'history' }),
    conflict: h('section', { class: 'conflict', hidden: true, role: 'alert' }),
    held: h('section', { class: 'take-over', hidden: true, role: 'alert' }),
    confirm: h('section', { class: 'confirm', hidden: true, role: 'alertdialog' }),
    rejectForm: h('form', { class: 'reject-form', hidden: true }),
    message: h('span', { class: 'message', role: 'status', 'aria-live': 'polite' }),
    dirty: h('span', { class: 'dirty' }),
    clock: h('span', { class: 'clock', title: 'active time on this image since the last save' }),
    zoom: h('span', { class: 'zoom' }),
    overlay: h('div', {
      class: 'help-overlay',
      hidden: true,
      onclick: (e) => e.target === ui.overlay && store.dispatch({ type: 'help', open: false }),
    }),
  };
  const rejectText = h('textarea', {
    rows: 3,
    placeholder: 'What must the labeler fix?',
    'aria-label': 'reject comment',
  });
  ui.rejectForm.append(
    h('label', {}, 'Reject with a comment', rejectText),
    h(
      'div',
      { class: 'buttons' },
      h('button', { type: 'submit', class: 'danger' }, 'Reject & next'),
      h(
        'button',
        {
          type: 'button',
          onclick: () => {
            ui.rejectForm.hidden = true;
          },
        },
        'Cancel',
      ),
    ),
  );
  ui.rejectForm.addEventListener('submit', (event) => {
    event.preventDefault();
    const comment = rejectText.value.trim();
    if (!comment) {
      say('A rejection needs a comment: say what to fix', 'warn');
      rejectText.focus();
      return;
    }
    finish('rejected', comment);
  });
  rejectText.addEventListener('keydown', (event) => {
    if (event.key !== 'Enter' || !(event.ctrlKey || event.metaKey)) return;
    event.preventDefault();
    event.stopPropagation(); // Ctrl+Enter here rejects; it must not also reach the editor's "approve"
    ui.rejectForm.requestSubmit();
  });
  ui.overlay.append(
    h(
      'div',
      { class: 'help-panel', role: 'dialog', 'aria-label': 'keyboard shortcuts' },
      h('h2', {}, 'Keyboard shortcuts'),
      helpTable(EDITOR_KEYS),
      h(
        'p',
        { class: 'legend' },
        h('span', { class: 'swatch src-model' }),
        'pre-label (score) ',
        h('span', { class: 'swatch src-edited' }),
        'confirmed / edited pre-label ',
        h('span', { class: 'swatch src-human' }),
        'drawn by a person ',
        h('span', { class: 'swatch invalid' }),
        'flagged: not saved',
      ),
    ),
  );

  const queueLink = h('a', { class: 'back', href: '#/' }, '← Queue');
  root.replaceChildren(
    h(
      'div',
      { class: 'editor', dataset: { mode: review ? 'review' : 'label' } },
      h(
        'div',
        { class: 'toolbar' },
        queueLink,
        h('span', { class: 'group' }, ui.undo, ui.redo),
        h('span', { class: 'group' }, ui.draw, ui.pick, ui.accept, ui.acceptAll, ui.snap, ui.pin),
        h(
          'label',
          { class: 'threshold', title: "Hide pre-labels below this score (1-9, comma, period; T: the project's)" },
          'Threshold',
          slider,
          sliderValue,
        ),
        thresholdReset,
        h(
          'span',
          { class: 'group right' },
          ui.history,
          ui.discard,
          ui.save,
          ui.skip,
          ui.submit,
          ui.approve,
          ui.reject,
          ui.help,
        ),
      ),
      h(
        'div',
        { class: 'workspace' },
        h('div', { class: 'stage' }, svg, allHidden),
        h(
          'aside',
          { class: 'side' },
          h('div', { class: 'image-title' }, ui.title, ui.status),
          ui.inspect,
          ui.conflict,
          ui.held,
          ui.confirm,
          ui.rejectForm,
          ui.reviewInfo,
          ui.comment,
          ui.pins,
          ui.historyList,
          ui.counts,
          ui.selected,
          ui.rowList,
        ),
      ),
      h('div', { class: 'statusbar' }, ui.message, ui.dirty, ui.clock, ui.zoom),
      ui.overlay,
    ),
  );

  // ---------------------------------------------------------------------------------------------
  // Actions (the keyboard table and the buttons call these)

  const say = (text, kind = 'info') => store.dispatch({ type: 'message', text, kind });

  function edit(name, extra = {}) {
    const before = store.state;
    const { rowId, vertex } = before.selection;
    store.dispatch({ type: 'edit', edit: name, rowId, vertex, ...extra });
    if (store.state === before && !before.drag && !before.draft) say(HINTS[name] || 'Nothing to do', 'warn');
  }

  /** Move the selected row (none selected: every visible row) onto the plants, one undo step. */
  async function snap() {
    const state = store.state;
    if (state.drag || state.draft || !state.image) return;
    const bounds = state.rows.filter((r) => r.fit && !isHidden(r, state.threshold));
    const ids = selectedIds(state.selection);
    const chosen = bounds.filter(
      (r) => (ids.length ? ids.includes(r.id) : !isConcealed(state, r)) && !state.lockedRows.has(r.id),
    );
    if (chosen.length === 0) {
      const why = ids.some((id) => state.lockedRows.has(id))
        ? 'A locked row is not snapped: unlock it first (L)'
        : ids.length
          ? 'The selected row cannot be snapped: fix its points first'
          : 'No visible row to snap';
      say(why, 'warn');
      return;
    }
    say(`Snapping ${plural(chosen.length, 'row')}…`, 'info');
    let reply;
    try {
      reply = await api.snap(
        state.image.id,
        bounds.map((r) => ({ points: r.points })),
        chosen.map((r) => bounds.indexOf(r)),
      );
    } catch (error) {
      if (error.status === 401) return unauthorized();
      say(`Could not snap: ${error.message}`, 'error');
      return;
    }
    if (closed || store.state.image?.id !== state.image.id) return;
    const moves = reply.rows
      .filter((r) => r.moved)
      .map((r) => ({ rowId: bounds[r.index].id, before: bounds[r.index], points: r.points }));
    if (moves.length === 0) {
      say('No plants near the row to snap it to', 'warn');
      return;
    }
    const before = store.state;
    store.dispatch({ type: 'edit', edit: 'applySnap', moves });
    if (store.state === before) say('The rows changed while snapping: press S again', 'warn');
  }

  /** Click-to-row: the next click on the image asks the server for the whole row there. */
  function pickRow() {
    const state = store.state;
    if (state.drag || state.draft || !state.image) return;
    store.dispatch({ type: 'pickStart' });
  }

  async function rowAtClick(point) {
    const image = store.state.image;
    store.dispatch({ type: 'pickEnd' });
    say('Finding the row…', 'info');
    let reply;
    try {
      reply = await api.rowAt(image.id, point);
    } catch (error) {
      if (error.status === 401) return unauthorized();
      say(`Could not find a row there: ${error.message}`, 'error');
      return;
    }
    if (closed || store.state.image?.id !== image.id) return;
    store.dispatch({ type: 'edit', edit: 'addPicked', points: reply.points, score: reply.score });
  }

  /** Where this user's own threshold for a project is kept (in this browser). */
  const thresholdPreference = (projectId) => `threshold.${user.name}.${projectId}`;

  /** Set the slider; one other than the project's threshold is remembered for this project. */
  function setThreshold(value) {
    store.dispatch({ type: 'threshold', value: Math.round(value * 100) / 100 });
    const { image, threshold } = store.state;
    if (!image) return;
    if (threshold === projectThreshold) clearPreference(thresholdPreference(image.project_id));
    else setPreference(thresholdPreference(image.project_id), threshold);
  }

  /** Back to the project's threshold, forgetting this user's own: a later job's threshold then applies. */
  function resetThreshold() {
    setThreshold(projectThreshold);
    say(`Threshold back to this project's ${projectThreshold.toFixed(2)}`);
  }

  /** Lower the threshold to the best hidden pre-label's score (to the cent below), so that it shows. */
  function showBestHidden() {
    const { rows, threshold } = store.state;
    const scores = rows.filter((r) => isHidden(r, threshold)).map((r) => r.score);
    if (scores.length) setThreshold(Math.floor(Math.max(...scores) * 100) / 100);
  }

  function zoomBy(factor) {
    const box = svg.getBoundingClientRect();
    store.dispatch({ type: 'view', view: zoomedView(store.state.view, factor, box.width / 2, box.height / 2) });
  }

  /**
   * Tab on the canvas: the next visible row by number; past the last one (Shift+Tab: before the first)
   * the focus leaves the canvas to the side panel (the toolbar), with no row selected.
   */
  function tabRows(step) {
    const visible = visibleInNumberOrder(store.state);
    const at = visible.findIndex((row) => row.id === store.state.selection.rowId);
    const past = step > 0 ? at === visible.length - 1 : at === 0;
    if (visible.length && !past) {
      store.dispatch({ type: 'selectStep', step });
      return;
    }
    store.dispatch({ type: 'select', rowId: null });
    focusRegion(step > 0 ? 1 : -1);
  }

  /** F6 / Shift+F6: the focus goes round the toolbar, the canvas and the side panel. */
  function focusRegion(step) {
    const regions = [root.querySelector('.toolbar'), svg, root.querySelector('.side')];
    const inRegion = regions.findIndex((region) => region.contains(document.activeElement));
    const from = inRegion < 0 ? 1 : inRegion;
    for (let i = 1; i <= regions.length; i++) {
      const region = regions[(from + step * i + regions.length * 2) % regions.length];
      const target = region === svg ? svg : focusableIn(region, step);
      if (target) {
        target.focus({ preventScroll: true });
        return;
      }
    }
  }

  const actions = {
    dispatch: (action) => store.dispatch(action),
    edit,
    snap: () => {
      snap();
    },
    pickRow,
    save: () => {
      save();
    },
    discard: () => {
      discard();
    },
    finish: () => finish(review ? 'reviewed' : 'submitted'),
    reject: () => (ui.reject ? openReject() : say('Only reviewers reject images', 'warn')),
    pin: () => (review ? pinTool.start() : say('Pins are placed in review mode, by reviewers', 'warn')),
    tabRows,
    focusRegion,
    drawing: () => Boolean(store.state.draft),
    selection: () => store.state.selection,
    threshold: setThreshold,
    thresholdValue: () => store.state.threshold,
    resetThreshold,
    zoomBy,
    fitView: () => store.dispatch({ type: 'view', view: fitView(svg, store.state.size) }),
    arrow(event) {
      const step = event.shiftKey ? 10 : 1;
      const [dx, dy] = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] }[event.key];
      if (store.state.selection.vertex !== null) {
        edit('nudgeVertex', { dx: dx * step, dy: dy * step });
      } else {
        const { view } = store.state;
        store.dispatch({ type: 'view', view: { x: view.x - dx * 40 * step, y: view.y - dy * 40 * step } });
      }
    },
    escape() {
      const state = store.state;
      if (state.help) store.dispatch({ type: 'help', open: false });
      else if (state.drag) store.dispatch({ type: 'dragCancel' });
      else if (state.box) store.dispatch({ type: 'boxCancel' });
      else if (state.draft) store.dispatch({ type: 'drawCancel' });
      else if (state.picking) store.dispatch({ type: 'pickEnd', message: 'Click-to-row cancelled' });
      else if (pinTool.cancel()) say('Pin cancelled');
      else if (!ui.rejectForm.hidden) ui.rejectForm.hidden = true;
      else if (!ui.confirm.hidden) {
        ui.confirm.hidden = true;
        scheduleAutosave();
      }
      else store.dispatch({ type: 'select', rowId: null });
      if (document.activeElement instanceof HTMLElement) document.activeElement.blur();
    },
  };

  // ---------------------------------------------------------------------------------------------
  // Loading

  /** The image and its project, whose threshold the slider starts from. */
  async function imageAndProject() {
    const image = await api.image(imageId);
    return [image, await api.project(image.project_id)];
  }

  async function load() {
    const [[image, project], annotation] = await Promise.all([imageAndProject(), api.annotation(imageId)]);
    const size = { width: image.width, height: image.height };
    queueLink.href = `#/p/${image.project_id}`;
    let rows = annotation.rows.map((row) => importRow(row, size));
    let message = { text: `Version ${annotation.version} · ${plural(rows.length, 'row')}`, kind: 'info' };
    if (annotation.version === 0 && rows.length === 0) {
      try {
        const prediction = await api.predict(imageId, MIN_THRESHOLD);
        rows = prediction.rows
          .filter((r) => r.polyline.length >= 2)
          .map((r) =>
            makeRow(
              {
                points: verticesAlong(r.polyline),
                source: 'model',
                score: r.score,
              },
              size,
            ),
          );
        message = {
          text:
            `${plural(rows.length, 'pre-label')} from model ${prediction.model_version}: ` +
            'A accepts one, Shift+A all above the threshold',
          kind: 'info',
        };
      } catch (error) {
        if (!(error instanceof ApiError)) throw error;
        message = { text: `No pre-labels: ${error.message}`, kind: 'warn' };
      }
    }
    if (closed) return;
    if (image.held_by && image.held_by !== user.name) {
      message = {
        text: `${image.held_by} is working on this image: saving asks you to take it over first`,
        kind: 'warn',
      };
    } else {
      renewHold();
    }
    projectThreshold = project.threshold;
    thresholdReset.title = `Back to this project's threshold ${projectThreshold.toFixed(2)} (T)`;
    const own = preference(thresholdPreference(image.project_id), null);
    store.dispatch({ type: 'threshold', value: Number.isFinite(own) ? own : projectThreshold });
    const draft = loadDraft(user.name, imageId);
    if (!draft) {
      store.dispatch({ type: 'loaded', image, annotation, rows, message: message.text });
      store.dispatch({ type: 'message', ...message });
    } else {
      const mine = draft.rows.map((row) => importRow(row, size));
      clock.add(draft.seconds || 0);
      store.dispatch({
        type: 'loaded',
        image,
        annotation: { ...annotation, version: draft.baseVersion },
        rows: mine,
        savedRows: rows,
      });
      if (draft.baseVersion === annotation.version && !store.state.dirty) {
        clearDraft(user.name, imageId); // the server has exactly these rows already
        store.dispatch({ type: 'message', ...message });
      } else if (draft.baseVersion === annotation.version) {
        say(`Restored your unsaved edits from this browser (${formatTime(draft.savedAt)}): Ctrl+S saves them`, 'warn');
      } else {
        conflict(
          annotation,
          `This browser kept edits of version ${draft.baseVersion}, ` +
            `but the server has version ${annotation.version} now`,
        );
      }
    }
    store.dispatch({ type: 'view', view: fitView(svg, size) });
    if (notice) say(notice, 'warn');
    if (annotation.comment && ['rejected', 'reviewed'].includes(annotation.status)) {
      ui.comment.hidden = false;
      ui.comment.replaceChildren(
        h('strong', {}, `${annotation.status === 'rejected' ? 'Rejected' : 'Reviewed'} by ${annotation.updated_by}:`),
        h('p', {}, annotation.comment),
      );
    }
    await showReviewInfo(image, ui.comment.hidden ? null : annotation.version);
  }

  /** Who submitted the image and the labelers' time (review mode), and the earlier rejections (both modes). */
  async function showReviewInfo(image, shownVersion) {
    let history;
    try {
      history = await api.history(imageId);
    } catch (error) {
      if (!(error instanceof ApiError)) throw error;
      history = []; // the editor works without it; the History button says why
    }
    if (!closed) renderReviewInfo(ui.reviewInfo, { image, history, shownVersion, review });
  }

  // ---------------------------------------------------------------------------------------------
  // Saving

  function persistDraft(state) {
    if (!state.image || closed) return;
    if (!state.dirty) {
      clearDraft(user.name, imageId);
      return;
    }
    const problem = saveDraft(user.name, imageId, {
      baseVersion: state.annotation.version,
      rows: state.rows.map(plainRow),
      seconds: clock.pending,
    });
    if (problem) say(`Warning: ${problem}; save soon (Ctrl+S)`, 'error');
  }

  /** Who saved `annotation`, as the conflict texts name them: this user's own save elsewhere is "you". */
  const savedBy = (annotation) =>
    annotation.updated_by === user.name ? 'you (in another tab or browser)' : annotation.updated_by || 'someone else';

  /** The server has a newer version: show it beside the rows here; the panel's two buttons resolve it. */
  function conflict(current, detail) {
    const rows = current.rows.map((row) => importRow(row, store.state.size));
    const text = `Not saved: ${detail}. Choose "Keep mine" or "Take theirs"; your edits are kept in this browser`;
    store.dispatch({ type: 'conflict', annotation: current, rows, text });
  }

  function failed(error, what) {
    if (!(error instanceof ApiError)) throw error;
    if (error.status === 401) {
      persistDraft(store.state);
      unauthorized();
      return;
    }
    say(`${what}: ${error.message}. Your edits are kept in this browser.`, 'error');
  }

  /** No autosave from here on, and the save in flight (if any) has ended, however it went. */
  async function stopSaving() {
    clearTimeout(autosaveTimer);
    await saveChain.then(
      () => {},
      () => {},
    );
  }

  /** Save now, after any save in flight; resolves true when the server has the rows. */
  function save(options = {}) {
    saveChain = saveChain.then(
      () => saveNow(options),
      () => saveNow(options),
    );
    return saveChain;
  }

  /**
   * Whether the autosave has something to send now: rows the server lacks, and nothing the labeler
   * must finish or decide first (a drag, a row being drawn, the conflict panel, a question: "discard
   * your edits?" must not find them saved meanwhile).
   */
  function autosaveDue(state) {
    if (closed || !state.image || state.theirs || state.drag || state.draft || !ui.confirm.hidden) return false;
    return rowsKey(rowsToSend(state, false).rows) !== state.savedKey;
  }

  /** The labeler's own delay, if they set one in this browser, else AUTOSAVE_DELAY_MS. */
  function autosaveDelay() {
    const own = preference(AUTOSAVE_PREFERENCE, null);
    return Number.isFinite(own) && own >= 0 ? own : AUTOSAVE_DELAY_MS;
  }

  /** (Re)start the pause after an edit; when it ends the rows are saved, unless a drag or a draw goes on. */
  function scheduleAutosave(delay = autosaveDelay()) {
    clearTimeout(autosaveTimer);
    autosaveTimer = 0;
    if (closed || !store.state.dirty) return;
    autosaveTimer = setTimeout(() => {
      autosaveTimer = 0;
      const state = store.state;
      if (state.drag || state.draft) scheduleAutosave();
      else if (autosaveDue(state)) save({ auto: true }); // chained: never two saves in flight
    }, delay);
  }

  /** The server could not be reached (or is reached again): the status bar says so; the autosave retries. */
  function setOffline(on) {
    clearInterval(offlineRetry);
    offlineRetry = 0;
    if (on && !closed) offlineRetry = setInterval(() => scheduleAutosave(0), OFFLINE_RETRY_MS);
    if (on !== offline) {
      offline = on;
      renderChrome();
    }
  }

  /**
   * `takeOver` saves although another user holds the image (the hold passes to this user); `retry`
   * is what "Take over and save" runs when the server refuses because of such a hold.
   */
  async function saveNow({ status, comment, finishing = false, takeOver = false, retry = null, auto = false } = {}) {
    if (auto && !autosaveDue(store.state)) return false; // it asks nothing: whatever stops it, it waits
    if (store.state.drag) store.dispatch({ type: 'dragEnd' });
    const state = store.state;
    if (!state.image) return false;
    if (state.theirs) {
      say('Someone else saved this image: choose "Keep mine" or "Take theirs" first', 'error');
      return false;
    }
    if (state.draft) {
      say('Finish the row you are drawing (Enter) or cancel it (Esc) first', 'warn');
      return false;
    }
    const { rows, invalid, hidden } = rowsToSend(state, finishing);
    if (finishing && invalid.length) {
      store.dispatch({ type: 'select', rowId: invalid[0].id });
      say(
        `${plural(invalid.length, 'row')} flagged (${invalid[0].error}): ` +
          `add points or delete ${invalid.length === 1 ? 'it' : 'them'} first`,
        'error',
      );
      return false;
    }
    const target = status ?? keptStatus(state.annotation.status, user.role);
    const seconds = clock.take();
    const body = {
      base_version: state.annotation.version,
      rows: rows.map(plainRow),
      status: target,
      seconds_spent: seconds,
      ...(review ? { pins: pinTool.toSend() } : {}), // only reviewers set pins: a labeler's save keeps them
      ...(comment ? { comment } : {}),
      ...(takeOver ? { take_over: true } : {}),
    };
    store.dispatch({ type: 'saving', on: true });
    try {
      const saved = await api.save(imageId, body);
      const notes = [];
      if (invalid.length) notes.push(`${plural(invalid.length, 'flagged row')} not sent`);
      if (hidden.length)
        notes.push(`${plural(hidden.length, 'pre-label')} below ${state.threshold.toFixed(2)} left out`);
      const saidVersion = `${auto ? 'Autosaved' : 'Saved'} version ${saved.version}`;
      const text = [`${saidVersion} (${saved.status.replace('_', ' ')})`, ...notes].join(' · ');
      setOffline(false);
      store.dispatch({ type: 'saved', annotation: saved, sentKey: rowsKey(rows), text });
      ui.held.hidden = true;
      if (finishing)
        clearDraft(user.name, imageId); // moving on: the left-out rows are not work to keep
      else persistDraft(store.state);
      return true;
    } catch (error) {
      clock.giveBack(seconds);
      store.dispatch({ type: 'saving', on: false });
      persistDraft(store.state); // edits made while the request was out were not kept yet
      if (error instanceof ApiError && error.status === 0) {
        setOffline(true);
        if (auto) return false; // quietly: the status bar says so, and the browser keeps the edits
      }
      if (error instanceof ApiError && error.status === 409 && error.body && error.body.current) {
        // Not the server's detail: its advice (reload, edit again) is for API clients, the panel is ours.
        const current = error.body.current;
        conflict(current, `version conflict: version ${current.version} was saved by ${savedBy(current)} meanwhile`);
      } else if (error instanceof ApiError && error.status === 409) {
        // no `current`: not a newer version but another user's hold on the image
        offerTakeOver(error.message, retry || (() => save({ status, comment, finishing, takeOver: true })));
      } else {
        failed(error, 'Not saved');
      }
      return false;
    }
  }

  /** Submit, approve or reject, then open the next image of the queue that status belongs to. */
  async function finish(status, comment, takeOver = false) {
    // A rejection sends the rows as they are (the labeler fixes them); submit and approve send what is seen.
    const options = { status, comment, finishing: status !== 'rejected', takeOver };
    if (!(await save({ ...options, retry: () => finish(status, comment, true) }))) return;
    const toReview = review || status !== 'submitted';
    const done = { submitted: 'Submitted', reviewed: 'Approved', rejected: 'Rejected' }[status];
    await openNext(toReview, null, `${done} ${store.state.image.filename} (image ${imageId}).`);
  }

  /**
   * Give the image back without saving and open the next one after it in the same queue; the server
   * keeps its version. Unsaved edits are asked about first: discard them, save them, or stay.
   */
  function skip() {
    if (!store.state.dirty) {
      openNext(review, imageId, `Skipped ${store.state.image.filename}.`);
      return;
    }
    ask('Discard your edits to this image?', [
      { label: 'Discard & skip', kind: 'danger', run: discardAndSkip },
      {
        label: 'Save & skip',
        kind: 'primary',
        run: async () => {
          if (await save()) await openNext(review, imageId, `Saved and skipped ${store.state.image.filename}.`);
        },
      },
      { label: 'Cancel' },
    ]);
  }

  async function discardAndSkip() {
    closed = true; // from here nothing of this image is saved or kept, the autosave included
    await stopSaving();
    clearDraft(user.name, imageId);
    await openNext(review, imageId, `Skipped ${store.state.image.filename}: your edits were discarded.`);
  }

  /** Throw away the unsaved edits and this browser's draft, and show the server's version again. */
  function discard() {
    const state = store.state;
    if (!state.image || closed) return;
    if (!state.dirty && !state.theirs) {
      discardNow();
      return;
    }
    ask("Discard your unsaved edits and load the server's version?", [
      { label: 'Discard', kind: 'danger', run: discardNow },
      { label: 'Cancel' },
    ]);
  }

  async function discardNow() {
    await stopSaving();
    let annotation;
    try {
      annotation = await api.annotation(imageId);
    } catch (error) {
      failed(error, 'Not discarded');
      return;
    }
    if (closed) return;
    const mine = store.state;
    // Version 0: the server has no rows; what it "has" is the model's pre-labels shown at opening.
    const rows =
      annotation.version === 0
        ? JSON.parse(mine.savedKey).map((row) => importRow(row, mine.size))
        : annotation.rows.map((row) => importRow(row, mine.size));
    const kept = new Map(mine.rows.map((row) => [row.id, JSON.stringify(plainRow(row))]));
    const server = new Map(rows.map((row) => [row.id, JSON.stringify(plainRow(row))]));
    const changed = [...new Set([...kept.keys(), ...server.keys()])].filter((id) => kept.get(id) !== server.get(id));
    clearDraft(user.name, imageId);
    ui.held.hidden = true;
    const text = changed.length
      ? `Discarded your edits to ${plural(changed.length, 'row')}: back to version ${annotation.version}`
      : `Nothing to discard: version ${annotation.version} as the server has it`;
    store.dispatch({ type: 'loaded', image: mine.image, annotation, rows });
    say(text, 'ok');
  }

  /** Restore an old version (asks first): the server saves its rows as a new version, which the editor shows. */
  function restore(version) {
    const state = store.state;
    if (!state.image || closed) return;
    const lost = state.dirty ? ' Your unsaved edits are discarded.' : '';
    ask(`Restore version ${version}? Its rows are saved as a new version.${lost}`, [
      { label: `Restore version ${version}`, kind: 'primary', run: () => restoreNow(version) },
      { label: 'Cancel' },
    ]);
  }

  async function restoreNow(version) {
    await stopSaving();
    let annotation;
    try {
      annotation = await api.restore(imageId, version, store.state.annotation.version);
    } catch (error) {
      failed(error, 'Not restored');
      return;
    }
    if (closed) return;
    clearDraft(user.name, imageId);
    const rows = annotation.rows.map((row) => importRow(row, store.state.size));
    store.dispatch({ type: 'loaded', image: store.state.image, annotation, rows });
    say(`Restored version ${version} as version ${annotation.version} (${plural(rows.length, 'row')})`, 'ok');
  }

  /** A question in the side panel, answered by one of `choices` (one without `run` only closes it). */
  function ask(question, choices) {
    ui.confirm.hidden = false;
    ui.confirm.replaceChildren(
      h('p', {}, question),
      h(
        'div',
        { class: 'buttons' },
        choices.map(({ label, kind, run }) =>
          h(
            'button',
            {
              type: 'button',
              class: kind,
              onclick: () => {
                ui.confirm.hidden = true;
                if (run) run();
                else scheduleAutosave(); // cancelled: the edits wait for the autosave again
              },
            },
            label,
          ),
        ),
      ),
    );
  }

  /** The next image opens (a toast says what was done with this one), or the queue when none is left. */
  async function openNext(toReview, skipId, doneText) {
    closed = true; // the next image opens; nothing left to save here
    const { image } = store.state;
    try {
      const order = toReview ? null : queueOrder(image.project_id);
      const next = await api.next(image.project_id, toReview ? ['submitted'] : [], skipId, order);
      showToast(doneText);
      navigate(`#/i/${next.id}${toReview ? '?mode=review' : ''}`);
    } catch (error) {
      if (!(error instanceof ApiError)) throw error;
      if (error.status === 401) {
        unauthorized();
        return;
      }
      navigate(`#/p/${image.project_id}`, `${doneText} ${error.status === 404 ? 'Queue done: ' : ''}${error.message}`);
    }
  }

  /** Keep this image held while the editor is open, so "next" does not hand it to another labeler. */
  async function renewHold() {
    try {
      await api.hold(imageId);
    } catch (error) {
      if (!(error instanceof ApiError)) throw error;
      if (error.status === 409) say(`${error.message}: saving asks you to take it over first`, 'warn');
    }
  }

  /** Another user holds the image: say who and until when, and let this user take it over. */
  function offerTakeOver(detail, retry) {
    const text = detail.replace(/^take_over: /, '').replace(/; send take_over.*$/, '');
    say(`Not saved: ${text}`, 'error');
    ui.held.hidden = false;
    ui.held.replaceChildren(
      h('h3', {}, 'Someone else holds this image'),
      h('p', {}, text),
      h(
        'div',
        { class: 'buttons' },
        h(
          'button',
          {
            type: 'button',
            class: 'primary',
            title: 'Save your rows anyway; the image is then held by you',
            onclick: () => {
              ui.held.hidden = true;
              retry();
            },
          },
          'Take over and save',
        ),
        h(
          'button',
          {
            type: 'button',
            onclick: () => {
              ui.held.hidden = true;
            },
          },
          'Cancel',
        ),
      ),
    );
  }

  function openReject() {
    ui.rejectForm.hidden = false;
    rejectText.focus();
  }

  function renderConflict(state) {
    ui.conflict.hidden = !state.theirs;
    if (!state.theirs) return;
    const { annotation, rows } = state.theirs;
    ui.conflict.replaceChildren(
      h(
        'h3',
        {},
        annotation.updated_by === user.name ? 'You saved this image elsewhere' : 'Someone else saved this image',
      ),
      h(
        'p',
        {},
        `Version ${annotation.version} by ${savedBy(annotation)} ` +
          `(${formatTime(annotation.updated_at)}, ` +
          `${annotation.status.replace('_', ' ')}): ${plural(rows.length, 'row')}, drawn dotted purple. ` +
          `Yours: ${plural(state.rows.length, 'row')}.`,
      ),
      h(
        'div',
        { class: 'buttons' },
        h(
          'button',
          {
            type: 'button',
            class: 'primary',
            onclick: keepMine,
            title: `Save your rows as version ${annotation.version + 1}; theirs stays in the image's history`,
          },
          'Keep mine',
        ),
        h(
          'button',
          { type: 'button', onclick: takeTheirs, title: 'Load their rows; Ctrl+Z brings yours back' },
          'Take theirs',
        ),
      ),
      h(
        'p',
        { class: 'hint' },
        `Keep mine: their version stays in the history (version ${annotation.version}). ` +
          'Take theirs: Ctrl+Z gives yours back.',
      ),
    );
  }

  function keepMine() {
    store.dispatch({ type: 'rebase', annotation: store.state.theirs.annotation });
    save();
  }

  function takeTheirs() {
    const state = store.state;
    store.dispatch({ type: 'takeTheirs', command: setRows('Take their version', state.rows, state.theirs.rows) });
  }

  // ---------------------------------------------------------------------------------------------
  // The toolbar, side panel and status bar, rendered from the state

  /** The banner over the canvas: shown while the image has pre-labels and the threshold hides all of them. */
  function renderAllHidden(state, model, hidden) {
    // Only an empty canvas needs it: with a person's row on it, the labeler sees where the rows went.
    allHidden.hidden = model === 0 || hidden < model || state.rows.some((r) => !isHidden(r, state.threshold));
    if (allHidden.hidden) return;
    const scores = state.rows.filter((r) => isHidden(r, state.threshold)).map((r) => r.score);
    const best = Math.floor(Math.max(...scores) * 100) / 100;
    fill(
      allHidden,
      h(
        'span',
        {},
        `${model === 1 ? 'The one pre-label is' : `All ${model} pre-labels are`} below ${state.threshold.toFixed(2)}`,
      ),
      toolButton('Show them', `Lower the threshold to ${best.toFixed(2)}, the best pre-label's score`, showBestHidden),
    );
  }

  let drawn = null;
  function renderChrome() {
    const state = store.state;
    const last = drawn || {};
    if (state.image && (state.image !== last.image || state.annotation !== last.annotation)) {
      ui.title.textContent = `${state.image.filename} · #${state.image.id}`;
      ui.status.textContent = `${state.annotation.status.replace('_', ' ')} · v${state.annotation.version}`;
      ui.status.dataset.status = state.annotation.status;
    }
    ui.undo.disabled = !state.undo.length;
    ui.redo.disabled = !state.redo.length;
    ui.save.disabled = state.saving;
    if (state.image && (state.image !== last.image || state.threshold !== last.threshold)) {
      // The Inspect page (static/inspect.html): the model's queries and attention for this image.
      ui.inspect.href = `/static/inspect.html?image=${state.image.id}&threshold=${state.threshold}`;
    }
    if (state.threshold !== last.threshold) {
      slider.value = String(state.threshold);
      sliderValue.textContent = state.threshold.toFixed(2);
      ui.acceptAll.textContent = `✓ All ≥ ${state.threshold.toFixed(2)}`;
    }
    thresholdReset.disabled = state.threshold === projectThreshold;
    if (state.rows !== last.rows || state.threshold !== last.threshold) {
      const count = (test) => state.rows.filter(test).length;
      const model = count((r) => r.source === 'model');
      const hidden = count((r) => isHidden(r, state.threshold));
      renderAllHidden(state, model, hidden);
      const flagged = count((r) => r.error);
      refill(
        ui.counts,
        h('strong', {}, plural(state.rows.length, 'row')),
        h(
          'span',
          { class: 'src-model' },
          plural(model, 'pre-label') + (hidden ? ` (${hidden} hidden below ${state.threshold.toFixed(2)})` : ''),
        ),
        h('span', { class: 'src-edited' }, `${count((r) => r.source === 'edited')} confirmed`),
        h('span', { class: 'src-human' }, `${count((r) => r.source === 'human')} drawn`),
        flagged ? h('span', { class: 'invalid' }, `${flagged} flagged (not saved)`) : null,
      );
    }
    if (state.rows !== last.rows || state.selection !== last.selection) {
      const row = state.rows.find((r) => r.id === state.selection.rowId);
      ui.accept.disabled = !row || row.source !== 'model';
      const numbers = rowNumbers(state.rows, state.size);
      const others = selectedIds(state.selection).filter((id) => id !== state.selection.rowId);
      // Several selected: the panel names them all, and which one the row keys (A, R, E, arrows) act on.
      const several = others.length
        ? `${others.length + 1} rows selected (${[row.id, ...others]
            .map((id) => numbers.get(id))
            .sort((a, b) => a - b)
            .map((n) => `#${n}`)
            .join(', ')}); keys act on`
        : null;
      refill(
        ui.selected,
        ...(row
          ? [
              several ? h('span', { class: 'several' }, several) : null,
              h('strong', {}, `Row #${numbers.get(row.id)}`),
              h('span', {}, { model: 'pre-label', edited: 'confirmed pre-label', human: 'drawn' }[row.source]),
              row.score !== null ? h('span', {}, `score ${row.score.toFixed(2)}`) : null,
              h(
                'span',
                {},
                `${row.points.length} ${row.points.length === 1 ? 'vertex' : 'vertices'}` +
                  (state.selection.vertex !== null ? `, #${state.selection.vertex} selected` : ''),
              ),
              row.fit
                ? h('span', {}, `fit ${row.fit.rmsPx.toFixed(1)} px rms`)
                : h('span', { class: 'invalid' }, `flagged: ${row.error}`),
            ]
          : [h('span', { class: 'hint' }, 'No row selected: Tab selects one, N draws one, ? shows every key')]),
      );
    }
    if (state.theirs !== last.theirs || (state.theirs && state.rows !== last.rows)) renderConflict(state);
    if (state.message !== last.message) {
      ui.message.textContent = state.message.text;
      ui.message.dataset.kind = state.message.kind;
    }
    // Version 0 is an image the server holds no annotation of: rows shown there (the model's
    // pre-labels, predicted on opening) are not saved, though nothing was edited yet.
    const unstored = !state.dirty && state.annotation?.version === 0 && state.rows.length > 0;
    setText(ui.dirty, state.saving
      ? 'saving…'
      : state.theirs
        ? '⚠ conflict'
        : state.dirty && offline
          ? '● offline — kept in this browser'
          : state.dirty
            ? '● unsaved changes (kept in this browser)'
            : unstored
              ? '○ pre-labels not saved yet (Ctrl+S saves them)'
              : '✓ saved');
    const dirtyFlag = String(state.dirty || unstored);
    if (ui.dirty.dataset.dirty !== dirtyFlag) ui.dirty.dataset.dirty = dirtyFlag;
    if (state.view !== last.view) ui.zoom.textContent = `${Math.round(state.view.zoom * 100)} %`;
    if (state.help !== last.help) ui.overlay.hidden = !state.help;
    drawn = state;
  }

  // ---------------------------------------------------------------------------------------------
  // Wiring

  const view = attachView(canvas, store);
  const detachPointer = attachPointer(svg, store, () => clock.activity(), (point) => rowAtClick(point));
  const unbindKeys = bindKeys(EDITOR_KEYS, actions);
  const detachRowList = attachRowList(ui.rowList, store, edit);
  const pinTool = attachPins(canvas, ui.pins, store, { review, onChange: () => save(), say });
  const historyPanel = attachHistory(ui.historyList, store, {
    imageId,
    onRestore: restore,
    onError: (error) => failed(error, 'No history'),
  });
  const onKeyActivity = () => clock.activity();
  window.addEventListener('keydown', onKeyActivity, true);
  let chromeFrame = 0;
  const unsubscribe = store.subscribe((state, previous) => {
    if (!chromeFrame)
      chromeFrame = requestAnimationFrame(() => {
        chromeFrame = 0;
        renderChrome();
      });
    // Kept locally at every finished edit (a drag: when it ends), not at every frame of it.
    const changed =
      state.rows !== previous.rows || state.savedKey !== previous.savedKey || (previous.drag && !state.drag);
    if (changed && !state.drag && !state.saving) persistDraft(state);
    // Every edit restarts the pause; so do the ends of what holds the autosave back (a draw, a conflict).
    if (changed || (previous.draft && !state.draft) || (previous.theirs && !state.theirs)) scheduleAutosave();
  });
  const onOnline = () => offline && scheduleAutosave(0);
  window.addEventListener('online', onOnline);
  const holding = setInterval(renewHold, HOLD_RENEW_MS);
  const tick = setInterval(() => {
    ui.clock.textContent = `${formatSeconds(clock.pending)} on this image`;
  }, 1000);
  renderChrome();

  load().catch((error) => {
    if (error instanceof ApiError && error.status === 401) {
      unauthorized();
      return;
    }
    if (closed) return; // left already: the root is the next page's
    // No image, no editor: its keys and buttons would edit and "save" nothing.
    teardown();
    const notFound = error instanceof ApiError && error.status === 404;
    root.replaceChildren(
      h(
        'div',
        { class: 'page' },
        h(
          'p',
          { class: 'message', role: 'alert', dataset: { kind: 'error' } },
          notFound
            ? `Image ${imageId} not found: ${error.message}.`
            : `Could not open image ${imageId}: ${error.message}`,
        ),
        h('p', {}, h('a', { href: '#/' }, '← Projects')),
      ),
    );
  });

  function teardown() {
    closed = true;
    view.destroy();
    detachPointer();
    unbindKeys();
    detachRowList();
    pinTool.destroy();
    historyPanel.destroy();
    unsubscribe();
    window.removeEventListener('keydown', onKeyActivity, true);
    window.removeEventListener('online', onOnline);
    clearTimeout(autosaveTimer);
    clearInterval(offlineRetry);
    clearInterval(tick);
    clearInterval(holding);
    clock.stop();
  }

  return {
    async leave() {
      let left = null;
      if (!closed) {
        if (store.state.draft) store.dispatch({ type: 'drawCancel' });
        const state = store.state;
        const name = state.image ? state.image.filename : `Image ${imageId}`;
        if (state.dirty && !state.theirs && !(await save())) {
          left =
            `${name}: not saved to the server (${store.state.message.text}). ` +
            'Your edits are kept in this browser and come back when you open it again.';
        } else if (state.theirs) {
          left =
            `${name}: your edits conflict with a newer version; they are kept in this browser, ` +
            'open the image again to resolve it.';
        }
        if (state.image) api.release(imageId).catch(() => {});
      }
      teardown();
      return left;
    },
    destroy: teardown,
  };
}
