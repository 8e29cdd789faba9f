/**
 * The Train panel of a project's page (reviewers and admins): fine-tune a model on the project's
 * submitted and reviewed images, follow the run (epoch, loss curve, validation metrics), compare the
 * model it made with its base on the held-out labeled images, and choose the project's active model
 * (activate the new one, roll back, or pick any registered one).
 *
 * The server keeps the whole job, so a page opened (or reloaded) while a job runs finds it in the
 * project's job list and follows it again. Only where Roll back goes is the page's own: the model active
 * before its last Activate, and after a reload the active model's parent.
 */

import { ApiError, api, errorText } from './api.js';
import { formatTime, h, plural } from './dom.js';
import { lossPlot } from './lossplot.js';
import { showToast } from './toast.js';

const POLL_MS = 1000;
const ACTIVE = new Set(['queued', 'running']);
/** What validation measures (rowdetr.train.validate), in the order shown; `better`: which way is an improvement. */
const METRICS = [
  { key: 'tusimple_f1', label: 'F1 (TuSimple)', better: 'higher' },
  { key: 'crda', label: 'CRDA', better: 'higher' },
  { key: 'tusimple_rowdetr_f1', label: 'F1 (RowDetr)', better: 'higher' },
  { key: 'lpd_fraction', label: 'LPD (share of width)', better: 'lower' },
  { key: 'lpd_px', label: 'LPD (px)', better: 'lower' },
  { key: 'mpd', label: 'MPD', better: 'lower' },
];

const number = (value) => (Number.isFinite(value) ? value.toFixed(3) : '–');
const signed = (value) => `${value > 0 ? '+' : value < 0 ? '−' : '±'}${Math.abs(value).toFixed(3)}`;
const wait = (ms) => new Promise((resolve) => setTimeout(resolve, ms));
/** A number field's value, or null when it is empty or unreadable: the server's answer then names the field. */
const valueOf = (input) => (Number.isFinite(input.valueAsNumber) ? input.valueAsNumber : null);

function say(line, text, kind = 'info') {
  line.textContent = text;
  line.dataset.kind = kind;
}

function numberField(name, label, value, title) {
  const input = h('input', { type: 'number', name, step: 'any', value, title, 'aria-label': label });
  return { input, field: h('label', {}, `${label} `, input) };
}

/** Whether `after` is an improvement on `before` for `metric`: 'better', 'worse' or 'same'. */
function direction(metric, before, after) {
  if (Math.abs(after - before) < 5e-4) return 'same';
  return (after > before) === (metric.better === 'higher') ? 'better' : 'worse';
}

/** The project's Train panel: `{node, leave}`; `leave()` stops following a job. */
export function trainPanel({ pid }) {
  let left = false;
  let project = null;
  let models = [];
  let following = null; // the id of the job being polled
  let previous = null; // the model that was active before this panel last activated one

  const line = h('p', { class: 'result-line train-line', role: 'status', 'aria-live': 'polite' });
  const base = h('select', { name: 'base', 'aria-label': 'base model' });
  const minutes = numberField('max_minutes', 'Time budget (minutes)', 10, 'Training stops cleanly after this');
  const epochs = numberField('epochs', 'Epochs', 30, 'At most this many passes over the training images');
  const valFraction = numberField(
    'val_fraction',
    'Validation fraction',
    0.2,
    'Share of the labeled images held out to choose the best epoch by and to compare the models on',
  );
  const mixCount = numberField('mix_count', 'Synthetic images per epoch', 0, 'Against forgetting; 0: none');
  const mixPreset = h('select', { name: 'mix_preset', 'aria-label': 'synthetic preset' }); // the server's list
  const start = h('button', { type: 'submit', class: 'primary' }, 'Start training');
  const form = h(
    'form',
    { class: 'train-form' },
    h('label', {}, 'Base model ', base),
    minutes.field,
    epochs.field,
    valFraction.field,
    mixCount.field,
    h('label', {}, 'of preset ', mixPreset),
    start,
  );

  const progressText = h('p', { class: 'train-status' });
  const plot = lossPlot();
  const validation = h('table', { class: 'train-validation' });
  const cancel = h('button', { type: 'button', class: 'danger', onclick: () => cancelJob() }, 'Cancel training');
  const progress = h(
    'div',
    { class: 'train-progress', hidden: true },
    progressText,
    h('div', { class: 'train-live' }, plot.node, validation),
    cancel,
  );
  const result = h('div', { class: 'train-result card', hidden: true });
  const activeLine = h('p', { class: 'active-model' });
  const rollBack = h('button', { type: 'button', class: 'roll-back', onclick: () => rollBackModel() }, 'Roll back');
  const modelTable = h('table', { class: 'model-list' });
  const node = h(
    'section',
    { class: 'train-panel' },
    h('h2', {}, 'Train a model on the labeled images'),
    h(
      'p',
      { class: 'hint' },
      'Fine-tunes the base model on the submitted and reviewed images; ' +
        'the new model is kept, not used, until you activate it.',
    ),
    form,
    line,
    progress,
    result,
    h('h3', {}, 'Models'),
    h('div', { class: 'actions' }, activeLine, rollBack),
    modelTable,
  );

  form.addEventListener('submit', (event) => {
    event.preventDefault();
    startJob();
  });

  const activeVersion = () => (project ? project.model_version : null);
  const modelOf = (version) => models.find((model) => model.model_version === version) || null;

  /** Where Roll back goes: the model active before this panel's last activation, else the active one's parent. */
  function rollBackTarget() {
    const active = activeVersion();
    const activeModel = modelOf(active);
    const target = previous && previous !== active ? previous : activeModel && activeModel.parent_version;
    return target && modelOf(target) ? target : null;
  }

  async function refresh() {
    let options;
    [project, models, options] = await Promise.all([api.project(pid), api.models(), api.trainOptions()]);
    if (left) return;
    if (!mixPreset.options.length) {
      mixPreset.replaceChildren(...options.mix_presets.map((preset) => h('option', { value: preset }, preset)));
    }
    showModels();
  }

  function showModels() {
    const active = activeVersion();
    const chosen = base.value || active;
    base.replaceChildren(
      ...models.map((model) =>
        h(
          'option',
          { value: model.model_version, selected: model.model_version === chosen },
          `${model.model_version}${model.model_version === active ? ' (active)' : ''}`,
        ),
      ),
    );
    activeLine.textContent = `Active model: ${active || 'the server’s own'}`;
    const target = rollBackTarget();
    rollBack.disabled = !target;
    rollBack.textContent = target ? `Roll back to ${target}` : 'Roll back';
    modelTable.replaceChildren(
      h(
        'thead',
        {},
        h('tr', {}, ...['Model', 'From', 'Parent', 'Created', 'F1 held out', ''].map((t) => h('th', {}, t))),
      ),
      h(
        'tbody',
        {},
        // newest first: the one just trained is at the top
        ...[...models].reverse().map((model) => {
          const after = model.metrics && model.metrics.after;
          const isActive = model.model_version === active;
          return h(
            'tr',
            { dataset: { modelVersion: model.model_version, active: isActive ? 'true' : 'false' } },
            h('td', {}, model.model_version),
            h('td', {}, model.source),
            h('td', {}, model.parent_version || ''),
            h('td', {}, formatTime(model.created_at)),
            h('td', { class: 'num' }, after ? number(after.tusimple_f1) : '–'),
            h(
              'td',
              {},
              isActive
                ? h('span', { class: 'badge' }, 'active')
                : h(
                    'button',
                    { type: 'button', onclick: () => activate(model.model_version) },
                    `Use ${model.model_version}`,
                  ),
            ),
          );
        }),
      ),
    );
    if (result.dataset.modelVersion) showResultButtons();
  }

  /** Make `version` the project's model; the one active until now is where Roll back returns to. */
  async function activate(version, { rollingBack = false } = {}) {
    const before = activeVersion();
    try {
      project = await api.setModel(pid, version);
    } catch (error) {
      say(line, `Model not changed: ${errorText(error)}`, 'error');
      return;
    }
    previous = rollingBack ? null : before;
    say(line, `${rollingBack ? 'Rolled back: the' : 'The'} project now predicts with ${version}`, 'ok');
    showToast(`Active model: ${version}`);
    await refresh().catch((error) => say(line, errorText(error), 'error'));
  }

  function rollBackModel() {
    const target = rollBackTarget();
    if (target) activate(target, { rollingBack: true });
  }

  async function startJob() {
    const count = valueOf(mixCount.input);
    const params = {
      base_model_version: base.value || null,
      max_minutes: valueOf(minutes.input),
      epochs: valueOf(epochs.input),
      val_fraction: valueOf(valFraction.input),
      // No mix for 0 (or an empty field); any other count goes to the server, which says what is wrong with it.
      mix: count ? `${mixPreset.value}:${count}` : null,
    };
    say(line, 'Starting…');
    let job;
    try {
      job = await api.train(pid, params);
    } catch (error) {
      say(line, `Not started: ${errorText(error)}`, 'error');
      if (error instanceof ApiError && error.status === 409) resumeRunning();
      return;
    }
    say(line, '');
    result.hidden = true;
    follow(job, { focusCancel: true });
  }

  async function cancelJob() {
    if (following === null) return;
    try {
      showProgress(await api.cancelTraining(following));
    } catch (error) {
      say(line, `Not cancelled: ${errorText(error)}`, 'error');
    }
  }

  /** Poll `job` until it ends (or the page is left); then its result card, or why it has none. */
  async function follow(job, { focusCancel = false } = {}) {
    if (following === job.id) return;
    following = job.id;
    start.disabled = true;
    progress.hidden = false;
    showProgress(job);
    if (focusCancel) cancel.focus();
    while (ACTIVE.has(job.status) && !left && following === job.id) {
      await wait(POLL_MS);
      try {
        job = await api.trainJob(job.id);
      } catch (error) {
        // Out of reach (offline): the job trains on at the server, and a later poll finds it again.
        if (error instanceof ApiError && error.status === 0) continue;
        say(line, `Training job ${job.id}: ${errorText(error)}`, 'error');
        break;
      }
      if (!left) showProgress(job);
    }
    if (left || following !== job.id) return;
    following = null;
    start.disabled = false;
    const hadFocus = progress.contains(document.activeElement);
    cancel.hidden = true;
    if (job.status === 'done') {
      await refresh().catch(() => {});
      showResult(job);
      if (hadFocus) result.querySelector('button:not(:disabled)')?.focus();
    } else if (job.status === 'failed') {
      say(line, `Training job ${job.id} failed: ${job.error || 'no reason given'}`, 'error');
    } else if (job.status === 'cancelled') {
      say(line, `Training job ${job.id} cancelled`, 'warn');
    }
    if (hadFocus && !progress.contains(document.activeElement)) start.focus();
  }

  function showProgress(job) {
    const planned = job.params.epochs;
    const parts = [`Training job ${job.id}: ${job.status}`, `epoch ${job.epoch} / ${planned}`];
    if (Number.isFinite(job.loss)) parts.push(`loss ${job.loss.toPrecision(4)}`);
    parts.push(`budget ${job.params.max_minutes} min`, `${plural(job.snapshot.images.length, 'labeled image')}`);
    progressText.textContent = parts.join(', ');
    progressText.dataset.status = job.status;
    cancel.hidden = !ACTIVE.has(job.status);
    plot.draw(job.history, planned);
    const latest = [...job.history].reverse().find((entry) => entry.val);
    validation.replaceChildren(
      h('caption', {}, latest ? `Validation after epoch ${latest.epoch}` : 'Validation: after the first epoch'),
      ...(latest
        ? METRICS.filter((metric) => metric.key in latest.val).map((metric) =>
            h(
              'tr',
              { dataset: { metric: metric.key } },
              h('th', {}, metric.label),
              h('td', { class: 'num' }, number(latest.val[metric.key])),
            ),
          )
        : []),
    );
  }

  /** The card of a finished job: its model against its base on the held-out images, and the model buttons. */
  function showResult(job) {
    const made = modelOf(job.model_version);
    const metrics = (made && made.metrics) || {};
    const before = metrics.before || {};
    const after = metrics.after || {};
    const heldOut = metrics.held_out_images || [];
    const baseVersion = job.params.base_model_version;
    const baseName = `${baseVersion}${baseVersion === activeVersion() ? ' (active)' : ''}`;
    result.dataset.modelVersion = job.model_version;
    result.replaceChildren(
      h('h3', {}, `New model ${job.model_version}`),
      h(
        'p',
        { class: 'hint' },
        `Trained by job ${job.id} from ${baseVersion} in ${plural(job.epoch, 'epoch')}; both measured on the ` +
          `${plural(heldOut.length, 'held-out labeled image')}${heldOut.length ? ` (${heldOut.join(', ')})` : ''}.`,
      ),
      h(
        'table',
        { class: 'train-compare' },
        h(
          'thead',
          {},
          h('tr', {}, h('th', {}, 'Metric'), h('th', {}, baseName), h('th', {}, 'new'), h('th', {}, 'change')),
        ),
        h(
          'tbody',
          {},
          ...METRICS.filter((metric) => metric.key in before && metric.key in after).map((metric) => {
            const [was, now] = [before[metric.key], after[metric.key]];
            return h(
              'tr',
              { dataset: { metric: metric.key } },
              h('th', {}, metric.label),
              h('td', { class: 'num before' }, number(was)),
              h('td', { class: 'num after' }, number(now)),
              h('td', { class: 'num change', dataset: { direction: direction(metric, was, now) } }, signed(now - was)),
            );
          }),
        ),
      ),
      h('div', { class: 'actions' }),
    );
    result.hidden = false;
    showResultButtons();
  }

  function showResultButtons() {
    const version = result.dataset.modelVersion;
    const isActive = version === activeVersion();
    const target = rollBackTarget();
    result
      .querySelector('.actions')
      .replaceChildren(
        h(
          'button',
          { type: 'button', class: 'primary activate', disabled: isActive, onclick: () => activate(version) },
          isActive ? 'Active' : `Activate ${version}`,
        ),
        h(
          'button',
          {
            type: 'button',
            class: 'roll-back',
            disabled: !target,
            onclick: rollBackModel,
          },
          target ? `Roll back to ${target}` : 'Roll back',
        ),
      );
  }

  /** Follow the project's queued or running job, if any (after a 409, or when the page opens). */
  async function resumeRunning() {
    const jobs = await api.trainJobs(pid);
    const running = jobs.find((job) => ACTIVE.has(job.status));
    if (running && !left) follow(running);
    return { jobs, running };
  }

  refresh()
    .then(() => resumeRunning())
    .then(({ jobs, running }) => {
      // No run now: the last finished one's card, so the page reopened after a run still offers its model.
      const last = jobs[0];
      if (!running && last && last.status === 'done' && !left) showResult(last);
    })
    .catch((error) => say(line, `Training: ${errorText(error)}`, 'error'));

  const leave = () => {
    left = true;
  };
  return { node, leave };
}
