// A record's page: status, its job's progress and log streamed over SSE, cancel, metrics, parameters,
// tags and notes, downloads, and the plots of its kind.
import { API, api, ApiError, items, jobIdOf, TERMINAL } from "./api.js";
import { cancelJob, watchJob } from "./job.js";
import { columns, histChart, lineChart } from "./plots.js";
import { badge, clear, displayName, el, elapsed, etaOf, fmtDuration, fmtNum, fmtTime, kv, modelKind, muted, naturalCompare, openViewer, recordLink, setBadge, showError, viewImage } from "./ui.js";

const body = document.body;
const kind = body.dataset.kind;
const collection = body.dataset.collection;
const id = body.dataset.record;
const url = `${collection}/${id}`;

let record = null;
let job = null;
let watcher = null;
let liveCurves = null;
/** Every progress event's metrics so far (the stream replays them from the job's start). */
const metricsLog = [];

export async function init() {
  setupNotes();
  document.getElementById("cancel").addEventListener("click", onCancel);
  await loadRecord();
}

async function loadRecord() {
  try {
    record = await api(url);
  } catch (err) {
    showError(document.getElementById("rec-error"), err.status === 404 ? new Error(`There is no ${kind.slice(0, -1)} ${id}.`) : err);
    setBadge(document.getElementById("rec-status"), "unknown");
    return;
  }
  renderRecord();
  // A pipeline's dataset, model or experiment carries the pipeline's job: its progress is the pipeline's, shown
  // on the pipeline's page (linked under Record), not here.
  const child = kind !== "jobs" && kind !== "pipelines" && record.pipeline_id != null;
  const jid = kind === "jobs" ? record.id : child ? null : jobIdOf(record);
  if (jid != null && !watcher) startWatching(jid);
  else if (jid == null) renderPlots();
}

function renderRecord() {
  const name = displayName(record, kind);
  document.getElementById("rec-title").textContent = name;
  document.getElementById("rec-name").textContent = name;
  document.title = `${name} · softmpc`;
  updateStatus();
  renderMetrics();
  renderParams();
  renderMeta();
  const tags = document.getElementById("tags");
  const notes = document.getElementById("notes");
  if (tags && document.activeElement !== tags) tags.value = (record.tags || []).join(", ");
  if (notes && document.activeElement !== notes) notes.value = record.notes || "";
  if (kind === "jobs" && record.record_type) {
    const a = document.getElementById("job-record");
    a.href = `/${record.record_type}s/${record.record_id}`;
    a.hidden = false;
  }
}

/** The badge shows the job's status while it is active (the record follows it), else the record's. */
function currentStatus() {
  if (kind === "jobs") return job?.status || record?.status;
  if (job && !TERMINAL.has(job.status)) return job.status;
  if (job && record && !TERMINAL.has(record.status)) return job.status; // a crashed job: the record may lag
  return record?.status || job?.status;
}

function updateStatus() {
  const status = currentStatus();
  setBadge(document.getElementById("rec-status"), status);
  const active = status === "queued" || status === "running";
  const cancel = document.getElementById("cancel");
  cancel.hidden = !active || !(job || kind === "jobs");
  const live = document.getElementById("live");
  if (live) {
    live.hidden = status !== "running";
    const frame = document.getElementById("live-frame");
    if (status === "running" && frame.getAttribute("src") === "about:blank") {
      // Selection is per browser: ask the view to make the next one to connect (this iframe) follow this run.
      // Fire and forget: the iframe connects seconds later, once viser's client has loaded.
      fetch(`/live/follow?experiment=${encodeURIComponent(id)}`, { method: "POST", credentials: "same-origin", keepalive: true }).catch(() => {});
      frame.src = "/viser/";
    }
    if (status !== "running" && frame.getAttribute("src") !== "about:blank") frame.src = "about:blank";
  }
  const err = plainError(record?.error || job?.error);
  showError(document.getElementById("rec-error"), status && ["failed", "lost"].includes(status) && err ? new Error(`${status}: ${err}`) : null);
}

/** An error as an operator reads it: a Python traceback becomes its last line (the exception and its message);
 *  the whole traceback stays in the job's log. */
export function plainError(text) {
  if (!text) return "";
  const s = String(text);
  if (!/Traceback \(most recent call last\)|^\s+File "/m.test(s)) return s;
  const lines = s.split(/\r?\n/).map((l) => l.trim()).filter(Boolean);
  const last = [...lines].reverse().find((l) => !/^(File "|Traceback|\^|~)/.test(l)) || lines.at(-1) || s;
  return `${last.replace(/^[\w.]*(Error|Exception):\s*/, "")} (details in the log)`;
}

function startWatching(jid) {
  const panel = document.getElementById("job");
  panel.hidden = false;
  const link = document.getElementById("job-link");
  link.href = `/jobs/${jid}`;
  link.textContent = `job ${jid}`;
  const logEl = document.getElementById("log");
  const stream = document.getElementById("stream-state");
  let logLoaded = false;
  watcher = watchJob(jid, {
    onJob(j) {
      job = j;
      updateStatus();
      const p = document.getElementById("progress");
      p.dataset.status = j.status;
      if (!logLoaded && TERMINAL.has(j.status)) {
        logLoaded = true;
        loadLog(jid, logEl);
      }
      // A failed or lost job: its log is what a person wants to read next.
      if (j.status === "failed" || j.status === "lost") document.getElementById("log-box").open = true;
    },
    onProgress(p) {
      const status = currentStatus();
      if (p.fraction < 1) reached = Math.max(reached, p.fraction);
      setBar(p.fraction, status);
      const left = etaOf(job, p.fraction, kind === "pipelines" ? p.eta_s : undefined);
      const eta = left != null && status === "running" ? ` · about ${fmtDuration(left)} left` : kind === "pipelines" && status === "running" && p.fraction < 1 ? " · time left: estimated once a stage has finished" : "";
      const waiting = status === "queued" ? `Queued: waiting for a free worker. ${QUEUED_NOTE[kind] || ""}`.trim() : "Started: waiting for the first progress report…";
      document.getElementById("progress-msg").textContent = TERMINAL.has(status) ? finishedText(status) : (p.message || waiting) + eta;
      if (kind === "pipelines" && p.message && status !== "queued") pushRecent(p.message);
      const stageNo = p.metrics?.pipeline_stage;
      if (kind === "pipelines" && stageNo !== undefined && stageNo !== lastStage) {
        lastStage = stageNo;
        loadStages();
      }
      if (p.metrics && Object.keys(p.metrics).length) {
        metricsLog.push([p.metrics, p.message]);
        if (liveCurves) liveCurves(p.metrics, p.message);
      }
    },
    onLog(line, level) {
      if (level && level !== "info" && level !== "INFO") line = `${level.toUpperCase()} ${line}`;
      const atEnd = logEl.scrollTop + logEl.clientHeight >= logEl.scrollHeight - 4;
      logEl.append(`${line}\n`);
      if (atEnd) logEl.scrollTop = logEl.scrollHeight;
    },
    onStatus(status) {
      updateStatus();
      if (kind === "experiments" && !plotted && !TERMINAL.has(status)) renderPlots();
      if (TERMINAL.has(status)) {
        document.getElementById("progress-msg").textContent = finishedText(status);
        setBar(job?.progress ?? reached, status);
      }
    },
    onStream(state) {
      stream.textContent =
        state === "live"
          ? "Live: updates stream from the service."
          : state === "closed"
            ? ""
            : state === "reconnecting"
              ? "Live updates interrupted; reconnecting (the status is re-checked every 10 s)…"
              : `Live updates unavailable (${state}); polling.`;
    },
    async onDone() {
      // Results land before the terminal status: reload the record for its metrics and artifacts.
      try {
        record = await api(url);
      } catch {
        /* keep what we have */
      }
      renderRecord();
      renderPlots();
      if (job && ["cancelled", "failed", "lost"].includes(job.status)) loadPartial();
    },
  });
  renderPlots();
}

/** What a queued record's page promises (only what will be there). */
const QUEUED_NOTE = {
  experiments: "The live 3D view and the plots appear once the experiment runs.",
  pipelines: "The stages are listed with their times once it runs.",
  models: "The training curves appear once training runs.",
  datasets: "The plots appear once the dataset is generated.",
};

/** The pipeline stage (index) the last progress event named. */
let lastStage = null;
/** The latest progress messages of a pipeline, newest last: {at: Date, message}. */
const recent = [];
const RECENT_MAX = 30;

/** Messages of one kind ("rig_combined: t = 1.5 s of 12 s", "stage 1/2 n=3 epoch 2"): the same words with
 *  other numbers. */
const messageKind = (m) => m.replace(/[0-9.]+/g, "#");

function pushRecent(message) {
  if (recent.length && recent.at(-1).message === message) return;
  // A stage's running count updates its own line; a new kind of message (a new stage) gets a new line.
  const same = recent.slice(-3).findIndex((r) => messageKind(r.message) === messageKind(message));
  if (same >= 0) recent.splice(recent.length - Math.min(3, recent.length) + same, 1);
  recent.push({ at: new Date(), message });
  recent.splice(0, Math.max(0, recent.length - RECENT_MAX));
  renderRecent();
}

function renderRecent() {
  const box = document.getElementById("recent-log");
  if (!box) return;
  const pad = (x) => String(x).padStart(2, "0");
  const atEnd = box.scrollTop + box.clientHeight >= box.scrollHeight - 4;
  clear(box, recent.map((r) => el("li", {}, el("time", { datetime: r.at.toISOString() }, `${pad(r.at.getHours())}:${pad(r.at.getMinutes())}:${pad(r.at.getSeconds())}`), " ", r.message)));
  box.closest("section").hidden = !recent.length;
  if (atEnd) box.scrollTop = box.scrollHeight;
}

/** The highest progress (0–1) seen below 1: a run stopped early reports "done" (1.0) as it stops, which is not
 *  how far it got. */
let reached = 0;
/** How far a stopped run got (0–1), where its own results say (an experiment: recorded time / planned time). */
let stoppedAt = null;

function setBar(fraction, status) {
  const stopped = status && TERMINAL.has(status) && status !== "succeeded";
  let f = Math.min(Math.max(Number(fraction) || 0, 0), 1);
  if (status === "succeeded") f = 1; // done is all of it: the job record's stored progress may lag the stream
  else if (stopped && f >= 1) f = stoppedAt ?? reached;
  else if (!stopped) f = Math.max(f, reached); // never backwards while it runs (a stored value may lag)
  const pct = Math.round(f * 100);
  const bar = document.getElementById("progress");
  bar.setAttribute("aria-valuenow", String(pct));
  bar.dataset.status = status || bar.dataset.status;
  document.getElementById("progress-fill").style.width = `${pct}%`;
  const word = { cancelled: "Cancelled", failed: "Failed", lost: "Lost" }[status];
  document.getElementById("progress-text").textContent = stopped ? (pct > 0 ? `${word} at ${pct} %` : word) : `${pct} %`;
}

function finishedText(status) {
  const src = job?.started_at ? job : record;
  const took = src?.started_at ? ` in ${fmtDuration(elapsed(src))}` : "";
  if (status === "succeeded") return `Finished${took}.`;
  if (status === "cancelled") return "Cancelled.";
  if (status === "lost") return "Lost: the worker stopped reporting (see the error above).";
  return `Failed${took}.`;
}

async function loadLog(jid, logEl) {
  if (logEl.textContent) return;
  try {
    const text = await api(`${API}/jobs/${jid}/log`);
    logEl.textContent = typeof text === "string" ? text : JSON.stringify(text, null, 1);
  } catch {
    logEl.textContent = "(no log)";
  }
}

async function onCancel(ev) {
  const btn = ev.currentTarget;
  const jid = kind === "jobs" ? record.id : jobIdOf(record);
  if (jid == null) return;
  btn.disabled = true;
  btn.textContent = "Cancelling…";
  try {
    await cancelJob(jid);
  } catch (err) {
    showError(document.getElementById("rec-error"), err);
  } finally {
    setTimeout(() => {
      btn.disabled = false;
      btn.textContent = "Cancel";
    }, 3000);
  }
}

// ------------------------------------------------------------------------------------------- sections

const PREFERRED = [
  "mean_error", "median_error", "std_error", "itae", "rms_error", "p95_error", "max_error",
  "step_time_ms_median", "step_time_ms_p99", "deadline_misses",
];

function renderMetrics() {
  const box = document.getElementById("metrics");
  const metrics = record.metrics || (kind === "jobs" ? null : {});
  if (kind === "jobs") {
    const dl = el("dl", { class: "kv" });
    kv(dl, [
      ["Kind", record.kind],
      ["Status", badge(record.status)],
      ["Attempt", fmtNum(record.attempt)],
      ["Exit code", record.exit_code ?? "–"],
      ["Heartbeat", fmtTime(record.heartbeat_at)],
      ["Error", record.error || "–"],
    ]);
    clear(box, dl);
    return;
  }
  let entries = Object.entries(metrics || {}).filter(([, v]) => typeof v !== "object" || v === null);
  let note = null;
  if (!entries.length && partial?.metrics) {
    // A run stopped early records no metrics; its result.json has them for the steps it did.
    entries = Object.entries(partial.metrics).filter(([, v]) => typeof v !== "object" || v === null);
    const st = currentStatus();
    const at = partial.seconds != null ? `${st[0].toUpperCase()}${st.slice(1)} at ${fmtNum(partial.seconds, 3)} s${partial.planned ? ` of ${fmtNum(partial.planned, 3)} s` : ""}; metrics over the ${fmtNum(partial.seconds, 3)} s recorded before the run was ${st}.` : `Metrics over the steps recorded before the run was ${st}.`;
    note = el("p", { class: "muted small", id: "partial-note" }, at);
  }
  if (!entries.length) {
    clear(box, muted(noMetricsText()));
    return;
  }
  if (kind === "experiments") realtimeFlag(Object.fromEntries(entries));
  entries.sort(([a], [b]) => rank(a) - rank(b) || a.localeCompare(b));
  const dl = el("dl", { class: "kv" });
  kv(dl, entries.map(([k, v]) => [k, metricText(k, v)]));
  clear(box, note, dl);
}

/** Why a record has no metrics, in words: still running, or what a stopped run kept instead. */
function noMetricsText() {
  const st = currentStatus() || "";
  if (!TERMINAL.has(st)) return st === "queued" ? "None yet: the job is queued." : "None yet.";
  if (st === "succeeded") return "This record has no metrics.";
  if (kind === "pipelines") {
    const kids = record?.children || {};
    const n = (k) => (kids[k] || []).length;
    const kept = [["datasets", n("datasets")], ["models", n("models")], ["experiments", n("experiments")]].filter(([, c]) => c > 0);
    const stage = stagesData?.stages?.find((x) => ["cancelled", "failed"].includes(x.state));
    const when = stage ? ` during “${stage.label || stage.key}”` : "";
    return `No metrics: ${st}${when}, before the pipeline's results were written.${kept.length ? ` Kept: ${kept.map(([k, c]) => `${c} ${c === 1 ? k.slice(0, -1) : k}`).join(", ")} (under Stages).` : ""}`;
  }
  if (kind === "experiments") return `No metrics: ${st} before the first control step was recorded.`;
  if (kind === "models") return `No metrics: ${st} before training finished (a model's metrics are computed at the end).`;
  return `No metrics: ${st} before any were recorded.`;
}

/** {metrics, seconds, planned} of an experiment stopped early, from its result.json (null if none). */
let partial = null;

async function loadPartial() {
  if (kind !== "experiments" || partial || Object.keys(record?.metrics || {}).length) return;
  try {
    const list = artifactList(await api(`${url}/artifacts`));
    const a = list.find((x) => x.name === "result.json");
    if (!a) return;
    const raw = await api(a.url);
    const res = typeof raw === "string" ? JSON.parse(raw) : raw;
    if (!res?.metrics || !Object.keys(res.metrics).length) return;
    partial = { metrics: res.metrics, seconds: null, planned: Number(res.meta?.duration_s) || null };
  } catch {
    return;
  }
  try {
    const cols = columns(await api(`${url}/timeseries?format=json`));
    if (cols.t?.length) {
      const dt = Number(record.params?.nempc?.control_dt ?? record.params?.planner?.control_dt) || (cols.t.length > 1 ? cols.t[1] - cols.t[0] : 0);
      partial.seconds = cols.t.at(-1) - cols.t[0] + dt;
      if (partial.planned) stoppedAt = Math.min(partial.seconds / partial.planned, 0.999);
    }
  } catch {
    /* the metrics alone */
  }
  renderMetrics();
  const status = currentStatus();
  if (status && TERMINAL.has(status)) setBar(job?.progress ?? 1, status);
}

/** Steps of the run, when the time series is loaded (else estimated from the duration). */
let nSteps = null;

/** Deadline misses in plain words: the controller's step took longer than its control period. */
function realtimeFlag(metrics) {
  const box = document.getElementById("rt-flag");
  if (!box) return;
  const period = Number(record?.params?.nempc?.control_dt ?? record?.params?.planner?.control_dt);
  const misses = Number(metrics.deadline_misses);
  const median = Number(metrics.step_time_ms_median);
  // Real-time runs: plan age and latency in plain words (docs/realtime.md), also when no deadline was missed.
  const age = Number(metrics.plan_age_p99_ms);
  const lat = Number(metrics.latency_median_ms);
  const timing = Number.isFinite(age) || Number.isFinite(lat)
    ? ` Timing: ${Number.isFinite(lat) ? `latency ${fmtNum(lat, 3)} ms (median, the state's arrival to the command's send)` : ""}${Number.isFinite(lat) && Number.isFinite(age) ? ", " : ""}${Number.isFinite(age) ? `plan age ${fmtNum(age, 3)} ms (99th percentile)` : ""}.`
    : "";
  if (!(misses > 0) && timing && Number.isFinite(period)) {
    document.getElementById("rt-flag-text").textContent = `No control tick missed its deadline.${timing}`;
    box.hidden = false;
    return;
  }
  if (!(misses > 0) || !Number.isFinite(period)) {
    box.hidden = true;
    return;
  }
  const periodMs = period * 1000;
  const steps = nSteps || (Number(record?.params?.duration_s) > 0 ? Math.round(record.params.duration_s / period) : null);
  const of = steps ? ` of ${fmtNum(steps)}` : "";
  const share = steps ? ` (${Math.round((100 * misses) / steps)} %)` : "";
  const plant = record?.params?.plant;
  const hardware = (plant?.plant ?? plant?.kind ?? plant) === "hardware";
  const slow = Number.isFinite(median) && median > periodMs ? ` A step took ${fmtNum(median, 3)} ms (median) against a ${fmtNum(periodMs, 3)} ms control period, so planning ran about ${fmtNum(median / periodMs, 2)}× slower than real time.` : "";
  const effect = hardware
    ? " On the robot each late command arrived after its period: the plan acted on an older state than it was made for."
    : " In simulation the plant waited for each plan, so the results are those of an idealised controller that had the time; a robot would not. The run also took that much longer on the wall clock.";
  document.getElementById("rt-flag-text").textContent =
    `${fmtNum(misses)}${of} control steps${share} missed their deadline.${slow}${effect}${timing} A smaller population or horizon (the smoke or quick preset) or a faster device keeps up.`;
  box.hidden = false;
}

function rank(k) {
  const i = PREFERRED.indexOf(k);
  return i < 0 ? PREFERRED.length : i;
}

function metricText(k, v) {
  if (typeof v === "boolean" || typeof v === "string") return String(v);
  // Improvements are fractions (1 − new/old): shown as percentages.
  if (/(^|\.)improvement/.test(k) && Number.isFinite(Number(v))) return `${(Number(v) * 100).toFixed(1)} %`;
  return `${fmtNum(v)}${unit(k)}`;
}

/** The unit of a metric, from the naming conventions of core (metrics.py, the training metrics). */
export function unit(k) {
  const err = /(mae|error)/.test(k);
  if (k.startsWith("itae")) return " rad·s²";
  if (k.endsWith("_per_s")) return " /s";
  if (err && k.includes("pressure")) return " kPa";
  if (err && k.includes("velocity")) return " rad/s";
  if (err) return " rad";
  if (k.includes("_ms")) return " ms";
  if (/(_s|seconds)$/.test(k)) return " s";
  return "";
}

function renderParams() {
  const box = document.getElementById("params");
  const params = record.params || {};
  if (!Object.keys(params).length) {
    clear(box, muted("–"));
    return;
  }
  const flat = [];
  const walk = (obj, prefix) => {
    for (const [k, v] of Object.entries(obj)) {
      const key = prefix ? `${prefix}.${k}` : k;
      if (v && typeof v === "object" && !Array.isArray(v) && Object.keys(v).length) walk(v, key);
      else flat.push([key, Array.isArray(v) || (v && typeof v === "object") ? JSON.stringify(v) : v === null ? "–" : String(v)]);
    }
  };
  walk(params, "");
  const dl = el("dl", { class: flat.length > 8 ? "kv wide" : "kv" });
  kv(dl, flat);
  clear(box, dl);
}

function renderMeta() {
  const dl = document.getElementById("meta");
  if (kind === "jobs") {
    kv(dl, [
      ["Created", fmtTime(record.created_at)],
      ["Started", fmtTime(record.started_at)],
      ["Finished", fmtTime(record.finished_at)],
      ["PID", record.pid ?? "–"],
    ]);
    const dls = document.getElementById("downloads");
    clear(dls, el("div", { class: "downloads" }, el("a", { class: "button small", href: `${API}/jobs/${record.id}/log` }, "Log (text)")));
    return;
  }
  kv(dl, [
    ["ID", String(record.id)],
    ["Created", fmtTime(record.created_at)],
    ["Started", fmtTime(record.started_at)],
    ["Finished", fmtTime(record.finished_at)],
    ["Seed", record.seed ?? "–"],
    ["Version", [record.software_version, record.code_revision].filter(Boolean).join(" · ") || "–"],
    ["Origin", record.origin || "–"],
    kind === "models" ? ["Kind", modelKind(record.kind || record.params?.kind) || "–"] : ["Kind", undefined],
    record.pipeline_id != null ? ["Pipeline", recordLink("pipelines", record.pipeline_id)] : ["Pipeline", undefined],
    record.dataset_id != null ? ["Dataset", recordLink("datasets", record.dataset_id)] : ["Dataset", undefined],
    record.model_id != null ? ["Model", recordLink("models", record.model_id)] : ["Model", undefined],
    record.base_model_id != null ? ["Base model", recordLink("models", record.base_model_id)] : ["Base model", undefined],
  ]);
  renderDownloads();
}

async function renderDownloads() {
  const box = document.getElementById("downloads");
  const links = [];
  try {
    const list = artifactList(await api(`${url}/artifacts`));
    if (kind === "experiments" && list.some((a) => a.name === "timeseries.parquet")) {
      for (const f of ["csv", "parquet", "json"]) links.push([`${url}/timeseries?format=${f}`, `Time series (${f.toUpperCase()})`]);
    }
    for (const a of list) links.push([a.url, a.name]);
  } catch {
    /* no artifact listing for this record */
  }
  const MAX = 60;
  const shown = links.slice(0, MAX).map(([h, t]) => {
    const a = el("a", { class: "button small", href: h, download: "" }, t);
    const how = previewKind(t, h);
    if (!how) return a;
    const name = t.replace(/^Time series \((\w+)\)$/, "time series ($1)");
    const preview = el("button", { class: "button small preview", type: "button", "data-preview": h, "aria-label": `Preview ${name}`, title: `Preview ${name} at full size` }, "Preview");
    preview.addEventListener("click", () => (how === "image" ? viewImage(h, t) : viewSeries(h, t, how)));
    return el("span", { class: "download-item" }, a, preview);
  });
  if (links.length > MAX) shown.push(el("span", { class: "muted small" }, `and ${links.length - MAX} more (GET ${url}/artifacts)`));
  const group = el("div", { class: "downloads", role: "group", "aria-label": "Downloads" }, shown);
  // Many files (a pipeline's): folded away, so the page stays readable.
  clear(box, !links.length ? null : links.length > 8 ? el("details", { class: "files" }, el("summary", {}, `Files (${links.length})`), group) : group);
}

/** How an artifact can be previewed: "image", "csv" or "parquet" (a time series), else null. */
function previewKind(name, href) {
  if (/\.(png|svg|jpe?g)$/i.test(name)) return "image";
  if (/\.csv$/i.test(name) || /format=csv$/.test(href)) return "csv";
  if (/\.parquet$/i.test(name) || /format=parquet$/.test(href)) return "parquet";
  return null;
}

/** Columns of a CSV text (a header row, then numbers; non-numbers become null). */
export function csvColumns(text) {
  const lines = text.split(/\r?\n/).filter((l) => l.trim());
  if (!lines.length) return {};
  const head = lines[0].split(",").map((h) => h.trim().replace(/^"|"$/g, ""));
  const cols = Object.fromEntries(head.map((h) => [h, []]));
  for (const line of lines.slice(1)) {
    const cells = line.split(",");
    head.forEach((h, i) => {
      const v = Number(cells[i]);
      cols[h].push(cells[i] === undefined || cells[i].trim() === "" || !Number.isFinite(v) ? null : v);
    });
  }
  return cols;
}

/** A time series (CSV or Parquet artifact) in the overlay: its numeric columns against t (or the row), the
 *  columns chosen with check boxes (the first four at first). */
export async function viewSeries(href, title, how) {
  openViewer(title, async (body) => {
    body.append(muted(`Loading ${title}…`));
    let cols;
    let note = "";
    try {
      if (how === "parquet") {
        const { parquetColumns } = await import("./parquet.js");
        const info = await parquetColumns(href);
        cols = info.cols;
        if (info.stride > 1) note = `Every ${info.stride}th of ${info.rows} rows shown.`;
      } else {
        const resp = await fetch(href, { credentials: "same-origin" });
        if (!resp.ok) throw new Error(`HTTP ${resp.status}`);
        cols = csvColumns(await resp.text());
      }
    } catch (err) {
      clear(body, muted(`Cannot read ${title}: ${err.message}`));
      return;
    }
    const names = Object.keys(cols).filter((k) => cols[k].some((v) => v !== null && Number.isFinite(Number(v))));
    const xName = names.includes("t") ? "t" : null;
    const ys = names.filter((n) => n !== xName);
    if (!ys.length) {
      clear(body, muted(`${title} has no numeric columns to plot.`));
      return;
    }
    const n = cols[ys[0]].length;
    const x = xName ? cols[xName].map(Number) : Array.from({ length: n }, (_, i) => i);
    const chosen = new Set(ys.slice(0, 4));
    const plot = el("div", { class: "plots viewer-plot", id: "viewer-plot" });
    const picks = el("fieldset", { class: "column-picks" }, el("legend", {}, "Columns"),
      ys.map((c) => {
        const box = el("input", { type: "checkbox", value: c, checked: chosen.has(c) });
        box.addEventListener("change", () => {
          if (box.checked) chosen.add(c);
          else chosen.delete(c);
          draw();
        });
        return el("label", { class: "column-pick" }, box, ` ${c}`);
      }));
    const draw = () => {
      clear(plot);
      const series = ys.filter((c) => chosen.has(c)).map((c) => ({ label: c, data: cols[c].map((v) => (v === null ? null : Number(v))) }));
      if (!series.length) {
        plot.append(muted("Choose a column."));
        return;
      }
      lineChart(plot, { title, xlabel: xName ? "t (s)" : "row", ylabel: "", x, series, height: Math.max(320, Math.round(window.innerHeight * 0.55)) });
    };
    clear(body, plot, picks, note ? muted(note) : null, el("p", { class: "muted small" }, `${fmtNum(n)} rows, ${ys.length} columns.`));
    draw();
  });
}

function setupNotes() {
  const form = document.getElementById("notes-form");
  if (!form) return;
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const saved = document.getElementById("notes-saved");
    const tags = form.elements.tags.value.split(",").map((t) => t.trim()).filter(Boolean);
    for (const name of ["tags", "notes"]) {
      const e = document.getElementById(`${name}-error`);
      e.hidden = true;
      form.elements[name].removeAttribute("aria-invalid");
    }
    try {
      record = await api(url, { method: "PATCH", body: { tags, notes: form.elements.notes.value } });
      saved.textContent = "Saved.";
      renderRecord();
    } catch (err) {
      saved.textContent = "";
      const fields = err instanceof ApiError ? err.fields : [];
      let shown = false;
      for (const f of fields) {
        const top = f.path.split(".")[0];
        const e = document.getElementById(`${top}-error`);
        if (e) {
          e.textContent = f.msg;
          e.hidden = false;
          form.elements[top]?.setAttribute("aria-invalid", "true");
          shown = true;
        }
      }
      if (!shown) saved.textContent = `Not saved: ${err.message}`;
    }
  });
}

// ---------------------------------------------------------------------------------------------- plots

let plotted = false;

async function renderPlots() {
  if (kind === "models") return modelPlots();
  if (kind === "pipelines") return pipelineStages();
  if (plotted) return;
  if (kind === "experiments") {
    if (await experimentPlots()) plotted = true;
  } else if (kind === "datasets") {
    if (await datasetPlots()) plotted = true;
  }
}

async function hasArtifact(name) {
  try {
    return artifactList(await api(`${url}/artifacts`)).some((a) => a.name === name);
  } catch {
    return false;
  }
}

async function experimentPlots() {
  const box = document.getElementById("plots");
  const terminal = TERMINAL.has(currentStatus() || "");
  const noData = (text) => {
    clear(box, muted(text));
    for (const sel of ["err-hist", "step-hist"]) document.getElementById(sel).closest(".grid-2").hidden = true;
  };
  if (!(await hasArtifact("timeseries.parquet"))) {
    if (terminal) noData(currentStatus() === "succeeded" ? "This experiment recorded no time series." : `No time series: the experiment ${currentStatus()} before recording one.`);
    else {
      const queued = currentStatus() === "queued";
      clear(box, muted(queued ? "Queued: the experiment waits for a free worker. The live 3D view and the plots appear once it runs." : "The plots appear when the run has finished; the live view above shows it meanwhile."));
      box.dataset.state = queued ? "queued" : "running";
      document.getElementById("err-hist").closest(".grid-2").hidden = true;
    }
    return false;
  }
  let cols;
  try {
    cols = columns(await api(`${url}/timeseries?format=json`));
  } catch (err) {
    noData(`No time series: ${err.message}`);
    return false;
  }
  if (!cols.t || !cols.t.length) return false;
  nSteps = cols.t.length;
  if (record) renderMetrics();
  document.getElementById("err-hist").closest(".grid-2").hidden = false;
  drawExperiment(box, cols);
  const errs = ["u", "v"].map((a) => cols[`ref_${a}`].map((r, i) => r - cols[a][i]));
  const hist = clear(document.getElementById("err-hist"));
  histChart(hist, {
    title: "Tracking error θ_ref − θ and φ_ref − φ",
    xlabel: "error (rad)",
    series: [
      { label: "θ", values: errs[0] },
      { label: "φ", values: errs[1] },
    ],
    symmetric: true,
  });
  const steps = clear(document.getElementById("step-hist"));
  if (cols.step_time_ms) {
    histChart(steps, { title: "Wall time of one controller step", xlabel: "ms", series: [{ label: "step time", values: cols.step_time_ms, color: "#009E73" }] });
  } else steps.append(muted("No step times recorded."));
  return true;
}

/** θ/φ against the reference, and pressures with their commands, from an experiment's columns. */
export function drawExperiment(box, cols, label = "") {
  clear(box);
  const t = cols.t;
  const sfx = label ? ` (${label})` : "";
  lineChart(box, {
    title: `θ against the reference${sfx}`,
    xlabel: "t (s)",
    ylabel: "θ (rad)",
    x: t,
    series: [
      { label: "θ reference", data: cols.ref_u, color: "#000000", dash: [6, 4] },
      { label: "θ", data: cols.u, color: "#0072B2" },
    ],
  });
  lineChart(box, {
    title: `φ against the reference${sfx}`,
    xlabel: "t (s)",
    ylabel: "φ (rad)",
    x: t,
    series: [
      { label: "φ reference", data: cols.ref_v, color: "#000000", dash: [6, 4] },
      { label: "φ", data: cols.v, color: "#D55E00" },
    ],
  });
  const pressures = [1, 2, 3, 4].filter((i) => cols[`p${i}_meas`]);
  if (pressures.length) {
    lineChart(box, {
      title: `Pressures and commands${sfx}`,
      xlabel: "t (s)",
      ylabel: "kPa",
      x: t,
      series: pressures.flatMap((i, k) => [
        { label: `p${i}`, data: cols[`p${i}_meas`] },
        ...(cols[`p_ref${i}`] ? [{ label: `p_ref${i}`, data: cols[`p_ref${i}`], dash: [4, 3], width: 1, color: ["#0072B2", "#D55E00", "#009E73", "#CC79A7"][k] }] : []),
      ]).map((s, k) => ({ color: ["#0072B2", "#D55E00", "#009E73", "#CC79A7"][Math.floor(k / 2) % 4], ...s })),
    });
  }
}

async function datasetPlots() {
  const box = document.getElementById("plots");
  const pick = document.getElementById("run-pick");
  let runs = [];
  try {
    runs = artifactList(await api(`${url}/artifacts`)).filter((a) => /(^|\/)run[^/]*\.parquet$/.test(a.name));
  } catch {
    /* none */
  }
  if (!runs.length) {
    if (TERMINAL.has(currentStatus() || "")) clear(box, muted("This dataset has no run files to show."));
    return false;
  }
  clear(pick, runs.map((a, i) => el("option", { value: String(i) }, a.name.replace(/^.*\//, "").replace(/\.parquet$/, ""))));
  pick.onchange = () => drawDatasetRun(box, runs[Number(pick.value)]);
  return drawDatasetRun(box, runs[0]);
}

/** [{name, url, size}] of an artifact listing. */
function artifactList(resp) {
  const list = Array.isArray(resp) ? resp : items(resp).length ? items(resp) : resp?.artifacts || [];
  return list.map((a) => (typeof a === "string" ? { name: a, url: `${url}/artifacts/${a}` } : { url: `${url}/artifacts/${a.name}`, ...a }));
}

async function drawDatasetRun(box, artifact) {
  clear(box, muted(`Loading ${artifact.name}…`));
  let cols;
  let info;
  try {
    const { parquetColumns } = await import("./parquet.js");
    info = await parquetColumns(artifact.url);
    cols = info.cols;
  } catch (err) {
    clear(box, muted(`Cannot read ${artifact.name}: ${err.message}`));
    return false;
  }
  if (!cols.t || !cols.t.length) return false;
  clear(box);
  const t = cols.t;
  const pick = (names) => names.filter((n) => cols[n]);
  const cmd = pick(["p_ref1", "p_ref2", "p_ref3", "p_ref4"]);
  const p = pick(["p1", "p2", "p3", "p4"]);
  if (cmd.length) lineChart(box, { title: "Commanded pressures", xlabel: "t (s)", ylabel: "kPa", x: t, series: cmd.map((n) => ({ label: n, data: cols[n] })) });
  if (p.length) lineChart(box, { title: "Measured pressures", xlabel: "t (s)", ylabel: "kPa", x: t, series: p.map((n) => ({ label: n, data: cols[n] })) });
  const q = pick(["u", "v", "true_u", "true_v"]);
  const qLabel = { u: "θ (u)", v: "φ (v)", true_u: "θ true", true_v: "φ true" };
  if (q.length) lineChart(box, { title: "Joint angles", xlabel: "t (s)", ylabel: "rad", x: t, series: q.map((n, i) => ({ label: qLabel[n], data: cols[n], color: ["#0072B2", "#D55E00"][i % 2], dash: n.startsWith("true") ? [5, 3] : undefined })) });
  const dq = pick(["du", "dv"]);
  if (dq.length) lineChart(box, { title: "Joint velocities", xlabel: "t (s)", ylabel: "rad/s", x: t, series: dq.map((n) => ({ label: n === "du" ? "θ̇" : "φ̇", data: cols[n] })) });
  if (info.stride > 1) box.append(el("p", { class: "muted small" }, `Every ${info.stride}th of ${info.rows} samples shown.`));
  return true;
}

/** The loss curves' series and their labels: the same live (from the job's progress) and finished (from the
 *  recorded series). */
const LOSSES = [
  ["loss", "training loss"],
  ["val_loss", "validation loss"],
];
const LOSS_TITLE = "Loss per epoch";

/** The curriculum's stage changes as markers: [{x, label}] at the first epoch of every stage after the first
 *  (x = epoch − 0.5, between the last epoch of one stage and the first of the next). `byEpoch`: Map(epoch →
 *  {stage, horizon}). */
export function stageMarkers(byEpoch) {
  const out = [];
  let prev = null;
  for (const epoch of [...byEpoch.keys()].sort((a, b) => a - b)) {
    const st = byEpoch.get(epoch);
    if (st.stage === undefined || st.stage === null) continue;
    if (prev !== null && st.stage !== prev) out.push({ x: epoch - 0.5, label: stageLabel(st) });
    prev = st.stage;
  }
  return out;
}

function stageLabel(st) {
  return `stage ${fmtNum(st.stage)}${st.horizon ? ` · rollout ${fmtNum(st.horizon)} steps` : ""}`;
}

const CURVE_NOTE = "Dashed lines: a new stage of the rollout curriculum (a longer rollout), where the loss may rise without diverging.";

async function modelPlots() {
  const curves = document.getElementById("curves");
  let series = {};
  try {
    series = metricSeries(await api(`${url}/metrics`));
  } catch {
    /* none yet */
  }
  const names = LOSSES.map(([n]) => n).filter((n) => series[n]?.length);
  if (names.length) {
    clear(curves);
    const xs = [...new Set(names.flatMap((n) => series[n].map((p) => p[0])))].sort((a, b) => a - b);
    const byEpoch = new Map();
    const stage = new Map(series.stage || []);
    const horizon = new Map(series.horizon || []);
    for (const e of xs) if (stage.has(e)) byEpoch.set(e, { stage: stage.get(e), horizon: horizon.get(e) });
    const markers = stageMarkers(byEpoch);
    lineChart(curves, {
      title: LOSS_TITLE,
      xlabel: "epoch",
      ylabel: "loss",
      log: true,
      x: xs,
      series: LOSSES.filter(([n]) => names.includes(n)).map(([n, label]) => ({ label, data: alignTo(xs, series[n]) })),
      markers,
    });
    curves.dataset.state = "finished";
    if (markers.length) curves.append(el("p", { class: "muted small" }, CURVE_NOTE));
  } else if (!TERMINAL.has(currentStatus() || "")) {
    // While training the series are not recorded yet (they are written at the end). The job's progress events
    // carry {epoch, loss} (a batch's loss; after validation the epoch's mean), val_loss after validation, and
    // stage and horizon in their message ("stage 2/2 n=6 epoch 1") and after validation in their metrics; the
    // service forwards at most a few per second, so each epoch keeps its latest value of each.
    const live = { loss: new Map(), val_loss: new Map() };
    const byEpoch = new Map();
    let chart = null;
    liveCurves = (m, message = "") => {
      if (m.epoch === undefined) return;
      const st = /^stage (\d+)\/\d+ n=(\d+) epoch/.exec(message || "");
      if (m.stage !== undefined) byEpoch.set(m.epoch, { stage: m.stage, horizon: m.horizon });
      else if (st && !byEpoch.has(m.epoch)) byEpoch.set(m.epoch, { stage: Number(st[1]), horizon: Number(st[2]) });
      if (m.loss === undefined && m.val_loss === undefined) return;
      for (const n of ["loss", "val_loss"]) if (m[n] !== undefined) live[n].set(m.epoch, m[n]);
      const x = [...new Set([...live.loss.keys(), ...live.val_loss.keys()])].sort((a, b) => a - b);
      const ys = LOSSES.map(([n]) => x.map((e) => live[n].get(e) ?? null));
      const markers = stageMarkers(byEpoch);
      if (!chart) {
        clear(curves);
        chart = lineChart(curves, {
          title: LOSS_TITLE,
          xlabel: "epoch",
          ylabel: "loss",
          log: true,
          x,
          series: LOSSES.map(([, label], i) => ({ label, data: ys[i] })),
          markers,
        });
        curves.dataset.state = "live";
        curves.append(el("p", { class: "muted small" }, `Live, from the job's progress (the recorded curves replace it when training ends). ${CURVE_NOTE}`));
      } else chart.update(x, ys, markers);
    };
    for (const [m, message] of metricsLog) liveCurves(m, message);
  }
  const figs = document.getElementById("figures");
  if (TERMINAL.has(currentStatus() || "")) {
    clear(figs, muted(record?.pipeline_id != null ? "This model was made by a pipeline: its page shows the figures of its models and runs." : "This model's job wrote no evaluation figures."));
  }
  try {
    const list = artifactList(await api(`${url}/artifacts`));
    const images = list.filter((a) => /\.(png|svg|jpe?g)$/i.test(a.name));
    if (images.length) clear(figs, figureList(images, "Evaluation figure"));
  } catch {
    /* no artifacts yet */
  }
}

/** Figures at the card's full width in natural order (Figure 8 before 13), each enlarged on a click. */
function figureList(images, what) {
  return [...images]
    .sort((a, b) => naturalCompare(a.name, b.name))
    .map((a) => {
      const caption = a.name.replace(/^(figures|evaluation)\//, "");
      const img = el("img", { src: a.url, alt: `${what} ${caption}`, loading: "lazy", title: "Click to enlarge" });
      const open = () => viewImage(a.url, caption);
      const btn = el("button", { class: "figure-open", type: "button", "aria-label": `Enlarge ${caption}`, onclick: open }, img);
      return el("figure", { "data-name": a.name }, btn, el("figcaption", {}, caption));
    });
}

/** {name: [[step, value], ...]} from a metrics response ({series: {name: [...]}} or [{name, step, value}]). */
export function metricSeries(resp) {
  const out = {};
  const src = resp?.series ?? resp?.points ?? resp;
  if (Array.isArray(src)) {
    for (const p of src) {
      if (!p || p.name === undefined) continue;
      if (Array.isArray(p.step) && Array.isArray(p.value)) out[p.name] = p.step.map((x, i) => [Number(x), Number(p.value[i])]);
      else (out[p.name] ||= []).push([Number(p.step), Number(p.value)]);
    }
  } else if (src && typeof src === "object") {
    for (const [name, pts] of Object.entries(src)) {
      if (!Array.isArray(pts)) continue;
      out[name] = pts.map((p) => (Array.isArray(p) ? [Number(p[0]), Number(p[1])] : [Number(p.step ?? p.x), Number(p.value ?? p.y)]));
    }
  }
  for (const k of Object.keys(out)) out[k].sort((a, b) => a[0] - b[0]);
  return out;
}

function alignTo(xs, pts) {
  const m = new Map(pts.map(([s, v]) => [s, v]));
  return xs.map((x) => (m.has(x) ? m.get(x) : null));
}

// ------------------------------------------------------------------------------------------- pipelines

/** The pipeline's stages.json (app/jobs/kinds/stages.py): {state, stages: [{key, label, state, started_at,
 *  finished_at, fraction, message, wall_s, lo, hi}], recent}; null until it is readable. */
let stagesData = null;
let stagesBusy = false;

async function loadStages() {
  if (kind !== "pipelines" || stagesBusy) return;
  const status = currentStatus();
  if (status === "queued" || !status) return;
  stagesBusy = true;
  try {
    const resp = await fetch(`${url}/artifacts/stages.json`, { credentials: "same-origin", cache: "no-store" });
    if (resp.ok) {
      stagesData = await resp.json();
      renderStages();
    }
  } catch {
    /* keep the last one */
  } finally {
    stagesBusy = false;
  }
}

function clock(iso) {
  if (!iso) return "–";
  const full = fmtTime(iso);
  return el("time", { datetime: iso, title: full }, full.slice(11));
}

const STAGE_STATES = { queued: "queued", running: "running", done: "done", failed: "failed", cancelled: "cancelled", skipped: "skipped" };

function renderStages() {
  const box = document.getElementById("stages");
  if (!box || !stagesData?.stages?.length) return;
  const rows = stagesData.stages.map((st) => {
    const state = STAGE_STATES[st.state] || st.state;
    const took = st.wall_s != null ? fmtDuration(st.wall_s) : st.state === "running" && st.started_at ? fmtDuration(elapsed({ started_at: st.started_at })) : "–";
    const pct = st.state === "running" && st.hi > st.lo ? `${Math.round((st.fraction || 0) * 100)} %` : "";
    const msg = st.state === "running" ? [pct, st.message].filter(Boolean).join(" · ") : "";
    return el(
      "tr",
      { "data-stage": st.key, "data-state": state, class: state === "running" ? "current" : null },
      el("td", {}, st.label || st.key),
      el("td", {}, el("span", { class: "badge", dataset: { status: state === "done" ? "succeeded" : state } }, state)),
      el("td", { class: "time" }, clock(st.started_at)),
      el("td", { class: "time" }, clock(st.finished_at)),
      el("td", { class: "num" }, took),
      el("td", { class: "msg" }, msg),
    );
  });
  const done = stagesData.stages.filter((x) => x.state === "done").length;
  const head = el("p", { class: "muted small", id: "stages-summary" }, `${done} of ${stagesData.stages.length} stages done${stagesData.state && stagesData.state !== "running" ? ` · pipeline ${stagesData.state}` : ""}.`);
  clear(box, head, el("div", { class: "table-wrap" }, el("table", { id: "stages-table" }, el("thead", {}, el("tr", {}, ["Stage", "State", "Started", "Finished", "Took", "Progress"].map((h) => el("th", { scope: "col" }, h)))), el("tbody", {}, rows))));
  const stopped = stagesData.stages.find((x) => x.state === "cancelled" || x.state === "failed");
  if (stopped) {
    stoppedAt = Math.min(stopped.lo + (stopped.hi - stopped.lo) * (stopped.fraction || 0), 0.999);
    const st = currentStatus();
    if (st && TERMINAL.has(st)) setBar(job?.progress ?? 1, st);
  }
  if (TERMINAL.has(currentStatus() || "") && record) renderMetrics();
  if (!recent.length && stagesData.recent?.length) {
    for (const r of stagesData.recent) recent.push({ at: new Date(r.at), message: r.message });
    renderRecent();
  }
}

async function pipelineStages() {
  await loadStages();
  const box = document.getElementById("children");
  const kids = await pipelineChildren();
  const rows = [];
  for (const [k, list] of Object.entries(kids)) {
    for (const r of list) {
      rows.push(
        el(
          "tr",
          { "data-record": `${k}:${r.id}` },
          el("td", {}, k.slice(0, -1)),
          el("td", {}, el("a", { href: `/${k}/${r.id}` }, displayName(r, k))),
          el("td", {}, badge(r.status)),
          el("td", {}, fmtTime(r.finished_at || r.started_at || r.created_at)),
        ),
      );
    }
  }
  const terminal = TERMINAL.has(currentStatus() || "");
  if (rows.length) {
    const wrap = el("div", { class: "table-wrap" });
    wrap.append(el("table", {}, el("thead", {}, el("tr", {}, ["Kind", "Record", "Status", "Finished"].map((h) => el("th", { scope: "col" }, h)))), el("tbody", {}, rows)));
    clear(box, el("h3", {}, "Records made so far"), wrap);
  } else {
    clear(box, muted(terminal ? "This pipeline made no records." : "Its datasets and models are listed here as soon as their stage has finished."));
  }
  if (!stagesData) {
    const st = currentStatus();
    clear(document.getElementById("stages"), muted(st === "queued" ? "Queued: the stages are listed with their times once the pipeline runs." : terminal ? "This pipeline kept no list of its stages (it ran before stages were recorded)." : "Starting: the stages are listed in a moment."));
  }
  const exps = (kids.experiments || []).filter((e) => e.status === "succeeded");
  const open = document.getElementById("open-compare");
  const results = document.getElementById("results");
  if (exps.length) {
    open.href = `/compare?experiments=${exps.map((e) => e.id).join(",")}&pipeline=${id}`;
    open.hidden = false;
  }
  if (terminal) {
    const { pipelineResults, pipelineRows, renderTable2 } = await import("./compare.js");
    let loaded = null;
    try {
      loaded = await pipelineResults(id);
    } catch {
      /* no results.json: a failed or cancelled run */
    }
    try {
      if (exps.length) {
        // The pipeline's experiments are records: Table 2 from the API's /compare, the paper's rows beside it.
        const cmp = await api(`${API}/compare?experiments=${exps.map((e) => e.id).join(",")}`);
        const { referencesOf } = await import("./compare.js");
        clear(results, renderTable2(cmp, { results: loaded?.results, paperRows: true, references: referencesOf(exps) }));
      } else if (loaded) {
        clear(results, renderTable2({ rows: pipelineRows(loaded.results) }, { results: loaded.results, pipeline: id }));
        open.href = `/compare?pipeline=${id}`;
        open.hidden = false;
      } else {
        clear(results, muted(currentStatus() === "succeeded" ? "This pipeline wrote no results." : `No results: the pipeline ${currentStatus()} before writing them.`));
      }
    } catch (err) {
      clear(results, muted(`No comparison: ${err.message}`));
    }
    const figs = (loaded?.artifacts || []).filter((a) => /\.(png|svg)$/i.test(a.name));
    if (figs.length) {
      document.getElementById("pipeline-figures").hidden = false;
      clear(document.getElementById("figures"), figureList(figs, "Figure"));
    }
  }
  if (!terminal) setTimeout(pipelineStages, 3000);
}

/** {datasets: [record], models: [...], experiments: [...]} from the pipeline's children (ids or records). */
async function pipelineChildren() {
  try {
    record = await api(url);
  } catch {
    /* keep the last one */
  }
  const children = record.children || {};
  const out = {};
  await Promise.all(
    ["datasets", "models", "experiments"].map(async (k) => {
      const list = children[k] || [];
      out[k] = (
        await Promise.all(list.map((c) => (typeof c === "object" ? c : api(`${API}/${k}/${c}`).catch(() => ({ id: c, status: "unknown" })))))
      ).sort((a, b) => a.id - b.id);
    }),
  );
  return out;
}
