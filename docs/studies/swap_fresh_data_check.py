"""Study (25 Dec 2026): do the models' errors on data neither trained on tell the hot swaps that hurt?

For every swap of ``softmpc reproduce --adapt`` output folders, two checks a robot allows (measured data only):

- **before the swap**: the candidate against the model it replaces, on the steps measured between the refit's
  request and the swap (under the current model's control, in no training or hold-out set), with the gate's
  measure (``core.learning.refit.gate_error``) at horizons 2, 1, 0.5 and 0.1 s;
- **after the swap**: the swapped-in model against the replaced one, on the steps measured under the swapped-in
  model's control (what a probation sees), as 1-, 5- and 25-step open-loop angle errors over the next 0.2–1 s.

Each ratio is candidate / replaced. A swap "fails" when its paired ratio in expectation over the next 1 s or 2 s
(``paired_mean_ratio``, ``paired_mean_ratio_long``) is over 1 + the gate's margin. Prints one line per swap and,
per figure, the failing swaps' values and how many of the other swaps score at least the smallest of them.

    PYTHONPATH=. .venv/bin/python docs/studies/swap_fresh_data_check.py FOLDER[:FIRST_MODEL] ...

``FIRST_MODEL``: the run's first combined model, where the folder has none (``--combined`` runs).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from core.data.format import Run
from core.learning.loader import BundleModelRef, load_model
from core.learning.refit import gate_error

MEASURED = ("p1_meas", "p2_meas", "p3_meas", "p4_meas", "du_meas", "dv_meas", "u_meas", "v_meas")
COMMAND = ("p_ref1", "p_ref2", "p_ref3", "p_ref4")
BEFORE = (2.0, 1.0, 0.5, 0.1)  # gate horizons (s)
AFTER = ((10, 1), (25, 1), (50, 1), (25, 5), (50, 5), (50, 25))  # (rows after the swap, open-loop steps)


def open_loop(model: Any, x: np.ndarray, u: np.ndarray, k0: int, k1: int, n: int) -> float:
    """Mean angle error (rad) of the n-step open-loop predictions from rows k0 … k1 − n (measured states)."""
    k1 = min(k1, len(x) - 1)
    starts = np.arange(k0, max(k0 + 1, k1 - n + 1))
    xs = torch.as_tensor(x[starts], dtype=torch.float32)
    with torch.no_grad():
        for i in range(n):
            xs = model.step(xs, torch.as_tensor(u[starts + i], dtype=torch.float32))
    return float(np.mean(np.linalg.norm(xs.numpy()[:, 6:8] - x[starts + n][:, 6:8], axis=1)))


def main(args: list[str]) -> None:
    torch.set_num_threads(1)
    rows_out: list[tuple[bool, list[float]]] = []
    for arg in args:
        folder_s, _, first = arg.partition(":")
        folder = Path(folder_s)
        d = json.loads((folder / "adapt.json").read_text())
        rows = list(csv.DictReader((folder / "timeseries" / "adapt_adaptive.csv").open()))
        t = np.array([float(r["t"]) for r in rows])
        x = np.array([[float(r[k]) for k in MEASURED] for r in rows])
        u = np.array([[float(r[k]) for k in COMMAND] for r in rows])
        current = load_model(BundleModelRef(path=first or str(folder / "models" / "combined")))
        requests = {h["number"]: h for h in d["refits"]}
        margin = float(d["refit"]["margin"])
        print(f"# {folder}: swap at (s), next 1 s / 2 s, before (2/1/0.5/0.1 s), after (" +
              ", ".join(f"{w * 0.02:g} s {n}-step" for w, n in AFTER) + ")")  # fmt: skip
        for s in d["swaps"]:
            if s.get("candidate") is None:  # an operator's swap
                continue
            cand = load_model(BundleModelRef(path=str(folder / "models" / f"refit_{s['candidate']}")))
            k0, k = int(np.searchsorted(t, requests[s["candidate"]]["t_request"] - 1e-6)), int(s["step"])
            fresh = Run(t[k0:k] - t[k0], u[k0:k], x[k0:k], None, "since the request")
            before = [gate_error(cand, [fresh], h) / gate_error(current, [fresh], h) for h in BEFORE]
            after = [open_loop(cand, x, u, k, k + w + n, n) / open_loop(current, x, u, k, k + w + n, n)
                     for w, n in AFTER]  # fmt: skip
            one, two = s.get("paired_mean_ratio", np.nan), s.get("paired_mean_ratio_long", np.nan)
            fail = max(one, two) > 1.0 + margin
            rows_out.append((fail, before + after))
            print(f"{s['t']:7.2f}  {one:.3f} / {two:.3f}  " + " ".join(f"{v:.3f}" for v in before) + "  " +
                  " ".join(f"{v:.3f}" for v in after) + ("  over the margin" if fail else ""), flush=True)  # fmt: skip
            current = cand
    names = [f"before, {h:g} s" for h in BEFORE] + [f"after, {w * 0.02:g} s {n}-step" for w, n in AFTER]
    for j, name in enumerate(names):
        bad = sorted(v[j] for f, v in rows_out if f)
        good = [v[j] for f, v in rows_out if not f]
        if bad:
            print(f"{name}: failing {', '.join(f'{b:.2f}' for b in bad)}; others at least the smallest: "
                  f"{sum(g >= bad[0] for g in good)} of {len(good)}; others over 1: {sum(g > 1 for g in good)}")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
