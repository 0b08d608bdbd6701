"""Study (24 Dec 2026): does a closed-loop check on the learned models predict which hot swaps hurt?

For every swap of a ``softmpc reproduce --adapt`` output folder, from the measured state the swap happened in and
on the run's reference for the next ``seconds``, the closed loop is run with the learned models as the plant
(:class:`core.learning.plant.LearnedPlant`: no rig, nothing a robot would not have) — the planner with the
swapped-in model, with the model it replaced and with the frozen model, each on the plant "swapped-in model" and
on the plant "replaced model", two planner seeds each — and compared with the swap's paired ratio from the rig
itself (``paired_mean_ratio``, docs/learning.md). Prints one JSON line per swap and writes them to ``--json``.

    PYTHONPATH=. .venv/bin/python docs/studies/swap_model_plant_check.py FOLDER[:FIRST_MODEL] [seconds] [--json F]

``FIRST_MODEL``: the run's first combined model, where the folder has none (``--combined`` runs).

    PYTHONPATH=. .venv/bin/python docs/studies/swap_model_plant_check.py --summary F1.json F2.json ...

scores each figure over several folders' JSON files: the failing swaps it catches, the others it would reject.

The folder needs ``adapt.json``, ``timeseries/adapt_adaptive.csv`` and the accepted candidates under ``models/``.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import torch

from core.control.planners import make_planner
from core.experiments.presets import get_preset
from core.experiments.references import Reference, make_reference
from core.experiments.runner import run_closed_loop
from core.learning.loader import BundleModelRef, load_model
from core.learning.plant import LearnedPlant

MEASURED = ("p1_meas", "p2_meas", "p3_meas", "p4_meas", "du_meas", "dv_meas", "u_meas", "v_meas")


class Shifted(Reference):
    """The run's reference from ``t0`` on (run time t0 + t)."""

    kind = "shifted"

    def __init__(self, base: Reference, t0: float, duration: float) -> None:
        self.base, self.t0, self.duration = base, t0, duration

    def angles(self, t: np.ndarray) -> np.ndarray:
        return self.base.angles(np.asarray(t, dtype=float) + self.t0)


def main(arg: str, seconds: float, json_out: Path | None) -> None:
    torch.set_num_threads(1)
    folder_s, _, first = arg.partition(":")
    folder = Path(folder_s)
    d = json.loads((folder / "adapt.json").read_text())
    ref, p = make_reference(d["reference"]), get_preset(d["preset"])
    rows = list(csv.DictReader((folder / "timeseries" / "adapt_adaptive.csv").open()))
    x_meas = np.array([[float(r[k]) for k in MEASURED] for r in rows])

    def load(name: str) -> object:
        return load_model(BundleModelRef(path=str(folder / "models" / name)))

    frozen = load_model(BundleModelRef(path=first)) if first else load("combined")
    replaced, out = frozen, []
    for s in d["swaps"]:
        cand = load(f"refit_{s['candidate']}")
        planners, plants = (
            {"cand": cand, "base": replaced, "frozen": frozen},
            {"cand": cand, "base": replaced},
        )
        r = {
            "t": s["t"],
            "candidate": s["candidate"],
            "truth_ratio": s.get("paired_mean_ratio", s["paired_ratio"]),
        }
        for pn, plant_model in plants.items():
            for qn, planner_model in planners.items():
                errs = []
                for seed in (0, 1):
                    res = run_closed_loop(LearnedPlant(plant_model, seed=seed),
                                          make_planner(p.planner_for(seed), planner_model, "cpu"),
                                          Shifted(ref, s["t"], seconds), duration_s=seconds,
                                          control_dt=p.control_dt, x0=x_meas[int(s["step"])], seed=seed)  # fmt: skip
                    errs.append(float(res.metrics["mean_error"]))
                r[f"{qn}@{pn}"] = float(np.mean(errs))
        # the check's figure: the worst of the two plants, the swapped-in model's planner against the frozen one's
        r["robust_ratio"] = max(r["cand@cand"], r["cand@base"]) / max(r["frozen@cand"], r["frozen@base"])
        r["certainty_equivalent_ratio"] = r["cand@cand"] / r["frozen@cand"]
        print(json.dumps(r), flush=True)
        out.append(r)
        replaced = cand
    if json_out is not None:
        json_out.write_text(json.dumps(out, indent=1))


#: The figures the summary scores: each swap's check ratio, named.
FIGURES = {
    "robust (swapped-in vs frozen planner, the worse of the two plants)": lambda r: r["robust_ratio"],
    "certainty-equivalent (the swapped-in model as the plant)": lambda r: r["certainty_equivalent_ratio"],
    "the replaced model as the plant": lambda r: r["cand@base"] / r["frozen@base"],
    "swapped-in vs replaced planner, the worse plant": lambda r: (
        max(r["cand@cand"], r["cand@base"]) / max(r["base@cand"], r["base@base"])
    ),
}


def summary(paths: list[Path], margin: float = 0.05) -> None:
    """Over the JSON files of several folders: per figure, how many failing swaps (``truth_ratio``, the paired
    ratio in expectation, over 1 + margin) score over 1 + margin, and how many of the others do (false alarms)."""
    rows = [r for p in paths for r in json.loads(p.read_text())]
    fail = [r for r in rows if r["truth_ratio"] > 1 + margin]
    ok = [r for r in rows if r["truth_ratio"] <= 1 + margin]
    print(f"{len(rows)} swaps, {len(fail)} over the margin in expectation")
    for name, fig in FIGURES.items():
        caught = sum(fig(r) > 1 + margin for r in fail)
        alarms = sum(fig(r) > 1 + margin for r in ok)
        print(f"{name}: {caught} of {len(fail)} failing swaps caught, {alarms} of {len(ok)} others rejected")


if __name__ == "__main__":
    args = sys.argv[1:]
    if args and args[0] == "--summary":
        summary([Path(a) for a in args[1:]])
        sys.exit(0)
    jo = Path(args[args.index("--json") + 1]) if "--json" in args else None
    pos = [a for i, a in enumerate(args) if a != "--json" and (i == 0 or args[i - 1] != "--json")]
    main(pos[0], float(pos[1]) if len(pos) > 1 else 1.0, jo)
