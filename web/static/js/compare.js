// Compare experiments: Table 2's layout from GET /api/v1/compare, overlaid θ/φ plots and error histograms.
import { API, api, items, total } from "./api.js";
import { columns, histChart, lineChart } from "./plots.js";
import { andFilters, fieldsOf, runColor, show, toFilter, valueOf } from "./runs.js";
import { badge, clear, el, fmtNum, muted, recordName, showError } from "./ui.js";

/** Table 2's columns: [metric key, header, unit]. */
export const TABLE2 = [
  ["itae", "ITAE", "rad·s²", 1],
  ["mean_error", "Mean tracking error", "rad", 1],
  ["median_error", "Median tracking error", "rad", 1],
  ["execution_time_s", "Execution time (median step)", "ms", 1000],
];

export async function init() {
  const params = new URLSearchParams(location.search);
  const pickKind = params.get("models") ? "models" : "experiments";
  const ids = (params.get(pickKind) || "").split(",").map((s) => s.trim()).filter((s) => /^\d+$/.test(s));
  const pipeline = params.get("pipeline");
  picker.kind = pickKind;
  ids.forEach((i) => picker.selected.add(i));
  for (const r of document.querySelectorAll('input[name="pick-kind"]')) {
    r.checked = r.value === pickKind;
    r.addEventListener("change", () => {
      picker.kind = r.value;
      picker.selected.clear();
      setTitle();
      loadPicker();
    });
  }
  setTitle();
  const search = document.getElementById("pick-search");
  let timer = null;
  search.addEventListener("input", () => {
    clearTimeout(timer);
    timer = setTimeout(() => loadPicker(), 350);
  });
  search.addEventListener("keydown", (ev) => {
    if (ev.key === "Enter") {
      ev.preventDefault();
      clearTimeout(timer);
      loadPicker();
    }
  });
  document.getElementById("pick-failed").addEventListener("change", () => loadPicker());
  document.getElementById("only-diff").addEventListener("change", (ev) => {
    document.getElementById("params-card").classList.toggle("only-diff", ev.target.checked);
  });
  await loadPicker();
  const pid = pipeline && /^\d+$/.test(pipeline) ? pipeline : null;
  if (pid && !ids.length) comparePipeline(pid);
  document.getElementById("pick").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const chosen = [...picker.selected];
    history.replaceState(null, "", chosen.length ? `/compare?${picker.kind}=${chosen.join(",")}` : "/compare");
    run(chosen);
  });
  if (ids.length) await run(ids, pid);
}

function setTitle() {
  document.getElementById("cmp-title").textContent = picker.kind === "models" ? "Compare models" : "Compare experiments";
}

function run(ids, pid = null) {
  return picker.kind === "models" ? compareModels(ids) : compare(ids, pid);
}

// ------------------------------------------------------------------------------------------------ picker

const PICK = 100;
const picker = { kind: "experiments", selected: new Set(), names: new Map(), offset: 0 };
const HIDE_FAILED = "attributes.status != 'failed' and attributes.status != 'lost'";

async function loadPicker(more = false) {
  const box = document.getElementById("pick-list");
  const err = document.getElementById("pick-error");
  const search = document.getElementById("pick-search");
  const showFailed = document.getElementById("pick-failed").checked;
  picker.offset = more ? picker.offset + PICK : 0;
  const filter = andFilters(toFilter(search.value), showFailed ? "" : HIDE_FAILED);
  const q = new URLSearchParams({ limit: String(PICK), offset: String(picker.offset), sort: "-created_at" });
  if (filter) q.set("filter", filter);
  let resp;
  try {
    resp = await api(`${API}/${picker.kind}?${q}`);
  } catch (e) {
    const msg = e.problem?.errors?.[0]?.message || e.message;
    showError(err, new Error(`Search: ${msg}`));
    search.setAttribute("aria-invalid", "true");
    return;
  }
  showError(err, null);
  search.setAttribute("aria-invalid", "false");
  const list = items(resp);
  const n = total(resp) ?? list.length;
  for (const r of list) picker.names.set(String(r.id), recordName(r, "#"));
  const label = (e) =>
    el(
      "label",
      { dataset: { id: String(e.id) } },
      el("input", {
        type: "checkbox",
        name: picker.kind,
        value: String(e.id),
        checked: picker.selected.has(String(e.id)),
        onchange: (ev) => {
          if (ev.target.checked) picker.selected.add(String(e.id));
          else picker.selected.delete(String(e.id));
          renderSelected();
        },
      }),
      swatch(e.id),
      `${recordName(e, "#")}`,
      el("span", { class: "muted small" }, ` #${e.id}${pickNote(e)}`),
      e.status === "succeeded" ? null : badge(e.status),
    );
  if (!more) {
    if (!list.length) {
      clear(box, muted(search.value.trim() || !showFailed ? `No ${picker.kind} match${showFailed ? "" : " (failed runs hidden)"}.` : `No ${picker.kind} yet. A pipeline's experiments are compared from its page.`));
    } else clear(box, list.map(label));
  } else box.append(...list.map(label));
  const more_ = document.getElementById("pick-more");
  const shown = picker.offset + list.length;
  more_.hidden = n <= shown;
  clear(more_, n > shown ? [`Showing ${shown} of ${n}. `, el("button", { type: "button", class: "button small", onclick: () => loadPicker(true) }, "Show more")] : []);
  renderSelected();
}

function pickNote(e) {
  if (picker.kind === "models") return e.metrics?.val_angle_mae_2s != null ? ` · angle MAE ${fmtNum(e.metrics.val_angle_mae_2s)} rad` : e.kind ? ` · ${e.kind}` : "";
  return e.metrics?.mean_error != null ? ` · mean ${fmtNum(e.metrics.mean_error)} rad` : "";
}

function renderSelected() {
  const box = document.getElementById("selected-runs");
  clear(
    box,
    [...picker.selected].map((id) =>
      el("span", { class: "chip", dataset: { id } }, swatch(id), picker.names.get(id) || `#${id}`),
    ),
  );
}

function swatch(id, type = null) {
  const s = el("span", { class: "swatch", "aria-hidden": "true" });
  s.style.background = runColor(id, type || (picker.kind === "models" ? "model" : "experiment"));
  return s;
}

// ------------------------------------------------------------------------------------------------ compare

const ALL_CARDS = ["table-card", "params-card", "metrics-card", "history-card", "scatter-card", "parcoords-card", "plots-card", "hist-card"];

function hideAll() {
  ALL_CARDS.forEach((i) => (document.getElementById(i).hidden = true));
}

async function compare(ids, pid = null) {
  const errBox = document.getElementById("cmp-error");
  showError(errBox, null);
  const cards = ["table-card", "plots-card", "hist-card"].map((i) => document.getElementById(i));
  if (!ids.length) {
    hideAll();
    showError(errBox, new Error("Pick at least one experiment."));
    return;
  }
  let cmp;
  try {
    cmp = await api(`${API}/compare?experiments=${ids.map(encodeURIComponent).join(",")}`);
  } catch (err) {
    hideAll();
    showError(errBox, err);
    return;
  }
  const rows = compareRows(cmp);
  cards[0].hidden = false;
  // From a reproduce pipeline's page: its results carry the paper's numbers and the preset's caveat.
  const results = pid ? (await pipelineResults(pid).catch(() => null))?.results : null;
  const records = (await Promise.all(rows.map((r) => api(`${API}/experiments/${r.id}`).catch(() => null)))).filter(Boolean);
  const references = referencesOf(records);
  clear(document.getElementById("table2"), renderTable2(cmp, { results, references, colors: true }));
  renderSides(records, "experiment");
  renderCharts(records, "experiment", references);
  await renderHistories(records, "experiment", references);
  // Overlaid plots from each experiment's time series.
  const series = [];
  for (const r of rows) {
    try {
      const cols = columns(await api(`${API}/experiments/${r.id}/timeseries?format=json`));
      if (cols.t?.length) series.push({ row: r, cols });
    } catch {
      /* an experiment without a time series is left out of the plots */
    }
  }
  drawOverlays(series);
}

async function compareModels(ids) {
  const errBox = document.getElementById("cmp-error");
  showError(errBox, null);
  hideAll();
  if (!ids.length) {
    showError(errBox, new Error("Pick at least one model."));
    return;
  }
  let records;
  try {
    records = await Promise.all(ids.map((id) => api(`${API}/models/${encodeURIComponent(id)}`)));
  } catch (err) {
    showError(errBox, err);
    return;
  }
  renderSides(records, "model");
  renderCharts(records, "model", null);
  await renderHistories(records, "model", null);
}

// ------------------------------------------------------------------------------------- side by side

const label = (r) => recordName(r, "#") + (r.name ? ` (#${r.id})` : "");

/** Equal as values (numbers within 1e-12 relative, lists and objects by their JSON). */
function same(a, b) {
  if (typeof a === "number" && typeof b === "number") return a === b || Math.abs(a - b) <= 1e-12 * Math.max(Math.abs(a), Math.abs(b));
  return JSON.stringify(a ?? null) === JSON.stringify(b ?? null);
}

/** Fields of `records` as rows [{field, values, differs}], `prefix` "params." or "metrics.". */
export function sideBySide(records, prefix) {
  const per = records.map((r) => fieldsOf(r));
  const fields = [...new Set(per.flatMap((f) => Object.keys(f).filter((k) => k.startsWith(prefix))))].sort();
  return fields.map((field) => {
    const values = per.map((f) => f[field]);
    return { field, values, differs: values.some((v) => !same(v, values[0])) };
  });
}

function sideTable(records, rows, type, id) {
  if (!rows.length) return muted("None recorded.");
  const head = el("tr", {}, el("th", { scope: "col" }, "Field"), records.map((r) => el("th", { scope: "col" }, swatch(r.id, type), el("a", { href: `/${type}s/${r.id}` }, label(r)))));
  const trs = rows.map((row) =>
    el(
      "tr",
      { class: row.differs ? "differs" : null, dataset: { field: row.field, differs: String(row.differs) } },
      el("th", { scope: "row" }, row.field.replace(/^(params|metrics)\./, "")),
      row.values.map((v) => el("td", { class: typeof v === "number" ? "num" : null }, show(v, fmtNum))),
    ),
  );
  const n = rows.filter((r) => r.differs).length;
  return el(
    "div",
    { class: "table-wrap" },
    el("table", { class: "side", id }, el("caption", {}, records.length > 1 ? `${n} of ${rows.length} differ (highlighted, marked ≠).` : `${rows.length} fields.`), el("thead", {}, head), el("tbody", {}, trs)),
  );
}

function renderSides(records, type) {
  const pc = document.getElementById("params-card");
  const mc = document.getElementById("metrics-card");
  pc.hidden = mc.hidden = false;
  clear(document.getElementById("params-side"), sideTable(records, sideBySide(records, "params."), type, "params-table"));
  clear(document.getElementById("metrics-side"), sideTable(records, sideBySide(records, "metrics."), type, "metrics-table"));
}

// ---------------------------------------------------------------------------------------- histories

/** Rows of several runs' (step, value) series on one x: the union of their steps, null where a run has none. */
export function alignSeries(list) {
  const xs = [...new Set(list.flatMap((s) => s.step))].sort((a, b) => a - b);
  const index = new Map(xs.map((x, i) => [x, i]));
  const data = list.map((s) => {
    const out = new Array(xs.length).fill(null);
    s.step.forEach((x, i) => (out[index.get(x)] = s.value[i]));
    return out;
  });
  return { x: xs, data };
}

async function renderHistories(records, type, references) {
  const card = document.getElementById("history-card");
  const box = clear(document.getElementById("cmp-history"));
  const got = await Promise.all(records.map((r) => api(`${API}/${type}s/${r.id}/metrics`).then((m) => ({ r, series: m.series || [] })).catch(() => ({ r, series: [] }))));
  const names = [...new Set(got.flatMap((g) => g.series.map((s) => s.name)))].sort();
  card.hidden = !names.length;
  if (!names.length) return;
  // Experiments' histories are compared only among runs of the same reference (like with like).
  const groups = new Map();
  for (const g of got) {
    const key = references ? references[String(g.r.id)] || "" : "";
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push(g);
  }
  for (const name of names) {
    for (const [ref, members] of groups) {
      const list = members.map((g) => ({ r: g.r, s: g.series.find((s) => s.name === name) })).filter((x) => x.s && x.s.step.length);
      if (!list.length) continue;
      const { x, data } = alignSeries(list.map((l) => l.s));
      const positive = data.flat().every((v) => v == null || v > 0);
      lineChart(box, {
        title: `${name}${groups.size > 1 ? ` — reference: ${ref || "unknown"}` : ""}`,
        xlabel: type === "model" ? "epoch" : "t (s)",
        ylabel: name,
        log: type === "model" && positive && /loss/.test(name),
        x,
        series: list.map((l, i) => ({ label: label(l.r), data: data[i], color: runColor(l.r.id, type) })),
      });
    }
  }
}

// ------------------------------------------------------------------------------ scatter, parallel coords

/** Numeric fields of `records` (metrics first, then parameters that differ, then the rest). */
export function numericFields(records) {
  const per = records.map((r) => fieldsOf(r));
  const all = [...new Set(per.flatMap((f) => Object.keys(f)))].filter((k) => per.some((f) => typeof f[k] === "number" && Number.isFinite(f[k])));
  const differs = (k) => per.some((f) => !same(f[k], per[0][k]));
  const rank = (k) => (k.startsWith("metrics.") ? 0 : differs(k) ? 1 : 2);
  return all.sort((a, b) => rank(a) - rank(b) || a.localeCompare(b)).map((k) => ({ field: k, differs: differs(k) }));
}

const SVG = "http://www.w3.org/2000/svg";
function svgEl(tag, attrs = {}, ...children) {
  const n = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) if (v !== null && v !== undefined) n.setAttribute(k, String(v));
  for (const c of children.flat()) if (c !== null && c !== undefined) n.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return n;
}

function extent(values) {
  const v = values.filter((x) => typeof x === "number" && Number.isFinite(x));
  if (!v.length) return [0, 1];
  let lo = Math.min(...v);
  let hi = Math.max(...v);
  if (hi === lo) {
    const d = Math.abs(lo) * 0.1 || 1;
    lo -= d;
    hi += d;
  }
  const pad = (hi - lo) * 0.06;
  return [lo - pad, hi + pad];
}

function refNote(records, references) {
  if (!references) return null;
  const refs = new Set(records.map((r) => references[String(r.id)] || ""));
  if (refs.size < 2) return null;
  return el("p", { class: "note differ" }, `These runs tracked ${refs.size} different references: their metrics are not comparable across references (Table 2 groups them; each point's tooltip names its reference).`);
}

function renderCharts(records, type, references) {
  const fields = numericFields(records);
  const sc = document.getElementById("scatter-card");
  const pc = document.getElementById("parcoords-card");
  sc.hidden = pc.hidden = !fields.length;
  if (!fields.length) return;
  const xs = document.getElementById("scatter-x");
  const ys = document.getElementById("scatter-y");
  const options = () => fields.map((f) => el("option", { value: f.field }, f.field + (f.differs ? "  ≠" : "")));
  clear(xs, options());
  clear(ys, options());
  const metricsF = fields.filter((f) => f.field.startsWith("metrics."));
  const paramsF = fields.filter((f) => f.field.startsWith("params.") && f.differs);
  const preferredY = type === "experiment" ? "metrics.itae" : "metrics.val_angle_mae_2s";
  ys.value = fields.some((f) => f.field === preferredY) ? preferredY : (metricsF[0] || fields[0]).field;
  xs.value = (paramsF[0] || metricsF.find((f) => f.field !== ys.value) || fields[0]).field;
  const draw = () => drawScatter(records, type, xs.value, ys.value, references);
  xs.onchange = ys.onchange = draw;
  draw();
  // parallel coordinates: differing parameters and the main metrics by default
  const defaults = [...paramsF.slice(0, 5), ...metricsF.filter((f) => f.differs).slice(0, 4)].map((f) => f.field);
  const chosen = new Set(defaults.length >= 2 ? defaults : fields.slice(0, 6).map((f) => f.field));
  const axes = document.getElementById("parcoords-axes");
  const redraw = () => drawParcoords(records, type, fields.map((f) => f.field).filter((f) => chosen.has(f)), references);
  clear(
    axes,
    fields.map((f) =>
      el(
        "label",
        { class: "inline-check" },
        el("input", { type: "checkbox", value: f.field, checked: chosen.has(f.field), onchange: (ev) => { if (ev.target.checked) chosen.add(f.field); else chosen.delete(f.field); redraw(); } }),
        f.field,
      ),
    ),
  );
  redraw();
}

function ticks(lo, hi, n = 5) {
  return Array.from({ length: n }, (_, i) => lo + ((hi - lo) * i) / (n - 1));
}

function drawScatter(records, type, fx, fy, references) {
  const box = clear(document.getElementById("scatter-box"));
  const W = 720, H = 380, L = 70, R = 20, T = 16, B = 48;
  const pts = records.map((r) => ({ r, x: valueOf(r, fx), y: valueOf(r, fy) })).filter((p) => typeof p.x === "number" && typeof p.y === "number");
  const [x0, x1] = extent(pts.map((p) => p.x));
  const [y0, y1] = extent(pts.map((p) => p.y));
  const sx = (v) => L + ((v - x0) / (x1 - x0)) * (W - L - R);
  const sy = (v) => H - B - ((v - y0) / (y1 - y0)) * (H - T - B);
  const svg = svgEl("svg", { class: "chart", id: "scatter", viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": `Scatter of ${fy} against ${fx}` });
  for (const v of ticks(x0, x1)) svg.append(svgEl("line", { class: "grid", x1: sx(v), x2: sx(v), y1: T, y2: H - B }), svgEl("text", { x: sx(v), y: H - B + 16, "text-anchor": "middle" }, fmtNum(v, 3)));
  for (const v of ticks(y0, y1)) svg.append(svgEl("line", { class: "grid", x1: L, x2: W - R, y1: sy(v), y2: sy(v) }), svgEl("text", { x: L - 6, y: sy(v) + 4, "text-anchor": "end" }, fmtNum(v, 3)));
  svg.append(
    svgEl("g", { class: "axis" }, svgEl("line", { x1: L, x2: W - R, y1: H - B, y2: H - B }), svgEl("line", { x1: L, x2: L, y1: T, y2: H - B })),
    svgEl("text", { x: (L + W - R) / 2, y: H - 8, "text-anchor": "middle" }, fx),
    svgEl("text", { x: 14, y: (T + H - B) / 2, "text-anchor": "middle", transform: `rotate(-90 14 ${(T + H - B) / 2})` }, fy),
  );
  for (const p of pts) {
    const ref = references?.[String(p.r.id)];
    svg.append(
      svgEl("circle", { class: "run-dot", cx: sx(p.x), cy: sy(p.y), r: 6, fill: runColor(p.r.id, type), "data-id": String(p.r.id) },
        svgEl("title", {}, `${label(p.r)}: ${fx} = ${fmtNum(p.x)}, ${fy} = ${fmtNum(p.y)}${ref ? ` · ${ref}` : ""}`)),
    );
  }
  box.append(svg, legend(records, type), refNote(records, references) || "");
  if (pts.length < records.length) box.append(muted(`${records.length - pts.length} run(s) without both values are not drawn.`));
}

function drawParcoords(records, type, axes, references) {
  const box = clear(document.getElementById("parcoords-box"));
  if (axes.length < 2) {
    box.append(muted("Choose at least two axes."));
    return;
  }
  const W = Math.max(720, 130 * axes.length), H = 380, T = 40, B = 40, L = 60, R = 60;
  const ax = (i) => L + (i * (W - L - R)) / (axes.length - 1);
  const scales = axes.map((f) => extent(records.map((r) => valueOf(r, f))));
  const sy = (i, v) => H - B - ((v - scales[i][0]) / (scales[i][1] - scales[i][0])) * (H - T - B);
  const svg = svgEl("svg", { class: "chart", id: "parcoords", viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": `Parallel coordinates over ${axes.join(", ")}` });
  axes.forEach((f, i) => {
    const short = f.split(".").slice(-2).join(".");
    svg.append(
      svgEl("g", { class: "axis" }, svgEl("line", { x1: ax(i), x2: ax(i), y1: T, y2: H - B })),
      svgEl("text", { x: ax(i), y: T - 22, "text-anchor": "middle" }, short, svgEl("title", {}, f)),
      svgEl("text", { x: ax(i), y: T - 8, "text-anchor": "middle" }, fmtNum(scales[i][1], 3)),
      svgEl("text", { x: ax(i), y: H - B + 16, "text-anchor": "middle" }, fmtNum(scales[i][0], 3)),
    );
  });
  for (const r of records) {
    const vals = axes.map((f) => valueOf(r, f));
    let d = "";
    let pen = false;
    vals.forEach((v, i) => {
      if (typeof v !== "number" || !Number.isFinite(v)) {
        pen = false;
        return;
      }
      d += `${pen ? "L" : "M"}${ax(i).toFixed(1)},${sy(i, v).toFixed(1)} `;
      pen = true;
    });
    if (!d) continue;
    const ref = references?.[String(r.id)];
    svg.append(svgEl("path", { class: "run-line", d: d.trim(), stroke: runColor(r.id, type), "data-id": String(r.id) }, svgEl("title", {}, `${label(r)}${ref ? ` · ${ref}` : ""}`)));
  }
  box.append(svg, legend(records, type), refNote(records, references) || "");
}

function legend(records, type) {
  return el("div", { class: "legend" }, records.map((r) => el("span", {}, swatch(r.id, type), label(r))));
}

/** Runs that tracked the same reference (same length and values), in order of first appearance. */
export function groupByReference(series) {
  const groups = [];
  for (const s of series) {
    const key = (c) => `${c.t.length}:${[0.25, 0.5, 0.75, 1].map((f) => {
      const i = Math.min(c.t.length - 1, Math.floor(f * (c.t.length - 1)));
      return `${Number(c.ref_u[i]).toFixed(4)},${Number(c.ref_v[i]).toFixed(4)}`;
    }).join(";")}`;
    const k = key(s.cols);
    let g = groups.find((x) => x.key === k);
    if (!g) groups.push((g = { key: k, members: [] }));
    g.members.push(s);
  }
  return groups;
}

/** Overlaid θ/φ tracking and error histograms of [{row: {label}, cols: {t, u, v, ref_u, ref_v}}], one set per
 *  reference that the runs tracked (a step run is never drawn against a sine's reference). */
function drawOverlays(series) {
  const cards = ["table-card", "plots-card", "hist-card"].map((i) => document.getElementById(i));
  cards[1].hidden = cards[2].hidden = !series.length;
  const plots = clear(document.getElementById("cmp-plots"));
  const hists = clear(document.getElementById("cmp-hist"));
  if (!series.length) return;
  const groups = groupByReference(series);
  groups.forEach((g, gi) => {
    const t = g.members[0].cols.t;
    const which = groups.length > 1 ? ` — reference ${gi + 1} of ${groups.length} (${g.members.length} run${g.members.length > 1 ? "s" : ""})` : "";
    for (const [axis, sym] of [["u", "θ"], ["v", "φ"]]) {
      lineChart(plots, {
        title: `${sym} against the reference${which}`,
        xlabel: "t (s)",
        ylabel: `${sym} (rad)`,
        x: t,
        series: [
          { label: `${sym} reference`, data: g.members[0].cols[`ref_${axis}`], color: "#000000", dash: [6, 4] },
          ...g.members.map((s) => ({ label: s.row.label, data: s.cols[axis], color: runColor(s.row.id) })),
        ],
      });
    }
    for (const [axis, sym] of [["u", "θ"], ["v", "φ"]]) {
      histChart(hists, {
        title: `${sym} tracking error${which}`,
        xlabel: `${sym}_ref − ${sym} (rad)`,
        symmetric: true,
        series: g.members.map((s) => ({ label: s.row.label, color: runColor(s.row.id), values: s.cols[`ref_${axis}`].map((r, k) => r - s.cols[axis][k]) })),
      });
    }
  });
}

// ------------------------------------------------------------------------------------ a pipeline's runs

/** A reproduce pipeline's own experiments, from its artifacts (results.json and timeseries/<name>.csv). */
async function comparePipeline(pid) {
  const errBox = document.getElementById("cmp-error");
  let loaded;
  try {
    loaded = await pipelineResults(pid);
  } catch (err) {
    showError(errBox, err);
    return;
  }
  const { results, artifacts } = loaded;
  document.querySelector(".page-head h1").textContent = `Compare: pipeline ${pid}`;
  const card = document.getElementById("table-card");
  card.hidden = false;
  clear(document.getElementById("table2"), renderTable2({ rows: pipelineRows(results) }, { results, pipeline: pid }));
  // Overlay the runs that share the step reference (the paper's Table 2 / Figure 11 comparison).
  const names = Object.keys(results.experiments || {}).filter((n) => !/sine|ramp/.test(n));
  const series = [];
  for (const name of names) {
    const a = artifacts.find((x) => x.name === `timeseries/${name}.csv`);
    if (!a) continue;
    try {
      const text = await api(a.url);
      const cols = parseCsv(typeof text === "string" ? text : "");
      if (cols.t?.length) series.push({ row: { id: name, label: name }, cols });
    } catch {
      /* left out */
    }
  }
  drawOverlays(series);
}

/** {results, artifacts} of pipeline `pid`: its results.json (null until it has finished) and artifact list. */
export async function pipelineResults(pid) {
  const artifacts = await api(`${API}/pipelines/${pid}/artifacts`);
  const list = Array.isArray(artifacts) ? artifacts : items(artifacts);
  const res = list.find((a) => a.name === "results.json");
  if (!res) throw new Error(`Pipeline ${pid} has no results yet.`);
  const raw = await api(res.url);
  const results = typeof raw === "string" ? JSON.parse(raw) : raw;
  return { results, artifacts: list };
}

/** What an experiment tracked, in words (its reference spec and duration): runs are compared only with runs
 *  that tracked the same. */
export function referenceLabel(ref, duration) {
  if (!ref || typeof ref !== "object") return "the default reference";
  const kind = String(ref.kind || "reference").replace(/_/g, " ");
  const skip = new Set(["kind"]);
  const parts = Object.entries(ref)
    .filter(([k, v]) => !skip.has(k) && v !== null && typeof v !== "object")
    .map(([k, v]) => {
      const unit = /_s$/.test(k) ? " s" : /_hz$/.test(k) ? " Hz" : "";
      return `${k.replace(/_(s|hz)$/, "").replace(/_/g, " ")} ${typeof v === "number" ? fmtNum(v) : v}${unit}`;
    });
  const lists = Object.entries(ref).filter(([, v]) => Array.isArray(v)).map(([k, v]) => `${k.replace(/_/g, " ")} [${v.map((x) => (Array.isArray(x) ? `(${x.map((y) => fmtNum(y, 3)).join(", ")})` : fmtNum(x, 3))).join(", ")}]`);
  const dur = Number(duration) > 0 ? `, ${fmtNum(Number(duration))} s` : "";
  return `${kind}: ${[...parts, ...lists].join(", ")}${dur}`;
}

/** {experiment id: reference label} of experiment records. */
export function referencesOf(records) {
  const out = {};
  for (const r of records) out[String(r.id)] = referenceLabel(r.params?.reference, r.params?.duration_s);
  return out;
}

/** Table 2 rows of a reproduce's results.json: one per closed-loop run. */
export function pipelineRows(results) {
  return Object.entries(results.experiments || {}).map(([name, m]) => ({
    experiment_id: name,
    name,
    model: "",
    reference: /sine/.test(name) ? "sine" : /ramp/.test(name) ? "ramp" : "random steps",
    itae: m.itae ?? null,
    mean_error: m.mean_error ?? null,
    median_error: m.median_error ?? null,
    execution_time_s: m.step_time_ms_median != null ? m.step_time_ms_median / 1000 : null,
  }));
}

/** {column: number[]} of a CSV with a header row (the runner's time-series layout). */
export function parseCsv(text) {
  const lines = text.split(/\r?\n/).filter(Boolean);
  if (!lines.length) return {};
  const head = lines[0].split(",");
  const cols = Object.fromEntries(head.map((h) => [h, []]));
  for (const line of lines.slice(1)) {
    const cells = line.split(",");
    head.forEach((h, i) => cols[h].push(cells[i] === "" ? null : Number(cells[i])));
  }
  return cols;
}

/** [{id, label, metrics}] from a compare response, whatever its exact envelope. */
export function compareRows(cmp) {
  const list = Array.isArray(cmp) ? cmp : cmp?.rows || cmp?.experiments || cmp?.items || [];
  return list.map((r) => {
    const id = r.experiment_id ?? r.id;
    const metrics = r.metrics && typeof r.metrics === "object" ? { ...r, ...r.metrics } : r;
    if (metrics.execution_time_s == null && metrics.step_time_ms_median != null) metrics.execution_time_s = metrics.step_time_ms_median / 1000;
    const model = (r.model || "").replace(/\s*\(.*\)$/, "");
    const label = [r.name || r.label || `#${id}`, model].filter(Boolean).join(" · ");
    return { id, label, metrics, raw: r };
  });
}

/** The Table 2 layout: one row per experiment, the paper's four columns, best value in bold — among the runs
 *  that tracked the same reference only (a 2 s sine is never "beaten" by a 12 s step run). `references`:
 *  {experiment id: label of what it tracked}; rows are grouped under one heading per reference when they differ. */
export function renderTable2(cmp, { results = null, pipeline = null, paperRows = true, references = null, colors = false } = {}) {
  const rows = compareRows(cmp);
  if (!rows.length) return muted("Nothing to compare.");
  const refOf = (r) => references?.[String(r.id)] ?? r.raw?.reference ?? "";
  const groups = [];
  for (const r of rows) {
    const key = refOf(r);
    let g = groups.find((x) => x.key === key);
    if (!g) groups.push((g = { key, rows: [] }));
    g.rows.push(r);
  }
  const best = new Map(); // group key → {metric: best value}
  for (const g of groups) {
    const b = {};
    for (const [key] of TABLE2) {
      const vals = g.rows.map((r) => Number(r.metrics[key])).filter(Number.isFinite);
      if (vals.length > 1) b[key] = Math.min(...vals);
    }
    best.set(g.key, b);
  }
  const head = el(
    "tr",
    {},
    el("th", { scope: "col" }, "Experiment"),
    TABLE2.map(([, h, u]) => el("th", { scope: "col", class: "num" }, `${h} (${u})`)),
  );
  const grouped = groups.length > 1;
  const rowOf = (r, b) =>
    el(
      "tr",
      { dataset: { experiment: String(r.id), reference: refOf(r) } },
      el("th", { scope: "row" }, colors ? swatch(r.id, "experiment") : null, pipeline ? r.label : el("a", { href: `/experiments/${r.id}` }, r.label)),
      TABLE2.map(([key, , , scale]) => {
        const v = r.metrics[key];
        const n = Number(v);
        return el(
          "td",
          { class: `num${v != null && b[key] === n ? " best" : ""}`, dataset: { metric: key, value: v == null ? "" : String(v) } },
          v == null ? "–" : fmtNum(n * scale, 5),
        );
      }),
    );
  const body = groups.flatMap((g) => [
    grouped ? el("tr", { class: "group" }, el("th", { scope: "colgroup", colspan: String(TABLE2.length + 1), class: "group-row" }, `Reference: ${g.key || "unknown"} (${g.rows.length} run${g.rows.length > 1 ? "s" : ""})`)) : null,
    ...g.rows.map((r) => rowOf(r, best.get(g.key))),
  ]).filter(Boolean);
  // The paper's own numbers (hardware), for orientation, when a reproduce's results carry them.
  const paper = Object.entries((paperRows && results?.paper_table2) || {}).map(([name, m]) =>
    el(
      "tr",
      { class: "paper-row" },
      el("th", { scope: "row" }, `Paper: ${name}`),
      TABLE2.map(([key, , , scale]) => {
        const v = key === "execution_time_s" ? (m.step_time_ms != null ? m.step_time_ms / 1000 : null) : m[key];
        return el("td", { class: "num" }, v == null ? "–" : fmtNum(v * scale, 5));
      }),
    ),
  );
  body.push(...paper);
  const wrap = el("div", { class: "table-wrap" });
  if (results?.note) wrap.append(el("p", { class: "note" }, results.note));
  wrap.append(
    el(
      "table",
      { class: "table2", id: "table2-table" },
      el("caption", {}, `Bold: the best value of each column${grouped ? " among the runs that tracked the same reference (the runs below tracked different references, which are not compared with each other)" : ""}. ITAE summed over the reference's steps; execution time: wall time of one controller step.`),
      el("thead", {}, head),
      el("tbody", {}, body),
    ),
  );
  return wrap;
}
