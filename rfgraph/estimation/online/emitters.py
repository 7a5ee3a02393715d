"""One :class:`EmitterTrack` per emitter: where it is in its life, and what the estimator
knows about it.

An emitter waits (its measurements held by the assembler) until a placement attempt succeeds
twice alike; it is then confirmed, and enters the graph at the next relinearisation; placed,
its new measurements are gated against its estimate. One whose measurements keep failing the
gate, or that a re-check finds far from where the data put it, is retired: its track is
replaced by a fresh one (waiting again, on a new key), so nothing of the old one lingers.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from rfgraph.estimation.placement import Placement
from rfgraph.graph.assembler import Measurement

NOT_PLACED = "not placed yet"


class EmitterStatus(enum.Enum):
    WAITING = "waiting"
    """Not in the graph: its measurements are held until it can be placed."""
    CONFIRMED = "confirmed"
    """Placed twice alike; enters the graph at the next relinearisation."""
    PLACED = "placed"
    """In the graph; its new measurements are gated against its estimate."""


@dataclass(eq=False)
class EmitterTrack:
    """The state of one emitter (stamps in s, positions in the solve frame, m)."""

    emitter: str
    status: EmitterStatus = EmitterStatus.WAITING
    reason: str = NOT_PLACED
    """Why it is not placed (one line), while it is not."""
    tried_at: float = -math.inf
    """Stamp of the last placement attempt."""
    candidate: tuple[np.ndarray, float] | None = None
    """The last attempt's position and sigma, which the next must agree with."""
    placement: Placement | None = None
    """CONFIRMED: the placement waiting to enter the graph."""
    confirmed_at: float = math.nan
    """CONFIRMED: when it was confirmed."""
    placed_at: float = math.nan
    """PLACED: when it entered the graph."""
    rechecked_at: float | None = None
    """PLACED: when it was last re-fitted (None: not since its placement)."""
    covariance_m2: np.ndarray | None = None
    """PLACED: its position covariance (the placement's, then iSAM2's marginal)."""
    measurements: list[Measurement] = field(default_factory=list)
    """Every TDOA and range of it since it was last (re)placed or retired, gated or not."""
    decisions: list[bool] = field(default_factory=list)
    """PLACED: the gate's outcomes for its measurements since its placement (True: rejected)."""
    factor_indices: list[tuple[int, tuple[int, ...]]] = field(default_factory=list)
    """PLACED: (index in iSAM2, pose keys) of each of its factors there."""

    @property
    def placed(self) -> bool:
        return self.status is EmitterStatus.PLACED

    def first_stamp(self, default: float) -> float:
        return min((m.stamp for m in self.measurements), default=default)


class EmitterTracks:
    """Every emitter's track. Tracks change place when their status changes, so the
    confirmed ones come in the order they were confirmed and the placed ones in the order
    they were placed (which decides the order of their factors and keys)."""

    def __init__(self) -> None:
        self._tracks: dict[str, EmitterTrack] = {}

    def __getitem__(self, emitter: str) -> EmitterTrack:
        track = self._tracks.get(emitter)
        if track is None:
            track = self._tracks[emitter] = EmitterTrack(emitter)
        return track

    def get(self, emitter: str | None) -> EmitterTrack | None:
        return None if emitter is None else self._tracks.get(emitter)

    def __iter__(self) -> Iterator[EmitterTrack]:
        return iter(self._tracks.values())

    def with_status(self, status: EmitterStatus) -> list[EmitterTrack]:
        return [t for t in self._tracks.values() if t.status is status]

    def placed(self) -> list[EmitterTrack]:
        return self.with_status(EmitterStatus.PLACED)

    def confirmed(self) -> list[EmitterTrack]:
        return self.with_status(EmitterStatus.CONFIRMED)

    def confirm(self, emitter: str, placement: Placement, stamp: float, reason: str) -> None:
        track = self._moved_to_end(emitter)
        track.status, track.placement, track.confirmed_at = (
            EmitterStatus.CONFIRMED,
            placement,
            stamp,
        )
        track.reason = reason

    def take_confirmed(self, emitter: str) -> tuple[Placement, float]:
        """A confirmed track's placement and stamp of confirmation, now to be inserted."""
        track = self._tracks[emitter]
        placement, confirmed_at = track.placement, track.confirmed_at
        assert placement is not None  # CONFIRMED tracks carry one (see confirm)
        track.placement, track.confirmed_at = None, math.nan
        return placement, confirmed_at

    def place(self, emitter: str, stamp: float, covariance_m2: np.ndarray) -> EmitterTrack:
        track = self._moved_to_end(emitter)
        track.status, track.placed_at, track.covariance_m2 = (
            EmitterStatus.PLACED,
            stamp,
            covariance_m2,
        )
        return track

    def retire(self, emitter: str) -> EmitterTrack:
        """Replace an emitter's track by a fresh, waiting one (keeping only why it is not
        placed, for the estimates until it is again); returns the old track."""
        old = self._tracks.pop(emitter)
        self._tracks[emitter] = EmitterTrack(emitter, reason=old.reason)
        return old

    def _moved_to_end(self, emitter: str) -> EmitterTrack:
        track = self[emitter]
        del self._tracks[emitter]
        self._tracks[emitter] = track
        return track
