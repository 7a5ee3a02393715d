"""The receiver clocks of a solve (log format v1.1): ``clocks.csv``, report.json, terminal lines.

A result without clocks (every receiver on the base clock) gets none of this: its outputs are
those of a v1 log, byte for byte.

``clocks.csv`` has one row per keyframe of every free-running receiver (:data:`CLOCK_HEADER`):
``offset_s`` (s) and ``drift`` (s/s) from the base clock with their sigmas, then
``relative_offset_s`` (``δ_drone − δ_reference``, s) and its sigma; the reference drone is in
report.json (``drones[d].clock.reference``). A field the data do not determine is left empty,
never filled with a number that looks like an answer: every field of an unobservable clock,
and the absolute ones (offset, drift) when no measurement ties the clocks to the base clock
(``ClockTrack.absolute`` False: they are then a gauge's or the priors', and only the relative
offsets are observed). A row without covariances has empty sigma fields.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rfgraph.results import ClockTrack, Result

CLOCK_HEADER = (
    "drone",
    "stamp",
    "offset_s",
    "drift",
    "sigma_offset_s",
    "sigma_drift",
    "relative_offset_s",
    "sigma_relative_offset_s",
)

ABSOLUTE_MEANING = (
    "offsets are from the base clock: a finite Clock prior or a sync against the base ties "
    "them to it"
)
RELATIVE_MEANING = (
    "no measurement ties these clocks to the base clock (no sync against the base, no TDOA "
    "with a receiver on it): only offsets relative to the reference are observed; the "
    "absolute offset and rate are known no better than the Clock priors say (or not at "
    "all) and are not reported"
)


def _fmt(value: float) -> str:
    return repr(float(value))


def _column(values: np.ndarray | None, i: int, keep: bool) -> str:
    if not keep or values is None:
        return ""
    v = float(values[i])
    return _fmt(v) if math.isfinite(v) else ""


def write_clocks_csv(result: Result, path: Path) -> Path:
    """Write ``clocks.csv`` (see the module docstring); drones in sorted order."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CLOCK_HEADER)
        for drone, track in sorted(result.clocks.items()):
            ok = track.status == "ok"
            absolute = ok and track.absolute
            for i, stamp in enumerate(track.stamps_s):
                w.writerow(
                    [
                        drone,
                        _fmt(stamp),
                        _column(track.offset_s, i, absolute),
                        _column(track.drift, i, absolute),
                        _column(track.sigma_offset_s, i, absolute),
                        _column(track.sigma_drift, i, absolute),
                        _column(track.relative_offset_s, i, ok),
                        _column(track.sigma_relative_offset_s, i, ok),
                    ]
                )
    return path


def _last(values: np.ndarray | None, keep: bool = True) -> float | None:
    if not keep or values is None or len(values) == 0:
        return None
    v = float(values[-1])
    return v if math.isfinite(v) else None


def clock_entry(track: ClockTrack, evaluation: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``report.json``'s ``drones[d].clock``: the clock at its last keyframe.

    Keys: ``status``, ``reason``, ``keyframes``, ``stamp`` (s, the last keyframe's),
    ``offset_s`` and ``sigma_offset_s`` (s), ``drift`` and ``sigma_drift`` (s/s) (null when
    not absolute or not ok), ``reference``, ``relative_offset_s`` and
    ``sigma_relative_offset_s`` (s, against the reference; null when not ok), ``absolute``
    and ``meaning`` (what the offsets are measured from, in words); with truth, the drone's
    entry of the clock evaluation (:func:`rfgraph.evaluation.clock_metrics.evaluate_clocks`).
    """
    ok = track.status == "ok"
    absolute = ok and track.absolute
    entry: dict[str, Any] = {
        "status": track.status,
        "reason": track.reason,
        "keyframes": len(track.stamps_s),
        "stamp": _last(track.stamps_s),
        "offset_s": _last(track.offset_s, absolute),
        "sigma_offset_s": _last(track.sigma_offset_s, absolute),
        "drift": _last(track.drift, absolute),
        "sigma_drift": _last(track.sigma_drift, absolute),
        "reference": track.reference,
        "relative_offset_s": _last(track.relative_offset_s, ok),
        "sigma_relative_offset_s": _last(track.sigma_relative_offset_s, ok),
        "absolute": track.absolute,
        "meaning": ABSOLUTE_MEANING if track.absolute else RELATIVE_MEANING,
    }
    if evaluation is not None and track.drone in evaluation.get("drones", {}):
        entry["evaluation"] = evaluation["drones"][track.drone]
    return entry


def _ns(value: float | None, fmt: str = "{:.2f}") -> str:
    return "-" if value is None or not math.isfinite(value) else fmt.format(1e9 * value)


def clock_lines(result: Result, evaluation: Mapping[str, Any] | None = None) -> list[str]:
    """The terminal's clock table (empty without clocks): per clock its status, the final
    offset and rate with sigmas (ns, ppb), the offset relative to the reference (ns) and, with
    truth, the RMS offset error over its keyframes (ns) and the final NEES."""
    if not result.clocks:
        return []
    ev = (evaluation or {}).get("clocks") or {}
    per_drone = ev.get("drones", {})
    reference = next((t.reference for t in result.clocks.values() if t.reference), None)
    rel = f"rel_{reference}_ns" if reference else "rel_ns"
    lines = [
        f"{'clock':<12} {'status':<13} {'offset_ns':>18} {'rate_ppb':>16} {rel:>18} "
        f"{'err_ns':>8} {'nees':>6}"
    ]
    for drone, t in sorted(result.clocks.items()):
        e = clock_entry(t)
        off = f"{_ns(e['offset_s'])}±{_ns(e['sigma_offset_s'], '{:.2g}')}"
        rate = f"{_ns(e['drift'])}±{_ns(e['sigma_drift'], '{:.2g}')}"
        rel_cell = f"{_ns(e['relative_offset_s'])}±{_ns(e['sigma_relative_offset_s'], '{:.2g}')}"
        d_ev = per_drone.get(drone, {})
        err = _ns(d_ev.get("rms_error_s"))
        nees = d_ev.get("final_nees")
        nees_cell = "-" if nees is None else f"{nees:.2f}"
        lines.append(
            f"{drone:<12} {t.status:<13} {off if e['offset_s'] is not None else '-':>18} "
            f"{rate if e['drift'] is not None else '-':>16} "
            f"{rel_cell if e['relative_offset_s'] is not None else '-':>18} "
            f"{err:>8} {nees_cell:>6}"
        )
    absolute = all(t.absolute for t in result.clocks.values())
    lines.append(
        "(receiver clocks at their last keyframe: offset from the base clock ± sigma, rate "
        "error in ppb;\n "
        + (
            f"{rel}: offset relative to {reference}"
            if reference
            else "no reference: one clock of its own"
        )
        + ("" if absolute else "; absolute offsets not observed, only relative ones")
        + ")"
    )
    if ev.get("mean_nees") is not None:
        lo, hi = ev["nees_bounds_95"]
        lines.append(
            f"mean clock-offset NEES {ev['mean_nees']:.2f} (final keyframes, "
            f"95% bounds {lo:.2f}..{hi:.2f})"
        )
    for drone, t in sorted(result.clocks.items()):
        if t.status != "ok":
            lines.append(f"clock of {drone} unobservable: {t.reason}")
    return lines
