// How a sonar frame is shown: automatic contrast per frame, range-compensated gain, colour map.
//
// The server sends 8-bit echo strength. Vendors' viewers stretch each frame between two
// percentiles of its own echoes (a dim frame is as readable as a bright one); the reviewer's
// gain and contrast act on top of that, and a 256-entry lookup table does the colour, so a
// 512 x 1500 frame is recoloured in a few milliseconds and redraws (zoom, pan) reuse the result.

export const PERCENTILES = [0.01, 0.995];

/** Colour maps as 256 x RGB lookup tables: grey, and an amber map of monotonic lightness. */
const STOPS = {
  grey: [[0, 0, 0, 0], [1, 255, 255, 255]],
  // Black through brown and amber to pale yellow: lightness rises evenly, like a sonar console.
  amber: [[0, 0, 0, 0], [0.25, 58, 28, 4], [0.5, 150, 78, 8], [0.75, 230, 152, 32], [1, 255, 236, 170]],
};
export const COLOUR_MAP_NAMES = Object.keys(STOPS);

const lutCache = new Map();
export function colourLut(name) {
  if (lutCache.has(name)) return lutCache.get(name);
  const stops = STOPS[name] || STOPS.grey;
  const lut = new Uint8ClampedArray(256 * 3);
  for (let i = 0; i < 256; i++) {
    const t = i / 255;
    let j = 1;
    while (j < stops.length - 1 && stops[j][0] < t) j++;
    const [t0, ...a] = stops[j - 1], [t1, ...b] = stops[j];
    const f = t1 > t0 ? (t - t0) / (t1 - t0) : 0;
    for (let c = 0; c < 3; c++) lut[i * 3 + c] = Math.round(a[c] + (b[c] - a[c]) * f);
  }
  lutCache.set(name, lut);
  return lut;
}

/** The values at two quantiles of a 256-bin histogram (`lo` < `hi` always). */
export function percentileWindow(hist, [pLo, pHi] = PERCENTILES) {
  let total = 0;
  for (let i = 0; i < 256; i++) total += hist[i];
  if (!total) return [0, 255];
  const want = [pLo * total, pHi * total];
  const out = [0, 255];
  let acc = 0, k = 0;
  for (let i = 0; i < 256 && k < 2; i++) {
    acc += hist[i];
    while (k < 2 && acc >= want[k]) out[k++] = i;
  }
  if (out[1] <= out[0]) out[1] = Math.min(255, out[0] + 1);
  if (out[1] <= out[0]) out[0] = out[1] - 1;
  return out;
}

/** 256-entry table from (range-compensated) echo value to display value: window, gain, contrast. */
export function toneLut([lo, hi], gain = 1, contrast = 1) {
  const lut = new Uint8Array(256);
  for (let i = 0; i < 256; i++) {
    let v = (i - lo) / (hi - lo);
    v = (Math.min(1, Math.max(0, v)) * gain - 0.5) * contrast + 0.5;
    lut[i] = Math.round(255 * Math.min(1, Math.max(0, v)));
  }
  return lut;
}

/**
 * Range gain factor per pixel of a width x height image of the polar or fan view: echo strength
 * falls with range, so each pixel is lifted by its range / mid-range (clamped to 0.25-4).
 */
export function rangeFactors(width, height, geo, view) {
  const out = new Float32Array(width * height);
  const mid = (geo.rangeMin + geo.rangeMax) / 2 || 1;
  const clamp = (r) => Math.min(4, Math.max(0.25, r / mid));
  if (view === "fan") {
    const f = geo.fan, su = f.width_px / width, sv = f.height_px / height;
    for (let v = 0; v < height; v++) {
      const ym = f.y_top_m - ((v + 0.5) * sv) / f.px_per_m;
      for (let u = 0; u < width; u++) out[v * width + u] = clamp(Math.hypot(f.x_left_m + ((u + 0.5) * su) / f.px_per_m, ym));
    }
  } else {
    const sy = geo.height / height;
    for (let y = 0; y < height; y++) out.fill(clamp(geo.rangeAt((y + 0.5) * sy)), y * width, (y + 1) * width);
  }
  return out;
}

/**
 * Recolour RGBA pixels of a grey sonar frame in place. Returns the window used ([lo, hi]).
 * opts: { autoContrast, gain, contrast, colourMap, factors (Float32Array or null), ignoreZero }
 */
export function renderSonarPixels(rgba, opts) {
  const px = new Uint32Array(rgba.buffer, rgba.byteOffset, rgba.length / 4);
  const n = px.length;
  const f = opts.factors;
  // The echo value of each pixel (its red byte, lifted by range when asked), and their histogram.
  const values = f ? new Uint8Array(n) : null;
  const hist = new Uint32Array(256);
  if (f) {
    for (let i = 0; i < n; i++) { const v = Math.min(255, (px[i] & 0xff) * f[i]) | 0; values[i] = v; hist[v]++; }
  } else {
    // Every third pixel is plenty for two percentiles of a frame (a quarter of a million samples).
    for (let i = 0; i < n; i += 3) hist[px[i] & 0xff]++;
  }
  // Fan pixels outside the sonar's sector are zero: leave them out of the window.
  if (opts.ignoreZero) hist[0] = 0;
  const window = opts.autoContrast ? percentileWindow(hist) : [0, 255];
  const tone = toneLut(window, opts.gain ?? 1, opts.contrast ?? 1);
  const lut = colourLut(opts.colourMap || "grey");
  // One 32-bit write per pixel: value -> tone -> colour, packed as the canvas stores it.
  const packed = new Uint32Array(256);
  const probe = new Uint8ClampedArray(packed.buffer);
  for (let v = 0; v < 256; v++) {
    const c = tone[v] * 3;
    probe[v * 4] = lut[c]; probe[v * 4 + 1] = lut[c + 1]; probe[v * 4 + 2] = lut[c + 2]; probe[v * 4 + 3] = 255;
  }
  if (values) for (let i = 0; i < n; i++) px[i] = packed[values[i]];
  else for (let i = 0; i < n; i++) px[i] = packed[px[i] & 0xff];
  return window;
}
