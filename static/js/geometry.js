// Sonar and camera geometry for the browser: the same formulas as app/core/geometry.py and
// app/core/optics.py, so boxes drawn in the fan view are stored as polar pixel edges.

/** Linear interpolation of y(x) on ascending xs, extrapolating with the end slopes. */
function interpExtrap(x, xs, ys) {
  const n = xs.length;
  if (x <= xs[0]) return ys[0] + (x - xs[0]) * (ys[1] - ys[0]) / (xs[1] - xs[0]);
  if (x >= xs[n - 1]) return ys[n - 1] + (x - xs[n - 1]) * (ys[n - 1] - ys[n - 2]) / (xs[n - 1] - xs[n - 2]);
  let lo = 0, hi = n - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (xs[mid] <= x) lo = mid; else hi = mid;
  }
  const t = (x - xs[lo]) / (xs[hi] - xs[lo]);
  return ys[lo] + t * (ys[hi] - ys[lo]);
}

const DEG = Math.PI / 180;

/** The polar grid of one sonar frame plus its fan layout (PairDetail.sonar). */
export class SonarGeometry {
  constructor(sonar) {
    const g = sonar.geometry;
    this.bearings = Float64Array.from(g.bearings_deg);
    this.rangeMin = g.range_min_m;
    this.rangeMax = g.range_max_m;
    this.width = sonar.width ?? this.bearings.length;
    this.height = sonar.height;
    this.rangeStep = (this.rangeMax - this.rangeMin) / (this.height - 1);
    this.index = Float64Array.from(this.bearings, (_, i) => i);
    this.fan = sonar.fan ? { ...sonar.fan } : this.defaultFan();
  }

  /** Range (m) at a pixel-edge row coordinate (row centre r at y = r + 0.5). */
  rangeAt(y) { return this.rangeMin + (y - 0.5) * this.rangeStep; }
  yAtRange(rangeM) { return (rangeM - this.rangeMin) / this.rangeStep + 0.5; }
  /** Bearing (deg) at a pixel-edge column coordinate, linear between beam centres. */
  bearingAt(x) { return interpExtrap(x - 0.5, this.index, this.bearings); }
  xAtBearing(bearingDeg) { return interpExtrap(bearingDeg, this.bearings, this.index) + 0.5; }

  defaultFan() {
    const scale = (this.height - 1) / (this.rangeMax - this.rangeMin);
    const lo = this.bearingAt(0) * DEG, hi = this.bearingAt(this.width) * DEG;
    const xLeft = Math.min(0, this.rangeMax * Math.sin(lo), this.rangeMin * Math.sin(lo));
    const xRight = Math.max(0, this.rangeMax * Math.sin(hi), this.rangeMin * Math.sin(hi));
    const yTop = lo <= 0 && hi >= 0 ? this.rangeMax : this.rangeMax * Math.max(Math.cos(lo), Math.cos(hi));
    let yBottom = 0;
    for (const b of this.bearings) yBottom = Math.min(yBottom, this.rangeMax * Math.cos(b * DEG));
    return {
      px_per_m: scale, x_left_m: xLeft, y_top_m: yTop,
      width_px: Math.ceil((xRight - xLeft) * scale) + 1, height_px: Math.ceil((yTop - yBottom) * scale) + 1,
    };
  }

  /** Polar pixel-edge point (x = column, y = row) to fan pixel-edge point (u, v). */
  polarToFan(x, y) {
    const r = Math.max(this.rangeAt(y), 0);
    const b = this.bearingAt(x) * DEG;
    const f = this.fan;
    return [(r * Math.sin(b) - f.x_left_m) * f.px_per_m, (f.y_top_m - r * Math.cos(b)) * f.px_per_m];
  }

  /** Fan pixel-edge point (u, v) to polar pixel-edge point (x, y); may fall outside the image. */
  fanToPolar(u, v) {
    const f = this.fan;
    const xm = f.x_left_m + u / f.px_per_m, ym = f.y_top_m - v / f.px_per_m;
    const r = Math.hypot(xm, ym);
    const b = Math.atan2(xm, ym) / DEG;
    return [this.xAtBearing(b), this.yAtRange(r)];
  }

  /** Fan-view outline of a polar box: an annular sector as a closed list of [u, v] points. */
  sectorOutline(box, steps = 24) {
    const pts = [];
    for (let i = 0; i <= steps; i++) pts.push(this.polarToFan(box.x0 + (box.x1 - box.x0) * i / steps, box.y1));
    for (let i = steps; i >= 0; i--) pts.push(this.polarToFan(box.x0 + (box.x1 - box.x0) * i / steps, box.y0));
    return pts;
  }

  /** Outline of a radial (bearing) edge or a range arc of a polar box, as [u, v] points. */
  edgeOutline(box, edge, steps = 24) {
    const pts = [];
    if (edge === "x0" || edge === "x1") {
      for (let i = 0; i <= steps; i++) pts.push(this.polarToFan(box[edge], box.y0 + (box.y1 - box.y0) * i / steps));
    } else {
      for (let i = 0; i <= steps; i++) pts.push(this.polarToFan(box.x0 + (box.x1 - box.x0) * i / steps, box[edge]));
    }
    return pts;
  }

  clampBox(b) {
    return clampBox(b, this.width, this.height);
  }
}

/** Keep a box inside a width x height image with at least one pixel of extent, edges ordered. */
export function clampBox(b, width, height) {
  let x0 = Math.min(b.x0, b.x1), x1 = Math.max(b.x0, b.x1);
  let y0 = Math.min(b.y0, b.y1), y1 = Math.max(b.y0, b.y1);
  x0 = Math.max(0, Math.min(x0, width - 1));
  y0 = Math.max(0, Math.min(y0, height - 1));
  x1 = Math.max(x0 + 1, Math.min(x1, width));
  y1 = Math.max(y0 + 1, Math.min(y1, height));
  return { ...b, x0, y0, x1, y1 };
}

/** Intersection over union of two pixel-edge boxes. */
export function iou(a, b) {
  const w = Math.min(a.x1, b.x1) - Math.max(a.x0, b.x0);
  const h = Math.min(a.y1, b.y1) - Math.max(a.y0, b.y0);
  if (w <= 0 || h <= 0) return 0;
  const inter = w * h;
  const union = (a.x1 - a.x0) * (a.y1 - a.y0) + (b.x1 - b.x0) * (b.y1 - b.y0) - inter;
  return union > 0 ? inter / union : 0;
}

/** One-to-one matching of auto to manual boxes per class, best IOU first (greedy). */
export function matchBoxes(autoBoxes, manualBoxes) {
  const pairs = [];
  for (const a of autoBoxes) {
    for (const m of manualBoxes) {
      if (a.label !== m.label) continue;
      const v = iou(a, m);
      if (v > 0) pairs.push([v, a, m]);
    }
  }
  pairs.sort((p, q) => q[0] - p[0]);
  const usedA = new Set(), usedM = new Set(), matches = [];
  for (const [v, a, m] of pairs) {
    if (usedA.has(a) || usedM.has(m)) continue;
    usedA.add(a); usedM.add(m);
    matches.push({ auto: a, manual: m, iou: v });
  }
  return {
    matches,
    unmatchedAuto: autoBoxes.filter((a) => !usedA.has(a)),
    unmatchedManual: manualBoxes.filter((m) => !usedM.has(m)),
  };
}

/** Brown-Conrady camera model (camera.json); the undistorted image keeps the same matrix. */
export class CameraModel {
  constructor(cam) {
    this.fx = cam.fx; this.fy = cam.fy; this.cx = cam.cx; this.cy = cam.cy;
    const d = [...(cam.dist || []), 0, 0, 0, 0, 0];
    [this.k1, this.k2, this.p1, this.p2, this.k3] = d;
  }

  distortNormalised(x, y) {
    const r2 = x * x + y * y;
    const radial = 1 + this.k1 * r2 + this.k2 * r2 * r2 + this.k3 * r2 * r2 * r2;
    return [x * radial + 2 * this.p1 * x * y + this.p2 * (r2 + 2 * x * x),
      y * radial + this.p1 * (r2 + 2 * y * y) + 2 * this.p2 * x * y];
  }

  /** Undistorted-image pixel to raw pixel. */
  distort(u, v) {
    const [xd, yd] = this.distortNormalised((u - this.cx) / this.fx, (v - this.cy) / this.fy);
    return [xd * this.fx + this.cx, yd * this.fy + this.cy];
  }

  /** Raw pixel to undistorted-image pixel (fixed-point iteration, as OpenCV does). */
  undistort(u, v) {
    const xd = (u - this.cx) / this.fx, yd = (v - this.cy) / this.fy;
    let x = xd, y = yd;
    for (let i = 0; i < 20; i++) {
      const r2 = x * x + y * y;
      const radial = 1 + this.k1 * r2 + this.k2 * r2 * r2 + this.k3 * r2 * r2 * r2;
      const dx = 2 * this.p1 * x * y + this.p2 * (r2 + 2 * x * x);
      const dy = this.p1 * (r2 + 2 * y * y) + 2 * this.p2 * x * y;
      x = (xd - dx) / radial; y = (yd - dy) / radial;
    }
    return [x * this.fx + this.cx, y * this.fy + this.cy];
  }
}

/** Axis-aligned box enclosing a mapped box (samples along its edges). */
export function mapBox(box, fn, steps = 8) {
  let u0 = Infinity, v0 = Infinity, u1 = -Infinity, v1 = -Infinity;
  const visit = (x, y) => {
    const [u, v] = fn(x, y);
    u0 = Math.min(u0, u); v0 = Math.min(v0, v); u1 = Math.max(u1, u); v1 = Math.max(v1, v);
  };
  for (let i = 0; i <= steps; i++) {
    const t = i / steps;
    visit(box.x0 + (box.x1 - box.x0) * t, box.y0);
    visit(box.x0 + (box.x1 - box.x0) * t, box.y1);
    visit(box.x0, box.y0 + (box.y1 - box.y0) * t);
    visit(box.x1, box.y0 + (box.y1 - box.y0) * t);
  }
  return { ...box, x0: u0, y0: v0, x1: u1, y1: v1 };
}
