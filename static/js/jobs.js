// Live job rows: progress, rate, ETA and cancel, fed by the job's server-sent events.

import { api, el, followJob, formatDuration } from "./api.js";

const TERMINAL = new Set(["done", "failed", "cancelled", "interrupted"]);
// An export in these states has no worker writing to it and may be deleted (DELETE /api/exports/{id}).
const DELETABLE = new Set(["done", "failed", "cancelled"]);

const pad = (n, width = 2) => String(n).padStart(width, "0");

/** A date and time as YYYY-MM-DD HH:MM[:SS] in the browser's time zone. */
export function formatDateTime(date, { seconds = false } = {}) {
  const day = `${date.getFullYear()}-${pad(date.getMonth() + 1)}-${pad(date.getDate())}`;
  const time = `${pad(date.getHours())}:${pad(date.getMinutes())}${seconds ? `:${pad(date.getSeconds())}` : ""}`;
  return `${day} ${time}`;
}

/** The API's datetimes carry no zone when SQLite stored them: they are UTC. */
export function parseApiTime(text) {
  if (!text) return null;
  return new Date(/[zZ]|[+-]\d\d:?\d\d$/.test(text) ? text : `${text}Z`);
}

function jobWhen(job) {
  const [label, text] = job.finished_at ? ["finished", job.finished_at]
    : job.started_at ? ["started", job.started_at] : ["queued", job.created_at];
  const date = parseApiTime(text);
  return date ? `${label} ${formatDateTime(date)}` : "";
}

const formatBytes = (n) => (n >= 1e9 ? `${(n / 1e9).toFixed(1)} GB` : n >= 1e6 ? `${(n / 1e6).toFixed(1)} MB` : `${Math.ceil(n / 1e3)} kB`);

export class JobList {
  /** `canDelete`: offer a Delete button on finished exports (reviewers and admins may delete them). */
  constructor(list, { onDone, canDelete = false } = {}) {
    this.list = list;
    this.rows = new Map();
    this.onDone = onDone;
    this.canDelete = canDelete;
  }

  async loadRecent(surveyId) {
    try {
      const res = await api.jobs(surveyId);
      for (const job of (res.data || []).slice(0, 10)) this.track(job);
    } catch { /* the list is a convenience; the page works without it */ }
  }

  track(job) {
    if (this.rows.has(job.id)) { this.update(job); return; }
    const bar = el("progress", { max: 1, value: 0, "aria-label": `Job ${job.id} progress` });
    const text = el("span", { class: "job-text" });
    const cancel = el("button", { type: "button", class: "danger", text: "Cancel", onclick: async () => {
      cancel.disabled = true;
      try { this.update(await api.cancelJob(job.id)); } catch (err) { text.textContent = `cancel failed: ${err.message}`; }
    } });
    const extra = el("div", { class: "job-extra" });
    const li = el("li", { "data-job": job.id }, el("strong", { text: `${job.kind} #${job.id}` }), bar, text, cancel, extra);
    // Newest first, whatever order the rows arrive in (the recent list may load after a new job starts).
    const older = [...this.list.querySelectorAll("li[data-job]")].find((other) => Number(other.dataset.job) < job.id);
    if (older) this.list.insertBefore(li, older); else if (this.rows.size) this.list.append(li); else this.list.prepend(li);
    this.rows.set(job.id, { li, bar, text, cancel, extra, last: null });
    this.update(job);
    if (!TERMINAL.has(job.status)) followJob(job.id, (j) => this.update(j));
  }

  /** The Delete button of a finished export: removes its .zip and its row, here and on the server. */
  actions(job, row) {
    if (job.kind !== "export" || !this.canDelete || !DELETABLE.has(job.status)) return [];
    const button = el("button", { type: "button", class: "danger", text: "Delete",
      "aria-label": `Delete export #${job.id}`, onclick: async () => {
        if (!confirm(`Delete export #${job.id} and its .zip? It cannot be downloaded again.`)) return;
        button.disabled = true;
        try {
          await api.del(`/api/exports/${job.id}`);
          row.li.remove();
          this.rows.delete(job.id);
        } catch (err) {
          button.disabled = false;
          row.text.textContent = `could not delete export #${job.id}: ${err.message}`;
        }
      } });
    return [button];
  }

  /** A line in the list that is not a job (e.g. why a job could not start). */
  note(text) {
    this.list.prepend(el("li", { class: "problems", text }));
  }

  update(job) {
    const row = this.rows.get(job.id);
    if (!row) return;
    const total = job.total || 0;
    row.bar.max = total || 1;
    row.bar.value = total ? job.done : job.status === "done" ? 1 : 0;
    const parts = [job.status, total ? `${job.done}/${total}` : ""];
    if (job.rate_per_s) parts.push(`${job.rate_per_s.toFixed(1)}/s`);
    if (!TERMINAL.has(job.status) && job.eta_s != null) parts.push(`ETA ${formatDuration(job.eta_s)}`);
    if (job.error) parts.push(job.error);
    if (TERMINAL.has(job.status) || job.status === "queued") parts.push(jobWhen(job));
    row.text.textContent = parts.filter(Boolean).join(" · ");
    row.li.dataset.status = job.status;
    row.extra.replaceChildren(...details(job), ...this.actions(job, row));
    row.cancel.hidden = TERMINAL.has(job.status);
    // Only a job seen running ends here; jobs listed already finished change nothing on the page.
    if (TERMINAL.has(job.status) && row.last !== null && !TERMINAL.has(row.last)) this.onDone?.(job);
    row.last = job.status;
  }
}

const num = (v, n = 3) => (typeof v === "number" && isFinite(v) ? v.toFixed(n) : "–");

/** Precision, recall and mAP50 per class (the layout of the paper's Tables II-V). */
export function metricsTable(metrics, caption) {
  const rows = Object.entries(metrics || {});
  return el("table", { class: "metrics" }, el("caption", { text: caption }),
    el("thead", {}, el("tr", {}, ...["class", "images", "instances", "precision", "recall", "mAP50"].map((h) => el("th", { scope: "col", text: h })))),
    el("tbody", {}, ...rows.map(([label, m]) => el("tr", {}, el("th", { scope: "row", text: label }),
      el("td", { text: m.images ?? "" }), el("td", { text: m.instances ?? "" }), el("td", { text: num(m.precision) }),
      el("td", { text: num(m.recall) }), el("td", { text: num(m.map50) })))));
}

/** What a job has to show beyond its progress: downloads, training losses, metrics. */
function details(job) {
  const out = [];
  const r = job.result || {};
  if (job.kind === "export" && job.status === "done") {
    out.push(el("a", { class: "button primary", href: `/api/jobs/${job.id}/download`, download: "", text: "Download .zip" }));
    if (r.size_bytes) out.push(el("span", { class: "muted", text: `${r.format ?? ""} ${formatBytes(r.size_bytes)}`.trim() }));
  }
  if (job.kind === "train") {
    const p = r.progress;
    if (p && job.status === "running") {
      const parts = Object.entries(p).filter(([, v]) => typeof v === "number").map(([k, v]) => `${k} ${num(v, k === "epoch" ? 0 : 4)}`);
      out.push(el("span", { class: "muted", text: `${p.view ?? ""}: ${parts.join(", ")}` }));
    }
    if (r.comparison) {
      for (const [view, c] of Object.entries(r.comparison)) {
        out.push(el("span", { text: `${view}: mAP50 val ${num(c.map50)}${c.test_map50 != null ? `, test ${num(c.test_map50)}` : ""} (model ${c.model_id})${r.best_view === view ? " ← best" : ""}` }));
      }
    }
  }
  if (job.kind === "evaluate" && r.metrics) out.push(metricsTable(r.metrics, `model ${r.model_id} against ${r.against} boxes, ${r.view} view, ${r.pairs} pairs`));
  return out;
}
