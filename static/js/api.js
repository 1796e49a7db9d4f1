// Thin client for the KnOTS Studio HTTP API (docs/api.md).

export class ApiError extends Error {
  constructor(status, body, url) {
    const detail = body && body.detail;
    const text = typeof detail === "string" ? detail
      : Array.isArray(detail) ? detail.map((p) => [p.file, p.line, p.field].filter(Boolean).join(":") + " " + p.message).join("; ")
      : `HTTP ${status}`;
    super(text);
    this.status = status;
    this.body = body;
    this.url = url;
  }
}

/** Last server-side duration (ms) reported through a Server-Timing header, per path prefix. */
export const serverTimings = [];

function recordTiming(resp, method, url) {
  const header = resp.headers.get("server-timing");
  if (!header) return;
  const m = /dur=([0-9.]+)/.exec(header);
  if (m) {
    serverTimings.push({ method, url, ms: parseFloat(m[1]) });
    if (serverTimings.length > 500) serverTimings.shift();
  }
}

/** The CSRF token the server set at sign-in; every write echoes it in X-CSRF-Token. */
export function csrfToken() {
  const m = /(?:^|;\s*)knots_csrf=([^;]*)/.exec(document.cookie);
  return m ? decodeURIComponent(m[1]) : "";
}

/** Send the browser to the login page, coming back here afterwards. */
export function toLogin() {
  location.assign(`/login?next=${encodeURIComponent(location.pathname + location.search)}`);
}

export async function request(method, url, body, { signal } = {}) {
  const init = { method, headers: { Accept: "application/json" }, signal, credentials: "same-origin" };
  if (method !== "GET" && method !== "HEAD") {
    const csrf = csrfToken();
    if (csrf) init.headers["X-CSRF-Token"] = csrf;
  }
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const resp = await fetch(url, init);
  recordTiming(resp, method, url);
  if (resp.status === 204) return null;
  const type = resp.headers.get("content-type") || "";
  let data;
  if (type.includes("json")) data = await resp.json();
  else { const text = await resp.text(); data = text ? { detail: text } : null; }
  if (resp.status === 401 && !url.startsWith("/api/auth/login")) toLogin();
  if (!resp.ok) throw new ApiError(resp.status, data, url);
  return data;
}

export const api = {
  get: (url, opts) => request("GET", url, undefined, opts),
  post: (url, body) => request("POST", url, body ?? {}),
  put: (url, body) => request("PUT", url, body),
  patch: (url, body) => request("PATCH", url, body),
  del: (url) => request("DELETE", url),

  surveys: () => request("GET", "/api/surveys"),
  survey: (id) => request("GET", `/api/surveys/${id}`),
  pairs: (surveyId, query) => request("GET", `/api/surveys/${surveyId}/pairs?${new URLSearchParams(query)}`),
  pair: (id, opts) => request("GET", `/api/pairs/${id}`, undefined, opts),
  review: (id, body) => request("PUT", `/api/pairs/${id}/review`, body),
  retransfer: (id, body) => request("POST", `/api/pairs/${id}/retransfer`, body ?? {}),
  createBox: (pairId, body) => request("POST", `/api/pairs/${pairId}/boxes`, body),
  patchBox: (id, body) => request("PATCH", `/api/boxes/${id}`, body),
  deleteBox: (id, version) => request("DELETE", `/api/boxes/${id}?version=${version}`),
  acceptBox: (id) => request("POST", `/api/boxes/${id}/accept`, {}),
  box: (id) => request("GET", `/api/boxes/${id}`),
  history: (pairId) => request("GET", `/api/pairs/${pairId}/history`),
  restoreRevision: (id, version) => request("POST", `/api/revisions/${id}/restore`, { version }),
  jobs: (surveyId) => request("GET", `/api/jobs${surveyId ? `?survey_id=${surveyId}` : ""}`),
  startJob: (body) => request("POST", "/api/jobs", body),
  cancelJob: (id) => request("POST", `/api/jobs/${id}/cancel`, {}),
};

/** Follow a job's server-sent events; calls onUpdate(JobPublic) until it ends. Returns a closer. */
export function followJob(jobId, onUpdate) {
  const source = new EventSource(`/api/jobs/${jobId}/events`);
  const terminal = new Set(["done", "failed", "cancelled", "interrupted"]);
  source.onmessage = (ev) => {
    let job;
    try { job = JSON.parse(ev.data); } catch { return; }
    onUpdate(job);
    if (terminal.has(job.status)) source.close();
  };
  source.onerror = () => {
    // The stream ends when the job does; poll once so the last state is shown.
    source.close();
    request("GET", `/api/jobs/${jobId}`).then(onUpdate).catch(() => {});
  };
  return () => source.close();
}

/** Format seconds as m:ss or h:mm:ss. */
export function formatDuration(s) {
  if (s == null || !isFinite(s)) return "–";
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  return (h ? `${h}:${String(m).padStart(2, "0")}` : `${m}`) + `:${String(sec).padStart(2, "0")}`;
}

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v == null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) if (c != null) node.append(c.nodeType ? c : document.createTextNode(String(c)));
  return node;
}
