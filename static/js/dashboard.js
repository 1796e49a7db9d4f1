// IOU dashboard: Table I, histogram, IOU against range, misses and false positives, as SVG.

import { api, el } from "./api.js";
import { metricsTable } from "./jobs.js";

const DATA = JSON.parse(document.getElementById("page-data").textContent);
const $ = (s) => document.querySelector(s);
const NS = "http://www.w3.org/2000/svg";
let current = null;

function svg(tag, attrs = {}, ...children) {
  const n = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, v);
  for (const c of children) n.append(c.nodeType ? c : document.createTextNode(String(c)));
  return n;
}

const f3 = (v) => (v == null || !isFinite(v) ? "–" : Number(v).toFixed(3));

const COLUMNS = [
  ["n", "reference boxes"], ["n_overlap", "overlapping"], ["n_iou_gt_05", "IOU > 0.5"],
  ["mean_iou", "mean IOU"], ["mean_iou_overlap", "mean IOU (overlapping)"], ["misses", "misses"], ["false_positives", "false positives"],
];

function tableOf(title, table, classes) {
  const rows = [...classes, "all"].filter((c) => table[c]);
  return el("div", {}, el("h3", { text: title }), el("table", { class: "table1" },
    el("thead", {}, el("tr", {}, el("th", { scope: "col", text: "class" }), ...COLUMNS.map(([, t]) => el("th", { scope: "col", text: t })))),
    el("tbody", {}, ...rows.map((c) => {
      const r = table[c];
      return el("tr", {}, el("th", { scope: "row", text: c }),
        el("td", { text: r.n }), el("td", { text: r.n_overlap }), el("td", { text: r.n_iou_gt_05 }),
        el("td", { text: `${f3(r.mean_iou)} ± ${f3(r.mean_iou_se)}` }),
        el("td", { text: `${f3(r.mean_iou_overlap)} ± ${f3(r.mean_iou_overlap_se)}` }),
        el("td", { text: r.misses }), el("td", { text: r.false_positives }));
    }))));
}

function barChart(labels, series, { title, yLabel = "count" }) {
  const W = 460, H = 220, L = 40, B = 34, T = 10, R = 10;
  const max = Math.max(1, ...series.flatMap((s) => s.values));
  const n = labels.length, k = series.length;
  const bw = (W - L - R) / n;
  const g = svg("svg", { viewBox: `0 0 ${W} ${H}`, class: "chart", role: "img", "aria-label": title });
  g.append(svg("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, class: "axis" }), svg("line", { x1: L, y1: T, x2: L, y2: H - B, class: "axis" }));
  for (let t = 0; t <= 4; t++) {
    const y = H - B - (H - B - T) * t / 4;
    g.append(svg("text", { x: L - 4, y: y + 4, "text-anchor": "end" }, Math.round(max * t / 4)));
  }
  labels.forEach((lab, i) => {
    series.forEach((s, j) => {
      const v = s.values[i];
      const h = (H - B - T) * v / max;
      const rect = svg("rect", { x: L + i * bw + 2 + j * (bw - 4) / k, y: H - B - h, width: Math.max(1, (bw - 4) / k - 1), height: h, class: `bar ${j ? "b" : ""}` });
      rect.append(svg("title", {}, `${s.name} ${lab}: ${v}`));
      g.append(rect);
    });
    g.append(svg("text", { x: L + i * bw + bw / 2, y: H - B + 14, "text-anchor": "middle" }, lab));
  });
  g.append(svg("text", { x: 4, y: T + 4 }, yLabel));
  series.forEach((s, j) => g.append(svg("text", { x: W - R - 150, y: T + 10 + j * 14, class: "legend" }, `${j ? "▮ orange" : "▮ blue"}: ${s.name}`)));
  return g;
}

function scatter(points, title) {
  const W = 460, H = 220, L = 40, B = 34, T = 10, R = 10;
  const maxR = Math.max(1, ...points.map((p) => p.range_m));
  const g = svg("svg", { viewBox: `0 0 ${W} ${H}`, class: "chart", role: "img", "aria-label": title });
  g.append(svg("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, class: "axis" }), svg("line", { x1: L, y1: T, x2: L, y2: H - B, class: "axis" }));
  for (let t = 0; t <= 4; t++) {
    const y = H - B - (H - B - T) * t / 4;
    g.append(svg("text", { x: L - 4, y: y + 4, "text-anchor": "end" }, (t / 4).toFixed(2)));
    g.append(svg("text", { x: L + (W - L - R) * t / 4, y: H - B + 14, "text-anchor": "middle" }, `${(maxR * t / 4).toFixed(1)} m`));
  }
  for (const p of points) {
    const c = svg("circle", { cx: L + (W - L - R) * p.range_m / maxR, cy: H - B - (H - B - T) * p.iou, r: 3, class: "dot" });
    c.append(svg("title", {}, `${p.cls}: IOU ${p.iou.toFixed(2)} at ${p.range_m.toFixed(2)} m`));
    g.append(c);
  }
  g.append(svg("text", { x: 4, y: T + 4 }, "IOU"));
  return g;
}

function render(d) {
  current = d;
  const classes = d.classes || [];
  const prog = d.progress || {};
  const pct = prog.pairs ? Math.round(100 * prog.reviewed / prog.pairs) : 0;
  $("#progress").replaceChildren(el("p", { text: `${prog.reviewed ?? 0} of ${prog.pairs ?? 0} pairs reviewed (${pct}%), ${prog.skipped ?? 0} skipped; ${d.n_reference_pairs ?? 0} pairs carry reference (manual) boxes.` }),
    el("progress", { max: prog.pairs || 1, value: prog.reviewed || 0, "aria-label": "Review progress" }));
  const tables = [tableOf("stored automatic boxes", d.table, classes)];
  for (const [name, run] of Object.entries(d.runs || {})) tables.push(tableOf(`re-run: ${name}`, run.table, classes));
  $("#tables").replaceChildren(...tables);
  const edges = d.histogram.edges;
  const labels = edges.slice(0, -1).map((e) => e.toFixed(1));
  const series = [{ name: "stored", values: d.histogram.counts.all }];
  const runNames = Object.keys(d.runs || {});
  if (runNames.length) series.push({ name: `re-run ${runNames[runNames.length - 1]}`, values: d.runs[runNames[runNames.length - 1]].histogram.counts.all });
  $("#hist").replaceChildren(barChart(labels, series, { title: "IOU histogram" }));
  $("#scatter").replaceChildren(scatter(d.iou_vs_range || [], "IOU against range"));
  const rows = [...classes, "all"].filter((c) => d.table[c]);
  $("#errors").replaceChildren(barChart(rows, [{ name: "misses", values: rows.map((c) => d.table[c].misses) },
    { name: "false positives", values: rows.map((c) => d.table[c].false_positives) }], { title: "Misses and false positives per class" }));
}

function csv(d) {
  const head = ["run", "class", ...COLUMNS.map(([k]) => k), "mean_iou_se", "mean_iou_overlap_se"];
  const lines = [head.join(",")];
  const runs = [["stored", d.table], ...Object.entries(d.runs || {}).map(([n, r]) => [n, r.table])];
  for (const [name, table] of runs) {
    for (const [cls, r] of Object.entries(table)) {
      lines.push([name, cls, ...COLUMNS.map(([k]) => r[k]), r.mean_iou_se, r.mean_iou_overlap_se].join(","));
    }
  }
  return lines.join("\n") + "\n";
}

async function loadEvaluations(sid) {
  const box = $("#evaluations");
  try {
    const res = await api.jobs(sid || undefined);
    const done = (res.data || []).filter((j) => j.kind === "evaluate" && j.status === "done" && j.result?.metrics);
    if (!done.length) { box.replaceChildren(el("p", { class: "muted", text: "No evaluation yet: train a model, then evaluate it from the survey page." })); return; }
    box.replaceChildren(...done.map((j) => metricsTable(j.result.metrics,
      `job ${j.id}: model ${j.result.model_id} against ${j.result.against} boxes, ${j.result.view} view, ${j.result.pairs} pairs`)));
  } catch (err) { box.replaceChildren(el("p", { class: "problems", text: `could not list evaluations: ${err.message}` })); }
}

async function load() {
  loadEvaluations($("#dash-survey").value);
  const sid = $("#dash-survey").value;
  const compare = $("#dash-compare").value;
  const q = compare ? `?compare=${encodeURIComponent(compare)}` : "";
  $("#dash-status").textContent = compare ? "re-running the transfer on the reference pairs…" : "loading…";
  try {
    const res = sid ? await api.get(`/api/surveys/${sid}/dashboard${q}`) : (await api.get(`/api/dashboard${q}`)).all;
    render(res);
    $("#dash-status").textContent = "";
  } catch (err) { $("#dash-status").textContent = `could not load: ${err.message}`; }
}

$("#dash-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const sid = $("#dash-survey").value;
  const target = sid ? `/surveys/${sid}/dashboard` : "/dashboard";
  if (location.pathname !== target) history.replaceState(null, "", target);
  load();
});
$("#dash-csv").addEventListener("click", () => {
  if (!current) return;
  const url = URL.createObjectURL(new Blob([csv(current)], { type: "text/csv" }));
  const a = el("a", { href: url, download: `iou-table${DATA.survey_id ? `-survey-${DATA.survey_id}` : ""}.csv` });
  document.body.append(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
});

load();
