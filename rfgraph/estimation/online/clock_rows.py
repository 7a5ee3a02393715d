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
    """The rows of keyframe clock states that left the window, per drone."""

    def __init__(self) -> None:
        self._saved: dict[str, dict[str, list[np.ndarray | None]]] = {}

    def leaving(
        self,
        clocks: ReceiverClocks,
        gauge: ClockGauge,
        keys: Iterable[int],
        state_of: ClockStateOf,
        joint: JointCovariance | None,
    ) -> None:
        """Save the rows of the keyframe states ``keys`` (about to be marginalised)."""
        leaving = set(keys)
        tracks = clock_tracks(_view(clocks, gauge, leaving.__contains__), state_of, joint)
        for name, track in tracks.items():
            saved = self._saved.setdefault(name, {f: [] for f in _ROW_FIELDS})
            for f in _ROW_FIELDS:
                v = getattr(track, f)
                saved[f].append(None if v is None else np.asarray(v)[1:])  # [0]: take-off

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
        the states still in the window (status and reason from these)."""
        now = clock_tracks(_view(clocks, gauge, in_window), state_of, joint, dropped=dropped)
        out = {}
        for name, track in now.items():
            saved = self._saved.get(name)
            if saved is None:
                out[name] = track
                continue
            joined = {}
            for f in _ROW_FIELDS:
                current = getattr(track, f)
                if current is None and all(v is None for v in saved[f]):
                    joined[f] = None
                    continue
                n = len(track.stamps_s)
                cur = np.full(n, np.nan) if current is None else np.asarray(current)
                parts = [
                    np.full(len(s), np.nan) if v is None else v
                    for v, s in zip(saved[f], saved["stamps_s"], strict=True)
                ]
                joined[f] = np.concatenate([cur[:1], *parts, cur[1:]])  # type: ignore[arg-type]
            out[name] = dataclasses.replace(track, **joined)
        return out
