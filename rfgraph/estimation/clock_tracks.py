"""The estimated receiver clocks of a solve, as :class:`~rfgraph.results.ClockTrack` records.

Shared by the batch smoother and the online estimator: both hold the clock states the
assembler made (:mod:`rfgraph.graph.clocks`, the anchored form) and can give joint marginal
covariances of a few keys. A clock at a keyframe is its take-off state read through the rate
plus the accumulated noise there, so its sigma needs the joint covariance of the two; a
relative offset also needs the reference's states at the same stamp (read at the reference's
nearest keyframe).

A clock is reported unobservable when the measurements told nothing the priors did not: its
final sigma (relative to the reference, or absolute when the base clock is tied) is at least
:data:`UNINFORMED_FRACTION` of what the priors and the random walk alone give at that time.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from rfgraph.factors.clock import STATE_UNIT_M, ClockReads, state_m
from rfgraph.graph.clocks import DroneClock, ReceiverClocks
from rfgraph.model import SPEED_OF_LIGHT_M_S
from rfgraph.results import ClockTrack

UNINFORMED_FRACTION = 0.7
"""A clock whose final sigma is at least this fraction of its prior-only sigma is reported
unobservable (the measurements barely constrain it; e.g. one emitter and no sync, where its
offset cannot be told apart from the emitter's position)."""

JointCovariance = Callable[[Sequence[int]], np.ndarray | None]
"""``joint(keys)``: the joint marginal covariance of clock states (2 per key, in the order
given), or None. Called once, with every clock key: one query of the Bayes tree costs about
what 600 queries of two keys each do not (80 ms each, measured on the default flight)."""

ClockStateOf = Callable[[int], np.ndarray]
"""``state(key)``: a clock state's current value (:data:`rfgraph.factors.clock.STATE_UNIT_M`)."""


def clock_tracks(
    clocks: ReceiverClocks,
    state_of: ClockStateOf,
    joint: JointCovariance | None,
    *,
    dropped: dict[str, str] | None = None,
    exists: Callable[[int], bool] = lambda _k: True,
    read: set[int] | None = None,
) -> dict[str, ClockTrack]:
    """One :class:`ClockTrack` per clocked drone with states.

    Args:
        clocks: the assembler's clocks.
        state_of: current values of the clock states.
        joint: joint marginal covariances, or None (no sigmas, status from the values only).
        dropped: drones removed from the solve (their clock is reported unobservable).
        exists: whether a clock key is still in the solve's values.
        read: the clock keys that the solve's kept TDOA and ClockOffset factors read (None:
            not checked); a clock none of whose states is read is unobservable.
    """
    dropped = dropped or {}
    ref_name = clocks.gauge.reference
    if ref_name is None or ref_name not in clocks.clocks:
        ref_name = min(clocks.clocks) if clocks.clocks else None
    ref = clocks.clocks.get(ref_name) if ref_name is not None else None
    if ref is not None and not _usable(ref, exists):
        ref = None
    out: dict[str, ClockTrack] = {}
    cov = None
    if joint is not None:
        usable = [c for c in clocks.clocks.values() if _usable(c, exists)]
        all_keys = [k for c in usable for k in (c.anchor_key, *(w for w, _ in c.wander.values()))]
        full = joint(all_keys) if all_keys else None
        if full is not None:
            cov = _Covariance(all_keys, full)
    for name in sorted(clocks.clocks):
        c = clocks.clocks[name]
        if not _usable(c, exists):
            continue
        rows = _rows(c)
        stamps = np.array([t for t, _ in rows])
        reads = [r for _, r in rows]
        offset, drift = np.array([_read(r, state_of) for r in reads]).T / SPEED_OF_LIGHT_M_S
        rel = sig_rel = sig_off = sig_drift = None
        ref_reads: list[ClockReads] = []
        if ref is not None and len(clocks.clocks) > 1:
            ref_reads = _reads_at(ref, stamps)
            rel = offset - np.array([_read(r, state_of)[0] for r in ref_reads]) / (
                SPEED_OF_LIGHT_M_S
            )
        if cov is not None:
            sig_off, sig_drift = _sigmas(reads, cov)
            if not clocks.gauge.absolute.get(name, True):
                sig_off, sig_drift = _with_mean_spread(clocks, name, stamps, sig_off, sig_drift)
            if ref is not None and rel is not None:
                sig_rel = _relative_sigmas(reads, ref_reads, cov)
        absolute = clocks.gauge.absolute.get(name, True)
        group = clocks.gauge.groups.get(name, (name,))
        status, reason = "ok", ""
        if name in dropped:
            status, reason = "unobservable", f"its drone was dropped ({dropped[name]})"
        elif read is not None and c.anchor_key not in read:
            status = "unobservable"
            reason = (
                "unobservable: no TDOA or ClockOffset the solve kept reads it (its emitters "
                "not placed, or its measurements rejected)"
            )
        elif not absolute and (ref is None or ref.record.drone not in group or len(group) == 1):
            status = "unobservable"
            reason = (
                "unobservable: no TDOA or ClockOffset ties it to another receiver's clock "
                "or to the base clock"
            )
        else:
            reason = _uninformed(c, ref, stamps, sig_off, sig_rel)
            status = "unobservable" if reason else "ok"
        out[name] = ClockTrack(
            name, status, stamps, offset, drift, sig_off, sig_drift,  # type: ignore[arg-type]
            ref.record.drone if ref is not None and len(clocks.clocks) > 1 else None,
            rel, sig_rel, absolute, reason,
        )  # fmt: skip
    _judge_reference(out, ref)
    return out


def _judge_reference(out: dict[str, ClockTrack], ref: DroneClock | None) -> None:
    """The reference's offset is measured only against the others: unobservable when every
    other clock is (its own relative offset is zero by definition)."""
    if ref is None or ref.record.drone not in out or len(out) < 2:
        return
    if out[ref.record.drone].absolute or out[ref.record.drone].status != "ok":
        return  # measured against the base clock itself, or already judged
    others = [t for d, t in out.items() if d != ref.record.drone]
    if all(t.status != "ok" for t in others):
        name = ref.record.drone
        out[name] = dataclasses.replace(
            out[name],
            status="unobservable",
            reason="unobservable: no other clock's offset relative to it is determined",
        )


class _Covariance:
    """The joint covariance of the clock states, with sub-blocks by key."""

    def __init__(self, keys: list[int], full: np.ndarray):
        self.index = {k: i for i, k in enumerate(keys)}
        self.full = full

    def __call__(self, keys: Sequence[int]) -> np.ndarray:
        idx = np.array([2 * self.index[k] + j for k in keys for j in (0, 1)])
        return self.full[np.ix_(idx, idx)]


def _usable(c: DroneClock, exists: Callable[[int], bool]) -> bool:
    return c.anchored and exists(c.anchor_key)


def _rows(c: DroneClock) -> list[tuple[float, ClockReads]]:
    """(stamp, reads) of the clock's take-off and of each keyframe with a clock state."""
    rows: list[tuple[float, ClockReads]] = [(c.t0, ((c.anchor_key, 0.0),))]
    for key, stamp in sorted(c.wander.values(), key=lambda w: w[1]):
        rows.append((stamp, ((c.anchor_key, stamp - c.t0), (key, 0.0))))
    return rows


def _reads_at(c: DroneClock, times_s: Sequence[float] | np.ndarray) -> list[ClockReads]:
    """A clock's reads at each of ``times_s`` through its nearest state (before ``t0``: the
    take-off)."""
    states = sorted(c.wander.values(), key=lambda w: w[1])
    stamps = [s for _, s in states]
    out: list[ClockReads] = []
    for t in map(float, times_s):
        i = bisect.bisect_left(stamps, t)
        best: tuple[int, float] | None = None
        for j in (i - 1, i):
            if 0 <= j < len(states) and (best is None or abs(stamps[j] - t) < abs(best[1] - t)):
                best = states[j]
        anchor = (c.anchor_key, t - c.t0)
        if best is None or abs(t - c.t0) <= abs(t - best[1]):
            out.append((anchor,))
        else:
            out.append((anchor, (best[0], t - best[1])))
    return out


def read_clock(c: DroneClock, state_of: ClockStateOf, t_s: float) -> tuple[float, float]:
    """A clock's ``(c·δ, c·β)`` (m, m/s) at ``t_s`` through its nearest state."""
    return _read(_reads_at(c, [t_s])[0], state_of)


def _read(reads: ClockReads, state_of: ClockStateOf) -> tuple[float, float]:
    """``(c·δ, c·β)`` (m, m/s) read through ``reads``."""
    off = rate = 0.0
    for key, dt in reads:
        x = state_m(state_of(key))
        off += float(x[0]) + float(x[1]) * dt
        rate += float(x[1])
    return off, rate


def _rows_matrix(reads: ClockReads, keys: list[int], sign: float = 1.0) -> np.ndarray:
    """The (2, 2·len(keys)) map from the stacked state values to ``(c·δ, c·β)`` (m, m/s)."""
    j = np.zeros((2, 2 * len(keys)))
    for key, dt in reads:
        i = 2 * keys.index(key)
        j[0, i : i + 2] += sign * STATE_UNIT_M * np.array([1.0, dt])
        j[1, i + 1] += sign * STATE_UNIT_M
    return j


def _sigmas(
    reads: list[ClockReads], joint: _Covariance
) -> tuple[np.ndarray | None, np.ndarray | None]:
    off, rate = [], []
    for r in reads:
        keys = sorted({k for k, _ in r})
        cov = joint(keys)
        j = _rows_matrix(r, keys)
        v = j @ cov @ j.T
        off.append(math.sqrt(max(v[0, 0], 0.0)))
        rate.append(math.sqrt(max(v[1, 1], 0.0)))
    c = SPEED_OF_LIGHT_M_S
    return np.array(off) / c, np.array(rate) / c


def _relative_sigmas(
    reads: list[ClockReads], ref_reads: list[ClockReads], joint: _Covariance
) -> np.ndarray | None:
    out = []
    for r, q in zip(reads, ref_reads, strict=True):
        keys = sorted({k for k, _ in r} | {k for k, _ in q})
        if {k for k, _ in r} == {k for k, _ in q} and r == q:
            out.append(0.0)  # the reference itself
            continue
        cov = joint(keys)
        j = _rows_matrix(r, keys) + _rows_matrix(q, keys, -1.0)
        out.append(math.sqrt(max(float(j[0] @ cov @ j[0]), 0.0)))
    return np.array(out) / SPEED_OF_LIGHT_M_S


def _with_mean_spread(
    clocks: ReceiverClocks,
    name: str,
    stamps: np.ndarray,
    sig_off: np.ndarray | None,
    sig_drift: np.ndarray | None,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Absolute sigmas of a clock in a set whose mean the gauge held: the spread the priors
    give the mean, added back (inf where a prior sigma is null)."""
    if sig_off is None or sig_drift is None:
        return sig_off, sig_drift
    group = [clocks.clocks[d] for d in clocks.gauge.groups.get(name, (name,)) if d in clocks.clocks]
    n = len(group)
    var_off = sum(prior_sigma_m(c, stamps) ** 2 for c in group) / n**2
    var_rate = sum(_prior_rate_sigma_m(c, stamps) ** 2 for c in group) / n**2
    c = SPEED_OF_LIGHT_M_S
    return np.sqrt(sig_off**2 + var_off / c**2), np.sqrt(sig_drift**2 + var_rate / c**2)


def _prior_rate_sigma_m(c: DroneClock, t: np.ndarray) -> np.ndarray:
    """The rate sigma (m/s) a clock's prior and random walk alone give at ``t``."""
    if c.record.drift_sigma is None:
        return np.full_like(t, np.inf)
    dt = np.maximum(t - c.t0, 0.0)
    s1 = SPEED_OF_LIGHT_M_S * c.record.drift_sigma
    return np.sqrt(s1 * s1 + c.drift_density_m**2 * dt)


def prior_sigma_m(c: DroneClock, t: float | np.ndarray) -> float | np.ndarray:
    """The offset sigma (m) that a clock's Clock prior and random walk alone give at ``t`` (a
    stamp or an array of them); inf with a null prior sigma."""
    r = c.record
    t = np.asarray(t, dtype=float)
    if r.offset_sigma_s is None or r.drift_sigma is None:
        return np.full_like(t, np.inf) if t.ndim else math.inf
    dt = np.maximum(t - c.t0, 0.0)
    s0 = SPEED_OF_LIGHT_M_S * r.offset_sigma_s
    s1 = SPEED_OF_LIGHT_M_S * r.drift_sigma
    q1, q2 = c.offset_density_m**2, c.drift_density_m**2
    out = np.sqrt(s0 * s0 + (s1 * dt) ** 2 + q1 * dt + q2 * dt**3 / 3.0)
    return out if t.ndim else float(out)


def _uninformed(
    c: DroneClock,
    ref: DroneClock | None,
    stamps: np.ndarray,
    sig_off: np.ndarray | None,
    sig_rel: np.ndarray | None,
) -> str:
    """Why the clock is unobservable (the measurements left it at its prior), or ""."""
    if sig_off is None or stamps.size == 0:
        return ""
    t = float(stamps[-1])
    if ref is c:
        return ""  # the reference: judged through the others (see clock_tracks)
    if ref is None:
        got, prior = float(sig_off[-1]) * SPEED_OF_LIGHT_M_S, prior_sigma_m(c, t)
    else:
        if sig_rel is None:
            return ""
        got = float(sig_rel[-1]) * SPEED_OF_LIGHT_M_S
        prior = math.hypot(prior_sigma_m(c, t), prior_sigma_m(ref, t))
    prior = float(prior)
    if math.isfinite(prior) and got >= UNINFORMED_FRACTION * prior:
        return (
            f"unobservable: the measurements do not tell its offset apart (sigma "
            f"{got / SPEED_OF_LIGHT_M_S * 1e9:.3g} ns at the end, "
            f"{prior / SPEED_OF_LIGHT_M_S * 1e9:.3g} ns from its prior alone; e.g. one "
            "emitter and no sync)"
        )
    return ""
