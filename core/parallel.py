"""torch's intra-op CPU threads for one block of work: the many small operations of a controller step run on one
thread, the large matrix products on all of them.

Why: on a CPU every parallel operation ends in a barrier; on a loaded machine (2 cores shared with other
processes) the barrier waits for a descheduled thread, which costs a scheduling quantum (milliseconds) per
operation. A small operation (a few thousand numbers, or a skinny product such as 1500 × 13 @ 13 × 512) does not
gain that back from a second thread; a large product does.

:func:`flush_denormals`: subnormal floats (|x| < 1.2e-38 in float32) cost x86 cores 10–100× a normal number's
time per operation. A planner whose rollouts drift into them ran its generations 5× slower (78–86 ms against 17 ms
at the quick preset's size, a real-time run stopped by its stale-plan bound: docs/realtime.md), so the processes
and threads that plan flush them to zero.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import ParamSpec, TypeVar

import torch

P = ParamSpec("P")
R = TypeVar("R")


def flush_denormals() -> bool:
    """Flush subnormal floats to zero (FTZ) and read subnormal inputs as zero (DAZ) on the calling thread, and on
    every thread it starts afterwards (a new thread inherits its creator's floating-point environment). Changes
    results only below the smallest normal number (1.2e-38 in float32, 2.2e-308 in float64). Idempotent; returns
    False where the CPU has no such mode (then nothing changes)."""
    return bool(torch.set_flush_denormal(True))


def flushing_denormals() -> bool:
    """Whether the calling thread flushes subnormal floats (a subnormal float32 input reads as zero)."""
    return float((torch.tensor([1e-39], dtype=torch.float32) * 1.0).item()) == 0.0


@contextmanager
def denormals_flushed() -> Iterator[bool]:
    """:func:`flush_denormals` inside the block (and on the threads started in it), the calling thread's mode
    restored after: a library call leaves its caller's floating-point environment as it found it (hypothesis,
    for one, refuses to draw floats on a thread that flushes). Yields whether flushing is on."""
    was = flushing_denormals()
    on = flush_denormals()
    try:
        yield on
    finally:
        if on and not was:
            torch.set_flush_denormal(False)


def with_denormals_flushed(fn: Callable[P, R]) -> Callable[P, R]:
    """``fn`` run inside :func:`denormals_flushed`."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with denormals_flushed():
            return fn(*args, **kwargs)

    return wrapper


@contextmanager
def intra_op_threads(n: int | None) -> Iterator[None]:
    """torch's intra-op CPU threads set to ``n`` inside the block and restored after (None or the current number:
    left as they are). Setting them costs well under a microsecond."""
    if n is None or n == torch.get_num_threads():
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
