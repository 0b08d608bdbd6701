// The JSON API, as the pages see it. Same origin: the session cookie (set by /login) authenticates every call.
// Shapes the service returns are normalised here, in one place.

export const API = document.body.dataset.api || "/api/v1";

export class ApiError extends Error {
  constructor(status, problem) {
    super(problemMessage(problem) || `HTTP ${status}`);
    this.status = status;
    this.problem = problem || {};
  }
  /** [{path: "runs" | "signal.amplitude" | "", msg}] from a problem+json body. */
  get fields() {
    return problemFields(this.problem);
  }
}

export async function api(path, { method = "GET", body, signal } = {}) {
  const headers = { Accept: "application/json, application/problem+json" };
  const init = { method, headers, signal, credentials: "same-origin" };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const url = path.startsWith("/") ? path : `${API}/${path}`;
  let res;
  try {
    res = await fetch(url, init);
  } catch (err) {
    if (err.name === "AbortError") throw err;
    apiDown(true);
    throw new ApiError(0, { title: "The service cannot be reached", detail: String(err) });
  }
  apiDown(false);
  if (res.status === 401) {
    // The token session expired or was never made: log in again, then come back here.
    const next = location.pathname + location.search;
    location.assign(`/login?next=${encodeURIComponent(next)}`);
    throw new ApiError(401, { title: "Log in first" });
  }
  const type = res.headers.get("content-type") || "";
  const data = type.includes("json") ? await res.json().catch(() => null) : await res.text();
  if (!res.ok) throw new ApiError(res.status, typeof data === "object" ? data : { detail: data });
  return data;
}

function apiDown(down) {
  const el = document.getElementById("api-status");
  if (!el) return;
  el.textContent = down ? "Service unreachable" : "";
  el.classList.toggle("down", down);
}

/** The records of a list response (a bare array, or {items: [...]} and friends). */
export function items(resp) {
  if (Array.isArray(resp)) return resp;
  if (!resp || typeof resp !== "object") return [];
  for (const key of ["items", "data", "results", "records"]) if (Array.isArray(resp[key])) return resp[key];
  return [];
}

/** The total count of a list response, or null when it does not say. */
export function total(resp) {
  if (resp && typeof resp === "object" && !Array.isArray(resp)) {
    for (const key of ["total", "count"]) if (Number.isFinite(resp[key])) return resp[key];
  }
  return Array.isArray(resp) ? resp.length : null;
}

export function jobIdOf(rec) {
  return rec?.job_id ?? rec?.job?.id ?? null;
}

/** {fraction 0–1, message, eta_s} of a job (or of the progress payload of an SSE event). */
export function progressOf(job) {
  if (!job) return { fraction: 0, message: "", eta_s: null };
  const p = job.progress;
  if (p && typeof p === "object") {
    return { fraction: num(p.fraction, 0), message: p.message || "", eta_s: p.eta_s ?? null, metrics: p.metrics };
  }
  return {
    fraction: num(p ?? job.fraction, 0),
    message: job.message || "",
    eta_s: job.eta_s ?? null,
    metrics: job.metrics,
  };
}

function num(v, dflt) {
  const n = Number(v);
  return Number.isFinite(n) ? n : dflt;
}

export const TERMINAL = new Set(["succeeded", "failed", "cancelled", "lost"]);

// ---------------------------------------------------------------------------------------------- problems

function problemMessage(p) {
  if (!p || typeof p !== "object") return "";
  const detail = typeof p.detail === "string" ? p.detail : "";
  return [p.title, detail].filter(Boolean).join(": ");
}

/** Field errors of a problem+json (or FastAPI's default 422) body, with the "body" prefix dropped. */
export function problemFields(p) {
  if (!p || typeof p !== "object") return [];
  const lists = [p.errors, p.invalid_params, p.fields, Array.isArray(p.detail) ? p.detail : null];
  const out = [];
  for (const list of lists) {
    if (!Array.isArray(list)) continue;
    for (const e of list) {
      if (!e || typeof e !== "object") continue;
      let loc = e.loc ?? e.field ?? e.name ?? e.pointer ?? "";
      if (typeof loc === "string") {
        loc = loc.startsWith("/") ? loc.slice(1).split("/") : loc.split(".");
      }
      const parts = (Array.isArray(loc) ? loc : [loc]).map(String).filter((s) => s !== "");
      if (parts[0] === "body") parts.shift();
      out.push({ path: parts.join("."), msg: e.msg ?? e.message ?? e.reason ?? e.detail ?? "invalid" });
    }
    if (out.length) break;
  }
  return out;
}
