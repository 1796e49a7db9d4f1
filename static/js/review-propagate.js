// Corrections carried to the next pings: the selected sonar box is followed through the next pairs
// of the survey (POST /api/pairs/{id}/boxes/{box_id}/propagate) and proposed there, drawn dashed.
// Nothing is written until the reviewer accepts: this pair's proposals through the box store (one
// undo step each), or those and every one on the later pairs at once (POST /api/boxes, one
// transaction).

import { api } from "./api.js";
import { iou } from "./geometry.js";
import { drawBox } from "./review-draw.js";
import { status } from "./review-side.js";

export const PROPOSAL_COLOUR = "#00e5ff";
// A proposal overlapping a manual box this much is the same object, already boxed: it is dropped.
const SAME_OBJECT_IOU = 0.3;
const FIELDS = ["x0", "y0", "x1", "y1"];

export function createPropagate(page) {
  const byPair = new Map();   // pair id -> [{ track, index, cls, x0, y0, x1, y1, score }]
  let tracks = 0;
  const fromProposals = new Set();   // store keys of boxes accepted from proposals

  const here = () => byPair.get(page.pair.detail?.id) || [];
  const set = (pairId, list) => { if (list.length) byPair.set(pairId, list); else byPair.delete(pairId); };

  // Requests under way, for tests and benchmarks to wait on.
  let busy = 0;
  const tracked = (fn) => async (...args) => {
    busy++;
    try { return await fn(...args); } finally { busy--; }
  };

  /** Follow one saved sonar box of the pair on screen: { n: pairs proposed, stopped: why }, or null. */
  async function follow(store, d, key) {
    await store.settle();
    const saved = store.get(key);
    if (!saved?.id) { status("the box is not saved yet; try again in a moment", "error"); return null; }
    let res;
    try {
      res = await api.post(`/api/pairs/${d.id}/boxes/${saved.id}/propagate?count=${page.settings.propagateCount}`);
    } catch (err) { status(`could not propose the box in the next pairs: ${err.message}`, "error"); return null; }
    const track = ++tracks;
    // The same object followed before (its old proposals overlap the new ones): its later proposals go.
    const replaced = new Set();
    for (const p of res.proposals) {
      for (const q of byPair.get(p.pair_id) || []) if (q.cls === p.cls && iou(q, p) > SAME_OBJECT_IOU) replaced.add(q.track);
    }
    for (const [pairId, list] of [...byPair]) set(pairId, list.filter((q) => !replaced.has(q.track)));
    for (const p of res.proposals) {
      const list = byPair.get(p.pair_id) || [];
      list.push({ track, index: p.index, cls: p.cls, score: p.score, ...Object.fromEntries(FIELDS.map((f) => [f, p[f]])) });
      byPair.set(p.pair_id, list);
    }
    page.draw.drawAll();
    return { n: res.proposals.length, stopped: res.stopped };
  }

  /** Ask for proposals for the selected sonar box over the next `settings.propagateCount` pairs. */
  async function propose() {
    const { pair } = page;
    const key = page.selection.key;
    const b = key ? pair.store.get(key) : null;
    if (!b || b.modality !== "sonar") { status("select the corrected sonar box first, then press t (or Shift+T for all)"); return; }
    if (page.data.can_edit === false) { pair.sayReadOnly(); return; }
    const res = await follow(pair.store, pair.detail, key);
    if (!res) return;
    const why = res.stopped ? ` (stopped: ${res.stopped})` : "";
    status(`proposed the ${b.cls} box in ${res.n} next pair${res.n === 1 ? "" : "s"}${why}; n to walk, y accepts, Shift+Y accepts all`);
  }

  /** The same for every manual sonar box of the pair but those accepted from proposals here. */
  async function proposeAll() {
    const { pair } = page;
    if (page.data.can_edit === false) { pair.sayReadOnly(); return; }
    const store = pair.store, d = pair.detail;
    const keys = store.list().filter((b) => b.modality === "sonar" && b.source === "manual" && !fromProposals.has(b.key))
      .map((b) => b.key);
    if (!keys.length) { status("no corrected sonar box on this pair to propose"); return; }
    let pairs = 0;
    for (const key of keys) {
      const res = await follow(store, d, key);
      if (!res) return;
      pairs = Math.max(pairs, res.n);
    }
    status(`proposed ${keys.length} box${keys.length === 1 ? "" : "es"} over up to ${pairs} next pairs; y accepts, Shift+Y accepts all`);
  }

  /** Accept the proposals on this pair as manual boxes (through the store: undoable); returns how many. */
  function acceptHere() {
    const list = here();
    if (!list.length) { status("no proposal on this pair"); return 0; }
    if (page.data.can_edit === false) { page.pair.sayReadOnly(); return 0; }
    const store = page.pair.store;
    let key = null;
    byPair.delete(page.pair.detail.id);
    for (const p of list) {
      key = store.create({ modality: "sonar", cls: p.cls, x0: p.x0, y0: p.y0, x1: p.x1, y1: p.y1 });
      fromProposals.add(key);
    }
    page.edit.select(key);
    status(`accepted ${list.length} proposed box${list.length === 1 ? "" : "es"}`);
    return list.length;
  }

  /** Accept this pair's proposals and every one on the pairs after it, in one request (those left
   * behind on earlier pairs are not written). */
  async function acceptAll() {
    if (page.data.can_edit === false) { page.pair.sayReadOnly(); return; }
    const { id: current, index } = page.pair.detail;
    const n = here().length ? acceptHere() : 0;
    const rest = [...byPair].filter(([pairId, list]) => pairId !== current && list[0].index > index);
    const boxes = rest.flatMap(([pairId, list]) => list.map((p) => ({ pair_id: pairId, modality: "sonar", cls: p.cls,
      ...Object.fromEntries(FIELDS.map((f) => [f, p[f]])) })));
    if (!boxes.length) { if (!n) status("no proposal left to accept"); return; }
    try {
      await api.post("/api/boxes", { boxes });
    } catch (err) { status(`could not accept the proposals: ${err.message}`, "error"); return; }
    for (const [pairId] of rest) { byPair.delete(pairId); page.pair.cache.delete(pairId); }
    status(`accepted ${n + boxes.length} proposed boxes on ${rest.length + (n ? 1 : 0)} pairs`);
    page.draw.drawAll();
  }

  function dismissHere() {
    const n = here().length;
    byPair.delete(page.pair.detail?.id);
    status(n ? `dropped ${n} proposal${n === 1 ? "" : "s"} on this pair` : "no proposal on this pair");
    page.draw.drawAll();
  }

  /** Drop the proposals that a manual box of the pair already covers (drawn, accepted or moved there). */
  function supersede(store) {
    const list = byPair.get(store.pairId);
    if (!list) return;
    const manual = store.list().filter((b) => b.modality === "sonar" && b.source === "manual");
    set(store.pairId, list.filter((p) => !manual.some((m) => m.cls === p.cls && iou(m, p) > SAME_OBJECT_IOU)));
  }

  function draw(ctx, pane) {
    for (const p of here()) {
      drawBox(ctx, pane, p, { colour: PROPOSAL_COLOUR, dashed: true, selected: false,
        text: `${p.cls} proposed ${(p.score * 100).toFixed(0)}% (y)`, below: true });
    }
  }

  function onShow() {
    const n = here().length;
    if (n) status(`${n} proposed box${n === 1 ? "" : "es"} here (dashed): y accepts, Shift+Y accepts all remaining, x drops`);
  }

  /** What tests read: this pair's proposals, every pair's (by pair id), how many pairs hold some. */
  const list = () => here().map((p) => ({ ...p }));
  const all = () => Object.fromEntries([...byPair].map(([id, l]) => [id, l.map((p) => ({ ...p }))]));
  const pending = () => byPair.size;

  return { propose: tracked(propose), proposeAll: tracked(proposeAll), acceptHere, acceptAll: tracked(acceptAll), dismissHere, supersede, draw, onShow,
    list, all, pending, busy: () => busy };
}
