// Live job rows: progress, rate, ETA and cancel, fed by the job's server-sent events.

import { api, el, followJob, formatDuration } from "./api.js";

const TERMINAL = new Set(["done", "failed", "cancelled", "interrupted"]);

export class JobList {
  constructor(list, { onDone } = {}) {
    this.list = list;
    this.rows = new Map();
    this.onDone = onDone;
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
    const li = el("li", { "data-job": job.id }, el("strong", { text: `${job.kind} #${job.id}` }), bar, text, cancel);
    this.list.prepend(li);
    this.rows.set(job.id, { li, bar, text, cancel, last: null });
    this.update(job);
    if (!TERMINAL.has(job.status)) followJob(job.id, (j) => this.update(j));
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
    row.text.textContent = parts.filter(Boolean).join(" · ");
    row.li.dataset.status = job.status;
    row.cancel.hidden = TERMINAL.has(job.status);
    // Only a job seen running ends here; jobs listed already finished change nothing on the page.
    if (TERMINAL.has(job.status) && row.last !== null && !TERMINAL.has(row.last)) this.onDone?.(job);
    row.last = job.status;
  }
}
