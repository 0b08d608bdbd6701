// Compare experiments: Table 2's layout from GET /api/v1/compare, overlaid θ/φ plots and error histograms.
import { API, api, items } from "./api.js";
import { columns, COLORS, histChart, lineChart } from "./plots.js";
import { badge, clear, el, fmtNum, muted, qp, recordName, showError } from "./ui.js";

/** Table 2's columns: [metric key, header, unit]. */
export const TABLE2 = [
  ["itae", "ITAE", "rad·s²", 1],
  ["mean_error", "Mean tracking error", "rad", 1],
  ["median_error", "Median tracking error", "rad", 1],
  ["execution_time_s", "Execution time (median step)", "ms", 1000],
];

export async function init() {
  const ids = (qp("experiments") || "").split(",").map((s) => s.trim()).filter(Boolean);
  const pipeline = qp("pipeline");
  await pickList(ids);
  const pid = pipeline && /^\d+$/.test(pipeline) ? pipeline : null;
  if (pid && !ids.length) comparePipeline(pid);
  document.getElementById("pick").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const chosen = [...document.querySelectorAll("#pick-list input:checked")].map((i) => i.value);
    history.replaceState(null, "", chosen.length ? `/compare?experiments=${chosen.join(",")}` : "/compare");
    compare(chosen);
  });
  if (ids.length) compare(ids, pid);
}

async function pickList(ids) {
  const box = document.getElementById("pick-list");
  try {
    const list = items(await api(`${API}/experiments?limit=200&sort=-created_at`));
    if (!list.length) {
      clear(box, muted("No experiments yet. A pipeline's experiments are compared from its page."));
      return;
    }
    clear(
      box,
      list.map((e) =>
        el(
          "label",
          {},
          el("input", { type: "checkbox", name: "experiments", value: String(e.id), checked: ids.includes(String(e.id)) }),
          `${recordName(e, "#")}`,
          el("span", { class: "muted small" }, ` #${e.id}${e.metrics?.mean_error != null ? ` · mean ${fmtNum(e.metrics.mean_error)} rad` : ""}`),
          e.status === "succeeded" ? null : badge(e.status),
        ),
      ),
    );
  } catch (err) {
    clear(box, muted(`Cannot list experiments: ${err.message}`));
  }
}

async function compare(ids, pid = null) {
  const errBox = document.getElementById("cmp-error");
  showError(errBox, null);
  const cards = ["table-card", "plots-card", "hist-card"].map((i) => document.getElementById(i));
  if (!ids.length) {
    cards.forEach((c) => (c.hidden = true));
    showError(errBox, new Error("Pick at least one experiment."));
    return;
  }
  let cmp;
  try {
    cmp = await api(`${API}/compare?experiments=${ids.map(encodeURIComponent).join(",")}`);
  } catch (err) {
    cards.forEach((c) => (c.hidden = true));
    showError(errBox, err);
    return;
  }
  const rows = compareRows(cmp);
  cards[0].hidden = false;
  // From a reproduce pipeline's page: its results carry the paper's numbers and the preset's caveat.
  const results = pid ? (await pipelineResults(pid).catch(() => null))?.results : null;
  const records = await Promise.all(rows.map((r) => api(`${API}/experiments/${r.id}`).catch(() => null)));
  clear(document.getElementById("table2"), renderTable2(cmp, { results, references: referencesOf(records.filter(Boolean)) }));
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
          ...g.members.map((s, i) => ({ label: s.row.label, data: s.cols[axis], color: COLORS[i % COLORS.length] })),
        ],
      });
    }
    for (const [axis, sym] of [["u", "θ"], ["v", "φ"]]) {
      histChart(hists, {
        title: `${sym} tracking error${which}`,
        xlabel: `${sym}_ref − ${sym} (rad)`,
        symmetric: true,
        series: g.members.map((s, i) => ({ label: s.row.label, color: COLORS[i % COLORS.length], values: s.cols[`ref_${axis}`].map((r, k) => r - s.cols[axis][k]) })),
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
      if (cols.t?.length) series.push({ row: { label: name }, cols });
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
export function renderTable2(cmp, { results = null, pipeline = null, paperRows = true, references = null } = {}) {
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
      el("th", { scope: "row" }, pipeline ? r.label : el("a", { href: `/experiments/${r.id}` }, r.label)),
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
