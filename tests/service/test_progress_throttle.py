"""The worker's progress throttle: a few events per second, but never the first of a training stage or the last."""

from __future__ import annotations

import itertools

from app.jobs.worker import PROGRESS_MIN_INTERVAL_S, ProgressThrottle
from core.progress import ProgressEvent


def _batch(fraction: float, epoch: int, stage: int) -> ProgressEvent:
    return ProgressEvent(
        fraction, f"stage {stage}/2 n=3 epoch {epoch}", None, {"epoch": epoch, "stage": stage}
    )


def test_a_fast_stream_keeps_one_event_per_interval_and_the_first_of_each_stage_and_the_last() -> None:
    """1000 events 1 ms apart (1 s): stage 2 starts at the 400th; the interval alone would drop it."""
    throttle = ProgressThrottle()
    sent = []
    for i in range(1000):
        stage = 1 if i < 400 else 2
        ev = _batch((i + 1) / 1000, epoch=1 + i // 100, stage=stage)
        if throttle.admit(ev, now=100.0 + i * 1e-3):
            sent.append(i)
    assert 399 not in sent and 400 in sent  # the first event of stage 2, 149 ms after the last one sent
    assert sent[0] == 0 and sent[-1] == 999  # the first and the last (fraction 1)
    gaps = [b - a for a, b in itertools.pairwise(sent) if b not in (400, 999)]
    assert gaps and min(gaps) >= round(PROGRESS_MIN_INTERVAL_S / 1e-3) - 1
    assert len(sent) <= 1 + 1 / PROGRESS_MIN_INTERVAL_S + 2


def test_events_without_a_stage_follow_the_interval_only() -> None:
    throttle = ProgressThrottle(min_interval_s=1.0)
    ev = ProgressEvent(0.5, "rolling out", None, {"step": 3.0})
    assert throttle.admit(ev, now=10.0)
    assert not throttle.admit(ev, now=10.5)
    assert throttle.admit(ev, now=11.0)
    # a stage seen once is not new again when an event without one comes between
    assert throttle.admit(_batch(0.6, 1, 1), now=11.1)
    assert not throttle.admit(ev, now=11.2)
    assert not throttle.admit(_batch(0.7, 1, 1), now=11.3)
    assert throttle.admit(_batch(0.8, 2, 2), now=11.4)
