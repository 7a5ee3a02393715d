"""Turn a :class:`~rfgraph.datasets.scenario.Scenario` into v1 records and a flight log.

Seeded and deterministic: every random draw comes from ``numpy.random.default_rng`` seeded
with ``[scenario.seed, stream, ids...]``, one stream per sensor and drone / pair / emitter,
so the same scenario gives identical records and changing one part of a scenario (another
outlier fraction, one more sensor) leaves the other draws unchanged.

Measurement models (true poses from :class:`~rfgraph.datasets.trajectory.Trajectory` at the
exact stamp of each measurement):

- Odometry, per drone at ``k / odometry_hz``: the odometry frame is the body frame at t = 0
  (so ``base_T_odom = base_T_body(0)``, rotated by the pad yaw). Each increment is the true
  ``body_{k-1}_T_body_k`` composed on the right with ``Expmap(xi)``, ``xi ~ N(0, diag(
  sigma_rot^2 I3, sigma_pos^2 I3))`` in GTSAM's Pose3 tangent order (rotation, translation),
  which is exactly the noise a ``BetweenFactor<Pose3>`` with those sigmas assumes; the
  message pose is the composition of the noisy increments and carries those sigmas.
- PosePrior at t = 0: position + N(0, sigma) per base axis; rotation ``R Exp(w)`` with
  ``w ~ N(0, sigma)`` per body axis.
- Altitude: true z + N(0, sigma). Ranges: true distance + N(0, sigma), floored at 0.
- Tdoa: ``(|e - p_a| - |e - p_b|) / c`` + noise per ``NoiseSpec.tdoa_noise_model``, for the
  pairs (ref, other) of the drones within hearing range, plus late arrivals (outliers) as
  described in ``Scenario.outlier_fraction``.
- Fdoa and the Odometry body velocity (``SensorSet.fdoa``, log format v1.2): see
  :mod:`.doppler`; a continuous-wave emitter gives Fdoa and no Tdoa.
- EmitterPrior: true value + N(0, sigma) on the known axes; unknown axes carry 0.
- Receiver clocks (``Scenario.clock``, log format v1.1; none by default, which leaves every
  other record as it was): each drone but the reference gets a clock drawn exactly
  (:mod:`.clocks`) at every odometry, emission and sync stamp, a Clock message at t = 0
  stating its prior, ``δ_a(t) − δ_b(t)`` added to each of its Tdoa, its ``δ`` in its Truth,
  and, with syncs, ClockOffset messages ``δ_drone − δ_peer`` (or ``δ_drone``) + N(0, sigma).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rfgraph.model import (
    SPEED_OF_LIGHT_M_S,
    Altitude,
    Clock,
    ClockOffset,
    EmitterPrior,
    Odometry,
    PosePrior,
    Quat,
    Range,
    Record,
    Tdoa,
    Truth,
)

from ._lie import expmap_se3, expmap_so3, inverse, quat_from_matrix
from .clocks import ClockTrack, simulate_clock
from .doppler import fdoa_records, noisy_body_velocity
from .scenario import Scenario
from .schedules import ranging_slots, tdoa_pairs
from .trajectory import Trajectory

LATE_ARRIVAL_M = (30.0, 300.0)
"""Range of the extra path length of a multipath late arrival, m (uniform)."""

# Random stream ids: one per kind of draw (never reorder; it would change every flight).
_EMITTERS, _POSE_PRIOR, _EMITTER_PRIOR, _ODOMETRY, _ALTITUDE = 1, 2, 3, 4, 5
_PEER_RANGE, _EMITTER_RANGE, _TDOA = 6, 7, 8
_CLOCK, _CLOCK_SYNC = 9, 10
_RANGING_PHASE = 11
_FDOA, _VELOCITY = 12, 13


@dataclass(frozen=True)
class LateArrival:
    """Ground truth of one TDOA outlier.

    Attributes:
        index: position of the Tdoa in ``SimulatedFlight.records``.
        receiver: the drone whose arrival was late (``receiver_a`` or ``receiver_b``).
        delay_m: the extra path length, m (the tdoa moved by +-delay_m / c).
    """

    index: int
    receiver: str
    delay_m: float


@dataclass(frozen=True, eq=False)
class SimulatedFlight:
    """A simulated flight: its records in stamp order and the truth behind them.

    Attributes:
        scenario: what was simulated.
        records: every v1 record, sorted by stamp (stable: ties keep generation order).
        trajectories: true trajectory per drone id (analytic: any time, not just stamps).
        base_p_emitter_m: true (3,) emitter position per emitter id, m.
        base_T_odom: (4, 4) pose of each drone's odometry frame in the base frame.
        late_arrivals: the TDOA outliers, in record order.
        clocks: the true receiver clock of each drone that runs on its own (none without
            ``Scenario.clock``).
    """

    scenario: Scenario
    records: tuple[Record, ...]
    trajectories: Mapping[str, Trajectory]
    base_p_emitter_m: Mapping[str, np.ndarray]
    base_T_odom: Mapping[str, np.ndarray]
    late_arrivals: tuple[LateArrival, ...]
    clocks: Mapping[str, ClockTrack] = field(default_factory=dict)

    @property
    def drone_ids(self) -> tuple[str, ...]:
        """Drone ids in scenario order."""
        return self.scenario.drone_ids

    @property
    def emitter_ids(self) -> tuple[str, ...]:
        """Emitter ids in order."""
        return self.scenario.emitters.ids

    def pose(self, drone: str, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True pose of ``drone`` at times ``t_s`` (s).

        Returns:
            (n, 3) base-frame positions (m) and (n, 3, 3) rotations ``base_R_body``.
        """
        return self.trajectories[drone].pose(t_s)

    def position(self, drone: str, t_s: np.ndarray) -> np.ndarray:
        """True (n, 3) base-frame positions of ``drone`` at times ``t_s`` (s), m."""
        return self.trajectories[drone].position(t_s)

    def emitter_positions(self) -> np.ndarray:
        """(m, 3) true emitter positions in ``emitter_ids`` order, m."""
        return np.array([self.base_p_emitter_m[e] for e in self.emitter_ids]).reshape(-1, 3)

    def counts(self) -> dict[str, int]:
        """Number of records per v1 schema name."""
        out: dict[str, int] = {}
        for r in self.records:
            out[r.SCHEMA] = out.get(r.SCHEMA, 0) + 1
        return out


def _stable_quats(rot: np.ndarray) -> list[Quat]:
    """(n, 3, 3) rotations -> unit quaternions (qx, qy, qz, qw) as tuples of floats.

    :mod:`rfgraph.model` keeps a quaternion whose norm is 1 to 1e-12 bit for bit, so these
    records survive a write/read round trip exactly.
    """
    q = quat_from_matrix(rot)
    return [(x, y, z, w) for x, y, z, w in (q / np.linalg.norm(q, axis=1)[:, None]).tolist()]


def _rng(scenario: Scenario, *stream: int) -> np.random.Generator:
    return np.random.default_rng([scenario.seed, *stream])


def _stamps(rng: np.random.Generator, rate_hz: float, t_end_s: float) -> np.ndarray:
    """Regular stamps at ``rate_hz`` from a random phase in [0, 1/rate), up to ``t_end_s``."""
    phase = rng.uniform(0.0, 1.0 / rate_hz)
    n = int(math.floor((t_end_s - phase) * rate_hz + 1e-9)) + 1 if t_end_s >= phase else 0
    return phase + np.arange(n) / rate_hz


def odometry_stamps(scenario: Scenario) -> np.ndarray:
    """The common odometry stamps ``k / odometry_hz``, k = 0..floor(duration * rate), s."""
    hz = scenario.rates.odometry_hz
    return np.arange(int(math.floor(scenario.duration_s * hz + 1e-9)) + 1) / hz


def emitter_truth(scenario: Scenario) -> np.ndarray:
    """(m, 3) true emitter positions: given, or drawn from the seed, m."""
    field = scenario.emitters
    if field.positions_m is not None:
        return np.array(field.positions_m, dtype=float).reshape(-1, 3)
    rng = _rng(scenario, _EMITTERS)
    r = np.sqrt(rng.uniform(field.min_radius_m**2, field.area_radius_m**2, field.count))
    theta = rng.uniform(0.0, 2.0 * math.pi, field.count)
    z = rng.uniform(*field.height_m, field.count)
    return np.stack([r * np.cos(theta), r * np.sin(theta), z], -1)


class _Collector:
    """Records and their stamps in generation order; sorted once at the end."""

    def __init__(self) -> None:
        self.records: list[Record] = []
        self.stamps: list[float] = []
        self.late: list[tuple[int, str, float]] = []

    def add(self, record: Record) -> int:
        self.records.append(record)
        self.stamps.append(record.stamp)
        return len(self.records) - 1

    def sorted(self) -> tuple[tuple[Record, ...], tuple[LateArrival, ...]]:
        order = np.argsort(np.asarray(self.stamps), kind="stable")
        where = np.empty_like(order)
        where[order] = np.arange(order.size)
        late = sorted(
            (LateArrival(int(where[i]), rx, d) for i, rx, d in self.late), key=lambda x: x.index
        )
        return tuple(self.records[i] for i in order), tuple(late)


def _odometry(
    sc: Scenario,
    i: int,
    traj: Trajectory,
    stamps: np.ndarray,
    out: _Collector,
    clock: ClockTrack | None = None,
) -> np.ndarray:
    """Odometry (and drone Truth) of drone ``i``; returns ``base_T_odom``."""
    drone = sc.drones[i].id
    sp, sr = sc.noise.odometry_sigma_position_m, sc.noise.odometry_sigma_rotation_rad
    base_T_body = traj.transforms(stamps)
    increments = inverse(base_T_body[:-1]) @ base_T_body[1:]
    sigmas = np.array([sr, sr, sr, sp, sp, sp])
    xi = _rng(sc, _ODOMETRY, i).standard_normal((increments.shape[0], 6)) * sigmas
    noisy = increments @ expmap_se3(xi)
    odom = np.empty_like(base_T_body)
    odom[0] = np.eye(4)
    for k in range(noisy.shape[0]):
        odom[k + 1] = odom[k] @ noisy[k]
    p, q = odom[:, :3, 3].tolist(), _stable_quats(odom[:, :3, :3])
    sp3, sr3 = (sp, sp, sp), (sr, sr, sr)
    t = stamps.tolist()
    if sc.sensors.fdoa:  # v1.2: the body velocity, with its own noise stream
        sv = sc.noise.velocity_sigma_m_s
        rng = _rng(sc, _VELOCITY, i)
        v = noisy_body_velocity(sc, rng, traj, stamps, float(stamps[-1]))
        for k in range(len(t)):
            out.add(Odometry(t[k], drone, p[k], q[k], sp3, sr3, v[k], (sv, sv, sv)))
    else:
        for k in range(len(t)):
            out.add(Odometry(t[k], drone, p[k], q[k], sp3, sr3))
    if sc.sensors.truth:
        tp = base_T_body[:, :3, 3].tolist()
        tq = _stable_quats(base_T_body[:, :3, :3])
        offsets = [None] * len(t) if clock is None else clock.offset_at(stamps).tolist()
        for k in range(len(t)):
            out.add(Truth(t[k], tp[k], drone=drone, base_q_xyzw=tq[k], clock_offset_s=offsets[k]))
    return base_T_body[0]


def _pose_prior(sc: Scenario, i: int, traj: Trajectory, out: _Collector) -> None:
    rng = _rng(sc, _POSE_PRIOR, i)
    sp, sr = sc.noise.prior_sigma_position_m, sc.noise.prior_sigma_rotation_rad
    p, rot = traj.pose(np.zeros(1))
    p_noisy = p[0] + rng.normal(0.0, sp, 3)
    r_noisy = rot[0] @ expmap_so3(rng.normal(0.0, sr, 3))
    q = _stable_quats(r_noisy[None])[0]
    out.add(PosePrior(0.0, sc.drones[i].id, p_noisy.tolist(), q, (sp,) * 3, (sr,) * 3))


def _altitude(sc: Scenario, i: int, traj: Trajectory, t_end: float, out: _Collector) -> None:
    rng = _rng(sc, _ALTITUDE, i)
    sigma = sc.noise.altitude_sigma_m
    t = _stamps(rng, sc.rates.altitude_hz, t_end)
    z = traj.position(t)[:, 2] + rng.normal(0.0, sigma, t.size)
    drone = sc.drones[i].id
    for tk, zk in zip(t.tolist(), z.tolist(), strict=True):
        out.add(Altitude(tk, drone, zk, sigma))


def _range_slots(
    sc: Scenario, n: int, t_end: float
) -> Iterator[tuple[int, int, np.random.Generator, np.ndarray]]:
    """(i, j, the pair's random stream, its stamps): every pair at ``peer_range_hz``, or the
    scenario's TDMA schedule."""
    if sc.schedule is None:
        for i in range(n):
            for j in range(i + 1, n):
                rng = _rng(sc, _PEER_RANGE, i, j)
                yield i, j, rng, _stamps(rng, sc.rates.peer_range_hz, t_end)
        return
    phase = float(_rng(sc, _RANGING_PHASE).uniform())
    for i, j, t in ranging_slots(sc.schedule, n, t_end, phase):
        yield i, j, _rng(sc, _PEER_RANGE, i, j), t


def _peer_ranges(sc: Scenario, trajs: list[Trajectory], t_end: float, out: _Collector) -> None:
    sigma = sc.noise.peer_range_sigma_m
    for i, j, rng, t in _range_slots(sc, len(trajs), t_end):
        d = np.linalg.norm(trajs[i].position(t) - trajs[j].position(t), axis=1)
        r = np.maximum(d + rng.normal(0.0, sigma, t.size), 0.0)
        keep = d <= sc.sensors.peer_range_max_m
        a, b = sc.drones[i].id, sc.drones[j].id
        for tk, rk in zip(t[keep].tolist(), r[keep].tolist(), strict=True):
            out.add(Range(tk, a, rk, sigma, peer=b))


def _emitter_ranges(
    sc: Scenario, trajs: list[Trajectory], emitters: np.ndarray, t_end: float, out: _Collector
) -> None:
    sigma = sc.noise.emitter_range_sigma_m
    ids = sc.emitters.ids
    for i, traj in enumerate(trajs):
        for m, e in enumerate(emitters):
            rng = _rng(sc, _EMITTER_RANGE, i, m)
            t = _stamps(rng, sc.rates.emitter_range_hz, t_end)
            d = np.linalg.norm(traj.position(t) - e, axis=1)
            r = np.maximum(d + rng.normal(0.0, sigma, t.size), 0.0)
            keep = d <= sc.emitters.hearing_range_m
            for tk, rk in zip(t[keep].tolist(), r[keep].tolist(), strict=True):
                out.add(Range(tk, sc.drones[i].id, rk, sigma, emitter=ids[m]))


def _emission_tdoa(
    sc: Scenario, rng: np.random.Generator, dist: np.ndarray, positions: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TDOA of n emissions heard by d drones at distances ``dist`` (n, d), m (``positions``
    (n, d, 3) of the drones, m, when the pairing needs them).

    Every candidate's noise and outlier variables are drawn up front with fixed shapes, so
    the hearing mask or the outlier fraction never shift the other draws.

    Returns:
        partner (n, d) the index of receiver a of drone j's pair; valid (n, d) mask of the
        pairs (partner, j); tdoa (n, d) in s; late (n, d) outlier mask; late_at_a (n, d)
        whether the late arrival is at receiver a; delay_m (n, d) extra path lengths, m.
    """
    n, nd = dist.shape
    sigma = sc.noise.tdoa_sigma_s
    pair_model = sc.noise.tdoa_noise_model == "pair"
    draw = rng.normal(0.0, sigma if pair_model else sigma / math.sqrt(2.0), (n, nd))
    late = rng.uniform(size=(n, nd)) < sc.outlier_fraction
    late_at_a = rng.uniform(size=(n, nd)) < 0.5
    delay_m = rng.uniform(*LATE_ARRIVAL_M, (n, nd))
    hear = dist <= sc.emitters.hearing_range_m
    pairing = "reference" if sc.schedule is None else sc.schedule.tdoa_pairing
    partner, valid = tdoa_pairs(pairing, hear, positions)
    rows = np.arange(n)[:, None]
    noise = draw if pair_model else draw[rows, partner] - draw
    tdoa = (dist[rows, partner] - dist) / SPEED_OF_LIGHT_M_S + noise
    tdoa += np.where(late, np.where(late_at_a, delay_m, -delay_m), 0.0) / SPEED_OF_LIGHT_M_S
    return partner, valid, tdoa, late, late_at_a, delay_m


def _emission_stamps(sc: Scenario, m: int, t_end: float) -> np.ndarray:
    """The emission stamps of emitter ``m``: the first draws of its TDOA stream."""
    return _stamps(_rng(sc, _TDOA, m), sc.rates.emission_hz, t_end)


def _tdoa(
    sc: Scenario,
    trajs: list[Trajectory],
    emitters: np.ndarray,
    t_end: float,
    out: _Collector,
    clocks: Mapping[str, ClockTrack],
) -> None:
    sigma = sc.noise.tdoa_sigma_s
    drones = sc.drone_ids
    first_cw = sc.emitters.count - sc.emitters.continuous_wave
    for m, (eid, e) in enumerate(zip(sc.emitters.ids, emitters, strict=True)):
        if m >= first_cw:  # a continuous carrier: no arrival time, no TDOA
            continue
        rng = _rng(sc, _TDOA, m)
        t = _stamps(rng, sc.rates.emission_hz, t_end)
        dist = np.stack([np.linalg.norm(tr.position(t) - e, axis=1) for tr in trajs], 1)
        nearest = sc.schedule is not None and sc.schedule.tdoa_pairing == "nearest"
        positions = np.stack([tr.position(t) for tr in trajs], 1) if nearest else None
        partner, valid, tdoa, late, late_at_a, delay_m = _emission_tdoa(sc, rng, dist, positions)
        if clocks:  # each receiver stamps its arrival on its own clock: + δ_a(t) − δ_b(t)
            zero = np.zeros(t.size)
            off = np.stack([clocks[d].offset_at(t) if d in clocks else zero for d in drones], 1)
            tdoa = tdoa + (off[np.arange(t.size)[:, None], partner] - off)
        for k, j in zip(*np.nonzero(valid), strict=True):
            a, b = drones[partner[k, j]], drones[j]
            idx = out.add(Tdoa(float(t[k]), eid, a, b, float(tdoa[k, j]), sigma))
            if late[k, j]:
                out.late.append((idx, a if late_at_a[k, j] else b, float(delay_m[k, j])))


def _emitter_priors(sc: Scenario, emitters: np.ndarray, out: _Collector) -> None:
    axes = sc.sensors.emitter_priors
    sxy, sz = sc.noise.emitter_prior_sigma_xy_m, sc.noise.emitter_prior_sigma_z_m
    for m, (eid, e) in enumerate(zip(sc.emitters.ids, emitters, strict=True)):
        noise = _rng(sc, _EMITTER_PRIOR, m).normal(0.0, 1.0, 3) * (sxy, sxy, sz)
        p = (e + noise).tolist()
        if axes == "z":
            out.add(EmitterPrior(0.0, eid, (0.0, 0.0, p[2]), (None, None, sz)))
        else:
            out.add(EmitterPrior(0.0, eid, p, (sxy, sxy, sz)))


def _sync_stamps(sc: Scenario, t_end: float) -> np.ndarray:
    """Sync times k * period, k >= 1, up to the end of the flight (none without syncs)."""
    if sc.clock is None or sc.clock.sync == "none":
        return np.zeros(0)
    period = sc.clock.sync_period_s
    return period * np.arange(1, int(math.floor(t_end / period + 1e-9)) + 1)


def _clocks(sc: Scenario, stamps: np.ndarray, t_end: float, out: _Collector) -> dict:
    """Draw the receiver clocks and write their Clock messages; {drone: ClockTrack}."""
    spec = sc.clock
    if spec is None:
        return {}
    times = [stamps, _sync_stamps(sc, t_end)]
    times += [_emission_stamps(sc, m, t_end) for m in range(sc.emitters.count)]
    grid = np.concatenate(times)
    tracks = {}
    for i, d in enumerate(sc.drone_ids):
        if d == spec.reference_drone:
            continue
        tracks[d] = simulate_clock(spec, _rng(sc, _CLOCK, i), grid)
        out.add(
            Clock(
                0.0,
                d,
                spec.offset_sigma_s,
                spec.drift_sigma,
                spec.offset_density_s_per_sqrt_s,
                spec.drift_density_per_sqrt_s,
            )
        )
    return tracks


def _clock_syncs(
    sc: Scenario, tracks: Mapping[str, ClockTrack], t_end: float, out: _Collector
) -> None:
    """ClockOffset messages: consecutive drones against each other, or each against the base."""
    spec = sc.clock
    t = _sync_stamps(sc, t_end)
    if spec is None or t.size == 0:
        return
    drones = sc.drone_ids
    pairs: list[tuple[str, str | None]]
    if spec.sync == "peers":
        pairs = [(drones[i], drones[i + 1]) for i in range(len(drones) - 1)]
    else:
        pairs = [(d, None) for d in drones if d in tracks]
    noise = _rng(sc, _CLOCK_SYNC).normal(0.0, spec.sync_sigma_s, (t.size, len(pairs)))

    def offset(d: str | None) -> np.ndarray:
        return tracks[d].offset_at(t) if d is not None and d in tracks else np.zeros(t.size)

    for j, (d, peer) in enumerate(pairs):
        measured = (offset(d) - offset(peer) + noise[:, j]).tolist()
        for tk, mk in zip(t.tolist(), measured, strict=True):
            out.add(ClockOffset(tk, d, mk, spec.sync_sigma_s, peer=peer))


def simulate(
    scenario: Scenario, progress: Callable[[str, float], None] | None = None
) -> SimulatedFlight:
    """Simulate a flight: every record of ``scenario`` plus the truth behind them.

    Args:
        scenario: what to simulate (validated when it was built).
        progress: called with (stage, fraction of the whole simulation done) as it goes.

    Returns:
        The flight; ``records`` are sorted by stamp and all lie within the odometry span.
    """
    sc = scenario
    tell = progress or (lambda stage, fraction: None)
    stamps = odometry_stamps(sc)
    t_end = float(stamps[-1])
    trajs = [Trajectory(d, t_end) for d in sc.drones]
    emitters = emitter_truth(sc)
    out = _Collector()
    clocks = _clocks(sc, stamps, t_end, out)
    if sc.sensors.emitter_priors != "none":
        _emitter_priors(sc, emitters, out)
    if sc.sensors.truth:
        for eid, e in zip(sc.emitters.ids, emitters.tolist(), strict=True):
            out.add(Truth(0.0, e, emitter=eid))
    base_T_odom = {}
    for i, traj in enumerate(trajs):
        if sc.sensors.pose_priors:
            _pose_prior(sc, i, traj, out)
        drone = sc.drones[i].id
        base_T_odom[drone] = _odometry(sc, i, traj, stamps, out, clocks.get(drone))
        if sc.sensors.altitude:
            _altitude(sc, i, traj, t_end, out)
        tell("drones", 0.5 * (i + 1) / len(trajs))
    if sc.sensors.peer_ranges:
        _peer_ranges(sc, trajs, t_end, out)
    tell("ranges", 0.6)
    if sc.sensors.emitter_ranges:
        _emitter_ranges(sc, trajs, emitters, t_end, out)
    tell("tdoa", 0.7)
    if sc.sensors.tdoa:
        _tdoa(sc, trajs, emitters, t_end, out, clocks)
    if sc.sensors.fdoa:
        for r in fdoa_records(
            sc, trajs, emitters, lambda m: _emission_stamps(sc, m, t_end),
            lambda m: _rng(sc, _FDOA, m), t_end, clocks,
        ):  # fmt: skip
            out.add(r)
    _clock_syncs(sc, clocks, t_end, out)
    tell("sorting", 0.85)
    records, late = out.sorted()
    return SimulatedFlight(
        scenario=sc,
        records=records,
        trajectories={d.id: tr for d, tr in zip(sc.drones, trajs, strict=True)},
        base_p_emitter_m={eid: e for eid, e in zip(sc.emitters.ids, emitters, strict=True)},
        base_T_odom=base_T_odom,
        late_arrivals=late,
        clocks=clocks,
    )


def write_flight(flight: SimulatedFlight, path: str | Path) -> Path:
    """Write a simulated flight's records as a v1 MCAP log (parent directories are created).

    Returns:
        The path written.
    """
    from rfgraph.io import write_log  # imported here: the simulator itself needs no I/O

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_log(path, flight.records)
    return path


def write_scenario_log(
    scenario: Scenario,
    path: str | Path,
    progress: Callable[[str, float], None] | None = None,
) -> Path:
    """Simulate ``scenario`` and write it to ``path`` as a v1 MCAP flight log.

    Args:
        scenario: what to simulate.
        path: output ``.mcap`` file (overwritten; parent directories are created).
        progress: called with (stage, fraction done) while simulating and writing.

    Returns:
        The path written.
    """
    flight = simulate(scenario, progress)
    if progress is not None:
        progress("writing", 0.9)
    written = write_flight(flight, path)
    if progress is not None:
        progress("written", 1.0)
    return written
