"""Geometry of the dashboard's inline SVG charts of a sweep (scatter per hyper-parameter, parallel coordinates),
from the same detail the REST API gives (:func:`app.api.routes.scale.sweep_detail`). Views only: no API here."""

from __future__ import annotations

import math
from typing import Any


def scatter(
    points: list[tuple[Any, float, bool, int]],
    *,
    width: float = 220.0,
    height: float = 150.0,
    pad: float = 28.0,
    log_x: bool = False,
) -> dict[str, Any]:
    """Geometry of one hyper-parameter-vs-objective scatter as an inline SVG draws it.

    ``points``: (hyper-parameter value, objective, is best, model id). Numeric values go on a linear (or log)
    axis, others on evenly spaced categories. Returns ``{"dots": [{x, y, best, id, label}], "x_ticks",
    "y_ticks", width, height}`` in SVG user units (y grows downwards).
    """
    pts = [p for p in points if p[1] is not None and math.isfinite(p[1])]
    numeric = all(isinstance(p[0], int | float) and not isinstance(p[0], bool) for p in pts)
    if numeric:
        xs = [math.log10(float(p[0])) if log_x and float(p[0]) > 0 else float(p[0]) for p in pts]
        cats: list[Any] = []
    else:
        cats = sorted({str(p[0]) for p in pts})
        xs = [float(cats.index(str(p[0]))) for p in pts]
    ys = [float(p[1]) for p in pts]

    def span(v: list[float], margin: float) -> tuple[float, float]:
        lo, hi = (min(v), max(v)) if v else (0.0, 1.0)
        if hi - lo < 1e-12:
            lo, hi = lo - 0.5, hi + 0.5
        d = (hi - lo) * margin
        return lo - d, hi + d

    x0, x1 = span(xs, 0.08) if numeric else (-0.5, max(len(cats) - 0.5, 0.5))
    y0, y1 = span(ys, 0.08)

    def px(x: float) -> float:
        return pad + (x - x0) / (x1 - x0) * (width - 1.5 * pad)

    def py(y: float) -> float:
        return height - pad + -(y - y0) / (y1 - y0) * (height - 1.5 * pad)

    dots = [
        {"x": round(px(x), 2), "y": round(py(y), 2), "best": p[2], "id": p[3],
         "label": f"{p[0]} → {p[1]:.4g} (model {p[3]})"}
        for x, y, p in zip(xs, ys, pts, strict=True)
    ]  # fmt: skip
    if numeric:
        lo, hi = (min(xs), max(xs)) if xs else (0.0, 1.0)
        x_ticks = [
            {"x": round(px(v), 2), "text": f"{10**v:.2g}" if log_x else f"{v:.3g}"}
            for v in ((lo, hi) if hi > lo else (lo,))
        ]
    else:
        x_ticks = [{"x": round(px(float(i)), 2), "text": c} for i, c in enumerate(cats)]
    y_lo, y_hi = (min(ys), max(ys)) if ys else (0.0, 1.0)
    y_ticks = [{"y": round(py(v), 2), "text": f"{v:.3g}"} for v in ((y_lo, y_hi) if y_hi > y_lo else (y_lo,))]
    return {"dots": dots, "x_ticks": x_ticks, "y_ticks": y_ticks, "width": width, "height": height,
            "pad": pad}  # fmt: skip


def sweep_plots(detail: dict[str, Any]) -> list[dict[str, Any]]:
    """One scatter per hyper-parameter (learning rate on a log axis) of the scored trials."""
    from core.experiments.sweep import SEARCH_SPACE

    out = []
    for name in detail["hyper_parameters"]:
        pts = [
            (t["params"].get(name), t["objective"], t["best"], t["model_id"])
            for t in detail["trials"]
            if t["objective"] is not None and t["params"].get(name) is not None
        ]
        log_x = SEARCH_SPACE.get(name, ("",))[0] == "loguniform"
        out.append({"name": name, "log": log_x, **scatter(pts, log_x=log_x)})
    return out


#: The trials table's orders (?sort= on the dashboard's sweep page).
TRIAL_SORTS = ("objective", "-objective", "model_id", "-model_id", "status")


def sort_trials(trials: list[dict[str, Any]], sort: str) -> list[dict[str, Any]]:
    """``trials`` in the order ``sort`` names (unscored trials always last); unknown orders: by objective."""
    key = sort.lstrip("-")
    if sort not in TRIAL_SORTS or key == "objective":
        scored = sorted((t for t in trials if t["objective"] is not None), key=lambda t: t["objective"],
                        reverse=sort == "-objective")  # fmt: skip
        return scored + [t for t in trials if t["objective"] is None]
    return sorted(trials, key=lambda t: str(t[key]) if key == "status" else t[key], reverse=sort[0] == "-")


def _axis_values(values: list[Any], log: bool) -> tuple[list[float], list[dict[str, Any]]]:
    """Values mapped to [0, 1] on one axis (numbers by min–max, log10 if ``log``; others as categories) and the
    axis' ticks (position 0..1, text)."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        xs = [math.log10(float(v)) if log and float(v) > 0 else float(v) for v in values]
        lo, hi = min(xs), max(xs)
        d = hi - lo if hi - lo > 1e-12 else 1.0
        ticks = [{"pos": 0.0, "text": f"{10**lo:.2g}" if log else f"{lo:.3g}"}]
        if hi > lo:
            ticks.append({"pos": 1.0, "text": f"{10**hi:.2g}" if log else f"{hi:.3g}"})
        return [(x - lo) / d if hi > lo else 0.5 for x in xs], ticks
    cats = sorted({str(v) for v in values})
    n = max(len(cats) - 1, 1)
    pos = {c: (i / n if len(cats) > 1 else 0.5) for i, c in enumerate(cats)}
    return [pos[str(v)] for v in values], [{"pos": pos[c], "text": c} for c in cats]


def parallel_coordinates(
    detail: dict[str, Any], *, width: float = 760.0, height: float = 240.0, pad: float = 34.0
) -> dict[str, Any]:
    """Geometry of a parallel-coordinates SVG: one vertical axis per hyper-parameter and the objective, one
    polyline per scored trial (``best`` flags the sweep's best). Empty ``lines`` when no trial is scored."""
    from core.experiments.sweep import SEARCH_SPACE

    trials = [
        t for t in detail["trials"]
        if t["objective"] is not None and all(t["params"].get(h) is not None for h in detail["hyper_parameters"])
    ]  # fmt: skip
    names = [*detail["hyper_parameters"], "objective"]
    if not trials:
        return {"axes": [], "lines": [], "width": width, "height": height}
    step = (width - 2 * pad) / max(len(names) - 1, 1)
    axes, cols = [], []
    for i, name in enumerate(names):
        values = [t["objective"] if name == "objective" else t["params"][name] for t in trials]
        log = SEARCH_SPACE.get(name, ("",))[0] == "loguniform"
        pos, ticks = _axis_values(values, log)
        x = round(pad + i * step, 2)

        def y(p: float) -> float:
            return round(height - pad - p * (height - 2 * pad), 2)

        axes.append({"name": name, "x": x, "top": y(1.0), "bottom": y(0.0),
                     "ticks": [{"y": y(t["pos"]), "text": t["text"]} for t in ticks]})  # fmt: skip
        cols.append([(x, y(p)) for p in pos])
    lines = [
        {"points": " ".join(f"{c[k][0]},{c[k][1]}" for c in cols), "best": t["best"], "id": t["model_id"]}
        for k, t in enumerate(trials)
    ]
    lines.sort(key=lambda ln: ln["best"])  # the best drawn last, on top
    return {"axes": axes, "lines": lines, "width": width, "height": height}
