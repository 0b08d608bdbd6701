// Overview: record counts, running jobs with progress and ETA, the queue, recent results. Polls every 2 s.
import { API, api, items, progressOf, total, TERMINAL } from "./api.js";
import { cancelJob } from "./job.js";
import { badge, clear, displayName, el, elapsed, etaOf, fmtDuration, fmtTime, muted, progressBar } from "./ui.js";

const POLL_MS = 2000;

export function init() {
  counts();
  jobs();
  setInterval(jobs, POLL_MS);
  // The counts follow records as they are made (a pipeline records its datasets and models stage by stage):
  // every 4 s while something runs, every 10 s otherwise.
  let tick = 0;
  setInterval(() => {
    tick += 1;
    if (busy || tick % 5 === 0) counts();
  }, POLL_MS * 2);
}

/** Whether a job ran or waited at the last poll. */
let busy = false;
/** "type:id" → the record's display name once fetched (each record is fetched once). */
const names = new Map();

function nameOf(job) {
  if (!job.record_type || job.record_id == null) return displayName(job, "job");
  const key = `${job.record_type}:${job.record_id}`;
  if (names.has(key)) return names.get(key) || `${job.record_type} ${job.record_id}`;
  names.set(key, null);
  api(`${API}/${job.record_type}s/${job.record_id}`)
    .then((rec) => {
      names.set(key, displayName(rec, job.record_type));
      for (const a of document.querySelectorAll(`a[data-record="${key}"]`)) a.textContent = names.get(key);
    })
    .catch(() => {});
  return `${job.record_type} ${job.record_id}`;
}

async function counts() {
  await Promise.all(
    [...document.querySelectorAll("[data-count]")].map(async (node) => {
      try {
        const n = total(await api(`${API}/${node.dataset.count}?limit=1`));
        node.textContent = n === null ? "?" : String(n);
      } catch {
        node.textContent = "?";
      }
    }),
  );
}

export function recordHref(job) {
  if (!job.record_type || job.record_id == null) return `/jobs/${job.id}`;
  return `/${job.record_type}s/${job.record_id}`;
}

function jobTitle(job) {
  return nameOf(job);
}

function jobLink(job) {
  const key = job.record_type ? `${job.record_type}:${job.record_id}` : null;
  return el("a", { href: recordHref(job), "data-record": key }, jobTitle(job));
}

function jobRow(job, { showCancel }) {
  const p = progressOf(job);
  const pct = Math.round(p.fraction * 100);
  const left = job.status === "running" ? etaOf(job, p.fraction, job.kind === "pipeline" ? p.eta_s : undefined) : null;
  const eta = left != null ? `ETA ${fmtDuration(left)}` : job.status === "queued" ? "waiting for a worker" : "";
  const cancel = showCancel
    ? el(
        "button",
        {
          class: "button small danger",
          type: "button",
          "aria-label": `Cancel job ${job.id}`,
          onclick: async (ev) => {
            ev.currentTarget.disabled = true;
            await cancelJob(job.id).catch((err) => alert(err.message));
            jobs();
          },
        },
        "Cancel",
      )
    : null;
  return el(
    "li",
    {},
    el("div", {}, jobLink(job), " ", badge(job.status)),
    el(
      "div",
      {},
      el("div", { class: "progress-row" }, progressBar(p.fraction, job.status, `Progress of job ${job.id}`), el("span", { class: "progress-text" }, `${pct} %`)),
      el("div", { class: "msg", title: p.message }, [p.message, eta].filter(Boolean).join(" · ") || "\u00a0"),
    ),
    el("div", {}, cancel),
  );
}

async function jobs() {
  const running = document.getElementById("running");
  const queue = document.getElementById("queue");
  const recent = document.getElementById("recent");
  try {
    const [r, q, all] = await Promise.all([
      api(`${API}/jobs?status=running&limit=50`),
      api(`${API}/jobs?status=queued&limit=50`),
      api(`${API}/jobs?limit=12`),
    ]);
    const rs = items(r);
    const qs = items(q);
    busy = rs.length + qs.length > 0;
    clear(running, rs.length ? el("ul", { class: "jobs-list" }, rs.map((j) => jobRow(j, { showCancel: true }))) : muted("Nothing is running."));
    clear(queue, qs.length ? el("ul", { class: "jobs-list" }, qs.map((j) => jobRow(j, { showCancel: true }))) : muted("The queue is empty."));
    const done = items(all).filter((j) => TERMINAL.has(j.status));
    clear(recent, done.length ? recentTable(done) : muted("No finished jobs yet. Start with “Reproduce the paper”."));
  } catch (err) {
    clear(running, muted(`Cannot list jobs: ${err.message}`));
    clear(queue);
  }
}

function recentTable(jobs) {
  const rows = jobs.map((j) =>
    el(
      "tr",
      {},
      el("td", {}, jobLink(j)),
      el("td", {}, badge(j.status)),
      el("td", {}, fmtTime(j.finished_at || j.created_at)),
      el("td", { class: "num" }, fmtDuration(elapsed(j))),
      el("td", { class: "msg" }, j.status === "succeeded" ? "" : j.error || ""),
    ),
  );
  const wrap = el("div", { class: "table-wrap" });
  wrap.append(
    el(
      "table",
      {},
      el("thead", {}, el("tr", {}, ["What", "Status", "Finished", "Took", "Error"].map((h) => el("th", { scope: "col", class: h === "Took" ? "num" : null }, h)))),
      el("tbody", {}, rows),
    ),
  );
  return wrap;
}
