// The pair review page: optical and sonar side by side, IOU overlay and box editing.

import { api, ApiError, serverTimings } from "./api.js";
import { CameraModel, SonarGeometry, clampBox, matchBoxes } from "./geometry.js";
import { Pane, cameraMapping, distToPolyline, fanMapping, identityMapping } from "./pane.js";
import { BoxStore } from "./store.js";

const DATA = JSON.parse(document.getElementById("page-data").textContent);
const CLASSES = [...(DATA.classes || [])];
const STAGES = ["image", "raw", "brightened", "diffused", "binarised", "closed"];
const PALETTE = { auto: "#2ecc40", manual: "#1f8fff", optical_detection: "#ffb000", imported: "#c77dff",
  prediction: "#ff6ec7", selected: "#ffffff", miss: "#ff4136", band: "rgba(255,176,0,0.13)", bandMiss: "rgba(255,65,54,0.16)" };
const HIT_PX = 7;

const $ = (sel) => document.querySelector(sel);
const prefs = JSON.parse(localStorage.getItem("knots.review") || "{}");
const state = {
  detail: null, store: null, geo: null, cam: null,
  view: prefs.view || "polar", undistort: !!prefs.undistort, stage: prefs.stage || "image",
  gain: prefs.gain ?? 1, contrast: prefs.contrast ?? 1, showBands: prefs.showBands ?? true,
  active: "sonar", sel: null, edge: null, cls: CLASSES[0] || "object",
  queue: null, stores: new Set(), cache: new Map(), images: new Map(), rev: 0, retransferring: 0,
  views: prefs.views || {}, drag: null, space: false, conflicts: [],
};
window.knotsReview = { ready: false, state, timings: {} };

function savePrefs() {
  localStorage.setItem("knots.review", JSON.stringify({ view: state.view, undistort: state.undistort, stage: state.stage,
    gain: state.gain, contrast: state.contrast, showBands: state.showBands, views: state.views }));
}

// ---- images ------------------------------------------------------------------------------

function loadImage(url) {
  let entry = state.images.get(url);
  if (!entry) {
    const img = new Image();
    img.decoding = "async";
    img.src = url;
    entry = { img, ready: img.decode().then(() => img, () => new Promise((res, rej) => {
      if (img.complete && img.naturalWidth) res(img); else { img.onload = () => res(img); img.onerror = rej; }
    })) };
    state.images.set(url, entry);
    if (state.images.size > 80) state.images.delete(state.images.keys().next().value);
  }
  return entry;
}

function withParam(url, params) {
  const u = new URL(url, location.origin);
  for (const [k, v] of Object.entries(params)) if (v != null) u.searchParams.set(k, v);
  return u.pathname + u.search;
}

function sonarUrl(detail, view = state.view, stage = state.stage) {
  const s = detail.sonar;
  let url;
  if (stage === "image") url = view === "fan" ? s.url_fan : s.url_polar;
  else {
    const base = s.url_stage || `/api/pairs/${detail.id}/image/stage/{stage}`;
    url = withParam(base.includes("{stage}") ? base.replace("{stage}", stage) : `${base.replace(/\/$/, "")}/${stage}`, { view });
  }
  return detail._rev ? withParam(url, { rev: detail._rev }) : url;
}

function opticalUrl(detail, undistort = state.undistort) {
  return undistort ? detail.optical.url_undistorted : detail.optical.url_raw;
}

// ---- panes -------------------------------------------------------------------------------

const sonarPane = new Pane($("#sonar-canvas"));
const opticalPane = new Pane($("#optical-canvas"));
sonarPane.keepView = opticalPane.keepView = true;
const panes = { sonar: sonarPane, optical: opticalPane };

function viewKey(name) { return name === "sonar" ? `sonar-${state.view}` : `optical-${state.undistort ? "u" : "r"}`; }

function rememberViews() {
  for (const [name, pane] of Object.entries(panes)) if (pane.image) state.views[viewKey(name)] = pane.getView();
}

function configurePanes() {
  const d = state.detail;
  if (!d) return;
  const fan = state.view === "fan";
  sonarPane.mapping = fan ? fanMapping(state.geo) : identityMapping;
  const w = fan ? state.geo.fan.width_px : d.sonar.width, h = fan ? state.geo.fan.height_px : d.sonar.height;
  const simg = loadImage(sonarUrl(d)).img;
  sonarPane.setContent(simg.complete && simg.naturalWidth ? simg : sonarPane.image, w, h);
  sonarPane.filter = `brightness(${state.gain}) contrast(${state.contrast})`;
  opticalPane.mapping = state.undistort && state.cam ? cameraMapping(state.cam) : identityMapping;
  const oimg = loadImage(opticalUrl(d)).img;
  opticalPane.setContent(oimg.complete && oimg.naturalWidth ? oimg : opticalPane.image, d.optical.width, d.optical.height);
  for (const [name, pane] of Object.entries(panes)) pane.setView(state.views[viewKey(name)]);
}

async function refreshImages() {
  const d = state.detail;
  const [s, o] = await Promise.allSettled([loadImage(sonarUrl(d)).ready, loadImage(opticalUrl(d)).ready]);
  if (d !== state.detail) return;
  if (s.status === "fulfilled") sonarPane.image = s.value;
  else status(`sonar image did not load (${sonarUrl(d)})`, "error");
  if (o.status === "fulfilled") opticalPane.image = o.value;
  else status("optical image did not load", "error");
  drawAll();
}

// ---- drawing -----------------------------------------------------------------------------

function boxesOf(modality) { return state.store ? state.store.list().filter((b) => b.modality === modality) : []; }

function currentMatches() {
  const sonar = boxesOf("sonar");
  return matchBoxes(sonar.filter((b) => b.source === "auto"), sonar.filter((b) => b.source === "manual"));
}

function polyPath(ctx, pts, close = true) {
  ctx.beginPath();
  pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  if (close) ctx.closePath();
}

function label(ctx, text, x, y, colour) {
  ctx.font = "12px system-ui, sans-serif";
  const room = ctx.canvas.width / (window.devicePixelRatio || 1) - 4;
  while (text.length > 4 && ctx.measureText(text).width + 8 > room) text = `${text.slice(0, -2)}…`;
  const w = ctx.measureText(text).width + 8;
  // Keep the label inside the canvas so long texts (miss reasons) stay readable.
  const maxX = ctx.canvas.width / (window.devicePixelRatio || 1) - w - 2;
  x = Math.max(2, Math.min(x, maxX));
  y = Math.max(18, Math.min(y, ctx.canvas.height / (window.devicePixelRatio || 1) - 2));
  ctx.fillStyle = "rgba(0,0,0,0.72)";
  ctx.fillRect(x, y - 16, w, 16);
  ctx.fillStyle = colour;
  ctx.fillText(text, x + 4, y - 4);
}

function drawBands(ctx, pane) {
  if (!state.showBands || !state.detail) return;
  const d = state.detail;
  const missed = new Set((d.misses || []).map((m) => m.optical_box_id));
  for (const band of d.azimuth_bands || []) {
    const b = { x0: band.col0, x1: band.col1, y0: 0, y1: d.sonar.height };
    ctx.fillStyle = missed.has(band.optical_box_id) ? PALETTE.bandMiss : PALETTE.band;
    polyPath(ctx, pane.screenOutline(b));
    ctx.fill();
  }
}

function drawBox(ctx, pane, box, { colour, dashed, selected, edge, text, textColour, below = false }) {
  const pts = pane.screenOutline(box);
  ctx.save();
  ctx.lineWidth = selected ? 2.5 : 1.75;
  ctx.strokeStyle = colour;
  ctx.setLineDash(dashed ? [6, 4] : []);
  polyPath(ctx, pts);
  ctx.stroke();
  if (selected) {
    ctx.setLineDash([]);
    ctx.fillStyle = "rgba(255,255,255,0.06)";
    ctx.fill();
    if (edge) {
      ctx.strokeStyle = PALETTE.selected;
      ctx.lineWidth = 3.5;
      polyPath(ctx, pane.screenEdge(box, edge), false);
      ctx.stroke();
    }
    ctx.fillStyle = PALETTE.selected;
    for (const [x, y] of handles(pane, box)) ctx.fillRect(x - 3.5, y - 3.5, 7, 7);
  }
  ctx.restore();
  if (text) {
    const left = Math.min(...pts.map((p) => p[0]));
    // Automatic boxes are labelled below, manual ones above, so a matched pair's labels never overlap.
    const y = below ? Math.max(...pts.map((p) => p[1])) + 17 : Math.min(...pts.map((p) => p[1])) - 1;
    label(ctx, text, left, y, textColour || colour);
  }
}

function handles(pane, b) {
  const corners = [[b.x0, b.y0], [b.x1, b.y0], [b.x1, b.y1], [b.x0, b.y1]];
  const mids = [[(b.x0 + b.x1) / 2, b.y0], [b.x1, (b.y0 + b.y1) / 2], [(b.x0 + b.x1) / 2, b.y1], [b.x0, (b.y0 + b.y1) / 2]];
  return [...corners, ...mids].map(([x, y]) => pane.boxToScreen(x, y));
}

function drawSonar(ctx, pane) {
  drawBands(ctx, pane);
  const { matches, unmatchedAuto, unmatchedManual } = currentMatches();
  const iouOf = new Map();
  for (const m of matches) { iouOf.set(m.auto.key, m.iou); iouOf.set(m.manual.key, m.iou); }
  const reviewed = state.detail?.review?.status === "reviewed" || unmatchedManual.length + matches.length > 0;
  const extraAuto = new Set(reviewed ? unmatchedAuto.map((b) => b.key) : []);
  const missedManual = new Set(unmatchedManual.map((b) => b.key));
  for (const b of boxesOf("sonar")) {
    const selected = state.sel === b.key;
    const colour = PALETTE[b.source] || "#ccc";
    let text = b.cls;
    if (b.source === "manual" && iouOf.has(b.key)) text += ` IOU ${iouOf.get(b.key).toFixed(2)}`;
    else if (extraAuto.has(b.key)) text += " extra";
    else if (missedManual.has(b.key)) text += " missed by auto";
    if (b.source !== "manual" && b.score != null) text += ` ${(b.score * 100).toFixed(0)}%`;
    drawBox(ctx, pane, b, { colour, dashed: b.source !== "manual", selected, edge: selected ? state.edge : null, text,
      below: b.source !== "manual",
      textColour: extraAuto.has(b.key) || missedManual.has(b.key) ? PALETTE.miss : colour });
  }
  if (state.drag?.kind === "draw" && state.drag.pane === pane && state.drag.box) {
    drawBox(ctx, pane, state.drag.box, { colour: PALETTE.manual, dashed: false, selected: true });
  }
}

function drawOptical(ctx, pane) {
  const missed = new Map((state.detail?.misses || []).map((m) => [m.optical_box_id, m.reason]));
  for (const b of boxesOf("optical")) {
    const selected = state.sel === b.key;
    const miss = missed.get(b.id);
    drawBox(ctx, pane, b, { colour: miss ? PALETTE.miss : PALETTE.optical_detection, dashed: false, selected,
      edge: selected ? state.edge : null, text: miss ? `${b.cls} — no sonar box: ${miss}` : b.cls });
  }
  if (state.drag?.kind === "draw" && state.drag.pane === pane && state.drag.box) {
    drawBox(ctx, pane, state.drag.box, { colour: PALETTE.optical_detection, dashed: false, selected: true });
  }
}

sonarPane.overlay = drawSonar;
opticalPane.overlay = drawOptical;

let frame = 0;
function drawAll() {
  if (frame) return;
  frame = requestAnimationFrame(() => {
    frame = 0;
    sonarPane.draw();
    opticalPane.draw();
    renderSide();
  });
}

function drawNow() {
  if (frame) { cancelAnimationFrame(frame); frame = 0; }
  sonarPane.draw(); opticalPane.draw(); renderSide();
}

// ---- side panel ----------------------------------------------------------------------------

const fmt = (v, n = 0) => (v == null || !isFinite(v) ? "–" : Number(v).toFixed(n));

function edgeName(edge, modality = paneModality()) {
  if (!edge) return "whole box";
  if (modality === "sonar" && state.view === "fan") return { x0: "port edge", x1: "starboard edge", y0: "near arc", y1: "far arc" }[edge];
  return { x0: "left edge", x1: "right edge", y0: "top edge", y1: "bottom edge" }[edge];
}

function describe(b) {
  if (!b) return "";
  let s = `${b.source} ${b.cls}: x ${fmt(b.x0)}–${fmt(b.x1)}, y ${fmt(b.y0)}–${fmt(b.y1)}`;
  if (b.modality === "sonar" && state.geo) {
    s += ` (range ${fmt(state.geo.rangeAt(b.y0), 2)}–${fmt(state.geo.rangeAt(b.y1), 2)} m,`
      + ` bearing ${fmt(state.geo.bearingAt(b.x0), 1)}–${fmt(state.geo.bearingAt(b.x1), 1)}°)`;
  }
  return s;
}

function renderSide() {
  const d = state.detail;
  if (!d) return;
  const store = state.store;
  const sel = state.sel ? store.get(state.sel) : null;
  $("#sel-readout").textContent = sel ? `${describe(sel)} — moving: ${edgeName(state.edge, sel.modality)}` : "No box selected. Drag on an image to draw one, or press Tab.";
  const clsSel = $("#sel-class");
  clsSel.disabled = !sel;
  if (sel && clsSel.value !== sel.cls) clsSel.value = sel.cls;
  if (!sel && clsSel.value !== state.cls) clsSel.value = state.cls;
  for (const f of ["x0", "y0", "x1", "y1"]) {
    const inp = $(`#sel-${f}`);
    inp.disabled = !sel;
    if (document.activeElement !== inp) inp.value = sel ? fmt(sel[f]) : "";
  }
  const { matches, unmatchedAuto, unmatchedManual } = currentMatches();
  const iouOf = new Map();
  for (const m of matches) { iouOf.set(m.auto.key, m.iou); iouOf.set(m.manual.key, m.iou); }
  const rows = store.list().sort((a, b) => (a.modality > b.modality ? -1 : a.modality < b.modality ? 1 : a.x0 - b.x0));
  const tbody = $("#box-rows");
  tbody.replaceChildren(...rows.map((b) => {
    const tr = document.createElement("tr");
    tr.className = `src-${b.source}${b.key === state.sel ? " selected" : ""}`;
    tr.dataset.key = b.key;
    const flag = unmatchedAuto.includes(b) ? "no manual" : unmatchedManual.includes(b) ? "no auto" : "";
    const src = b.modality === "optical" ? "optical" : b.source;
    const saved = store.blocked.has(b.key) ? "conflict" : store.inflight.has(b.key) ? "saving" : store.errors.has(b.key) ? "error" : b.id ? "✓" : "…";
    const cells = [src, b.cls, iouOf.has(b.key) ? iouOf.get(b.key).toFixed(2) : flag,
      `${fmt(b.x0)},${fmt(b.y0)}–${fmt(b.x1)},${fmt(b.y1)}`, saved];
    for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
    tr.addEventListener("click", () => { select(b.key); panes[b.modality === "optical" ? "optical" : "sonar"].canvas.focus(); });
    return tr;
  }));
  const pending = [...state.stores].reduce((n, s) => n + s.pending(), 0);
  $("#save-state").textContent = pending ? `saving ${pending}…` : "all changes saved";
  $("#save-state").className = pending ? "saving" : "saved";
  $("#undo-btn").disabled = !store.canUndo();
  $("#redo-btn").disabled = !store.canRedo();
  const r = d.review || {};
  $("#review-status").textContent = r.status ? `${r.status}${r.no_object ? " (no object)" : ""}` : "unreviewed";
  $("#review-status").className = `badge status-${r.status || "unreviewed"}`;
  const qpos = state.queue ? state.queue.indexOf(d.id) : -1;
  $("#pair-pos").textContent = qpos >= 0 ? `${qpos + 1} / ${state.queue.length} in filter` : `pair ${d.index ?? ""}`;
  $("#pair-meta").textContent = `t = ${fmt(d.timestamp_s, 3)} s, optical gap ${fmt((d.gap_s ?? 0) * 1000, 1)} ms`;
  const misses = d.misses || [];
  const optical = new Map(boxesOf("optical").map((b) => [b.id, b]));
  $("#miss-list").textContent = misses.length ? misses.map((m) => `${optical.get(m.optical_box_id)?.cls ?? "optical box"} (#${m.optical_box_id}): ${m.reason}`).join("; ") : "none";
}

// ---- loading pairs ------------------------------------------------------------------------

function fetchDetail(id) {
  let p = state.cache.get(id);
  if (!p) {
    // A pair just left may still be saving: read it back only after its saves are answered.
    const saving = [...state.stores].filter((s) => s.pairId === id && s.pending());
    p = saving.length ? Promise.all(saving.map((s) => s.settle())).then(() => api.pair(id)) : api.pair(id);
    p.catch(() => state.cache.delete(id));
    state.cache.set(id, p);
    if (state.cache.size > 12) state.cache.delete(state.cache.keys().next().value);
  }
  return p;
}

function neighbours(d) {
  if (state.queue) {
    const i = state.queue.indexOf(d.id);
    if (i >= 0) return { prev: state.queue[i - 1] ?? null, next: state.queue[i + 1] ?? null };
  }
  return { prev: d.prev_id ?? null, next: d.next_id ?? null };
}

function prefetch(d) {
  const { prev, next } = neighbours(d);
  for (const id of [next, prev]) {
    if (id == null) continue;
    fetchDetail(id).then((nd) => { loadImage(sonarUrl(nd)); loadImage(opticalUrl(nd)); }).catch(() => {});
  }
}

function newStore() {
  const store = new BoxStore(api, {
    onChange: () => { if (store === state.store) drawAll(); else renderSaveOnly(); },
    onSaved: (key, box, prev, retransferred) => {
      // The cached detail of this pair no longer matches the server.
      state.cache.delete(store.pairId);
      if (store !== state.store) return;
      // Optical boxes drive the transfer: re-run it so the automatic sonar boxes follow.
      // (The server re-runs it on every optical edit; a delete answers no detail, so fetch it.)
      if ((box || prev)?.modality === "optical" && !retransferred) {
        if (box) scheduleRetransfer(); else refreshDetail(store);
      }
    },
    onRetransfer: (detail) => { if (store === state.store) applyRetransfer(detail); },
    onConflict: (c) => showConflict(store, c),
    onReadOnly: () => status(`${DATA.user?.name ?? "you"} can look but not edit (the viewer role); ask an admin for the reviewer role`, "error"),
    onError: (err) => status(`save failed: ${err.message}`, "error"),
  });
  state.stores.add(store);
  return store;
}

function renderSaveOnly() {
  const pending = [...state.stores].reduce((n, s) => n + s.pending(), 0);
  $("#save-state").textContent = pending ? `saving ${pending}…` : "all changes saved";
}

async function showPair(id, { push = true } = {}) {
  const t0 = performance.now();
  let d;
  try { d = await fetchDetail(id); } catch (err) { status(`could not load pair ${id}: ${err.message}`, "error"); return; }
  rememberViews();
  state.detail = d;
  state.geo = new SonarGeometry(d.sonar);
  state.cam = d.camera ? new CameraModel(d.camera) : null;
  for (const s of [...state.stores]) if (s !== state.store && !s.pending()) state.stores.delete(s);
  state.store = newStore();
  state.store.readOnly = DATA.can_edit === false;
  state.store.load(d.id, d.boxes || []);
  state.sel = null; state.edge = null;
  configurePanes();
  drawNow();
  const urlQuery = DATA.filter_query ? `?${DATA.filter_query}` : "";
  if (push) history.pushState({ id: d.id }, "", `/pairs/${d.id}${urlQuery}`);
  document.title = `Pair ${d.index ?? d.id} · ${DATA.survey_name || "review"} · KnOTS Studio`;
  const { prev, next } = neighbours(d);
  $("#prev-btn").disabled = prev == null;
  $("#next-btn").disabled = next == null;
  const ready = Promise.allSettled([loadImage(sonarUrl(d)).ready, loadImage(opticalUrl(d)).ready]);
  await refreshImages();
  await ready;
  if (d !== state.detail) return;
  drawNow();
  const shown = performance.now() - t0;
  window.knotsReview.timings.lastShowMs = shown;
  window.knotsReview.shownId = d.id;
  document.body.dataset.pairId = String(d.id);
  announce(`Pair ${d.index ?? d.id}: ${boxesOf("sonar").length} sonar boxes, ${d.review?.status || "unreviewed"}`);
  prefetch(d);
}

async function go(delta) {
  const { prev, next } = neighbours(state.detail);
  const id = delta > 0 ? next : prev;
  if (id == null) { status(delta > 0 ? "this is the last pair" : "this is the first pair"); return; }
  window.knotsReview.navStart = performance.now();
  await showPair(id);
  window.knotsReview.timings.lastNavMs = performance.now() - window.knotsReview.navStart;
}

async function loadQueue() {
  if (!DATA.filter_query || !DATA.survey_id) return;
  const params = new URLSearchParams(DATA.filter_query);
  params.set("limit", "1000");
  const ids = [];
  let cursor = null;
  try {
    for (let page = 0; page < 50; page++) {
      if (cursor) params.set("cursor", cursor);
      const res = await api.get(`/api/surveys/${DATA.survey_id}/pairs?${params}`);
      ids.push(...res.data.map((p) => p.id));
      cursor = res.next_cursor;
      if (!cursor) break;
    }
    state.queue = ids;
    if (state.detail && !ids.includes(state.detail.id)) state.queue = [state.detail.id, ...ids];
    if (state.detail) { const { prev, next } = neighbours(state.detail); $("#prev-btn").disabled = prev == null; $("#next-btn").disabled = next == null; prefetch(state.detail); }
    drawAll();
  } catch (err) { status(`could not load the filtered list: ${err.message}`, "error"); }
}

// ---- re-transfer after optical edits --------------------------------------------------------

let retransferQueued = false;
async function scheduleRetransfer() {
  if (state.retransferring) { retransferQueued = true; return; }
  const store = state.store, d = state.detail;
  state.retransferring++;
  status("re-running the transfer…");
  try {
    await store.settle();
    const nd = await api.retransfer(d.id, DATA.preset ? { preset: DATA.preset } : {});
    if (store === state.store) applyRetransfer(nd);
  } catch (err) {
    status(`re-transfer failed: ${err.message}`, "error");
  } finally {
    state.retransferring--;
    if (retransferQueued) { retransferQueued = false; scheduleRetransfer(); }
  }
}

async function refreshDetail(store) {
  try {
    await store.settle();
    const nd = await api.pair(state.detail.id);
    if (store === state.store) applyRetransfer(nd);
  } catch (err) { status(`could not reload the pair: ${err.message}`, "error"); }
}

function applyRetransfer(nd) {
  const d = state.detail;
  if (!d || nd.id !== d.id) return;
  const rev = (d._rev || 0) + 1;
  Object.assign(d, { misses: nd.misses, azimuth_bands: nd.azimuth_bands, matches: nd.matches, _rev: rev });
  const selBox = state.sel ? state.store.get(state.sel) : null;
  state.store.replaceSource("auto", nd.boxes || [], "sonar");
  if (selBox && selBox.source === "auto") { state.sel = null; state.edge = null; }
  state.cache.delete(d.id);
  d.boxes = nd.boxes;
  const n = (nd.boxes || []).filter((b) => b.source === "auto").length;
  status(`transfer re-run: ${n} automatic box${n === 1 ? "" : "es"}`);
  if (state.stage !== "image") refreshImages(); else drawAll();
}

// ---- selection and edits -------------------------------------------------------------------

function paneModality(name = state.active) { return name === "optical" ? "optical" : "sonar"; }

function select(key, edge = null) {
  state.sel = key; state.edge = edge;
  const b = key ? state.store.get(key) : null;
  if (b) state.active = b.modality === "optical" ? "optical" : "sonar";
  drawAll();
  if (b) announce(`${describe(b)}. ${edgeName(edge, b.modality)}`);
}

function imageSize(modality) {
  const d = state.detail;
  return modality === "optical" ? [d.optical.width, d.optical.height] : [d.sonar.width, d.sonar.height];
}

function clampFor(box) {
  const [w, h] = imageSize(box.modality);
  return clampBox(box, w, h);
}

/** Edit a box's geometry; editing an automatic box makes a manual copy so the auto result is kept. */
function editGeometry(key, fields, tag) {
  const store = state.store;
  const b = store.get(key);
  if (!b) return key;
  const next = clampFor({ ...b, ...fields });
  if (b.modality === "sonar" && b.source !== "manual") {
    const nk = store.create({ modality: "sonar", cls: b.cls, x0: next.x0, y0: next.y0, x1: next.x1, y1: next.y1 });
    state.sel = nk;
    status(`made a manual copy of the ${b.source} box (the ${b.source} box is kept for the IOU)`);
    return nk;
  }
  store.update(key, { x0: next.x0, y0: next.y0, x1: next.x1, y1: next.y1 }, { tag });
  return key;
}

function nudge(dx, dy, mode) {
  const store = state.store;
  const b = state.sel && store.get(state.sel);
  if (!b) { status("select a box first (Tab or click)"); return; }
  const fields = {};
  if (mode === "resize") {
    fields.x1 = b.x1 + dx; fields.y1 = b.y1 + dy;
  } else if (state.edge) {
    const e = state.edge;
    const d = e[0] === "x" ? dx : dy;
    if (!d) { status(`the ${edgeName(e, b.modality)} moves with the other arrow keys`); return; }
    fields[e] = b[e] + d;
    const other = { x0: "x1", x1: "x0", y0: "y1", y1: "y0" }[e];
    // An edge cannot pass its opposite edge: the box keeps at least one pixel.
    if (e.endsWith("0")) fields[e] = Math.min(fields[e], b[other] - 1);
    else fields[e] = Math.max(fields[e], b[other] + 1);
  } else {
    const [w, h] = imageSize(b.modality);
    const mx = Math.max(-b.x0, Math.min(dx, w - b.x1)), my = Math.max(-b.y0, Math.min(dy, h - b.y1));
    Object.assign(fields, { x0: b.x0 + mx, x1: b.x1 + mx, y0: b.y0 + my, y1: b.y1 + my });
  }
  const key = editGeometry(state.sel, fields, `nudge-${mode || state.edge || "move"}`);
  state.sel = key;
  const nb = store.get(key);
  announce(`${edgeName(state.edge, nb.modality)}: x ${fmt(nb.x0)}–${fmt(nb.x1)}, y ${fmt(nb.y0)}–${fmt(nb.y1)}`);
}

function cycleEdge(back = false) {
  if (!state.sel) { status("select a box first"); return; }
  const order = [null, "x0", "y0", "x1", "y1"];
  const i = order.indexOf(state.edge);
  state.edge = order[(i + (back ? order.length - 1 : 1)) % order.length];
  drawAll();
  announce(`moving the ${edgeName(state.edge, state.store.get(state.sel).modality)}`);
}

function cycleBox(back) {
  const mod = paneModality();
  const list = boxesOf(mod).sort((a, b) => a.x0 - b.x0 || a.y0 - b.y0);
  if (!list.length) return false;
  const i = list.findIndex((b) => b.key === state.sel);
  const j = i < 0 ? (back ? list.length - 1 : 0) : i + (back ? -1 : 1);
  if (j < 0 || j >= list.length) { select(null); return false; }
  select(list[j].key, null);
  return true;
}

function acceptBox(key) {
  const store = state.store;
  let b = key ? store.get(key) : null;
  if (!b || b.source === "manual" || b.modality !== "sonar") {
    const { unmatchedAuto } = currentMatches();
    b = unmatchedAuto.sort((p, q) => (q.score ?? 0) - (p.score ?? 0))[0];
    if (!b) { status("no automatic box left to accept"); return; }
  }
  const nk = store.create({ modality: "sonar", cls: b.cls, x0: b.x0, y0: b.y0, x1: b.x1, y1: b.y1 }, { acceptFrom: b.id });
  select(nk);
  status(`accepted the ${b.cls} box as manual`);
}

function acceptAll() {
  const { unmatchedAuto } = currentMatches();
  for (const b of unmatchedAuto) state.store.create({ modality: "sonar", cls: b.cls, x0: b.x0, y0: b.y0, x1: b.x1, y1: b.y1 }, { acceptFrom: b.id });
  status(`accepted ${unmatchedAuto.length} automatic box(es)`);
}

function deleteSelected() {
  const key = state.sel;
  if (!key) return;
  const b = state.store.get(key);
  state.store.remove(key);
  select(null);
  status(`deleted the ${b.source} ${b.cls} box (Ctrl+Z brings it back)`);
}

function setClass(cls) {
  if (!CLASSES.includes(cls)) return;
  const b = state.sel && state.store.get(state.sel);
  if (!b) { state.cls = cls; status(`new boxes: ${cls}`); drawAll(); return; }
  if (b.modality === "sonar" && b.source !== "manual") {
    const nk = state.store.create({ modality: "sonar", cls, x0: b.x0, y0: b.y0, x1: b.x1, y1: b.y1 });
    select(nk);
  } else state.store.update(b.key, { cls });
  state.cls = cls;
  status(`class: ${cls}`);
}

function newBoxAtCentre() {
  const mod = paneModality();
  const pane = panes[state.active];
  const [cx, cy] = pane.screenToBox(pane.viewW / 2, pane.viewH / 2);
  const [w, h] = imageSize(mod);
  const size = Math.max(4, Math.round(Math.min(w, h) / 20));
  const box = clampBox({ x0: Math.round(cx - size / 2), y0: Math.round(cy - size / 2), x1: Math.round(cx + size / 2), y1: Math.round(cy + size / 2) }, w, h);
  const key = state.store.create({ modality: mod, cls: state.cls, x0: box.x0, y0: box.y0, x1: box.x1, y1: box.y1 });
  select(key);
}

function undo() { const s = state.store.undo(); if (s) { fixSelection(s.key); status("undone"); } else status("nothing to undo"); }
function redo() { const s = state.store.redo(); if (s) { fixSelection(s.key); status("redone"); } else status("nothing to redo"); }
function fixSelection(key) { state.sel = state.store.get(key) ? key : null; if (!state.sel) state.edge = null; drawAll(); }

// ---- review status ----------------------------------------------------------------------

async function setReview(statusValue, noObject = false, advance = false) {
  const d = state.detail;
  if (DATA.can_edit === false) { state.store.hooks.onReadOnly(); if (advance) await go(1); return; }
  const body = { status: statusValue, no_object: noObject, version: d.review?.version ?? 0 };
  try {
    const res = await api.review(d.id, body);
    d.review = res.review || res;
    // Read the pair back when it is shown again: its boxes may have changed since it was loaded.
    state.cache.delete(d.id);
    drawAll();
    announce(`pair marked ${statusValue}${noObject ? ", no object" : ""}`);
    if (advance) await go(1);
  } catch (err) {
    if (err instanceof ApiError && err.status === 409) {
      showReviewConflict(d, body, err.body?.current);
    } else status(`could not save the review: ${err.message}`, "error");
  }
}

// ---- conflicts ---------------------------------------------------------------------------

function boxText(b) {
  if (!b) return "deleted";
  return `${b.source} ${b.cls}\nx ${fmt(b.x0)}–${fmt(b.x1)}, y ${fmt(b.y0)}–${fmt(b.y1)}\nversion ${b.version ?? "–"}${b.user ? `, by ${b.user}` : ""}${b.updated_at ? `\n${b.updated_at}` : ""}`;
}

function showConflict(store, c) {
  state.conflicts.push({ store, c });
  if (state.conflicts.length === 1) openConflict();
}

function openConflict() {
  const item = state.conflicts[0];
  if (!item) return;
  const { store, c } = item;
  const dlg = $("#conflict-dialog");
  $("#conflict-message").textContent = `Someone else changed this box while you edited it (${c.message}). Nothing is lost: choose which version to keep.`;
  $("#conflict-mine").textContent = boxText(c.mine);
  $("#conflict-theirs").textContent = boxText(c.theirs);
  dlg.dataset.key = c.key;
  dlg.onclose = () => {
    const choice = dlg.returnValue === "theirs" ? "theirs" : "mine";
    store.resolve(c.key, choice);
    if (store === state.store && !store.get(state.sel)) state.sel = null;
    state.conflicts.shift();
    drawAll();
    status(choice === "theirs" ? "took the server's version" : "kept your version");
    if (state.conflicts.length) openConflict();
  };
  dlg.returnValue = "";
  if (!dlg.open) dlg.showModal();
  drawAll();
}

function showReviewConflict(d, mine, theirs) {
  const dlg = $("#conflict-dialog");
  $("#conflict-message").textContent = "Someone else changed this pair's review state. Choose which to keep.";
  $("#conflict-mine").textContent = `${mine.status}${mine.no_object ? " (no object)" : ""}`;
  $("#conflict-theirs").textContent = theirs ? `${theirs.status}${theirs.no_object ? " (no object)" : ""}, version ${theirs.version}${theirs.reviewer ? `, by ${theirs.reviewer}` : ""}` : "unknown";
  dlg.onclose = async () => {
    if (theirs) d.review = theirs;
    if (dlg.returnValue !== "theirs") await setReview(mine.status, mine.no_object);
    drawAll();
  };
  dlg.returnValue = "";
  dlg.showModal();
}

// ---- status line and screen reader announcements ---------------------------------------

let statusTimer = 0;
function status(text, kind = "info") {
  const node = $("#status-line");
  node.textContent = text;
  node.className = `status-${kind}`;
  clearTimeout(statusTimer);
  if (kind !== "error") statusTimer = setTimeout(() => { node.textContent = ""; }, 5000);
  if (kind === "error") console.warn(text);
}

function announce(text) { $("#sr-live").textContent = text; }

// ---- mouse --------------------------------------------------------------------------------

function hitTest(name, sx, sy) {
  const pane = panes[name];
  const mod = paneModality(name);
  const list = boxesOf(mod);
  // The selected box first, then manual boxes over automatic ones, smaller over larger.
  const order = list.sort((a, b) => (b.key === state.sel) - (a.key === state.sel)
    || (b.source === "manual") - (a.source === "manual") || (a.x1 - a.x0) * (a.y1 - a.y0) - (b.x1 - b.x0) * (b.y1 - b.y0));
  for (const b of order) {
    const corners = { x0y0: [b.x0, b.y0], x1y0: [b.x1, b.y0], x1y1: [b.x1, b.y1], x0y1: [b.x0, b.y1] };
    for (const [name2, [x, y]] of Object.entries(corners)) {
      const [px, py] = pane.boxToScreen(x, y);
      if (Math.hypot(px - sx, py - sy) <= HIT_PX) return { box: b, edges: [name2.slice(0, 2), name2.slice(2)] };
    }
    let bestEdge = null, bestDist = HIT_PX;
    for (const e of ["x0", "x1", "y0", "y1"]) {
      const dist = distToPolyline(sx, sy, pane.screenEdge(b, e));
      if (dist <= bestDist) { bestDist = dist; bestEdge = e; }
    }
    if (bestEdge) return { box: b, edges: [bestEdge] };
  }
  for (const b of order) {
    const [x, y] = pane.screenToBox(sx, sy);
    if (x >= b.x0 && x <= b.x1 && y >= b.y0 && y <= b.y1) return { box: b, edges: [] };
  }
  return null;
}

function cursorFor(hit) {
  if (!hit) return "crosshair";
  if (!hit.edges.length) return "move";
  if (hit.edges.length === 2) return "nwse-resize";
  return hit.edges[0][0] === "x" ? "ew-resize" : "ns-resize";
}

function bindPane(name) {
  const pane = panes[name];
  const c = pane.canvas;
  c.addEventListener("contextmenu", (ev) => ev.preventDefault());
  c.addEventListener("focus", () => { state.active = name; c.parentElement.classList.add("active"); });
  c.addEventListener("blur", () => c.parentElement.classList.remove("active"));
  c.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const [sx, sy] = pane.eventPoint(ev);
    pane.zoomAt(sx, sy, Math.exp(-ev.deltaY * (ev.deltaMode ? 0.05 : 0.0015)));
    state.views[viewKey(name)] = pane.getView();
    savePrefsSoon();
    drawAll();
  }, { passive: false });
  c.addEventListener("pointerdown", (ev) => {
    c.focus();
    state.active = name;
    const [sx, sy] = pane.eventPoint(ev);
    c.setPointerCapture(ev.pointerId);
    if (ev.button === 1 || ev.button === 2 || state.space || ev.altKey) {
      state.drag = { kind: "pan", pane, sx, sy };
      c.style.cursor = "grabbing";
      return;
    }
    if (ev.button !== 0) return;
    // Shift+drag always draws, so a new box can start inside (or on the edge of) another one.
    const hit = ev.shiftKey ? null : hitTest(name, sx, sy);
    const [bx, by] = pane.screenToBox(sx, sy);
    if (hit) {
      const b = hit.box;
      select(b.key, hit.edges.length === 1 ? hit.edges[0] : null);
      state.drag = { kind: hit.edges.length ? "resize" : "move", pane, name, key: b.key, edges: hit.edges,
        start: [bx, by], orig: { ...b }, sx, sy, moved: false };
    } else {
      state.drag = { kind: "draw", pane, name, start: [bx, by], sx, sy, box: null };
    }
  });
  c.addEventListener("pointermove", (ev) => {
    const [sx, sy] = pane.eventPoint(ev);
    const drag = state.drag;
    if (!drag || drag.pane !== pane) { c.style.cursor = state.space ? "grab" : cursorFor(hitTest(name, sx, sy)); updateCursorReadout(name, sx, sy); return; }
    if (drag.kind === "pan") {
      pane.panBy(sx - drag.sx, sy - drag.sy); drag.sx = sx; drag.sy = sy;
      state.views[viewKey(name)] = pane.getView();
      drawAll(); return;
    }
    if (!drag.moved && Math.hypot(sx - drag.sx, sy - drag.sy) < 3) return;
    drag.moved = true;
    const [bx, by] = pane.screenToBox(sx, sy);
    const mod = paneModality(name);
    const [w, h] = imageSize(mod);
    if (drag.kind === "draw") {
      drag.box = clampBox({ x0: Math.round(Math.min(drag.start[0], bx)), x1: Math.round(Math.max(drag.start[0], bx)),
        y0: Math.round(Math.min(drag.start[1], by)), y1: Math.round(Math.max(drag.start[1], by)), modality: mod }, w, h);
    } else {
      const o = drag.orig;
      const f = {};
      if (drag.kind === "move") {
        const dx = Math.round(bx - drag.start[0]), dy = Math.round(by - drag.start[1]);
        const mx = Math.max(-o.x0, Math.min(dx, w - o.x1)), my = Math.max(-o.y0, Math.min(dy, h - o.y1));
        Object.assign(f, { x0: o.x0 + mx, x1: o.x1 + mx, y0: o.y0 + my, y1: o.y1 + my });
      } else {
        for (const e of drag.edges) f[e] = Math.round(e[0] === "x" ? bx : by);
      }
      drag.preview = clampBox({ ...o, ...f }, w, h);
      // Live preview without saving; the edit is committed (and saved) on release.
      const cur = state.store.get(drag.key);
      if (cur && cur.source === "manual" || mod === "optical") state.store.boxes.set(drag.key, { ...cur, ...pickGeom(drag.preview) });
      else drag.ghost = drag.preview;
    }
    drawAll();
  });
  const finish = (ev) => {
    const drag = state.drag;
    if (!drag || drag.pane !== pane) return;
    state.drag = null;
    c.style.cursor = "crosshair";
    if (drag.kind === "draw" && drag.box && drag.box.x1 - drag.box.x0 >= 2 && drag.box.y1 - drag.box.y0 >= 2) {
      const key = state.store.create({ modality: paneModality(name), cls: state.cls, ...pickGeom(drag.box) });
      select(key);
    } else if ((drag.kind === "move" || drag.kind === "resize") && drag.moved && drag.preview) {
      const cur = state.store.get(drag.key);
      if (cur) state.store.boxes.set(drag.key, { ...cur, ...pickGeom(drag.orig) });
      const key = editGeometry(drag.key, pickGeom(drag.preview), null);
      select(key, state.edge);
    } else if (drag.kind === "draw" && !drag.moved && ev.type === "pointerup") {
      select(null);
    }
    drawAll();
  };
  c.addEventListener("pointerup", finish);
  c.addEventListener("pointercancel", finish);
}

function pickGeom(b) { return { x0: b.x0, y0: b.y0, x1: b.x1, y1: b.y1 }; }

function updateCursorReadout(name, sx, sy) {
  const [x, y] = panes[name].screenToBox(sx, sy);
  let text = `${name}: x ${fmt(x, 1)}, y ${fmt(y, 1)}`;
  if (name === "sonar" && state.geo) text += ` · ${fmt(state.geo.rangeAt(y), 2)} m, ${fmt(state.geo.bearingAt(x), 1)}°`;
  $("#cursor-readout").textContent = text;
}

// Draw the ghost of an auto box being dragged (it becomes a manual copy on release).
const baseSonarOverlay = sonarPane.overlay;
sonarPane.overlay = (ctx, pane) => {
  baseSonarOverlay(ctx, pane);
  const g = state.drag?.ghost;
  if (g && state.drag.pane === pane) drawBox(ctx, pane, g, { colour: PALETTE.manual, dashed: false, selected: true });
};

let prefsTimer = 0;
function savePrefsSoon() { clearTimeout(prefsTimer); prefsTimer = setTimeout(savePrefs, 400); }

// ---- keyboard ------------------------------------------------------------------------------

const ARROWS = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };

function onKey(ev) {
  const t = ev.target;
  if (t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA") && ev.key !== "Escape") return;
  if (document.querySelector("dialog[open]")) return;
  const k = ev.key;
  // On a focused button or link, Enter, Space and Tab keep their usual meaning.
  if (t && (t.tagName === "BUTTON" || t.tagName === "A") && (k === "Enter" || k === " " || k === "Tab")) return;
  const ctrl = ev.ctrlKey || ev.metaKey;
  if (k === " " && !state.space) { state.space = true; ev.preventDefault(); return; }
  if (k in ARROWS && state.detail) {
    let [dx, dy] = ARROWS[k];
    // In the fan view "up" is farther away, which is +row in the stored polar image.
    if (state.active === "sonar" && state.view === "fan") dy = -dy;
    const step = ev.shiftKey ? 10 : 1;
    if (!state.sel && !ctrl) {
      panes[state.active].panBy(-dx * step * 10, -(state.active === "sonar" && state.view === "fan" ? -dy : dy) * step * 10);
      drawAll(); ev.preventDefault(); return;
    }
    nudge(dx * step, dy * step, ctrl ? "resize" : null);
    ev.preventDefault();
    return;
  }
  if (ctrl && (k === "z" || k === "Z")) { ev.shiftKey ? redo() : undo(); ev.preventDefault(); return; }
  if (ctrl && (k === "y" || k === "Y")) { redo(); ev.preventDefault(); return; }
  if (ctrl) return;
  if (/^[1-9]$/.test(k)) { const cls = CLASSES[Number(k) - 1]; if (cls) setClass(cls); ev.preventDefault(); return; }
  switch (k) {
    case "Tab":
      // Tab walks the boxes while an image has the focus; past the last box it moves on.
      if (t && t.tagName === "CANVAS" && cycleBox(ev.shiftKey)) ev.preventDefault();
      return;
    case "n": case "PageDown": go(1); break;
    case "p": case "PageUp": go(-1); break;
    case "a": acceptBox(state.sel); break;
    case "A": acceptAll(); break;
    case "Delete": case "Backspace": deleteSelected(); break;
    case "e": cycleEdge(false); break;
    case "E": cycleEdge(true); break;
    case "Enter": setReview("reviewed", false, true); break;
    case "r": setReview(state.detail.review?.status === "reviewed" ? "unreviewed" : "reviewed"); break;
    case "o": setReview("reviewed", true, true); break;
    case "s": setReview("skipped", false, true); break;
    case "v": setView(state.view === "fan" ? "polar" : "fan"); break;
    case "u": setUndistort(!state.undistort); break;
    case "g": setStage(STAGES[(STAGES.indexOf(state.stage) + 1) % STAGES.length]); break;
    case "G": setStage(STAGES[(STAGES.indexOf(state.stage) + STAGES.length - 1) % STAGES.length]); break;
    case "b": state.showBands = !state.showBands; $("#bands-toggle").checked = state.showBands; savePrefs(); drawAll(); break;
    case "c": case "Insert": newBoxAtCentre(); break;
    case "w": (state.active === "sonar" ? opticalPane : sonarPane).canvas.focus(); break;
    case "f": if (state.sel) centreOnSelection(); break;
    case "0": panes[state.active].fit(); state.views[viewKey(state.active)] = { fit: true }; savePrefsSoon(); drawAll(); break;
    case "+": case "=": zoomKey(1.25); break;
    case "-": zoomKey(0.8); break;
    case "[": setGain(state.gain / 1.15); break;
    case "]": setGain(state.gain * 1.15); break;
    case "?": openHelp(); break;
    case "Escape":
      if (state.edge) { state.edge = null; drawAll(); } else if (state.sel) select(null);
      break;
    default: return;
  }
  ev.preventDefault();
}

function zoomKey(f) {
  const pane = panes[state.active];
  let sx = pane.viewW / 2, sy = pane.viewH / 2;
  const b = state.sel && state.store.get(state.sel);
  if (b && paneModality() === b.modality) [sx, sy] = pane.boxToScreen((b.x0 + b.x1) / 2, (b.y0 + b.y1) / 2);
  pane.zoomAt(sx, sy, f);
  state.views[viewKey(state.active)] = pane.getView();
  savePrefsSoon(); drawAll();
}

function centreOnSelection() {
  const b = state.store.get(state.sel);
  const pane = panes[b.modality === "optical" ? "optical" : "sonar"];
  const [u, v] = pane.mapping.toView((b.x0 + b.x1) / 2, (b.y0 + b.y1) / 2);
  pane.centreOn(u, v);
  drawAll();
}

document.addEventListener("keydown", onKey);
document.addEventListener("keyup", (ev) => { if (ev.key === " ") state.space = false; });

// ---- controls --------------------------------------------------------------------------------

function setView(view) {
  rememberViews();
  state.view = view;
  $("#view-polar").checked = view === "polar";
  $("#view-fan").checked = view === "fan";
  configurePanes(); savePrefs(); refreshImages();
  announce(`sonar ${view} view`);
}

function setUndistort(on) {
  rememberViews();
  state.undistort = on;
  $("#undistort-toggle").checked = on;
  configurePanes(); savePrefs(); refreshImages();
}

function setStage(stage) {
  state.stage = stage;
  $("#stage-select").value = stage;
  configurePanes(); savePrefs(); refreshImages();
  announce(`showing ${stage === "image" ? "the sonar image" : `the ${stage} stage`}`);
}

function setGain(g) {
  state.gain = Math.max(0.2, Math.min(6, g));
  $("#gain").value = String(state.gain);
  sonarPane.filter = `brightness(${state.gain}) contrast(${state.contrast})`;
  savePrefsSoon(); drawAll();
}

function openHelp() { $("#help-dialog").showModal(); }

function bindControls() {
  $("#prev-btn").addEventListener("click", () => go(-1));
  $("#next-btn").addEventListener("click", () => go(1));
  $("#undo-btn").addEventListener("click", undo);
  $("#redo-btn").addEventListener("click", redo);
  $("#reviewed-btn").addEventListener("click", () => setReview("reviewed", false, true));
  $("#noobject-btn").addEventListener("click", () => setReview("reviewed", true, true));
  $("#skip-btn").addEventListener("click", () => setReview("skipped", false, true));
  $("#accept-btn").addEventListener("click", () => acceptBox(state.sel));
  $("#delete-btn").addEventListener("click", deleteSelected);
  $("#help-btn").addEventListener("click", openHelp);
  $("#view-polar").addEventListener("change", () => setView("polar"));
  $("#view-fan").addEventListener("change", () => setView("fan"));
  $("#undistort-toggle").addEventListener("change", (ev) => setUndistort(ev.target.checked));
  $("#bands-toggle").addEventListener("change", (ev) => { state.showBands = ev.target.checked; savePrefs(); drawAll(); });
  $("#stage-select").addEventListener("change", (ev) => setStage(ev.target.value));
  $("#gain").addEventListener("input", (ev) => setGain(Number(ev.target.value)));
  $("#contrast").addEventListener("input", (ev) => {
    state.contrast = Number(ev.target.value);
    sonarPane.filter = `brightness(${state.gain}) contrast(${state.contrast})`;
    savePrefsSoon(); drawAll();
  });
  $("#sel-class").addEventListener("change", (ev) => setClass(ev.target.value));
  for (const f of ["x0", "y0", "x1", "y1"]) {
    $(`#sel-${f}`).addEventListener("change", (ev) => {
      const v = Number(ev.target.value);
      if (!state.sel || !isFinite(v)) return;
      state.sel = editGeometry(state.sel, { [f]: v }, null);
      drawAll();
    });
  }
  $("#view-polar").checked = state.view === "polar";
  $("#view-fan").checked = state.view === "fan";
  $("#undistort-toggle").checked = state.undistort;
  $("#bands-toggle").checked = state.showBands;
  $("#stage-select").value = state.stage;
  $("#gain").value = String(state.gain);
  $("#contrast").value = String(state.contrast);
  window.addEventListener("popstate", (ev) => { if (ev.state?.id) showPair(ev.state.id, { push: false }); });
  window.addEventListener("beforeunload", (ev) => {
    if ([...state.stores].some((s) => s.pending())) { ev.preventDefault(); ev.returnValue = ""; }
  });
}

// ---- start ---------------------------------------------------------------------------------

bindPane("sonar");
bindPane("optical");
bindControls();
/** Page coordinates of a point in box space (stored pixels) of a pane: lets tests aim the mouse. */
function pagePoint(name, x, y) {
  const pane = panes[name];
  const r = pane.canvas.getBoundingClientRect();
  const [sx, sy] = pane.boxToScreen(x, y);
  return [r.left + sx, r.top + sy];
}
window.knotsReview.api = { go, showPair, select, setView, setStage, serverTimings, pagePoint,
  boxes: () => state.store.list().map(({ key, id, modality, source, cls, x0, y0, x1, y1, version }) => ({ key, id, modality, source, cls, x0, y0, x1, y1, version })),
  selected: () => (state.sel ? state.store.get(state.sel) : null), edge: () => state.edge,
  pending: () => [...state.stores].reduce((n, s) => n + s.pending(), 0),
  settle: () => Promise.all([...state.stores].map((s) => s.settle())) };
showPair(DATA.pair_id, { push: false }).then(() => {
  history.replaceState({ id: DATA.pair_id }, "", location.href);
  window.knotsReview.ready = true;
  window.knotsReview.timings.interactiveMs = performance.now();
  document.body.dataset.ready = "1";
  sonarPane.canvas.focus();
  loadQueue();
});

