/**
 * Unsaved work kept in this browser (localStorage) until the server has it: an edit survives a
 * reload, a crash, a lost connection or a failed save. One draft per user and image, holding the
 * version it was based on, so that a draft older than the server's version is shown as a conflict
 * rather than silently saved over someone else's work.
 *
 * @typedef {{baseVersion: number, rows: object[], seconds: number, savedAt: string}} Draft
 */

const PREFIX = 'rowdetr.draft.';
const key = (user, imageId) => `${PREFIX}${user}.${imageId}`;

/** @returns {Draft|null} */
export function loadDraft(user, imageId) {
  try {
    const text = localStorage.getItem(key(user, imageId));
    const draft = text ? JSON.parse(text) : null;
    return draft && Array.isArray(draft.rows) && Number.isInteger(draft.baseVersion) ? draft : null;
  } catch {
    return null;
  }
}

/** @returns {string|null} why the draft could not be kept (storage full or disabled), else null */
export function saveDraft(user, imageId, { baseVersion, rows, seconds }) {
  try {
    localStorage.setItem(
      key(user, imageId),
      JSON.stringify({ baseVersion, rows, seconds, savedAt: new Date().toISOString() }),
    );
    return null;
  } catch (error) {
    return `could not keep a local copy (${error.message})`;
  }
}

export function clearDraft(user, imageId) {
  try {
    localStorage.removeItem(key(user, imageId));
  } catch {
    // storage disabled: there is nothing to clear
  }
}

/** Image ids with a draft of `user` (the queue marks them). */
export function draftImageIds(user) {
  const ids = new Set();
  try {
    for (let i = 0; i < localStorage.length; i++) {
      const name = localStorage.key(i);
      if (name && name.startsWith(`${PREFIX}${user}.`)) ids.add(Number(name.slice(PREFIX.length + user.length + 1)));
    }
  } catch {
    // storage disabled
  }
  return ids;
}

/** A small preference (a project's threshold), kept across images and reloads. */
export function preference(name, fallback) {
  try {
    const value = localStorage.getItem(`rowdetr.pref.${name}`);
    return value === null ? fallback : JSON.parse(value);
  } catch {
    return fallback;
  }
}

export function setPreference(name, value) {
  try {
    localStorage.setItem(`rowdetr.pref.${name}`, JSON.stringify(value));
  } catch {
    // not kept: a preference is not work
  }
}

/** Forget a preference: `preference(name, fallback)` answers the fallback again. */
export function clearPreference(name) {
  try {
    localStorage.removeItem(`rowdetr.pref.${name}`);
  } catch {
    // storage disabled: there is nothing to forget
  }
}
