// The experiment page's model-error plot (issue #17): the applied plan's one-step and horizon-end error against
// the measured angles (columns model_error_1, model_error_h, rad; core/experiments/model_error.py), with every
// model swap (a change of the model_version column) marked. Loaded by experiments_detail.html with one line.
import { api } from "./api.js";
import { columns, lineChart } from "./plots.js";

const box = document.getElementById("model-error");
const collection = document.body.dataset.collection;
const id = document.body.dataset.record;

/** Swap markers: the times where model_version rises, labelled with the new version. */
export function swapMarkers(t, version) {
  const out = [];
  for (let i = 1; i < (version?.length || 0); i++) {
    if (Number(version[i]) !== Number(version[i - 1])) out.push({ x: Number(t[i]), label: `model v${version[i]}` });
  }
  return out;
}

/** Whether the record has its time series yet (a running experiment has none; asking for it would be a 404). */
async function hasSeries() {
  try {
    const resp = await api(`${collection}/${id}/artifacts`);
    const list = Array.isArray(resp) ? resp : resp?.items || resp?.artifacts || [];
    return list.some((a) => (typeof a === "string" ? a : a.name) === "timeseries.parquet");
  } catch {
    return false;
  }
}

async function load(attempt = 0) {
  let cols;
  try {
    if (!(await hasSeries())) throw new Error("no time series yet");
    cols = columns(await api(`${collection}/${id}/timeseries?format=json`));
  } catch {
    if (attempt < 360) setTimeout(() => load(attempt + 1), 10000); // a running experiment has no time series yet
    return;
  }
  if (!cols.t?.length || !cols.model_error_1) {
    box.replaceChildren(Object.assign(document.createElement("p"), { className: "muted", textContent: "Not recorded for this run." }));
    return;
  }
  const num = (a) => a.map((v) => (v == null || Number.isNaN(Number(v)) ? null : Number(v)));
  const markers = swapMarkers(cols.t, cols.model_version);
  box.replaceChildren();
  lineChart(box, {
    title: `Model error: predicted vs measured angles${markers.length ? ` (${markers.length} model swap${markers.length > 1 ? "s" : ""})` : ""}`,
    xlabel: "t (s)",
    ylabel: "error (rad)",
    x: cols.t.map(Number),
    series: [
      { label: "one step ahead", data: num(cols.model_error_1) },
      { label: "at the horizon's end", data: num(cols.model_error_h) },
    ],
    markers,
  });
}

if (box && collection && id) load();
