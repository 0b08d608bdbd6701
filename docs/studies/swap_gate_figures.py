"""Each swap of adaptation runs: the gate's figures next to what the swap did (docs/learning.md, 24 Dec 2026).

Reads ``adapt.json`` of ``softmpc reproduce --adapt`` runs (the code since 31add18: four planner draws per swap) and
prints, per swap, the candidate's recent held-out error over the current model's (the gate's recent ratio), its
original-set error over the first model's (what ``original_bound`` bounds), and the paired next 1 s / 2 s in
expectation against the frozen model (``paired_mean_ratio``, ``paired_mean_ratio_long``), the failing swaps marked.

    python docs/studies/swap_gate_figures.py out/pr6_s0_default/adapt.json out/pr6_s0_i3/adapt.json ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(paths: list[str]) -> None:
    for path in paths:
        r = json.loads(Path(path).read_text())
        first = float(r["first_model_original_error"])
        margin = float(r["refit"]["margin"])
        decisions = {h["number"]: h["decision"] for h in r["refits"]}
        print(f"# {path} (first model's original-set error {first:.4f} rad, margin {margin:g})")
        print("candidate  swap at (s)  recent ratio  original / first  next 1 s  next 2 s")
        for s in r["swaps"]:
            d = decisions.get(s.get("candidate"))
            if d is None:  # an operator's swap: no gate decision
                continue
            one, two = s.get("paired_mean_ratio", float("nan")), s.get("paired_mean_ratio_long", float("nan"))
            flag = "  over the margin" if max(one, two) > 1.0 + margin else ""
            print(
                f"{s['candidate']:9d}  {s['t']:11.2f}  {d['candidate_recent'] / d['current_recent']:12.3f}  "
                f"{d['candidate_original'] / first:16.3f}  {one:8.3f}  {two:8.3f}{flag}"
            )


if __name__ == "__main__":
    main(sys.argv[1:])
