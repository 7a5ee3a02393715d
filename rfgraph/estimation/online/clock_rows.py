"""The online estimator's receiver clocks as :class:`~rfgraph.results.ClockTrack` records.

A keyframe's clock state leaves the iSAM2 window with its pose; as the trajectories do, its
row keeps the estimate it had then: the offset, rate and their sigmas (and the offset relative
to the reference) are computed by :func:`rfgraph.estimation.clock_tracks.clock_tracks` on the
leaving states, just before they are marginalised, and saved. The result then joins the saved
rows to the rows of the states still in the window (and the take-off row, whose state never
leaves), and takes its status from the newest rows.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from rfgraph.estimation.clock_tracks import ClockStateOf, JointCovariance, clock_tracks
from rfgraph.graph.clocks import ClockGauge, ReceiverClocks
from rfgraph.results import ClockTrack

_ROW_FIELDS = (
    "stamps_s",
    "offset_s",
    "drift",
    "sigma_offset_s",
    "sigma_drift",
    "relative_offset_s",
    "sigma_relative_offset_s",
)


def _view(clocks: ReceiverClocks, gauge: ClockGauge, keep: Callable[[int], bool]) -> ReceiverClocks:
    """The clocks with only the keyframe states ``keep`` selects, under ``gauge``."""
    view = copy.copy(clocks)
    view.gauge = gauge
    view.clocks = {
        d: dataclasses.replace(c, wander={p: w for p, w in c.wander.items() if keep(w[0])})
        for d, c in clocks.clocks.items()
    }
    return view


class ClockRows:
    """The rows of keyframe clock states that left the window (or are about to), per drone."""

    def __init__(self) -> None:
        self._saved: dict[str, list[dict[str, float]]] = {}
        self.keys: set[int] = set()
        """The keyframe clock states whose rows are saved."""

    def save(
        self,
        clocks: ReceiverClocks,
        gauge: ClockGauge,
        keys: Iterable[int],
        state_of: ClockStateOf,
        joint: JointCovariance | None,
    ) -> None:
        """Save the rows of the keyframe states ``keys`` (about to be marginalised)."""
        chosen = set(keys) - self.keys
        if not chosen:
            return
        self.keys |= chosen
        tracks = clock_tracks(_view(clocks, gauge, chosen.__contains__), state_of, joint)
        for name, track in tracks.items():
            rows = self._saved.setdefault(name, [])
            for i in range(1, len(track.stamps_s)):  # [0]: the take-off row, never saved
                rows.append(
                    {f: np.nan if getattr(track, f) is None else getattr(track, f)[i]
                     for f in _ROW_FIELDS}
                )  # fmt: skip

    def tracks(
        self,
        clocks: ReceiverClocks,
        gauge: ClockGauge,
        in_window: Callable[[int], bool],
        state_of: ClockStateOf,
        joint: JointCovariance | None,
        dropped: dict[str, str],
    ) -> dict[str, ClockTrack]:
        """Every clocked drone's track: its take-off row, the saved rows, then the rows of
        the states not saved (status and reason from these)."""
        live = lambda k: in_window(k) and k not in self.keys  # noqa: E731
        now = clock_tracks(_view(clocks, gauge, live), state_of, joint, dropped=dropped)
        out = {}
        for name, track in now.items():
            saved = self._saved.get(name)
            if not saved:
                out[name] = track
                continue
            current = [
                {f: np.nan if getattr(track, f) is None else getattr(track, f)[i]
                 for f in _ROW_FIELDS}
                for i in range(len(track.stamps_s))
            ]  # fmt: skip
            rows = current[:1] + sorted(saved + current[1:], key=lambda r: r["stamps_s"])
            joined: dict[str, Any] = {}
            for f in _ROW_FIELDS:
                if getattr(track, f) is None and all(np.isnan(r[f]) for r in saved):
                    joined[f] = None
                else:
                    joined[f] = np.array([r[f] for r in rows])
            out[name] = dataclasses.replace(track, **joined)
        return out
