"""The online estimator's facade: records in, the estimate now out.

Records are added as they arrive; they may come out of order within ``reorder_window_s``
(:mod:`.reorder`). Each :meth:`OnlineEstimator.update` processes what is due through the same
:class:`~rfgraph.graph.assembler.GraphAssembler` as the batch smoother, gates measurements
against the current estimate (:mod:`.gate`), places emitters that have become observable
(same initialiser, from the current estimate of the trajectories; :mod:`.emitters`), and runs
one step of GTSAM's ``IncrementalFixedLagSmoother`` (:mod:`.window`). :meth:`finish` does the
same with everything queued, at the end of the stream.

While an emitter is unsettled its measurements are re-fitted now and then, and an emitter
that iSAM2 holds far from where the data put it is moved (``_recheck_placements``).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import gtsam
import numpy as np

from rfgraph.config import OnlineParams, SmootherParams
from rfgraph.errors import ConfigError, EstimationError
from rfgraph.estimation import observability, placement
from rfgraph.estimation.home import HomeVector, covariance_after, home_vector
from rfgraph.estimation.online.alignment import LateAlignment
from rfgraph.estimation.online.clock_gauge import OnlineClockGauge
from rfgraph.estimation.online.clock_placement import (
    CONFIRM_SPAN_S,
    OnlineClockPlacement,
    well_known,
)
from rfgraph.estimation.online.clock_rows import ClockRows
from rfgraph.estimation.online.clock_sigmas import ClockSigmas
from rfgraph.estimation.online.emitters import EmitterTrack, EmitterTracks
from rfgraph.estimation.online.gate import InnovationGate
from rfgraph.estimation.online.noise_adapt import NoiseAdapter
from rfgraph.estimation.online.reorder import ReorderBuffer
from rfgraph.estimation.online.window import PoseSnapshot, Window
from rfgraph.estimation.placement import Placement
from rfgraph.estimation.placement_clocks import PlacedEmitter
from rfgraph.estimation.posterior import Kernel
from rfgraph.estimation.shared import (
    UNTIED_DRONE,
    PositionOf,
    antenna,
    check_posterior,
    clock_bias_m,
    clock_rate_bias_m_s,
    counted_warnings,
    dead_reckoned,
    debiased,
    trajectory_arrays,
    trajectory_poses,
    unobservable_drone_warning,
    unobservable_trajectory,
)
from rfgraph.factors.clock import STATE_UNIT_M
from rfgraph.graph.assembler import (
    WEAK_ANCHOR_SIGMAS,
    Assembled,
    GraphAssembler,
    Measurement,
    pose_at,
)
from rfgraph.graph.keys import clock_key, is_clock_key
from rfgraph.graph.kinds import EMITTER_FIT_KINDS, GATED_KINDS, MeasurementKind
from rfgraph.graph.measurement import Row
from rfgraph.model import (
    RECORD_TYPES,
    SPEED_OF_LIGHT_M_S,
    ClockOffset,
    PosePrior,
    Record,
    Tdoa,
    Truth,
)
from rfgraph.results import (
    ClockTrack,
    DroneTrajectory,
    EmitterEstimate,
    RejectedMeasurement,
    Result,
    SolverReport,
)

TIE_IDS = ("drone", "peer", "receiver_a", "receiver_b")
"""The Measurement ids that name drones."""


def _keys_of(m: Measurement) -> tuple[int, ...]:
    """The window variables a measurement's factor is on: its poses, an FDOA's velocities."""
    if m.doppler is None:
        return m.pose_keys
    return (*m.pose_keys, *(k for side in m.doppler.velocity_reads for k, _ in side))


RECHECK_MIN_GAIN = 2.0
"""A re-check moves an emitter only if the fit's robust cost (chi-square units) is lower by
this much (a likelihood ratio of e): two hypotheses that tie do not trade places."""

STALL_SIGMA = 1.0
"""Sigma (m and rad) of the prior that re-anchors a drone whose odometry stalled past the lag."""

PROVISIONAL_CLOCK_SIGMAS_M = np.array([SPEED_OF_LIGHT_M_S * 1e-6, SPEED_OF_LIGHT_M_S * 1e-6])
"""Sigmas (m, m/s) of the weak prior on a take-off clock state whose Clock message states
nothing (a null sigma): 1 µs of offset and 1 ppm of rate, 300 m and 300 m/s of light travel,
far beyond a synced oscillator's, small enough for iSAM2's elimination."""

UNUSED_CLOCK_SIGMA_M = 1e12
"""Sigma (m) of that prior's other component, which the Clock prior holds."""

RETIRED_SIGMA_M = 1e4
"""Prior that keeps a retired emitter variable determinate once its factors are removed."""


@dataclass(frozen=True)
class EmitterState:
    """The current estimate of one emitter."""

    status: str
    """"ok" once placed and in the graph; "unobservable" while it cannot be placed yet."""
    position: np.ndarray | None = None
    covariance: np.ndarray | None = None
    reason: str = ""


@dataclass(frozen=True)
class Estimate:
    """What :meth:`OnlineEstimator.update` returns: the answer now."""

    stamp: float
    """Newest stamp processed (s); -inf before anything was processed."""
    poses: dict[str, gtsam.Pose3]
    """Each drone's pose at its newest Odometry message processed (base frame)."""
    emitters: dict[str, EmitterState]
    home: dict[str, HomeVector] = field(default_factory=dict)
    """Each drone's way home from its pose in ``poses`` (:mod:`rfgraph.estimation.home`)."""


@dataclass
class Counters:
    """Updates made and the latency of each (ms)."""

    updates: int = 0
    latencies_ms: list[float] = field(default_factory=list)


HOME_COVARIANCES_PER_UPDATE = 4
"""Drones whose newest-pose marginal (the home vector's covariance) an update refreshes; the
others keep theirs from earlier updates (a 24-drone team: each at most 6 updates old)."""


class OnlineEstimator:
    """iSAM2 estimator fed record by record.

    Example::

        est = OnlineEstimator()
        for record in stream:
            est.add(record)
            if time_to_publish:
                now = est.update()
                now.poses["d1"], now.emitters["e1"].position
        final = est.finish()
    """

    def __init__(self, params: SmootherParams | None = None, online: OnlineParams | None = None):
        self.params = params or SmootherParams()
        self.online = online or self.params.online
        if not self.params.attach.keyframe_s < self.online.lag_s:
            raise ConfigError(
                f"attach keyframe_s ({self.params.attach.keyframe_s:g} s) must be below the "
                f"online lag_s ({self.online.lag_s:g} s)"
            )
        # TDOA as one Python factor here, not in its pseudo-range form: iSAM2 puts the newest
        # variables last, so an offset would be eliminated after its poses, and Cholesky then
        # loses it to cancellation on very precise flights (an indeterminate system on a 3 mm
        # TDOA flight); the batch's COLAMD eliminates offsets first. The pairs of one
        # emission become one factor (PendingBatch.group_tdoa).
        self.asm = GraphAssembler.for_online(self.params)
        self.queue = ReorderBuffer(self.online.reorder_window_s)
        self.window = Window(self.online)
        self.emitters = EmitterTracks()
        self.gate = InnovationGate(self.online.gate_sigmas)
        o = self.online
        self.noise = (
            NoiseAdapter(o.adapt_half_life, o.adapt_min_samples, o.adapt_min_share)
            if o.adapt_noise
            else None
        )
        self.alignment = LateAlignment()
        self.counters = Counters()
        self._tied: set[str] = set()  # drones something other than odometry has touched
        # measurements made while their emitter waited, to be gated at the next update
        self._deferred: list[Row] = []
        self._placement_poses = PoseSnapshot(self.window)  # what placements are fitted to
        self._pose_cov: dict[str, np.ndarray] = {}  # drone -> marginal of its newest pose
        # receiver clocks (log format v1.1): the gauge decided as it flies, and the rows of
        # the keyframe clock states that left the window
        tol = self.params.attach.snap_tolerance_s
        self.clock_gauge = OnlineClockGauge(self.asm.clocks, self.asm.warn, tol)
        self.clock_rows = ClockRows()
        self.clock_sigmas = ClockSigmas(
            self.asm.clocks, self.window.joint_clock_covariance, self.window.in_isam
        )
        self._home_turn = 0  # where the round of home covariances (_home_due) goes on
        self.clock_placement = OnlineClockPlacement(self.asm.clocks, self.params.init)

    @property
    def rejected(self) -> list[RejectedMeasurement]:
        """The measurements the innovation gate rejected so far."""
        return self.gate.rejected

    @property
    def factorization(self) -> str:
        """The factorisation iSAM2 uses ("CHOLESKY" or "QR"; "" before the first step)."""
        return self.window.factorization

    # ------------------------------------------------------------------ input
    def add(self, record: Record) -> None:
        """Queue one record (Truth is ignored). Records older than what was already
        processed by more than the reorder window are dropped with a counted warning.

        Raises:
            TypeError: ``record`` is not an :mod:`rfgraph.model` record.
        """
        if not isinstance(record, RECORD_TYPES):
            raise TypeError(
                f"OnlineEstimator.add() takes an rfgraph record, not {type(record).__name__}"
            )
        if isinstance(record, Truth):
            return
        if isinstance(record, PosePrior):
            self.asm.priors.setdefault(record.drone, record)
        if self.noise is not None:
            record = self.noise.scaled(record)
        if not self.queue.push(record):
            self.asm.warn(f"dropped {record.SCHEMA}: arrived later than the reorder window")

    # ------------------------------------------------------------------ step
    def update(self, *, flush: bool = False) -> Estimate:
        """Process what is due and run one iSAM2 step; return the current estimate.

        Args:
            flush: deprecated spelling of :meth:`finish`.
        """
        if flush:
            warnings.warn(
                "OnlineEstimator.update(flush=True) is deprecated; call finish()",
                DeprecationWarning,
                stacklevel=2,
            )
            return self.finish()
        return self._step(final=False)

    def finish(self) -> Estimate:
        """The end of the stream: process everything queued, ignoring the reorder window,
        place every emitter that can be, and return the estimate."""
        return self._step(final=True)

    def _step(self, *, final: bool) -> Estimate:
        t0 = time.perf_counter()
        self.clock_sigmas.clear()
        self._drain(final)
        self._gate_deferred()
        if final:
            self.asm.finish()
        insert, heavy = self._heavy_work(final)
        deferred_from = self._insert_confirmed(final) if insert else math.inf
        remove = self._optional_work(final, heavy)
        self._commit(remove, deferred_from)
        self.alignment.refresh(self._pose_at)
        self.counters.updates += 1
        est = self._estimate()
        self.counters.latencies_ms.append(1e3 * (time.perf_counter() - t0))
        return est

    def _drain(self, final: bool) -> None:
        """The records the reorder window has passed, through the assembler."""
        for record in self.queue.due(everything=final):
            if isinstance(record, PosePrior) and self.asm.gauge_drone is not None:
                self._late_prior(record)
                continue
            if isinstance(record, Tdoa):
                floor = self.params.attach.min_measurement_sigma_m  # as the assembler
                self.clock_gauge.tdoa_sigma(max(record.sigma_m, floor))
            elif isinstance(record, ClockOffset):
                self.clock_placement.sync(record)
            self._take(self.asm.add(record))

    def _gate_deferred(self) -> None:
        """The measurements held while their emitter waited (see _insert_placement)."""
        for f, m in self._deferred:
            self._add_factor(f, m)
        self._deferred.clear()

    def _heavy_work(self, final: bool) -> tuple[bool, bool]:
        """Whether this update inserts the confirmed placements, and whether it is heavy.

        The costly updates are iSAM2's batch steps, which eliminate the whole window: a
        relinearisation and the insertion of a placed emitter (its factors span the window;
        see Window._relinearising_update for why the update after one is not). A confirmed
        placement waits for the next relinearisation (max_insert_wait_s), so that the two
        are one batch step; optional work, placement attempts and re-checks, waits for an
        update that is neither."""
        confirmed = self.emitters.confirmed()
        oldest = min((t.confirmed_at for t in confirmed), default=math.inf)
        relinearises = self.window.relinearises_next()
        insert = (
            final
            or self.queue.processed - oldest >= self.online.max_insert_wait_s
            or self.online.relinearize_skip <= 1
            or relinearises
        )
        return insert, relinearises or (insert and bool(confirmed))

    def _insert_confirmed(self, final: bool) -> float:
        """Insert the confirmed placements, in the order they were confirmed; returns the
        oldest stamp from which their measurements were deferred to the next update."""
        deferred_from = math.inf
        for track in self.emitters.confirmed():
            pl, confirmed_at = self.emitters.take_confirmed(track.emitter)
            self._insert_placement(track.emitter, pl, defer_after=None if final else confirmed_at)
            if not final:
                deferred_from = min(deferred_from, confirmed_at)
        return deferred_from

    def _optional_work(self, final: bool, heavy: bool) -> list[int]:
        """Placement attempts or one re-check (at most one of the two, and neither in a heavy
        update), and the retirement of misplaced emitters; returns the iSAM2 indices of the
        factors to remove. At the end of the stream every emitter is tried."""
        attempted = (final or not heavy) and self._place_emitters(force=final)
        remove = self._retire_misplaced()
        if final:
            if self.asm.unplaced():  # the end of the log: place again what was retired
                self._place_emitters(force=True)
        elif not (heavy or attempted):
            remove += self._recheck_placements()
        return remove

    def _commit(self, remove: list[int], deferred_from: float) -> None:
        """Group the TDOA pairs, then one iSAM2 step with the pending batch (if any)."""
        pending = self.window.pending
        pending.group_tdoa(self.asm.emitter_key_of, self.params.robust)
        remove, hold_at = self._clock_hold(remove)
        if pending.empty() and not remove:
            return
        owned = self.window.step(
            self.queue.processed,
            lag_s=self._effective_lag(),
            weakly_anchored=bool(self.asm.weakly_anchored),
            emitter_keys=[self.asm.emitter_key_of(t.emitter) for t in self.emitters.placed()],
            remove=remove,
            last_from=deferred_from,
            keys_since=self._keys_since,
            on_leaving=self._clocks_leaving if self.asm.clocks.clocks else None,
            clocked=bool(self.asm.clocks.clocks),
        )
        if hold_at is not None:
            self.clock_gauge.index = owned[hold_at][1]
        for owner, index in owned:
            if owner is not None:
                self.emitters[owner[0]].factor_indices.append((index, owner[1]))

    def _clock_hold(self, remove: list[int]) -> tuple[list[int], int | None]:
        """Put the clocks' gauge hold where it is wanted now (:mod:`.clock_gauge`): the
        indices of the factors to remove (with the old hold's), and the new hold's position
        in the pending batch (None: no new hold)."""
        gauge = self.clock_gauge
        wanted = gauge.wanted()
        if wanted == gauge.held:
            return remove, None
        if gauge.index is not None:
            remove = [*remove, gauge.index]
            gauge.index = None
        gauge.held = wanted
        if not wanted:
            return remove, None
        pending = self.window.pending
        pending.factors.append((gauge.hold_factor(wanted), None))
        return remove, len(pending.factors) - 1

    def _clocks_leaving(self, keys: list[int]) -> None:
        """Save the rows of the keyframe clock states about to leave the window: one joint
        query of iSAM2 per chunk that leaves (see docs/decisions.md for its cost)."""
        joint = self.window.joint_clock_covariance if self.params.covariances else None
        gauge = self.clock_gauge.reporting()
        self.clock_rows.save(self.asm.clocks, gauge, keys, self.window.clock, joint)

    def _keys_since(self, stamp: float) -> Iterable[int]:
        """Every drone's keyframes from ``stamp`` on (and the one before, with sparse
        keyframes: a measurement attaches to the nearest)."""
        keys: list[int] = []
        for tr in self.asm.tracks.values():
            i = bisect.bisect_left(tr.key_stamps, stamp - self.params.attach.keyframe_s)
            keys += tr.keys[i:]
        return keys

    def _effective_lag(self) -> float:
        """The lag, held open (no marginalisation, up to ``max_hold_s`` more) while an
        emitter is unsettled: placed less than ``settle_s`` ago, or waiting with enough data
        to be placed. Marginalising the factors of an emitter that is still far from its
        place bakes the wrong linearisation in for good; its held measurements would also
        leave the window before they could be added."""
        o = self.online
        now = self.queue.processed
        # From the first measurement of each unsettled emitter on, nothing is marginalised.
        waiting = [
            t.first_stamp(default=t.placed_at)
            for t in self.emitters.placed()
            if now - t.placed_at < o.settle_s
        ]
        for e in self.asm.unplaced():
            held = self.asm.held.get(e, [])
            if placement.worth_trying(held, self.params.init):
                waiting.append(min(m.stamp for m in held))
        if not waiting:
            return o.lag_s
        return min(max(o.lag_s, now - min(waiting) + o.lag_s), o.lag_s + o.max_hold_s)

    # ------------------------------------------------------------------ poses and factors
    def _take(self, out: Assembled) -> None:
        pose_stamps = {clock_key(p.key): p.stamp for p in out.poses}
        for p in out.poses:
            init = dead_reckoned(p, self.window.pose)
            self.window.add_pose(p.key, p.drone, p.stamp, init)
            if p.prev_key is not None and self.window.left(p.prev_key):
                # The drone's odometry stalled for longer than the lag: its last pose was
                # marginalised, so re-anchor the track where dead reckoning puts it.
                noise = gtsam.noiseModel.Isotropic.Sigma(6, STALL_SIGMA)
                self._push(gtsam.PriorFactorPose3(p.key, init, noise), None)
                self.asm.warn(
                    f"drone {p.drone}: odometry resumed after the smoother lag; re-anchored "
                    f"with a {STALL_SIGMA:g} m / rad prior"
                )
        for key, value in out.values:  # receiver clock states, before the factors on them
            # a keyframe's clock state leaves the window with its pose; a take-off state stays
            self.window.add_clock(key, value, pose_stamps.get(key))
            if key not in pose_stamps:
                self._provisional_clock_prior(key, value)
        for f, m in out.factors:
            self._add_factor(f, m)

    def _provisional_clock_prior(self, anchor_key: int, value: np.ndarray) -> None:
        """A take-off state whose Clock prior is null in a component (nothing known) gets a
        weak prior there (:data:`PROVISIONAL_CLOCK_SIGMAS_M`): iSAM2 cannot hold a variable
        nothing determines, and until TDOA enter the graph (with their emitter's placement)
        nothing does; the batch solves once with all of them."""
        c = next(c for c in self.asm.clocks.clocks.values() if c.anchor_key == anchor_key)
        null = (c.record.offset_sigma_s is None, c.record.drift_sigma is None)
        if not any(null):
            return
        sigmas = np.where(null, PROVISIONAL_CLOCK_SIGMAS_M, UNUSED_CLOCK_SIGMA_M)
        noise = gtsam.noiseModel.Diagonal.Sigmas(sigmas / STATE_UNIT_M)
        self._push(gtsam.PriorFactorVector(anchor_key, np.asarray(value), noise), None)

    def _add_factor(
        self, f: gtsam.NonlinearFactor | gtsam.NonlinearFactorGraph | None, m: Measurement
    ) -> None:
        if m.new_variable is not None:  # an FDOA's velocity: out with its poses' chunk
            key, value = m.new_variable
            self.window.add_variable(
                key, np.asarray(value), m.stamp + self.params.attach.keyframe_s
            )
        if any(self.window.left(k) for k in _keys_of(m)):
            self.asm.warn(f"dropped a {m.kind} measurement: its pose left the smoother window")
            return
        if not m.pose_keys and f is not None and _reads_left_clock(f, self.window.left):
            self.asm.warn(f"dropped a {m.kind}: its clock state left the smoother window")
            return
        if m.emitter is not None and m.kind in EMITTER_FIT_KINDS:
            self.emitters[m.emitter].measurements.append(m)
            if self._gate(m):
                return
        self._push(f, m)

    def _push(
        self, f: gtsam.NonlinearFactor | gtsam.NonlinearFactorGraph | None, m: Measurement | None
    ) -> None:
        """Queue a factor for the next iSAM2 update; ``f`` None: a TDOA pair, which waits
        for the other pairs of its emission (PendingBatch.group_tdoa)."""
        pending = self.window.pending
        if f is None and m is not None:
            pending.tdoa.setdefault((m.emitter, m.stamp), []).append(m)  # type: ignore[arg-type]
        if m is not None and (
            m.kind in GATED_KINDS
            or (m.kind == MeasurementKind.POSE_PRIOR and m.sigma_m < WEAK_ANCHOR_SIGMAS[3])
        ):  # a factor that ties its drones to the others or to the base
            self._tied.update(m.ids[k] for k in TIE_IDS if k in m.ids)
        if f is not None:
            owner = None if m is None or m.emitter is None else (m.emitter, m.pose_keys)
            pending.factors.append((f, owner))
            if m is not None:
                self.clock_gauge.see(m)

    def _gate(
        self,
        m: Measurement,
        e: np.ndarray | None = None,
        position_of: PositionOf | None = None,
        pose_of: Callable[[int], np.ndarray] | None = None,
    ) -> bool:
        """True (and recorded) when a measurement is rejected against the estimate (its
        emitter's, or ``e``) and the current poses (or ``position_of``)."""
        track = self.emitters.get(m.emitter)
        if track is None or track.covariance_m2 is None:
            return False
        if e is None:
            e = self._emitter_position(track.emitter)
        if position_of is None:
            position_of = lambda k, lever=None: antenna(self.window.pose(k), lever)  # noqa: E731
        bias = sigma = 0.0
        if m.clock_reads and m.kind == MeasurementKind.FDOA:  # the rates' bias (m/s)
            bias = clock_rate_bias_m_s(m, self.window.clock)
        elif m.clock_reads:  # the receivers' clock bias, and how well it is known now
            bias = clock_bias_m(m, self.window.clock)
            sigma = self.clock_sigmas.bias_sigma_m(m)
        if pose_of is None:
            pose_of = lambda k: self.window.pose(k).matrix()  # noqa: E731
        rejected = self.gate.rejects(
            m, e, track.covariance_m2, position_of, pose_of, bias_m=bias, bias_sigma_m=sigma
        )
        track.decisions.append(rejected)
        if self.noise is not None and not rejected:
            innovation, spread = self.gate.last
            self.noise.observe(m, innovation, spread, sigma * sigma)
        return rejected

    def _emitter_position(self, emitter: str) -> np.ndarray:
        return self.window.point(self.asm.emitter_key_of(emitter))

    def _debiased(
        self, measurements: list[Measurement], *, widened: bool = False
    ) -> list[Measurement]:
        """The measurements without their receiver clocks' bias at the current estimate:
        what the emitter fits (placement, re-check, posterior, observability) are given.

        ``widened``: a TDOA's sigma also holds its bias's (:mod:`.clock_sigmas`). Placements
        are fitted while the clocks are known only to their priors (hundreds of metres of
        bias after a minute on a TCXO): unwidened, a placement then followed the biases, and
        the wide gate of clocked TDOA let its TDOA teach the clocks the wrong emitter, against
        the ranges. The final checks take the TDOA as the smoother does."""
        if not self.asm.clocks.clocks:
            return measurements
        out = debiased(measurements, self.window.clock)
        if not widened:
            return out
        sig = self.clock_sigmas.bias_sigma_m
        return [
            dataclasses.replace(m, sigma_m=math.hypot(m.sigma_m, sig(m))) if m.clock_reads else m
            for m in out
        ]

    # ------------------------------------------------------------------ emitters
    def _confirmed(self, track: EmitterTrack, position: np.ndarray, sigma: float) -> bool:
        """Online placements are taken at the first moment the data allow, which is the
        least reliable one: a candidate counts only when the next attempt, with more data,
        lands within ``confirm_sigmas`` of it (a spurious minimum moves, a real one stays)."""
        previous = track.candidate
        track.candidate = (position, sigma)
        if previous is None:
            return False
        p0, s0 = previous
        return bool(np.linalg.norm(position - p0) <= self.online.confirm_sigmas * max(sigma, s0))

    def _place_emitters(self, *, force: bool) -> bool:
        """Placement attempts for the emitters that are due; True if any was made."""
        ip = self.params.init
        now = self.queue.processed
        confirmed = {t.emitter for t in self.emitters.confirmed()}
        due = [
            self.emitters[e]
            for e in self.asm.unplaced()
            if e not in confirmed
            and (
                force
                or (
                    now - self.emitters[e].tried_at >= self.online.place_interval_s
                    and placement.worth_trying(self.asm.held.get(e, []), ip)
                )
            )
        ]
        due.sort(key=lambda t: t.tried_at)
        clocked = bool(self.asm.clocks.clocks)
        if clocked and due and not force:  # one joint attempt: every waiting emitter
            due = [
                self.emitters[e]
                for e in self.asm.unplaced()
                if e not in confirmed and placement.worth_trying(self.asm.held.get(e, []), ip)
            ]
        elif not force:
            due = due[: self.online.max_placements_per_update]
        if not due:
            return False
        placements = self._clocked_placements(due, force=force) if clocked else {}
        for track in due:
            track.tried_at = now
            emitter = track.emitter
            pl = placements[emitter] if emitter in placements else self._place(emitter, force=force)
            if pl.position_m is None:
                track.reason = pl.reason
                continue
            if clocked and not force:
                agreed = self.clock_placement.confirmed(
                    emitter,
                    now,
                    pl.position_m,
                    pl.sigma_m,
                    self.online.confirm_sigmas,
                    self._receiver_sigma_m(),
                )
                if not agreed:
                    span = CONFIRM_SPAN_S
                    track.reason = f"placed, waiting for its attempts to agree over {span:g} s"
                    continue
            elif not force and not self._confirmed(track, pl.position_m, pl.sigma_m):
                track.reason = "placed once, waiting for a second attempt to agree"
                continue
            self.clock_placement.forget(emitter)
            if force:
                self._insert_placement(emitter, pl)
            else:  # at the next relinearisation (see _heavy_work)
                reason = "placed, entering the graph at the next relinearisation"
                self.emitters.confirm(emitter, pl, now, reason)
        return True

    def _receiver_sigma_m(self) -> float:
        """The RMS over the drones of their newest position's sigma (m, the marginals the
        home vectors use; 0 before any)."""
        traces = [float(np.trace(c[3:, 3:])) for c in self._pose_cov.values()]
        return math.sqrt(sum(traces) / len(traces)) if traces else 0.0

    def _clocked_placements(self, due: list[EmitterTrack], *, force: bool) -> dict[str, Placement]:
        """One attempt at the due emitters jointly with the receivers' clocks
        (:mod:`.clock_placement`), beside the confirmed emitters and the placed ones that
        iSAM2 knows well (their positions held: they pin the clocks); a placed emitter known
        worse (:func:`~.clock_placement.well_known`) is fitted again with the due ones
        instead, its outcome unused (iSAM2 has it): held where it is, it taught the fit the
        wrong clocks. Empty when the clock fit fails numerically: each emitter is then placed
        by :meth:`_place`, as the batch falls back."""
        placed: dict[str, PlacedEmitter] = {}
        waiting = {t.emitter: self.asm.held_measurements(t.emitter) for t in due}
        for t in self.emitters.placed():
            kept = self.gate.kept(t.measurements)
            if well_known(t.covariance_m2):
                placed[t.emitter] = PlacedEmitter(self._emitter_position(t.emitter), kept)
            else:
                waiting[t.emitter] = kept
        for t in self.emitters.confirmed():
            if t.placement is not None and t.placement.position_m is not None:
                held = self.asm.held_measurements(t.emitter)
                placed[t.emitter] = PlacedEmitter(t.placement.position_m, held)
        try:
            res = self.clock_placement.place(
                self.queue.processed,
                waiting,
                placed,
                self._placement_poses.pose,
                self.window.clock,
                {e: self.asm.emitter_priors.get(e, []) for e in waiting},
                force=force,
            )
        except np.linalg.LinAlgError:
            self.asm.warn("clock-aware placement failed numerically: emitters placed one by one")
            return {}
        verdict = self.clock_placement.online_verdict
        return {t.emitter: verdict(res.placements[t.emitter], force=force) for t in due}

    def _place(self, emitter: str, *, force: bool) -> Placement:
        """A placement attempt from the held measurements: the shared-clock fit on TDOA
        without their clock bias, their sigma widened by it (see :meth:`_debiased`)."""
        return placement.place_emitter(
            self._debiased(self.asm.held_measurements(emitter), widened=True),
            self._placement_poses.pose,
            self.asm.emitter_priors.get(emitter, []),
            self.params.init,
            force=force,
        )

    def _insert_placement(
        self,
        emitter: str,
        pl: Placement,
        position_of: PositionOf | None = None,
        defer_after: float | None = None,
    ) -> None:
        """Put a placed emitter into the graph with its held measurements, gated against
        the placement (``position_of``: pose key -> position; the placement cache). Those
        made after ``defer_after`` (while a confirmed placement waited to be inserted) are
        added at the next update instead, gated like any new measurement against the
        estimate and covariance of iSAM2, which knows the emitter by then: the placement's
        sigma, the largest of its axes and blind to the trajectories' errors, is the looser
        gate, and it is meant only for what placed the emitter."""
        position_of = position_of or self._placement_poses.position
        now = self.queue.processed
        key = self.asm.emitter_key_of(emitter)
        assert pl.position_m is not None  # only placements that succeeded are inserted
        self.window.pending.values.insert(key, pl.position_m)
        track = self.emitters.place(emitter, now, pl.sigma_m**2 * np.eye(3))
        self.window.pending.stamps[key] = now
        for f, m in self.asm.place_emitter(emitter):
            gated = m.kind in EMITTER_FIT_KINDS
            if gated and defer_after is not None and m.stamp > defer_after:
                self._deferred.append((f, m))
                continue
            if gated:
                track.measurements.append(m)
            if any(self.window.left(k) for k in _keys_of(m)):
                self.asm.warn(
                    "measurements older than the smoother lag placed their emitter but "
                    "were not added to the window"
                )
                continue
            if not (gated and self._gate(m, pl.position_m, position_of)):
                self._push(f, m)
        track.decisions.clear()  # judge the placement on what comes next
        self._placement_poses.clear()  # the next solve will move the trajectories

    def _retire_misplaced(self) -> list[int]:
        """Re-initialise emitters whose new measurements keep failing the gate.

        A misplaced emitter (a mirror solution, a local minimum) would otherwise reject the
        good measurements that could correct it. It is retired (:meth:`_retire`) and placed
        again, on a new key, from all of its measurements.
        """
        o = self.online
        remove: list[int] = []
        for track in self.emitters.placed():
            recent = track.decisions[-o.replace_window :]
            if len(recent) < o.replace_window or sum(recent) < o.replace_fraction * len(recent):
                continue
            remove += self._retire(track.emitter)
            self.asm.warn(
                f"emitter {track.emitter} re-initialised: its measurements kept failing the gate"
            )
        return remove

    def _retire(self, e: str) -> list[int]:
        """Take emitter ``e`` out of the graph so that it can be placed again on a new key:
        returns the iSAM2 indices of its factors to remove; its old variable is kept under a
        weak prior (iSAM2 cannot delete a variable), and its measurements are held again."""
        old_key = self.asm.emitter_key_of(e)
        track = self.emitters[e]
        # Factors on poses that left the window are already marginalised: not removable.
        remove = [
            i for i, keys in track.factor_indices if not any(self.window.left(k) for k in keys)
        ]
        pending = self.window.pending
        pending.drop_emitter(e)
        position = self._emitter_position(e)
        if pending.values.exists(old_key):
            pending.values.erase(old_key)
            pending.stamps.pop(old_key, None)
        else:
            noise = gtsam.noiseModel.Isotropic.Sigma(3, RETIRED_SIGMA_M)
            self._push(gtsam.PriorFactorPoint3(old_key, position, noise), None)
        self.gate.forget(e)
        deferred = [m for _, m in self._deferred if m.emitter == e]
        self._deferred[:] = [(f, m) for f, m in self._deferred if m.emitter != e]
        self.asm.replace_emitter(e, track.measurements + deferred)
        self.emitters.retire(e)
        self.clock_placement.forget(e)
        return remove

    def _recheck_placements(self) -> list[int]:
        """Move an unsettled emitter that the data place far from where iSAM2 has it.

        A placement taken early can sit in a flat valley of the cost (a far emitter, noisy
        TDOA) far from the minimum, and iSAM2 walks out of it by one relinearisation every
        ``relinearize_skip`` updates, slowly; a fresh fit from the same measurements and
        trajectories can be much closer. Every ``recheck_every_s`` while it is unsettled,
        each emitter is fitted again (:func:`~rfgraph.estimation.placement.refit_emitter`:
        the placement's fit from the estimate and from its mirror in the receivers' plane);
        if the fit lands more than ``recheck_sigmas`` of its sigma away at a cost lower by
        ``RECHECK_MIN_GAIN``, the emitter is retired and placed there. At most one fit per
        update; returns the indices of the factors to remove.
        """
        o = self.online
        now = self.queue.processed
        if o.recheck_every_s <= 0:
            return []

        def last_checked(t: EmitterTrack) -> float:
            return t.placed_at if t.rechecked_at is None else t.rechecked_at

        due = [
            t
            for t in self.emitters.placed()
            if now - t.placed_at < o.settle_s and now - last_checked(t) >= o.recheck_every_s
        ]
        if not due:
            return []
        # one fit per update, the emitter waiting longest first (emitters inserted together
        # fall due together)
        track = min(due, key=last_checked)
        track.rechecked_at = now
        e = track.emitter
        meas = self._debiased(track.measurements, widened=True)
        priors = self.asm.emitter_priors.get(e, [])

        poses = PoseSnapshot(self.window)  # this re-check's current poses (fit and cost)

        # from the estimate and its mirror (the best of the two; the costs decide below)
        current = self._emitter_position(e)
        pl = placement.refit_emitter(meas, poses.pose, priors, current, self.params.init)
        if pl.position_m is None:
            return []
        if np.linalg.norm(pl.position_m - current) <= o.recheck_sigmas * pl.sigma_m:
            return []
        cost_now, cost_fit = placement.placement_cost(
            meas, poses.pose, priors, np.vstack([current, pl.position_m])
        )
        if not cost_fit < cost_now - RECHECK_MIN_GAIN:
            return []
        remove = self._retire(e)
        self._insert_placement(e, pl, poses.position)
        self.asm.warn(
            f"emitter {e} moved: a new fit of its measurements put it "
            f"{np.linalg.norm(pl.position_m - current):.0f} m from its estimate"
        )
        return remove

    # ------------------------------------------------------------------ frames
    def _late_prior(self, prior: PosePrior) -> None:
        """A PosePrior after the frame was fixed to the gauge drone's first pose: the
        answers are moved into the base frame by a rigid alignment (:mod:`.alignment`)."""
        self.alignment.add(prior)
        self.asm.warn(
            "PosePrior after the frame was fixed to the first pose of drone "
            f"{self.asm.gauge_drone}: answers are moved into the base frame by a rigid "
            "alignment to these priors, whose uncertainty the covariances leave out (the "
            "batch smoother uses them as factors)"
        )

    def _pose_at(self, drone: str, stamp: float) -> gtsam.Pose3 | None:
        """A drone's estimated pose at ``stamp`` (interpolated between its keyframes), or
        None outside its keyframes' span."""
        tr = self.asm.tracks.get(drone)
        if tr is None or not tr.keys or not tr.key_stamps[0] <= stamp <= tr.key_stamps[-1]:
            return None
        return pose_at(tr.key_stamps, lambda i: self.window.pose(tr.keys[i]), stamp)

    # ------------------------------------------------------------------ output
    def _estimate(self, *, check: bool = False, final: bool = False) -> Estimate:
        """The current estimate; ``check``: emitter covariances checked beyond the Laplace
        approximation (:mod:`rfgraph.estimation.posterior`; tens of ms per emitter, so only
        for the final result); ``final``: each emitter judged by
        :func:`rfgraph.estimation.observability.judge` (the final result)."""
        poses = {d: self._latest_pose(d, k) for d, k in self.window.last_key.items()}
        emitters: dict[str, EmitterState] = {}
        T = self.alignment.base_T_internal
        every = max(self.online.covariance_every, 1)
        fresh_cov = self.counters.updates % every == 0
        for e in self.asm.emitter_index:
            track = self.emitters.get(e)
            if track is None or not track.placed:
                reason = track.reason if track is not None else "not placed yet"
                emitters[e] = EmitterState("unobservable", reason=reason)
                continue
            key = self.asm.emitter_key_of(e)
            if fresh_cov or track.covariance_m2 is None:
                try:
                    track.covariance_m2 = self.window.marginal_covariance(key)
                except (RuntimeError, IndexError):  # IndexError: a key not in the Bayes tree
                    track.covariance_m2 = None
            position, cov = self._emitter_position(e), track.covariance_m2
            if check and cov is not None:
                cov = self._checked_covariance(track, position, cov)
            if final:  # the final result: is the estimate fixed by its data?
                verdict = self._judge(track, position, cov)
                if not verdict.ok:
                    emitters[e] = EmitterState("unobservable", reason=verdict.reason)
                    continue
            if T is not None:
                R = T.rotation().matrix()
                position = np.asarray(T.transformFrom(position))
                cov = None if cov is None else R @ cov @ R.T
            emitters[e] = EmitterState("ok", position, cov)
        due = self._home_due(list(poses), fresh_cov)
        home = {
            d: home_vector(p.matrix(), self._pose_covariance(d, d in due)) for d, p in poses.items()
        }
        return Estimate(self.queue.processed, poses, emitters, home)

    def _home_due(self, drones: list[str], fresh: bool) -> set[str]:
        """The drones whose home covariance is refreshed this update: at most
        ``HOME_COVARIANCES_PER_UPDATE`` of them in turn (each is a Bayes-tree marginal, and a
        team's would grow every update with the team); a drone without one yet gets it
        anyway (:meth:`_pose_covariance`)."""
        if not fresh or not drones:
            return set()
        n = len(drones)
        start = self._home_turn % n
        self._home_turn = start + min(HOME_COVARIANCES_PER_UPDATE, n)
        return {drones[(start + i) % n] for i in range(min(HOME_COVARIANCES_PER_UPDATE, n))}

    def _pose_covariance(self, drone: str, fresh: bool) -> np.ndarray | None:
        """The 6x6 marginal of a drone's newest pose (body frame, unchanged by the base
        alignment), carried from its keyframe over the odometry since; the previous one
        while the keyframe has left the window or between ``covariance_every`` updates."""
        key = self.window.last_key.get(drone)
        if key is None:
            return None
        due = fresh or drone not in self._pose_cov
        if due and self.window.smoother is not None and not self.window.left(key):
            try:
                cov: np.ndarray | None = self.window.marginal_covariance(key)
            except (RuntimeError, IndexError, ValueError):  # not in iSAM2 yet, indeterminate
                cov = None
            offsets = self.asm.odometry_offsets(drone)
            _, keys = self.asm.odometry_keys(drone)
            if cov is not None and offsets and keys and keys[-1] == key:
                cov = covariance_after(cov, offsets[-1].matrix())
            if cov is None:
                self._pose_cov.pop(drone, None)
            else:
                self._pose_cov[drone] = cov
        return self._pose_cov.get(drone)

    def _checked_covariance(
        self, track: EmitterTrack, position: np.ndarray, cov: np.ndarray
    ) -> np.ndarray:
        """An emitter's covariance widened where its posterior is not Gaussian (solve frame;
        the measurements the gate kept, at the current trajectories)."""
        meas = self._debiased(self.gate.kept(track.measurements))
        # EmitterPriors are base-frame: they hold in the solve frame only without alignment
        aligned = self.alignment.base_T_internal is not None
        priors = [] if aligned else self.asm.emitter_priors.get(track.emitter, [])
        pose_of = lambda key: self.window.pose(key).matrix()  # noqa: E731
        return check_posterior(self.params, meas, pose_of, priors, position).covariance(cov)

    def _judge(
        self, track: EmitterTrack, position: np.ndarray, cov: np.ndarray | None
    ) -> observability.Verdict:
        """:func:`rfgraph.estimation.observability.judge` on an emitter in the solve frame,
        from the measurements the gate kept (as :meth:`_checked_covariance`)."""
        meas = self._debiased(self.gate.kept(track.measurements))
        aligned = self.alignment.base_T_internal is not None
        priors = [] if aligned else self.asm.emitter_priors.get(track.emitter, [])
        rb = self.params.robust
        return observability.judge(
            meas,
            lambda key: self.window.pose(key).matrix(),
            priors,
            position,
            cov,
            kernel=Kernel.of(rb.kernel, rb.kernel_k),
            init=self.params.init,
        )

    def _latest_pose(self, drone: str, key: int) -> gtsam.Pose3:
        """A drone's pose at its newest Odometry message: its newest keyframe's estimate,
        composed with the odometry since (sparse keyframes are up to keyframe_s behind)."""
        pose = self.alignment.out(self.window.pose(key))
        offsets = self.asm.odometry_offsets(drone)
        _, keys = self.asm.odometry_keys(drone)
        if offsets and keys and keys[-1] == key:
            pose = pose.compose(offsets[-1])
        return pose

    def trajectory(self, drone: str) -> tuple[np.ndarray, list[gtsam.Pose3]]:
        """The smoothed trajectory so far: stamps (s) and base-frame poses, one per Odometry
        message processed (between keyframes, the keyframe's estimate composed with the
        odometry since it).

        Raises:
            EstimationError: no Odometry of ``drone`` has been processed (yet).
        """
        tr = self.asm.tracks.get(drone)
        if tr is None or not tr.odometry_keys:
            known = ", ".join(sorted(d for d, t in self.asm.tracks.items() if t.odometry_keys))
            raise EstimationError(
                f"online: no trajectory of drone {drone!r} yet (no Odometry of it processed "
                f"by an update; drones so far: {known or 'none'})"
            )
        stamps, keys = self.asm.odometry_keys(drone)
        offsets = self.asm.odometry_offsets(drone)
        pose_of = lambda k: self.alignment.out(self.window.pose(k))  # noqa: E731
        return np.asarray(stamps), trajectory_poses(keys, offsets, pose_of)

    def result(self) -> Result:
        """Everything so far as a :class:`Result` (same shape as the batch smoother's); the
        emitter covariances are checked beyond the Laplace approximation
        (``posterior_check``)."""
        est = self._estimate(check=self.params.posterior_check, final=True)
        drones: dict[str, DroneTrajectory] = {}
        untied = []
        late = self.alignment.drones()
        for d, tr in self.asm.tracks.items():
            if not tr.odometry_keys:
                continue
            stamps, poses = self.trajectory(d)
            if d not in self._tied and d not in late:
                # Only odometry and the weak start prior: where it flew is a guess. The batch
                # smoother finds such a drone indeterminate; both report it the same way.
                untied.append(unobservable_drone_warning(d, UNTIED_DRONE))
                drones[d] = unobservable_trajectory(d, stamps)
                continue
            xyz, quat = trajectory_arrays(poses)
            cov = self._pose_covariance(d, True)
            drones[d] = DroneTrajectory(d, "ok", stamps, xyz, quat, final_covariance=cov)
        emitters = {}
        for e, s in est.emitters.items():
            if s.status == "ok":
                emitters[e] = EmitterEstimate(e, "ok", s.position, s.covariance)
            else:
                emitters[e] = EmitterEstimate(e, "unobservable", reason=s.reason)
                untied.append(f"emitter {e} unobservable: {s.reason}")
        lat = self.counters.latencies_ms
        solver = SolverReport(
            "converged" if lat else "failed",
            len(lat),
            math.nan,
            math.nan,
            "iSAM2 fixed-lag smoother",
        )
        clocks = self._clock_tracks(
            {d: UNTIED_DRONE for d, t in drones.items() if t.status != "ok"}
        )
        for name, ct in clocks.items():
            if ct.status != "ok":
                untied.append(f"clock of drone {name} {ct.reason}")
        warnings = counted_warnings(self.asm.warnings) + untied
        return Result(drones, emitters, solver, warnings, list(self.rejected), {}, clocks)

    def _clock_tracks(self, dropped: dict[str, str]) -> dict[str, ClockTrack]:
        """The receiver clocks' estimates: the rows saved as their states left the window,
        and those still in it (:mod:`.clock_rows`)."""
        if not self.asm.clocks.clocks or self.window.isam is None:
            return {}
        joint = self.window.joint_clock_covariance if self.params.covariances else None
        return self.clock_rows.tracks(
            self.asm.clocks,
            self.clock_gauge.reporting(),
            lambda k: not self.window.left(k),
            self.window.clock,
            joint,
            dropped,
        )


def _reads_left_clock(f: object, left: Callable[[int], bool]) -> bool:
    """Whether a clock factor (a Clock prior or a ClockOffset, on no pose) reads a clock
    state that left the window."""
    keys = getattr(f, "keys", None)
    return keys is not None and any(is_clock_key(k) and left(k) for k in keys())
