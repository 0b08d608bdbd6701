"""Study (24 Dec 2026): does a closed-loop check on the learned models predict which hot swaps hurt?

For every swap of a ``softmpc reproduce --adapt`` output folder, from the measured state the swap happened in and
on the run's reference for the next ``seconds``, the closed loop is run with the learned models as the plant
(:class:`core.learning.plant.LearnedPlant`: no rig, nothing a robot would not have) — the planner with the
swapped-in model, with the model it replaced and with the frozen model, each on the plant "swapped-in model" and
on the plant "replaced model", two planner seeds each — and compared with the swap's paired ratio from the rig
itself (``paired_mean_ratio``, docs/learning.md). Prints one JSON line per swap and writes them to ``--json``.

    PYTHONPATH=. .venv/bin/python docs/studies/swap_model_plant_check.py FOLDER[:FIRST_MODEL] [seconds] [--json F]

``FIRST_MODEL``: the run's first combined model, where the folder has none (``--combined`` runs).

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


if __name__ == "__main__":
    args = sys.argv[1:]
    jo = Path(args[args.index("--json") + 1]) if "--json" in args else None
    pos = [a for i, a in enumerate(args) if a != "--json" and (i == 0 or args[i - 1] != "--json")]
    main(pos[0], float(pos[1]) if len(pos) > 1 else 1.0, jo)
