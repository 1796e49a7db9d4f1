// Survey page: sensor metadata, filters, a grid of pairs and "review the filtered set in order".

import { api, el } from "./api.js";
import { JobList, formatDateTime } from "./jobs.js";

const DATA = JSON.parse(document.getElementById("page-data").textContent);
const $ = (s) => document.querySelector(s);
const sid = DATA.survey_id;
let cursor = null;
let query = null;

/** The API's filter parameters for the filter form. */
export function apiQuery(form) {
  const f = new FormData(form);
  const q = new URLSearchParams();
  for (const k of ["status", "label", "iou_below", "order"]) if (f.get(k)) q.set(k, f.get(k));
  if (f.get("auto_no_manual")) { q.set("has_auto", "true"); q.set("has_manual", "false"); }
  if (f.get("manual_no_auto")) { q.set("has_manual", "true"); q.set("has_auto", "false"); }
  if (f.get("disagree")) q.set("disagree", "true");
  return q;
}

function formFromUrl() {
  const p = new URLSearchParams(location.search);
  const form = $("#filters");
  if (p.get("has_auto") === "true" && p.get("has_manual") === "false") form.auto_no_manual.checked = true;
  if (p.get("has_manual") === "true" && p.get("has_auto") === "false") form.manual_no_auto.checked = true;
  if (p.get("disagree") === "true") form.disagree.checked = true;
}

const fmt = (v, n = 2) => (v == null || !isFinite(v) ? "–" : Number(v).toFixed(n));

// Frame times are seconds on the recording's clock: from 2001 on, the Unix epoch (shown as dates).
const EPOCH_FROM_S = 1e9;
let surveyDay = null;  // the date of the first pair listed: cards of that day show the time only

/** A frame time for a card (`short`) and its tooltip (`full`). */
export function frameTime(seconds) {
  if (seconds == null || !isFinite(seconds)) return { short: "–", full: "" };
  if (seconds < EPOCH_FROM_S) return { short: `${fmt(seconds, 2)} s`, full: "seconds on the recording's clock" };
  const date = new Date(seconds * 1000);
  const [day, time] = formatDateTime(date, { seconds: true }).split(" ");
  const hundredths = String(Math.floor((seconds % 1) * 100 + 1e-6)).padStart(2, "0");
  const clock = `${time}.${hundredths}`;
  const zone = Intl.DateTimeFormat().resolvedOptions().timeZone || "local time";
  return { short: day === surveyDay ? clock : `${day} ${clock}`, full: `${day} ${clock} (${zone})`, day };
}

async function loadMeta() {
  try {
    const s = await api.survey(sid);
    const c = s.counts || {};
    const sonar = s.sonar || {};
    const bearings = sonar.bearings_deg || [];
    const cal = s.calibration;
    const items = [
      ["pairs", `${c.pairs ?? 0} (${c.reviewed ?? 0} reviewed, ${c.skipped ?? 0} skipped, ${c.unpaired_sonar ?? 0} sonar frames unpaired)`],
      ["boxes", `${c.auto_boxes ?? 0} auto, ${c.manual_boxes ?? 0} manual, ${c.optical_boxes ?? 0} optical`],
      ["mean gap", s.mean_gap_s != null ? `${fmt(s.mean_gap_s * 1000, 1)} ms (max ${fmt((s.max_gap_s ?? 0) * 1000, 0)} ms)` : "–"],
      ["sonar", `${bearings.length || sonar.n_beams || "?"} beams, ${bearings.length ? `${fmt(bearings[0], 1)}° to ${fmt(bearings[bearings.length - 1], 1)}°` : `${sonar.fov_deg ?? "?"}° ${sonar.spacing ?? ""}`}, ${fmt(sonar.range_min_m, 1)}–${fmt(sonar.range_max_m, 1)} m`],
      ["camera", s.camera ? `${s.camera.width}×${s.camera.height}, fx ${fmt(s.camera.fx, 1)}, k1 ${fmt(s.camera.dist?.[0], 3)}` : "–"],
      ["calibration", cal ? `RMS ${fmt(cal.rms_px, 3)} px over ${cal.n_views} views` : "none in the bundle"],
      ["classes", (s.classes || []).join(", ")],
    ];
    for (const [k, v] of Object.entries(s.sensor || {})) items.push([k, typeof v === "object" ? JSON.stringify(v) : String(v)]);
    $("#survey-meta").replaceChildren(...items.flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { text: v })]));
  } catch (err) { $("#survey-meta").replaceChildren(el("dt", { text: "error" }), el("dd", { text: err.message })); }
}

function card(p) {
  const when = frameTime(p.timestamp_s);
  const href = `/pairs/${p.id}${query.toString() ? `?${query}` : ""}`;
  const iouText = [p.min_iou != null ? `min IOU ${fmt(p.min_iou)}` : "",
    p.confidence != null ? `conf ${fmt(p.confidence)}` : ""].filter(Boolean).join(" · ");
  return el("a", { class: `thumb st-${p.status}`, href, role: "listitem",
    "aria-label": `Pair ${p.index}: ${p.status}, ${p.n_auto} auto, ${p.n_manual} manual boxes ${iouText}` },
  el("img", { src: `/api/pairs/${p.id}/thumb`, alt: "", loading: "lazy", width: 180, height: 120 }),
  el("span", { class: "meta" }, el("span", { class: "when", text: `#${p.index} · ${when.short}`, title: when.full }), el("span", { text: p.status })),
  el("span", { class: "meta muted" }, el("span", { text: `${p.n_auto} auto · ${p.n_manual} manual` }), el("span", { text: iouText })));
}

let loadToken = 0;
async function loadPairs(reset) {
  const token = ++loadToken;
  if (reset) cursor = null;
  const q = new URLSearchParams(query);
  q.set("limit", "120");
  if (cursor) q.set("cursor", cursor);
  try {
    const res = await api.get(`/api/surveys/${sid}/pairs?${q}`);
    if (token !== loadToken) return;  // a newer filter or reload answered first
    if (reset) {
      $("#pair-grid").replaceChildren();
      surveyDay = res.data.length ? frameTime(res.data[0].timestamp_s).day ?? null : null;
    }
    $("#pair-grid").append(...res.data.map(card));
    cursor = res.next_cursor;
    $("#more").hidden = !cursor;
    $("#pair-count").textContent = `${res.count_capped ? `${res.count.toLocaleString("en-US")}+` : (res.count ?? res.data.length)} matching${surveyDay ? ` · recorded ${surveyDay}` : ""}`;
    const first = $("#pair-grid a");
    const link = $("#review-filtered");
    link.href = first ? first.getAttribute("href") : "#";
    link.setAttribute("aria-disabled", first ? "false" : "true");
  } catch (err) { $("#pair-count").textContent = `could not load pairs: ${err.message}`; }
}

$("#filters").addEventListener("submit", (ev) => {
  ev.preventDefault();
  query = apiQuery(ev.target);
  history.replaceState(null, "", `${location.pathname}${query.toString() ? `?${query}` : ""}`);
  loadPairs(true);
});
$("#more").addEventListener("click", () => loadPairs(false));

const jobs = new JobList($("#jobs"), { onDone: (job) => { loadMeta(); loadPairs(true); if (job.kind === "train") loadModels(); } });
$("#start-autolabel").addEventListener("click", async () => {
  try { jobs.track(await api.startJob({ kind: "autolabel", survey_id: sid, params: { preset: $("#preset").value } })); }
  catch (err) { $("#sr-live").textContent = `could not start: ${err.message}`; }
});

async function start(kind, params) {
  try { jobs.track(await api.startJob({ kind, survey_id: sid, params })); }
  catch (err) { $("#sr-live").textContent = `could not start the ${kind} job: ${err.message}`; jobs.note(`${kind}: ${err.message}`); }
}

$("#export-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  start("export", { format: f.get("format"), boxes: f.get("boxes"), view: f.get("view") });
});
$("#train-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  start("train", { views: String(f.get("views")).split(","), epochs: Number(f.get("epochs")),
    patience: Number(f.get("patience")), imgsz: Number(f.get("imgsz")), test_manual: !!f.get("test_manual") });
});
$("#evaluate-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  if (!f.get("model_id")) { jobs.note("train or upload a model first"); return; }
  start("evaluate", { model_id: Number(f.get("model_id")), against: f.get("against") });
});

async function loadModels() {
  try {
    const res = await api.get(`/api/models?survey_id=${sid}`);
    const sel = $("#model-select");
    if (!res.data.length) return;
    sel.replaceChildren(...res.data.map((m) => el("option", { value: m.id, text: `${m.name} (${m.modality ?? ""} ${m.task ?? ""})`.trim() })));
  } catch { /* the list stays empty */ }
}

async function loadJobs() {
  try { jobs.canDelete = (await api.get("/api/auth/me")).role !== "viewer"; } catch { /* no Delete buttons */ }
  jobs.loadRecent(sid);
}

formFromUrl();
loadModels();
query = new URLSearchParams(DATA.filter_query || "");
loadMeta();
loadPairs(true);
loadJobs();
