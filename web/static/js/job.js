// Watching a job: server-sent events (progress, log, status) with a polling fallback, so a badge never lies.
import { API, api, progressOf, TERMINAL } from "./api.js";

const POLL_MS = 5000;

/**
 * Follow job `id`. handlers: {onJob(job), onProgress({fraction, message, eta_s, metrics}), onLog(line),
 * onStatus(status, data), onStream(state: "live" | "reconnecting" | "polling" | "closed"), onDone(job)}.
 * Returns {stop()}.
 */
export function watchJob(id, handlers = {}) {
  let es = null;
  let stopped = false;
  let pollTimer = null;
  let done = false;
  let lastStatus = null;

  const h = {
    onJob() {},
    onProgress() {},
    onLog() {},
    onStatus() {},
    onStream() {},
    onDone() {},
    ...handlers,
  };

  function setStatus(status, data = {}) {
    if (!status || status === lastStatus) return;
    lastStatus = status;
    h.onStatus(status, data);
    if (TERMINAL.has(status)) finish();
  }

  async function refresh() {
    try {
      const job = await api(`${API}/jobs/${id}`);
      h.onJob(job);
      h.onProgress(progressOf(job));
      setStatus(job.status, job);
      return job;
    } catch (err) {
      h.onStream(`error: ${err.message}`);
      return null;
    }
  }

  async function finish() {
    if (done) return;
    done = true;
    if (es) es.close();
    es = null;
    clearInterval(pollTimer);
    h.onStream("closed");
    const job = await api(`${API}/jobs/${id}`).catch(() => null);
    if (job) {
      h.onJob(job);
      h.onProgress(progressOf(job));
    }
    h.onDone(job);
  }

  function handle(type, raw) {
    let data;
    try {
      data = JSON.parse(raw);
    } catch {
      data = { message: raw };
    }
    if (type === "message" && data && data.type) type = data.type;
    const payload = data && typeof data.data === "object" && data.data !== null ? data.data : data;
    if (type === "progress") h.onProgress(progressOf({ progress: payload.fraction ?? payload.progress, ...payload }));
    else if (type === "log") h.onLog(payload.line ?? payload.message ?? payload.text ?? JSON.stringify(payload), payload.level);
    else if (type === "status") {
      if (Number.isFinite(payload.progress)) h.onProgress(progressOf(payload));
      setStatus(payload.status, payload);
    }
  }

  function open() {
    if (stopped || done) return;
    es = new EventSource(`${API}/jobs/${id}/events`, { withCredentials: true });
    es.onopen = () => h.onStream("live");
    for (const type of ["progress", "log", "status", "message"]) {
      es.addEventListener(type, (ev) => handle(type, ev.data));
    }
    es.onerror = () => {
      if (done || stopped) return;
      // EventSource reconnects by itself (sending Last-Event-ID); meanwhile the poll keeps the badge honest.
      h.onStream(es && es.readyState === EventSource.CLOSED ? "polling" : "reconnecting");
      if (es && es.readyState === EventSource.CLOSED) {
        es = null;
        setTimeout(open, POLL_MS);
      }
    };
  }

  (async () => {
    const job = await refresh();
    if (job && TERMINAL.has(job.status)) return;
    open();
    // The stream may be quiet for long stretches; the poll catches a job the supervisor marked lost.
    pollTimer = setInterval(refresh, POLL_MS * 2);
  })();

  return {
    stop() {
      stopped = true;
      clearInterval(pollTimer);
      if (es) es.close();
    },
  };
}

/** Ask the service to cancel job `id` (graceful, then kill). */
export function cancelJob(id) {
  return api(`${API}/jobs/${id}/cancel`, { method: "POST" });
}
