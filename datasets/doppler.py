"""Doppler in the simulator (log format v1.2): body velocities and FDOA of each emission.

- Velocity: the true body-frame velocity ``base_R_body(t)ᵀ · dp/dt`` at each odometry stamp
  (central differences of the analytic trajectory, 1 ms apart, one-sided at the ends), plus
  N(0, ``velocity_sigma_m_s``) per body axis, independent between messages as the format
  says. It goes into the Odometry message with its sigma.
- FDOA: at each emission stamp of an emitter (the same stamps as its TDOA), for the same
  pairs (a, b) as TDOA, ``fdoa = −(carrier/c)·(ṙ_a − ṙ_b) − carrier·(β_a − β_b)`` from the
  true poses and velocities at that stamp, plus N(0, ``fdoa_sigma_hz``). ``β`` is the
  receiver clock's drawn rate at the stamp (0 without a clock). A continuous-wave emitter
  (``EmitterField.continuous_wave``) gives these and no Tdoa.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from rfgraph.model import SPEED_OF_LIGHT_M_S, Fdoa

from .clocks import ClockTrack
from .scenario import Scenario
from .schedules import tdoa_pairs
from .trajectory import Trajectory

VELOCITY_STEP_S = 1e-3
"""Half the time step of the central difference that gives the true velocity, s."""


def base_velocity(traj: Trajectory, t_s: np.ndarray, t_end_s: float) -> np.ndarray:
    """(n, 3) true base-frame velocities at ``t_s``, m/s (one-sided within the flight)."""
    lo = np.clip(t_s - VELOCITY_STEP_S, 0.0, t_end_s)
    hi = np.clip(t_s + VELOCITY_STEP_S, 0.0, t_end_s)
    return (traj.position(hi) - traj.position(lo)) / (hi - lo)[:, None]


def body_velocity(traj: Trajectory, t_s: np.ndarray, t_end_s: float) -> np.ndarray:
    """(n, 3) true body-frame velocities at ``t_s``, m/s."""
    _, rot = traj.pose(t_s)
    return np.einsum("nji,nj->ni", rot, base_velocity(traj, t_s, t_end_s))


def noisy_body_velocity(
    sc: Scenario, rng: np.random.Generator, traj: Trajectory, t_s: np.ndarray, t_end_s: float
) -> list[tuple[float, float, float]]:
    """The odometry's measured body velocities at ``t_s`` (m/s), one tuple per stamp."""
    v = body_velocity(traj, t_s, t_end_s)
    v = v + rng.normal(0.0, sc.noise.velocity_sigma_m_s, v.shape)
    return [(x, y, z) for x, y, z in v.tolist()]


def drift_at(track: ClockTrack, t_s: np.ndarray) -> np.ndarray:
    """``β`` (s/s) at ``t_s``: the drawn rate at the last drawn time at or before each."""
    k = np.searchsorted(track.times_s, t_s, side="right") - 1
    return track.drift[np.maximum(k, 0)]


def fdoa_records(
    sc: Scenario,
    trajs: list[Trajectory],
    emitters: np.ndarray,
    stamps_of: Callable[[int], np.ndarray],
    rng_of: Callable[[int], np.random.Generator],
    t_end_s: float,
    clocks: Mapping[str, ClockTrack],
) -> list[Fdoa]:
    """Every Fdoa of the flight.

    Args:
        sc: the scenario.
        trajs: the drones' true trajectories, in scenario order.
        emitters: (m, 3) true emitter positions, m.
        stamps_of: emitter index -> its emission stamps, s.
        rng_of: emitter index -> the generator of its FDOA noise.
        t_end_s: the end of the flight, s.
        clocks: the drones' receiver clocks (absent: the base clock).
    """
    carrier = sc.emitters.carrier_hz
    sigma = sc.noise.fdoa_sigma_hz
    drones = sc.drone_ids
    out: list[Fdoa] = []
    pairing = "reference" if sc.schedule is None else sc.schedule.tdoa_pairing
    for m, (eid, e) in enumerate(zip(sc.emitters.ids, emitters, strict=True)):
        t = stamps_of(m)
        rng = rng_of(m)
        noise = rng.normal(0.0, sigma, (t.size, len(drones)))
        pos = np.stack([tr.position(t) for tr in trajs], 1)  # (n, d, 3)
        vel = np.stack([base_velocity(tr, t, t_end_s) for tr in trajs], 1)
        d = pos - e
        dist = np.linalg.norm(d, axis=2)
        rate = np.einsum("ndk,ndk->nd", d / np.maximum(dist, 1e-12)[:, :, None], vel)
        zero = np.zeros(t.size)
        beta = np.stack([drift_at(clocks[x], t) if x in clocks else zero for x in drones], 1)
        hear = dist <= sc.emitters.hearing_range_m
        partner, valid = tdoa_pairs(pairing, hear, pos)
        rows = np.arange(t.size)[:, None]
        shift = -(carrier / SPEED_OF_LIGHT_M_S) * rate - carrier * beta  # (n, d), Hz
        fdoa = shift[rows, partner] - shift + noise
        for k, j in zip(*np.nonzero(valid), strict=True):
            a, b = drones[partner[k, j]], drones[j]
            out.append(Fdoa(float(t[k]), eid, a, b, float(fdoa[k, j]), sigma, carrier))
    return out
