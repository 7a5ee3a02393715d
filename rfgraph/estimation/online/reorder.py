"""The reorder buffer: records wait until the newest stamp is ``window_s`` past them.

Records may arrive out of order within the window; they leave in stamp order, a PosePrior
before an Odometry before any measurement at the same stamp (so that measurements at an
odometry stamp attach exactly). What arrives later than the window is refused.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterator

from rfgraph.model import Odometry, PosePrior, Record


class ReorderBuffer:
    """A heap of records by (stamp, rank, arrival), and the newest stamp seen and released."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._heap: list[tuple[float, int, int, Record]] = []
        self._seq = itertools.count()
        self.newest = -math.inf
        """Newest stamp pushed (s)."""
        self.processed = -math.inf
        """Newest stamp released (s): the estimator's "now"."""

    def push(self, record: Record) -> bool:
        """Queue a record; False (not queued) when it is older than what was released. A
        PosePrior is never too late: it says where the frame is, whenever it comes."""
        if record.stamp < self.processed - 1e-9 and not isinstance(record, PosePrior):
            return False
        rank = 0 if isinstance(record, PosePrior) else 1 if isinstance(record, Odometry) else 2
        heapq.heappush(self._heap, (record.stamp, rank, next(self._seq), record))
        self.newest = max(self.newest, record.stamp)
        return True

    def due(self, *, everything: bool = False) -> Iterator[Record]:
        """Release the records the window has passed (``everything``: all, the end of the
        stream), in order; ``processed`` follows each one as it is released."""
        cut = math.inf if everything else self.newest - self.window_s
        while self._heap and self._heap[0][0] <= cut:
            record = heapq.heappop(self._heap)[-1]
            self.processed = max(self.processed, record.stamp)
            yield record
