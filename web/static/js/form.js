// The "new ..." forms: generated server-side from the API's request schema (defaults and bounds), checked in
// the browser (HTML constraints + exclusive bounds), submitted as JSON; the server's problem+json field errors
// are shown next to their fields.
import { API, api, ApiError, items } from "./api.js";
import { fmtDuration, fmtNum } from "./ui.js";

let form;

export function init() {
  form = document.getElementById("new-form");
  if (!form) return;
  // Optional groups ("Set rig") and variant choices (a transport's kind) both decide which inputs are sent; a
  // variant inside an unset group stays off, so both are applied together, groups first.
  const variantSyncs = [];
  const syncVariants = () => variantSyncs.forEach((f) => f());
  for (const box of form.querySelectorAll("[data-enable]")) {
    const group = document.getElementById(box.id.replace(/-on$/, ""));
    const sync = () => {
      group.classList.toggle("off", !box.checked);
      for (const input of group.querySelectorAll(".group-body [data-path]")) input.disabled = !box.checked;
    };
    box.addEventListener("change", () => {
      sync();
      syncVariants();
    });
    sync();
  }
  for (const sel of form.querySelectorAll("[data-variant]")) {
    const sync = () => {
      for (const body of form.querySelectorAll(`[data-variant-of="${CSS.escape(sel.dataset.variant)}"]`)) {
        const on = body.dataset.variantValue === sel.value;
        body.hidden = !on;
        // A variant nested in another variant that is not chosen (hardware's transport) stays off as well.
        const outerOff = body.parentElement?.closest("[data-variant-of][hidden]") != null;
        for (const input of body.querySelectorAll("[data-path]")) input.disabled = !on || outerOff || input.closest(".off") !== null;
      }
    };
    variantSyncs.push(sync);
    sel.addEventListener("change", syncVariants); // outer first, in document order: nested ones follow
    form.addEventListener("reset", () => setTimeout(sync, 0));
  }
  syncVariants();
  recordPickers();
  presets();
  prefill();
  modelDt();
  estimate();
  for (const input of form.querySelectorAll("[data-path]")) {
    input.addEventListener("input", () => {
      checkBounds(input);
      if (input.getAttribute("aria-invalid") === "true" && input.checkValidity()) setError(input.dataset.path, null);
    });
  }
  form.addEventListener("reset", () => setTimeout(() => clearErrors(), 0));
  form.addEventListener("submit", onSubmit);
}

/** Fields that name a record (dataset_id, model_id, base_model_id) suggest the succeeded records. */
async function recordPickers() {
  const kinds = { dataset_id: "datasets", model_id: "models", base_model_id: "models" };
  for (const input of form.querySelectorAll("input[data-path]")) {
    const parts = input.dataset.path.split(".");
    // "model.id" (a union's record variant) names a model as "model_id" does.
    const key = parts.at(-1) === "id" && parts.length > 1 ? `${parts.at(-2)}_id` : parts.at(-1);
    const kind = kinds[key];
    if (!kind) continue;
    try {
      const list = items(await api(`${API}/${kind}?status=succeeded&limit=200&sort=-created_at`));
      const dl = document.createElement("datalist");
      dl.id = `${input.id}-records`;
      for (const r of list) {
        const o = document.createElement("option");
        o.value = String(r.id);
        o.label = [r.name || `${kind.slice(0, -1)} ${r.id}`, r.kind, r.plant].filter(Boolean).join(" · ");
        dl.append(o);
      }
      input.after(dl);
      input.setAttribute("list", dl.id);
      const hint = document.getElementById(`${input.id}-hint`);
      if (hint && !list.length) hint.append(` (no succeeded ${kind} yet)`);
    } catch {
      /* suggestions are a convenience */
    }
  }
}

/** The enabled input whose dotted path ends with `.name` (or is `name`), optionally under `prefix`. */
function fieldNamed(name, prefix = "") {
  return [...form.querySelectorAll("[data-path]")].find((i) => {
    const p = i.dataset.path;
    return !i.disabled && (p === name || p.endsWith(`.${name}`)) && p.startsWith(prefix);
  }) || null;
}

/** The planner's group prefix ("nempc." or "planner."): where the population field lives. */
function plannerPrefix() {
  const pop = fieldNamed("population");
  return pop ? pop.dataset.path.slice(0, -"population".length) : "";
}

/** The preset selector: fills the planner's population, horizon, knots and control period and the random-step
 *  reference (targets, hold time) from the reproduce presets the page carries. */
function presets() {
  const sel = document.getElementById("preset");
  if (!sel) return;
  const all = JSON.parse(sel.dataset.presets || "{}");
  sel.addEventListener("change", () => {
    const p = all[sel.value];
    if (!p) return;
    const planner = plannerPrefix();
    for (const key of ["population", "horizon", "knots", "control_dt"]) {
      const input = fieldNamed(key, planner);
      if (input) {
        input.value = String(p[key]);
        input.dispatchEvent(new Event("input", { bubbles: true }));
      }
    }
    const kindSel = form.querySelector('[data-variant="reference"]');
    if (kindSel && [...kindSel.options].some((o) => o.value === "random_steps")) {
      kindSel.value = "random_steps";
      kindSel.dispatchEvent(new Event("change"));
    }
    for (const key of ["n", "hold_s"]) {
      const input = fieldNamed(key, "reference.");
      if (input) input.value = String(p[key]);
    }
    const hint = document.getElementById("preset-hint");
    hint.textContent = `Preset ${sel.value}: ${p.n} steps of ${p.hold_s} s (${p.seconds} s of simulated time) at ${Math.round(1 / p.control_dt)} Hz with a population of ${p.population}. Every field stays editable.`;
  });
}

/** Simulated seconds the form's run will last: duration_s if set, else a random-step reference's n × hold. */
function plannedSeconds() {
  const dur = fieldNamed("duration_s");
  if (dur && dur.value.trim() !== "" && Number(dur.value) > 0 && !dur.dataset.path.startsWith("reference.")) return Number(dur.value);
  const kindSel = form.querySelector('[data-variant="reference"]');
  if (kindSel?.value === "random_steps") {
    const n = Number(fieldNamed("n", "reference.")?.value);
    const hold = Number(fieldNamed("hold_s", "reference.")?.value);
    if (n > 0 && hold > 0) return n * hold;
  }
  return null;
}

/** "Estimate the run time": a quick bench of the chosen planner and model on the service (GET
 *  /new/experiment/estimate), then the run's wall time and its speed against real time, in words. */
function estimate() {
  const btn = document.getElementById("estimate");
  if (!btn) return;
  const out = document.getElementById("estimate-out");
  btn.addEventListener("click", async () => {
    const planner = plannerPrefix();
    const val = (k) => fieldNamed(k, planner)?.value;
    const controlDt = Number(val("control_dt"));
    const seconds = plannedSeconds();
    const q = new URLSearchParams({ population: val("population") || "", horizon: val("horizon") || "", knots: val("knots") || "1", control_dt: String(controlDt || 0.01) });
    if (seconds && controlDt > 0) q.set("steps", String(Math.max(1, Math.round(seconds / controlDt))));
    const mid = [...form.querySelectorAll("input[data-path]")].find((i) => /(^|\.)model_id$|^model\.id$/.test(i.dataset.path) && !i.disabled)?.value.trim();
    if (mid) q.set("model_id", mid);
    btn.disabled = true;
    out.textContent = "Timing a few planner steps…";
    try {
      const e = await api(`/new/experiment/estimate?${q}`);
      const rt = e.real_time_factor;
      const speed = rt > 1
        ? `${fmtNum(rt, 2)}× slower than real time: every step would miss its ${fmtNum(e.control_period_ms, 3)} ms deadline`
        : `fast enough for its ${fmtNum(e.control_period_ms, 3)} ms control period (${Math.round(rt * 100)} % of it)`;
      const wall = e.wall_s != null ? ` ${fmtNum(e.steps)} steps: about ${fmtDuration(e.wall_s)} of wall time (${fmtNum(seconds, 3)} s simulated).` : "";
      const ms = (v) => (v >= 100 ? fmtNum(Math.round(v)) : fmtNum(v, 3));
      out.textContent = `A step takes about ${ms(e.step_ms)} ms with ${e.model} (population ${e.population}, horizon ${e.horizon}): ${speed}.${wall}`;
      out.dataset.stepMs = String(e.step_ms);
    } catch (err) {
      out.textContent = `No estimate: ${err.message}`;
    } finally {
      btn.disabled = false;
    }
  });
}

/** The controller's model step dt must equal the chosen model's: filled from the model record, and a
 *  different value is refused at the field (the run would fail seconds later otherwise). */
let modelStep = null; // {id, dt} of the chosen model, or null (analytical model: any dt)

function modelDt() {
  // Enabled or not: the model may be one variant of a union (a recorded model), chosen later.
  const idInput = [...form.querySelectorAll("input[data-path]")].find((i) => /(^|\.)model_id$|^model\.id$/.test(i.dataset.path));
  if (!idInput) return;
  let asked = 0;
  const look = async () => {
    const n = ++asked;
    const raw = idInput.disabled ? "" : idInput.value.trim();
    modelStep = null;
    const dtInput = fieldNamed("dt", plannerPrefix());
    if (dtInput) checkModelDt(dtInput);
    if (!/^\d+$/.test(raw) || !dtInput) return;
    let dt = null;
    try {
      const rec = await api(`${API}/models/${raw}`);
      dt = findDt(rec);
      if (dt == null && rec.dataset_id != null) dt = findDt(await api(`${API}/datasets/${rec.dataset_id}`));
    } catch {
      return; // an unknown model: the server says so at model_id
    }
    if (n !== asked || dt == null) return;
    modelStep = { id: raw, dt };
    dtInput.value = String(dt);
    checkModelDt(dtInput);
    const hint = document.getElementById(`${dtInput.id}-hint`);
    if (hint) hint.dataset.model = `Filled from model ${raw}, which steps at ${dt} s.`;
    setError(dtInput.dataset.path, null);
  };
  idInput.addEventListener("change", look);
  form.querySelector('[data-variant="model"]')?.addEventListener("change", () => setTimeout(look, 0));
  idInput.addEventListener("input", () => {
    clearTimeout(idInput._t);
    idInput._t = setTimeout(look, 300);
  });
  const dtInput = fieldNamed("dt", plannerPrefix());
  dtInput?.addEventListener("input", () => checkModelDt(dtInput));
  if (idInput.value.trim()) look();
}

/** The model step of a model or dataset record: a "dt" in its params or metrics (at any depth), in s. */
function findDt(rec) {
  const seen = [rec?.params, rec?.metrics];
  while (seen.length) {
    const o = seen.shift();
    if (!o || typeof o !== "object") continue;
    if (Number.isFinite(Number(o.dt)) && Number(o.dt) > 0 && typeof o.dt !== "boolean") return Number(o.dt);
    for (const v of Object.values(o)) if (v && typeof v === "object" && !Array.isArray(v)) seen.push(v);
  }
  return null;
}

function checkModelDt(input) {
  if (!modelStep) {
    if (input.dataset.modelDt) {
      delete input.dataset.modelDt;
      input.setCustomValidity("");
    }
    return;
  }
  input.dataset.modelDt = String(modelStep.dt);
  const v = input.valueAsNumber;
  const bad = Number.isFinite(v) && Math.abs(v - modelStep.dt) > 1e-9 * Math.max(1, modelStep.dt);
  input.setCustomValidity(bad ? `Must be ${modelStep.dt} s: model ${modelStep.id} was trained with that step.` : "");
  if (!bad) setError(input.dataset.path, null);
}

/** ?dataset=3 fills a field named dataset, dataset_id or *.dataset_id. */
function prefill() {
  const params = new URLSearchParams(location.search);
  for (const [key, value] of params) {
    // A union that names a record by id (model: {kind: "record", id}): choose that variant, then fill its id.
    const kindSel = form.querySelector(`[data-variant="${CSS.escape(key)}"]`);
    if (kindSel && [...kindSel.options].some((o) => o.value === "record")) {
      kindSel.value = "record";
      kindSel.dispatchEvent(new Event("change"));
      const idInput = form.querySelector(`[data-path="${CSS.escape(`${key}.id`)}"]:not([disabled])`);
      if (idInput) {
        idInput.value = value;
        continue;
      }
    }
    const input =
      form.querySelector(`[data-path="${CSS.escape(key)}"]`) ||
      form.querySelector(`[data-path="${CSS.escape(`${key}_id`)}"]`) ||
      form.querySelector(`[data-path$=".${CSS.escape(`${key}_id`)}"]`);
    if (input) input.value = value;
  }
}

function checkBounds(input) {
  if (input.type !== "number") return;
  if (input.dataset.modelDt) return checkModelDt(input);
  const v = input.valueAsNumber;
  let msg = "";
  if (Number.isFinite(v)) {
    if (input.dataset.xmin !== undefined && !(v > Number(input.dataset.xmin))) msg = `Must be greater than ${input.dataset.xmin}.`;
    if (input.dataset.xmax !== undefined && !(v < Number(input.dataset.xmax))) msg = `Must be less than ${input.dataset.xmax}.`;
  }
  input.setCustomValidity(msg);
}

/** The error element of `path` (the visible one, where variants of a union repeat a name). */
function errorNode(path) {
  const nodes = [...form.querySelectorAll(`[data-error-for="${CSS.escape(path)}"]`)];
  return nodes.find((n) => !n.parentElement.closest("[hidden]")) || null;
}

function inputFor(path) {
  const nodes = [...form.querySelectorAll(`[data-path="${CSS.escape(path)}"]`)];
  return nodes.find((n) => !n.disabled) || null;
}

/** A server location as the form names it: "body.reference.sine.amplitude" → "reference.amplitude"; a
 *  model-level "Value error, runs: required ..." → the field "runs". */
function formPath(f) {
  let path = f.path;
  let msg = f.msg;
  const m = /^(?:Value error, )?([A-Za-z_][\w.]*): (.+)$/.exec(msg);
  if (m && (!path || errorNode(path ? `${path}.${m[1]}` : m[1]))) {
    path = path ? `${path}.${m[1]}` : m[1];
    msg = m[2];
  }
  for (const sel of form.querySelectorAll("[data-variant]")) {
    const pre = `${sel.dataset.variant}.${sel.value}.`;
    if (path.startsWith(pre)) path = sel.dataset.variant + "." + path.slice(pre.length);
  }
  return { path, msg };
}

function setError(path, msg) {
  const node = errorNode(path);
  const input = inputFor(path);
  if (node) {
    node.textContent = msg || "";
    node.hidden = !msg;
  }
  if (input) {
    if (msg) input.setAttribute("aria-invalid", "true");
    else input.removeAttribute("aria-invalid");
    input.closest(".field")?.classList.toggle("invalid", Boolean(msg));
  }
  return Boolean(node);
}

function clearErrors() {
  for (const node of form.querySelectorAll("[data-error-for]")) setError(node.dataset.errorFor, null);
  const box = document.getElementById("form-error");
  box.hidden = true;
  box.textContent = "";
}

function formError(msg) {
  const box = document.getElementById("form-error");
  box.textContent = msg;
  box.hidden = !msg;
}

/** The JSON body: dotted paths become nested objects; empty optional inputs are left out (server default). */
function collect() {
  const bodyObj = {};
  const problems = [];
  for (const input of form.querySelectorAll("[data-path]")) {
    if (input.disabled) continue;
    const path = input.dataset.path;
    const type = input.dataset.type;
    let value;
    if (type === "checkbox") value = input.checked;
    else if ((type === "integer" || type === "number") && input.value.trim() === "") {
      // Empty means "not set" only where the schema allows null; anywhere else it would silently become the
      // server's default (e.g. the paper's population of 1500), so it is refused here, at the field.
      if (input.hasAttribute("data-nullable")) continue;
      const dflt = input.dataset.default ? ` (the default is ${input.dataset.default})` : "";
      problems.push([path, `Enter a ${type === "integer" ? "whole number" : "number"}: this field cannot be left empty${dflt}.`]);
      continue;
    } else if (input.value.trim() === "") continue;
    else if (type === "list") {
      const parts = input.value.split(",").map((x) => x.trim()).filter(Boolean);
      value = input.dataset.item === "string" ? parts : parts.map(Number);
      if (value.some((x) => typeof x === "number" && !Number.isFinite(x))) {
        problems.push([path, "Must be numbers separated by commas."]);
        continue;
      }
    }
    else if (type === "integer") value = Number.parseInt(input.value, 10);
    else if (type === "number") value = Number(input.value);
    else if (type === "select") value = JSON.parse(input.value);
    else if (type === "json") {
      try {
        value = JSON.parse(input.value);
      } catch (err) {
        problems.push([path, `Not valid JSON: ${err.message}`]);
        continue;
      }
    } else value = input.value;
    const parts = path.split(".");
    let node = bodyObj;
    for (const p of parts.slice(0, -1)) node = node[p] ||= {};
    node[parts.at(-1)] = value;
  }
  for (const sel of form.querySelectorAll("[data-variant]")) {
    if (sel.closest(".off")) continue; // the variant's group is not set: it is not sent at all
    if (sel.closest("[data-variant-of][hidden]")) continue; // inside a variant that is not chosen (hardware's transport)
    let node = bodyObj;
    const parts = sel.dataset.variant.split(".");
    for (const p of parts) node = node[p] ||= {};
    node[sel.dataset.discriminator] = sel.value;
  }
  return { body: bodyObj, problems };
}

async function onSubmit(ev) {
  ev.preventDefault();
  clearErrors();
  // Browser-side checks first: nothing is sent while a field is invalid.
  let firstBad = null;
  for (const input of form.querySelectorAll("[data-path]")) {
    if (input.disabled) continue;
    checkBounds(input);
    if (!input.checkValidity()) {
      setError(input.dataset.path, input.validationMessage);
      firstBad ||= input;
    }
  }
  const { body, problems } = collect();
  for (const [path, msg] of problems) {
    setError(path, msg);
    firstBad ||= inputFor(path);
  }
  if (firstBad) {
    formError("Please correct the marked fields.");
    firstBad.focus();
    return;
  }
  const submit = document.getElementById("submit");
  submit.disabled = true;
  submit.textContent = "Starting…";
  try {
    const rec = await api(document.body.dataset.post, { method: "POST", body });
    const id = rec?.id ?? rec?.record?.id;
    location.assign(document.body.dataset.redirect.replace("{id}", encodeURIComponent(id)));
  } catch (err) {
    submit.disabled = false;
    submit.textContent = "Start";
    const fields = err instanceof ApiError ? err.fields : [];
    const unplaced = [];
    let first = null;
    for (const raw of fields) {
      // Show it at the field, or at the nearest enclosing group the form has.
      const f = formPath(raw);
      let path = f.path;
      while (path && !errorNode(path)) path = path.includes(".") ? path.slice(0, path.lastIndexOf(".")) : "";
      let rest = f.path.slice(path.length + 1);
      const input = path ? inputFor(path) : null;
      if (/^\d+$/.test(rest) && input?.dataset.type === "list") {
        const item = input.value.split(",").map((x) => x.trim()).filter(Boolean)[Number(rest)];
        rest = item !== undefined ? `“${item}”` : `item ${Number(rest) + 1}`;
      }
      if (path && setError(path, f.path === path ? f.msg : `${rest}: ${f.msg}`)) {
        first ||= inputFor(path) || errorNode(path);
      } else unplaced.push(`${f.path || "body"}: ${f.msg}`);
    }
    const summary = fields.length ? "The service refused some values; see the marked fields." : err.message;
    formError([summary, ...unplaced].join(" "));
    first?.focus?.();
  }
}
