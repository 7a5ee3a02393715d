"""The measurement schedules of a team: which drone pairs range, and which pairs form TDOA.

A real UWB network cannot range every pair of a team every second: the channel carries a
team budget of two-way ranges per second, shared by time-division (TDMA) slots that go round
a fixed list of neighbour pairs. And a team does not difference every arrival against one
reference drone: each pair is chosen so that its two receivers are close (consecutive in the
formation, or nearest by geometry at the emission), which keeps the differences short and
spreads the load over the team. A :class:`TeamSchedule` in ``Scenario.schedule`` asks the
simulator for both; ``None`` there keeps the simulator's own (all pairs ranged at
``peer_range_hz``, TDOA against the first hearing drone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rfgraph.errors import ConfigError

TDOA_PAIRINGS = ("reference", "chain", "nearest")
"""How the drones that hear one emission are paired (see :class:`TeamSchedule`)."""


@dataclass(frozen=True)
class TeamSchedule:
    """A team's ranging and TDOA-pair schedule.

    Ranging: the team gets ``ranges_per_drone_hz`` x (number of drones) two-way ranges per
    second. Slot ``k`` (at ``phase + k / budget``) ranges pair ``k mod P`` of the ring of
    neighbour pairs ``(i, i + h mod N)``, ``h = 1..neighbours`` in scenario order (each pair
    once), so each pair is ranged every ``P / budget`` seconds.

    TDOA pairing of the drones that hear one emission (in scenario order):

    - ``reference``: the first hearing drone against each other one (the simulator's own);
    - ``chain``: each hearing drone against the next hearing one;
    - ``nearest``: each hearing drone against the hearing drone nearest to it at the
      emission (a pair chosen from both ends is kept once).

    Attributes:
        ranges_per_drone_hz: the ranging budget per drone, ranges/s (0: no peer ranges).
            Default 2.
        neighbours: ring neighbours each drone ranges on either side, >= 1. Default 2.
        tdoa_pairing: one of :data:`TDOA_PAIRINGS`. Default "chain".
    """

    ranges_per_drone_hz: float = 2.0
    neighbours: int = 2
    tdoa_pairing: str = "chain"

    def __post_init__(self) -> None:
        w = "TeamSchedule"
        hz = self.ranges_per_drone_hz
        if isinstance(hz, bool) or not isinstance(hz, int | float) or not math.isfinite(hz):
            raise ConfigError(f"{w}.ranges_per_drone_hz must be a finite number, got {hz!r}")
        if not 0.0 <= hz <= 1000.0:
            raise ConfigError(f"{w}.ranges_per_drone_hz must be in [0, 1000], got {hz:g}")
        object.__setattr__(self, "ranges_per_drone_hz", float(hz))
        k = self.neighbours
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ConfigError(f"{w}.neighbours must be an integer >= 1, got {k!r}")
        if self.tdoa_pairing not in TDOA_PAIRINGS:
            raise ConfigError(
                f"{w}.tdoa_pairing must be one of {', '.join(TDOA_PAIRINGS)}; "
                f"got {self.tdoa_pairing!r}"
            )


def ring_pairs(n_drones: int, neighbours: int) -> list[tuple[int, int]]:
    """The neighbour pairs ``(i, j)``, ``i < j``, of a ring of ``n_drones`` in slot order.

    Pairs go hop by hop (all first neighbours, then all second ones...), so a short flight
    still ranges each drone early; a pair reachable both ways round a small ring is listed
    once.
    """
    pairs: list[tuple[int, int]] = []
    seen: set[tuple[int, int]] = set()
    for hop in range(1, neighbours + 1):
        for i in range(n_drones):
            j = (i + hop) % n_drones
            pair = (min(i, j), max(i, j))
            if i != j and pair not in seen:
                seen.add(pair)
                pairs.append(pair)
    return pairs


def ranging_slots(
    schedule: TeamSchedule, n_drones: int, t_end_s: float, phase: float
) -> list[tuple[int, int, np.ndarray]]:
    """The TDMA ranging of a flight: per neighbour pair, the stamps it is ranged at.

    Args:
        schedule: the team's schedule.
        n_drones: drones in the team.
        t_end_s: last stamp of the flight, s.
        phase: stamp of slot 0 as a fraction of one slot, in ``[0, 1)`` (a random phase
            keeps the slots off the odometry stamps).

    Returns:
        ``(i, j, stamps)`` per pair in :func:`ring_pairs` order (pairs without a slot in the
        flight are left out).
    """
    budget_hz = schedule.ranges_per_drone_hz * n_drones
    pairs = ring_pairs(n_drones, schedule.neighbours)
    if budget_hz <= 0.0 or not pairs:
        return []
    phase_s = phase / budget_hz
    if t_end_s < phase_s:
        return []
    slots = int(math.floor((t_end_s - phase_s) * budget_hz + 1e-9)) + 1
    stamps = phase_s + np.arange(slots) / budget_hz
    out = []
    for p, (i, j) in enumerate(pairs):
        mine = stamps[p :: len(pairs)]
        if mine.size:
            out.append((i, j, mine))
    return out


def tdoa_pairs(
    pairing: str, hear: np.ndarray, positions_m: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Who is differenced with whom, for each emission.

    Args:
        pairing: one of :data:`TDOA_PAIRINGS`.
        hear: (n, d) mask of the drones that hear each of n emissions.
        positions_m: (n, d, 3) drone positions at each emission, m (``nearest`` only).

    Returns:
        ``partner`` (n, d) int: the drone index drone j is paired with at emission k
        (``receiver_a`` = partner, ``receiver_b`` = j, as the simulator's reference pairs
        are), and ``valid`` (n, d): whether drone j owns a pair at emission k. Each pair is
        owned by one drone, so per-drone noise draws stay one per pair.
    """
    n, d = hear.shape
    partner = np.zeros((n, d), dtype=int)
    valid = np.zeros((n, d), dtype=bool)
    if pairing == "reference":
        ref = np.argmax(hear, axis=1)
        partner[:] = ref[:, None]
        valid = hear & (np.arange(d)[None, :] != ref[:, None])
        return partner, valid
    if pairing == "chain":
        # the previous hearing drone: a running maximum of the hearing indices
        idx = np.where(hear, np.arange(d)[None, :], -1)
        prev = np.maximum.accumulate(idx, axis=1)
        prev = np.concatenate([np.full((n, 1), -1), prev[:, :-1]], axis=1)
        valid = hear & (prev >= 0)
        partner = np.where(valid, prev, 0)
        return partner, valid
    if pairing == "nearest":
        if positions_m is None:
            raise ConfigError("tdoa_pairs: 'nearest' needs the drone positions")
        gap = np.linalg.norm(positions_m[:, :, None, :] - positions_m[:, None, :, :], axis=-1)
        gap[:, np.arange(d), np.arange(d)] = np.inf
        gap = np.where(hear[:, None, :], gap, np.inf)
        nearest = np.argmin(gap, axis=2)
        has = hear & np.isfinite(np.take_along_axis(gap, nearest[..., None], 2)[..., 0])
        # drop j's pair when its partner chose j too and owns the pair (the lower index)
        rows = np.arange(n)[:, None]
        mutual = has & (nearest[rows, nearest] == np.arange(d)[None, :]) & has[rows, nearest]
        valid = has & ~(mutual & (nearest < np.arange(d)[None, :]))
        partner = np.where(valid, nearest, 0)
        return partner, valid
    raise ConfigError(f"tdoa_pairs: unknown pairing {pairing!r}")
