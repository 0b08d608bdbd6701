"""torch's intra-op CPU threads for one block of work: the many small operations of a controller step run on one
thread, the large matrix products on all of them.

Why: on a CPU every parallel operation ends in a barrier; on a loaded machine (2 cores shared with other
processes) the barrier waits for a descheduled thread, which costs a scheduling quantum (milliseconds) per
operation. A small operation (a few thousand numbers, or a skinny product such as 1500 × 13 @ 13 × 512) does not
gain that back from a second thread; a large product does.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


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
