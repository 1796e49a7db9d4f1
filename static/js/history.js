// The review page's history panel: every box and review change of the pair, and restoring an old box version.

import { api, el } from "./api.js";

const panel = document.getElementById("history-panel");
const list = document.getElementById("history-list");

function pairId() {
  const m = /\/pairs\/(\d+)/.exec(location.pathname);
  return m ? Number(m[1]) : null;
}

function describe(entry) {
  const state = entry.after || entry.before || {};
  if (entry.action === "review") return `review: ${entry.before?.status ?? "?"} → ${entry.after?.status ?? "?"}`;
  const coords = state.x0 != null ? ` (${[state.x0, state.y0, state.x1, state.y1].map((v) => Math.round(v)).join(", ")})` : "";
  return `${entry.action} ${state.modality ?? ""} ${state.cls ?? ""} box ${entry.box_id}${coords}`;
}

async function restore(entry, button) {
  button.disabled = true;
  let version = null;
  try {
    version = (await api.get(`/api/boxes/${entry.box_id}`)).version;
  } catch (err) {
    if (err.status !== 404) { alert(err.message); button.disabled = false; return; }
  }
  try {
    await api.post(`/api/revisions/${entry.id}/restore`, { version });
    // The review page caches pair details: a reload shows the restored box for certain.
    location.reload();
  } catch (err) {
    alert(err.message);
    button.disabled = false;
  }
}

async function load() {
  const id = pairId();
  if (id == null) return;
  list.replaceChildren(el("li", { class: "muted", text: "loading…" }));
  try {
    const history = await api.get(`/api/pairs/${id}/history`);
    if (!history.data.length) { list.replaceChildren(el("li", { class: "muted", text: "no changes yet" })); return; }
    // The newest entry of a box is its current state: restoring it would change nothing (unless deleted).
    const newest = new Set();
    const current = new Set(history.data.filter((e) => {
      if (e.box_id == null || newest.has(e.box_id)) return false;
      newest.add(e.box_id);
      return e.action !== "delete";
    }).map((e) => e.id));
    list.replaceChildren(...history.data.map((entry) => el("li", {},
      el("time", { datetime: entry.at, text: new Date(entry.at).toLocaleString() }), " ",
      el("strong", { text: entry.user ?? "job" }), " ", describe(entry), " ",
      entry.restorable && !current.has(entry.id)
        ? el("button", { type: "button", text: entry.action === "delete" ? "Undelete" : "Restore this",
          "aria-label": `restore box ${entry.box_id} as of ${entry.at}`, onclick: (ev) => restore(entry, ev.target) })
        : null)));
  } catch (err) {
    list.replaceChildren(el("li", { text: `could not load the history: ${err.message}` }));
  }
}

if (panel && list) {
  panel.addEventListener("toggle", () => { if (panel.open) load(); });
  document.getElementById("history-refresh")?.addEventListener("click", load);
}
