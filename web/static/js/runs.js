// What the runs table (list.js) and compare (compare.js) share: flattened parameters and metrics, a run's
// stable colour, and turning a picker's text into the API's search syntax (docs/api.md, "Search").

/** Colour-vision-friendly palette: Okabe–Ito (without yellow and black) and Paul Tol's muted extras. */
export const RUN_COLORS = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#882255", "#999933", "#332288", "#117733", "#44AA99", "#AA4499"];

/** A run's colour, from a stable hash of its type and id: the same whatever else is selected. */
export function runColor(id, type = "experiment") {
  const s = `${type}:${id}`;
  let h = 2166136261; // FNV-1a
  for (let i = 0; i < s.length; i++) {
    h ^= s.charCodeAt(i);
    h = Math.imul(h, 16777619) >>> 0;
  }
  return RUN_COLORS[h % RUN_COLORS.length];
}

/** {dotted path: value} of the scalars and arrays in `obj` ("planner.population": 48); arrays are leaves. */
export function flatten(obj, prefix = "", out = {}) {
  if (!obj || typeof obj !== "object" || Array.isArray(obj)) return out;
  for (const [k, v] of Object.entries(obj)) {
    const path = prefix ? `${prefix}.${k}` : k;
    if (v && typeof v === "object" && !Array.isArray(v)) flatten(v, path, out);
    else out[path] = v;
  }
  return out;
}

/** The fields of a record as the search names them: {"params.planner.population": 48, "metrics.itae": 0.3}. */
export function fieldsOf(rec) {
  const out = {};
  for (const [k, v] of Object.entries(flatten(rec?.params || {}))) out[`params.${k}`] = v;
  const metrics = { ...(rec?.metrics || {}) };
  delete metrics.null_reasons;
  for (const [k, v] of Object.entries(flatten(metrics))) out[`metrics.${k}`] = v;
  return out;
}

/** The value of a search field on a record: params.* / metrics.* (flattened) or attributes.<column>. */
export function valueOf(rec, field) {
  if (field.startsWith("attributes.")) return rec?.[field.slice("attributes.".length)];
  return fieldsOf(rec)[field];
}

/** A search clause's literal: numbers as they are, text quoted. */
export function literal(v) {
  if (typeof v === "number" && Number.isFinite(v)) return String(v);
  if (typeof v === "boolean") return String(v);
  const s = String(v ?? "");
  if (!s.includes("'")) return `'${s}'`;
  if (!s.includes('"')) return `"${s}"`;
  return `'${s.replace(/'/g, "")}'`;
}

/** Text typed into a search box: the search syntax as it is, or (no operator in it) a name search. */
export function toFilter(text) {
  const t = (text || "").trim();
  if (!t) return "";
  if (/[=<>]|\s(i?like|is)\s/i.test(t)) return t;
  return `attributes.name ilike ${literal(`%${t}%`)}`;
}

/** Clauses joined by "and", empty ones left out. */
export function andFilters(...parts) {
  return parts.map((p) => (p || "").trim()).filter(Boolean).join(" and ");
}

/** Display of a cell value: numbers compactly, arrays and objects as JSON, text as is. */
export function show(v, fmtNum) {
  if (v === null || v === undefined || v === "") return "–";
  if (typeof v === "number") return fmtNum(v);
  if (typeof v === "boolean") return v ? "true" : "false";
  if (typeof v === "object") return JSON.stringify(v);
  return String(v);
}

/** localStorage as JSON, tolerant of a browser that refuses it (private mode) or of old values. */
export function remember(key, value) {
  try {
    localStorage.setItem(key, JSON.stringify(value));
  } catch {
    /* not remembered */
  }
}

export function recall(key, fallback) {
  try {
    const raw = localStorage.getItem(key);
    return raw === null ? fallback : JSON.parse(raw);
  } catch {
    return fallback;
  }
}
