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
    .catch((err) => {
      console.error(err);
      const box = document.createElement("p");
      box.className = "error-box";
      box.setAttribute("role", "alert");
      box.textContent = `This page failed to load: ${err.message || err}`;
      document.getElementById("main")?.prepend(box);
    });
}
