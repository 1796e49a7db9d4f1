// Unit tests of static/js/box-store.js in the test Chromium: the real store and API client over a
// fake fetch that plays the server (versions, 409 conflicts, held answers). Results are left in
// window.storeTestResults for tests/ui/test_box_store.py to read.

import { api } from "/static/js/api.js";
import { BoxStore } from "/static/js/box-store.js";

// ---- a fake server behind window.fetch ----------------------------------------------------

class FakeServer {
  constructor() { this.reset(); }
  reset() {
    this.boxes = new Map(); this.nextId = 100; this.requests = []; this.held = null; this.revisions = new Map();
  }
  add(box) { const b = { version: 1, source: "manual", modality: "sonar", cls: "pot", ...box }; this.boxes.set(b.id, b); return { ...b }; }
  /** Hold every answer until release() (the request is recorded at once). */
  hold() { this.held = []; }
  release() { const h = this.held || []; this.held = null; for (const go of h) go(); }
  json(status, body) {
    return new Response(status === 204 ? null : JSON.stringify(body), { status, headers: status === 204 ? {} : { "content-type": "application/json" } });
  }
  answer(method, path, body) {
    let m;
    if (method === "POST" && (m = /^\/api\/pairs\/(\d+)\/boxes$/.exec(path))) {
      const b = { ...body, id: this.nextId++, version: 1, pair_id: Number(m[1]) };
      this.boxes.set(b.id, b);
      return this.json(201, b);
    }
    if (method === "POST" && (m = /^\/api\/boxes\/(\d+)\/accept$/.exec(path))) {
      const src = this.boxes.get(Number(m[1]));
      const b = { ...src, id: this.nextId++, version: 1, source: "manual" };
      this.boxes.set(b.id, b);
      return this.json(201, { box: b });
    }
    if (method === "PATCH" && (m = /^\/api\/boxes\/(\d+)$/.exec(path))) {
      const cur = this.boxes.get(Number(m[1]));
      if (!cur) return this.json(404, { detail: "no such box" });
      if (cur.version !== body.version) return this.json(409, { detail: "the box changed", current: cur });
      const { version, ...fields } = body;
      const b = { ...cur, ...fields, version: version + 1 };
      this.boxes.set(b.id, b);
      return this.json(200, b);
    }
    if (method === "DELETE" && (m = /^\/api\/boxes\/(\d+)$/.exec(path))) {
      this.boxes.delete(Number(m[1]));
      return this.json(204);
    }
    if (method === "POST" && (m = /^\/api\/revisions\/(\d+)\/restore$/.exec(path))) {
      const rev = this.revisions.get(Number(m[1]));
      const cur = this.boxes.get(rev.id);
      if ((cur?.version ?? null) !== body.version) return this.json(409, { detail: "stale", current: cur ?? null });
      const b = { ...rev, version: (cur?.version ?? 0) + 1 };
      this.boxes.set(b.id, b);
      return this.json(200, b);
    }
    return this.json(404, { detail: `fake server: no route ${method} ${path}` });
  }
  fetch(url, init = {}) {
    const u = new URL(url, location.origin);
    const method = init.method || "GET";
    const body = init.body ? JSON.parse(init.body) : undefined;
    this.requests.push({ method, path: u.pathname + u.search, body, csrf: init.headers?.["X-CSRF-Token"] });
    const reply = () => Promise.resolve(this.answer(method, u.pathname, body));
    if (!this.held) return reply();
    return new Promise((res) => this.held.push(() => res(reply())));
  }
}

const server = new FakeServer();
window.fetch = (url, init) => server.fetch(url, init);

// ---- a very small runner ------------------------------------------------------------------

const tests = [];
const test = (name, fn) => tests.push({ name, fn });
function eq(a, b, what = "") {
  const sa = JSON.stringify(a), sb = JSON.stringify(b);
  if (sa !== sb) throw new Error(`${what} expected ${sb}, got ${sa}`);
}
function ok(v, what) { if (!v) throw new Error(what); }
const geom = (b) => [b.x0, b.y0, b.x1, b.y1];
const tick = () => new Promise((r) => setTimeout(r, 0));

function newStore(hooks = {}) {
  server.reset();
  const calls = { change: 0, conflict: [], saved: [], readOnly: 0, retransfer: [] };
  const store = new BoxStore(api, {
    onChange: () => calls.change++, onConflict: (c) => calls.conflict.push(c), onSaved: (k, b) => calls.saved.push(b),
    onReadOnly: () => calls.readOnly++, onRetransfer: (d) => calls.retransfer.push(d), ...hooks,
  });
  return { store, calls };
}

test("a loaded box is listed and saved; nothing is sent", async () => {
  const { store } = newStore();
  const b = server.add({ id: 1, x0: 10, y0: 20, x1: 30, y1: 40 });
  store.load(7, [b]);
  eq(store.list().map(geom), [[10, 20, 30, 40]]);
  const key = store.keyOfId(1);
  eq(store.boxState(key), "saved");
  eq(store.saveState(), { pending: 0, text: "all changes saved" });
  eq(server.requests.length, 0, "requests");
});

test("a new box is posted once; the save state counts it until the answer", async () => {
  const { store } = newStore();
  store.load(7, []);
  server.hold();
  const key = store.create({ modality: "sonar", cls: "pot", x0: 1, y0: 2, x1: 11, y1: 12 });
  eq(store.boxState(key), "saving");
  eq(store.saveState(), { pending: 1, text: "saving 1…" });
  server.release();
  await store.settle();
  eq(server.requests.map((r) => `${r.method} ${r.path}`), ["POST /api/pairs/7/boxes"]);
  eq(server.requests[0].body, { modality: "sonar", source: "manual", x0: 1, y0: 2, x1: 11, y1: 12, cls: "pot" });
  eq(store.get(key).id, 100, "server id");
  eq(store.boxState(key), "saved");
  eq(store.saveState().pending, 0);
});

test("nudges while a save is out collapse into one more PATCH and one undo step", async () => {
  const { store } = newStore();
  store.load(7, [server.add({ id: 1, x0: 10, y0: 10, x1: 20, y1: 20 })]);
  const key = store.keyOfId(1);
  server.hold();
  for (let i = 1; i <= 10; i++) store.update(key, { x0: 10 + i, x1: 20 + i }, { tag: "nudge-move" });
  await tick();
  server.release();
  await tick();
  server.release();
  await store.settle();
  const patches = server.requests.filter((r) => r.method === "PATCH");
  ok(patches.length >= 1 && patches.length <= 2, `expected 1-2 PATCHes, got ${patches.length}`);
  eq(geom(server.boxes.get(1)), [20, 10, 30, 20], "server box");
  store.undo();
  await store.settle();
  eq(geom(server.boxes.get(1)), [10, 10, 20, 20], "after one undo");
  ok(!store.canUndo(), "the run of nudges was one step");
});

test("editing an automatic sonar box makes a manual copy and leaves the automatic one", async () => {
  const { store } = newStore();
  store.load(7, [server.add({ id: 5, source: "auto", x0: 50, y0: 60, x1: 70, y1: 80 })]);
  const auto = store.keyOfId(5);
  const copy = store.edit(auto, { x1: 75 });
  ok(copy !== auto, "a new key");
  await store.settle();
  eq(geom(store.get(auto)), [50, 60, 70, 80], "auto box");
  eq(store.get(copy).source, "manual");
  eq(server.requests.map((r) => `${r.method} ${r.path}`), ["POST /api/pairs/7/boxes"]);
  eq(geom(server.requests[0].body), [50, 60, 75, 80]);
  // A manual box is edited in place.
  eq(store.edit(copy, { cls: "pan" }), copy);
  await store.settle();
  eq(server.requests[1].method, "PATCH");
});

test("accepting a copy records where it came from (accept endpoint)", async () => {
  const { store } = newStore();
  store.load(7, [server.add({ id: 5, source: "auto", x0: 50, y0: 60, x1: 70, y1: 80 })]);
  const key = store.manualCopy(store.keyOfId(5), {}, { accept: true });
  await store.settle();
  eq(server.requests.map((r) => `${r.method} ${r.path}`), ["POST /api/boxes/5/accept"]);
  eq(store.get(key).source, "manual");
  eq(geom(store.get(key)), [50, 60, 70, 80]);
});

test("a preview is shown but neither saved nor recorded; endPreview puts the box back", async () => {
  const { store } = newStore();
  store.load(7, [server.add({ id: 1, x0: 10, y0: 10, x1: 20, y1: 20 })]);
  const key = store.keyOfId(1);
  store.preview(key, { x0: 12, y0: 10, x1: 40, y1: 20 });
  eq(geom(store.get(key)), [12, 10, 40, 20], "shown");
  eq(store.list().map(geom), [[12, 10, 40, 20]], "listed");
  await tick();
  eq(server.requests.length, 0, "nothing sent");
  ok(!store.canUndo(), "nothing recorded");
  store.endPreview(key);
  eq(geom(store.get(key)), [10, 10, 20, 20], "back");
});

test("a 409 blocks the box; taking the server's version adopts it and drops its undo steps", async () => {
  const { store, calls } = newStore();
  store.load(7, [server.add({ id: 1, x0: 10, y0: 10, x1: 20, y1: 20 })]);
  const key = store.keyOfId(1);
  server.boxes.set(1, { ...server.boxes.get(1), x0: 5, version: 2 });  // someone else moved it
  store.update(key, { x0: 11 });
  await store.settle();
  eq(store.boxState(key), "conflict");
  eq(calls.conflict.length, 1);
  eq(calls.conflict[0].theirs.x0, 5);
  eq(store.saveState().pending, 1, "a blocked box is still pending");
  store.resolve(key, "theirs");
  eq(store.get(key).x0, 5);
  ok(!store.canUndo(), "undo steps of the box are dropped");
  eq(store.saveState().pending, 0);
});

test("keeping mine after a 409 re-sends it on top of the server's version", async () => {
  const { store } = newStore();
  store.load(7, [server.add({ id: 1, x0: 10, y0: 10, x1: 20, y1: 20 })]);
  const key = store.keyOfId(1);
  server.boxes.set(1, { ...server.boxes.get(1), y1: 27, version: 2 });
  store.update(key, { x0: 11 });
  await store.settle();
  store.resolve(key, "mine");
  await store.settle();
  eq(geom(server.boxes.get(1)), [11, 10, 20, 20]);
  eq(server.boxes.get(1).version, 3);
});

test("delete then undo brings the box back under the same key", async () => {
  const { store } = newStore();
  store.load(7, [server.add({ id: 1, x0: 10, y0: 10, x1: 20, y1: 20 })]);
  const key = store.keyOfId(1);
  store.remove(key);
  await store.settle();
  eq(store.list().length, 0);
  ok(!server.boxes.has(1), "deleted on the server");
  store.undo();
  await store.settle();
  eq(store.list().map(geom), [[10, 10, 20, 20]]);
  eq(store.get(key).id, 100, "re-created with a new id, same key");
  eq(server.requests.map((r) => r.method), ["DELETE", "POST"]);
});

test("restoring a revision goes through the store: the box changes in place", async () => {
  const { store, calls } = newStore();
  store.load(7, [server.add({ id: 1, x0: 10, y0: 10, x1: 20, y1: 20 })]);
  const key = store.keyOfId(1);
  store.update(key, { x1: 30 });
  await store.settle();
  server.revisions.set(9, { id: 1, source: "manual", modality: "sonar", cls: "pot", x0: 10, y0: 10, x1: 20, y1: 20 });
  const got = await store.restoreRevision(9, 1, server.boxes.get(1).version);
  eq(got, key, "same key");
  eq(geom(store.get(key)), [10, 10, 20, 20]);
  eq(store.get(key).version, 3);
  eq(store.boxState(key), "saved");
  ok(!store.canUndo(), "its undo steps are dropped");
  const last = server.requests.at(-1);
  eq([last.method, last.path, last.body], ["POST", "/api/revisions/9/restore", { version: 2 }]);
  ok(last.csrf, "a write carries the CSRF header");
  ok(calls.saved.length >= 2, "onSaved is told");
  // An undeleted box that the page no longer lists comes back too.
  store.remove(key);
  await store.settle();
  server.revisions.set(10, { id: 1, source: "manual", modality: "sonar", cls: "pot", x0: 1, y0: 1, x1: 5, y1: 5 });
  const back = await store.restoreRevision(10, 1, null);
  eq(store.list().map(geom), [[1, 1, 5, 5]]);
  ok(back, "a key");
});

test("a read-only store records nothing and says so", async () => {
  const { store, calls } = newStore();
  store.load(7, []);
  store.readOnly = true;
  store.create({ modality: "sonar", cls: "pot", x0: 1, y0: 1, x1: 5, y1: 5 });
  await store.settle();
  eq(store.list().length, 0);
  eq(calls.readOnly, 1);
  eq(server.requests.length, 0);
});

const results = [];
for (const t of tests) {
  try { await t.fn(); results.push({ name: t.name, ok: true }); } catch (err) { results.push({ name: t.name, ok: false, error: String(err?.stack || err) }); }
}
window.storeTestResults = results;
