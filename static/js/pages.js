/**
 * The pages around the editor: log in, the project list (images per status), and a project's image
 * queue (status filter, "next image", review queue, pre-label job with progress). What a reviewer adds
 * there (a new project, uploads, export and import) is in lead.js; training a model, in train.js.
 */

import { ApiError, api, errorText } from './api.js';
import { draftImageIds } from './drafts.js';
import { h, plural, statusLine } from './dom.js';
import { bindKeys } from './keys.js';
import { modelChanges } from './changes.js';
import { PRELABEL_SCOPES, newProjectForm, prelabelScopeSelect, projectTools } from './lead.js';
import { queueOrderSelect } from './queue_order.js';
import { trainPanel } from './train.js';

export const STATUSES = ['unlabeled', 'prelabeled', 'in_progress', 'submitted', 'reviewed', 'rejected'];
const PAGE_SIZE = 50;
const REVIEWER = new Set(['reviewer', 'admin']);
const statusLabel = (status) => status.replace('_', ' ');

/** What a finished pre-label job did, in one line. */
function jobResult(job) {
  const head = `Pre-label job ${job.id} ${job.status}`;
  if (job.status === 'done' && job.total === 0) {
    const { only_unlabeled: onlyUnlabeled, overwrite_human: overwriteHuman } = job.params;
    const why = overwriteHuman
      ? 'the project has no images'
      : onlyUnlabeled
        ? 'every image is labeled'
        : "every image holds people's rows";
    return `${head}: nothing to pre-label: ${why}`;
  }
  const labeled = job.done - job.skipped - job.errors;
  const parts = [`pre-labeled ${plural(labeled, 'image')}${job.status === 'done' ? '' : ` of ${job.total}`}`];
  if (job.skipped) parts.push(`${job.skipped} skipped (people saved them meanwhile)`);
  if (job.errors) parts.push(`${plural(job.errors, 'image')} failed`);
  const last = job.error_messages.slice(-1)[0];
  if (last && (job.errors || job.status === 'failed')) parts.push(`last error: ${last}`);
  return `${head}: ${parts.join(', ')}`;
}

/** The login form: a token (from the admin), kept by the server in an HTTP-only cookie. */
export function renderLogin(root, { onLogin, notice, token = null }) {
  const input = h('input', {
    type: 'password',
    name: 'token',
    autocomplete: 'current-password',
    required: true,
    placeholder: 'paste your token',
    'aria-label': 'token',
  });
  if (token) input.value = token;
  const message = h('p', { class: 'message', role: 'status', 'aria-live': 'polite' }, notice || '');
  const form = h(
    'form',
    { class: 'login card' },
    h('h1', {}, 'RowDetr labeling'),
    h('label', {}, 'Token', input),
    h('button', { type: 'submit', class: 'primary' }, 'Log in'),
    message,
    h(
      'p',
      { class: 'hint' },
      'Ask an admin for a token (rowdetr users add NAME). The first start prints a login link for the admin.',
    ),
  );
  form.addEventListener('submit', async (event) => {
    event.preventDefault();
    message.textContent = 'Checking…';
    message.dataset.kind = 'info';
    try {
      const user = await api.login(input.value.trim());
      onLogin(user);
    } catch (error) {
      message.textContent = `Not logged in: ${errorText(error)}`;
      message.dataset.kind = 'error';
      input.select();
    }
  });
  root.replaceChildren(form);
  (token ? form.querySelector('button') : input).focus();
  return {};
}

/** Every project with its image counts per status. */
export function renderProjects(root, { notice, user, navigate }) {
  const reviewer = REVIEWER.has(user.role);
  const { message } = statusLine(notice, 'Loading projects…');
  const table = h('table', { class: 'projects' });
  const create = reviewer ? newProjectForm({ onCreated: (project) => navigate(`#/p/${project.id}`) }) : null;
  root.replaceChildren(h('div', { class: 'page' }, h('h1', {}, 'Projects'), message, table, create));
  api
    .projects()
    .then((projects) => {
      if (!notice)
        message.textContent = projects.length
          ? ''
          : reviewer
            ? 'No projects yet: create one below.'
            : 'No projects yet: an admin or reviewer creates them.';
      table.replaceChildren(
        h(
          'thead',
          {},
          h(
            'tr',
            {},
            h('th', {}, 'Project'),
            h('th', {}, 'Images'),
            ...STATUSES.map((s) => h('th', {}, statusLabel(s))),
          ),
        ),
        h(
          'tbody',
          {},
          ...projects.map((project) =>
            h(
              'tr',
              { dataset: { projectId: project.id } },
              h(
                'td',
                {},
                h('a', { href: `#/p/${project.id}` }, project.name),
                project.description ? h('div', { class: 'hint' }, project.description) : null,
              ),
              h('td', { class: 'num' }, project.image_count),
              ...STATUSES.map((s) =>
                h(
                  'td',
                  { class: 'num', dataset: { status: s } },
                  project.counts[s] ? h('a', { href: `#/p/${project.id}?status=${s}` }, project.counts[s]) : '0',
                ),
              ),
            ),
          ),
        ),
      );
    })
    .catch((error) => {
      message.textContent = `Could not list projects: ${errorText(error)}`;
      message.dataset.kind = 'error';
    });
  return {};
}

/** One project's images, filtered by status, with the ways into the editor. */
export function renderQueue(root, { pid, params, user, navigate, notice }) {
  const status = params.get('status') || '';
  const offset = Number(params.get('offset') || 0);
  const reviewer = REVIEWER.has(user.role);
  let active = true; // false once the page is left: a job's progress stops being followed
  const { message, say } = statusLine(notice);
  const title = h('h1', {}, `Project ${pid}`);
  const counts = h('p', { class: 'counts' });
  const filter = h(
    'select',
    {
      'aria-label': 'status filter',
      onchange: () => navigate(`#/p/${pid}${filter.value ? `?status=${filter.value}` : ''}`),
    },
    h('option', { value: '' }, 'all statuses'),
    ...STATUSES.map((s) => h('option', { value: s, selected: s === status }, statusLabel(s))),
  );
  const orderSelect = queueOrderSelect(pid);
  const table = h('table', { class: 'queue' });
  const pager = h('div', { class: 'pager' });
  const progress = h('div', { class: 'job', hidden: true }, h('progress', { max: 1, value: 0 }), h('span', {}));
  // The job's threshold becomes the project's: the editor shows its pre-labels from it (the job stores them all).
  const jobThreshold = h('input', {
    type: 'number',
    min: 0.05,
    max: 1,
    step: 0.05,
    class: 'prelabel-threshold',
    'aria-label': 'pre-label threshold',
    title: 'The job stores every row scoring 0.05 or more; the editor shows those from this threshold on',
  });
  // Its own line, not the message: what the page says meanwhile (a failed click, a poll) must not hide it.
  const offline = h(
    'p',
    { class: 'offline-notice', role: 'alert', hidden: navigator.onLine },
    'You are offline: nothing reaches the server until the connection is back; the queue reloads then.',
  );

  async function open(statuses, mode) {
    say('Finding the next image…');
    try {
      const image = await api.next(pid, statuses, null, mode === 'label' ? orderSelect.value : null);
      navigate(`#/i/${image.id}${mode === 'review' ? '?mode=review' : ''}`);
    } catch (error) {
      say(errorText(error), error.status === 404 ? 'info' : 'error');
    }
  }
  const nextImage = () => open([], 'label');
  const reviewNext = () => open(['submitted'], 'review');

  /** A job's progress bar while it runs; once it ends, a line of what it did, which stays until the next action. */
  async function followJob(job) {
    progress.hidden = false;
    delete progress.dataset.kind;
    const [bar, text] = progress.children;
    while (true) {
      bar.max = Math.max(job.total, 1);
      bar.value = job.done;
      text.textContent =
        `Pre-label job ${job.id}: ${job.status}, ${job.done}/${job.total} images` +
        `${job.skipped ? ` · ${job.skipped} skipped (people saved them meanwhile)` : ''}` +
        `${job.errors ? `, ${job.errors} failed (${job.error_messages.slice(-1)[0] || ''})` : ''}`;
      if (!['queued', 'running'].includes(job.status) || !active) break;
      await new Promise((resolve) => setTimeout(resolve, 1000));
      try {
        job = await api.job(job.id);
      } catch (error) {
        // Out of reach (offline): the job runs on at the server, and a later poll finds it again.
        if (error instanceof ApiError && error.status === 0) continue;
        text.textContent = `Pre-label job ${job.id}: ${errorText(error)}`;
        return;
      }
    }
    if (!active) return;
    text.textContent = jobResult(job);
    progress.dataset.kind = job.status === 'failed' || job.errors ? 'error' : job.status === 'done' ? 'ok' : 'warn';
    loadProject(); // the statuses changed
    loadImages();
  }

  async function prelabel() {
    try {
      // An empty or unreadable field goes as null: the server's answer names the field and the reason.
      const threshold = Number.isFinite(jobThreshold.valueAsNumber) ? jobThreshold.valueAsNumber : null;
      await followJob(await api.prelabel(pid, { ...prelabelScope.scope().params, threshold }));
    } catch (error) {
      if (error instanceof ApiError && error.status === 409 && error.body && error.body.job)
        await followJob(error.body.job);
      else say(`Pre-label: ${errorText(error)}`, 'error');
    }
  }

  // Which images the job visits; the button says it, so "Pre-label unlabeled" is the default's name.
  const prelabelButton = h(
    'button',
    { type: 'button', onclick: prelabel, title: PRELABEL_SCOPES[0].title },
    PRELABEL_SCOPES[0].button,
  );
  const prelabelScope = prelabelScopeSelect((scope) => {
    prelabelButton.textContent = scope.button;
    prelabelButton.title = scope.title;
  });
  const tools = reviewer ? projectTools({ pid, onChanged: reloadQueue }) : null;
  const changes = reviewer ? modelChanges(pid) : null;
  const training = reviewer ? trainPanel({ pid }) : null;

  root.replaceChildren(
    h(
      'div',
      { class: 'page' },
      h('p', { class: 'crumbs' }, h('a', { href: '#/' }, 'Projects'), ' / '),
      title,
      counts,
      h(
        'div',
        { class: 'actions' },
        h(
          'button',
          { type: 'button', class: 'primary', onclick: nextImage, title: 'The next image nobody else holds (N)' },
          'Next image',
        ),
        h('label', { class: 'queue-order-field' }, 'order ', orderSelect),
        reviewer
          ? h('button', { type: 'button', onclick: reviewNext, title: 'The next submitted image (R)' }, 'Review queue')
          : null,
        reviewer ? prelabelButton : null,
        reviewer ? h('label', { class: 'prelabel-scope-field' }, 'images ', prelabelScope.select) : null,
        reviewer ? h('label', { class: 'prelabel-threshold-field' }, 'threshold ', jobThreshold) : null,
        h('label', {}, 'Show ', filter),
      ),
      progress,
      offline,
      message,
      table,
      pager,
      tools && tools.node,
      changes && changes.node,
      training && training.node,
    ),
  );

  function loadProject() {
    if (changes) changes.load();
    api
      .project(pid)
      .then((project) => {
        title.textContent = project.name;
        if (document.activeElement !== jobThreshold) jobThreshold.value = project.threshold.toFixed(2);
        counts.replaceChildren(
          ...STATUSES.map((s) =>
            h(
              'a',
              { class: 'count', href: `#/p/${pid}?status=${s}`, dataset: { status: s } },
              `${statusLabel(s)} `,
              h('strong', {}, project.counts[s] || 0),
            ),
          ),
        );
      })
      .catch((error) => say(errorText(error), 'error'));
  }

  loadProject();
  // A pre-label job started elsewhere (another page, a pipeline) shows its progress here too.
  api
    .jobs(pid)
    .then((jobs) => {
      const running = jobs.find((job) => ['queued', 'running'].includes(job.status));
      if (running && active) followJob(running);
    })
    .catch(() => {}); // the queue works without it
  /** The page of images the filter and offset ask for (again after a job, or when back online). */
  function loadImages() {
    api
      .images(pid, { status, limit: PAGE_SIZE, offset })
      .then((page) => {
        const drafts = draftImageIds(user.name);
        table.replaceChildren(
          h(
            'thead',
            {},
            h('tr', {}, ...['#', 'File', 'Status', 'Version', 'Size', 'Held by', ''].map((t) => h('th', {}, t))),
          ),
          h(
            'tbody',
            {},
            ...page.items.map((image) =>
              h(
                'tr',
                { dataset: { imageId: image.id, status: image.status } },
                h('td', { class: 'num' }, image.id),
                h(
                  'td',
                  {},
                  h(
                    'a',
                    { href: `#/i/${image.id}${image.status === 'submitted' && reviewer ? '?mode=review' : ''}` },
                    image.filename,
                  ),
                ),
                h(
                  'td',
                  {},
                  h('span', { class: 'badge', dataset: { status: image.status } }, statusLabel(image.status)),
                ),
                h('td', { class: 'num' }, image.version),
                h('td', { class: 'num' }, `${image.width}×${image.height}`),
                h('td', {}, image.held_by ? (image.held_by === user.name ? 'you' : image.held_by) : ''),
                h(
                  'td',
                  {},
                  drafts.has(image.id)
                    ? h(
                        'span',
                        { class: 'badge draft', title: 'edits kept in this browser, not yet saved' },
                        'unsaved draft',
                      )
                    : '',
                ),
              ),
            ),
          ),
        );
        if (!page.items.length)
          say(
            status
              ? `No ${statusLabel(status)} images.`
              : reviewer
                ? 'No images yet: add them below.'
                : 'No images yet: a reviewer adds them.',
          );
        const link = (to, text) =>
          h('a', { href: `#/p/${pid}?${new URLSearchParams({ ...(status ? { status } : {}), offset: to })}` }, text);
        pager.replaceChildren(
          offset > 0 ? link(Math.max(offset - PAGE_SIZE, 0), '← previous') : '',
          h('span', {}, page.total ? ` ${offset + 1}–${offset + page.items.length} of ${page.total} ` : ''),
          offset + PAGE_SIZE < page.total ? link(offset + PAGE_SIZE, 'next →') : '',
        );
      })
      .catch((error) => say(`Could not list images: ${errorText(error)}`, 'error'));
  }

  loadImages();

  /** After images or rows came in (an upload, an import): the counts, the page of images, no stale message. */
  function reloadQueue() {
    say('');
    loadProject();
    loadImages();
  }

  const unbind = bindKeys(
    [
      {
        group: 'Queue',
        keys: ['N'],
        help: 'Next image',
        run: () => {
          nextImage();
        },
      },
      ...(reviewer
        ? [
            {
              group: 'Queue',
              keys: ['R'],
              help: 'Review queue',
              run: () => {
                reviewNext();
              },
            },
          ]
        : []),
    ],
    {},
  );
  const onOffline = () => {
    offline.hidden = false;
  };
  const onOnline = () => {
    offline.hidden = true;
    loadProject();
    loadImages();
  };
  window.addEventListener('offline', onOffline);
  window.addEventListener('online', onOnline);
  const leave = async () => {
    active = false;
    unbind();
    if (tools) tools.leave();
    if (training) training.leave();
    window.removeEventListener('offline', onOffline);
    window.removeEventListener('online', onOnline);
    return null;
  };
  return { leave, destroy: leave };
}
