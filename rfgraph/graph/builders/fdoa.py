"""FDOA (log format v1.2): a pair's measurement, its velocity nuisance variables, its factor.

An Fdoa becomes a range-rate difference ``−fdoa · c / carrier`` (m/s) with sigma
``sigma · c / carrier`` (:mod:`rfgraph.factors.fdoa`). Each receiver's velocity at the stamp
is read from the Odometry messages around it: one nuisance variable (key ``v``) per message
that some FDOA needs, in that message's body frame, held by a prior at its measured velocity
and sigma (``sigma_velocity``, else ``[odometry] sigma_velocity_m_s``), and shared by every
FDOA near that message, whatever its emitter or partner: the velocity error is one error of
that drone at that time, not one per measurement. Between two messages the velocity is their
linear interpolation (weights on the two variables), as the format says.

An FDOA whose receiver has no velocity at its stamp (a v1.1 logger, an Odometry message
without ``velocity`` on either side of the stamp) is dropped with a counted warning.

With sparse keyframes the pose variable is the nearest keyframe: the antenna is on the lever
the keyframes give, the velocity is rotated by the body's rotation at the stamp relative to
the keyframe, and the sigma grows by what that rotation's odometry variance does to the
velocity (``|v|² · max rotation variance`` per receiver, in m²/s²).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import gtsam
import numpy as np

from rfgraph import factors as F
from rfgraph.graph.builders import Robust
from rfgraph.graph.keys import velocity_key
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Assembled, Doppler, Levers, Measurement, Row, Vec3
from rfgraph.graph.track import DroneTrack
from rfgraph.model import Fdoa, Odometry

if TYPE_CHECKING:  # the assembler imports this module
    from rfgraph.graph.assembler import GraphAssembler

NO_VELOCITY = (
    "dropped rfgraph.Fdoa: a receiver has no velocity at its stamp (Odometry without velocity)"
)
"""The counted warning of an FDOA whose receiver's odometry gives no velocity there."""


@dataclass
class _DroneVelocities:
    stamps: list[float] = field(default_factory=list)
    velocity: list[Vec3 | None] = field(default_factory=list)
    sigma: list[Vec3 | None] = field(default_factory=list)


class Velocities:
    """Every drone's Odometry velocities, and the nuisance variables made of them so far."""

    def __init__(self, default_sigma_m_s: float) -> None:
        self.default_sigma_m_s = default_sigma_m_s
        self._drones: dict[str, _DroneVelocities] = {}
        self._made: set[int] = set()

    def add(self, msg: Odometry) -> None:
        """Record one Odometry message (stamp order per drone, as the assembler takes them)."""
        d = self._drones.setdefault(msg.drone, _DroneVelocities())
        if d.stamps and msg.stamp < d.stamps[-1]:
            return  # dropped by the assembler too (back in time)
        d.stamps.append(msg.stamp)
        d.velocity.append(msg.body_v_m_s)
        d.sigma.append(msg.sigma_velocity_m_s)

    def reads(
        self, tr: DroneTrack, stamp: float, tol: float
    ) -> tuple[tuple[tuple[int, float], ...], np.ndarray, list[Row]] | None:
        """The velocity reads of ``tr``'s drone at ``stamp``, the measured body velocity
        there (m/s), and the prior rows of the variables not made yet (:meth:`commit` them
        when the measurement is kept). None when a message read has no velocity."""
        d = self._drones.get(tr.drone)
        if d is None or not d.stamps:
            return None
        i = bisect.bisect_right(d.stamps, stamp) - 1
        if i < 0:
            picks = [(0, 1.0)]
        elif stamp - d.stamps[i] <= tol or i + 1 == len(d.stamps):
            picks = [(i, 1.0)]
        elif d.stamps[i + 1] - stamp <= tol:
            picks = [(i + 1, 1.0)]
        else:
            w = (stamp - d.stamps[i]) / (d.stamps[i + 1] - d.stamps[i])
            picks = [(i, 1.0 - w), (i + 1, w)]
        measured = np.zeros(3)
        reads, rows = [], []
        for j, w in picks:
            v = d.velocity[j]
            if v is None:
                return None
            key = velocity_key(tr.index, j)
            if key not in self._made:
                sigma = d.sigma[j] or (self.default_sigma_m_s,) * 3
                rows.append(_prior_row(tr.drone, d.stamps[j], key, v, sigma))
            measured += w * np.asarray(v)
            reads.append((key, w))
        return tuple(reads), measured, rows

    def commit(self, rows: list[Row], out: Assembled) -> None:
        """Add the prior rows of velocity variables not made yet to ``out``."""
        for row in rows:
            key = cast(tuple[int, Vec3], row[1].new_variable)[0]
            if key not in self._made:
                self._made.add(key)
                out.factors.append(row)


def _prior_row(drone: str, stamp: float, key: int, v: Vec3, sigma: Vec3) -> Row:
    m = Measurement(
        MeasurementKind.VELOCITY, stamp, {"drone": drone}, (), None, 0.0, max(sigma),
        new_variable=(key, v),
    )  # fmt: skip
    return F.velocity_prior_factor(key, v, sigma), m


def measurement(r: Fdoa, keys: tuple[int, ...], levers: Levers, sigma_m_s: float) -> Measurement:
    """The FDOA's measurement without its velocities (:func:`assemble` adds them)."""
    ids = {"emitter": r.emitter, "receiver_a": r.receiver_a, "receiver_b": r.receiver_b}
    value = F.rate_difference_m_s(r.fdoa_hz, r.carrier_hz)
    return Measurement(
        MeasurementKind.FDOA, r.stamp, ids, keys, r.emitter, value, sigma_m_s, None, levers
    )


def assemble(asm: GraphAssembler, r: Fdoa) -> Assembled:
    """An attached Fdoa's rows: the priors of new velocity variables and its factor (held
    while its emitter is unplaced); nothing, warned, without velocities."""
    out = Assembled()
    tol = asm.params.attach.snap_tolerance_s
    tracks = [asm.tracks[r.receiver_a], asm.tracks[r.receiver_b]]
    sigma = F.rate_sigma_m_s(r.sigma_hz, r.carrier_hz)
    keys, levers, _ = asm.keyframes.attach(tracks, r.stamp, 0.0)  # its sigma is in metres
    reads, rotations, key_v = [], [], []
    rows: list[Row] = []
    extra_var = 0.0
    for tr in tracks:
        got = asm.velocities.reads(tr, r.stamp, tol)
        if got is None:
            asm.warn(NO_VELOCITY)
            return out
        read, v_body, new = got
        rows += new
        offset = asm.keyframes.offset_at(tr, r.stamp)
        rot = None if offset is None else offset[0].rotation().matrix()
        if offset is not None:
            extra_var += float(v_body @ v_body) * float(np.max(offset[1][:3]))
        reads.append(read)
        rotations.append(None if rot is None else tuple(rot.ravel().tolist()))
        kv = v_body if rot is None else rot @ v_body
        key_v.append(cast(Vec3, tuple(kv.tolist())))
    asm.velocities.commit(rows, out)
    # receivers on their own clocks (v1.1): each reads its rate state, and the rate's random
    # walk between that state and the stamp is part of the measurement's variance
    clock_reads, _ = asm.clock_reads_at(tracks, keys, r.stamp, out)
    extra_var += sum(
        asm.clocks.rate_walk_variance_m2(tr.drone, cr)
        for tr, cr in zip(tracks, clock_reads, strict=True)
    )
    m = measurement(r, keys, levers, math.sqrt(sigma * sigma + extra_var))
    if any(clock_reads):
        m = dataclasses.replace(m, clock_reads=clock_reads)
    doppler = Doppler((reads[0], reads[1]), (rotations[0], rotations[1]), (key_v[0], key_v[1]))
    m = dataclasses.replace(m, doppler=doppler)
    asm.emitter_key_of(r.emitter)
    if r.emitter not in asm.placed:
        asm.held[r.emitter].append(m)
        return out
    out.factors.append((asm.factor(m), m))
    return out


def _rotation(flat: tuple[float, ...] | None) -> np.ndarray | None:
    return None if flat is None else np.asarray(flat, dtype=float).reshape(3, 3)


def factor(m: Measurement, emitter_key: int, robust: Robust) -> gtsam.NonlinearFactor:
    """The FDOA factor of an assembled measurement on the emitter's current key."""
    dop = m.doppler
    if dop is None:  # assemble() always sets it
        raise ValueError(f"FDOA at stamp {m.stamp} has no velocity reads")
    return F.fdoa_factor(
        m.pose_keys[0], m.pose_keys[1], emitter_key, m.value, m.sigma_m,
        velocity_a=dop.velocity_reads[0], velocity_b=dop.velocity_reads[1],
        key_R_body_a=_rotation(dop.key_R_body[0]), key_R_body_b=_rotation(dop.key_R_body[1]),
        clock_a=m.clock_reads[0] if m.clock_reads else (),
        clock_b=m.clock_reads[1] if m.clock_reads else (),
        robust=robust.robust, robust_k=robust.robust_k, body_t_antenna=m.levers or None,
    )  # fmt: skip
