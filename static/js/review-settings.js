// The review page's display settings: each change is kept in localStorage for the next visit.
//
// Zoom and pan are not settings: they are carried from pair to pair while walking a set
// (review-pair.js) and start from a view framing the boxes whenever a pair is opened afresh.

const KEY = "knots.review";
export const COLOUR_MAPS = ["grey", "amber"];
const DEFAULTS = {
  view: "polar", undistort: false, stage: "image", gain: 1, contrast: 1, showBands: true,
  autoContrast: true, rangeGain: false, colourMap: "grey", propagateCount: 10,
};
const CHECK = {
  view: (v) => v === "polar" || v === "fan",
  stage: (v) => typeof v === "string",
  gain: (v) => Number.isFinite(v) && v >= 0.2 && v <= 6,
  contrast: (v) => Number.isFinite(v) && v >= 0.2 && v <= 4,
  colourMap: (v) => COLOUR_MAPS.includes(v),
  propagateCount: (v) => Number.isInteger(v) && v >= 1 && v <= 50,
};

export class Settings {
  constructor(storage = window.localStorage, key = KEY) {
    this.storage = storage;
    this.key = key;
    this.timer = 0;
    let saved;
    try { saved = JSON.parse(storage.getItem(key) || "{}") || {}; } catch { saved = {}; }
    for (const [name, value] of Object.entries(DEFAULTS)) {
      const v = saved[name];
      const ok = v !== undefined && typeof v === typeof value && (CHECK[name] ? CHECK[name](v) : true);
      this[name] = ok ? v : value;
    }
  }

  /** Change one setting; it is written to storage shortly after (a slider sends many changes). */
  set(name, value) {
    if (!(name in DEFAULTS)) throw new Error(`unknown review setting ${name}`);
    this[name] = value;
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.save(), 300);
    return value;
  }

  toggle(name) { return this.set(name, !this[name]); }

  save() {
    clearTimeout(this.timer);
    const out = {};
    for (const name of Object.keys(DEFAULTS)) out[name] = this[name];
    this.storage.setItem(this.key, JSON.stringify(out));
  }
}
