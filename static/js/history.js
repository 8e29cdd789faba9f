/**
 * The revision history panel (the editor's History button): every saved version of the image, newest
 * first, with who saved it and when, its status and comment, and Restore on every version but the one
 * shown. Restoring is the editor's to do (it asks first and then shows the restored version): the
 * server saves the old rows as a new version, so the history itself never changes.
 */

import { api } from './api.js';
import { fill, formatTime, h, plural } from './dom.js';


/**
 * @param {HTMLElement} panel  shown while the history is open
 * @param {{state: object, subscribe: Function}} store  the editor's: the panel follows its version
 * @param {{imageId: number, onRestore: (version: number) => void, onError: (error: Error) => void}} options
 * @returns {{toggle: () => void, destroy: () => void}}
 */
export function attachHistory(panel, store, { imageId, onRestore, onError }) {
  let open = false;
  let request = 0; // answers to an earlier request than the last are dropped

  async function load() {
    const mine = ++request;
    let history;
    try {
      history = await api.history(imageId);
    } catch (error) {
      if (mine === request) onError(error);
      return;
    }
    if (open && mine === request) render(history);
  }

  function render(history) {
    const shown = store.state.annotation?.version;
    fill(
      panel,
      h('h3', {}, 'History'),
      history.length
        ? h(
            'ol',
            { class: 'history-list' },
            history.map((revision) => entry(revision, shown)),
          )
        : h('p', { class: 'hint' }, 'No version saved yet'),
    );
  }

  function entry(revision, shown) {
    return h(
      'li',
      { class: 'history-entry', dataset: { version: String(revision.version) } },
      h(
        'div',
        { class: 'history-head' },
        h('strong', {}, `v${revision.version}`),
        h('span', { class: 'badge', dataset: { status: revision.status } }, revision.status.replace('_', ' ')),
        h('span', {}, revision.updated_by || 'someone'),
        h('span', { class: 'when' }, formatTime(revision.updated_at)),
        h('span', {}, plural(revision.row_count, 'row')),
      ),
      revision.comment ? h('p', { class: 'history-comment' }, revision.comment) : null,
      revision.version === shown
        ? h('span', { class: 'hint' }, 'shown now')
        : h(
            'button',
            {
              type: 'button',
              title: `Save version ${revision.version}'s rows as a new version (asks first)`,
              onclick: () => onRestore(revision.version),
            },
            'Restore',
          ),
    );
  }

  const unsubscribe = store.subscribe((state, previous) => {
    if (open && state.annotation?.version !== previous.annotation?.version) load();
  });

  return {
    toggle() {
      open = !open;
      panel.hidden = !open;
      if (!open) return;
      fill(panel, h('h3', {}, 'History'), h('p', { class: 'hint' }, 'Loading…'));
      load();
    },
    destroy: unsubscribe,
  };
}
