// The review page's keys: one table that both dispatches key presses and writes the help overlay.

const STAGES = ["image", "raw", "brightened", "diffused", "binarised", "closed"];
const ARROWS = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };

/**
 * Each row: the keys that run it (as `event.key`, with "Ctrl+" in front when Ctrl or Cmd is
 * held), how the help overlay writes them, what they do, and the action. An action returning
 * false leaves the key to the browser. Rows without keys only document the mouse.
 */
export function keyTable(page) {
  const { pair, edit, settings } = page;
  const sel = page.selection;
  const stage = (step) => pair.setStage(STAGES[(STAGES.indexOf(settings.stage) + step + STAGES.length) % STAGES.length]);
  const arrow = (ev, ctrl) => {
    if (!pair.detail) return;
    const [dx, dyScreen] = ARROWS[ev.key];
    const step = ev.shiftKey ? 10 : 1;
    const fan = sel.active === "sonar" && settings.view === "fan";
    if (!sel.key && !ctrl) { edit.pan(-dx * step * 10, -dyScreen * step * 10); return; }
    // In the fan view "up" is farther away, which is +row in the stored polar image.
    const dy = fan ? -dyScreen : dyScreen;
    edit.nudge(dx * step, dy * step, ctrl ? "resize" : null);
  };
  const arrows = Object.keys(ARROWS);
  return [
    { keys: ["n", "PageDown"], show: "n / PageDown", does: "next pair (zoom, view and stage are kept)", run: () => pair.go(1) },
    { keys: ["p", "PageUp"], show: "p / PageUp", does: "previous pair", run: () => pair.go(-1) },
    { keys: ["Enter"], show: "Enter", does: "mark reviewed and go to the next pair", run: () => pair.setReview("reviewed", false, true) },
    { keys: ["o"], show: "o", does: "reviewed, no object; next pair", run: () => pair.setReview("reviewed", true, true) },
    { keys: ["s"], show: "s", does: "skip; next pair", run: () => pair.setReview("skipped", false, true) },
    { keys: ["r"], show: "r", does: "toggle reviewed",
      run: () => pair.setReview(pair.detail.review?.status === "reviewed" ? "unreviewed" : "reviewed") },
    { keys: [], show: "Shift+drag", does: "draw a new box even where the drag starts inside another one" },
    { keys: ["Tab", "Shift+Tab"], show: "Tab / Shift+Tab", does: "select the next / previous box (past the last, focus moves on)",
      // Tab walks the boxes while an image has the focus; past the last box it moves on.
      run: (ev) => (ev.target?.tagName === "CANVAS" && edit.cycleBox(ev.shiftKey)) || false },
    { keys: ["w"], show: "w", does: "switch between the sonar and optical images",
      run: () => page.panes[sel.active === "sonar" ? "optical" : "sonar"].canvas.focus() },
    { keys: ["a"], show: "a", does: "accept the selected (or best unmatched) automatic box as manual", run: () => edit.acceptBox() },
    { keys: ["A"], show: "Shift+A", does: "accept every unmatched automatic box", run: () => edit.acceptAll() },
    { keys: ["t"], show: "t / Shift+T", does: "propose the selected (corrected) sonar box in the next pairs, following its object / every box corrected here (how many: Display menu)",
      run: () => { page.propagate.propose(); } },
    { keys: ["T"], show: null, run: () => { page.propagate.proposeAll(); } },
    { keys: ["y"], show: "y / Shift+Y", does: "accept the proposed (dashed) boxes on this pair / on this pair and every later one at once",
      run: () => { page.propagate.acceptHere(); } },
    { keys: ["Y"], show: null, run: () => { page.propagate.acceptAll(); } },
    { keys: ["x"], show: "x", does: "drop the proposed boxes on this pair", run: () => page.propagate.dismissHere() },
    { keys: ["Delete", "Backspace"], show: "Delete / Backspace", does: "delete the selected box", run: () => edit.deleteSelected() },
    { keys: ["1", "2", "3", "4", "5", "6", "7", "8", "9"], show: "1 – 9", does: "class of the selected box (or of new boxes)",
      run: (ev) => { const cls = page.classes[Number(ev.key) - 1]; if (cls) edit.setClass(cls); } },
    { keys: ["c", "Insert"], show: "c / Insert", does: "new box in the middle of the view", run: () => edit.newBoxAtCentre() },
    { keys: arrows, show: "← → ↑ ↓", does: "move the selected box by one stored pixel; Shift: ten; with no box selected they pan",
      run: (ev) => arrow(ev, false) },
    { keys: ["e"], show: "e / Shift+E", does: "pick the edge the arrows move (whole box, left, top, right, bottom); a click near an edge picks it too",
      run: () => edit.cycleEdge(false) },
    { keys: ["E"], show: null, run: () => edit.cycleEdge(true) },
    { keys: arrows.map((k) => `Ctrl+${k}`), show: "Ctrl + arrows", does: "resize: move the right / bottom edge (in the fan view ↑ is farther)",
      run: (ev) => arrow(ev, true) },
    { keys: ["Escape"], show: "Esc", does: "drop the edge, then the selection",
      run: () => { if (sel.edge) { sel.edge = null; page.draw.drawAll(); } else if (sel.key) edit.select(null); } },
    { keys: ["Ctrl+z"], show: "Ctrl+Z, Ctrl+Shift+Z / Ctrl+Y", does: "undo, redo (a run of nudges is one step)",
      run: (ev) => (ev.shiftKey ? edit.redo() : edit.undo()) },
    { keys: ["Ctrl+Z", "Ctrl+y", "Ctrl+Y"], show: null, run: () => edit.redo() },
    { keys: ["v"], show: "v", does: "polar / fan view", run: () => pair.setView(settings.view === "fan" ? "polar" : "fan") },
    { keys: ["u"], show: "u", does: "raw / undistorted optical frame", run: () => pair.setUndistort(!settings.undistort) },
    { keys: ["g"], show: "g / Shift+G", does: "next / previous preprocessing stage under the boxes", run: () => stage(1) },
    { keys: ["G"], show: null, run: () => stage(-1) },
    { keys: ["b"], show: "b", does: "show or hide the optical azimuth bands", run: () => page.controls.setBands(!settings.showBands) },
    { keys: ["["], show: "[ ]", does: "sonar gain down / up", run: () => page.controls.setGain(settings.gain / 1.15) },
    { keys: ["]"], show: null, run: () => page.controls.setGain(settings.gain * 1.15) },
    { keys: ["k"], show: "k", does: "automatic contrast per frame on / off", run: () => page.controls.setDisplay("autoContrast", !settings.autoContrast) },
    { keys: ["m"], show: "m", does: "next colour map (grey, amber)", run: () => page.controls.nextColourMap() },
    { keys: ["+", "=", "-"], show: "wheel, + −, 0", does: "zoom at the pointer, zoom, fit",
      run: (ev) => edit.zoomKey(ev.key === "-" ? 0.8 : 1.25) },
    { keys: ["0"], show: null, run: () => edit.fit() },
    { keys: ["f"], show: "f", does: "centre on the selected box", run: () => edit.centreOnSelection() },
    { keys: [], show: "Space / Alt + drag", does: "pan (also the right or middle button)" },
    { keys: ["?"], show: "?", does: "this help", run: () => page.controls.openHelp() },
  ];
}

/** Dispatch key presses through the table; returns the listener. */
export function bindKeys(page, table) {
  const byKey = new Map();
  for (const row of table) for (const k of row.keys) byKey.set(k, row);
  const space = page.pointer.state;
  function onKey(ev) {
    const t = ev.target;
    if (t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA") && ev.key !== "Escape") return;
    if (document.querySelector("dialog[open]")) return;
    const k = ev.key;
    // On a focused button or link, Enter, Space and Tab keep their usual meaning.
    if (t && (t.tagName === "BUTTON" || t.tagName === "A") && (k === "Enter" || k === " " || k === "Tab")) return;
    if (k === " ") { if (!space.space) { space.space = true; ev.preventDefault(); } return; }
    const ctrl = ev.ctrlKey || ev.metaKey;
    const row = byKey.get(ctrl ? `Ctrl+${k}` : k === "Tab" && ev.shiftKey ? "Shift+Tab" : k);
    if (!row) return;
    if (row.run(ev) !== false) ev.preventDefault();
  }
  document.addEventListener("keydown", onKey);
  document.addEventListener("keyup", (ev) => { if (ev.key === " ") space.space = false; });
  return onKey;
}

/** The help overlay's two columns, written from the table. */
export function renderHelp(table, container) {
  const rows = table.filter((r) => r.show);
  const half = Math.ceil(rows.length / 2);
  const column = (part) => {
    const dl = document.createElement("dl");
    for (const r of part) {
      const dt = document.createElement("dt"), dd = document.createElement("dd");
      dt.textContent = r.show; dd.textContent = r.does;
      dl.append(dt, dd);
    }
    return dl;
  };
  container.replaceChildren(column(rows.slice(0, half)), column(rows.slice(half)));
}
