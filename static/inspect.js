// The Inspect page: one image's rerun recording in the rerun web viewer, served by this server.
//
// URL: /static/inspect.html?image=<iid>[&threshold=0.5][&queries=0,3,17][&renderer=webgl|webgpu]
// The viewer (from the installed rerun-sdk, see app/routes/inspect.py) fetches the recording itself;
// the browser sends the rowdetr_token cookie with it, as with every /api request of the UI.

const params = new URLSearchParams(window.location.search);
const elements = {
  name: document.getElementById("image-name"),
  form: document.getElementById("controls"),
  threshold: document.getElementById("threshold"),
  queries: document.getElementById("queries"),
  viewer: document.getElementById("viewer"),
  message: document.getElementById("message"),
  viser: document.getElementById("open-viser"),
  back: document.getElementById("back"),
  download: document.getElementById("download"),
};

const QUERY_LIST = /^\s*\d+(\s*,\s*\d+)*\s*$/;
const REDRAW_AFTER_MS = 600; // after the last keystroke in a filter field

function showMessage(text) {
  elements.message.textContent = text;
}

async function apiError(response) {
  if (response.status === 401) return "Log in first (open the editor, then come back).";
  try {
    const body = await response.json();
    return `${response.status}: ${body.detail}`;
  } catch {
    return `${response.status} ${response.statusText}`;
  }
}

/** The recording's URL for the current inputs, or null (and a message) when an input is invalid. */
function recordingUrl(iid) {
  const threshold = Number(elements.threshold.value);
  if (!Number.isFinite(threshold) || threshold < 0 || threshold > 1) {
    showMessage("threshold must be a number from 0 to 1");
    return null;
  }
  const queries = elements.queries.value.trim();
  if (queries && !QUERY_LIST.test(queries)) {
    showMessage("queries must be comma-separated query ids, e.g. 0,3,17 (empty: all)");
    return null;
  }
  const url = new URL(`/api/images/${iid}/inspect.rrd`, window.location.origin);
  url.searchParams.set("threshold", String(threshold));
  if (queries) url.searchParams.set("queries", queries.replace(/\s+/g, ""));
  return url.toString();
}

function showRecording(iid) {
  const rrd = recordingUrl(iid);
  if (rrd === null) return;
  showMessage("");
  elements.download.href = rrd;
  const viewer = new URL("/inspect/viewer/index.html", window.location.origin);
  viewer.searchParams.set("url", rrd);
  // WebGL works everywhere, headless browsers included; WebGPU on request.
  viewer.searchParams.set("renderer", params.get("renderer") || "webgl");
  viewer.searchParams.set("persist", "0"); // our blueprint, not one remembered from another image
  viewer.searchParams.set("hide_welcome_screen", "");
  elements.viewer.src = viewer.toString();
  const shown = new URL(window.location.href);
  shown.searchParams.set("threshold", elements.threshold.value);
  if (elements.queries.value.trim()) shown.searchParams.set("queries", elements.queries.value.trim());
  else shown.searchParams.delete("queries");
  window.history.replaceState(null, "", shown);
}

async function openViser(iid) {
  const response = await fetch(`/api/images/${iid}/viser`, { method: "POST" });
  if (!response.ok) {
    showMessage(await apiError(response));
    return;
  }
  const launched = await response.json();
  window.open(launched.url, "_blank", "noopener");
}

async function main() {
  const iid = Number.parseInt(params.get("image") || "", 10);
  if (!Number.isInteger(iid) || iid < 0) {
    showMessage("No image: open this page from the editor (inspect.html?image=<id>).");
    return;
  }
  if (params.has("threshold")) elements.threshold.value = params.get("threshold");
  if (params.has("queries")) elements.queries.value = params.get("queries");
  if (document.referrer.startsWith(window.location.origin) && !document.referrer.includes("/inspect")) {
    elements.back.href = document.referrer;
  }
  const response = await fetch(`/api/images/${iid}`);
  if (!response.ok) {
    showMessage(await apiError(response));
    return;
  }
  const image = await response.json();
  elements.name.textContent = `${image.filename} (#${iid}, ${image.width}×${image.height})`;
  document.title = `Inspect ${image.filename} · RowDetr`;
  elements.form.addEventListener("submit", (event) => {
    event.preventDefault();
    showRecording(iid);
  });
  // A changed filter or threshold redraws by itself, once the typing pauses.
  let pending = 0;
  const redrawSoon = () => {
    clearTimeout(pending);
    pending = setTimeout(() => showRecording(iid), REDRAW_AFTER_MS);
  };
  elements.queries.addEventListener("input", redrawSoon);
  elements.threshold.addEventListener("input", redrawSoon);
  elements.viser.addEventListener("click", () => openViser(iid));
  showRecording(iid);
}

main();
