// A list of records (datasets, models, experiments, pipelines, jobs): the runs table. Filter by status, tag and
// the search syntax (server side: ?filter=, docs/api.md "Search"), sort by a header click (server side:
// ?order_by=, over all pages), columns chosen from any parameter and metric (remembered per browser), and a
// pipeline's (or sweep's) records nested under it.
import { API, ApiError, api, items, progressOf, total } from "./api.js";
import { andFilters, fieldsOf, recall, remember, show, toFilter, valueOf } from "./runs.js";
import { badge, clear, el, elapsed, fmtDuration, fmtNum, fmtTime, muted, progressBar, recordName, tagList } from "./ui.js";

const PAGE = 25;
const CHILDREN = 500; // a group's records shown at most (the rest: open the pipeline or search)
const body = document.body;
const kind = body.dataset.kind;
const collection = body.dataset.collection;
const selected = new Set();
const expanded = new Set(); // "pipeline:3", "sweep:12"
const knownFields = new Set();
const COLUMNS_KEY = `softmpc.runs.columns.${kind}`;
const GROUP_KEY = `softmpc.runs.nest.${kind}`;
let offset = 0;
let loading = 0;

const m = (key) => (r) => fmtNum(r.metrics?.[key]);
const link = (type, id) => (id != null ? el("a", { href: `/${type}s/${id}` }, `#${id}`) : "–");

// Built-in columns per kind: {id, label, cell(record), num?, field? (what a header click orders by)}.
const BUILTIN = {
  datasets: [
    { id: "plant", label: "Plant", cell: (r) => r.plant || r.params?.plant?.plant || r.params?.plant || "–", field: "attributes.plant" },
    { id: "runs", label: "Runs", cell: (r) => fmtNum(r.runs ?? r.params?.runs), num: true, field: "attributes.runs" },
    { id: "duration", label: "Duration (s)", cell: (r) => fmtNum(r.duration_s ?? r.params?.duration_s), num: true, field: "attributes.duration_s" },
    { id: "metrics.samples", label: "Samples", cell: m("samples"), num: true, field: "metrics.samples" },
  ],
  models: [
    { id: "kind", label: "Kind", cell: (r) => r.kind || r.params?.kind || "–", field: "attributes.kind" },
    { id: "dataset", label: "Dataset", cell: (r) => link("dataset", r.dataset_id), field: "attributes.dataset_id" },
    { id: "metrics.val_angle_mae_2s", label: "Angle MAE at 2 s (rad)", cell: m("val_angle_mae_2s"), num: true, field: "metrics.val_angle_mae_2s" },
    { id: "metrics.n_params", label: "Parameters", cell: m("n_params"), num: true, field: "metrics.n_params" },
    { id: "metrics.train_seconds", label: "Training (s)", cell: m("train_seconds"), num: true, field: "metrics.train_seconds" },
  ],
  experiments: [
    { id: "model", label: "Model", cell: (r) => (r.model_id != null ? link("model", r.model_id) : r.params?.model?.kind || r.params?.model || "–"), field: "attributes.model_id" },
    { id: "plant", label: "Plant", cell: (r) => r.plant || r.params?.plant?.plant || r.params?.plant || "–", field: "attributes.plant" },
    { id: "metrics.mean_error", label: "Mean err. (rad)", cell: m("mean_error"), num: true, field: "metrics.mean_error" },
    { id: "metrics.median_error", label: "Median err. (rad)", cell: m("median_error"), num: true, field: "metrics.median_error" },
    { id: "metrics.itae", label: "ITAE (rad·s²)", cell: m("itae"), num: true, field: "metrics.itae" },
    { id: "metrics.step_time_ms_median", label: "Step (ms)", cell: m("step_time_ms_median"), num: true, field: "metrics.step_time_ms_median" },
  ],
  pipelines: [{ id: "preset", label: "Preset", cell: (r) => r.preset || r.params?.preset || "–", field: "attributes.preset" }],
  jobs: [
    { id: "kind", label: "Kind", cell: (r) => r.kind },
    { id: "record", label: "Record", cell: (r) => (r.record_type ? el("a", { href: `/${r.record_type}s/${r.record_id}` }, `${r.record_type} ${r.record_id}`) : "–") },
    { id: "progress", label: "Progress", cell: (r) => el("div", { class: "progress-row" }, progressBar(progressOf(r).fraction, r.status), el("span", { class: "progress-text" }, `${Math.round(progressOf(r).fraction * 100)} %`)) },
    { id: "attempt", label: "Attempt", cell: (r) => fmtNum(r.attempt), num: true },
  ],
};
const searchable = kind !== "jobs";

/** A column for any search field (params.* or metrics.*): its value at that flattened path. */
function fieldColumn(field) {
  return { id: field, label: field, field, user: true, cell: (r) => show(valueOf(r, field), fmtNum), num: true };
}

function columnIds() {
  const saved = searchable ? recall(COLUMNS_KEY, null) : null;
  return Array.isArray(saved) ? saved.filter((x) => typeof x === "string") : BUILTIN[kind].map((c) => c.id);
}

function columnsShown() {
  const builtin = Object.fromEntries((BUILTIN[kind] || []).map((c) => [c.id, c]));
  return columnIds().map((id) => builtin[id] || (/^(params|metrics)\./.test(id) ? fieldColumn(id) : null)).filter(Boolean);
}

function setColumns(ids) {
  remember(COLUMNS_KEY, [...new Set(ids)]);
  renderColumnPanel();
  load();
}

// ---------------------------------------------------------------------------------------------- state

const state = { filter: "", orderBy: "" };

function nesting() {
  const box = document.getElementById("group");
  return Boolean(box && box.checked);
}

export function init() {
  const form = document.getElementById("filters");
  const params = new URLSearchParams(location.search);
  for (const name of ["status", "tag", "sort", "filter"]) {
    const input = form.elements[name];
    if (input && params.get(name)) input.value = params.get(name);
  }
  state.filter = params.get("filter") || "";
  state.orderBy = params.get("order_by") || "";
  const group = document.getElementById("group");
  if (group) {
    group.checked = recall(GROUP_KEY, true) !== false;
    group.addEventListener("change", () => {
      remember(GROUP_KEY, group.checked);
      offset = 0;
      load();
    });
  }
  form.elements.sort?.addEventListener("change", () => {
    state.orderBy = ""; // the select's order replaces a header's
  });
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    offset = 0;
    state.filter = form.elements.filter?.value?.trim() || "";
    syncUrl();
    load();
  });
  if (searchable) wireColumnPanel();
  load();
  setInterval(() => {
    if (!loading && document.querySelector('#list .badge[data-status="running"], #list .badge[data-status="queued"]')) load();
  }, 3000);
}

function syncUrl() {
  const form = document.getElementById("filters");
  const q = new URLSearchParams();
  for (const name of ["status", "tag", "sort"]) {
    const v = form.elements[name]?.value;
    if (v && !(name === "sort" && (v === "-created_at" || v === "-id"))) q.set(name, v);
  }
  if (state.filter) q.set("filter", state.filter);
  if (state.orderBy) q.set("order_by", state.orderBy);
  history.replaceState(null, "", `${location.pathname}${q.toString() ? `?${q}` : ""}`);
}

/** The query of a list request: status, tag, sort, order_by and `filter` (the user's search and `extra`). */
function query(extra = "", { limit = PAGE, off = 0, withUser = true } = {}) {
  const form = document.getElementById("filters");
  const q = new URLSearchParams({ limit: String(limit), offset: String(off) });
  const status = form.elements.status?.value;
  const tag = form.elements.tag?.value?.trim();
  if (status) q.set("status", status);
  if (tag) q.set("tag", tag);
  // Sorting is the server's, over all pages (metrics.<name> included), never a reordering of one page.
  if (form.elements.sort?.value) q.set("sort", form.elements.sort.value);
  if (state.orderBy && searchable) q.set("order_by", state.orderBy);
  const f = searchable ? andFilters(withUser ? toFilter(state.filter) : "", extra) : "";
  if (f) q.set("filter", f);
  return q;
}

function searchError(err) {
  const box = document.getElementById("search-error");
  const input = document.getElementById("search");
  if (!box || !input) return;
  box.hidden = !err;
  box.textContent = err || "";
  input.setAttribute("aria-invalid", err ? "true" : "false");
}

/** The parent link that keeps a record out of the top level when nesting is on. */
function topLevelFilter() {
  if (!nesting()) return "";
  return kind === "models" ? "attributes.pipeline_id is null and attributes.sweep_id is null" : "attributes.pipeline_id is null";
}

async function load() {
  const list = document.getElementById("list");
  loading += 1;
  try {
    let resp;
    try {
      resp = await api(`${collection}?${query(topLevelFilter(), { off: offset })}`);
    } catch (err) {
      if (err instanceof ApiError && err.status === 422 && /filter|order_by/.test(err.message)) {
        // Say what is wrong with the user's own text (not with the nesting clause added to it).
        let msg = err.problem?.errors?.[0]?.message || err.message;
        try {
          await api(`${collection}?${query("", { limit: 1 })}`);
        } catch (own) {
          msg = own.problem?.errors?.[0]?.message || own.message;
        }
        searchError(`Search: ${msg}`);
        clear(list, muted("Fix the search to list records."));
        clear(document.getElementById("pager"));
        return;
      }
      clear(list, el("p", { class: "error-box", role: "alert" }, `Cannot list: ${err.message}`));
      return;
    }
    searchError(null);
    const rows = items(resp);
    const groups = offset === 0 && nesting() ? await loadGroups() : [];
    for (const r of rows) for (const f of Object.keys(fieldsOf(r))) knownFields.add(f);
    renderColumnPanel();
    if (!rows.length && !groups.length) {
      const filtered = document.getElementById("filters").elements.status?.value || document.getElementById("filters").elements.tag?.value || state.filter;
      clear(list, muted(filtered ? "Nothing matches these filters." : "None yet."));
    } else {
      clear(list, renderTable(rows, groups));
      await Promise.all(groups.filter((g) => expanded.has(g.key)).map((g) => expand(g, true)));
    }
    renderPager(total(resp), rows.length, groups.length);
  } finally {
    loading -= 1;
  }
}

// ------------------------------------------------------------------------------------------- nesting

/** The pipelines (and, for models, sweeps) that hold matching records of this kind: [{key, label, href, count,
 *  filter}]. Counted by the server under the same search, status and tag. */
async function loadGroups() {
  const groups = [];
  try {
    const pipes = items(await api(`${API}/pipelines?limit=100`));
    for (const p of pipes) {
      if (!(p.children?.[kind] || []).length) continue;
      groups.push({ key: `pipeline:${p.id}`, type: "pipeline", id: p.id, label: recordName(p, "Pipeline"), href: `/pipelines/${p.id}`, status: p.status, created_at: p.created_at, extra: `attributes.pipeline_id = ${p.id}`, detail: p.preset ? `reproduce, ${p.preset} preset` : "reproduce" });
    }
  } catch {
    /* no pipelines listed: nothing to nest */
  }
  if (kind === "models") {
    try {
      for (const s of items(await api(`${API}/sweeps?limit=100`))) {
        groups.push({ key: `sweep:${s.id}`, type: "sweep", id: s.id, label: `Sweep ${s.id}`, href: `/sweeps/${s.id}`, status: s.job?.status, created_at: s.job?.created_at, extra: `attributes.sweep_id = ${s.id}`, detail: "hyper-parameter sweep" });
      }
    } catch {
      /* sweeps not available */
    }
  }
  const counted = await Promise.all(
    groups.map(async (g) => {
      try {
        return { ...g, count: total(await api(`${collection}?${query(g.extra, { limit: 1 })}`)) || 0 };
      } catch {
        return { ...g, count: 0 };
      }
    }),
  );
  return counted.filter((g) => g.count > 0);
}

async function expand(g, refresh = false) {
  const row = document.querySelector(`#list tr[data-group="${g.key}"]`);
  if (!row) return;
  const button = row.querySelector("button.expand");
  document.querySelectorAll(`#list tr[data-parent="${g.key}"]`).forEach((r) => r.remove());
  if (!refresh && expanded.has(g.key)) {
    expanded.delete(g.key);
    button.setAttribute("aria-expanded", "false");
    return;
  }
  expanded.add(g.key);
  button.setAttribute("aria-expanded", "true");
  let rows;
  try {
    rows = items(await api(`${collection}?${query(g.extra, { limit: CHILDREN })}`));
  } catch (err) {
    rows = [];
    row.after(el("tr", { class: "child", dataset: { parent: g.key } }, el("td", { colspan: String(row.children.length) }, `Cannot list: ${err.message}`)));
    return;
  }
  for (const r of rows) for (const f of Object.keys(fieldsOf(r))) knownFields.add(f);
  const trs = rows.map((r) => recordRow(r, g.key));
  if (g.count > rows.length) {
    trs.push(el("tr", { class: "child", dataset: { parent: g.key } }, el("td", { colspan: String(row.children.length) }, muted(`${rows.length} of ${g.count} shown: open the ${g.type} or narrow the search.`))));
  }
  row.after(...trs);
  renderColumnPanel();
}

// --------------------------------------------------------------------------------------------- table

function sortOf() {
  if (state.orderBy) {
    const [field, dir] = state.orderBy.trim().split(/\s+/);
    return { field, desc: (dir || "").toUpperCase() === "DESC" };
  }
  const s = document.getElementById("filters").elements.sort?.value || "-created_at";
  const desc = s.startsWith("-");
  const f = s.replace(/^-/, "");
  return { field: f.startsWith("metrics.") ? f : `attributes.${f}`, desc };
}

function header(label, field, num = false) {
  const th = el("th", { scope: "col", class: num ? "num" : null });
  if (!field || !searchable) {
    th.append(label);
    return th;
  }
  const sort = sortOf();
  const active = sort.field === field;
  if (active) th.setAttribute("aria-sort", sort.desc ? "descending" : "ascending");
  th.dataset.field = field;
  th.append(
    el(
      "button",
      {
        type: "button",
        class: `sort-button${active ? " active" : ""}`,
        title: `Sort by ${field} (all pages)`,
        onclick: () => {
          const desc = active && !sort.desc;
          state.orderBy = `${field} ${desc ? "DESC" : "ASC"}`;
          offset = 0;
          syncUrl();
          load();
        },
      },
      label,
      el("span", { class: "sort-mark", "aria-hidden": "true" }, active ? (sort.desc ? " ▼" : " ▲") : ""),
    ),
  );
  return th;
}

function renderTable(rows, groups) {
  const cols = columnsShown();
  const withPick = kind === "experiments";
  const headers = [
    ...(withPick ? [el("th", { scope: "col" }, el("span", { class: "visually-hidden" }, "Select for comparison"))] : []),
    header(kind === "jobs" ? "Job" : "Name", kind === "jobs" ? null : "attributes.name"),
    header("Status", kind === "jobs" ? null : "attributes.status"),
    ...cols.map((c) => header(c.label, c.field, c.num)),
    ...(kind === "jobs" ? [] : [el("th", { scope: "col" }, "Tags")]),
    header("Created", kind === "jobs" ? null : "attributes.created_at"),
    el("th", { scope: "col", class: "num" }, "Took"),
  ];
  const width = headers.length;
  const groupRows = groups.map((g) => {
    const button = el(
      "button",
      { type: "button", class: "expand", "aria-expanded": "false", "aria-label": `Show the ${g.count} ${kind} of ${g.label}`, onclick: () => expand(g) },
      el("span", { class: "chevron", "aria-hidden": "true" }, "▸"),
    );
    return el(
      "tr",
      { class: "group-row", dataset: { group: g.key } },
      withPick ? el("td", {}, button) : null,
      el("td", {}, withPick ? null : button, el("a", { href: g.href }, g.label), el("span", { class: "muted small" }, ` · ${g.detail} · ${g.count} ${g.count === 1 ? kind.replace(/s$/, "") : kind}`)),
      el("td", {}, g.status ? badge(g.status) : ""),
      el("td", { colspan: String(Math.max(1, width - 4 - (withPick ? 1 : 0))) }, ""),
      el("td", {}, fmtTime(g.created_at)),
      el("td", { class: "num" }, ""),
    );
  });
  const trs = rows.map((r) => recordRow(r, null));
  const wrap = el("div", { class: "table-wrap" });
  wrap.append(el("table", { class: "runs-table" }, el("thead", {}, el("tr", {}, headers)), el("tbody", {}, groupRows, trs)));
  return wrap;
}

function recordRow(r, parent) {
  const cols = columnsShown();
  const name = kind === "jobs" ? `Job ${r.id}` : recordName(r, "#");
  const pick =
    kind === "experiments"
      ? el(
          "td",
          {},
          el("input", {
            type: "checkbox",
            "aria-label": `Select ${name} for comparison`,
            value: String(r.id),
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
    { class: parent ? "child" : null, dataset: { id: String(r.id), ...(parent ? { parent } : {}) } },
    pick,
    el("td", { class: parent ? "nested" : null }, el("a", { href: `/${kind}/${r.id}` }, name)),
    el("td", {}, badge(r.status)),
    cols.map((c) => el("td", { class: c.num ? "num" : null, dataset: { field: c.field || c.id } }, c.cell(r))),
    kind === "jobs" ? null : el("td", {}, tagList(r.tags)),
    el("td", {}, fmtTime(r.created_at)),
    el("td", { class: "num" }, fmtDuration(elapsed(r))),
  );
}

function updateCompare() {
  const a = document.getElementById("compare-selected");
  if (!a) return;
  const ids = [...selected];
  a.href = ids.length ? `/compare?experiments=${ids.join(",")}` : "/compare";
  a.setAttribute("aria-disabled", ids.length ? "false" : "true");
  a.textContent = ids.length ? `Compare selected (${ids.length})` : "Compare selected";
}

function renderPager(n, shown, groups) {
  const pager = document.getElementById("pager");
  clear(pager);
  if (n === null || n <= PAGE) {
    if (groups && n !== null) pager.append(el("span", { class: "muted small" }, `${n} not in a pipeline${kind === "models" ? " or sweep" : ""}`));
    return;
  }
  const prev = el("button", { class: "button small", type: "button", disabled: offset === 0, onclick: () => { offset = Math.max(0, offset - PAGE); load(); } }, "Previous");
  const next = el("button", { class: "button small", type: "button", disabled: offset + shown >= n, onclick: () => { offset += PAGE; load(); } }, "Next");
  pager.append(prev, el("span", { class: "muted small", id: "pager-text" }, `${offset + 1}–${offset + shown} of ${n}`), next);
}

// ------------------------------------------------------------------------------------------- columns

function wireColumnPanel() {
  const add = () => {
    const input = document.getElementById("column-add");
    const v = input.value.trim();
    if (!/^(params|metrics)\.[^\s]+$/.test(v)) {
      input.setCustomValidity("A field: params.<path> or metrics.<name>");
      input.reportValidity();
      return;
    }
    input.setCustomValidity("");
    input.value = "";
    setColumns([...columnIds(), v]);
  };
  document.getElementById("column-add-button")?.addEventListener("click", add);
  document.getElementById("column-add")?.addEventListener("keydown", (ev) => {
    if (ev.key === "Enter") {
      ev.preventDefault();
      add();
    }
  });
  document.getElementById("column-reset")?.addEventListener("click", () => setColumns(BUILTIN[kind].map((c) => c.id)));
  renderColumnPanel();
}

function renderColumnPanel() {
  const box = document.getElementById("column-list");
  if (!box) return;
  const ids = columnIds();
  const builtin = BUILTIN[kind] || [];
  const builtinFields = new Set(builtin.map((c) => c.field));
  const extra = [...knownFields].filter((f) => !builtinFields.has(f) && !f.includes(".null_reasons")).sort();
  const options = [...builtin.map((c) => ({ id: c.id, label: c.label })), ...[...new Set([...ids.filter((i) => /^(params|metrics)\./.test(i)), ...extra])].map((f) => ({ id: f, label: f }))];
  const check = (o) =>
    el(
      "label",
      { class: "inline-check" },
      el("input", {
        type: "checkbox",
        value: o.id,
        checked: ids.includes(o.id),
        onchange: (ev) => setColumns(ev.target.checked ? [...columnIds(), o.id] : columnIds().filter((x) => x !== o.id)),
      }),
      o.label,
    );
  clear(box, options.map(check));
  clear(document.getElementById("column-fields"), extra.map((f) => el("option", { value: f })));
}
