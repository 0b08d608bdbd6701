"""The live model-error monitor (issue #17): predicted against measured over the last second, swaps marked.

Each frame's metrics carry ``model_error_1`` (the one-step error of the plan applied one model step ago) and
``model_error_h`` (the horizon-end error of the plan applied T model steps ago), both rad, and
``model_version`` (core/experiments/model_error.py, runner frames). :class:`ModelMonitor` keeps the frames of the
last :data:`WINDOW_S` seconds, shows their means and the newest swap in a markdown line, and plots both errors
over the last :data:`PLOT_S` seconds with every model swap drawn as a spike of the ``swap`` series.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

#: The monitor's averaging window (s of run time).
WINDOW_S = 1.0
#: The plot's window (s of run time).
PLOT_S = 20.0


def _num(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and math.isfinite(float(v)) else math.nan


class ModelMonitor:
    """Model errors of one panel's frames. ``gui``: a viser GUI API (the panel's); None keeps only the numbers."""

    def __init__(self, gui: Any | None = None) -> None:
        self.rows: deque[tuple[float, float, float, int]] = deque()
        self.swaps: list[tuple[float, int]] = []
        self._version: int | None = None
        self._last_t = -math.inf
        self._plotted_t = -math.inf
        self.md = self.plot = None
        if gui is not None:
            import viser

            with gui.add_folder("Model error (predicted vs measured)", expand_by_default=False):
                self.md = gui.add_markdown("No model errors yet.")
                series = (
                    viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label="one step", stroke="#1f77b4", width=2),
                    viser.uplot.Series(label="horizon end", stroke="#ff7f0e", width=2),
                    viser.uplot.Series(label="swap", stroke="#2ca02c", width=1),
                )
                nan2 = np.full(2, np.nan)
                self.plot = gui.add_uplot((np.array([0.0, PLOT_S]), nan2, nan2, nan2), series,
                                          title="model error (rad)", aspect=2.0)  # fmt: skip

    def on_frame(self, frame: dict[str, Any]) -> None:
        """Take one frame (a new run, recognised by its time going back, starts over)."""
        m = frame.get("metrics") or {}
        t = _num(frame.get("t"))
        if not math.isfinite(t):
            return
        if t < self._last_t:
            self.rows.clear()
            self.swaps.clear()
            self._version = None
        self._last_t = t
        version = int(m["model_version"]) if isinstance(m.get("model_version"), int | float) else 0
        if self._version is not None and version != self._version:
            self.swaps.append((t, version))
        self._version = version
        self.rows.append((t, _num(m.get("model_error_1")), _num(m.get("model_error_h")), version))
        while self.rows and self.rows[0][0] < t - PLOT_S:
            self.rows.popleft()
        self._show()

    def last_second(self) -> dict[str, float]:
        """Mean one-step and horizon-end errors (rad) over the last second (NaN where none is defined)."""
        if not self.rows:
            return {"one_step": math.nan, "horizon_end": math.nan}
        t_end = self.rows[-1][0]
        sel = [r for r in self.rows if r[0] >= t_end - WINDOW_S]
        out = {}
        for key, i in (("one_step", 1), ("horizon_end", 2)):
            vals = [r[i] for r in sel if math.isfinite(r[i])]
            out[key] = float(np.mean(vals)) if vals else math.nan
        return out

    def text(self) -> str:
        """The markdown line: the last second's means, the model version and the newest swap."""
        e = self.last_second()
        if not self.rows:
            return "No model errors yet."
        parts = [f"last {WINDOW_S:g} s: one step **{e['one_step']:.4f} rad**",
                 f"horizon end **{e['horizon_end']:.4f} rad**", f"model **v{self.rows[-1][3]}**"]  # fmt: skip
        if self.swaps:
            t, v = self.swaps[-1]
            parts.append(
                f"swapped to v{v} at t = {t:.2f} s ({len(self.swaps)} swap{'s' * (len(self.swaps) > 1)})"
            )
        return " · ".join(parts)

    def _show(self) -> None:
        if self.md is not None:
            self.md.content = self.text()
        t = self.rows[-1][0] if self.rows else 0.0
        if (
            self.plot is not None and len(self.rows) >= 2 and abs(t - self._plotted_t) >= 0.5
        ):  # 2 plots per run-s
            self._plotted_t = t
            arr = np.array([r[:3] for r in self.rows], dtype=np.float64)
            swap = np.full(len(arr), np.nan)
            for ts, _v in self.swaps:
                i = int(np.searchsorted(arr[:, 0], ts))
                if i < len(arr):
                    swap[i] = np.nanmax(arr[:, 1:3]) if np.isfinite(arr[:, 1:3]).any() else 0.0
            c = np.ascontiguousarray
            self.plot.data = (c(arr[:, 0]), c(arr[:, 1]), c(arr[:, 2]), c(swap))
