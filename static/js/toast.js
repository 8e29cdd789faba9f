/**
 * Toasts: a short message at the bottom of the window that outlives the page it was raised on (it
 * hangs on <body>, which the router never replaces), so "Submitted field_3.png" is still read on
 * the next image. Each goes away by itself; there is nothing to click.
 */

/** How long a toast stays, long enough to read a filename. */
export const TOAST_MS = 5000;

/** Show `text` for TOAST_MS; a newer toast replaces an older one still shown. */
export function showToast(text) {
  for (const old of document.querySelectorAll('body > .toast')) old.remove();
  const toast = document.createElement('div');
  toast.className = 'toast';
  toast.setAttribute('role', 'status');
  toast.setAttribute('aria-live', 'polite');
  toast.textContent = text;
  document.body.append(toast);
  setTimeout(() => toast.remove(), TOAST_MS);
}
