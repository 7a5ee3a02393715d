"""Incremental (iSAM2) estimation while the team flies.

Records are added as they arrive; they may come out of order within ``reorder_window_s``
(a small heap holds them until the newest stamp is that far ahead). Each :meth:`update`
processes what is due through the same :class:`~rfgraph.graph.assembler.GraphAssembler` as the batch
smoother, places emitters that have become observable (same initialiser, from the current
estimate of the trajectories), gates measurements against the current estimate, and runs one
step of GTSAM's ``IncrementalFixedLagSmoother`` (iSAM2 underneath).

Cost per update stays flat: poses older than ``lag_s`` are marginalised (in chunks of
``marginalise_every_s``; emitters never are), and the lag is held open while an emitter is
unsettled, so the factors of an emitter still far from its place are not marginalised at a
wrong linearisation. A marginalised pose keeps the estimate it had when it left the window.
While an emitter is unsettled its measurements are re-fitted now and then, and an emitter
that iSAM2 holds far from where the data put it is moved (``_recheck_placements``).

The Values-copy trap (``shared/notes/gtsam-python.md``): iSAM2 hands Python CustomFactors a
copy of its whole linearisation point on every callback unless Python holds a reference to
it. We take ``getLinearizationPoint()`` once right after building the smoother and keep it
for the object's life. Per-update reads use the per-key ``calculateEstimatePose3/Point3``.
"""

from __future__ import annotations

import bisect
import contextlib
import functools
import gc
import heapq
import itertools
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import gtsam
import numpy as np

from rfgraph import factors as F
from rfgraph.config import OnlineParams, SmootherParams
from rfgraph.errors import ConfigError, EstimationError, first_line
from rfgraph.estimation import observability
from rfgraph.estimation.placement import (
    Placement,
    place_emitter,
    placement_cost,
    refit_emitter,
    worth_trying,
)
from rfgraph.estimation.posterior import Kernel, check_emitter
from rfgraph.graph.assembler import (
    WEAK_ANCHOR_SIGMAS,
    Assembled,
    GraphAssembler,
    Measurement,
    antenna_position,
    pose3,
    pose_at,
    xyzw,
)
from rfgraph.model import Odometry, PosePrior, Record, Truth
from rfgraph.results import (
    DroneTrajectory,
    EmitterEstimate,
    RejectedMeasurement,
    Result,
    SolverReport,
)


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


@dataclass
class _Counters:
    updates: int = 0
    latencies_ms: list[float] = field(default_factory=list)


class OnlineEstimator:
    """iSAM2 estimator fed record by record.

    Example::

        est = OnlineEstimator()
        for record in stream:
            est.add(record)
            if time_to_publish:
                now = est.update()
                now.poses["d1"], now.emitters["e1"].position
    """

    def __init__(self, params: SmootherParams | None = None, online: OnlineParams | None = None):
        self.params = params or SmootherParams()
        self.online = online or self.params.online
        # TDOA as one Python factor here, not in its pseudo-range form: iSAM2 puts the newest
        # variables last, so an offset would be eliminated after its poses, and Cholesky then
        # loses it to cancellation on very precise flights (measured: an indeterminate system
        # on a 3 mm TDOA flight); the batch's COLAMD eliminates offsets first.
        # The pairs of one emission become one factor (_flush_tdoa): a pose shared by its
        # pairs is read once, one Python callback instead of one per pair.
        self.asm = GraphAssembler(
            self.params,
            pseudorange_tdoa=False,
            tdoa_factors=False,
            weak_anchor=True,
            keyframe_s=self.params.attach.keyframe_s,
        )
        if not self.params.attach.keyframe_s < self.online.lag_s:
            raise ConfigError(
                f"attach keyframe_s ({self.params.attach.keyframe_s:g} s) must be below the "
                f"online lag_s ({self.online.lag_s:g} s)"
            )
        # Built at the first update, when the factorisation can be chosen (see _build).
        self.smoother: gtsam.IncrementalFixedLagSmoother | None = None
        self.factorization = ""
        self._window: list[tuple[float, int]] = []  # heap of (stamp, key) of window poses
        self._final: dict[int, gtsam.Pose3] = {}  # estimates of poses that left the window
        self._new_stamps: dict[int, float] = {}
        self._heap: list[tuple[float, int, int, Record]] = []
        self._seq = itertools.count()
        self._newest = -math.inf
        self._processed = -math.inf
        self._pending_graph = gtsam.NonlinearFactorGraph()
        # (emitter, pose keys) of each pending factor, None for factors of no emitter
        self._pending_owner: list[tuple[str, tuple[int, ...]] | None] = []
        # accepted TDOA pairs not in a factor yet, by (emitter, stamp): one emission each
        self._pending_tdoa: dict[tuple[str, float], list[Measurement]] = {}
        # emitter -> (index in iSAM2, pose keys) of each of its factors
        self._factor_indices: dict[str, list[tuple[int, tuple[int, ...]]]] = {}
        self._emitter_meas: dict[str, list[Measurement]] = {}  # every TDOA/range, kept
        self._decisions: dict[str, list[bool]] = {}  # recent gate outcomes (True: rejected)
        self._pending_values = gtsam.Values()
        self._latest: dict[int, gtsam.Pose3] = {}
        self._last_key: dict[str, int] = {}
        self._tried: dict[str, float] = {}
        self._placed_at: dict[str, float] = {}
        self._emitter_cov: dict[str, np.ndarray] = {}
        self._reasons: dict[str, str] = {}
        self._positions_for_placement: dict[int, np.ndarray] = {}
        self._candidates: dict[str, tuple[np.ndarray, float]] = {}
        self._rechecked: dict[str, float] = {}  # emitter -> stamp of its last re-check
        self._tied: set[str] = set()  # drones something other than odometry has touched
        self._late_priors: list[PosePrior] = []  # base-frame priors after the gauge was set
        self._base_T_internal: gtsam.Pose3 | None = None  # their alignment (see _alignment)
        self._lag = self.online.lag_s
        self._since_relin = 0  # iSAM2 steps since the last relinearisation (_relinearises_next)
        self._to_insert: list[tuple[str, Placement]] = []  # confirmed, waiting to be inserted
        self._confirmed_at: dict[str, float] = {}  # their stamps of confirmation
        # measurements made while their emitter waited, to be gated at the next update
        self._deferred: list[tuple[gtsam.NonlinearFactor | None, Measurement]] = []
        self._deferred_from = math.inf  # the oldest of their stamps
        self.rejected: list[RejectedMeasurement] = []
        self.counters = _Counters()

    # ------------------------------------------------------------------ input
    def add(self, record: Record) -> None:
        """Queue one record (Truth is ignored). Records older than what was already
        processed by more than the reorder window are dropped with a counted warning."""
        if isinstance(record, Truth):
            return
        if record.stamp < self._processed - 1e-9 and not isinstance(record, PosePrior):
            self.asm.warn(f"dropped {record.SCHEMA}: arrived later than the reorder window")
            return
        if isinstance(record, PosePrior):
            self.asm.priors.setdefault(record.drone, record)
        # Odometry first among equal stamps, so measurements at that stamp attach exactly.
        rank = 0 if isinstance(record, PosePrior) else 1 if isinstance(record, Odometry) else 2
        heapq.heappush(self._heap, (record.stamp, rank, next(self._seq), record))  # type: ignore[arg-type]
        self._newest = max(self._newest, record.stamp)

    # ------------------------------------------------------------------ step
    def update(self, *, flush: bool = False) -> Estimate:
        """Process what is due and run one iSAM2 step; return the current estimate.

        Args:
            flush: process everything queued, ignoring the reorder window (end of stream).
        """
        t0 = time.perf_counter()
        due = math.inf if flush else self._newest - self.online.reorder_window_s
        while self._heap and self._heap[0][0] <= due:
            rec = heapq.heappop(self._heap)[-1]
            self._processed = max(self._processed, rec.stamp)
            if isinstance(rec, PosePrior) and self.asm.gauge_drone is not None:
                self._late_prior(rec)
                continue
            self._take(self.asm.add(rec))
        for f, m in self._deferred:  # held while their emitter waited (see _insert_placement)
            self._add_factor(f, m)
        self._deferred = []
        self._deferred_from = math.inf
        if flush:
            self.asm.finish()
        # The costly updates are iSAM2's batch steps, which eliminate the whole window: a
        # relinearisation and the insertion of a placed emitter (its factors span the
        # window; see _relinearising_update for why the update after one is not). A
        # confirmed placement waits for the next relinearisation (max_insert_wait_s), so
        # that the two are one batch step; optional work, placement attempts and re-checks
        # (~3-8 ms each), waits for an update that is neither.
        waited = self._processed - min(self._confirmed_at.values(), default=math.inf)
        insert = (
            flush
            or waited >= self.online.max_insert_wait_s
            or self.online.relinearize_skip <= 1
            or self._relinearises_next()
        )
        heavy = self._relinearises_next() or (insert and bool(self._to_insert))
        if insert:
            for emitter, pl in self._to_insert:
                confirmed_at = self._confirmed_at.pop(emitter)
                self._insert_placement(emitter, pl, defer_after=None if flush else confirmed_at)
                if not flush:
                    self._deferred_from = min(self._deferred_from, confirmed_at)
            self._to_insert = []
        attempted = (flush or not heavy) and self._place_emitters(force=flush)
        remove = self._misplaced_factor_indices()
        if flush and self.asm.unplaced():  # the end of the log: place again what was retired
            self._place_emitters(force=True)
        if not (flush or heavy or attempted):  # one optional piece of work per update
            remove += self._recheck_placements()
        self._flush_tdoa()
        if self._pending_graph.size() or self._pending_values.size() or remove:
            if self.smoother is None:
                self._build()
            # A held lag is released by one marginalisation chunk per update, not at once
            # (a hundred seconds of window marginalised in one step: one of the slowest).
            release = max(self.online.marginalise_every_s, 1e-9)
            self._lag = max(self._effective_lag(), self._lag - release)
            self.smoother.setSmootherLag(self._lag)
            leaving = self._save_leaving_poses()
            stamps = dict(self._new_stamps)
            for e in self._placed_at:  # emitters stay in the window for good
                stamps[self.asm.emitter_key_of(e)] = self._processed
            placed_now = any(
                self.asm.emitter_key_of(e) in self._new_stamps for e in self._placed_at
            )
            # Relinearise when due, or with an insertion (a batch step that linearises every
            # factor anyway), but not in an update that marginalises: that one waits, unless
            # it is overdue (every update marginalises with marginalise_every_s 0).
            due = self._relinearises_next()
            relinearise = not leaving and (placed_now or due)
            overdue = leaving and due and self._since_relin + 1 >= 2 * self.online.relinearize_skip
            try:
                if relinearise:
                    last = self._deferred_from if placed_now else None
                    indices = self._relinearising_update(stamps, remove, last)
                else:
                    self.smoother.update(self._pending_graph, self._pending_values, stamps, remove)
                    indices = self.smoother.getISAM2Result().getNewFactorsIndices()
                    if overdue:  # relinearise after the marginalisation, without new factors
                        self.smoother.getISAM2().update(
                            gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True
                        )
                self._since_relin = 0 if relinearise or overdue else self._since_relin + 1
            except RuntimeError as exc:  # iSAM2 cannot go on from a failed update
                raise self._failure(exc) from exc
            for owner, index in zip(self._pending_owner, indices, strict=True):
                if owner is not None:
                    self._factor_indices.setdefault(owner[0], []).append((int(index), owner[1]))
            if placed_now and self.online.relinearize_skip == 1:
                # a new emitter moves a lot: iterate now (with a longer skip, an update
                # without new factors that does not relinearise changes nothing)
                for _ in range(self.online.iterations_after_placement):
                    self.smoother.update()
            self._pending_owner = []
            self._new_stamps = {}
            self._pending_graph = gtsam.NonlinearFactorGraph()
            self._pending_values = gtsam.Values()
            self._refresh_latest()
        self._base_T_internal = self._alignment()
        self.counters.updates += 1
        est = self._estimate()
        self.counters.latencies_ms.append(1e3 * (time.perf_counter() - t0))
        return est

    def _relinearising_update(
        self, stamps: dict[int, float], remove: list[int], last_from: float | None
    ):
        """One iSAM2 step that relinearises, called on iSAM2 itself; returns the new factors'
        indices. With a placed emitter (``last_from`` not None), the emitters, the newest pose
        of each drone and every pose from ``last_from`` on (those of the measurements
        deferred to the next update, see _insert_placement) are ordered last.

        Relinearising is scheduled here, not by iSAM2's own count (its ``relinearizeSkip``
        is set out of reach, see _build), so that it falls on an insertion, which linearises
        every factor of the window anyway (GTSAM's batch step, taken when an update touches
        most variables), and never on an update that marginalises (measured: the two then
        coincided for the rest of the flight, each of those updates paying both).
        Inserted through the fixed-lag smoother, iSAM2 orders the keys of every new factor
        (every pose with a held measurement) last as one group, and COLAMD then eliminates the
        low-degree newest poses early: the next update, whose factors are on them,
        re-eliminated the whole window a second time (measured: 139 of 139 cliques, 7-16 ms);
        ordered last, the next update re-eliminates its usual dozen. The smoother's only other
        state is its key timestamps, registered by the empty update after (nothing leaves the
        window in this update: the caller checks)."""
        groups = None
        if last_from is not None:
            last = {*self._last_key.values(), *map(self.asm.emitter_key_of, self._placed_at)}
            for tr in self.asm.tracks.values():
                i = bisect.bisect_left(tr.key_stamps, last_from - self.params.attach.keyframe_s)
                last.update(tr.keys[i:])
            groups = gtsam.KeyGroupMap()
            for key in last:
                if self._lin.exists(key) or self._pending_values.exists(key):  # in the window
                    groups.insert2(key, 1)
        isam = self.smoother.getISAM2()
        result = isam.update(
            self._pending_graph, self._pending_values, remove, groups, None, None, True
        )
        self.smoother.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), stamps)
        return result.getNewFactorsIndices()

    def _relinearises_next(self) -> bool:
        """Whether the next update is due to relinearise (every ``relinearize_skip`` iSAM2
        steps, or at an insertion; one that marginalises waits, see _relinearising_update,
        for up to another ``relinearize_skip``); never with a skip of 1, where iSAM2
        relinearises every step itself and nothing could wait for another."""
        skip = self.online.relinearize_skip
        return skip > 1 and self._since_relin + 1 >= skip

    def _build(self) -> None:
        """Create the iSAM2 smoother. "AUTO" factorisation is Cholesky (measured ~20 % faster
        on a 10-minute flight) unless a drone so far has only the weak start prior (no
        PosePrior): a pose known to 1 km next to odometry known to 1 cm is, to GTSAM's
        Cholesky, an indeterminate system (measured: a 2-pose chain fails at anchors above
        30-100 m), and QR solves it. A drone without PosePrior that appears after the first
        update leaves Cholesky in place."""
        o = self.online
        factorization = o.factorization
        if factorization == "AUTO":
            factorization = "QR" if self.asm.weakly_anchored else "CHOLESKY"
        ip = gtsam.ISAM2Params()
        ip.setRelinearizeThreshold(_thresholds(o))
        # With a skip above 1 the relinearisations are scheduled by this class (forced in
        # _relinearising_update); iSAM2's own count would only ever reach it at its first step.
        ip.relinearizeSkip = 1 if o.relinearize_skip <= 1 else 2**30
        ip.setFactorization(factorization)
        self.factorization = factorization
        self.smoother = gtsam.IncrementalFixedLagSmoother(o.lag_s, ip)
        # Keep a reference to the linearisation point: callbacks then get this object, not
        # a copy (the Values-copy trap, module docstring).
        self._lin = self.smoother.getISAM2().getLinearizationPoint()

    def _take(self, out: Assembled) -> None:
        for p in out.poses:
            if p.prev_key is None:
                init = p.increment
            else:
                init = self._pose_estimate(p.prev_key).compose(p.increment)
            self._pending_values.insert(p.key, init)
            if p.prev_key is not None and p.prev_key in self._final:
                # The drone's odometry stalled for longer than the lag: its last pose was
                # marginalised, so re-anchor the track where dead reckoning puts it.
                noise = gtsam.noiseModel.Isotropic.Sigma(6, STALL_SIGMA)
                self._push(gtsam.PriorFactorPose3(p.key, init, noise), None)
                self.asm.warn(
                    f"drone {p.drone}: odometry resumed after the smoother lag; re-anchored "
                    f"with a {STALL_SIGMA:g} m / rad prior"
                )
            # Poses are marginalised in chunks of marginalise_every_s: one costly update per
            # chunk instead of a costly update every time.
            step = self.online.marginalise_every_s
            chunk = math.floor(p.stamp / step) * step if step > 0 else p.stamp
            self._new_stamps[p.key] = chunk
            heapq.heappush(self._window, (chunk, p.key))
            self._latest[p.key] = init
            self._last_key[p.drone] = p.key
        for f, m in out.factors:
            self._add_factor(f, m)

    def _add_factor(self, f: gtsam.NonlinearFactor, m: Measurement) -> None:
        if any(k in self._final for k in m.pose_keys):
            self.asm.warn(f"dropped a {m.kind} measurement: its pose left the smoother window")
            return
        if m.emitter is not None and m.kind in ("tdoa", "range"):
            self._emitter_meas.setdefault(m.emitter, []).append(m)
            if self._gate(m):
                return
        self._push(f, m)

    def _push(self, f: gtsam.NonlinearFactor | None, m: Measurement | None) -> None:
        """Queue a factor for the next iSAM2 update; ``f`` None: a TDOA pair, which waits
        for the other pairs of its emission (:meth:`_flush_tdoa`)."""
        if f is None and m is not None:
            self._pending_tdoa.setdefault((m.emitter, m.stamp), []).append(m)
        else:
            self._pending_graph.push_back(f)
        if m is not None and (
            m.kind in ("tdoa", "range", "peer_range")
            or (m.kind == "pose_prior" and m.sigma_m < WEAK_ANCHOR_SIGMAS[3])
        ):  # a factor that ties its drones to the others or to the base
            self._tied.update(m.ids[k] for k in TIE_IDS if k in m.ids)
        if f is not None:
            owner = None if m is None or m.emitter is None else (m.emitter, m.pose_keys)
            self._pending_owner.append(owner)

    def _flush_tdoa(self) -> None:
        """One factor per emission of the queued TDOA pairs (same emitter, same stamp), on
        the emitter's current key."""
        rb = self.params.robust
        kernel = None if rb.kernel == "none" else rb.kernel
        for (e, _), group in self._pending_tdoa.items():
            keys = tuple(dict.fromkeys(k for m in group for k in m.pose_keys))
            f = F.tdoa_pairs_factor(
                [m.pose_keys for m in group],
                self.asm.emitter_key_of(e),
                [m.value for m in group],
                [m.sigma_m for m in group],
                robust=kernel,
                robust_k=rb.kernel_k,
                body_t_antenna=[m.levers or None for m in group],
            )
            self._pending_graph.push_back(f)
            self._pending_owner.append((e, keys))
        self._pending_tdoa = {}

    def _effective_lag(self) -> float:
        """The lag, held open (no marginalisation, up to ``max_hold_s`` more) while an
        emitter is unsettled: placed less than ``settle_s`` ago, or waiting with enough data
        to be placed. Marginalising the factors of an emitter that is still far from its
        place bakes the wrong linearisation in for good; its held measurements would also
        leave the window before they could be added."""
        o = self.online
        now = self._processed
        # From the first measurement of each unsettled emitter on, nothing is marginalised.
        waiting = [
            min((m.stamp for m in self._emitter_meas.get(e, [])), default=t)
            for e, t in self._placed_at.items()
            if now - t < o.settle_s
        ]
        for e in self.asm.unplaced():
            held = self.asm.held.get(e, [])
            if worth_trying(held, self.params.init):
                waiting.append(min(m.stamp for m in held))
        if not waiting:
            return o.lag_s
        return min(max(o.lag_s, now - min(waiting) + o.lag_s), o.lag_s + o.max_hold_s)

    def _save_leaving_poses(self) -> int:
        """Keep the estimates of the poses the next update marginalises (older than the lag):
        they are the online answer for that part of the trajectory from then on. Returns how
        many leave."""
        cut = self._processed - self._lag
        n = 0
        while self._window and self._window[0][0] < cut:
            _, key = heapq.heappop(self._window)
            self._final[key] = self._pose_estimate(key)
            n += 1
        return n

    def _misplaced_factor_indices(self) -> list[int]:
        """Re-initialise emitters whose new measurements keep failing the gate.

        A misplaced emitter (a mirror solution, a local minimum) would otherwise reject the
        good measurements that could correct it. It is retired (:meth:`_retire`) and placed
        again, on a new key, from all of its measurements.
        """
        o = self.online
        remove: list[int] = []
        for e, d in list(self._decisions.items()):
            recent = d[-o.replace_window :]
            if len(recent) < o.replace_window or sum(recent) < o.replace_fraction * len(recent):
                continue
            remove += self._retire(e)
            self.asm.warn(f"emitter {e} re-initialised: its measurements kept failing the gate")
        return remove

    def _retire(self, e: str) -> list[int]:
        """Take emitter ``e`` out of the graph so that it can be placed again on a new key:
        returns the iSAM2 indices of its factors to remove; its old variable is kept under a
        weak prior (iSAM2 cannot delete a variable), and its measurements are held again."""
        old_key = self.asm.emitter_key_of(e)
        # Factors on poses that left the window are already marginalised: not removable.
        remove = [
            i
            for i, keys in self._factor_indices.pop(e, [])
            if not any(k in self._final for k in keys)
        ]
        self._pending_tdoa = {g: ms for g, ms in self._pending_tdoa.items() if g[0] != e}
        pending = [i for i, owner in enumerate(self._pending_owner) if owner and owner[0] == e]
        if pending:  # drop its not-yet-added factors too
            g = gtsam.NonlinearFactorGraph()
            owners = []
            for i, owner in enumerate(self._pending_owner):
                if not owner or owner[0] != e:
                    g.push_back(self._pending_graph.at(i))
                    owners.append(owner)
            self._pending_graph, self._pending_owner = g, owners
        position = self._emitter_position(e)
        if self._pending_values.exists(old_key):
            self._pending_values.erase(old_key)
            self._new_stamps.pop(old_key, None)
        else:
            retire = gtsam.PriorFactorPoint3(
                old_key, position, gtsam.noiseModel.Isotropic.Sigma(3, RETIRED_SIGMA_M)
            )
            self._push(retire, None)
        self.rejected = [r for r in self.rejected if r.ids.get("emitter") != e]
        deferred = [m for _, m in self._deferred if m.emitter == e]
        self._deferred = [(f, m) for f, m in self._deferred if m.emitter != e]
        self.asm.replace_emitter(e, self._emitter_meas.get(e, []) + deferred)
        self._emitter_meas[e] = []
        for name in (
            self._placed_at,
            self._emitter_cov,
            self._decisions,
            self._tried,
            self._candidates,
            self._rechecked,
        ):
            name.pop(e, None)
        return remove

    def _recheck_placements(self) -> list[int]:
        """Move an unsettled emitter that the data place far from where iSAM2 has it.

        A placement taken early can sit in a flat valley of the cost (a far emitter, noisy
        TDOA) far from the minimum, and iSAM2 walks out of it by one relinearisation every
        ``relinearize_skip`` updates: measured, an emitter placed 147 m off was still 66 m
        off a minute later while a fresh fit from the same measurements and trajectories was
        at 20 m. Every ``recheck_every_s`` while it is unsettled, each emitter is fitted again
        (:func:`~rfgraph.estimation.placement.refit_emitter`: the placement's fit from the estimate
        and from
        its mirror in the receivers' plane); if the fit lands more than ``recheck_sigmas`` of its
        sigma away at a cost lower by ``RECHECK_MIN_GAIN``, the emitter is retired and placed
        there. At most one fit per update (~3 ms); returns the indices of the factors to
        remove.
        """
        o = self.online
        now = self._processed
        if o.recheck_every_s <= 0:
            return []
        due = [
            e
            for e, placed in self._placed_at.items()
            if now - placed < o.settle_s
            and now - self._rechecked.get(e, placed) >= o.recheck_every_s
        ]
        if not due:
            return []
        # one fit per update, the emitter waiting longest first (emitters inserted together
        # fall due together)
        e = min(due, key=lambda e: self._rechecked.get(e, self._placed_at[e]))
        self._rechecked[e] = now
        meas = self._emitter_meas.get(e, [])
        priors = self.asm.emitter_priors.get(e, [])

        poses: dict[int, np.ndarray] = {}  # this re-check's current poses (fit and cost)
        pose_of = functools.partial(self._placement_pose, cache=poses)
        position_of = functools.partial(self._placement_position, cache=poses)

        # from the estimate and its mirror (the best of the two; the costs decide below)
        current = self._emitter_position(e)
        pl = refit_emitter(meas, pose_of, priors, current, self.params.init)
        if pl.position_m is None:
            return []
        if np.linalg.norm(pl.position_m - current) <= o.recheck_sigmas * pl.sigma_m:
            return []
        cost_now, cost_fit = placement_cost(
            meas, pose_of, priors, np.vstack([current, pl.position_m])
        )
        if not cost_fit < cost_now - RECHECK_MIN_GAIN:
            return []
        remove = self._retire(e)
        self._insert_placement(e, pl, position_of)
        self.asm.warn(
            f"emitter {e} moved: a new fit of its measurements put it "
            f"{np.linalg.norm(pl.position_m - current):.0f} m from its estimate"
        )
        return remove

    def _gate(self, m: Measurement, e: np.ndarray | None = None, position_of=None) -> bool:
        """True (and recorded) when a measurement is rejected against the estimate."""
        cov = self._emitter_cov.get(m.emitter)
        if cov is None:
            return False
        if e is None:
            e = self._emitter_position(m.emitter)
        if position_of is None:
            position_of = lambda k, lever=None: _antenna(self._pose_estimate(k), lever)  # noqa: E731
        da = e - antenna_position(position_of, m, 0)
        g = da / max(np.linalg.norm(da), 1e-9)
        pred = np.linalg.norm(da)
        if m.kind == "tdoa":
            db = e - antenna_position(position_of, m, 1)
            nb = max(np.linalg.norm(db), 1e-9)
            pred -= nb
            g = g - db / nb
        innovation_sigma = np.sqrt(m.sigma_m**2 + g @ cov @ g)
        r = abs(pred - m.value) / innovation_sigma
        rejected = bool(r > self.online.gate_sigmas)
        self._decisions.setdefault(m.emitter, []).append(rejected)
        if rejected:
            self.rejected.append(RejectedMeasurement(m.kind, m.stamp, dict(m.ids), float(r)))  # type: ignore[arg-type]
        return rejected

    def _pose_estimate(self, key: int) -> gtsam.Pose3:
        p = self._latest.get(key)
        if p is not None:
            return p
        if self._pending_values.exists(key):
            return self._pending_values.atPose3(key)
        p = self._final.get(key)
        if p is not None:
            return p
        return self.smoother.calculateEstimatePose3(key)

    def _emitter_position(self, emitter: str) -> np.ndarray:
        key = self.asm.emitter_key_of(emitter)
        if self._pending_values.exists(key):
            return np.asarray(self._pending_values.atPoint3(key))
        return np.asarray(self.smoother.calculateEstimatePoint3(key))

    def _refresh_latest(self) -> None:
        """Keep only each drone's newest pose cached, at its updated estimate. iSAM2 solves
        lazily: an update that took an indeterminate system (a finite but absurd value, such
        as a range of 1e308 m) fails here, and is reported as the update's failure."""
        try:
            self._latest = {
                k: self._final[k] if k in self._final else self.smoother.calculateEstimatePose3(k)
                for k in self._last_key.values()
            }
        except RuntimeError as exc:
            raise self._failure(exc) from exc

    def _failure(self, exc: RuntimeError) -> EstimationError:
        """The one-line error of an iSAM2 step that failed (iSAM2 cannot go on from it)."""
        hint = ' or online.factorization = "QR"' if self.factorization != "QR" else ""
        return EstimationError(
            f"online: iSAM2 failed at stamp {self._processed:.3f} s "
            f"({first_line(exc)}); the batch smoother (rfgraph solve without "
            f"--online) is damped and may cope{hint}"
        )

    def _placement_pose(self, key: int, *, cache=None) -> np.ndarray:
        """A pose's 4x4 base_T_body for placement, cached: per-key iSAM2 reads cost ~0.1 ms
        each and placement needs hundreds. The default cache is cleared whenever an emitter
        is placed; a re-check passes its own."""
        cache = self._positions_for_placement if cache is None else cache
        T = cache.get(key)
        if T is None:
            T = cache[key] = self._pose_estimate(key).matrix()
        return T

    def _placement_position(self, key: int, lever=None, *, cache=None) -> np.ndarray:
        """A pose's position (or that of a lever arm on it) from the placement cache."""
        T = self._placement_pose(key, cache=cache)
        if lever is None:
            return T[:3, 3].copy()
        return T[:3, 3] + T[:3, :3] @ np.asarray(lever)

    def _confirmed(self, emitter: str, position: np.ndarray, sigma: float) -> bool:
        """Online placements are taken at the first moment the data allow, which is the
        least reliable one: a candidate counts only when the next attempt, with more data,
        lands within ``confirm_sigmas`` of it (a spurious minimum moves, a real one stays)."""
        previous = self._candidates.get(emitter)
        self._candidates[emitter] = (position, sigma)
        if previous is None:
            return False
        p0, s0 = previous
        return bool(np.linalg.norm(position - p0) <= self.online.confirm_sigmas * max(sigma, s0))

    def _place_emitters(self, *, force: bool) -> bool:
        """Placement attempts for the emitters that are due; True if any was made."""
        ip = self.params.init
        confirmed = {e for e, _ in self._to_insert}
        due = [
            e
            for e in self.asm.unplaced()
            if e not in confirmed
            and (
                force
                or (
                    self._processed - self._tried.get(e, -math.inf) >= self.online.place_interval_s
                    and worth_trying(self.asm.held.get(e, []), ip)
                )
            )
        ]
        due.sort(key=lambda e: self._tried.get(e, -math.inf))
        if not force:
            due = due[: self.online.max_placements_per_update]
        if not due:
            return False
        for emitter in due:
            self._tried[emitter] = self._processed
            held = self.asm.held_measurements(emitter)
            pl = place_emitter(
                held,
                self._placement_pose,
                self.asm.emitter_priors.get(emitter, []),
                self.params.init,
                force=force,
            )
            if pl.position_m is None:
                self._reasons[emitter] = pl.reason
                continue
            if not force and not self._confirmed(emitter, pl.position_m, pl.sigma_m):
                self._reasons[emitter] = "placed once, waiting for a second attempt to agree"
                continue
            if force:
                self._insert_placement(emitter, pl)
            else:  # at the next relinearisation (see update)
                self._reasons[emitter] = "placed, entering the graph at the next relinearisation"
                self._to_insert.append((emitter, pl))
                self._confirmed_at[emitter] = self._processed
        return True

    def _insert_placement(
        self, emitter: str, pl: Placement, position_of=None, defer_after: float | None = None
    ) -> None:
        """Put a placed emitter into the graph with its held measurements, gated against
        the placement (``position_of``: pose key -> position; the placement cache). Those
        made after ``defer_after`` (while a confirmed placement waited to be inserted) are
        added at the next update instead, gated like any new measurement against the
        estimate and covariance of iSAM2, which knows the emitter by then: the placement's
        sigma, the largest of its axes and blind to the trajectories' errors, is the looser
        gate, and it is meant only for what placed the emitter."""
        position_of = position_of or self._placement_position
        key = self.asm.emitter_key_of(emitter)
        self._pending_values.insert(key, pl.position_m)
        self._placed_at[emitter] = self._processed
        self._emitter_cov[emitter] = pl.sigma_m**2 * np.eye(3)
        self._new_stamps[key] = self._processed
        for f, m in self.asm.place_emitter(emitter):
            gated = m.kind in ("tdoa", "range")
            if gated and defer_after is not None and m.stamp > defer_after:
                self._deferred.append((f, m))
                continue
            if gated:
                self._emitter_meas.setdefault(emitter, []).append(m)
            if any(k in self._final for k in m.pose_keys):
                self.asm.warn(
                    "measurements older than the smoother lag placed their emitter but "
                    "were not added to the window"
                )
                continue
            if not (gated and self._gate(m, pl.position_m, position_of)):
                self._push(f, m)
        self._decisions[emitter] = []  # judge the placement on what comes next
        self._positions_for_placement.clear()  # the next solve will move the trajectories

    # ------------------------------------------------------------------ frames
    def _late_prior(self, prior: PosePrior) -> None:
        """A PosePrior after the frame was fixed to the gauge drone's first pose (no prior
        was known when the first drone started; online, the future is not). As a factor it
        would pull against the gauge and bend the whole solution (measured: emitters 41-80 m
        off where the batch, which knows every prior from the start, gives 3-7 m). Instead
        the solve stays in the gauge frame and its answers are moved into the base frame by
        the rigid transform these priors give (:meth:`_alignment`)."""
        self._late_priors.append(prior)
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
        return pose_at(tr.key_stamps, lambda i: self._pose_estimate(tr.keys[i]), stamp)

    def _alignment(self) -> gtsam.Pose3 | None:
        """base_T_internal from the late priors: the rotation is the chordal mean of the
        rotations each prior implies, the translation the mean residual under it."""
        pairs = []
        priors = self._late_priors
        if len(priors) > MAX_ALIGNMENT_PRIORS:  # GPS at 10 Hz: the cost stays flat
            pick = np.linspace(0, len(priors) - 1, MAX_ALIGNMENT_PRIORS).round().astype(int)
            priors = [priors[i] for i in pick]
        for prior in priors:
            est = self._pose_at(prior.drone, prior.stamp)
            if est is not None:
                pairs.append((pose3(prior.base_p_body_m, prior.base_q_body_xyzw), est))
        if not pairs:
            return None
        M = sum(p.rotation().matrix() @ e.rotation().matrix().T for p, e in pairs)
        U, _, Vt = np.linalg.svd(M)
        R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        t = np.mean([p.translation() - R @ e.translation() for p, e in pairs], axis=0)
        return gtsam.Pose3(gtsam.Rot3(R), t)

    def _late_drones(self) -> set[str]:
        return {p.drone for p in self._late_priors} if self._base_T_internal else set()

    def _out(self, pose: gtsam.Pose3) -> gtsam.Pose3:
        """A pose of the solve as reported (base frame)."""
        T = self._base_T_internal
        return pose if T is None else T.compose(pose)

    # ------------------------------------------------------------------ output
    def _estimate(self, *, check: bool = False, final: bool = False) -> Estimate:
        """The current estimate; ``check``: emitter covariances checked beyond the Laplace
        approximation (:mod:`rfgraph.estimation.posterior`; ~5-40 ms per emitter, so only for the
        final result); ``final``: each emitter judged by
        :func:`rfgraph.estimation.observability.judge` (the final result)."""
        poses = {d: self._latest_pose(d, k) for d, k in self._last_key.items()}
        emitters: dict[str, EmitterState] = {}
        T = self._base_T_internal
        every = max(self.online.covariance_every, 1)
        fresh_cov = self.counters.updates % every == 0
        for e in self.asm.emitter_index:
            if e not in self._placed_at:
                emitters[e] = EmitterState(
                    "unobservable", reason=self._reasons.get(e, "not placed yet")
                )
                continue
            key = self.asm.emitter_key_of(e)
            if fresh_cov or e not in self._emitter_cov:
                try:
                    self._emitter_cov[e] = np.asarray(self.smoother.marginalCovariance(key))
                except (RuntimeError, IndexError):  # IndexError: a key not in the Bayes tree
                    self._emitter_cov.pop(e, None)
            position, cov = self._emitter_position(e), self._emitter_cov.get(e)
            if check and cov is not None:
                cov = self._checked_covariance(e, position, cov)
            if final:  # the final result: is the estimate fixed by its data?
                verdict = self._judge(e, position, cov)
                if not verdict.ok:
                    emitters[e] = EmitterState("unobservable", reason=verdict.reason)
                    continue
            if T is not None:
                R = T.rotation().matrix()
                position = np.asarray(T.transformFrom(position))
                cov = None if cov is None else R @ cov @ R.T
            emitters[e] = EmitterState("ok", position, cov)
        return Estimate(self._processed, poses, emitters)

    def _checked_covariance(self, e: str, position: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """An emitter's covariance widened where its posterior is not Gaussian (solve frame;
        the measurements the gate kept, at the current trajectories)."""
        rejected = {(r.kind, r.stamp, tuple(sorted(r.ids.items()))) for r in self.rejected}
        meas = [
            m
            for m in self._emitter_meas.get(e, [])
            if (m.kind, m.stamp, tuple(sorted(m.ids.items()))) not in rejected
        ]
        # EmitterPriors are base-frame: they hold in the solve frame only without alignment
        priors = self.asm.emitter_priors.get(e, []) if self._base_T_internal is None else []
        rb = self.params.robust
        kernel = Kernel.of(rb.kernel, rb.kernel_k)
        pose_of = lambda key: self._pose_estimate(key).matrix()  # noqa: E731
        return check_emitter(meas, pose_of, priors, position, kernel=kernel).covariance(cov)

    def _judge(self, e: str, position: np.ndarray, cov: np.ndarray | None):
        """:func:`rfgraph.estimation.observability.judge` on an emitter in the solve frame,
        from the measurements the gate kept (as :meth:`_checked_covariance`)."""
        rejected = {(r.kind, r.stamp, tuple(sorted(r.ids.items()))) for r in self.rejected}
        meas = [
            m
            for m in self._emitter_meas.get(e, [])
            if (m.kind, m.stamp, tuple(sorted(m.ids.items()))) not in rejected
        ]
        priors = self.asm.emitter_priors.get(e, []) if self._base_T_internal is None else []
        rb = self.params.robust
        return observability.judge(
            meas,
            lambda key: self._pose_estimate(key).matrix(),
            priors,
            position,
            cov,
            kernel=Kernel.of(rb.kernel, rb.kernel_k),
            init=self.params.init,
        )

    def _latest_pose(self, drone: str, key: int) -> gtsam.Pose3:
        """A drone's pose at its newest Odometry message: its newest keyframe's estimate,
        composed with the odometry since (sparse keyframes are up to keyframe_s behind)."""
        pose = self._out(self._pose_estimate(key))
        offsets = self.asm.odometry_offsets(drone)
        _, keys = self.asm.odometry_keys(drone)
        if offsets and keys and keys[-1] == key:
            pose = pose.compose(offsets[-1])
        return pose

    def trajectory(self, drone: str) -> tuple[np.ndarray, list[gtsam.Pose3]]:
        """The smoothed trajectory so far: stamps (s) and base-frame poses, one per Odometry
        message processed (between keyframes, the keyframe's estimate composed with the
        odometry since it)."""
        stamps, keys = self.asm.odometry_keys(drone)
        offsets = self.asm.odometry_offsets(drone)
        if offsets is None:
            return np.asarray(stamps), [self._out(self._pose_estimate(k)) for k in keys]
        poses, cache = [], {}
        for k, off in zip(keys, offsets, strict=True):
            p = cache.get(k)
            if p is None:
                p = cache[k] = self._out(self._pose_estimate(k))
            poses.append(p.compose(off))
        return np.asarray(stamps), poses

    def result(self) -> Result:
        """Everything so far as a :class:`Result` (same shape as the batch smoother's); the
        emitter covariances are checked beyond the Laplace approximation
        (``posterior_check``)."""
        est = self._estimate(check=self.params.posterior_check, final=True)
        drones = {}
        untied = []
        for d, tr in self.asm.tracks.items():
            if not tr.odometry_keys:
                continue
            stamps, poses = self.trajectory(d)
            if d not in self._tied and d not in self._late_drones():
                # Only odometry and the weak start prior: where it flew is a guess. The batch
                # smoother finds such a drone indeterminate; both report it the same way.
                untied.append(f"drone {d} unobservable: nothing ties its trajectory to the base")
                drones[d] = DroneTrajectory(
                    d, "unobservable", stamps, np.zeros((0, 3)), np.zeros((0, 4))
                )
                continue
            xyz = np.array([p.translation() for p in poses]).reshape(-1, 3)
            quat = np.array([xyzw(p.rotation()) for p in poses]).reshape(-1, 4)
            drones[d] = DroneTrajectory(d, "ok", stamps, xyz, quat)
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
        warnings = [f"{r} (x{n})" if n > 1 else r for r, n in self.asm.warnings.items()]
        return Result(drones, emitters, solver, warnings + untied, list(self.rejected), {})


TIE_IDS = ("drone", "peer", "receiver_a", "receiver_b")
"""The Measurement ids that name drones."""

MAX_ALIGNMENT_PRIORS = 100
"""At most this many late PosePriors (evenly spread) enter the base-frame alignment."""

RECHECK_MIN_GAIN = 2.0
"""A re-check moves an emitter only if the fit's robust cost (chi-square units) is lower by
this much (a likelihood ratio of e): two hypotheses that tie do not trade places."""

STALL_SIGMA = 1.0
"""Sigma (m and rad) of the prior that re-anchors a drone whose odometry stalled past the lag."""

RETIRED_SIGMA_M = 1e4
"""Prior that keeps a retired emitter variable determinate once its factors are removed."""


def _antenna(pose: gtsam.Pose3, lever=None) -> np.ndarray:
    """Base-frame position of a pose, or of a lever arm (body frame, m) on it."""
    if lever is None:
        return np.asarray(pose.translation())
    return np.asarray(pose.transformFrom(np.asarray(lever, dtype=float)))


def _thresholds(p: OnlineParams) -> gtsam.ISAM2ThresholdMap:
    m = gtsam.ISAM2ThresholdMap()
    rot, trans = p.pose_relinearize_threshold
    m.insert(("x", np.array([rot, rot, rot, trans, trans, trans])))
    m.insert(("l", np.full(3, p.emitter_relinearize_threshold_m)))
    return m


@contextlib.contextmanager
def frozen_heap():
    """Python's full (generation 2) garbage collections walk every object alive, and a replay
    holds the whole log: on a 10-minute flight each one stalled an update by 26-40 ms. Inside
    this context the objects that exist on entry (the records, the imports) are moved out of
    the collector's reach (``gc.freeze``); objects made afterwards are collected as usual."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


MAX_ODOMETRY_PERIOD_S = 1e3
"""Odometry messages further apart than this (median, s) are not a flight in seconds."""


def stamp_scale_warning(records: list[Record]) -> str:
    """A warning when the Odometry stamps are implausibly far apart (nanoseconds written as
    seconds: every interval and the lag then mean nothing), else an empty string."""
    stamps: dict[str, list[float]] = {}
    for r in records:
        if isinstance(r, Odometry):
            stamps.setdefault(r.drone, []).append(r.stamp)
    gaps = [float(np.median(np.diff(s))) for s in stamps.values() if len(s) > 1]
    if not gaps or max(gaps) <= MAX_ODOMETRY_PERIOD_S:
        return ""
    return (
        f"Odometry messages are a median {max(gaps):.3g} s apart: stamps in nanoseconds "
        "written as seconds?"
    )


@contextlib.contextmanager
def _hinted(hint: str) -> Iterator[None]:
    """Add ``hint`` to an EstimationError raised inside (the likely cause of a failure)."""
    try:
        yield
    except EstimationError as exc:
        if not hint:
            raise
        raise EstimationError(f"{exc}; {hint}") from exc


def replay(
    records: list[Record],
    params: SmootherParams | None = None,
    online: OnlineParams | None = None,
    *,
    update_period_s: float = 1.0,
    progress=None,
) -> tuple[Result, dict]:
    """Replay a log through the OnlineEstimator at full speed (stamp order).

    Returns:
        The final Result and the ``online`` report section: updates, update latency
        percentiles (ms) and the realtime factor (log duration / processing time).

    Raises:
        EstimationError: the log has no Odometry at all (as
            :func:`rfgraph.estimation.batch.smooth`).
    """
    recs = sorted((r for r in records if not isinstance(r, Truth)), key=lambda r: r.stamp)
    if not any(isinstance(r, Odometry) for r in recs):
        raise EstimationError("the log has no rfgraph.Odometry messages: nothing to smooth")
    est = OnlineEstimator(params, online)
    odd_stamps = stamp_scale_warning(recs)
    next_update = recs[0].stamp + update_period_s if recs else 0.0
    span = (recs[-1].stamp - recs[0].stamp) if recs else 0.0
    with frozen_heap(), _hinted(odd_stamps):
        t0 = time.perf_counter()
        for r in recs:
            if r.stamp > next_update:
                est.update()
                next_update += update_period_s * math.ceil(
                    (r.stamp - next_update) / update_period_s + 1e-12
                )
                if progress:
                    progress("online", (r.stamp - recs[0].stamp) / max(span, 1e-9))
            est.add(r)
        est.update(flush=True)
        wall = time.perf_counter() - t0
    result = est.result()
    if odd_stamps:
        result.warnings.append(odd_stamps)
    result.timing_s["wall_s"] = wall
    lat = np.asarray(est.counters.latencies_ms)
    stats = {
        "updates": int(lat.size),
        "update_latency_ms": {
            "p50": float(np.percentile(lat, 50)) if lat.size else 0.0,
            "p99": float(np.percentile(lat, 99)) if lat.size else 0.0,
            "max": float(lat.max()) if lat.size else 0.0,
        },
        "realtime_factor": span / wall if wall > 0 else math.inf,
    }
    if progress:
        progress("done", 1.0)
    return result, stats
