// A zoomable, pannable canvas showing one image with boxes drawn through a coordinate mapping.
//
// Content space is the displayed image's pixel-edge space (polar, fan or optical pixels); box
// space is where boxes are stored (polar pixels for sonar, raw pixels for optical). A mapping
// converts between the two and outlines boxes, so the same editing code works in every view.

export const identityMapping = {
  toView: (x, y) => [x, y],
  fromView: (u, v) => [u, v],
  outline: (b) => [[b.x0, b.y0], [b.x1, b.y0], [b.x1, b.y1], [b.x0, b.y1]],
  edge: (b, e) => (e === "x0" || e === "x1" ? [[b[e], b.y0], [b[e], b.y1]] : [[b.x0, b[e]], [b.x1, b[e]]]),
  rectilinear: true,
};

export function fanMapping(geo) {
  return {
    toView: (x, y) => geo.polarToFan(x, y),
    fromView: (u, v) => geo.fanToPolar(u, v),
    outline: (b) => geo.sectorOutline(b),
    edge: (b, e) => geo.edgeOutline(b, e),
    rectilinear: false,
  };
}

export function cameraMapping(cam) {
  const sample = (pts) => pts.map(([x, y]) => cam.undistort(x, y));
  const line = (ax, ay, bx, by, n = 12) => Array.from({ length: n + 1 }, (_, i) => [ax + (bx - ax) * i / n, ay + (by - ay) * i / n]);
  return {
    toView: (x, y) => cam.undistort(x, y),
    fromView: (u, v) => cam.distort(u, v),
    outline: (b) => sample([...line(b.x0, b.y0, b.x1, b.y0), ...line(b.x1, b.y0, b.x1, b.y1),
      ...line(b.x1, b.y1, b.x0, b.y1), ...line(b.x0, b.y1, b.x0, b.y0)]),
    edge: (b, e) => sample(e === "x0" || e === "x1" ? line(b[e], b.y0, b[e], b.y1) : line(b.x0, b[e], b.x1, b[e])),
    rectilinear: false,
  };
}

/** Distance from point p to the polyline pts (all in screen pixels). */
export function distToPolyline(px, py, pts) {
  let best = Infinity;
  for (let i = 0; i + 1 < pts.length; i++) {
    const [ax, ay] = pts[i], [bx, by] = pts[i + 1];
    const dx = bx - ax, dy = by - ay;
    const len2 = dx * dx + dy * dy;
    const t = len2 ? Math.max(0, Math.min(1, ((px - ax) * dx + (py - ay) * dy) / len2)) : 0;
    best = Math.min(best, Math.hypot(px - (ax + t * dx), py - (ay + t * dy)));
  }
  return best;
}

export class Pane {
  constructor(canvas, { minScale = 0.05, maxScale = 64 } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.image = null;
    this.contentW = 1; this.contentH = 1;
    this.scale = 1; this.tx = 0; this.ty = 0;
    // stretch: the content may be drawn wider than tall (the polar sonar frame, whose columns are
    // beams, not metres) so that it fills the pane; aspect is the x scale over the y scale.
    this.stretch = false; this.aspect = 1;
    this.minScale = minScale; this.maxScale = maxScale;
    this.mapping = identityMapping;
    this.smooth = false;
    this.overlay = null;  // (ctx, pane) => void, drawn in screen space
    this.dpr = window.devicePixelRatio || 1;
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(canvas);
    this.resize();
  }

  resize() {
    const rect = this.canvas.getBoundingClientRect();
    const w = Math.max(1, Math.round(rect.width * this.dpr)), h = Math.max(1, Math.round(rect.height * this.dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      const hadFit = this.isFit, view = this.viewSet && !hadFit ? this.getView() : null;
      this.canvas.width = w; this.canvas.height = h;
      this.updateAspect();
      if (view) this.setView(view); else this.fit();
      this.draw();
    }
  }

  get viewW() { return this.canvas.width / this.dpr; }
  get viewH() { return this.canvas.height / this.dpr; }

  setContent(image, w, h, { stretch = this.stretch } = {}) {
    this.image = image;
    const sizeChanged = w !== this.contentW || h !== this.contentH || stretch !== this.stretch;
    this.contentW = w; this.contentH = h; this.stretch = stretch;
    this.updateAspect();
    if (sizeChanged && !this.keepView) this.fit();
  }

  updateAspect() {
    const a = (this.viewW / this.contentW) / (this.viewH / this.contentH);
    this.aspect = this.stretch ? Math.max(1, Math.min(8, a)) : 1;
  }

  /** The scale (y) at which the whole content just fits the pane. */
  get baseScale() { return Math.min(this.viewW / (this.contentW * this.aspect), this.viewH / this.contentH); }

  fit() {
    const s = this.baseScale * 0.98;
    this.scale = s;
    this.tx = (this.viewW - this.contentW * s * this.aspect) / 2;
    this.ty = (this.viewH - this.contentH * s) / 2;
    this.isFit = true;
    this.viewSet = true;
  }

  /**
   * Show a content rectangle with a margin (a fraction of its size), never zoomed out past the
   * whole content nor in past `maxZoom` times it; the view stays on the content where it can.
   */
  frame(u0, v0, u1, v1, { margin = 0.15, maxZoom = 6 } = {}) {
    const pw = Math.max(u1 - u0, 1), ph = Math.max(v1 - v0, 1);
    u0 -= pw * margin; u1 += pw * margin; v0 -= ph * margin; v1 += ph * margin;
    const base = this.baseScale * 0.98;
    const s = Math.max(base, Math.min(base * maxZoom, this.viewW / ((u1 - u0) * this.aspect), this.viewH / (v1 - v0)));
    this.scale = s;
    const sx = s * this.aspect;
    const clampT = (t, view, size) => (size <= view ? (view - size) / 2 : Math.min(0, Math.max(view - size, t)));
    this.tx = clampT(this.viewW / 2 - ((u0 + u1) / 2) * sx, this.viewW, this.contentW * sx);
    this.ty = clampT(this.viewH / 2 - ((v0 + v1) / 2) * s, this.viewH, this.contentH * s);
    this.isFit = s === base;
    this.viewSet = true;
  }

  /** The view as fractions of content, so it survives a change of image of the same kind. */
  getView() {
    return { scale: this.scale / this.baseScale,
      cx: (this.viewW / 2 - this.tx) / (this.scale * this.aspect) / this.contentW,
      cy: (this.viewH / 2 - this.ty) / this.scale / this.contentH,
      fit: this.isFit };
  }

  setView(v) {
    if (!v || v.fit) { this.fit(); return; }
    this.scale = Math.max(this.minScale, Math.min(this.maxScale, v.scale * this.baseScale));
    this.tx = this.viewW / 2 - v.cx * this.contentW * this.scale * this.aspect;
    this.ty = this.viewH / 2 - v.cy * this.contentH * this.scale;
    this.isFit = false;
    this.viewSet = true;
  }

  zoomAt(sx, sy, factor) {
    const s = Math.max(this.minScale, Math.min(this.maxScale, this.scale * factor));
    const f = s / this.scale;
    this.tx = sx - (sx - this.tx) * f;
    this.ty = sy - (sy - this.ty) * f;
    this.scale = s;
    this.isFit = false;
  }

  panBy(dx, dy) { this.tx += dx; this.ty += dy; this.isFit = false; }

  /** Centre the view on a content point without changing the zoom. */
  centreOn(cx, cy) {
    this.tx = this.viewW / 2 - cx * this.scale * this.aspect;
    this.ty = this.viewH / 2 - cy * this.scale;
    this.isFit = false;
  }

  contentToScreen(cx, cy) { return [cx * this.scale * this.aspect + this.tx, cy * this.scale + this.ty]; }
  screenToContent(sx, sy) { return [(sx - this.tx) / (this.scale * this.aspect), (sy - this.ty) / this.scale]; }
  boxToScreen(x, y) { const [u, v] = this.mapping.toView(x, y); return this.contentToScreen(u, v); }
  screenToBox(sx, sy) { const [u, v] = this.screenToContent(sx, sy); return this.mapping.fromView(u, v); }

  eventPoint(ev) {
    const r = this.canvas.getBoundingClientRect();
    return [ev.clientX - r.left, ev.clientY - r.top];
  }

  /** Screen points of a box outline or one of its edges. */
  screenOutline(box) { return this.mapping.outline(box).map(([u, v]) => this.contentToScreen(u, v)); }
  screenEdge(box, edge) { return this.mapping.edge(box, edge).map(([u, v]) => this.contentToScreen(u, v)); }

  draw() {
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    if (this.image) {
      ctx.save();
      // Pixels stay crisp when zoomed in: reviewers count them when nudging edges.
      ctx.imageSmoothingEnabled = this.scale < 2;
      ctx.drawImage(this.image, this.tx, this.ty, this.contentW * this.scale * this.aspect, this.contentH * this.scale);
      ctx.restore();
    }
    if (this.overlay) this.overlay(ctx, this);
  }
}
