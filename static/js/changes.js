/**
 * A project's table of how much labelers changed each model version's rows: the measure of whether
 * pre-labels save work (rows accepted unchanged, moved, deleted and added, how far moved rows went,
 * and the active time per image).
 */

import { ApiError, api } from './api.js';
import { h } from './dom.js';

const COLUMNS = [
  ['Model', 'the model version that pre-labeled the images'],
  ['Images', 'submitted and reviewed images'],
  ['Shown', "pre-labels at or above the project's threshold"],
  ['Accepted', 'kept unchanged'],
  ['Moved', 'edited'],
  ['Deleted', ''],
  ['Added', 'drawn by people'],
  ['Moved by', "mean distance of a moved row's vertices from the model's curve"],
  ['Active / image', 'time spent working on an image'],
];

const percent = (part, whole) => (whole ? ` (${Math.round((100 * part) / whole)} %)` : '');

function duration(seconds) {
  const minutes = Math.floor(seconds / 60);
  return minutes ? `${minutes} min ${Math.round(seconds % 60)} s` : `${Math.round(seconds)} s`;
}

function line(entry) {
  const cells = [
    entry.model_version ?? 'no pre-labels',
    entry.images,
    entry.offered,
    `${entry.accepted}${percent(entry.accepted, entry.offered)}`,
    `${entry.moved}${percent(entry.moved, entry.offered)}`,
    `${entry.deleted}${percent(entry.deleted, entry.offered)}`,
    entry.added,
    entry.mean_displacement_px == null ? '–' : `${entry.mean_displacement_px.toFixed(1)} px`,
    duration(entry.active_seconds_per_image),
  ];
  return h(
    'tr',
    { dataset: { modelVersion: entry.model_version ?? '' } },
    ...cells.map((text, i) => h('td', { class: i ? 'num' : '' }, String(text))),
  );
}

/** The panel (for reviewers) and `load()`, which fetches the figures again (after a job, a save elsewhere). */
export function modelChanges(pid) {
  const table = h('table', { class: 'model-changes' });
  const note = h('p', { class: 'hint' });
  const node = h(
    'section',
    { class: 'model-changes-panel' },
    h('h2', {}, "What labelers changed of the model's rows"),
    note,
    table,
  );
  async function load() {
    try {
      const entries = await api.changes(pid);
      note.textContent = entries.length ? '' : 'Nothing submitted yet.';
      table.replaceChildren(
        h('thead', {}, h('tr', {}, ...COLUMNS.map(([name, help]) => h('th', { title: help }, name)))),
        h('tbody', {}, ...entries.map(line)),
      );
    } catch (error) {
      if (!(error instanceof ApiError)) throw error;
      note.textContent = `Could not load what labelers changed: ${error.message}`;
    }
  }
  return { node, load };
}
