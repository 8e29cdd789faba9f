/**
 * The HTTP API client: one function per endpoint the UI uses. The browser is authenticated by the
 * HTTP-only cookie POST /api/login sets, so no token is ever kept in JavaScript. Every failure is an
 * ApiError carrying the server's "detail" (its messages name the field and the reason) and the whole
 * body (a 409 brings the other version along).
 */

export class ApiError extends Error {
  /** @param {number} status HTTP status, 0 when the server could not be reached */
  constructor(status, detail, body = null) {
    super(detail);
    this.name = 'ApiError';
    this.status = status;
    this.body = body;
  }
}

async function request(method, path, body) {
  const init = { method, credentials: 'same-origin', headers: { Accept: 'application/json' } };
  if (body !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (error) {
    throw new ApiError(0, `the server did not answer (${error.message})`);
  }
  if (response.status === 204) return null;
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = null;
  }
  if (!response.ok) {
    const detail = data && typeof data.detail === 'string' ? data.detail : `${response.status} ${response.statusText}`;
    throw new ApiError(response.status, detail, data);
  }
  return data;
}

/**
 * POST a form (files) with XMLHttpRequest, whose upload events tell how many bytes have gone, which
 * fetch cannot. `onProgress(sentBytes, totalBytes)`; resolves to the JSON answer, rejects with an ApiError.
 */
function sendForm(path, form, onProgress = () => {}) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open('POST', path);
    xhr.withCredentials = true;
    xhr.setRequestHeader('Accept', 'application/json');
    xhr.upload.addEventListener('progress', (event) => onProgress(event.loaded, event.total));
    xhr.addEventListener('error', () => reject(new ApiError(0, 'the server did not answer (network error)')));
    xhr.addEventListener('load', () => {
      let data = null;
      try {
        data = xhr.responseText ? JSON.parse(xhr.responseText) : null;
      } catch {
        data = null;
      }
      if (xhr.status >= 200 && xhr.status < 300) resolve(data);
      else {
        const detail = data && typeof data.detail === 'string' ? data.detail : `${xhr.status} ${xhr.statusText}`;
        reject(new ApiError(xhr.status, detail, data));
      }
    });
    xhr.send(form);
  });
}

const query = (params) => {
  const search = new URLSearchParams();
  for (const [key, value] of Object.entries(params)) {
    for (const item of [value].flat()) if (item !== undefined && item !== null && item !== '') search.append(key, item);
  }
  const text = search.toString();
  return text ? `?${text}` : '';
};

export const api = {
  login: (token) => request('POST', '/api/login', { token }),
  logout: () => request('POST', '/api/logout'),
  me: () => request('GET', '/api/me'),
  projects: () => request('GET', '/api/projects'),
  project: (pid) => request('GET', `/api/projects/${pid}`),
  images: (pid, { status, limit = 50, offset = 0 } = {}) =>
    request('GET', `/api/projects/${pid}/images${query({ status, limit, offset })}`),
  /**
   * The next image to work on, held for this user (404: none left); `skip` gives that one back and moves past it;
   * `order` 'uncertain' hands out the one the project's model is least sure about first.
   */
  next: (pid, statuses = [], skip = null, order = null) =>
    request('GET', `/api/projects/${pid}/next${query({ status: statuses, skip, order })}`),
  /** Hold (or renew the hold on) an open image; 409 while another labeler holds it. */
  hold: (iid) => request('POST', `/api/images/${iid}/hold`),
  release: (iid) => request('POST', `/api/images/${iid}/release`),
  image: (iid) => request('GET', `/api/images/${iid}`),
  /** An image's file at a URL named by its content, so the browser may cache it for good. */
  imageUrl: (image) => `/api/images/${image.id}/file/${image.sha256}`,
  predict: (iid, threshold) => request('POST', `/api/images/${iid}/predict`, { threshold }),
  annotation: (iid) => request('GET', `/api/images/${iid}/annotation`),
  /**
   * PUT the rows on top of base_version; a 409 ApiError's body has `current` (the other version), or
   * has none when another user holds the image (then `take_over: true` in the body saves anyway).
   */
  save: (iid, body) => request('PUT', `/api/images/${iid}/annotation`, body),
  history: (iid) => request('GET', `/api/images/${iid}/history`),
  /** Save version `version`'s rows as a new version on top of `baseVersion` (409 if that moved). */
  restore: (iid, version, baseVersion) =>
    request('POST', `/api/images/${iid}/history/${version}/restore`, { base_version: baseVersion }),
  fit: (points, width, height, degree = 2) => request('POST', '/api/fit', { points, width, height, degree }),
  /** Move rows `snap` (indices into `rows`, each {points}) onto the plants of the image; nothing is stored. */
  snap: (iid, rows, snap) => request('POST', `/api/images/${iid}/snap`, { rows, snap }),
  /** The whole row through a click at `point` [x, y]: the model's candidate there, on the plants. */
  rowAt: (iid, point) => request('POST', `/api/images/${iid}/row_at`, { point }),
  createProject: (body) => request('POST', '/api/projects', body),
  /** The upload and import limits and the export formats, which the upload form checks before sending. */
  transferRules: () => request('GET', '/api/transfer-rules'),
  /** Store `files` (File objects) in the project: all or none; a refused file's index is in the 4xx detail. */
  uploadImages: (pid, files, onProgress) => {
    const form = new FormData();
    for (const file of files) form.append('files', file, file.name);
    return sendForm(`/api/projects/${pid}/images`, form, onProgress);
  },
  /** Where the browser downloads an export from (a plain link: the session cookie authenticates it). */
  exportUrl: (pid, format) => `/api/projects/${pid}/export${query({ format })}`,
  importAnnotations: (pid, file, format) => {
    const form = new FormData();
    form.append('file', file, file.name);
    return sendForm(`/api/projects/${pid}/import${query({ format })}`, form);
  },
  prelabel: (pid, params = {}) => request('POST', `/api/projects/${pid}/prelabel`, params),
  job: (jid) => request('GET', `/api/jobs/${jid}`),
  jobs: (pid) => request('GET', `/api/projects/${pid}/jobs`),
  /** Fine-tune a model on the project's labeled images (reviewers); 409 while one trains, 422 with too few images. */
  train: (pid, params) => request('POST', `/api/projects/${pid}/train`, params),
  /** The synthetic presets a training run may mix in. */
  trainOptions: () => request('GET', '/api/train-options'),
  trainJobs: (pid) => request('GET', `/api/projects/${pid}/train-jobs`),
  trainJob: (jid) => request('GET', `/api/train-jobs/${jid}`),
  cancelTraining: (jid) => request('POST', `/api/train-jobs/${jid}/cancel`),
  /** Every registered model, oldest first, with its parent and its metrics before and after training. */
  models: () => request('GET', '/api/models'),
  /** Make a registered model the project's active one (an earlier one: a roll back). */
  setModel: (pid, modelVersion) => request('PUT', `/api/projects/${pid}/model`, { model_version: modelVersion }),
  /** Per model version, how much labelers changed its rows (reviewers). */
  changes: (pid) => request('GET', `/api/projects/${pid}/changes`),
  users: () => request('GET', '/api/users'),
  /** A new user, a member with their role of each project in `projects`; the answer's token is shown this once. */
  addUser: (name, role, projects = []) => request('POST', '/api/users', { name, role, projects }),
  revokeToken: (name) => request('POST', `/api/users/${encodeURIComponent(name)}/revoke`),
  /** A fresh token for the user (shown this once): the old one stops working and their sessions end. */
  newToken: (name) => request('POST', `/api/users/${encodeURIComponent(name)}/token`),
  members: (pid) => request('GET', `/api/projects/${pid}/members`),
  /** Add the user to the project with `role`, or change their role there. */
  setMember: (pid, name, role) => request('PUT', `/api/projects/${pid}/members/${encodeURIComponent(name)}`, { role }),
  removeMember: (pid, name) => request('DELETE', `/api/projects/${pid}/members/${encodeURIComponent(name)}`),
};

/** What went wrong, for the page to say: an API error's message; anything else is a bug and is thrown on. */
export function errorText(error) {
  if (!(error instanceof ApiError)) throw error;
  return error.message;
}
