// A list of records (datasets, models, experiments, pipelines, jobs): filter by status and tag, sort, page.
import { API, api, items, progressOf, total } from "./api.js";
import { badge, clear, el, elapsed, fmtDuration, fmtNum, fmtTime, muted, progressBar, recordName, tagList } from "./ui.js";

const PAGE = 25;
const body = document.body;
const kind = body.dataset.kind;
const collection = body.dataset.collection;
const selected = new Set();
let offset = 0;

const m = (key) => (r) => fmtNum(r.metrics?.[key]);

// Columns per kind: [header, cell(record) -> Node | string, numeric?]
const COLUMNS = {
  datasets: [
    ["Plant", (r) => r.plant || r.params?.plant || "–"],
    ["Runs", (r) => fmtNum(r.runs ?? r.params?.runs), true],
    ["Duration (s)", (r) => fmtNum(r.duration_s ?? r.params?.duration_s), true],
    ["Samples", m("samples"), true],
  ],
  models: [
    ["Kind", (r) => r.kind || r.params?.kind || "–"],
    ["Dataset", (r) => (r.dataset_id != null ? el("a", { href: `/datasets/${r.dataset_id}` }, `#${r.dataset_id}`) : "–")],
    ["Angle MAE at 2 s (rad)", m("val_angle_mae_2s"), true],
    ["Parameters", m("n_params"), true],
    ["Training (s)", m("train_seconds"), true],
  ],
  experiments: [
    ["Model", (r) => (r.model_id != null ? el("a", { href: `/models/${r.model_id}` }, `#${r.model_id}`) : r.params?.model || "–")],
    ["Plant", (r) => r.plant || r.params?.plant?.plant || r.params?.plant || "–"],
    ["Mean err. (rad)", m("mean_error"), true],
    ["Median err. (rad)", m("median_error"), true],
    ["ITAE (rad·s²)", m("itae"), true],
    ["Step (ms)", m("step_time_ms_median"), true],
  ],
  pipelines: [["Preset", (r) => r.preset || r.params?.preset || "–"]],
  jobs: [
    ["Kind", (r) => r.kind],
    ["Record", (r) => (r.record_type ? el("a", { href: `/${r.record_type}s/${r.record_id}` }, `${r.record_type} ${r.record_id}`) : "–")],
    ["Progress", (r) => el("div", { class: "progress-row" }, progressBar(progressOf(r).fraction, r.status), el("span", { class: "progress-text" }, `${Math.round(progressOf(r).fraction * 100)} %`))],
    ["Attempt", (r) => fmtNum(r.attempt), true],
  ],
};

export function init() {
  const form = document.getElementById("filters");
  const params = new URLSearchParams(location.search);
  for (const name of ["status", "tag", "sort"]) {
    const input = form.elements[name];
    if (input && params.get(name)) input.value = params.get(name);
  }
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    offset = 0;
    const q = new URLSearchParams();
    for (const name of ["status", "tag", "sort"]) {
      const v = form.elements[name]?.value;
      if (v && !(name === "sort" && (v === "-created_at" || v === "-id"))) q.set(name, v);
    }
    history.replaceState(null, "", `${location.pathname}${q.toString() ? `?${q}` : ""}`);
    load();
  });
  load();
  setInterval(() => {
    if (document.querySelector('.badge[data-status="running"], .badge[data-status="queued"]')) load();
  }, 3000);
}

async function load() {
  const form = document.getElementById("filters");
  const list = document.getElementById("list");
  const q = new URLSearchParams({ limit: String(PAGE), offset: String(offset) });
  const status = form.elements.status?.value;
  const tag = form.elements.tag?.value?.trim();
  const sortSel = form.elements.sort;
  if (status) q.set("status", status);
  if (tag) q.set("tag", tag);
  // Sorting is the server's, over all pages (metrics.<name> included), never a reordering of one page.
  if (sortSel?.value) q.set("sort", sortSel.value);
  let resp;
  try {
    resp = await api(`${collection}?${q}`);
  } catch (err) {
    clear(list, el("p", { class: "error-box", role: "alert" }, `Cannot list: ${err.message}`));
    return;
  }
  const rows = items(resp);
  if (!rows.length) {
    clear(list, muted(status || tag ? "Nothing matches these filters." : "None yet."));
  } else {
    clear(list, renderTable(rows));
  }
  renderPager(total(resp), rows.length);
}

function renderTable(rows) {
  const cols = COLUMNS[kind] || [];
  const withPick = kind === "experiments";
  const headers = [
    ...(withPick ? [el("th", { scope: "col" }, el("span", { class: "visually-hidden" }, "Select for comparison"))] : []),
    el("th", { scope: "col" }, kind === "jobs" ? "Job" : "Name"),
    el("th", { scope: "col" }, "Status"),
    ...cols.map(([h, , n]) => el("th", { scope: "col", class: n ? "num" : null }, h)),
    ...(kind === "jobs" ? [] : [el("th", { scope: "col" }, "Tags")]),
    el("th", { scope: "col" }, "Created"),
    el("th", { scope: "col", class: "num" }, "Took"),
  ];
  const trs = rows.map((r) => {
    const name = kind === "jobs" ? `Job ${r.id}` : recordName(r, "#");
    const pick = withPick
      ? el(
          "td",
          {},
          el("input", {
            type: "checkbox",
            "aria-label": `Select ${name} for comparison`,
            checked: selected.has(String(r.id)),
            onchange: (ev) => {
              if (ev.target.checked) selected.add(String(r.id));
              else selected.delete(String(r.id));
              updateCompare();
            },
          }),
        )
      : null;
    return el(
      "tr",
      {},
      pick,
      el("td", {}, el("a", { href: `/${kind}/${r.id}` }, name)),
      el("td", {}, badge(r.status)),
      cols.map(([, f, n]) => el("td", { class: n ? "num" : null }, f(r))),
      kind === "jobs" ? null : el("td", {}, tagList(r.tags)),
      el("td", {}, fmtTime(r.created_at)),
      el("td", { class: "num" }, fmtDuration(elapsed(r))),
    );
  });
  const wrap = el("div", { class: "table-wrap" });
  wrap.append(el("table", {}, el("thead", {}, el("tr", {}, headers)), el("tbody", {}, trs)));
  return wrap;
}

function updateCompare() {
  const a = document.getElementById("compare-selected");
  if (!a) return;
  const ids = [...selected];
  a.href = ids.length ? `/compare?experiments=${ids.join(",")}` : "/compare";
  a.setAttribute("aria-disabled", ids.length ? "false" : "true");
  a.textContent = ids.length ? `Compare selected (${ids.length})` : "Compare selected";
}

function renderPager(n, shown) {
  const pager = document.getElementById("pager");
  clear(pager);
  if (n === null || n <= PAGE) return;
  const prev = el("button", { class: "button small", type: "button", disabled: offset === 0, onclick: () => { offset = Math.max(0, offset - PAGE); load(); } }, "Previous");
  const next = el("button", { class: "button small", type: "button", disabled: offset + shown >= n, onclick: () => { offset += PAGE; load(); } }, "Next");
  pager.append(prev, el("span", { class: "muted small" }, `${offset + 1}–${offset + shown} of ${n}`), next);
}
