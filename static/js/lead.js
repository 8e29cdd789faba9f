/**
 * The project lead's tools, for reviewers and admins: a new project, images added from files, folders
 * or a drop onto the page, export and import of the annotations, and which images a pre-label job visits.
 *
 * An upload stores all of its files or none (one bad file refuses the request), so images go in small
 * batches, and a batch the server refuses for one file is sent again without it: every good file is
 * stored and every refused one is listed with the server's reason.
 */

import { ApiError, api, errorText } from './api.js';
import { fill, h, plural } from './dom.js';

/** Files per upload request: small enough that the progress moves and a refused batch costs little to resend. */
const BATCH_FILES = 20;
/** Room in an upload's body for each file's multipart headers (its name and type). */
const PART_OVERHEAD = 1024;
/** What the server decodes; the name or type tells a file that cannot be one before it is sent. */
const IMAGE_NAME = /\.(png|jpe?g|bmp|tiff?|webp)$/i;
const SHOWN_REFUSALS = 20;

const FORMAT_LABELS = {
  rowdetr: 'RowDetr (zip of JSON)',
  labelme: 'LabelMe (zip of JSON)',
  cvat: 'CVAT for images 1.1 (XML)',
  'label-studio': 'Label Studio (JSON tasks)',
};

/** Which images a pre-label job visits, as the job's parameters; the first is the queue's default. */
export const PRELABEL_SCOPES = [
  {
    value: 'unlabeled',
    option: 'unlabeled',
    button: 'Pre-label unlabeled',
    title: 'Run the model on the images nobody and no model has annotated yet',
    params: { only_unlabeled: true, overwrite_human: false },
  },
  {
    value: 'model',
    option: 'unlabeled and pre-labeled',
    button: 'Pre-label unlabeled and pre-labeled',
    title: "Also replace the pre-labels of images that hold the model's rows only; people's work is left alone",
    params: { only_unlabeled: false, overwrite_human: false },
  },
  {
    value: 'all',
    option: "all (people's rows kept)",
    button: 'Pre-label all',
    title: 'Every image gets new model rows; every row a person drew or changed stays as it is',
    params: { only_unlabeled: false, overwrite_human: true },
  },
];

const megabytes = (bytes) => `${(bytes / 2 ** 20).toFixed(bytes < 10 * 2 ** 20 ? 1 : 0)} MB`;

/** A line saying what an action did; not the page's `.message`, which says what the page itself is doing. */
function statusLine(className) {
  return h('p', { class: `result-line ${className}`, role: 'status', 'aria-live': 'polite' });
}

function say(line, text, kind = 'info') {
  line.textContent = text;
  line.dataset.kind = kind;
}

/** The form on the projects page: a project by name and description; `onCreated(project)` opens it. */
export function newProjectForm({ onCreated }) {
  const name = h('input', { name: 'name', autocomplete: 'off', 'aria-label': 'project name' });
  const description = h('input', { name: 'description', autocomplete: 'off', 'aria-label': 'project description' });
  const result = statusLine('new-project-result');
  const form = h(
    'form',
    { class: 'new-project card' },
    h('h2', {}, 'New project'),
    h('label', {}, 'Name', name),
    h('label', {}, 'Description', description),
    h('button', { type: 'submit', class: 'primary' }, 'Create project'),
    result,
  );
  // No required/maxlength in the form: the server is the one judge of a name, and its answer says why.
  form.addEventListener('submit', async (event) => {
    event.preventDefault();
    say(result, 'Creating…');
    try {
      onCreated(await api.createProject({ name: name.value.trim(), description: description.value.trim() }));
    } catch (error) {
      say(result, `Not created: ${errorText(error)}`, 'error');
      name.focus();
    }
  });
  return form;
}

/** The select beside the pre-label button; `scope()` is the chosen entry of PRELABEL_SCOPES. */
export function prelabelScopeSelect(onChange) {
  const select = h(
    'select',
    { class: 'prelabel-scope', 'aria-label': 'images to pre-label', onchange: () => onChange(scope()) },
    ...PRELABEL_SCOPES.map((s) => h('option', { value: s.value }, s.option)),
  );
  const scope = () => PRELABEL_SCOPES.find((s) => s.value === select.value);
  return { select, scope };
}

/**
 * The upload, export and import tools of one project's queue page. `onChanged()` reloads the queue
 * after images or rows came in. `leave()` stops taking drops on the page.
 */
export function projectTools({ pid, onChanged }) {
  const node = h('section', { class: 'lead-tools' }, h('p', { class: 'hint' }, 'Loading upload limits…'));
  let left = false;
  let stopDrops = () => {};
  api
    .transferRules()
    .then((rules) => {
      if (left) return;
      const upload = uploadTools({ pid, rules, onChanged });
      stopDrops = upload.leave;
      node.replaceChildren(upload.node, exportTools(pid, rules.formats), importTools({ pid, rules, onChanged }));
    })
    .catch((error) =>
      node.replaceChildren(h('p', { class: 'result-line', dataset: { kind: 'error' } }, `Upload: ${errorText(error)}`)),
    );
  const leave = () => {
    left = true;
    stopDrops();
  };
  return { node, leave };
}

// ------------------------------------------------------------------------------------------------
// Upload

function uploadTools({ pid, rules, onChanged }) {
  let uploading = Promise.resolve(); // uploads run one after another, a drop during one waits its turn
  const files = h('input', { type: 'file', multiple: true, accept: 'image/*', class: 'upload-files' });
  const folder = h('input', { type: 'file', webkitdirectory: true, class: 'upload-folder' });
  const bar = h('progress', { max: 1, value: 0 });
  const progressText = h('span', {});
  const progress = h('div', { class: 'upload-progress', hidden: true }, bar, progressText);
  const result = statusLine('upload-result');
  const refusals = h('ul', { class: 'upload-refused' });
  const node = h(
    'div',
    { class: 'upload' },
    h('h2', {}, 'Add images'),
    h(
      'div',
      { class: 'actions' },
      h('label', {}, 'Images ', files),
      h('label', {}, 'A folder ', folder),
      h('span', { class: 'hint' }, 'or drop image files and folders anywhere on this page'),
    ),
    progress,
    result,
    refusals,
  );

  function start(chosen) {
    const run = () => uploadAll(chosen);
    uploading = uploading.then(run, run); // one that failed does not stop the ones after it
    return uploading;
  }
  for (const input of [files, folder]) {
    input.addEventListener('change', () => {
      const chosen = [...input.files].sort(byPath);
      input.value = ''; // choosing the same files again is a new upload
      if (chosen.length) start(chosen);
    });
  }
  const detachDrop = takeDrops(document, start, (reason) => say(result, `Upload: ${reason}`, 'error'));

  /** Check, batch and send `chosen`; the result line and the list say what happened to each file. */
  async function uploadAll(chosen) {
    const refused = [];
    const sendable = [];
    for (const file of chosen) {
      const problem = localProblem(file, rules);
      if (problem) refused.push({ file, reason: problem });
      else sendable.push(file);
    }
    const before = await api.project(pid).then((p) => p.image_count, () => null);
    const totalBytes = sendable.reduce((sum, file) => sum + file.size, 0);
    let sentFiles = 0;
    let sentBytes = 0;
    let accepted = 0;
    let stopped = null; // why the upload stopped before its end, and how many files it did not send
    let unsent = 0;
    const show = (batchBytes = 0) => {
      bar.max = Math.max(totalBytes, 1);
      bar.value = sentBytes + batchBytes;
      progressText.textContent =
        `Uploading: ${sentFiles} of ${plural(sendable.length, 'image')} done ` +
        `(${megabytes(sentBytes + batchBytes)} of ${megabytes(totalBytes)})`;
    };
    progress.hidden = sendable.length === 0;
    refusals.replaceChildren();
    say(result, '');
    show();
    for (const batch of batches(sendable, rules)) {
      const outcome = await sendBatch(pid, batch, (fraction) => show(fraction * bytesOf(batch)));
      refused.push(...outcome.refused);
      if (outcome.stopped) {
        stopped = outcome.stopped;
        unsent = sendable.length - sentFiles - outcome.refused.length;
        break;
      }
      accepted += outcome.stored;
      sentFiles += batch.length;
      sentBytes += bytesOf(batch);
      show();
    }
    progress.hidden = true;
    const after = await api.project(pid).then((p) => p.image_count, () => null);
    const added = before === null || after === null ? accepted : Math.min(after - before, accepted);
    const parts = [`${plural(added, 'image')} added`];
    if (accepted > added) parts.push(`${accepted - added} already in the project`);
    if (refused.length) parts.push(`${refused.length} refused`);
    if (stopped) parts.push(`stopped: ${stopped}; ${unsent} not sent`);
    say(result, `Upload: ${parts.join(', ')}`, stopped ? 'error' : refused.length ? 'warn' : 'ok');
    const order = new Map(chosen.map((file, index) => [file, index]));
    refused.sort((a, b) => order.get(a.file) - order.get(b.file)); // as the files were chosen
    fill(
      refusals,
      refused.slice(0, SHOWN_REFUSALS).map(({ file, reason }) => h('li', {}, `${file.name}: ${reason}`)),
      refused.length > SHOWN_REFUSALS ? h('li', {}, `and ${refused.length - SHOWN_REFUSALS} more`) : null,
    );
    if (accepted) onChanged();
  }

  return { node, leave: detachDrop };
}

/** Why the server would refuse `file` whatever its content, or null: not an image by name and type, or too large. */
function localProblem(file, rules) {
  const typed = file.type ? file.type.startsWith('image/') : IMAGE_NAME.test(file.name);
  if (!typed) return `not an image (${file.type || 'no image file ending'}); PNG, JPEG, BMP, TIFF or WebP expected`;
  if (file.size > rules.max_image_bytes)
    return `${megabytes(file.size)}, larger than the limit of ${megabytes(rules.max_image_bytes)} per image`;
  return null;
}

const bytesOf = (files) => files.reduce((sum, file) => sum + file.size, 0);
const pathOf = (file) => file.webkitRelativePath || file.name;
const byPath = (a, b) => pathOf(a).localeCompare(pathOf(b));

/** The files in requests within the server's limits: files per upload, and bytes per request body. */
function* batches(files, rules) {
  const maxFiles = Math.min(BATCH_FILES, rules.max_files_per_upload);
  let batch = [];
  let bytes = 0;
  for (const file of files) {
    const size = file.size + PART_OVERHEAD;
    if (batch.length && (batch.length >= maxFiles || bytes + size > rules.max_upload_bytes)) {
      yield batch;
      batch = [];
      bytes = 0;
    }
    batch.push(file);
    bytes += size;
  }
  if (batch.length) yield batch;
}

/**
 * Send one batch; a 4xx naming one of its files (`files[2] (a.png): reason`) refuses that file and the
 * rest goes again. Any other failure stops the upload: `{stored, refused, stopped}`.
 */
async function sendBatch(pid, batch, onFraction) {
  const refused = [];
  let pending = batch;
  while (pending.length) {
    try {
      const stored = await api.uploadImages(pid, pending, (loaded, total) => onFraction(total ? loaded / total : 0));
      return { stored: stored.length, refused, stopped: null };
    } catch (error) {
      const index = refusedIndex(error, pending.length);
      if (index === null) return { stored: 0, refused, stopped: errorText(error) };
      const file = pending[index];
      refused.push({ file, reason: refusalReason(error.message, index, file.name) });
      pending = pending.filter((_, i) => i !== index);
    }
  }
  return { stored: 0, refused, stopped: null };
}

function refusedIndex(error, count) {
  if (!(error instanceof ApiError) || error.status < 400 || error.status >= 500) return null;
  const match = /^files\[(\d+)\]/.exec(error.message);
  const index = match ? Number(match[1]) : null;
  return index !== null && index < count ? index : null;
}

/** The server's reason without its "files[2] (a.png): " prefix, which the list says otherwise. */
function refusalReason(detail, index, name) {
  for (const prefix of [`files[${index}] (${name}): `, `files[${index}]: `])
    if (detail.startsWith(prefix)) return detail.slice(prefix.length);
  return detail;
}

/**
 * Take files and folders dropped anywhere on `target` (a drop that is not taken would open the file
 * in the tab, leaving the page). Folders are walked through their entries; returns the detach function.
 * `onUnreadable(reason)` when the browser would not read a dropped folder.
 */
function takeDrops(target, onFiles, onUnreadable) {
  const carriesFiles = (event) => event.dataTransfer && [...event.dataTransfer.types].includes('Files');
  const over = (event) => {
    if (!carriesFiles(event)) return;
    event.preventDefault();
    event.dataTransfer.dropEffect = 'copy';
    document.body.dataset.dropping = '';
  };
  const leave = (event) => {
    if (!event.relatedTarget) delete document.body.dataset.dropping;
  };
  const drop = (event) => {
    if (!carriesFiles(event)) return;
    event.preventDefault();
    delete document.body.dataset.dropping;
    // The items are readable only during the event: take their entries (or files) now, read them after.
    const dropped = [...event.dataTransfer.items]
      .filter((item) => item.kind === 'file')
      .map((item) => (item.webkitGetAsEntry && item.webkitGetAsEntry()) || item.getAsFile())
      .filter(Boolean);
    Promise.all(dropped.map(filesOf)).then(
      (found) => {
        const files = found
          .flat()
          .sort((a, b) => a.path.localeCompare(b.path))
          .map((item) => item.file);
        if (files.length) onFiles(files);
      },
      (error) => onUnreadable(`could not read the dropped files (${error.message || error.name})`),
    );
  };
  target.addEventListener('dragover', over);
  target.addEventListener('dragleave', leave);
  target.addEventListener('drop', drop);
  return () => {
    target.removeEventListener('dragover', over);
    target.removeEventListener('dragleave', leave);
    target.removeEventListener('drop', drop);
    delete document.body.dataset.dropping;
  };
}

/** Every file in a dropped File or FileSystemEntry (a folder's, recursively): [{file, path}]. */
async function filesOf(entry) {
  if (entry instanceof File) return [{ file: entry, path: entry.name }];
  if (entry.isFile) return [{ file: await new Promise((done, fail) => entry.file(done, fail)), path: entry.fullPath }];
  if (!entry.isDirectory) return [];
  const reader = entry.createReader();
  const children = [];
  // readEntries answers in chunks (about 100 at a time in Chromium) until it answers an empty one.
  for (;;) {
    const chunk = await new Promise((done, fail) => reader.readEntries(done, fail));
    if (!chunk.length) break;
    children.push(...chunk);
  }
  return (await Promise.all(children.map(filesOf))).flat();
}

// ------------------------------------------------------------------------------------------------
// Export and import

function formatSelect(formats, label) {
  return h(
    'select',
    { 'aria-label': label },
    ...formats.map((format) => h('option', { value: format }, FORMAT_LABELS[format] || format)),
  );
}

/** A format and a link to the export: the browser downloads it with its session cookie. */
function exportTools(pid, formats) {
  const format = formatSelect(formats, 'export format');
  const link = h('a', { class: 'button', download: '', href: api.exportUrl(pid, format.value) }, 'Download');
  format.addEventListener('change', () => link.setAttribute('href', api.exportUrl(pid, format.value)));
  return h('div', { class: 'export' }, h('h2', {}, 'Export'), h('div', { class: 'actions' }, format, link));
}

/** An exported file back into the project: each image it names gets its rows as a new revision. */
function importTools({ pid, rules, onChanged }) {
  const format = formatSelect(rules.formats, 'import format');
  const file = h('input', { type: 'file', accept: '.zip,.xml', class: 'import-file', 'aria-label': 'file to import' });
  const result = statusLine('import-result');
  async function run() {
    const [chosen] = file.files;
    if (!chosen) {
      say(result, 'Import: choose a file first', 'error');
      return;
    }
    if (chosen.size > rules.max_import_bytes) {
      const sizes = `${megabytes(chosen.size)}, the import limit is ${megabytes(rules.max_import_bytes)}`;
      say(result, `Not imported: ${chosen.name} is ${sizes}`, 'error');
      return;
    }
    say(result, `Importing ${chosen.name}…`);
    try {
      const imported = await api.importAnnotations(pid, chosen, format.value);
      const what = `${plural(imported.rows, 'row')} on ${plural(imported.images, 'image')}`;
      say(result, `Imported ${chosen.name}: ${what}`, 'ok');
      file.value = '';
      onChanged();
    } catch (error) {
      say(result, `Not imported: ${errorText(error)}`, 'error');
    }
  }
  return h(
    'div',
    { class: 'import' },
    h('h2', {}, 'Import'),
    h('div', { class: 'actions' }, format, file, h('button', { type: 'button', onclick: run }, 'Import')),
    result,
  );
}
