/**
 * The users page (admins only): every user with their token's state and their project memberships, a
 * form to add one, a new token or a revocation per user, and membership editing. A token is shown once,
 * as the login link the admin passes on: the server keeps only its hash.
 *
 * Each change is sent, then the table is read back from the server, so it always shows what is stored.
 */

import { api, errorText } from './api.js';
import { fill, formatTime, h, statusLine } from './dom.js';

const ROLES = ['labeler', 'reviewer', 'admin'];
const MEMBER_ROLES = ['labeler', 'reviewer']; // an admin sees every project and is no member of one

/** The address that offers `token` in the login form (app.js takeLinkToken reads it). */
export const loginLink = (token) => `${location.origin}/#token=${encodeURIComponent(token)}`;

function roleSelect(roles, selected, label, attrs = {}) {
  const select = h('select', { 'aria-label': label, ...attrs }, ...roles.map((r) => h('option', { value: r }, r)));
  select.value = selected;
  return select;
}

/** Copy the link to the clipboard; where the browser refuses, select it so that Ctrl+C copies it. */
async function copyLink(field, note) {
  try {
    await navigator.clipboard.writeText(field.value);
    note.textContent = 'Copied to the clipboard.';
  } catch {
    field.focus();
    field.select();
    note.textContent = 'This browser did not let the page copy: the link is selected, press Ctrl+C.';
  }
}

export function renderUsers(root, { user: me, notice }) {
  if (me.role !== 'admin') {
    const back = h('a', { href: '#/' }, 'Back to the projects');
    root.replaceChildren(
      h(
        'div',
        { class: 'page' },
        h('h1', {}, 'Users'),
        h(
          'p',
          { class: 'message', role: 'alert', dataset: { kind: 'error' } },
          `Only an admin manages users; you are logged in as ${me.name} (${me.role}).`,
        ),
        back,
      ),
    );
    back.focus();
    return {};
  }

  let projects = []; // every project (an admin sees them all)
  const { message, say } = statusLine(notice, 'Loading users…');
  const linkBox = h('section', { class: 'login-link card', hidden: true, 'aria-label': 'login link' });
  const table = h('table', { class: 'users' });

  // No `required` or `pattern` on the name: the server's answer says what is wrong with it.
  const nameInput = h('input', { type: 'text', id: 'new-user-name', autocomplete: 'off', spellcheck: 'false' });
  const newRole = roleSelect(ROLES, 'labeler', null, { id: 'new-user-role' });
  const newProject = h('select', { id: 'new-user-project' });
  // Labels beside their controls, not around them: a label around a select would be named by its value too.
  const field = (label, control) => h('span', {}, h('label', { for: control.id }, label), ' ', control);
  const addForm = h(
    'form',
    { class: 'add-user actions' },
    field('Name', nameInput),
    field('Role', newRole),
    field('Member of', newProject),
    h('button', { type: 'submit', class: 'primary' }, 'Add user'),
  );

  /** The one time a token is shown: as a login link, with a Copy button (which takes the focus). */
  function showLink(name, token, what) {
    const field = h('input', {
      type: 'text',
      readonly: true,
      class: 'link-field',
      value: loginLink(token),
      'aria-label': `login link for ${name}`,
      onfocus: (event) => event.target.select(),
    });
    const note = h('p', { class: 'hint', role: 'status', 'aria-live': 'polite' });
    const copy = h('button', { type: 'button', class: 'primary', onclick: () => copyLink(field, note) }, 'Copy');
    fill(
      linkBox,
      h('h2', {}, `Login link for ${name}`),
      h('p', {}, what, ' It is shown only this once: pass it on to them only.'),
      h('div', { class: 'actions' }, field, copy),
      note,
    );
    linkBox.hidden = false;
    copy.focus();
  }

  /** Read users, projects and memberships back and draw them; the reason when that failed, else null. */
  async function load() {
    try {
      const [users, allProjects] = await Promise.all([api.users(), api.projects()]);
      const memberLists = await Promise.all(allProjects.map((project) => api.members(project.id)));
      projects = allProjects;
      const memberships = new Map(); // user name -> [{project, role}]
      memberLists.flat().forEach((member) => {
        const project = allProjects.find((p) => p.id === member.project_id);
        memberships.set(member.user, [...(memberships.get(member.user) || []), { project, role: member.role }]);
      });
      const chosen = newProject.value;
      fill(
        newProject,
        h('option', { value: '' }, 'no project'),
        ...projects.map((project) => h('option', { value: project.id }, project.name)),
      );
      newProject.value = projects.some((p) => String(p.id) === chosen) ? chosen : '';
      fill(
        table,
        h(
          'thead',
          {},
          h('tr', {}, ...['Name', 'Role', 'Token', 'Projects', ''].map((title) => h('th', {}, title))),
        ),
        h('tbody', {}, ...users.map((person) => userRow(person, memberships.get(person.name) || []))),
      );
      return null;
    } catch (error) {
      return `could not list the users: ${errorText(error)}`;
    }
  }

  /** Send one change, read the table back and say what happened; on a refusal say the server's reason. */
  async function change(doing, send, done) {
    say(`${doing}…`);
    let answer;
    try {
      answer = await send();
    } catch (error) {
      say(`${doing}: refused: ${errorText(error)}`, 'error');
      return false;
    }
    const problem = await load();
    done(answer); // even when the list could not be read back: a token in the answer is shown only now
    if (problem) say(`${doing}: done, but ${problem}`, 'error');
    return true;
  }

  /** Focus a control of a user's (re-drawn) row. */
  const focusInRow = (name, selector) => {
    const row = table.querySelector(`tr[data-user="${CSS.escape(name)}"]`);
    const target = row && row.querySelector(selector);
    if (target) target.focus();
  };

  /** Ask in place, with Cancel focused: a destructive step needs a second, deliberate press. */
  function confirmIn(cell, question, yesLabel, onYes, restore) {
    const cancel = h('button', { type: 'button', onclick: restore }, 'Cancel');
    fill(
      cell,
      h('span', { class: 'confirm-question' }, question, ' '),
      h('button', { type: 'button', class: 'danger', onclick: onYes }, yesLabel),
      cancel,
    );
    cancel.focus();
  }

  function userRow(person, memberOf) {
    const { name } = person;
    const revoked = Boolean(person.token_revoked_at);
    const actions = h('td', { class: 'user-actions' });

    const newToken = () =>
      change(`New token for ${name}`, () => api.newToken(name), (created) => {
        say(`${name} has a new token; the old one no longer logs in.`, 'ok');
        showLink(name, created.token, `${name}'s old token and sessions no longer work.`);
      }).then((sent) => sent || showActions('.new-token'));
    const revoke = () =>
      change(`Revoke ${name}'s token`, () => api.revokeToken(name), () => {
        say(`${name}'s token is revoked: they are logged out and cannot log in until they get a new token.`, 'ok');
        focusInRow(name, '.new-token');
      }).then((sent) => sent || showActions('.revoke'));

    function showActions(focus = null) {
      fill(
        actions,
        h(
          'button',
          {
            type: 'button',
            class: 'new-token',
            onclick: () =>
              confirmIn(
                actions,
                name === me.name
                  ? 'A new token for you? Your old token stops working and this browser is logged out.'
                  : `A new token for ${name}? Their old token stops working and their sessions end.`,
                'Make a new token',
                newToken,
                () => showActions('.new-token'),
              ),
          },
          'New token',
        ),
        revoked || name === me.name // the server refuses an admin's own revocation
          ? null
          : h(
              'button',
              {
                type: 'button',
                class: 'danger revoke',
                onclick: () =>
                  confirmIn(
                    actions,
                    `Revoke ${name}'s token? They are logged out at once.`,
                    `Revoke ${name}`,
                    revoke,
                    () => showActions('.revoke'),
                  ),
              },
              'Revoke',
            ),
      );
      if (focus) actions.querySelector(focus)?.focus();
    }
    showActions();

    return h(
      'tr',
      { dataset: { user: name, role: person.role, token: revoked ? 'revoked' : 'active' } },
      h('td', {}, name, name === me.name ? h('span', { class: 'hint' }, ' (you)') : null),
      h('td', {}, person.role),
      h('td', { class: 'token-state' }, revoked ? `revoked ${formatTime(person.token_revoked_at)}` : 'active'),
      h(
        'td',
        { class: 'projects-cell' },
        person.role === 'admin' ? h('span', { class: 'hint' }, 'every project (admin)') : memberCell(name, memberOf),
      ),
      actions,
    );
  }

  /** A user's memberships (role to change, Remove) and a way to add them to one more project. */
  function memberCell(name, memberOf) {
    const list = h(
      'ul',
      { class: 'memberships' },
      ...memberOf.map(({ project, role }) => {
        const select = roleSelect(MEMBER_ROLES, role, `${name}'s role in ${project.name}`, {
          class: 'member-role',
          onchange: () =>
            change(
              `${name}'s role in ${project.name}`,
              () => api.setMember(project.id, name, select.value),
              (member) => {
                say(`${name} is now ${member.role} in ${project.name}.`, 'ok');
                focusInRow(name, `[data-project-id="${project.id}"] .member-role`);
              },
            ).then((sent) => sent || (select.value = role)),
        });
        const remove = () =>
          change(
            `Remove ${name} from ${project.name}`,
            () => api.removeMember(project.id, name),
            () => {
              say(`${name} is no longer a member of ${project.name}.`, 'ok');
              focusInRow(name, '.add-project');
            },
          );
        return h(
          'li',
          { dataset: { projectId: project.id } },
          h('span', { class: 'member-project' }, project.name),
          ' ',
          select,
          ' ',
          h(
            'button',
            { type: 'button', class: 'link', onclick: remove, 'aria-label': `Remove ${name} from ${project.name}` },
            'Remove',
          ),
        );
      }),
    );
    const others = projects.filter((project) => !memberOf.some((m) => m.project.id === project.id));
    if (!memberOf.length) list.append(h('li', { class: 'hint' }, 'no project yet'));
    if (!others.length) return list;
    const projectChoice = h(
      'select',
      { class: 'add-project', 'aria-label': `project to add ${name} to` },
      ...others.map((project) => h('option', { value: project.id }, project.name)),
    );
    const roleChoice = roleSelect(MEMBER_ROLES, 'labeler', `${name}'s role in that project`);
    const add = () => {
      const project = others.find((p) => String(p.id) === projectChoice.value);
      change(
        `Add ${name} to ${project.name}`,
        () => api.setMember(project.id, name, roleChoice.value),
        (member) => {
          say(`${name} is now ${member.role} in ${project.name}.`, 'ok');
          focusInRow(name, `[data-project-id="${project.id}"] .member-role`);
        },
      );
    };
    return [
      list,
      h(
        'div',
        { class: 'add-membership' },
        projectChoice,
        ' ',
        roleChoice,
        ' ',
        h('button', { type: 'button', onclick: add }, 'Add to project'),
      ),
    ];
  }

  addForm.addEventListener('submit', async (event) => {
    event.preventDefault();
    const name = nameInput.value.trim();
    const role = newRole.value;
    const project = projects.find((p) => String(p.id) === newProject.value);
    const added = await change(
      `Add user ${name || '(no name)'}`,
      () => api.addUser(name, role, project ? [project.id] : []),
      (created) => {
        say(`Added ${name} (${role})${project ? `, a member of ${project.name}` : ''}.`, 'ok');
        nameInput.value = '';
        showLink(name, created.token, `${name} logs in with it.`);
      },
    );
    if (!added) nameInput.select();
  });

  root.replaceChildren(
    h(
      'div',
      { class: 'page users-page' },
      h('p', { class: 'crumbs' }, h('a', { href: '#/' }, 'Projects'), ' / '),
      h('h1', {}, 'Users'),
      h('h2', {}, 'Add a user'),
      addForm,
      h('p', { class: 'hint' }, 'A new user joins the chosen project with their role.'),
      message,
      linkBox,
      table,
    ),
  );
  load().then((problem) => {
    if (problem) say(`Users: ${problem}`, 'error');
    else if (!notice) say('');
  });
  nameInput.focus();
  return {};
}
