// Surveys page: list with counts, bundle upload with progress, auto-label jobs.

import { api, csrfToken, el, toLogin } from "./api.js";
import { JobList } from "./jobs.js";

const $ = (s) => document.querySelector(s);
const jobs = new JobList($("#jobs"), { onDone: () => loadSurveys() });

async function loadSurveys() {
  const tbody = $("#survey-rows");
  let res;
  try { res = await api.surveys(); } catch (err) {
    tbody.replaceChildren(el("tr", {}, el("td", { colspan: 8, class: "problems", text: `could not load surveys: ${err.message}` })));
    return;
  }
  if (!res.data.length) {
    tbody.replaceChildren(el("tr", {}, el("td", { colspan: 8, class: "muted", text: "No surveys yet: upload a bundle above (or run knots ingest)." })));
    return;
  }
  tbody.replaceChildren(...res.data.map((s) => {
    const c = s.counts || {};
    const preset = el("select", { "aria-label": `Preset for ${s.name}` }, el("option", { value: "default", text: "default" }), el("option", { value: "paper", text: "paper" }));
    const start = el("button", { type: "button", class: "primary", text: "Auto-label", onclick: async () => {
      start.disabled = true;
      try { jobs.track(await api.startJob({ kind: "autolabel", survey_id: s.id, params: { preset: preset.value } })); }
      catch (err) { announce(`could not start the job: ${err.message}`); }
      finally { start.disabled = false; }
    } });
    return el("tr", { "data-survey": s.id },
      el("td", {}, el("a", { href: `/surveys/${s.id}`, text: s.name })),
      el("td", { class: "num", text: c.pairs ?? 0 }), el("td", { class: "num", text: c.reviewed ?? 0 }),
      el("td", { class: "num", text: c.auto_boxes ?? 0 }), el("td", { class: "num", text: c.manual_boxes ?? 0 }),
      el("td", { text: (s.created_at || "").slice(0, 16).replace("T", " ") }),
      el("td", {}, preset, " ", start),
      el("td", {}, el("a", { href: `/surveys/${s.id}/dashboard`, text: "dashboard" })));
  }));
}

function announce(text) { $("#sr-live").textContent = text; $("#upload-status").textContent = text; }

$("#upload-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const file = $("#upload-file").files[0];
  if (!file) return;
  const name = $("#upload-name").value.trim();
  const xhr = new XMLHttpRequest();
  const bar = $("#upload-progress");
  const problems = $("#upload-problems");
  problems.replaceChildren();
  bar.hidden = false; bar.value = 0;
  xhr.upload.onprogress = (e) => {
    if (!e.lengthComputable) return;
    bar.value = e.loaded / e.total;
    $("#upload-status").textContent = `${(e.loaded / 1e6).toFixed(1)} of ${(e.total / 1e6).toFixed(1)} MB`;
  };
  xhr.upload.onload = () => { $("#upload-status").textContent = "uploaded; checking the bundle…"; };
  xhr.onload = () => {
    bar.hidden = true;
    let body = null;
    try { body = JSON.parse(xhr.responseText); } catch { /* not JSON */ }
    if (xhr.status === 401) { toLogin(); return; }
    if (xhr.status === 201 || xhr.status === 200) {
      announce(`survey "${body?.name ?? ""}" added`);
      $("#upload-form").reset();
      loadSurveys();
    } else {
      announce(`upload refused (HTTP ${xhr.status})`);
      const detail = body?.detail;
      const list = Array.isArray(detail) ? detail : [{ message: detail || xhr.statusText }];
      problems.replaceChildren(...list.map((p) => el("li", { text: [p.file, p.line, p.field && `[${p.field}]`].filter(Boolean).join(":") + (p.file ? ": " : "") + p.message })));
    }
  };
  xhr.onerror = () => { bar.hidden = true; announce("upload failed: the connection was lost"); };
  xhr.open("POST", `/api/surveys${name ? `?name=${encodeURIComponent(name)}` : ""}`);
  xhr.setRequestHeader("Content-Type", "application/zip");
  if (csrfToken()) xhr.setRequestHeader("X-CSRF-Token", csrfToken());
  xhr.send(file);
});

loadSurveys();
jobs.loadRecent();
