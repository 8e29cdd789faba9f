/**
 * The single-page app: who is logged in, and which page the location hash shows.
 *
 *   #/            projects            #/p/3?status=submitted   a project's image queue
 *   #/i/12        the editor          #/i/12?mode=review       the editor in review mode
 *   #/users       users and their project memberships (admins)
 *
 * A page may have `leave()`: the editor saves there before the next page opens, and what it answers
 * (a notice when work could not reach the server) is shown on the next page; `destroy()` tears a
 * page down without saving (the session has expired).
 */

import { renderUsers } from './admin.js';
import { ApiError, api } from './api.js';
import { fill, h } from './dom.js';
import { renderLogin, renderProjects, renderQueue } from './pages.js';
import { openEditor } from './session.js';

const root = document.getElementById('app');
const header = document.getElementById('header');
let user = null;
let page = null; // the page shown: { leave?: () => Promise<string|null> }
let pendingNotice = null;
let routing = Promise.resolve();

function navigate(hash, notice = null) {
  pendingNotice = notice;
  if (location.hash === hash) route();
  else location.hash = hash;
}

function renderHeader() {
  // fill, not replaceChildren: that would write the logged-out nulls as the text "null"
  fill(
    header,
    h('a', { class: 'brand', href: '#/' }, 'RowDetr'),
    user && user.role === 'admin' ? h('a', { class: 'users-link', href: '#/users' }, 'Users') : null,
    user ? h('span', { class: 'user' }, `${user.name} (${user.role})`) : null,
    user ? h('button', { type: 'button', class: 'link', onclick: logout }, 'Log out') : null,
  );
}

async function logout() {
  if (page && page.leave) await page.leave();
  page = null;
  await api.logout().catch(() => {});
  user = null;
  showLogin('Logged out.');
}

/**
 * A login link (`/#token=...`, printed at the server's first start) offers its token in the login form
 * and leaves the address bar and history at once. It never logs in by itself: a link from another
 * site could otherwise log this browser in as someone else.
 */
function takeLinkToken() {
  const match = location.hash.match(/^#token=([^&]*)/);
  if (!match) return null;
  history.replaceState(null, '', `${location.pathname}${location.search}#/`);
  return decodeURIComponent(match[1]);
}

function showLogin(notice, token = null) {
  renderHeader();
  page = renderLogin(root, {
    notice,
    token,
    onLogin: (me) => {
      user = me;
      renderHeader();
      route();
    },
  });
}

/** The session expired or the token was revoked: log in again, then come back to the same page. */
function unauthorized() {
  if (page && page.destroy) page.destroy(); // no saving: it would be refused again (the draft has the work)
  user = null;
  page = null;
  showLogin('Please log in (again). Unsaved edits are kept in this browser.');
}

async function show() {
  const previous = page;
  page = null;
  const notice = (previous && previous.leave ? await previous.leave() : null) || pendingNotice;
  pendingNotice = null;
  if (!user) return;
  const [path, search = ''] = location.hash.replace(/^#/, '').split('?');
  const params = new URLSearchParams(search);
  const parts = path.split('/').filter(Boolean);
  document.body.dataset.page = parts[0] || 'projects';
  if (parts[0] === 'p' && parts[1]) {
    page = renderQueue(root, { pid: Number(parts[1]), params, user, navigate, notice });
  } else if (parts[0] === 'i' && parts[1]) {
    const mode = params.get('mode') === 'review' ? 'review' : 'label';
    page = openEditor(root, { imageId: Number(parts[1]), mode, user, navigate, unauthorized, notice });
  } else if (parts[0] === 'users') {
    page = renderUsers(root, { user, notice }); // a non-admin is told that only an admin manages users
  } else {
    page = renderProjects(root, { notice, user, navigate });
  }
}

function route() {
  routing = routing.then(show, show);
  return routing;
}

async function start() {
  const linkToken = takeLinkToken();
  window.addEventListener('hashchange', route);
  if (linkToken) {
    showLogin('Log in with the token from your link: press Log in.', linkToken);
    return;
  }
  try {
    user = await api.me();
  } catch (error) {
    if (!(error instanceof ApiError) || error.status !== 401) {
      root.replaceChildren(
        h('p', { class: 'message', dataset: { kind: 'error' } }, `The server did not answer: ${error.message}`),
      );
      return;
    }
    showLogin();
    return;
  }
  renderHeader();
  route();
}

start();
