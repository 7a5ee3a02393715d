"""The clock panel of the errors plot: each receiver clock's offset over time (log format v1.1).

Offsets are drawn relative to the reference drone (``δ_drone − δ_reference``: what a TDOA
sees, and all that is observed when nothing ties the clocks to the base), or from the base
clock when there is no reference (a single clock of its own), in nanoseconds, with a
1-sigma band and the truth dashed when Truth carries clock offsets. Over a flight the
offsets move by microseconds while their sigmas are nanoseconds, so the legend also gives
each clock's RMS error against truth: a band too thin to see is not a band that missed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes

from rfgraph.evaluation.clock_metrics import clock_truth, true_offset_at
from rfgraph.model import Truth
from rfgraph.results import ClockTrack, Result


def _drawn(track: ClockTrack) -> tuple[np.ndarray, np.ndarray | None] | None:
    """(offset, sigma) in s of what the panel draws for ``track``, or None."""
    if track.reference is not None and track.relative_offset_s is not None:
        return track.relative_offset_s, track.sigma_relative_offset_s
    if track.reference is None and track.absolute:
        return track.offset_s, track.sigma_offset_s
    return None


def plot_clock_offsets(
    ax: Axes,
    result: Result,
    truths: Sequence[Truth],
    t0_s: float,
    colours: Mapping[str, tuple[float, ...]],
) -> None:
    """Draw the clock panel on ``ax`` (see the module docstring).

    Args:
        ax: the axes.
        result: an estimate with ``result.clocks``.
        truths: ground truth; clock offsets are overlaid when present.
        t0_s: the time origin of the figure's other panels, s.
        colours: a colour per drone (every drone of ``result.clocks``), as in the other panels.
    """
    truth = clock_truth(truths)
    reference = next((t.reference for t in result.clocks.values() if t.reference), None)
    unobservable = sorted(d for d, t in result.clocks.items() if t.status != "ok")
    drawn_any = with_truth = False
    for drone, track in sorted(result.clocks.items()):
        if track.status != "ok" or drone == reference:
            continue
        drawn = _drawn(track)
        if drawn is None:
            continue
        offset_s, sigma_s = drawn
        t = np.asarray(track.stamps_s, dtype=float) - t0_s
        y = 1e9 * np.asarray(offset_s, dtype=float)
        c = colours[drone]
        true = true_offset_at(truth, result, drone, track.stamps_s)
        if true is not None and reference is not None:
            ref = true_offset_at(truth, result, reference, track.stamps_s)
            true = None if ref is None else true - ref
        label = drone
        if true is not None and np.any(np.isfinite(true)):
            err = y - 1e9 * true
            rms = float(np.sqrt(np.nanmean(err**2)))
            label = f"{drone} (RMS error {rms:.3g} ns)"
            ax.plot(t, 1e9 * true, "--", lw=1.0, color=c, alpha=0.8)
            with_truth = True
        ax.plot(t, y, lw=1.3, color=c, label=label)
        if sigma_s is not None:
            s = 1e9 * np.asarray(sigma_s, dtype=float)
            ax.fill_between(t, y - s, y + s, color=c, alpha=0.25, lw=0)
        drawn_any = True
    if not drawn_any:
        ax.text(0.5, 0.5, "no clock with an observed offset", ha="center",
                transform=ax.transAxes)  # fmt: skip
    else:
        ax.fill_between([], [], [], color="gray", alpha=0.25, label="±1σ")
        if with_truth:
            ax.plot([], [], "--", color="gray", lw=1.0, label="truth")
        ax.legend(loc="best", fontsize="small")
    if unobservable:
        ax.text(0.01, 0.02, "unobservable: " + ", ".join(unobservable), color="gray",
                fontsize="small", transform=ax.transAxes)  # fmt: skip
    what = f"relative to {reference}" if reference else "from the base clock"
    ax.set_xlabel(f"time since first stamp [s] (t0 = {t0_s:.3f} s)")
    ax.set_ylabel(f"clock offset {what} [ns]")
    ax.set_title(f"Receiver clock offsets {what}")
    ax.grid(True, alpha=0.3)
