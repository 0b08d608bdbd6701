// The experiment page's live plots beside the 3D view (issue #18): the applied plan's predicted cost, the
// commanded inputs p1..p4 (kPa) and the planner's timing (controller compute in ms against the control period,
// deadline misses marked; plan age in control periods) over the last WINDOW_S seconds of run time, with the
// deadline misses and the plan age in words. The rows come from the running worker's live frames, kept by the
// service: GET /api/v1/experiments/{id}/live?since=<seq> (docs/api.md), polled every POLL_MS (0.4 s) while the stream
// runs; when it ends the polling stops (the recorded plots below take over). Loaded by experiments_detail.html.
import { api, ApiError, TERMINAL } from "./api.js";
import { lineChart } from "./plots.js";
import { el, fmtNum } from "./ui.js";

/** Run time shown (s). */
export const WINDOW_S = 10;
/** Poll period while the stream runs (ms): ≥ 2 updates a second. */
const POLL_MS = 400;
/** Poll period while the run has not streamed yet (queued, starting) (ms). */
const IDLE_MS = 2000;

const box = document.getElementById("live-plots");
const id = document.body.dataset.record;

/** The 99th percentile of `values` (finite ones; NaN when none), nearest rank. */
export function p99(values) {
  const v = values.filter((x) => Number.isFinite(x)).sort((a, b) => a - b);
  return v.length ? v[Math.max(0, Math.ceil(0.99 * v.length) - 1)] : NaN;
}

/** The timing in plain words: "N deadline misses so far · plan age p99 X periods (last 10 s) · …". */
export function timingText(rows) {
  const last = rows.at(-1);
  if (!last) return { text: "Waiting for the run's first frames…", late: false };
  const misses = last.deadline_misses;
  const parts = [misses == null ? "deadline misses not reported" : `${fmtNum(misses)} deadline miss${misses === 1 ? "" : "es"} so far`];
  const period = last.control_dt_ms;
  const ages = rows.map((r) => (r.plan_age_ms != null && r.control_dt_ms ? r.plan_age_ms / r.control_dt_ms : NaN));
  const age = p99(ages);
  if (Number.isFinite(age)) parts.push(`plan age p99 ${fmtNum(age, 3)} period${age === 1 ? "" : "s"} (last ${WINDOW_S} s)`);
  const compute = rows.map((r) => r.step_time_ms ?? NaN).filter(Number.isFinite).sort((a, b) => a - b);
  if (compute.length) {
    const median = compute[Math.floor((compute.length - 1) / 2)];
    parts.push(`controller step ${fmtNum(median, 3)} ms (median)${period ? ` against a ${fmtNum(period, 3)} ms period` : ""}`);
  }
  return { text: parts.join(" · "), late: misses > 0 };
}

/** The charts' columns of `rows`: x (t), cost, p1..p4, compute, period, missed (compute where the count rose), age. */
export function seriesOf(rows) {
  const num = (v) => (v == null || !Number.isFinite(Number(v)) ? null : Number(v));
  const x = rows.map((r) => num(r.t));
  const missed = rows.map((r, i) => (i > 0 && r.deadline_misses > (rows[i - 1].deadline_misses ?? 0) ? num(r.step_time_ms) : null));
  return {
    x,
    cost: rows.map((r) => num(r.cost)),
    u: [0, 1, 2, 3].map((k) => rows.map((r) => num(r.u?.[k]))),
    compute: rows.map((r) => num(r.step_time_ms)),
    period: rows.map((r) => num(r.control_dt_ms)),
    missed,
    age: rows.map((r) => (r.plan_age_ms != null && r.control_dt_ms ? r.plan_age_ms / r.control_dt_ms : null)),
  };
}

let rows = [];
let seq = 0;
let charts = null;
let timer = null;

function makeCharts() {
  const e = { x: [], cost: [], u: [[], [], [], []], compute: [], period: [], missed: [], age: [] };
  box.replaceChildren();
  const timing = el("p", { class: "live-timing", id: "live-timing", role: "status" });
  box.append(timing);
  const common = { xlabel: "t (s)", height: 120 };
  return {
    timing,
    cost: lineChart(box, { ...common, title: "Predicted cost of the applied plan", ylabel: "cost", x: e.x, series: [{ label: "best cost", data: e.cost }] }),
    inputs: lineChart(box, { ...common, title: "Commanded inputs (kPa)", ylabel: "kPa", x: e.x, series: [1, 2, 3, 4].map((k, i) => ({ label: `p${k}`, data: e.u[i] })) }),
    compute: lineChart(box, {
      ...common,
      title: "Controller compute (ms), deadline misses marked",
      ylabel: "ms",
      x: e.x,
      series: [
        { label: "compute", data: e.compute },
        { label: "control period", data: e.period, dash: [6, 4], color: "#57606a" },
        { label: "deadline missed", data: e.missed, points: true, color: "#a40e26" },
      ],
    }),
    age: lineChart(box, { ...common, title: "Plan age (control periods)", ylabel: "periods", x: e.x, series: [{ label: "plan age", data: e.age }] }),
  };
}

function render() {
  charts ||= makeCharts();
  const s = seriesOf(rows);
  charts.cost.update(s.x, [s.cost]);
  charts.inputs.update(s.x, s.u);
  charts.compute.update(s.x, [s.compute, s.period, s.missed]);
  charts.age.update(s.x, [s.age]);
  for (const c of [charts.cost, charts.inputs, charts.compute, charts.age]) c.box.dataset.points = String(s.x.length);
  const { text, late } = timingText(rows);
  charts.timing.textContent = text;
  charts.timing.classList.toggle("late", late);
  box.dataset.rows = String(rows.length);
  box.dataset.seq = String(seq);
}

function schedule(ms) {
  clearTimeout(timer);
  timer = setTimeout(poll, ms);
}

async function poll(failures = 0) {
  let resp;
  try {
    resp = await api(`experiments/${id}/live?since=${seq}`);
  } catch (err) {
    if (err instanceof ApiError && (err.status === 404 || err.status === 401)) return; // no such experiment / logged out
    if (failures < 20) timer = setTimeout(() => poll(failures + 1), IDLE_MS * (failures + 1));
    return;
  }
  const fresh = resp.rows || [];
  if (resp.seq < seq) rows = []; // the stream restarted
  if (fresh.length) {
    rows = rows.concat(fresh);
    const tEnd = rows.at(-1).t;
    if (Number.isFinite(tEnd)) rows = rows.filter((r) => r.t == null || r.t >= tEnd - WINDOW_S);
    if (rows.length > 1 && rows[0].t > rows.at(-1).t) rows = fresh; // the run's clock went back
  }
  seq = resp.seq;
  box.dataset.state = resp.state;
  if (fresh.length || (resp.state !== "none" && !charts)) render();
  if (resp.state === "running" || resp.state === "stale") return schedule(POLL_MS);
  if (resp.state === "none" && !TERMINAL.has(resp.status) && resp.live) return schedule(IDLE_MS);
  // The stream ended (or never will): stop; the recorded plots below show the whole run.
  if (resp.state === "none" && !resp.live) box.replaceChildren(el("p", { class: "muted", id: "live-timing" }, "Live plots need the service's live view (SOFTMPC_LIVE)."));
  else if (charts) charts.timing.textContent = `${timingText(rows).text} · the run ${resp.state === "none" ? resp.status : resp.state}.`;
}

if (box && id) poll();
