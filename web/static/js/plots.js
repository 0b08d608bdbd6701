// Plots with the vendored uPlot (global `uPlot`, web/vendor/uplot). Line charts that can stream, and histograms.
import { clear, el } from "./ui.js";

// Okabe–Ito: distinguishable with colour-vision deficiencies.
// (Okabe–Ito without its yellow and black, which are too faint on white or taken by the references, plus wine.)
export const COLORS = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#882255", "#999933"];

const charts = new Set();
let resizeObserver = null;

function observe(chart, box) {
  charts.add(chart);
  if (!resizeObserver) {
    resizeObserver = new ResizeObserver((entries) => {
      for (const entry of entries) {
        const c = entry.target._chart;
        if (c) c.setSize({ width: Math.max(200, Math.floor(entry.contentRect.width)), height: c.height });
      }
    });
  }
  box._chart = chart;
  resizeObserver.observe(box);
}

/**
 * A line chart in a new `.plot` box appended to `parent`.
 * spec: {title, xlabel, ylabel, x: number[], series: [{label, data: number[], color?, dash?, points?}], height?, log?,
 * markers?: [{x, label}]} — markers are vertical dashed lines at x with their label (e.g. a training curriculum's
 * stages), drawn on the chart and listed under it (`.plot-markers li[data-x]`).
 * Returns {chart, box, update(x, seriesData[], markers?)}.
 */
export function lineChart(parent, spec) {
  const box = el("div", { class: "plot", role: "figure", "aria-label": spec.title });
  const title = el("h3", {}, spec.title);
  const holder = el("div", {});
  const marks = el("ul", { class: "plot-markers", "aria-label": "Marks on the x axis" });
  box.append(title, holder, marks);
  parent.append(box);
  let markers = spec.markers || [];
  const listMarkers = () => {
    clear(marks, markers.map((m) => el("li", { "data-x": String(m.x) }, `${m.label} (from ${spec.xlabel || "x"} ${Math.ceil(m.x)})`)));
    marks.hidden = !markers.length;
  };
  listMarkers();
  const width = Math.max(280, Math.floor(holder.clientWidth || parent.clientWidth || 600));
  const opts = {
    width,
    height: spec.height || 240,
    scales: { x: { time: false }, y: spec.log ? { distr: 3 } : {} },
    legend: { live: true },
    cursor: { drag: { x: true, y: false } },
    hooks: { draw: [(u) => drawMarkers(u, markers)] },
    axes: [
      { label: spec.xlabel || "", labelSize: 18, size: 36 },
      { label: spec.ylabel || "", labelSize: 18, size: 56 },
    ],
    series: [
      { label: spec.xlabel || "x" },
      ...spec.series.map((s, i) => ({
        label: s.label,
        stroke: s.color || COLORS[i % COLORS.length],
        width: s.width || 1.6,
        dash: s.dash,
        // `points: true`: the values drawn as dots only, no line (e.g. the ticks that missed their deadline)
        ...(s.points ? { points: { show: true, size: 7, fill: s.color || COLORS[i % COLORS.length] }, paths: () => null } : { points: { show: false }, spanGaps: true }),
      })),
    ],
  };
  const data = [spec.x, ...spec.series.map((s) => s.data)];
  const chart = new uPlot(opts, data, holder);
  observe(chart, holder);
  return {
    chart,
    box,
    update(x, seriesData, newMarkers) {
      if (newMarkers) {
        markers = newMarkers;
        listMarkers();
      }
      chart.setData([x, ...seriesData]);
    },
  };
}

function drawMarkers(u, markers) {
  if (!markers?.length) return;
  const ctx = u.ctx;
  const dpr = window.devicePixelRatio || 1;
  const { left, top, width, height } = u.bbox;
  ctx.save();
  ctx.strokeStyle = "#444";
  ctx.fillStyle = "#222";
  ctx.lineWidth = dpr;
  ctx.setLineDash([5 * dpr, 4 * dpr]);
  ctx.font = `${11 * dpr}px system-ui, sans-serif`;
  ctx.textBaseline = "top";
  for (const m of markers) {
    const px = u.valToPos(m.x, "x", true);
    if (!Number.isFinite(px) || px < left || px > left + width) continue;
    ctx.beginPath();
    ctx.moveTo(px, top);
    ctx.lineTo(px, top + height);
    ctx.stroke();
    ctx.fillText(m.label, px + 4 * dpr, top + 4 * dpr);
  }
  ctx.restore();
}

/** Bin edges and counts; `normalise`: counts as frequencies (sum 1). */
export function histogram(values, { bins = 40, lo, hi, normalise = true } = {}) {
  const v = values.filter((x) => Number.isFinite(x));
  if (!v.length) return { centers: [], counts: [] };
  const a = lo ?? Math.min(...v);
  let b = hi ?? Math.max(...v);
  if (b <= a) b = a + 1e-9;
  const w = (b - a) / bins;
  const counts = new Array(bins).fill(0);
  for (const x of v) {
    const k = Math.min(bins - 1, Math.max(0, Math.floor((x - a) / w)));
    counts[k] += 1;
  }
  const centers = counts.map((_, k) => a + (k + 0.5) * w);
  return { centers, counts: normalise ? counts.map((c) => c / v.length) : counts };
}

/**
 * Histograms of several value sets on common bins (overlaid bars, semi-transparent).
 * spec: {title, xlabel, ylabel?, series: [{label, values, color?}], bins?}
 */
export function histChart(parent, spec) {
  const all = spec.series.flatMap((s) => s.values.filter((x) => Number.isFinite(x)));
  if (!all.length) {
    parent.append(el("p", { class: "muted" }, `${spec.title}: no data.`));
    return null;
  }
  let lo = Math.min(...all);
  let hi = Math.max(...all);
  if (spec.symmetric) {
    const m = Math.max(Math.abs(lo), Math.abs(hi));
    lo = -m;
    hi = m;
  }
  const hs = spec.series.map((s) => histogram(s.values, { bins: spec.bins || 40, lo, hi }));
  const x = hs[0].centers;
  const box = el("div", { class: "plot", role: "figure", "aria-label": spec.title });
  const holder = el("div", {});
  box.append(el("h3", {}, spec.title), holder);
  parent.append(box);
  const bars = uPlot.paths.bars({ size: [0.92, Infinity], align: 0 });
  const width = Math.max(280, Math.floor(holder.clientWidth || parent.clientWidth || 600));
  const chart = new uPlot(
    {
      width,
      height: spec.height || 220,
      scales: { x: { time: false } },
      axes: [
        { label: spec.xlabel || "", labelSize: 18, size: 36 },
        { label: spec.ylabel || "frequency", labelSize: 18, size: 56 },
      ],
      series: [
        { label: spec.xlabel || "x" },
        ...spec.series.map((s, i) => {
          const c = s.color || COLORS[i % COLORS.length];
          return { label: s.label, stroke: c, fill: `${c}55`, width: 1, paths: bars, points: { show: false } };
        }),
      ],
    },
    [x, ...hs.map((h) => h.counts)],
    holder,
  );
  observe(chart, holder);
  return { chart, box };
}

/** Columns of a time-series response: {col: [...]} as is, or [{col: v}, ...] turned into columns. */
export function columns(resp) {
  if (!resp) return {};
  const src = Array.isArray(resp) ? resp : resp.rows || resp.records || resp.data || resp.columns || resp;
  if (Array.isArray(src)) {
    const cols = {};
    for (const row of src) for (const [k, v] of Object.entries(row)) (cols[k] ||= []).push(v == null ? null : Number(v));
    return cols;
  }
  if (src && typeof src === "object") {
    const cols = {};
    for (const [k, v] of Object.entries(src)) if (Array.isArray(v)) cols[k] = v;
    return cols;
  }
  return {};
}
