// The pair review page: optical and sonar side by side, IOU overlay and box editing.
//
// This module only wires the page together; each concern has its own module:
//   review-settings.js  display settings, kept in localStorage
//   review-pair.js      the pair on screen: loading, images, box store, set, review status
//   review-draw.js      drawing both canvases (sonar-display.js recolours the sonar frame)
//   review-pointer.js   the mouse; review-keys.js the keys and the help overlay
//   review-edit.js      selection and edits (through box-store.js); review-side.js the side panel
//   review-propagate.js a corrected box proposed in the next pairs, accepted pair by pair or all at once
//   history.js          the history panel, restoring through the box store

import { api, serverTimings } from "./api.js";
import { bindHistory } from "./history.js";
import { Pane } from "./pane.js";
import { createDrawing, SonarDisplay } from "./review-draw.js";
import { createEdit } from "./review-edit.js";
import { bindKeys, keyTable, renderHelp } from "./review-keys.js";
import { PairView } from "./review-pair.js";
import { createPointer } from "./review-pointer.js";
import { createPropagate } from "./review-propagate.js";
import { COLOUR_MAPS, Settings } from "./review-settings.js";
import { createSide, status } from "./review-side.js";

const $ = (sel) => document.querySelector(sel);
const DATA = JSON.parse(document.getElementById("page-data").textContent);
window.knotsReview = { ready: false, timings: {} };

const page = {
  data: DATA,
  classes: [...(DATA.classes || [])],
  settings: new Settings(),
  panes: { sonar: new Pane($("#sonar-canvas")), optical: new Pane($("#optical-canvas")) },
  display: new SonarDisplay(),
};
page.panes.sonar.keepView = page.panes.optical.keepView = true;
page.selection = { key: null, edge: null, active: "sonar", cls: page.classes[0] || "object" };
page.pair = new PairView(page);
page.side = createSide(page);
page.draw = createDrawing(page);
page.edit = createEdit(page);
page.pointer = createPointer(page);
page.propagate = createPropagate(page);

// ---- toolbar ---------------------------------------------------------------------------------

const { settings, pair, edit } = page;
page.controls = {
  setGain(g) {
    settings.set("gain", Math.max(0.2, Math.min(6, g)));
    $("#gain").value = String(settings.gain);
    pair.redisplay();
  },
  setBands(on) {
    settings.set("showBands", on);
    $("#bands-toggle").checked = on;
    page.draw.drawAll();
  },
  /** autoContrast, rangeGain, colourMap, contrast: recolour the frame on screen. */
  setDisplay(name, value) {
    settings.set(name, value);
    $("#auto-contrast").checked = settings.autoContrast;
    $("#range-gain").checked = settings.rangeGain;
    $("#colour-map").value = settings.colourMap;
    $("#contrast").value = String(settings.contrast);
    pair.redisplay();
  },
  nextColourMap() {
    page.controls.setDisplay("colourMap", COLOUR_MAPS[(COLOUR_MAPS.indexOf(settings.colourMap) + 1) % COLOUR_MAPS.length]);
  },
  openHelp() { $("#help-dialog").showModal(); $("#help-dialog").scrollTop = 0; },
};

function bindControls() {
  const on = (sel, ev, fn) => $(sel).addEventListener(ev, fn);
  on("#prev-btn", "click", () => pair.go(-1));
  on("#next-btn", "click", () => pair.go(1));
  on("#undo-btn", "click", edit.undo);
  on("#redo-btn", "click", edit.redo);
  on("#reviewed-btn", "click", () => pair.setReview("reviewed", false, true));
  on("#noobject-btn", "click", () => pair.setReview("reviewed", true, true));
  on("#skip-btn", "click", () => pair.setReview("skipped", false, true));
  on("#accept-btn", "click", () => edit.acceptBox());
  on("#delete-btn", "click", edit.deleteSelected);
  on("#help-btn", "click", page.controls.openHelp);
  on("#view-polar", "change", () => pair.setView("polar"));
  on("#view-fan", "change", () => pair.setView("fan"));
  on("#undistort-toggle", "change", (ev) => pair.setUndistort(ev.target.checked));
  on("#bands-toggle", "change", (ev) => page.controls.setBands(ev.target.checked));
  on("#stage-select", "change", (ev) => pair.setStage(ev.target.value));
  on("#gain", "input", (ev) => page.controls.setGain(Number(ev.target.value)));
  on("#contrast", "input", (ev) => page.controls.setDisplay("contrast", Number(ev.target.value)));
  on("#auto-contrast", "change", (ev) => page.controls.setDisplay("autoContrast", ev.target.checked));
  on("#range-gain", "change", (ev) => page.controls.setDisplay("rangeGain", ev.target.checked));
  on("#colour-map", "change", (ev) => page.controls.setDisplay("colourMap", ev.target.value));
  on("#propagate-count", "change", (ev) => {
    const n = Math.round(Number(ev.target.value));
    if (Number.isFinite(n) && n >= 1 && n <= 50) settings.set("propagateCount", n);
    ev.target.value = String(settings.propagateCount);
  });
  on("#sel-class", "change", (ev) => edit.setClass(ev.target.value));
  for (const f of ["x0", "y0", "x1", "y1"]) {
    on(`#sel-${f}`, "change", (ev) => {
      const v = Number(ev.target.value);
      if (!page.selection.key || !isFinite(v)) return;
      page.selection.key = edit.editGeometry(page.selection.key, { [f]: v });
      page.draw.drawAll();
    });
  }
  $("#view-polar").checked = settings.view === "polar";
  $("#view-fan").checked = settings.view === "fan";
  $("#undistort-toggle").checked = settings.undistort;
  $("#bands-toggle").checked = settings.showBands;
  $("#stage-select").value = settings.stage;
  $("#gain").value = String(settings.gain);
  $("#contrast").value = String(settings.contrast);
  $("#auto-contrast").checked = settings.autoContrast;
  $("#range-gain").checked = settings.rangeGain;
  $("#colour-map").value = settings.colourMap;
  $("#propagate-count").value = String(settings.propagateCount);
  window.addEventListener("popstate", (ev) => { if (ev.state?.id) pair.show(ev.state.id, { push: false }); });
  window.addEventListener("pagehide", () => settings.save());
  window.addEventListener("beforeunload", (ev) => {
    if (pair.pendingSaves()) { ev.preventDefault(); ev.returnValue = ""; }
  });
}

// ---- start ---------------------------------------------------------------------------------

page.pointer.bindPane("sonar");
page.pointer.bindPane("optical");
bindControls();
const keys = keyTable(page);
bindKeys(page, keys);
renderHelp(keys, $("#help-cols"));
const historyPanel = bindHistory({
  pairId: () => pair.detail?.id ?? DATA.pair_id,
  onError: (err) => status(`could not restore: ${err.message}`, "error"),
  async restore(entry) {
    const store = pair.store;
    if (!store) throw new Error("the pair is still loading; try again in a moment");
    await store.settle();
    let version = null;
    try { version = (await api.box(entry.box_id)).version; } catch (err) { if (err.status !== 404) throw err; }
    const key = await store.restoreRevision(entry.id, entry.box_id, version);
    if (store === pair.store) edit.select(key);
    status(`restored box ${entry.box_id} as of ${new Date(entry.at).toLocaleString()}`);
  },
});

/** Page coordinates of a point in box space (stored pixels) of a pane: lets tests aim the mouse. */
function pagePoint(name, x, y) {
  const pane = page.panes[name];
  const r = pane.canvas.getBoundingClientRect();
  const [sx, sy] = pane.boxToScreen(x, y);
  return [r.left + sx, r.top + sy];
}

// What tests and benchmarks read: the page's state, read-only, and a few entry points.
const state = {};
for (const [name, get] of Object.entries({
  detail: () => pair.detail, geo: () => pair.geo, queue: () => pair.queue, views: () => pair.views,
  view: () => settings.view, stage: () => settings.stage, settings: () => settings,
  sel: () => page.selection.key, active: () => page.selection.active,
})) Object.defineProperty(state, name, { get, enumerable: true });
window.knotsReview.state = state;
window.knotsReview.api = { go: (d) => pair.go(d), showPair: (id, o) => pair.show(id, o), select: edit.select,
  setView: (v) => pair.setView(v), setStage: (s) => pair.setStage(s), serverTimings, pagePoint, history: historyPanel,
  boxes: () => pair.store.list().map(({ key, id, modality, source, cls, x0, y0, x1, y1, version }) => ({ key, id, modality, source, cls, x0, y0, x1, y1, version })),
  selected: () => (page.selection.key ? pair.store.get(page.selection.key) : null), edge: () => page.selection.edge,
  /** The sonar frame on screen: its URL and the contrast window used for it. */
  shownSonar: () => { const img = page.panes.sonar.image; return img ? { src: img.dataset?.src ?? img.src, window: img.window ?? null } : null; },
  sonarView: () => { const p = page.panes.sonar; return { scale: p.scale, aspect: p.aspect, tx: p.tx, ty: p.ty, viewW: p.viewW, viewH: p.viewH, contentW: p.contentW, contentH: p.contentH }; },
  /** The recoloured sonar frame drawn under the boxes (a canvas), and a redraw of both panes now. */
  sonarFrame: () => page.panes.sonar.image,
  redraw: () => page.draw.drawNow(),
  pending: () => pair.pendingSaves(),
  /** Proposals from a followed box: those on the pair on screen, and how many pairs hold some. */
  proposals: () => page.propagate.list(), proposalPairs: () => page.propagate.pending(),
  allProposals: () => page.propagate.all(), proposing: () => page.propagate.busy(),
  settle: () => pair.settle() };

pair.show(DATA.pair_id, { push: false }).then(() => {
  history.replaceState({ id: DATA.pair_id }, "", location.href);
  window.knotsReview.ready = true;
  window.knotsReview.timings.interactiveMs = performance.now();
  document.body.dataset.ready = "1";
  page.panes.sonar.canvas.focus();
  pair.loadQueue();
});
