// Selecting and editing boxes: every edit goes through the pair's box store (one undo step each;
// editing an automatic sonar box makes a manual copy there).

import { clampBox } from "./geometry.js";
import { currentMatches } from "./review-draw.js";
import { announce, fmt, status } from "./review-side.js";

export function createEdit(page) {
  const sel = page.selection;
  const store = () => page.pair.store;
  const modalityOf = (name = sel.active) => (name === "optical" ? "optical" : "sonar");
  const paneOf = (b) => page.panes[b.modality === "optical" ? "optical" : "sonar"];

  function imageSize(modality) {
    const d = page.pair.detail;
    return modality === "optical" ? [d.optical.width, d.optical.height] : [d.sonar.width, d.sonar.height];
  }

  function select(key, edge = null) {
    sel.key = key; sel.edge = edge;
    const b = key ? store().get(key) : null;
    if (b) sel.active = b.modality === "optical" ? "optical" : "sonar";
    page.draw.drawAll();
    if (b) announce(`${page.side.describe(b)}. ${page.side.edgeName(edge, b.modality)}`);
  }

  /** Change a box's geometry (clamped to its image); returns the key of the box that carries it. */
  function editGeometry(key, fields, tag = null) {
    const b = store().get(key);
    if (!b) return key;
    const [w, h] = imageSize(b.modality);
    const next = clampBox({ ...b, ...fields }, w, h);
    const nk = store().edit(key, { x0: next.x0, y0: next.y0, x1: next.x1, y1: next.y1 }, { tag });
    if (nk !== key) status(`made a manual copy of the ${b.source} box (the ${b.source} box is kept for the IOU)`);
    return nk;
  }

  function nudge(dx, dy, mode) {
    const b = sel.key && store().get(sel.key);
    if (!b) { status("select a box first (Tab or click)"); return; }
    const fields = {};
    if (mode === "resize") {
      fields.x1 = b.x1 + dx; fields.y1 = b.y1 + dy;
    } else if (sel.edge) {
      const e = sel.edge;
      const d = e[0] === "x" ? dx : dy;
      if (!d) { status(`the ${page.side.edgeName(e, b.modality)} moves with the other arrow keys`); return; }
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
    sel.key = editGeometry(sel.key, fields, `nudge-${mode || sel.edge || "move"}`);
    const nb = store().get(sel.key);
    announce(`${page.side.edgeName(sel.edge, nb.modality)}: x ${fmt(nb.x0)}–${fmt(nb.x1)}, y ${fmt(nb.y0)}–${fmt(nb.y1)}`);
  }

  function cycleEdge(back = false) {
    if (!sel.key) { status("select a box first"); return; }
    const order = [null, "x0", "y0", "x1", "y1"];
    sel.edge = order[(order.indexOf(sel.edge) + (back ? order.length - 1 : 1)) % order.length];
    page.draw.drawAll();
    announce(`moving the ${page.side.edgeName(sel.edge, store().get(sel.key).modality)}`);
  }

  /** Tab walks the boxes of the active image; past the last one it returns false (focus moves on). */
  function cycleBox(back) {
    const mod = modalityOf();
    const list = store().list().filter((b) => b.modality === mod).sort((a, b) => a.x0 - b.x0 || a.y0 - b.y0);
    if (!list.length) return false;
    const i = list.findIndex((b) => b.key === sel.key);
    const j = i < 0 ? (back ? list.length - 1 : 0) : i + (back ? -1 : 1);
    if (j < 0 || j >= list.length) { select(null); return false; }
    select(list[j].key, null);
    return true;
  }

  function acceptBox(key = sel.key) {
    let b = key ? store().get(key) : null;
    if (!b || b.source === "manual" || b.modality !== "sonar") {
      const { unmatchedAuto } = currentMatches(store());
      b = unmatchedAuto.sort((p, q) => (q.score ?? 0) - (p.score ?? 0))[0];
      if (!b) { status("no automatic box left to accept"); return; }
    }
    select(store().manualCopy(b.key, {}, { accept: true }));
    status(`accepted the ${b.label} box as manual`);
  }

  function acceptAll() {
    const { unmatchedAuto } = currentMatches(store());
    for (const b of unmatchedAuto) store().manualCopy(b.key, {}, { accept: true });
    status(`accepted ${unmatchedAuto.length} automatic box(es)`);
  }

  function deleteSelected() {
    const key = sel.key;
    if (!key) return;
    const b = store().get(key);
    store().remove(key);
    select(null);
    status(`deleted the ${b.source} ${b.label} box (Ctrl+Z brings it back)`);
  }

  function setClass(label) {
    if (!page.classes.includes(label)) return;
    const b = sel.key && store().get(sel.key);
    sel.label = label;
    if (!b) { status(`new boxes: ${label}`); page.draw.drawAll(); return; }
    const nk = store().edit(b.key, { label });
    if (nk !== b.key) select(nk);
    status(`class: ${label}`);
  }

  function newBoxAtCentre() {
    const mod = modalityOf();
    const pane = page.panes[sel.active];
    const [cx, cy] = pane.screenToBox(pane.viewW / 2, pane.viewH / 2);
    const [w, h] = imageSize(mod);
    const size = Math.max(4, Math.round(Math.min(w, h) / 20));
    const box = clampBox({ x0: Math.round(cx - size / 2), y0: Math.round(cy - size / 2), x1: Math.round(cx + size / 2), y1: Math.round(cy + size / 2) }, w, h);
    select(store().create({ modality: mod, label: sel.label, x0: box.x0, y0: box.y0, x1: box.x1, y1: box.y1 }));
  }

  function fixSelection(key) {
    sel.key = store().get(key) ? key : null;
    if (!sel.key) sel.edge = null;
    page.draw.drawAll();
  }
  function undo() { const s = store().undo(); if (s) { fixSelection(s.key); status("undone"); } else status("nothing to undo"); }
  function redo() { const s = store().redo(); if (s) { fixSelection(s.key); status("redone"); } else status("nothing to redo"); }

  // ---- zoom and pan from the keyboard ------------------------------------------------------

  function keepView(name = sel.active) {
    page.pair.views[page.pair.viewKey(name)] = page.panes[name].getView();
    page.draw.drawAll();
  }

  function zoomKey(f) {
    const pane = page.panes[sel.active];
    let sx = pane.viewW / 2, sy = pane.viewH / 2;
    const b = sel.key && store().get(sel.key);
    if (b && modalityOf() === b.modality) [sx, sy] = pane.boxToScreen((b.x0 + b.x1) / 2, (b.y0 + b.y1) / 2);
    pane.zoomAt(sx, sy, f);
    keepView();
  }

  function fit() { page.panes[sel.active].fit(); keepView(); }

  function pan(dx, dy) { page.panes[sel.active].panBy(dx, dy); keepView(); }

  function centreOnSelection() {
    const b = sel.key && store().get(sel.key);
    if (!b) return;
    const pane = paneOf(b);
    const [u, v] = pane.mapping.toView((b.x0 + b.x1) / 2, (b.y0 + b.y1) / 2);
    pane.centreOn(u, v);
    keepView(b.modality === "optical" ? "optical" : "sonar");
  }

  return { select, editGeometry, nudge, cycleEdge, cycleBox, acceptBox, acceptAll, deleteSelected, setClass,
    newBoxAtCentre, undo, redo, zoomKey, fit, pan, centreOnSelection, keepView, imageSize, modalityOf };
}
