// The review page's side panel (selected box, box list, misses), the status line, the
// screen-reader announcements and the conflict dialogs.

import { currentMatches } from "./review-draw.js";

const $ = (sel) => document.querySelector(sel);
export const fmt = (v, n = 0) => (v == null || !isFinite(v) ? "–" : Number(v).toFixed(n));
const SAVED = { conflict: "conflict", saving: "saving", error: "error", saved: "✓", unsaved: "…" };

let statusTimer = 0;
export function status(text, kind = "info") {
  const node = $("#status-line");
  node.textContent = text;
  node.className = `status-${kind}`;
  clearTimeout(statusTimer);
  if (kind !== "error") statusTimer = setTimeout(() => { node.textContent = ""; }, 5000);
  if (kind === "error") console.warn(text);
}

export function announce(text) { $("#sr-live").textContent = text; }

function boxText(b) {
  if (!b) return "deleted";
  return `${b.source} ${b.label}\nx ${fmt(b.x0)}–${fmt(b.x1)}, y ${fmt(b.y0)}–${fmt(b.y1)}\nversion ${b.version ?? "–"}${b.user ? `, by ${b.user}` : ""}${b.updated_at ? `\n${b.updated_at}` : ""}`;
}

export function createSide(page) {
  const edgeName = (edge, modality) => {
    if (!edge) return "whole box";
    if (modality === "sonar" && page.settings.view === "fan") return { x0: "port edge", x1: "starboard edge", y0: "near arc", y1: "far arc" }[edge];
    return { x0: "left edge", x1: "right edge", y0: "top edge", y1: "bottom edge" }[edge];
  };

  function describe(b) {
    if (!b) return "";
    const geo = page.pair.geo;
    let s = `${b.source} ${b.label}: x ${fmt(b.x0)}–${fmt(b.x1)}, y ${fmt(b.y0)}–${fmt(b.y1)}`;
    if (b.modality === "sonar" && geo) {
      s += ` (range ${fmt(geo.rangeAt(b.y0), 2)}–${fmt(geo.rangeAt(b.y1), 2)} m,`
        + ` bearing ${fmt(geo.bearingAt(b.x0), 1)}–${fmt(geo.bearingAt(b.x1), 1)}°)`;
    }
    return s;
  }

  function renderSaveState() {
    const pending = page.pair.pendingSaves();
    const node = $("#save-state");
    node.textContent = pending ? `saving ${pending}…` : "all changes saved";
    node.className = pending ? "saving" : "saved";
  }

  function render() {
    const { detail: d, store } = page.pair;
    if (!d) return;
    const { key: selKey, edge, label } = page.selection;
    const sel = selKey ? store.get(selKey) : null;
    $("#sel-readout").textContent = sel ? `${describe(sel)} — moving: ${edgeName(edge, sel.modality)}` : "No box selected. Drag on an image to draw one, or press Tab.";
    const labelSel = $("#sel-class");
    labelSel.disabled = !sel;
    const want = sel ? sel.label : label;
    if (labelSel.value !== want) labelSel.value = want;
    for (const f of ["x0", "y0", "x1", "y1"]) {
      const inp = $(`#sel-${f}`);
      inp.disabled = !sel;
      if (document.activeElement !== inp) inp.value = sel ? fmt(sel[f]) : "";
    }
    const { matches, unmatchedAuto, unmatchedManual } = currentMatches(store);
    const iouOf = new Map();
    for (const m of matches) { iouOf.set(m.auto.key, m.iou); iouOf.set(m.manual.key, m.iou); }
    const rows = store.list().sort((a, b) => (a.modality > b.modality ? -1 : a.modality < b.modality ? 1 : a.x0 - b.x0));
    $("#box-rows").replaceChildren(...rows.map((b) => {
      const tr = document.createElement("tr");
      tr.className = `src-${b.source}${b.key === selKey ? " selected" : ""}`;
      tr.dataset.key = b.key;
      const flag = unmatchedAuto.includes(b) ? "no manual" : unmatchedManual.includes(b) ? "no auto" : "";
      const src = b.modality === "optical" ? "optical" : b.confidence != null ? `${b.source} ${fmt(b.confidence, 2)}` : b.source;
      const cells = [src, b.label, iouOf.has(b.key) ? iouOf.get(b.key).toFixed(2) : flag,
        `${fmt(b.x0)},${fmt(b.y0)}–${fmt(b.x1)},${fmt(b.y1)}`, SAVED[store.boxState(b.key)]];
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
      tr.addEventListener("click", () => { page.edit.select(b.key); page.panes[b.modality === "optical" ? "optical" : "sonar"].canvas.focus(); });
      return tr;
    }));
    renderSaveState();
    $("#undo-btn").disabled = !store.canUndo();
    $("#redo-btn").disabled = !store.canRedo();
    const r = d.review || {};
    $("#review-status").textContent = r.status ? `${r.status}${r.no_object ? " (no object)" : ""}` : "unreviewed";
    $("#review-status").className = `badge status-${r.status || "unreviewed"}`;
    const queue = page.pair.queue;
    const qpos = queue ? queue.indexOf(d.id) : -1;
    $("#pair-pos").textContent = qpos >= 0 ? `${qpos + 1} / ${queue.length} in filter` : `pair ${d.index ?? ""}`;
    $("#pair-meta").textContent = `t = ${fmt(d.timestamp_s, 3)} s, optical gap ${fmt((d.gap_s ?? 0) * 1000, 1)} ms`;
    const misses = d.misses || [];
    const optical = new Map(store.list().filter((b) => b.modality === "optical").map((b) => [b.id, b]));
    $("#miss-list").textContent = misses.length ? misses.map((m) => `${optical.get(m.optical_box_id)?.label ?? "optical box"} (#${m.optical_box_id}): ${m.reason}`).join("; ") : "none";
  }

  // ---- conflicts: the reviewer's version and the server's side by side ------------------------

  const conflicts = [];
  function showConflict(store, c) {
    conflicts.push({ store, c });
    if (conflicts.length === 1) openConflict();
  }

  function openConflict() {
    const item = conflicts[0];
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
      if (store === page.pair.store && !store.get(page.selection.key)) page.selection.key = null;
      conflicts.shift();
      page.draw.drawAll();
      status(choice === "theirs" ? "took the server's version" : "kept your version");
      if (conflicts.length) openConflict();
    };
    dlg.returnValue = "";
    if (!dlg.open) dlg.showModal();
    page.draw.drawAll();
  }

  function showReviewConflict(d, mine, theirs, resend) {
    const dlg = $("#conflict-dialog");
    $("#conflict-message").textContent = "Someone else changed this pair's review state. Choose which to keep.";
    $("#conflict-mine").textContent = `${mine.status}${mine.no_object ? " (no object)" : ""}`;
    $("#conflict-theirs").textContent = theirs ? `${theirs.status}${theirs.no_object ? " (no object)" : ""}, version ${theirs.version}${theirs.reviewer ? `, by ${theirs.reviewer}` : ""}` : "unknown";
    dlg.onclose = async () => {
      if (theirs) d.review = theirs;
      if (dlg.returnValue !== "theirs") await resend();
      page.draw.drawAll();
    };
    dlg.returnValue = "";
    dlg.showModal();
  }

  return { render, renderSaveState, describe, edgeName, showConflict, showReviewConflict };
}
