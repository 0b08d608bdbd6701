"""Dataset presets: (runs, duration in s) per plant kind.

- ``paper``: the paper's data — 12 × 250 s analytical (3 M samples at 1 kHz), 7 × 90 s rig (630 k samples).
- ``quick``: sized for the quick pipeline (12 min of analytical data, as a prototype used for N_sim on a CPU;
  4 × 60 s of rig data for N_err).
- ``smoke``: seconds, for tests and CI.
"""

from __future__ import annotations

from typing import Literal

#: The preset names, everywhere (datasets, training, planners, reproduce, the API): see core.experiments.presets.
PresetName = Literal["smoke", "quick", "paper"]

DATASET_PRESETS: dict[str, dict[str, tuple[int, float]]] = {
    "smoke": {"analytical": (2, 4.0), "rig": (2, 4.0)},
    "quick": {"analytical": (6, 120.0), "rig": (4, 60.0)},
    "paper": {"analytical": (12, 250.0), "rig": (7, 90.0)},
}


def preset_size(preset: str, plant: str) -> tuple[int, float]:
    """(runs, duration_s) of ``preset`` for plant kind ``plant`` ("analytical" or "rig")."""
    if preset not in DATASET_PRESETS:
        raise KeyError(f"preset: unknown preset {preset!r} (one of {', '.join(DATASET_PRESETS)})")
    sizes = DATASET_PRESETS[preset]
    if plant not in sizes:
        raise KeyError(f"plant: no dataset preset for plant {plant!r} (one of {', '.join(sizes)})")
    return sizes[plant]
