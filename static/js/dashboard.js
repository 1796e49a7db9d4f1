// IOU dashboard: Table I, histogram, IOU against range, misses and false positives.

import { api, el } from "./api.js";
import { metricsTable } from "./jobs.js";
import uPlot from "/static/vendor/uplot-1.6.32/uPlot.esm.js";

const DATA = JSON.parse(document.getElementById("page-data").textContent);
const $ = (s) => document.querySelector(s);
let current = null;

const f3 = (v) => (v == null || !isFinite(v) ? "–" : Number(v).toFixed(3));

const COLUMNS = [
  ["n", "reference boxes"], ["n_overlap", "overlapping"], ["n_iou_gt_05", "IOU > 0.5"],
  ["mean_iou", "mean IOU"], ["mean_iou_overlap", "mean IOU (overlapping)"], ["misses", "misses"], ["false_positives", "false positives"],
];

function tableOf(title, table, classes) {
  const rows = [...classes, "all"].filter((c) => table[c]);
  return el("div", { class: "table-wrap" }, el("h3", { text: title }), el("table", { class: "table1" },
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

// Charts are drawn by uPlot (static/vendor/uplot-1.6.32, MIT): its axes choose even, distinct
// ticks and keep titles and labels clear of each other. Each chart's container keeps the uPlot
// object in `.chart` and its data as JSON in data-chart, which is what the tests read.
const COLOURS = ["#4aa3ff", "#ffb000", "#2ecc40", "#ff6ec7"];
const AXIS = { stroke: "#9aa4b2", grid: { stroke: "#39414d", width: 1 }, ticks: { stroke: "#39414d", width: 1 } };
const countIncrs = [1, 2, 5, 10, 20, 25, 50, 100, 200, 250, 500, 1000, 2000, 5000, 10000];

function chartWidth(node) { return Math.max(280, Math.floor(node.clientWidth || node.parentElement.clientWidth || 460)); }

function mount(node, opts, data, summary) {
  node.chart?.destroy();
  node.replaceChildren();
  node.setAttribute("role", "img");
  node.setAttribute("aria-label", opts.title);
  node.dataset.chart = JSON.stringify(summary);
  const u = new uPlot({ width: chartWidth(node), height: 230, ...opts, title: undefined }, data, node);
  node.chart = u;
  return u;
}

/**
 * Grouped bars, one series per run or measure: over categories (classes, one tick each) or,
 * given `edges`, over histogram bins on a numeric axis whose ticks uPlot spaces itself.
 */
function barChart(node, labels, series, { title, xLabel, yLabel = "count", edges = null }) {
  const xs = edges ? labels.map((_, i) => (edges[i] + edges[i + 1]) / 2) : labels.map((_, i) => i);
  const width = edges ? edges[1] - edges[0] : 1;
  const k = series.length, slot = 0.8 * width;
  const bars = (j) => uPlot.paths.bars({
    disp: {
      x0: { unit: 1, values: () => xs.map((x) => x - slot / 2 + (j * slot) / k) },
      size: { unit: 1, values: () => [slot / k] },
    },
  });
  const xAxis = edges
    ? { ...AXIS, label: xLabel, incrs: [0.1, 0.2, 0.5, 1], values: (u, splits) => splits.map((v) => v.toFixed(1)) }
    : { ...AXIS, label: xLabel, splits: () => xs, values: (u, splits) => splits.map((i) => labels[i] ?? "") };
  const xRange = edges ? [edges[0], edges[edges.length - 1]] : [-0.5, labels.length - 0.5];
  return mount(node, {
    title,
    scales: { x: { time: false, range: () => xRange }, y: { range: (u, min, max) => [0, Math.max(2, max * 1.1)] } },
    axes: [
      xAxis,
      { ...AXIS, label: yLabel, incrs: countIncrs, values: (u, splits) => splits.map((v) => String(v)), size: 48 },
    ],
    series: [{}, ...series.map((s, j) => ({ label: s.name, fill: `${COLOURS[j % COLOURS.length]}cc`,
      stroke: COLOURS[j % COLOURS.length], width: 1, paths: bars(j), points: { show: false } }))],
    legend: { live: false },
    cursor: { show: false },
  }, [xs, ...series.map((s) => s.values)], { kind: "bars", labels, series });
}

function scatter(node, points, title) {
  const sorted = [...points].sort((a, b) => a.range_m - b.range_m);
  const maxR = Math.max(1, ...sorted.map((p) => p.range_m));
  return mount(node, {
    title,
    scales: { x: { time: false, range: () => [0, maxR * 1.05] }, y: { range: () => [0, 1] } },
    axes: [
      { ...AXIS, label: "range (m)", values: (u, splits) => splits.map((v) => v.toFixed(v % 1 ? 1 : 0)) },
      { ...AXIS, label: "IOU", incrs: [0.1, 0.2, 0.5], values: (u, splits) => splits.map((v) => v.toFixed(1)), size: 48 },
    ],
    series: [{}, { label: "reference boxes", stroke: "#2ecc40", fill: "#2ecc4099", paths: () => null, points: { show: true, size: 5, fill: "#2ecc4099" } }],
    legend: { live: false },
    cursor: { show: false },
  }, [sorted.map((p) => p.range_m), sorted.map((p) => p.iou)], { kind: "scatter", n: sorted.length });
}

/** Share of bad automatic boxes met against share of pairs reviewed, least confident first, and random order. */
function confidenceCurve(node, c) {
  const xs = c.points.map(([x]) => x);
  const pct = (v) => `${Math.round(v * 100)}%`;
  const at10 = c.at.find((a) => a.pairs_share === 0.1);
  $("#confidence-figure").textContent = c.n_bad_boxes
    ? `${c.n_bad_boxes} of ${c.n_auto_boxes} automatic boxes on ${c.n_pairs} reference pairs are bad; the 10% least confident pairs hold ${pct(at10.bad_met_share)} of them (a random 10%: ${pct(at10.random_share)}).`
    : "No bad automatic box on the reference pairs yet.";
  const axis = (label) => ({ ...AXIS, label, incrs: [0.1, 0.2, 0.25, 0.5], values: (u, splits) => splits.map(pct), size: 48 });
  return mount(node, {
    title: "Least confident first",
    scales: { x: { time: false, range: () => [0, 1] }, y: { range: () => [0, 1] } },
    axes: [axis("pairs reviewed"), axis("bad boxes met")],
    series: [{}, { label: "least confident first", stroke: COLOURS[0], width: 2, points: { show: false } },
      { label: "random order", stroke: COLOURS[1], width: 1, dash: [6, 4], points: { show: false } }],
    legend: { live: false },
    cursor: { show: false },
  }, [xs, c.points.map(([, y]) => y ?? 0), xs], { kind: "confidence", at: c.at, n_bad_boxes: c.n_bad_boxes });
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
  const labels = edges.slice(0, -1).map((e, i) => `${e.toFixed(1)}–${edges[i + 1].toFixed(1)}`);
  // Every run compared sits next to the stored boxes, bin by bin.
  const series = [{ name: "stored", values: d.histogram.counts.all },
    ...Object.entries(d.runs || {}).map(([name, run]) => ({ name: `re-run ${name}`, values: run.histogram.counts.all }))];
  barChart($("#hist"), labels, series, { title: "IOU histogram", xLabel: "IOU", edges });
  scatter($("#scatter"), d.iou_vs_range || [], "IOU against range");
  const rows = [...classes, "all"].filter((c) => d.table[c]);
  barChart($("#errors"), rows, [{ name: "misses", values: rows.map((c) => d.table[c].misses) },
    { name: "false positives", values: rows.map((c) => d.table[c].false_positives) }], { title: "Misses and false positives per class", xLabel: "class" });
  if (d.confidence_curve) confidenceCurve($("#confidence-curve"), d.confidence_curve);
}

// Charts follow their card's width.
new ResizeObserver(() => {
  for (const node of document.querySelectorAll("[data-chart]")) if (node.chart) node.chart.setSize({ width: chartWidth(node), height: 230 });
}).observe(document.querySelector("main"));

function csv(d) {
  const head = ["run", "class", ...COLUMNS.map(([k]) => k), "mean_iou_se", "mean_iou_overlap_se"];
  const lines = [head.join(",")];
  const runs = [["stored", d.table], ...Object.entries(d.runs || {}).map(([n, r]) => [n, r.table])];
  for (const [name, table] of runs) {
    for (const [label, r] of Object.entries(table)) {
      lines.push([name, label, ...COLUMNS.map(([k]) => r[k]), r.mean_iou_se, r.mean_iou_overlap_se].join(","));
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
