// Entry point: each page's module, chosen by <body data-page>.
const pages = {
  overview: () => import("./overview.js"),
  list: () => import("./list.js"),
  detail: () => import("./detail.js"),
  compare: () => import("./compare.js"),
  form: () => import("./form.js"),
};

const page = document.body.dataset.page;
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

// The e-stop in the header, on every page: POST /api/v1/estop vents every hardware run at once.
const estop = document.getElementById("estop");
if (estop) {
  estop.addEventListener("click", async () => {
    const status = document.getElementById("estop-status");
    estop.disabled = true;
    try {
      const { api } = await import("./api.js");
      const res = await api("estop", { method: "POST", body: { reason: "e-stop from the dashboard" } });
      const n = (res.runs || []).length;
      const acked = (res.runs || []).filter((r) => r.acknowledged).length;
      status.textContent = n ? `E-stop sent: ${acked}/${n} hardware runs confirmed vented` : "E-stop sent: no hardware run is active";
    } catch (err) {
      status.textContent = `E-stop failed: ${err.message || err}`;
    } finally {
      estop.disabled = false;
    }
  });
}
