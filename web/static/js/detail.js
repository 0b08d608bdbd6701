// A record's page: status, its job's progress and log streamed over SSE, cancel, metrics, parameters,
// tags and notes, downloads, and the plots of its kind.
import { API, api, ApiError, items, jobIdOf, TERMINAL } from "./api.js";
import { cancelJob, watchJob } from "./job.js";
import { columns, histChart, lineChart } from "./plots.js";
import { badge, clear, el, elapsed, etaOf, fmtDuration, fmtNum, fmtTime, kv, muted, recordName, setBadge, showError } from "./ui.js";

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
  const jid = kind === "jobs" ? record.id : jobIdOf(record);
  if (jid != null && !watcher) startWatching(jid);
  else if (jid == null) renderPlots();
}

function renderRecord() {
  const label = document.body.querySelector(".crumbs a")?.textContent?.replace(/s$/, "") || "";
  const name = kind === "jobs" ? `Job ${record.id} (${record.kind})` : recordName(record, label);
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
  link.textContent = `#${jid}`;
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
      const left = etaOf(job, p.fraction);
      const eta = left != null && status === "running" ? ` · about ${fmtDuration(left)} left` : "";
      const waiting = status === "queued" ? "Queued: waiting for a free worker…" : "Started: waiting for the first progress report…";
      document.getElementById("progress-msg").textContent = TERMINAL.has(status) ? finishedText(status) : (p.message || waiting) + eta;
      if (p.metrics && Object.keys(p.metrics).length) {
        metricsLog.push(p.metrics);
        if (liveCurves) liveCurves(p.metrics);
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

/** The highest progress (0–1) seen below 1: a run stopped early reports "done" (1.0) as it stops, which is not
 *  how far it got. */
let reached = 0;
/** How far a stopped run got (0–1), where its own results say (an experiment: recorded time / planned time). */
let stoppedAt = null;

function setBar(fraction, status) {
  const stopped = status && TERMINAL.has(status) && status !== "succeeded";
  let f = Math.min(Math.max(Number(fraction) || 0, 0), 1);
  if (stopped && f >= 1) f = stoppedAt ?? reached;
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
      btn.textContent = "Cancel job";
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
    note = el("p", { class: "muted small", id: "partial-note" }, `Over the ${fmtNum(partial.seconds, 3)} s recorded before the run was ${currentStatus()}${partial.planned ? ` (of ${fmtNum(partial.planned, 3)} s planned)` : ""}.`);
  }
  if (!entries.length) {
    clear(box, muted(TERMINAL.has(currentStatus() || "") ? "None." : "None yet."));
    return;
  }
  if (kind === "experiments") realtimeFlag(Object.fromEntries(entries));
  entries.sort(([a], [b]) => rank(a) - rank(b) || a.localeCompare(b));
  const dl = el("dl", { class: "kv" });
  kv(dl, entries.map(([k, v]) => [k, metricText(k, v)]));
  clear(box, note, dl);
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
  const link = (href, text) => el("a", { href }, text);
  kv(dl, [
    ["ID", String(record.id)],
    ["Created", fmtTime(record.created_at)],
    ["Started", fmtTime(record.started_at)],
    ["Finished", fmtTime(record.finished_at)],
    ["Seed", record.seed ?? "–"],
    ["Version", [record.software_version, record.code_revision].filter(Boolean).join(" · ") || "–"],
    ["Origin", record.origin || "–"],
    record.pipeline_id != null ? ["Pipeline", link(`/pipelines/${record.pipeline_id}`, `#${record.pipeline_id}`)] : ["Pipeline", undefined],
    record.dataset_id != null ? ["Dataset", link(`/datasets/${record.dataset_id}`, `#${record.dataset_id}`)] : ["Dataset", undefined],
    record.model_id != null ? ["Model", link(`/models/${record.model_id}`, `#${record.model_id}`)] : ["Model", undefined],
    record.base_model_id != null ? ["Base model", link(`/models/${record.base_model_id}`, `#${record.base_model_id}`)] : ["Base model", undefined],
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
  const shown = links.slice(0, MAX).map(([h, t]) => el("a", { class: "button small", href: h, download: "" }, t));
  if (links.length > MAX) shown.push(el("span", { class: "muted small" }, `and ${links.length - MAX} more (GET ${url}/artifacts)`));
  const group = el("div", { class: "downloads", role: "group", "aria-label": "Downloads" }, shown);
  // Many files (a pipeline's): folded away, so the page stays readable.
  clear(box, !links.length ? null : links.length > 8 ? el("details", { class: "files" }, el("summary", {}, `Files (${links.length})`), group) : group);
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
      clear(box, muted("The plots appear when the run has finished; the live view above shows it meanwhile."));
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

async function modelPlots() {
  const curves = document.getElementById("curves");
  let series = {};
  try {
    series = metricSeries(await api(`${url}/metrics`));
  } catch {
    /* none yet */
  }
  const names = Object.keys(series).filter((n) => /loss|mae|error/i.test(n));
  if (names.length) {
    clear(curves);
    const xs = [...new Set(names.flatMap((n) => series[n].map((p) => p[0])))].sort((a, b) => a - b);
    lineChart(curves, {
      title: "Loss per epoch",
      xlabel: "epoch",
      ylabel: "loss",
      log: true,
      x: xs,
      series: names.map((n) => ({ label: n, data: alignTo(xs, series[n]) })),
    });
  } else if (!TERMINAL.has(currentStatus() || "")) {
    // While training the series are not recorded yet (they are written at the end). The job's progress events
    // carry {epoch, loss} (a batch's loss) and, after validation, val_loss; the service forwards at most a few
    // per second, so each epoch keeps its latest value of each (the stream replays them from the start).
    const live = { loss: new Map(), val_loss: new Map() };
    let chart = null;
    liveCurves = (m) => {
      if (m.epoch === undefined || (m.loss === undefined && m.val_loss === undefined)) return;
      for (const n of ["loss", "val_loss"]) if (m[n] !== undefined) live[n].set(m.epoch, m[n]);
      const x = [...new Set([...live.loss.keys(), ...live.val_loss.keys()])].sort((a, b) => a - b);
      const ys = ["loss", "val_loss"].map((n) => x.map((e) => live[n].get(e) ?? null));
      if (!chart) {
        clear(curves);
        chart = lineChart(curves, {
          title: "Loss per epoch (live, from the job's progress)",
          xlabel: "epoch",
          ylabel: "loss",
          log: true,
          x,
          series: [
            { label: "training loss (latest batch)", data: ys[0] },
            { label: "validation loss", data: ys[1] },
          ],
        });
      } else chart.update(x, ys);
    };
    for (const m of metricsLog) liveCurves(m);
  }
  const figs = document.getElementById("figures");
  if (TERMINAL.has(currentStatus() || "")) {
    clear(figs, muted("This model's job wrote no evaluation figures. A reproduce pipeline's page shows the figures of its models and runs."));
  }
  try {
    const list = artifactList(await api(`${url}/artifacts`));
    const images = list.filter((a) => /\.(png|svg|jpe?g)$/i.test(a.name));
    if (images.length) {
      clear(
        figs,
        images.map((a) => el("figure", {}, el("img", { src: a.url, alt: `Evaluation figure ${a.name}`, loading: "lazy" }), el("figcaption", {}, a.name))),
      );
    }
  } catch {
    /* no artifacts yet */
  }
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

async function pipelineStages() {
  const box = document.getElementById("children");
  const kids = await pipelineChildren();
  const rows = [];
  for (const [k, list] of Object.entries(kids)) {
    for (const r of list) {
      rows.push(
        el(
          "tr",
          {},
          el("td", {}, k.slice(0, -1)),
          el("td", {}, el("a", { href: `/${k}/${r.id}` }, recordName(r, "#"))),
          el("td", {}, badge(r.status)),
          el("td", {}, fmtTime(r.finished_at || r.started_at || r.created_at)),
        ),
      );
    }
  }
  const terminal = TERMINAL.has(currentStatus() || "");
  if (rows.length) {
    const wrap = el("div", { class: "table-wrap" });
    wrap.append(el("table", {}, el("thead", {}, el("tr", {}, ["Stage", "Record", "Status", "Last change"].map((h) => el("th", { scope: "col" }, h)))), el("tbody", {}, rows)));
    clear(box, wrap);
  } else {
    clear(box, muted(terminal ? "This pipeline kept its datasets, models and runs as its own artifacts (downloads below)." : "The current stage is shown in the progress message above."));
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
        clear(results, muted(currentStatus() === "succeeded" ? "This pipeline wrote no results." : `No results: the pipeline ${currentStatus()}.`));
      }
    } catch (err) {
      clear(results, muted(`No comparison: ${err.message}`));
    }
    const figs = (loaded?.artifacts || []).filter((a) => /\.(png|svg)$/i.test(a.name));
    if (figs.length) {
      document.getElementById("pipeline-figures").hidden = false;
      clear(document.getElementById("figures"), figs.map((a) => el("figure", {}, el("img", { src: a.url, alt: `Figure ${a.name}`, loading: "lazy" }), el("figcaption", {}, a.name.replace(/^figures\//, "")))));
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
