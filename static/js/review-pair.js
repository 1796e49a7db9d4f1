// The pair on screen: loading it (from the prefetch cache), its images, its box store, the
// filtered set it belongs to, the review status, and re-running the transfer after optical edits.
//
// Images are asked for by URL, and the URL names the pair, view, stage and revision: that URL is
// the request's token. A late answer is drawn only while its URL is still the one the controls
// ask for, so pressing `g` or `v` twice quickly never leaves another stage or view on screen.

import { api, ApiError } from "./api.js";
import { CameraModel, SonarGeometry } from "./geometry.js";
import { cameraMapping, fanMapping, identityMapping } from "./pane.js";
import { announce, status } from "./review-side.js";
import { BoxStore } from "./box-store.js";

const $ = (sel) => document.querySelector(sel);

function withParam(url, params) {
  const u = new URL(url, location.origin);
  for (const [k, v] of Object.entries(params)) if (v != null) u.searchParams.set(k, v);
  return u.pathname + u.search;
}

export class PairView {
  constructor(page) {
    this.page = page;
    this.detail = null; this.store = null; this.geo = null; this.cam = null;
    this.queue = null;
    this.stores = new Set();     // this pair's store and earlier ones still saving
    this.cache = new Map();      // pair id -> promise of its detail
    this.images = new Map();     // url -> { img, ready }
    this.views = {};             // zoom and pan per pane and view, carried while walking the set
    this.want = { sonar: null, optical: null };
    this.retransferring = 0;
    this.retransferQueued = false;
  }

  // ---- images ------------------------------------------------------------------------------

  loadImage(url) {
    let entry = this.images.get(url);
    if (!entry) {
      const img = new Image();
      img.decoding = "async";
      img.src = url;
      entry = { img, ready: img.decode().then(() => img, () => new Promise((res, rej) => {
        if (img.complete && img.naturalWidth) res(img); else { img.onload = () => res(img); img.onerror = rej; }
      })) };
      this.images.set(url, entry);
      if (this.images.size > 80) this.images.delete(this.images.keys().next().value);
    }
    return entry;
  }

  sonarUrl(d, view = this.page.settings.view, stage = this.page.settings.stage) {
    const s = d.sonar;
    let url;
    if (stage === "image") url = view === "fan" ? s.url_fan : s.url_polar;
    else {
      const base = s.url_stage || `/api/pairs/${d.id}/image/stage/{stage}`;
      url = withParam(base.includes("{stage}") ? base.replace("{stage}", stage) : `${base.replace(/\/$/, "")}/${stage}`, { view });
    }
    return d._rev ? withParam(url, { rev: d._rev }) : url;
  }

  opticalUrl(d, undistort = this.page.settings.undistort) {
    return undistort ? d.optical.url_undistorted : d.optical.url_raw;
  }

  /** The recoloured sonar frame of a decoded image, as the display settings say. */
  sonarImage(img, url) {
    const { settings } = this.page;
    return this.page.display.render(img, url, settings, this.geo, settings.view);
  }

  viewKey(name) {
    const s = this.page.settings;
    return name === "sonar" ? `sonar-${s.view}` : `optical-${s.undistort ? "u" : "r"}`;
  }

  rememberViews() {
    for (const [name, pane] of Object.entries(this.page.panes)) if (pane.image) this.views[this.viewKey(name)] = pane.getView();
  }

  /** Mappings, sizes and views of both panes for the current pair and settings. */
  configurePanes() {
    const d = this.detail;
    if (!d) return;
    const { panes, settings } = this.page;
    const fan = settings.view === "fan";
    const sonar = panes.sonar, optical = panes.optical;
    sonar.mapping = fan ? fanMapping(this.geo) : identityMapping;
    const w = fan ? this.geo.fan.width_px : d.sonar.width, h = fan ? this.geo.fan.height_px : d.sonar.height;
    const surl = this.sonarUrl(d);
    const simg = this.loadImage(surl).img;
    // Until the asked-for image arrives, an image of another view is not left under the boxes.
    const keep = sonar.image && sonar.shownView === settings.view && sonar.shownPair === d.id ? sonar.image : null;
    sonar.setContent(simg.complete && simg.naturalWidth ? this.sonarImage(simg, surl) : keep, w, h, { stretch: !fan });
    sonar.shownView = settings.view; sonar.shownPair = d.id;
    optical.mapping = settings.undistort && this.cam ? cameraMapping(this.cam) : identityMapping;
    const oimg = this.loadImage(this.opticalUrl(d)).img;
    optical.setContent(oimg.complete && oimg.naturalWidth ? oimg : (optical.shownPair === d.id ? optical.image : null), d.optical.width, d.optical.height);
    optical.shownPair = d.id;
    for (const name of ["sonar", "optical"]) {
      const view = this.views[this.viewKey(name)];
      if (view) panes[name].setView(view);
      else if (name === "sonar") { this.frameBoxes(); this.views[this.viewKey(name)] = panes[name].getView(); }
      else panes[name].fit();
    }
  }

  /** First view of a pair: its sonar boxes and azimuth bands with a margin (or the whole frame). */
  frameBoxes() {
    const pane = this.page.panes.sonar, d = this.detail;
    const boxes = this.store.list().filter((b) => b.modality === "sonar");
    const y0 = boxes.length ? Math.min(...boxes.map((b) => b.y0)) : 0;
    const y1 = boxes.length ? Math.max(...boxes.map((b) => b.y1)) : d.sonar.height;
    const rects = [...boxes, ...(d.azimuth_bands || []).map((b) => ({ x0: b.col0, x1: b.col1, y0, y1 }))];
    if (!rects.length) { pane.fit(); return; }
    const pts = rects.flatMap((b) => pane.mapping.outline(b));
    const us = pts.map((p) => p[0]), vs = pts.map((p) => p[1]);
    pane.frame(Math.min(...us), Math.min(...vs), Math.max(...us), Math.max(...vs));
  }

  /** Ask for the images the controls name; each answer is drawn only if it is still the one wanted. */
  async refreshImages() {
    const d = this.detail;
    const { panes } = this.page;
    const surl = this.sonarUrl(d), ourl = this.opticalUrl(d);
    this.want = { sonar: surl, optical: ourl };
    const [s, o] = await Promise.allSettled([this.loadImage(surl).ready, this.loadImage(ourl).ready]);
    if (this.want.sonar === surl) {
      if (s.status === "fulfilled") panes.sonar.image = this.sonarImage(s.value, surl);
      else status(`sonar image did not load (${surl})`, "error");
    }
    if (this.want.optical === ourl) {
      if (o.status === "fulfilled") panes.optical.image = o.value;
      else status("optical image did not load", "error");
    }
    this.page.draw.drawAll();
  }

  /** Recolour the sonar frame on screen after a change of gain, contrast, colour map... */
  redisplay() {
    const d = this.detail;
    if (!d) return;
    const url = this.sonarUrl(d);
    const img = this.loadImage(url).img;
    if (this.want.sonar === url && img.complete && img.naturalWidth) this.page.panes.sonar.image = this.sonarImage(img, url);
    this.page.draw.drawAll();
  }

  // ---- display controls --------------------------------------------------------------------

  setView(view) {
    this.rememberViews();
    this.page.settings.set("view", view);
    $("#view-polar").checked = view === "polar";
    $("#view-fan").checked = view === "fan";
    this.configurePanes(); this.refreshImages();
    announce(`sonar ${view} view`);
  }

  setUndistort(on) {
    this.rememberViews();
    this.page.settings.set("undistort", on);
    $("#undistort-toggle").checked = on;
    this.configurePanes(); this.refreshImages();
  }

  setStage(stage) {
    this.rememberViews();
    this.page.settings.set("stage", stage);
    $("#stage-select").value = stage;
    this.configurePanes(); this.refreshImages();
    announce(`showing ${stage === "image" ? "the sonar image" : `the ${stage} stage`}`);
  }

  // ---- loading pairs -----------------------------------------------------------------------

  fetchDetail(id) {
    let p = this.cache.get(id);
    if (!p) {
      // A pair just left may still be saving: read it back only after its saves are answered.
      const saving = [...this.stores].filter((s) => s.pairId === id && s.pending());
      p = saving.length ? Promise.all(saving.map((s) => s.settle())).then(() => api.pair(id)) : api.pair(id);
      p.catch(() => this.cache.delete(id));
      this.cache.set(id, p);
      if (this.cache.size > 12) this.cache.delete(this.cache.keys().next().value);
    }
    return p;
  }

  neighbours(d = this.detail) {
    if (this.queue) {
      const i = this.queue.indexOf(d.id);
      if (i >= 0) return { prev: this.queue[i - 1] ?? null, next: this.queue[i + 1] ?? null };
    }
    return { prev: d.prev_id ?? null, next: d.next_id ?? null };
  }

  prefetch(d) {
    const { prev, next } = this.neighbours(d);
    for (const id of [next, prev]) {
      if (id == null) continue;
      this.fetchDetail(id).then((nd) => {
        const url = this.sonarUrl(nd);
        // Recolour ahead too, so moving on only copies pixels.
        this.loadImage(url).ready.then((img) => this.page.display.render(img, url, this.page.settings,
          new SonarGeometry(nd.sonar), this.page.settings.view), () => {});
        this.loadImage(this.opticalUrl(nd));
      }).catch(() => {});
    }
  }

  pendingSaves() { return [...this.stores].reduce((n, s) => n + s.pending(), 0); }
  settle() { return Promise.all([...this.stores].map((s) => s.settle())); }

  newStore() {
    const page = this.page;
    const store = new BoxStore(api, {
      onChange: () => {
        page.propagate?.supersede(store);
        if (store === this.store) page.draw.drawAll(); else page.side.renderSaveState();
      },
      onSaved: (key, box, prev, retransferred) => {
        // The cached detail of this pair no longer matches the server.
        this.cache.delete(store.pairId);
        if (store !== this.store) return;
        // Optical boxes drive the transfer: re-run it so the automatic sonar boxes follow.
        // (The server re-runs it on every optical edit; a delete answers no detail, so fetch it.)
        if ((box || prev)?.modality === "optical" && !retransferred) {
          if (box) this.scheduleRetransfer(); else this.refreshDetail(store);
        }
      },
      onRetransfer: (detail) => { if (store === this.store) this.applyRetransfer(detail); },
      onConflict: (c) => page.side.showConflict(store, c),
      onReadOnly: () => this.sayReadOnly(),
      onError: (err) => status(`save failed: ${err.message}`, "error"),
    });
    store.readOnly = page.data.can_edit === false;
    this.stores.add(store);
    return store;
  }

  sayReadOnly() {
    status(`${this.page.data.user?.name ?? "you"} can look but not edit (the viewer role); ask an admin for the reviewer role`, "error");
  }

  async show(id, { push = true } = {}) {
    const page = this.page;
    const t0 = performance.now();
    let d;
    try { d = await this.fetchDetail(id); } catch (err) { status(`could not load pair ${id}: ${err.message}`, "error"); return; }
    this.rememberViews();
    this.detail = d;
    this.geo = new SonarGeometry(d.sonar);
    this.cam = d.camera ? new CameraModel(d.camera) : null;
    for (const s of [...this.stores]) if (s !== this.store && !s.pending()) this.stores.delete(s);
    this.store = this.newStore();
    this.store.load(d.id, d.boxes || []);
    page.selection.key = null; page.selection.edge = null;
    this.configurePanes();
    page.draw.drawNow();
    const urlQuery = page.data.filter_query ? `?${page.data.filter_query}` : "";
    if (push) history.pushState({ id: d.id }, "", `/pairs/${d.id}${urlQuery}`);
    document.title = `Pair ${d.index ?? d.id} · ${page.data.survey_name || "review"} · KnOTS Studio`;
    this.updateNavButtons();
    await this.refreshImages();
    if (d !== this.detail) return;
    page.draw.drawNow();
    window.knotsReview.timings.lastShowMs = performance.now() - t0;
    window.knotsReview.shownId = d.id;
    document.body.dataset.pairId = String(d.id);
    announce(`Pair ${d.index ?? d.id}: ${this.store.list().filter((b) => b.modality === "sonar").length} sonar boxes, ${d.review?.status || "unreviewed"}`);
    page.propagate?.onShow();
    this.prefetch(d);
  }

  updateNavButtons() {
    const { prev, next } = this.neighbours();
    $("#prev-btn").disabled = prev == null;
    $("#next-btn").disabled = next == null;
  }

  async go(delta) {
    const { prev, next } = this.neighbours();
    const id = delta > 0 ? next : prev;
    if (id == null) { status(delta > 0 ? "this is the last pair" : "this is the first pair"); return; }
    window.knotsReview.navStart = performance.now();
    await this.show(id);
    window.knotsReview.timings.lastNavMs = performance.now() - window.knotsReview.navStart;
  }

  /** The filtered set of the survey page, so next/previous walk it. */
  async loadQueue() {
    const { data } = this.page;
    if (!data.filter_query || !data.survey_id) return;
    const params = new URLSearchParams(data.filter_query);
    params.set("limit", "1000");
    const ids = [];
    let cursor = null;
    try {
      for (let n = 0; n < 50; n++) {
        if (cursor) params.set("cursor", cursor);
        const res = await api.get(`/api/surveys/${data.survey_id}/pairs?${params}`);
        ids.push(...res.data.map((p) => p.id));
        cursor = res.next_cursor;
        if (!cursor) break;
      }
      this.queue = ids;
      if (this.detail && !ids.includes(this.detail.id)) this.queue = [this.detail.id, ...ids];
      if (this.detail) { this.updateNavButtons(); this.prefetch(this.detail); }
      this.page.draw.drawAll();
    } catch (err) { status(`could not load the filtered list: ${err.message}`, "error"); }
  }

  // ---- review status -----------------------------------------------------------------------

  async setReview(statusValue, noObject = false, advance = false) {
    const d = this.detail;
    if (this.page.data.can_edit === false) { this.sayReadOnly(); if (advance) await this.go(1); return; }
    const body = { status: statusValue, no_object: noObject, version: d.review?.version ?? 0 };
    try {
      const res = await api.review(d.id, body);
      d.review = res.review || res;
      // Read the pair back when it is shown again: its boxes may have changed since it was loaded.
      this.cache.delete(d.id);
      this.page.draw.drawAll();
      announce(`pair marked ${statusValue}${noObject ? ", no object" : ""}`);
      if (advance) await this.go(1);
    } catch (err) {
      if (err instanceof ApiError && err.status === 409) {
        this.page.side.showReviewConflict(d, body, err.body?.current, () => this.setReview(body.status, body.no_object));
      } else status(`could not save the review: ${err.message}`, "error");
    }
  }

  // ---- re-transfer after optical edits -------------------------------------------------------

  async scheduleRetransfer() {
    if (this.retransferring) { this.retransferQueued = true; return; }
    const store = this.store, d = this.detail;
    this.retransferring++;
    status("re-running the transfer…");
    try {
      await store.settle();
      const nd = await api.retransfer(d.id, this.page.data.preset ? { preset: this.page.data.preset } : {});
      if (store === this.store) this.applyRetransfer(nd);
    } catch (err) {
      status(`re-transfer failed: ${err.message}`, "error");
    } finally {
      this.retransferring--;
      if (this.retransferQueued) { this.retransferQueued = false; this.scheduleRetransfer(); }
    }
  }

  async refreshDetail(store) {
    try {
      await store.settle();
      const nd = await api.pair(this.detail.id);
      if (store === this.store) this.applyRetransfer(nd);
    } catch (err) { status(`could not reload the pair: ${err.message}`, "error"); }
  }

  applyRetransfer(nd) {
    const d = this.detail, sel = this.page.selection;
    if (!d || nd.id !== d.id) return;
    Object.assign(d, { misses: nd.misses, azimuth_bands: nd.azimuth_bands, matches: nd.matches, _rev: (d._rev || 0) + 1 });
    const selBox = sel.key ? this.store.get(sel.key) : null;
    this.store.replaceSource("auto", nd.boxes || [], "sonar");
    if (selBox && selBox.source === "auto") { sel.key = null; sel.edge = null; }
    this.cache.delete(d.id);
    d.boxes = nd.boxes;
    const n = (nd.boxes || []).filter((b) => b.source === "auto").length;
    status(`transfer re-run: ${n} automatic box${n === 1 ? "" : "es"}`);
    if (this.page.settings.stage !== "image") this.refreshImages(); else this.page.draw.drawAll();
  }
}
