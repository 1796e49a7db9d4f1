// The mouse on the two canvases: draw, move, resize (edges and corners), pan and zoom.

import { clampBox } from "./geometry.js";
import { distToPolyline } from "./pane.js";
import { fmt } from "./review-side.js";

const HIT_PX = 7;
const geometryOf = (b) => ({ x0: b.x0, y0: b.y0, x1: b.x1, y1: b.y1 });

export function createPointer(page) {
  const state = { drag: null, space: false };
  const sel = page.selection;
  const modalityOf = (name) => (name === "optical" ? "optical" : "sonar");

  /** The box (and edges) under a screen point: the selected box first, manual over auto, small over large. */
  function hitTest(name, sx, sy) {
    const pane = page.panes[name];
    const list = page.pair.store.list().filter((b) => b.modality === modalityOf(name));
    const order = list.sort((a, b) => (b.key === sel.key) - (a.key === sel.key)
      || (b.source === "manual") - (a.source === "manual") || (a.x1 - a.x0) * (a.y1 - a.y0) - (b.x1 - b.x0) * (b.y1 - b.y0));
    for (const b of order) {
      const corners = { x0y0: [b.x0, b.y0], x1y0: [b.x1, b.y0], x1y1: [b.x1, b.y1], x0y1: [b.x0, b.y1] };
      for (const [corner, [x, y]] of Object.entries(corners)) {
        const [px, py] = pane.boxToScreen(x, y);
        if (Math.hypot(px - sx, py - sy) <= HIT_PX) return { box: b, edges: [corner.slice(0, 2), corner.slice(2)] };
      }
      let bestEdge = null, bestDist = HIT_PX;
      for (const e of ["x0", "x1", "y0", "y1"]) {
        const dist = distToPolyline(sx, sy, pane.screenEdge(b, e));
        if (dist <= bestDist) { bestDist = dist; bestEdge = e; }
      }
      if (bestEdge) return { box: b, edges: [bestEdge] };
    }
    const [x, y] = pane.screenToBox(sx, sy);
    for (const b of order) if (x >= b.x0 && x <= b.x1 && y >= b.y0 && y <= b.y1) return { box: b, edges: [] };
    return null;
  }

  function cursorFor(hit) {
    if (!hit) return "crosshair";
    if (!hit.edges.length) return "move";
    if (hit.edges.length === 2) return "nwse-resize";
    return hit.edges[0][0] === "x" ? "ew-resize" : "ns-resize";
  }

  function cursorReadout(name, sx, sy) {
    const [x, y] = page.panes[name].screenToBox(sx, sy);
    const geo = page.pair.geo;
    let text = `${name}: x ${fmt(x, 1)}, y ${fmt(y, 1)}`;
    if (name === "sonar" && geo) text += ` · ${fmt(geo.rangeAt(y), 2)} m, ${fmt(geo.bearingAt(x), 1)}°`;
    document.querySelector("#cursor-readout").textContent = text;
  }

  function bindPane(name) {
    const pane = page.panes[name];
    const c = pane.canvas;
    const { edit, draw } = page;
    c.addEventListener("contextmenu", (ev) => ev.preventDefault());
    c.addEventListener("focus", () => { sel.active = name; c.parentElement.classList.add("active"); });
    c.addEventListener("blur", () => c.parentElement.classList.remove("active"));
    c.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      const [sx, sy] = pane.eventPoint(ev);
      pane.zoomAt(sx, sy, Math.exp(-ev.deltaY * (ev.deltaMode ? 0.05 : 0.0015)));
      edit.keepView(name);
    }, { passive: false });
    c.addEventListener("pointerdown", (ev) => {
      c.focus();
      sel.active = name;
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
        edit.select(b.key, hit.edges.length === 1 ? hit.edges[0] : null);
        state.drag = { kind: hit.edges.length ? "resize" : "move", pane, name, key: b.key, edges: hit.edges,
          start: [bx, by], orig: { ...b }, sx, sy, moved: false };
      } else {
        state.drag = { kind: "draw", pane, name, start: [bx, by], sx, sy, box: null };
      }
    });
    c.addEventListener("pointermove", (ev) => {
      const [sx, sy] = pane.eventPoint(ev);
      const drag = state.drag;
      if (!drag || drag.pane !== pane) { c.style.cursor = state.space ? "grab" : cursorFor(hitTest(name, sx, sy)); cursorReadout(name, sx, sy); return; }
      if (drag.kind === "pan") {
        pane.panBy(sx - drag.sx, sy - drag.sy); drag.sx = sx; drag.sy = sy;
        edit.keepView(name);
        return;
      }
      if (!drag.moved && Math.hypot(sx - drag.sx, sy - drag.sy) < 3) return;
      drag.moved = true;
      const [bx, by] = pane.screenToBox(sx, sy);
      const mod = modalityOf(name);
      const [w, h] = edit.imageSize(mod);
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
        // Shown while dragging, saved on release. An automatic sonar box stays put: its copy is drawn.
        if (o.source === "manual" || mod === "optical") page.pair.store.preview(drag.key, drag.preview);
        else drag.ghost = drag.preview;
      }
      draw.drawAll();
    });
    const finish = (ev) => {
      const drag = state.drag;
      if (!drag || drag.pane !== pane) return;
      state.drag = null;
      c.style.cursor = "crosshair";
      const store = page.pair.store;
      if (drag.kind === "draw" && drag.box && drag.box.x1 - drag.box.x0 >= 2 && drag.box.y1 - drag.box.y0 >= 2) {
        edit.select(store.create({ modality: modalityOf(name), label: sel.label, ...geometryOf(drag.box) }));
      } else if ((drag.kind === "move" || drag.kind === "resize") && drag.moved && drag.preview) {
        store.endPreview(drag.key);
        edit.select(edit.editGeometry(drag.key, geometryOf(drag.preview)), sel.edge);
      } else if (drag.kind === "draw" && !drag.moved && ev.type === "pointerup") {
        edit.select(null);
      }
      draw.drawAll();
    };
    c.addEventListener("pointerup", finish);
    c.addEventListener("pointercancel", finish);
  }

  return { state, bindPane, hitTest };
}
