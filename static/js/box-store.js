// The review page's box model: local edits with undo/redo, each saved at once.
//
// Every box has a local key that survives undo/redo (a deleted box re-created by redo gets a
// new server id but keeps its key). Saving is a per-key loop that compares the wanted state
// with the last state the server confirmed and sends the one request that closes the gap, so
// fast key-repeat nudges collapse into few PATCHes and nothing is sent out of order.

const GEOMETRY = ["x0", "y0", "x1", "y1"];
const FIELDS = [...GEOMETRY, "cls"];

export function sameFields(a, b) {
  if (!a || !b) return a === b;
  return FIELDS.every((f) => a[f] === b[f]);
}

function pickGeometry(box) {
  const out = {};
  for (const f of GEOMETRY) out[f] = box[f];
  return out;
}

function pick(box) {
  const out = {};
  for (const f of FIELDS) out[f] = box[f];
  return out;
}

let keyCounter = 0;
const newKey = () => `k${++keyCounter}`;

export class BoxStore {
  /**
   * @param {object} api  the client in api.js (createBox, patchBox, deleteBox, acceptBox)
   * @param {object} hooks  onChange(), onSaved(key, box), onConflict(conflict), onError(err, key)
   */
  constructor(api, hooks = {}) {
    this.api = api;
    this.hooks = hooks;
    this.pairId = null;
    this.boxes = new Map();      // key -> wanted box (null/absent = deleted)
    this.server = new Map();     // key -> last confirmed server box or null
    this.inflight = new Map();   // key -> promise of the running save loop
    this.blocked = new Map();    // key -> conflict waiting for the reviewer
    this.errors = new Map();     // key -> last failed save (retried on the next edit)
    this.undoStack = [];
    this.redoStack = [];
    this.coalesce = null;        // {key, tag, until} of the last nudge, merged into one undo step
    this.previews = new Map();   // key -> box shown while a drag is under way (never saved)
    this.readOnly = false;
  }

  load(pairId, boxes) {
    this.pairId = pairId;
    this.boxes.clear(); this.server.clear(); this.blocked.clear(); this.errors.clear(); this.previews.clear();
    this.undoStack = []; this.redoStack = []; this.coalesce = null;
    for (const b of boxes) {
      const key = newKey();
      this.boxes.set(key, { ...b, key });
      this.server.set(key, { ...b });
    }
    this.changed();
  }

  /** Replace the server-derived boxes of one source (e.g. auto after a re-transfer) without history. */
  replaceSource(source, boxes, modality = "sonar") {
    for (const [key, b] of [...this.boxes]) {
      if (b && b.source === source && b.modality === modality) { this.boxes.delete(key); this.server.delete(key); }
    }
    for (const b of boxes) {
      if (b.source !== source || b.modality !== modality) continue;
      const key = newKey();
      this.boxes.set(key, { ...b, key });
      this.server.set(key, { ...b });
    }
    this.changed();
  }

  list() { return this.shown().filter(Boolean); }
  get(key) { return this.previews.get(key) || this.boxes.get(key) || null; }
  keyOfId(id) {
    for (const map of [this.boxes, this.server]) for (const [k, b] of map) if (b && b.id === id) return k;
    return null;
  }
  pending() { return this.inflight.size + this.blocked.size; }
  canUndo() { return this.undoStack.length > 0; }
  canRedo() { return this.redoStack.length > 0; }

  /** How far the save of one box has got: "conflict", "saving", "error", "saved" or "unsaved". */
  boxState(key) {
    if (this.blocked.has(key)) return "conflict";
    if (this.inflight.has(key)) return "saving";
    if (this.errors.has(key)) return "error";
    return this.boxes.get(key)?.id ? "saved" : "unsaved";
  }

  /** The toolbar's save state: requests out (or blocked on a conflict) and the words for it. */
  saveState() {
    const n = this.pending();
    return { pending: n, text: n ? `saving ${n}…` : "all changes saved" };
  }

  // ---- previews (a drag in progress: shown, not saved, not in the history) ---------------

  /** Show a box with other geometry until `endPreview`; nothing is saved or recorded. */
  preview(key, geometry) {
    const cur = this.boxes.get(key);
    if (!cur) return;
    this.previews.set(key, { ...cur, ...pickGeometry(geometry), key });
    this.changed();
  }

  endPreview(key) {
    if (this.previews.delete(key)) this.changed();
  }

  shown() {
    if (!this.previews.size) return [...this.boxes.values()];
    return [...this.boxes].map(([k, b]) => (b && this.previews.get(k)) || b);
  }

  changed() { this.hooks.onChange?.(); }

  // ---- edits (each one undoable) -------------------------------------------------------

  create(fields, { acceptFrom = null } = {}) {
    const key = newKey();
    const box = { id: null, version: null, source: "manual", modality: "sonar", pair_id: this.pairId, ...fields, key };
    if (acceptFrom != null) box.acceptFrom = acceptFrom;
    this.server.set(key, null);
    this.record({ key, before: null, after: box });
    return key;
  }

  /** Change fields of a box; a `tag` merges repeated edits of the same kind (nudges) into one step. */
  update(key, fields, { tag = null } = {}) {
    const before = this.boxes.get(key);
    if (!before) return;
    const after = { ...before, ...fields };
    if (sameFields(before, after)) return;
    const now = performance.now();
    const c = this.coalesce;
    if (tag && c && c.key === key && c.tag === tag && now < c.until && this.undoStack.length
        && this.undoStack[this.undoStack.length - 1].key === key) {
      this.undoStack[this.undoStack.length - 1].after = after;
      this.coalesce.until = now + 1200;
      this.redoStack = [];
      this.apply(key, after);
      return;
    }
    this.record({ key, before, after });
    this.coalesce = tag ? { key, tag, until: now + 1200 } : null;
  }

  /**
   * Change a box's geometry or class. A sonar box that is not manual is left as the method
   * made it (so its IOU stays measurable) and a manual copy with the new fields is created:
   * returns the key of the box that now carries the edit.
   */
  edit(key, fields, { tag = null } = {}) {
    const b = this.boxes.get(key);
    if (!b) return key;
    if (b.modality === "sonar" && b.source !== "manual") return this.manualCopy(key, fields);
    this.update(key, fields, { tag });
    return key;
  }

  /** A new manual sonar box copied from `key` (with `fields` changed); `accept` records its origin. */
  manualCopy(key, fields = {}, { accept = false } = {}) {
    const b = this.boxes.get(key);
    if (!b) return null;
    const copy = { modality: "sonar", cls: b.cls, ...pickGeometry(b), ...fields };
    return this.create(copy, { acceptFrom: accept ? b.id : null });
  }

  remove(key) {
    const before = this.boxes.get(key);
    if (!before) return;
    this.record({ key, before, after: null });
  }

  record(step) {
    if (this.readOnly) { this.hooks.onReadOnly?.(); return; }
    this.undoStack.push(step);
    if (this.undoStack.length > 500) this.undoStack.shift();
    this.redoStack = [];
    this.coalesce = null;
    this.apply(step.key, step.after);
  }

  undo() {
    if (this.readOnly) return null;
    const step = this.undoStack.pop();
    if (!step) return null;
    this.redoStack.push(step);
    this.coalesce = null;
    this.apply(step.key, step.before);
    return step;
  }

  redo() {
    const step = this.redoStack.pop();
    if (!step) return null;
    this.undoStack.push(step);
    this.coalesce = null;
    this.apply(step.key, step.after);
    return step;
  }

  apply(key, box) {
    if (box) {
      const cur = this.boxes.get(key);
      // Keep the server identity (id, version) the save loop learned; edits carry only fields.
      this.boxes.set(key, { ...box, id: cur?.id ?? box.id ?? null, version: cur?.version ?? box.version ?? null, key });
    } else {
      this.boxes.set(key, null);
    }
    this.changed();
    this.errors.delete(key);
    this.save(key);
  }

  // ---- saving --------------------------------------------------------------------------

  save(key) {
    if (this.blocked.has(key)) return this.inflight.get(key);
    if (this.inflight.has(key)) return this.inflight.get(key);
    const run = this.loop(key).finally(() => {
      this.inflight.delete(key);
      const want = this.boxes.get(key) || null, have = this.server.get(key) || null;
      if (!this.blocked.has(key) && !this.errors.has(key) && !(want ? sameFields(want, have) : !have)) this.save(key);
      this.changed();
    });
    this.inflight.set(key, run);
    this.changed();
    return run;
  }

  async loop(key) {
    for (let guard = 0; guard < 50; guard++) {
      const want = this.boxes.get(key) || null;
      const have = this.server.get(key) || null;
      if (!want && !have) return;
      if (want && have && sameFields(want, have)) return;
      try {
        let result;
        if (want && !have) {
          if (want.acceptFrom != null && !want.acceptedOnce) {
            result = await this.api.acceptBox(want.acceptFrom);
            want.acceptedOnce = true;
          } else {
            result = await this.api.createBox(this.pairId, {
              modality: want.modality, source: "manual", ...pick(want),
            });
          }
          if (result.retransfer) this.hooks.onRetransfer?.(result.retransfer);
          this.confirm(key, result.box || result, !!result.retransfer);
        } else if (want && have) {
          const result = await this.api.patchBox(have.id, { version: have.version, ...pick(want) });
          if (result.retransfer) this.hooks.onRetransfer?.(result.retransfer);
          this.confirm(key, result.box || result, !!result.retransfer);
        } else {
          await this.api.deleteBox(have.id, have.version);
          this.server.set(key, null);
          this.hooks.onSaved?.(key, null, have, false);
        }
      } catch (err) {
        if (err.status === 409 || (err.status === 404 && have)) {
          const current = err.status === 409 ? err.body?.current ?? null : null;
          this.blocked.set(key, { key, mine: want, theirs: current, message: err.message });
          this.hooks.onConflict?.(this.blocked.get(key));
          return;
        }
        this.errors.set(key, err);
        this.hooks.onError?.(err, key);
        return;
      }
    }
  }

  confirm(key, box, retransferred = false) {
    this.server.set(key, { ...box });
    const cur = this.boxes.get(key);
    if (cur) {
      cur.id = box.id; cur.version = box.version;
      cur.created_at = box.created_at; cur.updated_at = box.updated_at;
      cur.range_m = sameFields(cur, box) ? box.range_m : cur.range_m;
      cur.bearing_deg = sameFields(cur, box) ? box.bearing_deg : cur.bearing_deg;
      cur.user = box.user;
      if (cur.source !== box.source && box.source) cur.source = box.source;
    }
    this.hooks.onSaved?.(key, box, cur, retransferred);
  }

  /** Settle a conflict: "mine" re-sends the reviewer's version over the server's; "theirs" takes it. */
  resolve(key, choice) {
    const c = this.blocked.get(key);
    if (!c) return;
    this.blocked.delete(key);
    const theirs = c.theirs;
    this.server.set(key, theirs ? { ...theirs } : null);
    if (choice === "theirs") {
      const cur = this.boxes.get(key);
      if (theirs) this.boxes.set(key, { ...cur, ...theirs, key });
      else this.boxes.set(key, null);
      // Undo steps of this box would now replay a version the reviewer gave up; drop them.
      this.undoStack = this.undoStack.filter((s) => s.key !== key);
      this.redoStack = this.redoStack.filter((s) => s.key !== key);
      this.changed();
    } else {
      const cur = this.boxes.get(key);
      if (cur) { cur.id = theirs ? theirs.id : null; cur.version = theirs ? theirs.version : null; }
      this.save(key);
    }
    this.changed();
  }

  /**
   * Put a box back as one of its revisions on the server, then show the answer in place (no
   * reload). The undo steps of that box are dropped: they would replay versions from before.
   * `version` is the box's current version on the server, or null when it is deleted there.
   */
  async restoreRevision(revisionId, boxId, version) {
    const result = await this.api.restoreRevision(revisionId, version);
    const box = result.box || result;
    if (result.retransfer) this.hooks.onRetransfer?.(result.retransfer);
    let key = this.keyOfId(box.id) ?? this.keyOfId(boxId);
    if (!key) key = newKey();
    this.boxes.set(key, { ...box, key });
    this.server.set(key, { ...box });
    this.errors.delete(key);
    this.undoStack = this.undoStack.filter((st) => st.key !== key);
    this.redoStack = this.redoStack.filter((st) => st.key !== key);
    this.changed();
    this.hooks.onSaved?.(key, box, null, !!result.retransfer);
    return key;
  }

  /** Wait until every save has finished (or is blocked on a conflict). */
  async settle() {
    while (this.inflight.size) await Promise.allSettled([...this.inflight.values()]);
  }
}
