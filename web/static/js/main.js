// Entry point: each page's module, chosen by <body data-page>.
const pages = {
  overview: () => import("./overview.js"),
  list: () => import("./list.js"),
  detail: () => import("./detail.js"),
  compare: () => import("./compare.js"),
  form: () => import("./form.js"),
};

const page = document.body.dataset.page;
if (!pages[page]) document.body.dataset.ready = "true"; // a page without a script (e.g. "not found")
if (pages[page]) {
  pages[page]()
    .then((m) => m.init())
    .then(() => {
      document.body.dataset.ready = "true"; // the page's script is wired up (tests and tools wait for this)
    })
    .catch((err) => {
      console.error(err);
      const box = document.createElement("p");
      box.className = "error-box";
      box.setAttribute("role", "alert");
      box.textContent = `This page failed to load: ${err.message || err}`;
      document.getElementById("main")?.prepend(box);
    });
}

// The e-stop in the header, on every page: POST /api/v1/estop vents every hardware run and cancels every
// simulated experiment at once. What it stopped is said in a banner under the header (never inside it, so the
// navigation keeps its one line).
const estop = document.getElementById("estop");
if (estop) {
  estop.addEventListener("click", async () => {
    const banner = document.getElementById("estop-status");
    const say = (text, failed = false) => {
      banner.replaceChildren(text);
      banner.classList.toggle("failed", failed);
      banner.hidden = false;
    };
    estop.disabled = true;
    try {
      const { api } = await import("./api.js");
      const res = await api("estop", { method: "POST", body: { reason: "e-stop from the dashboard" } });
      say(estopSummary(res));
    } catch (err) {
      say(`E-stop failed: ${err.message || err}`, true);
    } finally {
      estop.disabled = false;
    }
  });
}

/** What an e-stop answer says it stopped, in words. */
export function estopSummary(res) {
  const runs = res.runs || [];
  const cancelled = res.cancelled || [];
  const parts = [];
  if (runs.length) {
    const acked = runs.filter((r) => r.acknowledged).length;
    parts.push(`vented ${runs.length} hardware run${runs.length > 1 ? "s" : ""} (${acked} confirmed)`);
  }
  if (cancelled.length) {
    const names = cancelled.map((c) => `${c.name}${c.was === "queued" ? " (queued)" : ""}`);
    parts.push(`cancelled ${cancelled.length} simulated experiment${cancelled.length > 1 ? "s" : ""}: ${names.join(", ")}`);
  }
  return parts.length ? `E-stop: ${parts.join("; ")}.` : "E-stop: nothing was running (no hardware run, no experiment).";
}
