// Small DOM helpers shared by the pages. Text goes in through textContent only (never innerHTML of API data).

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(node.dataset, v);
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

export function clear(node, ...children) {
  node.replaceChildren(...children.flat().filter((c) => c !== null && c !== undefined));
  return node;
}

export function muted(text) {
  return el("p", { class: "muted" }, text);
}

/** A status badge; unknown statuses are shown as they are, never as a guess. */
export function badge(status) {
  const s = status || "unknown";
  return el("span", { class: "badge", dataset: { status: s } }, s);
}

export function setBadge(node, status) {
  const s = status || "unknown";
  node.dataset.status = s;
  node.textContent = s;
}

export function fmtNum(v, digits = 4) {
  if (v === null || v === undefined || v === "") return "–";
  const n = Number(v);
  if (!Number.isFinite(n)) return String(v);
  if (Number.isInteger(n) && Math.abs(n) < 1e9) return n.toLocaleString("en-US");
  const a = Math.abs(n);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return n.toExponential(3);
  return n.toPrecision(digits).replace(/(\.\d*?)0+$/, "$1").replace(/\.$/, "");
}

/** "2026-12-13 10:02:03" style, in the browser's local time; the API's naive times are UTC. */
export function fmtTime(iso) {
  if (!iso) return "–";
  const d = parseTime(iso);
  if (!d) return String(iso);
  const pad = (x) => String(x).padStart(2, "0");
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}`;
}

export function parseTime(iso) {
  if (!iso) return null;
  const s = /[zZ]|[+-]\d\d:?\d\d$/.test(iso) ? iso : `${iso}Z`;
  const d = new Date(s);
  return Number.isNaN(d.getTime()) ? null : d;
}

export function fmtDuration(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(Number(seconds))) return "–";
  let s = Math.max(0, Math.round(Number(seconds)));
  const h = Math.floor(s / 3600);
  s -= h * 3600;
  const m = Math.floor(s / 60);
  s -= m * 60;
  if (h) return `${h} h ${m} min`;
  if (m) return `${m} min ${s} s`;
  return `${s} s`;
}

/** Seconds between a record's start and its end (or now while it runs). */
export function elapsed(rec) {
  const a = parseTime(rec?.started_at);
  if (!a) return null;
  const b = parseTime(rec?.finished_at) || new Date();
  return (b - a) / 1000;
}

export function progressBar(fraction, status, label = "Progress") {
  const pct = Math.round(Math.min(Math.max(Number(fraction) || 0, 0), 1) * 100);
  const fill = el("div", { class: "progress-fill" });
  fill.style.width = `${pct}%`;
  return el(
    "div",
    {
      class: "progress mini",
      role: "progressbar",
      "aria-label": label,
      "aria-valuemin": 0,
      "aria-valuemax": 100,
      "aria-valuenow": pct,
      dataset: { status: status || "unknown" },
    },
    fill,
  );
}

export function table(headers, rows, { caption, className } = {}) {
  const thead = el(
    "thead",
    {},
    el(
      "tr",
      {},
      headers.map((h) =>
        typeof h === "string" ? el("th", { scope: "col" }, h) : el("th", { scope: "col", class: h.class }, h.label),
      ),
    ),
  );
  const tbody = el("tbody", {}, rows);
  return el(
    "div",
    { class: "table-wrap" },
    el("table", { class: className }, caption ? el("caption", {}, caption) : null, thead, tbody),
  );
}

export function kv(dl, pairs) {
  clear(
    dl,
    pairs.filter(([, v]) => v !== undefined).flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v ?? "–")]),
  );
}

/** A record's one display name (every page uses it): its user name if set, else its kind, id and what it is,
 *  e.g. "experiment 9 · NEMPC + model 2 on rig", "model 4 · combined model", "job 12 · pipeline".
 *  `kindLabel` (optional) names the kind where the record does not ("Experiment", "experiments"); "#" is
 *  read as "no hint" (earlier callers). */
export function recordName(rec, kindLabel = "") {
  return displayName(rec, kindLabel);
}

const SINGULAR = { datasets: "dataset", models: "model", experiments: "experiment", pipelines: "pipeline", jobs: "job" };
const PLANNER_NAMES = { nempc: "NEMPC", mppi: "MPPI", cem: "iCEM", ps: "predictive sampling" };

/** The kind of a record as one lower-case word: dataset, model, experiment, pipeline or job. */
export function recordKind(rec, hint = "") {
  const h = String(hint || "").toLowerCase().replace(/^#$/, "");
  if (rec?.type) return String(rec.type);
  if (SINGULAR[h]) return SINGULAR[h];
  if (Object.values(SINGULAR).includes(h)) return h;
  if (rec && rec.attempt !== undefined && rec.record_type !== undefined) return "job";
  return h || "record";
}

/** A model's kind in the glossary's words: "combined" for the earlier "error". */
export function modelKind(kind) {
  if (!kind) return "";
  return kind === "error" ? "combined" : String(kind);
}

export function displayName(rec, kindLabel = "") {
  if (!rec) return "";
  if (rec.name) return String(rec.name);
  const kind = recordKind(rec, kindLabel);
  const what = summaryOf(rec, kind);
  return `${kind} ${rec.id}${what ? ` · ${what}` : ""}`;
}

function summaryOf(r, kind) {
  const p = r.params || {};
  if (kind === "experiment") {
    const plannerKind = typeof p.planner === "string" ? p.planner : p.planner?.planner ?? (p.nempc ? "nempc" : null);
    const planner = plannerKind ? PLANNER_NAMES[plannerKind] || plannerKind : null;
    const m = typeof p.model === "object" && p.model ? p.model : null;
    let model = null;
    if (r.model_id != null) model = `model ${r.model_id}`;
    else if (m?.kind === "record") model = `model ${m.id}`;
    else if (m?.kind === "paper") model = `paper networks (${m.net || "combined"})`;
    else if (m?.kind === "bundle") model = "a model bundle";
    else if (planner) model = "analytical model";
    const plantSpec = p.plant;
    const plant = r.plant || (typeof plantSpec === "string" ? plantSpec : plantSpec?.plant) || null;
    const head = [planner, model].filter(Boolean).join(" + ");
    return [head, plant ? `on ${plant}` : ""].filter(Boolean).join(" ");
  }
  if (kind === "model") {
    const k = modelKind(r.kind || p.kind);
    return k ? `${k} model` : "";
  }
  if (kind === "dataset") {
    const plant = r.plant || (typeof p.plant === "string" ? p.plant : p.plant?.plant);
    const runs = r.runs ?? p.runs;
    return [plant, runs != null ? `${runs} run${runs === 1 ? "" : "s"}` : ""].filter(Boolean).join(", ");
  }
  if (kind === "pipeline") {
    const preset = r.preset || p.preset;
    return preset ? `${preset} preset` : "";
  }
  if (kind === "job") return r.kind ? String(r.kind).replace(/_/g, " ") : "";
  return "";
}

/** A link to record `id` of `kind` (plural or singular) with its short name ("pipeline 3"): where only the
 *  id is known. */
export function recordLink(kind, id) {
  const k = SINGULAR[kind] || kind;
  return el("a", { href: `/${k}s/${id}` }, `${k} ${id}`);
}

/** Natural order of names: "figure8" before "figure13". */
export function naturalCompare(a, b) {
  return String(a).localeCompare(String(b), undefined, { numeric: true, sensitivity: "base" });
}

/**
 * A full-size overlay (a modal <dialog>, closed by its button, Escape or a click beside it) titled `title`;
 * `build(body)` fills it. Returns the dialog.
 */
export function openViewer(title, build) {
  let dlg = document.getElementById("viewer");
  if (!dlg) {
    dlg = el("dialog", { id: "viewer", class: "viewer", "aria-labelledby": "viewer-title" });
    dlg.addEventListener("click", (ev) => {
      if (ev.target === dlg) dlg.close();
    });
    dlg.addEventListener("close", () => clear(dlg));
    document.body.append(dlg);
  }
  const body = el("div", { class: "viewer-body", id: "viewer-body" });
  clear(
    dlg,
    el("div", { class: "viewer-head" }, el("h2", { id: "viewer-title" }, title), el("button", { class: "button small", type: "button", id: "viewer-close", onclick: () => dlg.close() }, "Close")),
    body,
  );
  if (!dlg.open) dlg.showModal();
  build(body);
  return dlg;
}

/** An image at full size in the overlay. */
export function viewImage(src, title) {
  return openViewer(title, (body) => body.append(el("img", { src, alt: title, class: "viewer-img" })));
}

export function tagList(tags) {
  return (tags || []).map((t) => el("span", { class: "tag" }, t));
}

export function showError(node, err) {
  if (!node) return;
  node.hidden = !err;
  node.textContent = err ? (err.message || String(err)) : "";
}

/** Query-string parameter. */
export function qp(name) {
  return new URLSearchParams(location.search).get(name);
}

/**
 * Seconds left for a running job, estimated from its overall progress and elapsed time. The ETA in progress
 * events is the current stage's (a pipeline's sub-stage reports its own), so it is not used for the whole job.
 */
export function etaOf(job, fraction, etaS = undefined) {
  // A pipeline estimates its own ETA from the rates its stages ran at (app/jobs/kinds/stages.py): none until
  // a stage has finished and the running one has progress, rather than a guess from the bar's fixed spans.
  if (job?.kind === "pipeline") {
    const e = etaS !== undefined ? etaS : job.eta_s;
    return e === null || e === undefined || !Number.isFinite(Number(e)) ? null : Math.max(Number(e), 0);
  }
  const t = elapsed(job);
  const f = Number(fraction);
  if (t === null || !(f >= 0.02) || f >= 1) return null;
  return (t * (1 - f)) / f;
}
