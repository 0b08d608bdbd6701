"""The control figures' legends sit outside the axes: a sine filling the plot is never hidden (#18 item 11)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest


def test_the_sine_figures_legend_is_above_the_curves_not_over_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import core.experiments.figures as figures

    t = np.linspace(0, 10, 500)
    sine = np.stack([0.6 * np.sin(t), 0.6 * np.cos(t)], axis=1)
    res = SimpleNamespace(t=t, ref=sine, q=0.9 * sine)
    closed: list[Any] = []
    monkeypatch.setattr(figures.plt, "close", closed.append)
    paths = figures.write_figures({"rig_combined_sine": res, "rig_combined_sine_preview": res}, tmp_path)  # type: ignore[dict-item]
    assert [p.name for p in paths] == ["figure13_sine.png"]
    fig = closed[0]
    renderer = fig.canvas.get_renderer()
    top = fig.axes[0]
    legend = top.get_legend()
    assert legend is not None and len(legend.get_texts()) == 3  # reference + both runs
    box, axes_box = legend.get_window_extent(renderer), top.get_window_extent(renderer)
    assert box.y0 >= axes_box.y1 - 1, "the legend overlaps the plotting area"
    monkeypatch.undo()
    figures.plt.close("all")
