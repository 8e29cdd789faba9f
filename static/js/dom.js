/** Building HTML without a framework: `h('button', {class: 'primary', onclick}, 'Save')`. */

/**
 * @param {string} tag
 * @param {Record<string, any>} [attrs]  "on*" functions become listeners, `dataset` an object, booleans toggle
 * @param {...(Node|string|null|undefined|false)} children
 */
export function h(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith('on') && typeof value === 'function') node.addEventListener(key.slice(2), value);
    else if (key === 'dataset') Object.assign(node.dataset, value);
    else if (key === 'class') node.className = value;
    else if (value === true) node.setAttribute(key, '');
    else node.setAttribute(key, String(value));
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

/** Replace a node's children, skipping the null / false ones (conditional parts). */
export function fill(node, ...children) {
  node.replaceChildren(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
  return node;
}

/**
 * `fill` for panels of plain markup (no listeners) that re-render on every frame of a drag: children that
 * would render the same markup leave the node alone, so the page around it is not laid out again.
 */
export function refill(node, ...children) {
  const kept = children.flat().filter((c) => c !== null && c !== undefined && c !== false);
  const markup = kept.map((c) => (c instanceof Node ? c.outerHTML ?? c.textContent : String(c))).join('');
  if (node.innerHTML !== markup) node.replaceChildren(...kept);
  return node;
}

/** Set a node's text unless it already reads so: assigning textContent replaces the text node even then. */
export function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
  return node;
}

/** A toolbar button that does not take the focus from the editor when clicked with the mouse. */
export function toolButton(label, title, onclick, attrs = {}) {
  return h('button', { type: 'button', title, onclick, onmousedown: (e) => e.preventDefault(), ...attrs }, label);
}

export function formatTime(iso) {
  if (!iso) return '';
  const date = new Date(iso);
  return Number.isNaN(date.getTime()) ? iso : date.toLocaleString();
}

export function formatSeconds(seconds) {
  const s = Math.floor(seconds);
  const m = Math.floor(s / 60);
  return m >= 60
    ? `${Math.floor(m / 60)}:${String(m % 60).padStart(2, '0')}:${String(s % 60).padStart(2, '0')}`
    : `${m}:${String(s % 60).padStart(2, '0')}`;
}

const FOCUSABLE = 'a[href], button, input, select, textarea, summary, [tabindex]:not([tabindex="-1"])';

/** The first (step > 0) or last (step < 0) control in `region` the keyboard can reach now; null if none. */
export function focusableIn(region, step = 1) {
  const found = [...region.querySelectorAll(FOCUSABLE)].filter(
    (el) => !el.disabled && !el.closest('[hidden]') && el.getClientRects().length > 0,
  );
  return (step > 0 ? found[0] : found[found.length - 1]) || null;
}

/**
 * A page's status line (announced to screen readers) and `say(text, kind)`, which replaces what it says.
 * It starts with `notice` (a warning carried over from the page before), else with `initial`.
 */
export function statusLine(notice, initial = '') {
  const message = h(
    'p',
    { class: 'message', role: 'status', 'aria-live': 'polite', dataset: { kind: notice ? 'warn' : 'info' } },
    notice || initial,
  );
  const say = (text, kind = 'info') => {
    message.textContent = text;
    message.dataset.kind = kind;
  };
  return { message, say };
}

/** "1 row", "3 rows". */
export const plural = (n, word) => `${n} ${word}${n === 1 ? '' : 's'}`;
