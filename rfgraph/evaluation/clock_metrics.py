"""Receiver-clock errors and NEES of an estimate against ``Truth.clock_offset_s`` (v1.1).

Evaluation only. Each clock is judged on what it claims to know: its offset from the base
clock when ``ClockTrack.absolute``, otherwise its offset relative to the reference drone
(``δ_drone − δ_reference``; the reference itself is then 0 by definition and not judged).
Truth is interpolated linearly to the keyframe stamps (between two drawn states the true
offset is smooth to well below a nanosecond at the simulator's 1 Hz or faster truth);
stamps outside the truth's span are left out.

The NEES of one clock at its keyframes are strongly correlated in time (one random walk),
so their mean is reported but not tested; the chi-square band (1 dof) is for the NEES at
each clock's last keyframe, one value per clock: over the clocks of one flight it is a weak
test, and pooled over the flights of a Monte Carlo (``benchmarks/accuracy.py``) a real one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from rfgraph.evaluation.chi2 import nees_bounds
from rfgraph.model import Truth
from rfgraph.results import ClockTrack, Result

ClockTruth = dict[str, tuple[np.ndarray, np.ndarray]]
"""Per drone: (stamps (n,) s ascending, true offsets δ (n,) s)."""


def clock_truth(truths: Iterable[Truth]) -> ClockTruth:
    """The true clock offsets of every drone whose Truth records carry ``clock_offset_s``
    (finite stamp and offset), sorted by stamp."""
    rows: dict[str, list[tuple[float, float]]] = {}
    for t in truths:
        if t.drone is None or t.clock_offset_s is None:
            continue
        if math.isfinite(t.stamp) and math.isfinite(t.clock_offset_s):
            rows.setdefault(t.drone, []).append((t.stamp, t.clock_offset_s))
    out: ClockTruth = {}
    for drone, r in rows.items():
        a = np.array(r, dtype=float).reshape(-1, 2)
        order = np.argsort(a[:, 0], kind="stable")
        out[drone] = (a[order, 0], a[order, 1])
    return out


def true_offset_at(
    truth: ClockTruth, result: Result, drone: str, stamps_s: np.ndarray
) -> np.ndarray | None:
    """The true ``δ_drone`` (s) at ``stamps_s``: interpolated truth, NaN outside its span;
    zeros for a drone of the result that keeps the base clock (no ClockTrack); None when
    unknown (a clock without truth)."""
    t = np.asarray(stamps_s, dtype=float)
    if drone in truth:
        s, v = truth[drone]
        return np.interp(t, s, v, left=np.nan, right=np.nan)
    if drone not in result.clocks:
        return np.zeros_like(t)
    return None


def true_judged_offset(truth: ClockTruth, result: Result, track: ClockTrack) -> np.ndarray | None:
    """The truth of what ``track`` claims at its stamps (s): the absolute offset when
    ``track.absolute``, else the offset relative to ``track.reference``; None without truth."""
    own = true_offset_at(truth, result, track.drone, track.stamps_s)
    if own is None or track.absolute:
        return own
    if track.reference is None:
        return None
    ref = true_offset_at(truth, result, track.reference, track.stamps_s)
    return None if ref is None else own - ref


def _judged(track: ClockTrack) -> tuple[np.ndarray | None, np.ndarray | None]:
    if track.absolute:
        return track.offset_s, track.sigma_offset_s
    return track.relative_offset_s, track.sigma_relative_offset_s


def _drone_figures(
    track: ClockTrack, estimate: np.ndarray, sigma: np.ndarray | None, true: np.ndarray
) -> dict[str, Any] | None:
    est = np.asarray(estimate, dtype=float)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(est) & np.isfinite(true)
    if not np.any(valid):
        return None
    err = est[valid] - true[valid]
    out: dict[str, Any] = {
        "judged": "absolute" if track.absolute else f"relative to {track.reference}",
        "keyframes": int(valid.sum()),
        "rms_error_s": float(np.sqrt(np.mean(err**2))),
        "max_abs_error_s": float(np.max(np.abs(err))),
        "final_error_s": float(err[-1]),
        "final_sigma_s": None,
        "final_nees": None,
        "mean_nees": None,
    }
    if sigma is not None:
        s = np.asarray(sigma, dtype=float)[valid]
        with np.errstate(invalid="ignore", divide="ignore"):
            z2 = (err / s) ** 2
        good = np.isfinite(z2) & (s > 0.0)
        if good[-1]:
            out["final_sigma_s"] = float(s[-1])
            out["final_nees"] = float(z2[-1])
        if np.any(good):
            out["mean_nees"] = float(np.mean(z2[good]))
    return out


def evaluate_clocks(result: Result, truths: Iterable[Truth]) -> dict[str, Any] | None:
    """Clock-offset errors and NEES of ``result`` against the truth, as a JSON-ready dict.

    Returns:
        None when the result has no clocks or the truth no clock offsets; else
        ``drones`` {drone: {judged ("absolute" or "relative to <ref>"), keyframes, rms_error_s,
        max_abs_error_s, final_error_s, final_sigma_s, final_nees, mean_nees}} for every ok
        clock with truth (the reference of relative clocks left out), ``mean_nees`` (the mean
        of the final NEES, null without any) and ``nees_bounds_95`` (its 95 % chi-square band,
        1 dof per clock, null without any NEES).
    """
    if not result.clocks:
        return None
    truth = clock_truth(truths)
    if not truth:
        return None
    drones: dict[str, Any] = {}
    for drone, track in sorted(result.clocks.items()):
        if track.status != "ok" or (not track.absolute and drone == track.reference):
            continue
        estimate, sigma = _judged(track)
        true = true_judged_offset(truth, result, track)
        if estimate is None or true is None:
            continue
        figures = _drone_figures(track, estimate, sigma, true)
        if figures is not None:
            drones[drone] = figures
    finals = [f["final_nees"] for f in drones.values() if f["final_nees"] is not None]
    return {
        "drones": drones,
        "mean_nees": float(np.mean(finals)) if finals else None,
        "nees_bounds_95": list(nees_bounds(len(finals), dof=1)) if finals else None,
    }
