"""The emitters' Cramér-Rao bound with receiver clocks, at known drone poses (evaluation only).

A standalone cross-check of the clock model (log format v1.1), NumPy only: the drones' true
positions (from Truth, interpolated to each stamp) are taken as known, and the unknowns are
the emitters and every receiver clock, states ``[c·δ, c·β]`` from its Clock message on, read
at a stamp through the rate and chained by the exact transition
(:mod:`rfgraph.factors.clock`). The information of Tdoa, the Clock priors, the transitions and
the ClockOffsets is summed and inverted. By default each clock has a state at every stamp it
is read at (the exact bound of the clock process); with ``keyframe_s``, states on a keyframe
grid as the graph has them, where a stamp between two states reads the earlier one through
its rate, which leaves out the random walk since that state: its variance
``c²(q1·dt + q2·dt³/3)`` is then added to the measurement's, as the graph does for a pose
read between sparse keyframes. That variance is common to the measurements of one interval,
not independent: taken as independent it loosens the bound, by a few per cent for TCXO
clocks at 3 ns and by far more for noisier oscillators (docs/decisions.md).

Knowing the poses makes it a lower bound on the full bound (:func:`rfgraph.evaluation.crlb.crlb`,
which includes clock states once the graph does), and the ratio of this bound with and
without clocks (``clocks=False``) is what the clocks cost the emitters *when the poses are
known*. It is not what they cost a flight: with poses estimated, the shared-clock bound is
dominated by the drones' own uncertainty (8.8 m against 2.3 m with the poses known, default
flight, seed 0) and the clocks add far less to it (docs/decisions.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock, ClockOffset, Record, Tdoa, Truth

KNOWN_SIGMA_M = 1e-3
"""A prior sigma of 0 (known exactly) is taken as this, metres (as the factors do)."""

MIN_DENSITY = 1e-15
"""A zero density (s/√s or 1/√s) is taken as this: far below any real oscillator's, it keeps
the transition's information finite."""


class _Clocks:
    """Where each clock's states sit in the parameter vector, and how a stamp reads them.

    A clock's states are at its knots: its Clock stamp, then every ``keyframe_s`` (the
    graph's keyframes), or, with ``keyframe_s`` None, at every stamp it is read at (exact:
    each read is a state of its own and no random walk is left between read and state).
    """

    def __init__(
        self,
        clocks: dict[str, Clock],
        end_s: float,
        keyframe_s: float | None,
        start: int,
        read_stamps: dict[str, list[float]],
    ):
        self.clock = clocks
        self.first: dict[str, int] = {}
        self.knots: dict[str, np.ndarray] = {}
        n = start
        for d, c in sorted(clocks.items()):
            if keyframe_s is None:
                knots = np.unique([c.stamp, *(t for t in read_stamps.get(d, ()) if t >= c.stamp)])
            else:
                count = int(math.floor(max(end_s - c.stamp, 0.0) / keyframe_s)) + 1
                knots = c.stamp + keyframe_s * np.arange(count)
            self.first[d] = n
            self.knots[d] = knots
            n += 2 * knots.size
        self.size = n

    def count(self, drone: str) -> int:
        return int(self.knots[drone].size)

    def read(self, drone: str, t_s: float) -> tuple[int, float, float] | None:
        """(column of the state that ``t_s`` reads, dt from its knot, variance (m²) of the
        random walk since the knot), or None for a receiver on the base clock."""
        c = self.clock.get(drone)
        if c is None or t_s < c.stamp:
            return None
        knots = self.knots[drone]
        k = max(int(np.searchsorted(knots, t_s, side="right")) - 1, 0)
        dt = t_s - float(knots[k])
        q1 = (SPEED_OF_LIGHT_M_S * c.offset_density_s_per_sqrt_s) ** 2
        q2 = (SPEED_OF_LIGHT_M_S * c.drift_density_per_sqrt_s) ** 2
        return self.first[drone] + 2 * k, dt, q1 * dt + q2 * dt**3 / 3.0


def _positions(truths: Sequence[Truth]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    by_drone: dict[str, list[tuple[float, tuple[float, float, float]]]] = {}
    for t in truths:
        if t.drone is not None:
            by_drone.setdefault(t.drone, []).append((t.stamp, t.base_p_m))
    out = {}
    for d, rows in by_drone.items():
        rows.sort(key=lambda r: r[0])
        out[d] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))
    return out


def _at(track: tuple[np.ndarray, np.ndarray], t_s: float) -> np.ndarray:
    stamps, p = track
    return np.array([np.interp(t_s, stamps, p[:, i]) for i in range(3)])


def _transition_rows(c: Clock, dt_s: float) -> np.ndarray:
    """The whitened (2, 4) rows ``W [−Φ, I]`` of one exact transition, state units (m, m/s)."""
    s1 = SPEED_OF_LIGHT_M_S * max(c.offset_density_s_per_sqrt_s, MIN_DENSITY)
    s2 = SPEED_OF_LIGHT_M_S * max(c.drift_density_per_sqrt_s, MIN_DENSITY)
    q1, q2 = s1 * s1, s2 * s2
    q11 = q1 * dt_s + q2 * dt_s**3 / 3.0
    l11 = math.sqrt(q11)
    l21 = q2 * dt_s**2 / 2.0 / l11
    l22 = math.sqrt((q1 * q2 * dt_s**2 + q2 * q2 * dt_s**4 / 12.0) / q11)
    w = np.array([[1.0 / l11, 0.0], [-l21 / (l11 * l22), 1.0 / l22]])
    phi = np.array([[1.0, dt_s], [0.0, 1.0]])
    return np.hstack([-w @ phi, w])


def emitter_crlb_known_poses(
    records: Sequence[Record], *, keyframe_s: float | None = None, clocks: bool = True
) -> dict[str, np.ndarray]:
    """Per-emitter 3x3 bound (m²) from Tdoa (and, with ``clocks``, the clock records).

    Args:
        records: a log's records with Truth of the drones (positions) and the emitters.
        keyframe_s: spacing of the clock states, s (the graph's keyframe model, whose reads
            between states add the random walk's variance to a measurement's); None (the
            default): a state at every stamp a clock is read at, the exact bound of the
            clock process.
        clocks: model the Clock / ClockOffset records; False gives the shared-clock bound
            of the same Tdoa.

    Returns:
        emitter id -> covariance bound; a matrix of inf for an emitter the measurements
        cannot locate (alone, or apart from a clock only it could tell).
    """
    truths = [r for r in records if isinstance(r, Truth)]
    drones = _positions(truths)
    emitters = {t.emitter: np.asarray(t.base_p_m) for t in truths if t.emitter is not None}
    col = {e: 3 * i for i, e in enumerate(sorted(emitters))}
    first_clock: dict[str, Clock] = {}
    if clocks:
        for clock in sorted((r for r in records if isinstance(r, Clock)), key=lambda r: r.stamp):
            first_clock.setdefault(clock.drone, clock)
    end = max((r.stamp for r in records), default=0.0)
    read_stamps: dict[str, list[float]] = {}
    for r in records:
        if isinstance(r, Tdoa) and r.emitter in emitters:
            for d in (r.receiver_a, r.receiver_b):
                read_stamps.setdefault(d, []).append(r.stamp)
        elif isinstance(r, ClockOffset):
            for peer in (r.drone, r.peer):
                if peer is not None:
                    read_stamps.setdefault(peer, []).append(r.stamp)
    layout = _Clocks(first_clock, end, keyframe_s, 3 * len(emitters), read_stamps)
    info = np.zeros((layout.size, layout.size))

    def add(row: dict[int, np.ndarray], sigma_m: float) -> None:
        cols = sorted(row)
        idx = np.concatenate([np.arange(c, c + row[c].size) for c in cols])
        h = np.concatenate([row[c] for c in cols]) / sigma_m
        info[np.ix_(idx, idx)] += np.outer(h, h)

    def clock_terms(row: dict[int, np.ndarray], drone: str | None, t: float, sign: float) -> float:
        """Add a receiver's clock columns to ``row``; the variance its read adds, m²."""
        read = None if drone is None else layout.read(drone, t)
        if read is None:
            return 0.0
        c, dt, var = read
        row[c] = row.get(c, np.zeros(2)) + sign * np.array([1.0, dt])
        return var

    for r in records:
        if isinstance(r, Tdoa) and r.emitter in emitters:
            if r.receiver_a not in drones or r.receiver_b not in drones:
                continue
            e = emitters[r.emitter]
            ua, ub = (e - _at(drones[d], r.stamp) for d in (r.receiver_a, r.receiver_b))
            row = {col[r.emitter]: ua / np.linalg.norm(ua) - ub / np.linalg.norm(ub)}
            var = clock_terms(row, r.receiver_a, r.stamp, 1.0)
            var += clock_terms(row, r.receiver_b, r.stamp, -1.0)
            add(row, math.sqrt(r.sigma_m**2 + var))
        elif isinstance(r, ClockOffset) and clocks:
            row = {}
            var = clock_terms(row, r.drone, r.stamp, 1.0)
            var += clock_terms(row, r.peer, r.stamp, -1.0)
            if row:
                add(row, math.sqrt((SPEED_OF_LIGHT_M_S * r.sigma_s) ** 2 + var))
    for d, c in first_clock.items():
        k0 = layout.first[d]
        for i, s in enumerate((c.offset_sigma_s, c.drift_sigma)):
            if s is not None:
                sigma = max(SPEED_OF_LIGHT_M_S * s, KNOWN_SIGMA_M)
                info[k0 + i, k0 + i] += 1.0 / sigma**2
        knots = layout.knots[d]
        for k, dt in enumerate(np.diff(knots)):
            a = _transition_rows(c, float(dt))
            idx = np.arange(k0 + 2 * k, k0 + 2 * k + 4)
            info[np.ix_(idx, idx)] += a.T @ a
    gauge = _gauge(records, first_clock, layout, clocks)
    return _emitter_blocks(info, col, gauge)


def _gauge(
    records: Sequence[Record], first: dict[str, Clock], layout: _Clocks, clocks: bool
) -> np.ndarray:
    """The directions of the clock states that no data can see, as columns.

    Only differences of offsets enter a TDOA or a sync between two drones, so a group of
    clocks that nothing ties to the base clock (no finite prior, no measurement with a
    receiver on the base clock, no sync against the base) can all move by a common offset,
    and, if none has a finite rate prior either (and their priors are at one stamp), by a
    common rate. Those are exact null directions of the information; knowing them, the
    inversion needs no eigenvalue threshold (which stiff chains defeat: a near-zero density
    gives transitions 1e13 times the measurements' information).
    """
    if not clocks or not first:
        return np.zeros((layout.size, 0))
    parent = {d: d for d in first}

    def root(d: str) -> str:
        while parent[d] != d:
            d = parent[d]
        return d

    anchored: set[str] = set()  # drones read together with the base clock
    for r in records:
        pair: tuple[str | None, str | None] | None = None
        if isinstance(r, Tdoa):
            pair = (r.receiver_a, r.receiver_b)
        elif isinstance(r, ClockOffset):
            pair = (r.drone, r.peer)
        if pair is None:
            continue
        own = [d for d in pair if d in first and r.stamp >= first[d].stamp]
        if len(own) == 2:
            parent[root(own[0])] = root(own[1])
        elif len(own) == 1:
            anchored.add(own[0])
    groups: dict[str, list[str]] = {}
    for d in first:
        groups.setdefault(root(d), []).append(d)
    columns = []
    for members in groups.values():
        if any(d in anchored or first[d].offset_sigma_s is not None for d in members):
            continue
        offset = np.zeros(layout.size)
        for d in members:
            offset[layout.first[d] : layout.first[d] + 2 * layout.count(d) : 2] = 1.0
        columns.append(offset)
        stamps = {first[d].stamp for d in members}
        if any(first[d].drift_sigma is not None for d in members) or len(stamps) > 1:
            continue
        (t0,) = stamps
        rate = np.zeros(layout.size)
        for d in members:
            k0 = layout.first[d]
            n = layout.count(d)
            rate[k0 : k0 + 2 * n : 2] = layout.knots[d] - t0
            rate[k0 + 1 : k0 + 2 * n : 2] = 1.0
        columns.append(rate)
    if not columns:
        return np.zeros((layout.size, 0))
    return np.stack(columns, axis=1)


def _emitter_blocks(
    info: np.ndarray, col: dict[str, int], gauge: np.ndarray
) -> dict[str, np.ndarray]:
    """The emitters' blocks of the inverse of ``info``, the clocks' gauge aside.

    The clock states are eliminated (a Schur complement, by Cholesky: the states of a chain
    are well conditioned to eliminate however stiff it is) after the gauge directions are
    given unit information: ``info + G·Gᵀ`` is a generalised inverse's matrix when ``G``
    spans the null directions, and they move no emitter, so the emitters' blocks are those
    of any generalised inverse. What remains singular in the emitters' own 3n x 3n
    information (an emitter no data locate) gives that emitter a matrix of inf.
    """
    n_e = 3 * len(col)
    a = info[:n_e, :n_e]
    if info.shape[0] > n_e:
        c = info[n_e:, n_e:] + gauge[n_e:] @ gauge[n_e:].T * _scale(info[n_e:, n_e:])
        b = info[:n_e, n_e:]
        try:
            chol = np.linalg.cholesky(c)
            half = np.linalg.solve(chol, b.T)
            a = a - half.T @ half
        except np.linalg.LinAlgError:  # a clock no data and no prior fix: eigen fallback
            return _pseudo_inverse_blocks(info, col)
    return _pseudo_inverse_blocks(0.5 * (a + a.T), col)


def _scale(c: np.ndarray) -> float:
    """A typical diagonal of ``c``: the gauge's information at the matrix's own scale."""
    d = np.diag(c)
    return float(np.median(d[d > 0])) if np.any(d > 0) else 1.0


def _pseudo_inverse_blocks(info: np.ndarray, col: dict[str, int]) -> dict[str, np.ndarray]:
    """The emitters' blocks of the pseudo-inverse of ``info``; an emitter that a direction
    without information moves gets a matrix of inf."""
    eigval, eigvec = np.linalg.eigh(info)
    null = eigval <= 1e-12 * max(float(eigval[-1]), 1e-300)
    inv = np.where(null, 0.0, 1.0 / np.where(null, 1.0, eigval))
    cov = (eigvec * inv) @ eigvec.T
    out = {}
    for e, c in col.items():
        moved = np.abs(eigvec[c : c + 3, null]).max(initial=0.0) > 1e-6
        out[e] = np.full((3, 3), np.inf) if moved else cov[c : c + 3, c : c + 3].copy()
    return out
