// Overview: record counts, running jobs with progress and ETA, the queue, recent results. Polls every 2 s.
import { API, api, items, progressOf, total, TERMINAL } from "./api.js";
import { cancelJob } from "./job.js";
import { badge, clear, el, elapsed, etaOf, fmtDuration, fmtTime, muted, progressBar } from "./ui.js";

const POLL_MS = 2000;

export function init() {
  counts();
  jobs();
  setInterval(jobs, POLL_MS);
  setInterval(counts, POLL_MS * 5);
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
  return job.record_type ? `${job.record_type} ${job.record_id ?? ""}`.trim() : `job ${job.id} (${job.kind})`;
}

function jobRow(job, { showCancel }) {
  const p = progressOf(job);
  const pct = Math.round(p.fraction * 100);
  const left = job.status === "running" ? etaOf(job, p.fraction) : null;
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
    el("div", {}, el("a", { href: recordHref(job) }, jobTitle(job)), " ", badge(job.status)),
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
      el("td", {}, el("a", { href: recordHref(j) }, jobTitle(j))),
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
