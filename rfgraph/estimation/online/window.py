"""The iSAM2 window and the batch of factors and values pending for its next step.

Cost per update stays flat: poses older than ``lag_s`` are marginalised (in chunks of
``marginalise_every_s``; emitters never are), and the lag is held open while an emitter is
unsettled (the caller says how long), so that the factors of an emitter still far from its
place are not marginalised at a wrong linearisation. A marginalised pose keeps the estimate
it had when it left the window.

The Values-copy trap (``shared/notes/gtsam-python.md``): iSAM2 hands Python CustomFactors a
copy of its whole linearisation point on every callback unless Python holds a reference to
it. :class:`Isam2` takes ``getLinearizationPoint()`` once right after building the smoother
and keeps it for the object's life. Per-update reads use the per-key
``calculateEstimatePose3/Point3``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import cast

import gtsam
import numpy as np

from rfgraph import factors as F
from rfgraph.config import OnlineParams, RobustParams
from rfgraph.errors import EstimationError, first_line
from rfgraph.graph.assembler import Measurement
from rfgraph.graph.keys import CLOCK_ANCHOR_CHAR, CLOCK_CHAR, is_clock_key

CLOCK_RELINEARIZE_THRESHOLD = (0.5, 5e-3)
"""A clock state is relinearised when its update exceeds (offset m, rate m/s): half a metre of
range difference, or as much after 100 s of the rate, is a tenth of a TDOA's sigma."""

Owner = tuple[str, tuple[int, ...]] | None
"""The emitter and pose keys of a factor, None for a factor of no emitter."""


@dataclass
class PendingBatch:
    """What the next iSAM2 step adds: factors (with their owners), new values with their
    stamps, and accepted TDOA pairs grouped by emission until they become one factor."""

    factors: list[tuple[gtsam.NonlinearFactor | gtsam.NonlinearFactorGraph, Owner]] = field(
        default_factory=list
    )
    values: gtsam.Values = field(default_factory=gtsam.Values)
    stamps: dict[int, float] = field(default_factory=dict)
    tdoa: dict[tuple[str, float], list[Measurement]] = field(default_factory=dict)
    """Accepted TDOA pairs by (emitter, stamp): one emission each."""

    def empty(self) -> bool:
        return not self.factors and self.values.size() == 0

    def graph(self) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for f, _ in self.factors:
            g.push_back(f)
        return g

    def owners(self) -> list[Owner]:
        return [owner for _, owner in self.factors]

    def group_tdoa(self, emitter_key_of: Callable[[str], int], robust: RobustParams) -> None:
        """One factor per emission of the queued TDOA pairs (same emitter, same stamp), on
        the emitter's current key: a pose shared by its pairs is read once, one Python
        callback instead of one per pair."""
        kernel = None if robust.kernel == "none" else robust.kernel
        for (e, _), group in self.tdoa.items():
            keys = tuple(dict.fromkeys(k for m in group for k in m.pose_keys))
            f = F.tdoa_pairs_factor(
                # a TDOA measurement has two pose keys, (a, b)
                cast(list[tuple[int, int]], [m.pose_keys for m in group]),
                emitter_key_of(e),
                [m.value for m in group],
                [m.sigma_m for m in group],
                robust=kernel,
                robust_k=robust.kernel_k,
                body_t_antenna=[m.levers or None for m in group],
            )
            self.factors.append((f, (e, keys)))
        self.tdoa.clear()

    def drop_emitter(self, emitter: str) -> None:
        """Forget the pending factors and TDOA pairs of an emitter being retired."""
        for group in [g for g in self.tdoa if g[0] == emitter]:
            del self.tdoa[group]
        self.factors[:] = [(f, o) for f, o in self.factors if not o or o[0] != emitter]

    def clear(self) -> None:
        self.factors.clear()
        self.values.clear()
        self.stamps.clear()


VELOCITY_RELINEARIZE_M_S = 0.01
"""Relinearisation threshold of an FDOA velocity variable (m/s): a fifth of a VIO velocity's
sigma; the FDOA model is nearly linear in it, so relinearising more often buys nothing."""


def _thresholds(p: OnlineParams) -> gtsam.ISAM2ThresholdMap:
    m = gtsam.ISAM2ThresholdMap()
    rot, trans = p.pose_relinearize_threshold
    m.insert(("x", np.array([rot, rot, rot, trans, trans, trans])))
    m.insert(("l", np.full(3, p.emitter_relinearize_threshold_m)))
    # Clock states enter every factor linearly, but a robust kernel weighs a TDOA by its
    # residual at the linearisation point, which holds the clock bias there: a clock left at
    # its prior (hundreds of metres off) had Huber down-weight its TDOA tenfold (iSAM2 needs
    # a threshold for every key letter it sees).
    for letter in (CLOCK_ANCHOR_CHAR, CLOCK_CHAR):
        m.insert((letter, np.asarray(CLOCK_RELINEARIZE_THRESHOLD)))
    m.insert(("v", np.full(3, VELOCITY_RELINEARIZE_M_S)))
    return m


class Isam2:
    """GTSAM's IncrementalFixedLagSmoother with the reference to its linearisation point
    that keeps callbacks from copying it (module docstring)."""

    def __init__(self, online: OnlineParams, factorization: str):
        ip = gtsam.ISAM2Params()
        ip.setRelinearizeThreshold(_thresholds(online))
        # With a skip above 1 the relinearisations are scheduled by Window (forced in
        # _relinearising_update); iSAM2's own count would only ever reach it at its first step.
        ip.relinearizeSkip = 1 if online.relinearize_skip <= 1 else 2**30
        ip.setFactorization(factorization)
        self.factorization = factorization
        self.smoother = gtsam.IncrementalFixedLagSmoother(online.lag_s, ip)
        self.linearization_point = self.smoother.getISAM2().getLinearizationPoint()


class Window:
    """The iSAM2 fixed-lag window: the smoother (built at the first step), the pending
    batch, the poses in the window by stamp, the estimates of those that left it, each
    drone's newest pose, and the relinearisation schedule."""

    def __init__(self, online: OnlineParams):
        self.online = online
        self.isam: Isam2 | None = None
        self.pending = PendingBatch()
        self.in_window: list[tuple[float, int]] = []  # heap of (chunk stamp, key)
        self.final: dict[int, gtsam.Pose3] = {}  # estimates of poses that left the window
        self.final_clock: dict[int, np.ndarray] = {}  # clock states that left with their poses
        self.anchors: list[int] = []  # clock take-off states: they stay, as emitters do
        self.latest: dict[int, gtsam.Pose3] = {}  # each drone's newest pose, cached
        self.last_key: dict[str, int] = {}  # drone -> its newest pose key
        self.lag_s = online.lag_s
        self.since_relinearisation = 0  # iSAM2 steps since the last relinearisation
        self.nuisance: dict[int, float] = {}  # FDOA velocity key -> its chunk stamp
        self.cut = -math.inf  # variables stamped before this have been marginalised

    # ---------------------------------------------------------------- reading
    @property
    def factorization(self) -> str:
        return self.isam.factorization if self.isam else ""

    @property
    def smoother(self) -> gtsam.IncrementalFixedLagSmoother | None:
        return self.isam.smoother if self.isam else None

    def left(self, key: int) -> bool:
        """Whether a pose, a clock state or a nuisance variable left the window
        (marginalised: its factors cannot change)."""
        return (
            key in self.final
            or key in self.final_clock
            or self.nuisance.get(key, math.inf) < self.cut
        )

    def pose(self, key: int) -> gtsam.Pose3:
        """A pose's current estimate (solve frame)."""
        p = self.latest.get(key)
        if p is not None:
            return p
        if self.pending.values.exists(key):
            return self.pending.values.atPose3(key)
        p = self.final.get(key)
        if p is not None:
            return p
        return self._smoother().calculateEstimatePose3(key)

    def point(self, key: int) -> np.ndarray:
        """An emitter's current estimate (solve frame, m)."""
        if self.pending.values.exists(key):
            return np.asarray(self.pending.values.atPoint3(key))
        return np.asarray(self._smoother().calculateEstimatePoint3(key))

    def in_isam(self, key: int) -> bool:
        """Whether a variable is in iSAM2 now (not pending, not marginalised)."""
        if self.isam is None or self.left(key) or self.pending.values.exists(key):
            return False
        return bool(self.isam.linearization_point.exists(key))

    def clock(self, key: int) -> np.ndarray:
        """A clock state's current estimate (:mod:`rfgraph.factors.clock` units); a state that
        left the window keeps the estimate it had then."""
        if self.pending.values.exists(key):
            return np.asarray(self.pending.values.atVector(key))
        x = self.final_clock.get(key)
        if x is not None:
            return x
        return np.asarray(self._smoother().calculateEstimateVector(key))

    def joint_clock_covariance(self, keys: Iterable[int]) -> np.ndarray | None:
        """The joint marginal covariance of clock states in the window (2 per key, in the
        order given), or None when iSAM2 cannot give it."""
        kv = gtsam.KeyVector()
        for k in keys:
            kv.append(k)
        try:
            isam = self._smoother().getISAM2()
            return np.asarray(isam.jointMarginalCovariance(kv).fullMatrix())
        except (RuntimeError, IndexError, EstimationError):
            return None

    def marginal_covariance(self, key: int) -> np.ndarray:
        return np.asarray(self._smoother().marginalCovariance(key))

    def _smoother(self) -> gtsam.IncrementalFixedLagSmoother:
        if self.isam is None:
            raise EstimationError("online: nothing has been estimated yet (no update so far)")
        return self.isam.smoother

    # ---------------------------------------------------------------- adding
    def add_pose(self, key: int, drone: str, stamp: float, initial: gtsam.Pose3) -> None:
        """A new pose, marginalised with the chunk of ``marginalise_every_s`` its stamp is
        in: one costly update per chunk instead of a costly update every time."""
        self.pending.values.insert(key, initial)
        step = self.online.marginalise_every_s
        chunk = math.floor(stamp / step) * step if step > 0 else stamp
        self.pending.stamps[key] = chunk
        heapq.heappush(self.in_window, (chunk, key))
        self.latest[key] = initial
        self.last_key[drone] = key

    def add_clock(self, key: int, value: np.ndarray, stamp: float | None) -> None:
        """A new clock state: a keyframe's (``stamp``: its pose's, with which it is
        marginalised) or a take-off state (``stamp`` None: it stays in the window)."""
        self.pending.values.insert(key, np.asarray(value, dtype=float))
        if stamp is None:
            self.anchors.append(key)
            return
        step = self.online.marginalise_every_s
        chunk = math.floor(stamp / step) * step if step > 0 else stamp
        self.pending.stamps[key] = chunk
        heapq.heappush(self.in_window, (chunk, key))

    def add_variable(self, key: int, initial: np.ndarray, stamp: float) -> None:
        """A nuisance variable (an FDOA's velocity, log format v1.2), marginalised with the
        chunk its ``stamp`` is in; nothing but its own factors reads it."""
        self.pending.values.insert(key, initial)
        step = self.online.marginalise_every_s
        chunk = math.floor(stamp / step) * step if step > 0 else stamp
        self.pending.stamps[key] = chunk
        self.nuisance[key] = chunk

    def relinearises_next(self) -> bool:
        """Whether the next step is due to relinearise (every ``relinearize_skip`` iSAM2
        steps, or at an insertion; one that marginalises waits, see _relinearising_update,
        for up to another ``relinearize_skip``); never with a skip of 1, where iSAM2
        relinearises every step itself and nothing could wait for another."""
        skip = self.online.relinearize_skip
        return skip > 1 and self.since_relinearisation + 1 >= skip

    # ---------------------------------------------------------------- the step
    def step(
        self,
        now: float,
        *,
        lag_s: float,
        weakly_anchored: bool,
        emitter_keys: list[int],
        remove: list[int],
        last_from: float,
        keys_since: Callable[[float], Iterable[int]],
        on_leaving: Callable[[list[int]], None] | None = None,
        clocked: bool = False,
    ) -> list[tuple[Owner, int]]:
        """Run one iSAM2 step with the pending batch; returns each pending factor's owner
        with its index in iSAM2.

        Args:
            now: the newest stamp processed (s).
            lag_s: the lag this step wants (held open while an emitter is unsettled).
            weakly_anchored: some drone has only the weak start prior (picks QR at "AUTO").
            emitter_keys: the keys of the placed emitters (they stay in the window for good).
            remove: iSAM2 indices of factors to remove.
            last_from: the oldest stamp of measurements deferred to the next step by an
                insertion in this one (inf: none).
            keys_since: the pose keys of every drone from a stamp on.
            clocked: some receiver runs on its own clock (picks QR at "AUTO").
            on_leaving: called with the clock states this step marginalises, before it does
                (while iSAM2 still has them).
        """
        if self.isam is None:
            self.isam = self._build(weakly_anchored or clocked)
        smoother = self.isam.smoother
        # A held lag is released by one marginalisation chunk per update, not at once
        # (a hundred seconds of window marginalised in one step: one of the slowest).
        release = max(self.online.marginalise_every_s, 1e-9)
        self.lag_s = max(lag_s, self.lag_s - release)
        smoother.setSmootherLag(self.lag_s)
        leaving, clocks_leaving = self._save_leaving(now)
        if clocks_leaving and on_leaving is not None:
            on_leaving(clocks_leaving)
        for key in clocks_leaving:
            self.final_clock[key] = self.clock(key)
        pending = self.pending
        stamps = dict(pending.stamps)
        for key in (*emitter_keys, *self.anchors):
            stamps[key] = now
        placed_now = any(key in pending.stamps for key in emitter_keys)
        # Relinearise when due, or with an insertion (a batch step that linearises every
        # factor anyway), but not in an update that marginalises: that one waits, unless
        # it is overdue (every update marginalises with marginalise_every_s 0).
        due = self.relinearises_next()
        relinearise = not leaving and (placed_now or due)
        skip = self.online.relinearize_skip
        overdue = leaving and due and self.since_relinearisation + 1 >= 2 * skip
        try:
            if relinearise:
                last = None
                if placed_now:
                    last = {*self.last_key.values(), *emitter_keys, *keys_since(last_from)}
                indices = self._relinearising_update(stamps, remove, last)
            else:
                smoother.update(pending.graph(), pending.values, stamps, remove)  # type: ignore[arg-type]
                indices = smoother.getISAM2Result().getNewFactorsIndices()
                if overdue:  # relinearise after the marginalisation, without new factors
                    smoother.getISAM2().update(
                        gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True
                    )
            relinearised = relinearise or overdue
            self.since_relinearisation = 0 if relinearised else self.since_relinearisation + 1
        except RuntimeError as exc:  # iSAM2 cannot go on from a failed update
            raise self._failure(exc, now) from exc
        owned = list(zip(pending.owners(), (int(i) for i in indices), strict=True))
        if placed_now and skip == 1:
            # a new emitter moves a lot: iterate now (with a longer skip, an update
            # without new factors that does not relinearise changes nothing)
            for _ in range(self.online.iterations_after_placement):
                smoother.update()
        pending.clear()
        try:
            self._refresh_latest()
        except RuntimeError as exc:
            # iSAM2 solves lazily: an update that took an indeterminate system (a finite but
            # absurd value, such as a range of 1e308 m) fails here; it is that update's failure
            raise self._failure(exc, now) from exc
        return owned

    def _relinearising_update(
        self, stamps: dict[int, float], remove: list[int], last: set[int] | None
    ):
        """One iSAM2 step that relinearises, called on iSAM2 itself; returns the new factors'
        indices. With a placed emitter, the keys ``last`` (the emitters, the newest pose of
        each drone and every pose of the measurements deferred to the next update) are
        ordered last.

        Relinearising is scheduled here, not by iSAM2's own count (its ``relinearizeSkip``
        is set out of reach, see Isam2), so that it falls on an insertion, which linearises
        every factor of the window anyway (GTSAM's batch step, taken when an update touches
        most variables), and never on an update that marginalises (the two then coincided
        for the rest of the flight, each of those updates paying both).
        Inserted through the fixed-lag smoother, iSAM2 orders the keys of every new factor
        (every pose with a held measurement) last as one group, and COLAMD then eliminates the
        low-degree newest poses early: the next update, whose factors are on them,
        re-eliminated the whole window a second time; ordered last, the next update
        re-eliminates its usual dozen. The smoother's only other state is its key
        timestamps, registered by the empty update after (nothing leaves the window in this
        update: the caller checks)."""
        assert self.isam is not None  # built by step()
        groups = None
        pending = self.pending
        if last is not None:
            lin = self.isam.linearization_point
            groups = gtsam.KeyGroupMap()
            for key in last:
                if lin.exists(key) or pending.values.exists(key):  # in the window
                    groups.insert2(key, 1)
        smoother = self.isam.smoother
        result = smoother.getISAM2().update(
            pending.graph(), pending.values, remove, groups, None, None, True
        )
        smoother.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), stamps)  # type: ignore[arg-type]
        return result.getNewFactorsIndices()

    def _build(self, ill_conditioned: bool) -> Isam2:
        """Create the iSAM2 smoother. "AUTO" factorisation is Cholesky (faster) unless a
        drone so far has only the weak start prior (no PosePrior): a pose known to 1 km next
        to odometry known to 1 cm is, to GTSAM's Cholesky, an indeterminate system (a 2-pose
        chain fails at anchors above 30-100 m), and QR solves it. A drone without PosePrior
        that appears after the first update leaves Cholesky in place. Receiver clocks take
        QR too: the gauge's hold (a clock mean known to 1 mm) next to rate priors of 15 m/s
        (50 ppb) before any TDOA is, to Cholesky, indeterminate (measured on two clocks alone;
        QR solves it)."""
        factorization = self.online.factorization
        if factorization == "AUTO":
            factorization = "QR" if ill_conditioned else "CHOLESKY"
        return Isam2(self.online, factorization)

    def _save_leaving(self, now: float) -> tuple[int, list[int]]:
        """Keep the estimates of the poses this step marginalises (older than the lag):
        they are the online answer for that part of the trajectory from then on. Returns how
        many leave, and the clock states that leave with them (the caller saves those)."""
        cut = self.cut = now - self.lag_s
        n = 0
        clocks: list[int] = []
        while self.in_window and self.in_window[0][0] < cut:
            _, key = heapq.heappop(self.in_window)
            if is_clock_key(key):
                clocks.append(key)
            else:
                self.final[key] = self.pose(key)
            n += 1
        return n, clocks

    def _failure(self, exc: RuntimeError, now: float) -> EstimationError:
        """The one-line error of an iSAM2 step that failed (iSAM2 cannot go on from it)."""
        hint = ' or online.factorization = "QR"' if self.factorization != "QR" else ""
        return EstimationError(
            f"online: iSAM2 failed at stamp {now:.3f} s "
            f"({first_line(exc)}); the batch smoother (rfgraph solve without "
            f"--online) is damped and may cope{hint}"
        )

    def _refresh_latest(self) -> None:
        """Keep only each drone's newest pose cached, at its updated estimate."""
        smoother = self._smoother()
        fresh = {
            k: self.final[k] if k in self.final else smoother.calculateEstimatePose3(k)
            for k in self.last_key.values()
        }
        self.latest.clear()
        self.latest.update(fresh)


class PoseSnapshot:
    """Poses of the window as 4x4 base_T_body matrices, read once each: placement and
    re-check fits need hundreds, and per-key iSAM2 reads are slow. Cleared whenever the
    trajectories move (an emitter enters the graph); a re-check takes its own."""

    def __init__(self, window: Window):
        self.window = window
        self._matrices: dict[int, np.ndarray] = {}

    def pose(self, key: int) -> np.ndarray:
        T = self._matrices.get(key)
        if T is None:
            T = self._matrices[key] = self.window.pose(key).matrix()
        return T

    def position(self, key: int, lever: Iterable[float] | None = None) -> np.ndarray:
        """A pose's position (m), or that of a lever arm (body frame, m) on it."""
        T = self.pose(key)
        if lever is None:
            return T[:3, 3].copy()
        return T[:3, 3] + T[:3, :3] @ np.asarray(lever)

    def clear(self) -> None:
        self._matrices.clear()
