// Drawing the review page's two canvases: the sonar frame as the display settings say, the
// azimuth bands, every box with its label, and the box being drawn or dragged.

import { matchBoxes } from "./geometry.js";
import { rangeFactors, renderSonarPixels } from "./sonar-display.js";

export const PALETTE = { auto: "#2ecc40", manual: "#1f8fff", optical_detection: "#ffb000", imported: "#c77dff",
  prediction: "#ff6ec7", selected: "#ffffff", miss: "#ff4136", band: "rgba(255,176,0,0.13)", bandMiss: "rgba(255,65,54,0.16)" };

export function polyPath(ctx, pts, close = true) {
  ctx.beginPath();
  pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  if (close) ctx.closePath();
}

function label(ctx, text, x, y, colour) {
  ctx.font = "12px system-ui, sans-serif";
  const dpr = window.devicePixelRatio || 1;
  const room = ctx.canvas.width / dpr - 4;
  while (text.length > 4 && ctx.measureText(text).width + 8 > room) text = `${text.slice(0, -2)}…`;
  const w = ctx.measureText(text).width + 8;
  // Keep the label of a box in view inside the canvas so long texts (miss reasons) stay readable.
  x = Math.max(2, Math.min(x, ctx.canvas.width / dpr - w - 2));
  y = Math.max(18, Math.min(y, ctx.canvas.height / dpr - 2));
  ctx.fillStyle = "rgba(0,0,0,0.72)";
  ctx.fillRect(x, y - 16, w, 16);
  ctx.fillStyle = colour;
  ctx.fillText(text, x + 4, y - 4);
}

/** Whether screen points cover any of the pane: a box wholly out of view gets no label. */
function inView(pane, pts) {
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  return Math.max(...xs) >= 0 && Math.min(...xs) <= pane.viewW && Math.max(...ys) >= 0 && Math.min(...ys) <= pane.viewH;
}

export function handles(pane, b) {
  const corners = [[b.x0, b.y0], [b.x1, b.y0], [b.x1, b.y1], [b.x0, b.y1]];
  const mids = [[(b.x0 + b.x1) / 2, b.y0], [b.x1, (b.y0 + b.y1) / 2], [(b.x0 + b.x1) / 2, b.y1], [b.x0, (b.y0 + b.y1) / 2]];
  return [...corners, ...mids].map(([x, y]) => pane.boxToScreen(x, y));
}

export function drawBox(ctx, pane, box, { colour, dashed, selected, edge, text, textColour, below = false }) {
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
  if (text && inView(pane, pts)) {
    const left = Math.min(...pts.map((p) => p[0]));
    // Automatic boxes are labelled below, manual ones above, so a matched pair's labels never overlap.
    const y = below ? Math.max(...pts.map((p) => p[1])) + 17 : Math.min(...pts.map((p) => p[1])) - 1;
    label(ctx, text, left, y, textColour || colour);
  }
}

/** Automatic against manual sonar boxes of the pair, one-to-one per class (as app/core/metrics.py). */
export function currentMatches(store) {
  const sonar = store ? store.list().filter((b) => b.modality === "sonar") : [];
  return matchBoxes(sonar.filter((b) => b.source === "auto"), sonar.filter((b) => b.source === "manual"));
}

/**
 * The sonar frame as shown: recoloured once per (image, display settings), kept on a canvas so
 * zooming and panning only copy it. The canvas carries the image's URL in data-src.
 */
export class SonarDisplay {
  constructor() {
    this.cache = new Map();
    this.factorCache = new Map();
  }

  render(img, url, settings, geo, view) {
    const key = [url, settings.autoContrast, settings.rangeGain, settings.gain, settings.contrast, settings.colourMap].join("|");
    let out = this.cache.get(key);
    if (out) return out;
    const w = img.naturalWidth, h = img.naturalHeight;
    out = document.createElement("canvas");
    out.width = w; out.height = h;
    out.dataset.src = url;
    const ctx = out.getContext("2d", { willReadFrequently: true });
    ctx.drawImage(img, 0, 0);
    const pixels = ctx.getImageData(0, 0, w, h);
    let factors = null;
    if (settings.rangeGain && geo) {
      const fk = `${view}|${w}x${h}|${geo.rangeMin}|${geo.rangeMax}`;
      factors = this.factorCache.get(fk);
      if (!factors) { factors = rangeFactors(w, h, geo, view); this.factorCache.set(fk, factors); }
    }
    out.window = renderSonarPixels(pixels.data, { autoContrast: settings.autoContrast, gain: settings.gain,
      contrast: settings.contrast, colourMap: settings.colourMap, factors, ignoreZero: view === "fan" });
    ctx.putImageData(pixels, 0, 0);
    this.cache.set(key, out);
    if (this.cache.size > 12) this.cache.delete(this.cache.keys().next().value);
    return out;
  }
}

/** The overlays of both panes and the once-per-frame redraw. `page` is the shared page context. */
export function createDrawing(page) {
  const { panes, settings } = page;
  const boxesOf = (modality) => (page.pair.store ? page.pair.store.list().filter((b) => b.modality === modality) : []);

  function drawBands(ctx, pane) {
    const d = page.pair.detail;
    if (!settings.showBands || !d) return;
    const missed = new Set((d.misses || []).map((m) => m.optical_box_id));
    for (const band of d.azimuth_bands || []) {
      const b = { x0: band.col0, x1: band.col1, y0: 0, y1: d.sonar.height };
      ctx.fillStyle = missed.has(band.optical_box_id) ? PALETTE.bandMiss : PALETTE.band;
      polyPath(ctx, pane.screenOutline(b));
      ctx.fill();
    }
  }

  function drawDragged(ctx, pane, colour) {
    const drag = page.pointer.drag;
    if (!drag || drag.pane !== pane) return;
    if (drag.kind === "draw" && drag.box) drawBox(ctx, pane, drag.box, { colour, dashed: false, selected: true });
    // An automatic box being dragged stays put: its manual copy is drawn where it goes.
    if (drag.ghost) drawBox(ctx, pane, drag.ghost, { colour: PALETTE.manual, dashed: false, selected: true });
  }

  function drawSonar(ctx, pane) {
    drawBands(ctx, pane);
    const { matches, unmatchedAuto, unmatchedManual } = currentMatches(page.pair.store);
    const iouOf = new Map();
    for (const m of matches) { iouOf.set(m.auto.key, m.iou); iouOf.set(m.manual.key, m.iou); }
    const reviewed = page.pair.detail?.review?.status === "reviewed" || unmatchedManual.length + matches.length > 0;
    const extraAuto = new Set(reviewed ? unmatchedAuto.map((b) => b.key) : []);
    const missedManual = new Set(unmatchedManual.map((b) => b.key));
    const { key: selKey, edge } = page.selection;
    for (const b of boxesOf("sonar")) {
      const selected = selKey === b.key;
      const colour = PALETTE[b.source] || "#ccc";
      let text = b.cls;
      if (b.source === "manual" && iouOf.has(b.key)) text += ` IOU ${iouOf.get(b.key).toFixed(2)}`;
      else if (extraAuto.has(b.key)) text += " extra";
      else if (missedManual.has(b.key)) text += " missed by auto";
      if (b.source !== "manual" && b.score != null) text += ` ${(b.score * 100).toFixed(0)}%`;
      drawBox(ctx, pane, b, { colour, dashed: b.source !== "manual", selected, edge: selected ? edge : null, text,
        below: b.source !== "manual",
        textColour: extraAuto.has(b.key) || missedManual.has(b.key) ? PALETTE.miss : colour });
    }
    page.propagate?.draw(ctx, pane);
    drawDragged(ctx, pane, PALETTE.manual);
  }

  function drawOptical(ctx, pane) {
    const missed = new Map((page.pair.detail?.misses || []).map((m) => [m.optical_box_id, m.reason]));
    const { key: selKey, edge } = page.selection;
    for (const b of boxesOf("optical")) {
      const selected = selKey === b.key;
      const miss = missed.get(b.id);
      drawBox(ctx, pane, b, { colour: miss ? PALETTE.miss : PALETTE.optical_detection, dashed: false, selected,
        edge: selected ? edge : null, text: miss ? `${b.cls} — no sonar box: ${miss}` : b.cls });
    }
    drawDragged(ctx, pane, PALETTE.optical_detection);
  }

  panes.sonar.overlay = drawSonar;
  panes.optical.overlay = drawOptical;

  let frame = 0;
  function drawNow() {
    if (frame) { cancelAnimationFrame(frame); frame = 0; }
    panes.sonar.draw(); panes.optical.draw(); page.side.render();
  }
  function drawAll() {
    if (frame) return;
    frame = requestAnimationFrame(() => { frame = 0; drawNow(); });
  }
  return { drawAll, drawNow, boxesOf };
}
