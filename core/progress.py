"""Progress reporting for long work: one event type that the CLI renders as a bar and the service streams."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ProgressEvent:
    """fraction: 0–1 of the whole task; eta_s: seconds left (None when unknown); metrics: e.g. epoch, loss."""

    fraction: float
    message: str = ""
    eta_s: float | None = None
    metrics: dict[str, float] = field(default_factory=dict)


ProgressCallback = Callable[[ProgressEvent], None]


class ProgressTracker:
    """Turns ``done / total`` counts into :class:`ProgressEvent`s with an ETA; ``callback`` may be None.

    ``span`` maps this task onto a sub-range of a parent's progress (e.g. (0.2, 0.5) for one stage of a pipeline).
    """

    def __init__(
        self, total: float, callback: ProgressCallback | None, span: tuple[float, float] = (0.0, 1.0)
    ) -> None:
        self.total = max(float(total), 1e-12)
        self.callback = callback
        self.span = span
        self.t0 = time.monotonic()

    def update(self, done: float, message: str = "", **metrics: float) -> None:
        if self.callback is None:
            return
        frac = min(max(done / self.total, 0.0), 1.0)
        elapsed = time.monotonic() - self.t0
        eta = elapsed * (1 - frac) / frac if frac > 0 else None
        lo, hi = self.span
        self.callback(ProgressEvent(lo + (hi - lo) * frac, message, eta, dict(metrics)))


def sub_callback(callback: ProgressCallback | None, lo: float, hi: float) -> ProgressCallback | None:
    """A callback that maps a child's 0–1 progress onto [lo, hi] of ``callback``'s."""
    if callback is None:
        return None
    parent = callback

    def cb(ev: ProgressEvent) -> None:
        # The child's ETA covers only its own stage; the parent's is unknown here, so none is passed on.
        parent(ProgressEvent(lo + (hi - lo) * ev.fraction, ev.message, None, ev.metrics))

    return cb
