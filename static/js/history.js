// The review page's history panel: every box and review change of the pair, and putting an old
// box version back through the pair's box store (shown in place, no reload).

import { api, el } from "./api.js";

function describe(entry) {
  const state = entry.after || entry.before || {};
  if (entry.action === "review") return `review: ${entry.before?.status ?? "?"} → ${entry.after?.status ?? "?"}`;
  const coords = state.x0 != null ? ` (${[state.x0, state.y0, state.x1, state.y1].map((v) => Math.round(v)).join(", ")})` : "";
  return `${entry.action} ${state.modality ?? ""} ${state.label ?? state.cls ?? ""} box ${entry.box_id}${coords}`;
}

/**
 * pairId() gives the pair shown; restore(entry) puts the box back and resolves when the page
 * shows it. The list is read again after each restore.
 */
export function bindHistory({ pairId, restore, onError }) {
  const panel = document.getElementById("history-panel");
  const list = document.getElementById("history-list");
  if (!panel || !list) return { load: async () => {} };

  async function restoreEntry(entry, button) {
    button.disabled = true;
    try {
      await restore(entry);
      await load();
    } catch (err) {
      onError(err);
      button.disabled = false;
    }
  }

  async function load() {
    const id = pairId();
    if (id == null) return;
    list.replaceChildren(el("li", { class: "muted", text: "loading…" }));
    try {
      const history = await api.history(id);
      if (!history.data.length) { list.replaceChildren(el("li", { class: "muted", text: "no changes yet" })); return; }
      // The newest entry of a box is its current state: restoring it would change nothing (unless deleted).
      const newest = new Set();
      const current = new Set(history.data.filter((e) => {
        if (e.box_id == null || newest.has(e.box_id)) return false;
        newest.add(e.box_id);
        return e.action !== "delete";
      }).map((e) => e.id));
      list.replaceChildren(...history.data.map((entry) => el("li", { "data-revision": entry.id },
        el("time", { datetime: entry.at, text: new Date(entry.at).toLocaleString() }), " ",
        el("strong", { text: entry.user ?? "job" }), " ", describe(entry), " ",
        entry.restorable && !current.has(entry.id)
          ? el("button", { type: "button", text: entry.action === "delete" ? "Undelete" : "Restore this",
            "aria-label": `restore box ${entry.box_id} as of ${entry.at}`, onclick: (ev) => restoreEntry(entry, ev.target) })
          : null)));
    } catch (err) {
      list.replaceChildren(el("li", { text: `could not load the history: ${err.message}` }));
    }
  }

  panel.addEventListener("toggle", () => { if (panel.open) load(); });
  document.getElementById("history-refresh")?.addEventListener("click", load);
  return { load, isOpen: () => panel.open };
}
