"""Offline batch smoothing of a whole flight log.

The log is replayed in stamp order through the :class:`~rfgraph.graph.assembler.GraphAssembler`.
At a
series of growing horizons (``first_horizon_s`` after the first odometry, then doubling, then
the end of the log) the graph so far is solved: unknown emitters are placed from the current
trajectory estimate, and new poses are dead-reckoned from the latest solved pose. So emitters
are placed from early windows where drift is still small, the joint solve then corrects the
drift, and each wider window starts from corrected trajectories. With doubling horizons the
total cost stays within about twice that of the final solve (linear in the log).

After the last horizon, an outlier gate rejects measurements whose whitened residual exceeds
``gate_sigmas`` (re-evaluated every round, so a measurement can come back), then marginal
covariances are computed. An emitter or a drone that the graph cannot fix is reported with
status "unobservable" and removed, so it does not spoil the rest.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import cast

import gtsam
import numpy as np

from rfgraph.blas import blas_threads
from rfgraph.config import SmootherParams
from rfgraph.errors import EstimationError, first_line
from rfgraph.estimation import observability
from rfgraph.estimation.clock_prior import ClockState, clock_state
from rfgraph.estimation.clock_tracks import clock_tracks, read_clock
from rfgraph.estimation.fit_rows import antenna_rows, mirror
from rfgraph.estimation.home import covariance_after
from rfgraph.estimation.marginals import TreeMarginals
from rfgraph.estimation.placement import Placement, place_emitter, worth_trying
from rfgraph.estimation.placement_clocks import ClockFit, PlacedEmitter, place_emitters_with_clocks
from rfgraph.estimation.posterior import Kernel, PosteriorCheck
from rfgraph.estimation.shared import (
    antenna,
    check_posterior,
    checked_records,
    clock_bias_m,
    counted_warnings,
    dead_reckoned,
    debiased,
    predicted,
    trajectory_arrays,
    trajectory_poses,
    unobservable_drone_warning,
    unobservable_trajectory,
)
from rfgraph.estimation.solver import (
    NESTED_DISSECTION_MIN_VARIABLES,
    Orderings,
    SolveOutcome,
    indeterminate_key,
    levenberg_marquardt,
)
from rfgraph.factors.clock import state_of_m
from rfgraph.graph.assembler import (
    Assembled,
    GraphAssembler,
    Measurement,
    drone_index_of,
    is_emitter_key,
    is_offset_key,
    is_pose_key,
    point_in,
)
from rfgraph.graph.keys import is_clock_key
from rfgraph.graph.kinds import EMITTER_FIT_KINDS, GATED_KINDS, MeasurementKind
from rfgraph.graph.measurement import Row
from rfgraph.model import ClockOffset, Fdoa, Odometry, PosePrior, Record, Truth
from rfgraph.results import (
    DroneTrajectory,
    EmitterEstimate,
    RejectedMeasurement,
    Result,
    SolverReport,
)

Progress = Callable[[str, float], None]
"""progress(stage, fraction done in [0, 1])."""

_OFFSET_NOISE = gtsam.noiseModel.Isotropic.Sigma(1, 1.0)
"""Prior keeping the offset of a rejected TDOA determinate (it touches nothing else)."""


@dataclass
class _State:
    """The growing graph: factors with metadata, the current values, what was removed."""

    params: SmootherParams
    asm: GraphAssembler
    values: gtsam.Values = field(default_factory=gtsam.Values)
    factors: list[tuple[gtsam.NonlinearFactor | gtsam.NonlinearFactorGraph, Measurement]] = field(
        default_factory=list
    )
    """Each factor (a graph of two for a pseudo-range TDOA) and its measurement."""
    rejected: set[int] = field(default_factory=set)
    dropped_emitters: dict[str, str] = field(default_factory=dict)
    dropped_drones: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    last_outcome: SolveOutcome | None = None
    orderings: Orderings = field(default_factory=Orderings)
    """The elimination order, kept while the variables stay the same (re-solves)."""
    posterior: dict[str, PosteriorCheck] = field(default_factory=dict)
    """Each emitter's posterior check at the final values (rfgraph.estimation.posterior)."""
    unobservable_clocks: dict[str, str] = field(default_factory=dict)
    """Clocks the final graph could not fix (pinned where they were), with the reason."""
    syncs: list[ClockOffset] = field(default_factory=list)
    """The ClockOffsets consumed so far (the clock-aware placement reads them)."""

    def take(self, assembled: Assembled) -> None:
        """Add new poses (dead-reckoned from the current estimate), clock states and factors."""
        for new in assembled.poses:
            self.values.insert(new.key, dead_reckoned(new, self.values.atPose3))
        for key, value in assembled.values:
            self.values.insert(key, value)
        self.add_factors(assembled.factors)

    def debiased(self, measurements: Sequence[Measurement]) -> list[Measurement]:
        """The measurements without their receiver clocks' bias at the current values."""
        return debiased(measurements, self.values.atVector)

    def add_factors(self, factors: Sequence[Row]) -> None:
        """Add factors, with the offset variable of each TDOA (initialised at the estimate).
        The batch's assembler builds every factor (none is None)."""
        for _, m in factors:
            if m.offset_key is not None:
                point = self.asm.offset_initial(m, lambda k: point_in(self.values, k))
                self.values.insert(m.offset_key, point)
            if m.new_variable is not None and not self.values.exists(m.new_variable[0]):
                self.values.insert(m.new_variable[0], np.asarray(m.new_variable[1]))
        self.factors.extend(factors)  # type: ignore[arg-type]

    def drop_factors(self, gone: Callable[[Measurement], bool]) -> None:
        """Remove the factors whose measurement ``gone`` selects, with their offsets; the
        gate's rejections are reset (indices change)."""
        keep = []
        for f, m in self.factors:
            if not gone(m):
                keep.append((f, m))
            elif m.offset_key is not None and self.values.exists(m.offset_key):
                self.values.erase(m.offset_key)
        self.factors = keep
        self.rejected = set()

    def graph(self) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for i, (f, m) in enumerate(self.factors):
            if i not in self.rejected:
                g.push_back(f)
            elif m.offset_key is not None:  # a rejected TDOA's offset: keep it determinate
                b = m.offset_key
                g.add(gtsam.PriorFactorDouble(b, self.values.atDouble(b), _OFFSET_NOISE))
        return g

    def pose_matrix(self, key: int) -> np.ndarray:
        """A pose's 4x4 base_T_body at the current values."""
        return self.values.atPose3(key).matrix()

    def position_of(self, key: int, lever=None) -> np.ndarray:
        """A pose's position, or that of a lever arm (body frame, m) on it."""
        return antenna(self.values.atPose3(key), lever)


@dataclass(frozen=True)
class WarmStart:
    """A previous solve of the same records to start from (the noise calibration's
    re-solves with scaled sigmas: the same variables, values near the new optimum)."""

    values: gtsam.Values
    """Its final values: every variable of the new graph found here starts there (emitters
    are placed there), the others as without a warm start."""
    orderings: Orderings | None = None
    """Its elimination order, reused while the variables are the same."""


def _records(log) -> list[Record]:
    """A FlightLog's records (already in stamp order), or any iterable of records, sorted."""
    if hasattr(log, "records"):
        return checked_records(log.records(), "smooth()", clocks=True)
    return sorted(checked_records(log, "smooth()", clocks=True), key=lambda r: r.stamp)


@blas_threads()
def smooth(
    log,
    params: SmootherParams | None = None,
    *,
    progress: Progress | None = None,
    final_graph: Callable[[_State], None] | None = None,
    warm: WarmStart | None = None,
) -> Result:
    """Smooth a whole flight: trajectories and emitters in the base frame, with covariances.

    Args:
        log: a :class:`rfgraph.io.FlightLog`, or an iterable of records.
        params: configuration (defaults documented in :mod:`rfgraph.config`).
        progress: optional callback ``progress(stage, fraction)``.
        final_graph: optional callback given the final graph state (factors, rejections,
            values) before the result is built; the noise calibration reads it
            (:mod:`rfgraph.estimation.calibration.rows`) and must not change it.
        warm: optional previous solve of the same records: no window is solved, the
            variables start at its values and the final solve reuses its elimination order
            (None: the windowed solve, unchanged).

    Returns:
        The :class:`~rfgraph.results.Result`. Convergence and observability are statuses.

    Raises:
        EstimationError: the log has no Odometry at all (there is no trajectory to solve).
    """
    t_start = time.perf_counter()
    p = params or SmootherParams()
    records = [r for r in _records(log) if not isinstance(r, Truth)]
    odometry_stamps = [r.stamp for r in records if isinstance(r, Odometry)]
    if not odometry_stamps:
        raise EstimationError("the log has no rfgraph.Odometry messages: nothing to smooth")
    asm = GraphAssembler.for_batch(p)
    asm.expect_priors(
        [r for r in records if isinstance(r, PosePrior)],
        [r for r in records if isinstance(r, Odometry)],
    )
    asm.expect_clocks(records)
    st = _State(p, asm)
    if warm is not None and warm.orderings is not None:
        st.orderings = warm.orderings
    t0, t_end = min(odometry_stamps), max(r.stamp for r in records)
    horizon = t0 + p.init.first_horizon_s
    timing: dict[str, float] = {}
    t_build = time.perf_counter()
    for r in records:
        if r.stamp > horizon:
            # A window is solved only while some emitter waits to be placed: once all are in,
            # the final solve starts from the last corrected window (the drift after it is
            # pinned by the emitters), which saves half the cost on long flights.
            if warm is None and _placement_due(st):
                _solve_window(st, force=False)
            horizon = t0 + 2.0 * (horizon - t0)
            if progress:  # the windows and the assembly: the first 60 % of the bar
                progress("solving", 0.6 * (r.stamp - t0) / max(t_end - t0, 1e-9))
        if isinstance(r, ClockOffset):
            st.syncs.append(r)
        st.take(asm.add(r))
    asm.finish()
    timing["windows_s"] = time.perf_counter() - t_build
    t_final = time.perf_counter()
    if progress:
        progress("final", 0.6)
    if warm is not None:
        _warm_start(st, warm.values)
    _solve_window(st, force=True)
    _gate(st)
    if _replace_misplaced(st):
        _solve_window(st, force=True)
        _gate(st)
    if p.posterior_check and _move_to_better_modes(st):
        _gate(st)
    if p.posterior_check and _collective_mirror(st):
        _gate(st)
    if p.posterior_check and warm is None and _tdoa_only_rival(st, records):
        _gate(st)
    _check_odometry(st)
    timing["final_solve_s"] = time.perf_counter() - t_final
    t_cov = time.perf_counter()
    if progress:
        progress("covariance", 0.85)
    marginals = _observable_marginals(st)
    if final_graph is not None:
        final_graph(st)
    timing["covariance_s"] = time.perf_counter() - t_cov
    if progress:
        progress("done", 1.0)
    result = _result(st, marginals)
    timing["wall_s"] = time.perf_counter() - t_start
    return result.with_timing(**timing)


ODOMETRY_BIAS_Z = 6.0
"""An odometry residual component whose sum over a drone's flight exceeds this many sigmas
(of the sum) is reported: a drift or bias the odometry's sigmas do not cover. Honest odometry
gives |z| <= 1.5 on simulated flights; a 0.5 deg/s yaw drift of one drone gave 8-9 for it
(and up to 7 for the others it pulls along, hence only the worst is named)."""

_AXES = ("rotation x", "rotation y", "rotation z", "position x", "position y", "position z")


def _check_odometry(st: _State) -> None:
    """Warn when a drone's odometry disagrees systematically with the other measurements.

    Each odometry factor's whitened residual is ~N(0, I) when its sigmas are honest, so the
    sum over a drone's n increments divided by sqrt(n) is ~N(0, 1) per axis; a drift the
    sigmas understate (VIO yaw drift, a scale error) adds up along the flight instead."""
    sums: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    for i, (f, m) in enumerate(st.factors):
        if m.kind != MeasurementKind.ODOMETRY or i in st.rejected:
            continue
        d = m.ids["drone"]
        if d in st.dropped_drones:
            continue
        # an odometry factor is a BetweenFactorPose3, a NoiseModelFactor
        whitened = np.asarray(cast(gtsam.NoiseModelFactor, f).whitenedError(st.values))
        sums[d] = sums.get(d, 0.0) + whitened
        counts[d] = counts.get(d, 0) + 1
    worst = None
    for d, total in sums.items():
        z = total / math.sqrt(counts[d])
        axis = int(np.argmax(np.abs(z)))
        if worst is None or abs(z[axis]) > abs(worst[2]):
            worst = (d, axis, float(z[axis]))
    if worst is not None and abs(worst[2]) > ODOMETRY_BIAS_Z:
        d, axis, z_worst = worst
        st.warnings.append(
            f"odometry of drone {d} disagrees systematically with the other measurements "
            f"({_AXES[axis]}: its residuals sum to {z_worst:+.1f} sigma over the flight): a drift "
            "its sigmas do not cover? (other drones may be pulled along)"
        )


def _warm_start(st: _State, values: gtsam.Values) -> None:
    """The variables of ``st`` moved to ``values`` where it has them, and the unplaced
    emitters it has placed there (the rest are placed as usual by the final window)."""
    _update_common(st, values)
    for emitter in [e for e in st.asm.unplaced() if e not in st.dropped_emitters]:
        key = st.asm.emitter_key_of(emitter)
        if values.exists(key):
            st.values.insert(key, values.atPoint3(key))
            st.add_factors(st.asm.place_emitter(emitter))
    _update_common(st, values)  # the offsets of the factors just added


def _update_common(st: _State, source: gtsam.Values) -> None:
    """The variables of ``st`` that ``source`` also has moved to its values."""
    common = gtsam.Values(source)
    for key in source.keys():
        if not st.values.exists(key):
            common.erase(key)
    st.values.update(common)


def _placement_due(st: _State) -> bool:
    return any(
        worth_trying(st.asm.held_measurements(e), st.params.init)
        for e in st.asm.unplaced()
        if e not in st.dropped_emitters
    )


def _solve_window(st: _State, *, force: bool) -> None:
    """Place what can be placed, then solve the whole graph so far."""
    todo = [e for e in st.asm.unplaced() if e not in st.dropped_emitters]
    placements = _placements(st, todo, force=force)
    for emitter in todo:
        pl = placements[emitter]
        if pl.position_m is None:
            if force:
                st.dropped_emitters[emitter] = pl.reason
            continue
        st.values.insert(st.asm.emitter_key_of(emitter), pl.position_m)
        st.add_factors(st.asm.place_emitter(emitter))
    if st.values.size() == 0:
        return
    _optimise(st, final=force)


def _placements(st: _State, todo: list[str], *, force: bool) -> dict[str, Placement]:
    """Placements of the unplaced emitters: one by one on the base clock; with receiver
    clocks, jointly with them (:mod:`rfgraph.estimation.placement_clocks`), and the clock
    states initialised from that fit when no emitter informed them yet."""
    clocks = st.asm.clocks
    if not clocks.clocks:
        return _one_by_one(st, todo, st.asm.held_measurements, force=force)
    placed = {
        e: PlacedEmitter(
            np.asarray(st.values.atPoint3(st.asm.emitter_key_of(e))),
            [m for _, m in st.factors if m.emitter == e],
        )
        for e in st.asm.placed
        if e not in st.dropped_emitters and st.values.exists(st.asm.emitter_key_of(e))
    }
    try:
        res = place_emitters_with_clocks(
            {e: st.asm.held_measurements(e) for e in todo},
            st.pose_matrix,
            frozenset(clocks.clocks),
            functools.partial(_clock_state, st),
            placed=placed,
            priors={e: st.asm.emitter_priors.get(e, []) for e in todo},
            syncs=st.syncs,
            params=st.params.init,
            force=force,
        )
    except np.linalg.LinAlgError:
        # the clock fit's information was numerically singular (e.g. null priors with
        # near-perfect oscillators): each emitter placed from its TDOA without the clock
        # bias of the current estimate, as a solve with clocks known would
        st.asm.warn("clock-aware placement failed numerically: emitters placed one by one")
        return _one_by_one(
            st, todo, lambda e: st.debiased(st.asm.held_measurements(e)), force=force
        )
    if not placed and res.clocks:
        _initial_clocks(st, res.clocks)
    return res.placements


def _one_by_one(
    st: _State,
    todo: list[str],
    measurements_of: Callable[[str], Sequence[Measurement]],
    *,
    force: bool,
) -> dict[str, Placement]:
    """Each emitter placed on its own from ``measurements_of(emitter)``."""
    return {
        e: place_emitter(
            measurements_of(e),
            st.pose_matrix,
            st.asm.emitter_priors.get(e, []),
            st.params.init,
            force=force,
        )
        for e in todo
    }


def _clock_state(st: _State, drone: str, t_s: float) -> ClockState:
    """What the solve knows of a drone's clock at ``t_s``, as the placement takes it: the
    current estimate (the priors' means before any solve), with the priors' covariance
    carried to ``t_s`` (no marginals are computed between windows: a looser prior than the
    estimate deserves, never a tighter one)."""
    c = st.asm.clocks.clocks[drone]
    prior = clock_state(c.record).propagated(t_s)
    if not (c.anchored and st.values.exists(c.anchor_key)):
        return prior
    offset, rate = read_clock(c, st.values.atVector, t_s)
    return dataclasses.replace(prior, offset_m=offset, rate_m_s=rate)


def _initial_clocks(st: _State, fits: dict[str, ClockFit]) -> None:
    """Clock states from the placement's fit (the first emitters placed): the take-off
    state on the fit's line at take-off, each keyframe's noise the fit's departure from it."""
    for drone, fit in fits.items():
        c = st.asm.clocks.clocks.get(drone)
        if c is None or not (c.anchored and st.values.exists(c.anchor_key)):
            continue
        x0 = np.array([fit.offset_at(c.t0), float(fit.rate_m_s[0])])
        st.values.update(c.anchor_key, state_of_m(x0))
        for key, stamp in c.wander.values():
            if st.values.exists(key):
                line = x0[0] + x0[1] * (stamp - c.t0)
                k = int(np.clip(np.searchsorted(fit.knots_s, stamp, side="right") - 1, 0, None))
                w = np.array([fit.offset_at(stamp) - line, float(fit.rate_m_s[k]) - x0[1]])
                st.values.update(key, state_of_m(w))


def _optimise(st: _State, *, final: bool = True) -> SolveOutcome:
    sp = st.params.solver
    if not final:
        sp = dataclasses.replace(sp, relative_tolerance=sp.window_relative_tolerance)
    outcome = st.last_outcome = levenberg_marquardt(st.graph(), st.values, sp, st.orderings)
    st.values = outcome.values
    return outcome


def _of_emitter(emitter: str, m: Measurement) -> bool:
    return m.emitter == emitter


def _whitened_residuals(st: _State) -> tuple[list[int], np.ndarray]:
    """|residual| / sigma of every gated measurement at the current values (NumPy)."""
    idx, res = [], []
    pos: dict[int, np.ndarray] = {}

    def at(key: int, lever=None) -> np.ndarray:
        if lever is not None:  # a lever arm on a keyframe (sparse keyframes)
            return st.position_of(key, lever)
        v = pos.get(key)
        if v is None:
            if is_emitter_key(key):
                v = np.asarray(st.values.atPoint3(key))
            else:
                v = np.asarray(st.values.atPose3(key).translation())
            pos[key] = v
        return v

    for i, (f, m) in enumerate(st.factors):
        if m.kind not in GATED_KINDS:
            continue
        if m.kind == MeasurementKind.FDOA:  # reads velocities: the factor's own residual
            idx.append(i)
            res.append(abs(float(f.unwhitenedError(st.values)[0])) / m.sigma_m)  # type: ignore[union-attr]
            continue
        e = None if m.emitter is None else at(st.asm.emitter_key_of(m.emitter))
        pred, _ = predicted(m, at, e)
        if m.clock_reads:
            pred += clock_bias_m(m, st.values.atVector)
        idx.append(i)
        res.append(abs(pred - m.value) / m.sigma_m)
    return idx, np.asarray(res)


def _gate(st: _State) -> None:
    """Reject measurements beyond ``gate_sigmas``; re-solve until the set stops changing."""
    rb = st.params.robust
    if rb.gate_sigmas <= 0 or not math.isfinite(rb.gate_sigmas):
        return
    for _ in range(rb.gate_rounds):
        idx, res = _whitened_residuals(st)
        new = {i for i, r in zip(idx, res, strict=True) if r > rb.gate_sigmas}
        if new == st.rejected:
            return
        st.rejected = new
        _optimise(st)


def _replace_misplaced(st: _State) -> bool:
    """Re-place emitters the gate rejected too much of (a mirror or a local minimum would
    otherwise reject the good measurements that could correct it). True if any was."""
    limit = st.params.robust.replace_rejected_fraction
    replaced = False
    for emitter in list(st.asm.placed):
        idx = [
            i
            for i, (_, m) in enumerate(st.factors)
            if m.emitter == emitter and m.kind in GATED_KINDS
        ]
        if not idx or sum(i in st.rejected for i in idx) <= limit * len(idx):
            continue
        measurements = [st.factors[i][1] for i in idx]
        old = st.asm.replace_emitter(emitter, measurements)
        st.drop_factors(functools.partial(_of_emitter, emitter))
        if st.values.exists(old):
            st.values.erase(old)
        st.warnings.append(
            f"emitter {emitter} re-placed: the gate rejected most of its measurements"
        )
        replaced = True
    return replaced


def _kept_measurements(st: _State, emitter: str) -> list[Measurement]:
    """The emitter's TDOA and range measurements the gate kept, without their receiver
    clocks' bias at the current values (the fits that judge an emitter see positions only)."""
    return st.debiased(
        [
            m
            for i, (_, m) in enumerate(st.factors)
            if m.emitter == emitter and m.kind in EMITTER_FIT_KINDS and i not in st.rejected
        ]
    )


def _move_to_better_modes(st: _State) -> bool:
    """Move emitters to a mode of their posterior that fits clearly better than the optimum
    (the mirror in the team's plane, where the placement chose the wrong side and LM cannot
    cross the ridge), then solve again; kept only if the whole graph's error drops. True if
    the solution changed. The checks are kept in ``st.posterior`` while they hold."""
    for emitter in sorted(st.asm.placed):
        key = st.asm.emitter_key_of(emitter)
        if emitter in st.dropped_emitters or not st.values.exists(key):
            continue
        st.posterior[emitter] = _check_posterior(st, emitter, np.asarray(st.values.atPoint3(key)))
    moved = [(e, chk) for e, chk in st.posterior.items() if chk.better_m is not None]
    if not moved:
        return False
    before = gtsam.Values(st.values)  # copied only when something moves
    for emitter, chk in moved:
        st.values.update(st.asm.emitter_key_of(emitter), chk.better_m)  # type: ignore[arg-type]
        for _, m in st.factors:  # the TDOA offsets where the moved emitter puts them
            if m.emitter == emitter and m.offset_key is not None:
                b = st.asm.offset_initial(m, lambda k: point_in(st.values, k))
                st.values.update(m.offset_key, b)
    error_before = st.last_outcome.final_error if st.last_outcome else math.inf
    outcome_before = st.last_outcome
    if not _optimise(st).final_error < error_before:
        st.values, st.last_outcome = before, outcome_before
        return False
    st.posterior = {}  # every estimate moved a little: checked again for the result
    for emitter, chk in moved:
        st.warnings.append(
            f"emitter {emitter} moved to a mode of its posterior that fits better by "
            f"{chk.gain:.0f} (chi-square; its mirror in the team's plane?)"
        )
    return True


MIRROR_AMBIGUOUS_CHI2 = 9.0
"""With receiver clocks, the collective mirror of the emitters that fits within this much
chi-square of the optimum makes them ambiguous (reported unobservable, with the reason)."""


def _collective_mirror(st: _State) -> bool:
    """With receiver clocks, every emitter mirrored at once in the team's plane, and solved
    again: kept if the graph fits better. A team flying near one plane hears an emitter and
    its mirror alike, and with clocks free the pairs' clock biases can absorb what tells them
    apart for one emitter at a time, so the per-emitter mode search cannot leave a collective
    wrong minimum (all emitters ~110 m high on the default flight, measured). A mirror that
    fits nearly as well makes the emitters ambiguous. True if the solution changed."""
    if not st.asm.clocks.clocks or st.last_outcome is None:
        return False
    moved = {}
    for emitter in sorted(st.asm.placed):
        key = st.asm.emitter_key_of(emitter)
        if emitter in st.dropped_emitters or not st.values.exists(key):
            continue
        rows = antenna_rows(_kept_measurements(st, emitter), st.pose_matrix)
        x = mirror(rows, np.asarray(st.values.atPoint3(key)))
        if x is not None:
            moved[emitter] = x
    if not moved:
        return False
    before, outcome_before = gtsam.Values(st.values), st.last_outcome
    for emitter, x in moved.items():
        st.values.update(st.asm.emitter_key_of(emitter), x)
    outcome = _optimise(st)
    # A second mode only if the solve stayed near the mirror (it may slide back to the first).
    apart = min(
        float(
            np.linalg.norm(
                st.values.atPoint3(st.asm.emitter_key_of(e))
                - before.atPoint3(st.asm.emitter_key_of(e))
            )
        )
        / max(float(np.linalg.norm(x - before.atPoint3(st.asm.emitter_key_of(e)))), 1e-9)
        for e, x in moved.items()
    )
    if apart < 0.5:
        st.values, st.last_outcome = before, outcome_before
        return False
    gain = 2.0 * (outcome_before.final_error - outcome.final_error)  # chi-square
    if gain > 0.0:
        st.posterior = {}
        st.warnings.append(
            f"emitters {', '.join(moved)} moved to their collective mirror in the team's "
            f"plane, which fits better by {gain:.0f} (chi-square)"
        )
    else:
        st.values, st.last_outcome = before, outcome_before
    if abs(gain) < MIRROR_AMBIGUOUS_CHI2:
        for emitter in moved:
            st.dropped_emitters.setdefault(
                emitter,
                f"ambiguous: with the receiver clocks free, the emitters mirrored in the team's "
                f"plane fit as well (chi-square {abs(gain):.1f} apart)",
            )
    return gain > 0.0


def _tdoa_only_rival(st: _State, records: Sequence[Record]) -> bool:
    """With receiver clocks and FDOA, the graph solved again from the TDOA-only solution of
    the same log, kept if it fits better. FDOA reads the clocks' rates, and the joint solve
    can settle in a wrong minimum that neither the per-emitter mode search nor the collective
    mirror leaves: every emitter tens of metres high with sigmas of a few metres, where the
    TDOA alone place them (docs/decisions.md, 2026-12-16). It costs a TDOA-only solve and a
    re-solve, so only logs with both clocks and FDOA pay it. True if the solution changed."""
    if not st.asm.clocks.clocks or st.last_outcome is None:
        return False
    if not any(isinstance(r, Fdoa) for r in records):
        return False
    captured: list[gtsam.Values] = []
    try:
        smooth(  # only its values are used: no covariances for its result
            [r for r in records if not isinstance(r, Fdoa)],
            dataclasses.replace(st.params, covariances=False),
            final_graph=lambda s: captured.append(gtsam.Values(s.values)),
        )
    except EstimationError:
        return False
    if not captured:
        return False
    before, outcome_before = gtsam.Values(st.values), st.last_outcome
    _update_common(st, captured[0])
    outcome = _optimise(st)
    gain = 2.0 * (outcome_before.final_error - outcome.final_error)  # chi-square
    if not gain > 0.0:
        st.values, st.last_outcome = before, outcome_before
        return False
    st.posterior = {}
    st.warnings.append(
        "the solve started again from the TDOA-only solution fits better by "
        f"{gain:.0f} (chi-square): kept"
    )
    return True


def _check_posterior(st: _State, emitter: str, position_m: np.ndarray) -> PosteriorCheck:
    priors = st.asm.emitter_priors.get(emitter, [])
    measurements = _kept_measurements(st, emitter)
    return check_posterior(st.params, measurements, st.pose_matrix, priors, position_m)


def _remove_emitter(st: _State, emitter: str, reason: str) -> None:
    key = st.asm.emitter_key_of(emitter)
    st.dropped_emitters[emitter] = reason
    st.drop_factors(functools.partial(_of_emitter, emitter))
    if st.values.exists(key):
        st.values.erase(key)


def _remove_drone(st: _State, drone: str, reason: str) -> None:
    index = st.asm.tracks[drone].index
    st.dropped_drones[drone] = reason

    def measured() -> set[str]:
        return {m.emitter for _, m in st.factors if m.emitter is not None and m.pose_keys}

    before = measured()
    st.drop_factors(lambda m: any(drone_index_of(k) == index for k in m.pose_keys))
    for k in list(st.values.keys()):
        if is_pose_key(k) and drone_index_of(k) == index:
            st.values.erase(k)
    for emitter in sorted(before - measured()):  # only this drone measured them
        if emitter not in st.dropped_emitters:
            _remove_emitter(st, emitter, "unobservable: every drone that measured it was dropped")


def _observable_marginals(st: _State) -> TreeMarginals | None:
    """Marginals of the final graph; unobservable emitters/drones are removed until it works."""
    for _ in range(len(st.asm.emitter_index) + len(st.asm.tracks) + 1):
        if st.values.size() == 0:
            return None
        graph = st.graph()
        try:
            # a big graph in the solver's own order (kept from the last solve): on a team
            # COLAMD's order costs more than the elimination itself
            big = st.values.size() >= NESTED_DISSECTION_MIN_VARIABLES
            return TreeMarginals(graph, st.values, st.orderings(graph) if big else None)
        except RuntimeError as exc:
            key = indeterminate_key(exc)
            if key is None:
                st.warnings.append(f"covariances unavailable: {first_line(exc)}")
                return None
            if is_clock_key(key):
                _pin_clock(st, key)
                _optimise(st)
                continue
            if is_offset_key(key):  # a TDOA's offset: its emitter is what is not fixed
                key = next(
                    st.asm.emitter_key_of(m.emitter)  # type: ignore[arg-type]
                    for _, m in st.factors
                    if m.offset_key == key
                )
            if is_emitter_key(key):
                name = _emitter_name(st, key)
                _remove_emitter(st, name, "unobservable: the measurements do not fix its position")
            else:
                name = _drone_name(st, key)
                _remove_drone(st, name, "unobservable: nothing ties its trajectory to the base")
            _optimise(st)
            st.posterior = {}  # checked at values that changed
    return None


def _pin_clock(st: _State, key: int) -> None:
    """A clock the graph cannot fix (a free common mode the gauge did not see, or a clock
    nothing reads): its take-off state held where it is, reported unobservable."""
    name, c = next(
        (n, c)
        for n, c in st.asm.clocks.clocks.items()
        if key == c.anchor_key or any(key == k for k, _ in c.wander.values())
    )
    st.unobservable_clocks[name] = "unobservable: the measurements do not fix it"
    x = np.asarray(st.values.atVector(c.anchor_key))
    meta = Measurement(MeasurementKind.CLOCK_PRIOR, c.t0, {"drone": name}, (), None, 0.0, 0.0)
    pin = gtsam.PriorFactorVector(c.anchor_key, x, gtsam.noiseModel.Isotropic.Sigma(2, 1e-3))
    st.factors.append((pin, meta))


def _emitter_name(st: _State, key: int) -> str:
    for name in st.asm.emitter_index:
        if st.asm.emitter_key_of(name) == key:
            return name
    raise KeyError(key)  # pragma: no cover


def _drone_name(st: _State, key: int) -> str:
    index = drone_index_of(key)
    for name, tr in st.asm.tracks.items():
        if tr.index == index:
            return name
    raise KeyError(key)  # pragma: no cover


def _result(st: _State, marginals: TreeMarginals | None) -> Result:
    p = st.params
    if marginals is not None and p.covariances:  # every keyframe's, in one sweep
        marginals.sweep(
            k
            for name, tr in st.asm.tracks.items()
            if name not in st.dropped_drones
            for k in tr.odometry_keys
        )
    emitters: dict[str, EmitterEstimate] = {}
    for name in st.asm.emitter_index:
        key = st.asm.emitter_key_of(name)
        if name in st.dropped_emitters or not st.values.exists(key):
            reason = st.dropped_emitters.get(name, "never placed")
            emitters[name] = EmitterEstimate(name, "unobservable", reason=reason)
            continue
        pos = np.asarray(st.values.atPoint3(key))
        cov = None
        if marginals is not None and p.covariances:
            cov = _covariance(st, marginals, key)
        if cov is not None and p.posterior_check:
            chk = st.posterior.get(name) or _check_posterior(st, name, pos)
            cov = chk.covariance(cov)
        if cov is not None:
            if np.sqrt(np.max(np.linalg.eigvalsh(cov))) > p.max_emitter_sigma_m:
                emitters[name] = EmitterEstimate(
                    name, "unobservable", reason="position sigma above max_emitter_sigma_m"
                )
                continue
        verdict = observability.judge(
            _kept_measurements(st, name),
            st.pose_matrix,
            st.asm.emitter_priors.get(name, []),
            pos,
            cov,
            kernel=Kernel.of(p.robust.kernel, p.robust.kernel_k),
            posterior=st.posterior.get(name),
            init=p.init,
        )
        if not verdict.ok:  # reported, and warned of below, like a dropped emitter
            st.dropped_emitters[name] = verdict.reason
            emitters[name] = EmitterEstimate(name, "unobservable", reason=verdict.reason)
            continue
        emitters[name] = EmitterEstimate(name, "ok", pos, cov)
    drones: dict[str, DroneTrajectory] = {}
    for name, tr in st.asm.tracks.items():
        if not tr.odometry_keys:
            continue
        if name in st.dropped_drones:
            drones[name] = unobservable_trajectory(name, tr.odometry_stamps)
            continue
        # Between keyframes, a message's pose is its keyframe's composed with the odometry
        # since it (GraphAssembler.odometry_offsets); so is its position covariance.
        sparse = st.asm.odometry_offsets(name)
        poses = trajectory_poses(tr.odometry_keys, sparse, st.values.atPose3)
        xyz, quat = trajectory_arrays(poses)
        n = len(tr.odometry_keys)
        nothing: list[None] = [None] * n
        offsets: Sequence[gtsam.Pose3 | None] = sparse or nothing
        offset_var: Sequence[np.ndarray | None] = st.asm.odometry_offset_variances(name) or nothing
        sig = None
        if marginals is not None and p.covariances:
            covs: dict[int, np.ndarray | None] = {}
            for k in tr.odometry_keys:
                if k not in covs:
                    covs[k] = _covariance(st, marginals, k)
            if all(c is not None for c in covs.values()):
                keys = tr.odometry_keys
                sig = position_sigmas(
                    np.array([covs[k] for k in keys]).reshape(-1, 6, 6),
                    np.array([st.values.atPose3(k).rotation().matrix() for k in keys]).reshape(
                        -1, 3, 3
                    ),
                    np.array([np.zeros(3) if o is None else o.translation() for o in offsets]),
                    np.array([np.zeros(6) if v is None else v for v in offset_var]),
                )
        last_cov = covs.get(tr.odometry_keys[-1]) if sig is not None else None
        if last_cov is not None and offsets[-1] is not None:  # the way home starts here
            last_cov = covariance_after(last_cov, offsets[-1].matrix())
        drones[name] = DroneTrajectory(
            name, "ok", np.asarray(tr.odometry_stamps), xyz, quat, sig, last_cov
        )
    o = st.last_outcome
    solver = (
        SolverReport(o.status, o.iterations, o.initial_error, o.final_error, o.message)  # type: ignore[arg-type]
        if o
        else SolverReport("failed", 0, math.nan, math.nan, "nothing to solve")
    )
    idx, res = _whitened_residuals(st)
    residual = dict(zip(idx, res, strict=True))
    rejected = [
        RejectedMeasurement(
            st.factors[i][1].kind,  # type: ignore[arg-type]
            st.factors[i][1].stamp,
            dict(st.factors[i][1].ids),
            float(residual.get(i, math.nan)),
        )
        for i in sorted(st.rejected)
    ]
    clocks = _clocks(st, marginals)
    warnings = counted_warnings(st.asm.warnings) + st.warnings
    for name, reason in st.dropped_emitters.items():
        warnings.append(f"emitter {name} unobservable: {reason}")
    for name, reason in st.dropped_drones.items():
        warnings.append(unobservable_drone_warning(name, reason))
    for name, track in clocks.items():
        if track.status != "ok":
            warnings.append(f"clock of drone {name} {track.reason}")
    return Result(drones, emitters, solver, warnings, rejected, {}, clocks)


def _clocks(st: _State, marginals: TreeMarginals | None) -> dict:
    """The receiver clocks' estimates (:mod:`rfgraph.estimation.clock_tracks`)."""
    if not st.asm.clocks.clocks:
        return {}
    joint = None
    if marginals is not None and st.params.covariances:

        def joint(keys: Sequence[int]) -> np.ndarray | None:
            kv = gtsam.KeyVector()
            for k in keys:
                kv.append(k)
            try:
                return np.asarray(marginals.jointMarginalCovariance(kv).fullMatrix())
            except (RuntimeError, IndexError):
                return None

    read = {
        k
        for i, (_, m) in enumerate(st.factors)
        if i not in st.rejected and m.kind in (MeasurementKind.TDOA, MeasurementKind.CLOCK_OFFSET)
        for k in m.clock_keys
    }
    tracks = clock_tracks(
        st.asm.clocks,
        st.values.atVector,
        joint,
        dropped=st.dropped_drones,
        exists=st.values.exists,
        read=read,
    )
    for name, reason in st.unobservable_clocks.items():
        if name in tracks:
            tracks[name] = dataclasses.replace(tracks[name], status="unobservable", reason=reason)
    return tracks


def _covariance(st: _State, marginals: TreeMarginals, key: int) -> np.ndarray | None:
    """A variable's marginal covariance; None, with one warning per flight, when GTSAM cannot
    compute it (a numerically indeterminate system shows up only in some marginals)."""
    try:
        return np.asarray(marginals.marginalCovariance(key))
    except (RuntimeError, IndexError) as exc:
        warning = f"some covariances unavailable ({first_line(exc)})"
        if warning not in st.warnings:
            st.warnings.append(warning)
        return None


def position_sigmas(
    full: np.ndarray, R: np.ndarray, lever: np.ndarray, offset_var: np.ndarray
) -> np.ndarray:
    """Base-axes position sigmas (n, 3) of n points, each a lever arm ``lever[i]`` (body
    frame, m; zero at the keyframe itself) on a keyframe with rotation ``R[i]`` and 6x6
    marginal ``full[i]`` (GTSAM's: body frame, [rotation, translation]), plus the odometry's
    variances over the offset ``offset_var[i]`` ([rotation x3, position x3], body frame).
    The point p = t + R l moves by R (v - [l]x w) (sparse keyframes)."""
    lever = lever.reshape(-1, 3)
    offset_var = offset_var.reshape(-1, 6)
    lx, ly, lz = lever[:, 0], lever[:, 1], lever[:, 2]
    zero = np.zeros_like(lx)
    skew = np.stack(
        [
            np.stack([zero, -lz, ly], -1),
            np.stack([lz, zero, -lx], -1),
            np.stack([-ly, lx, zero], -1),
        ],
        axis=1,
    )
    Rs = R @ skew
    J = np.concatenate([-Rs, R], axis=2)  # (n, 3, 6)
    cov = J @ full @ J.transpose(0, 2, 1)
    cov += (R * offset_var[:, None, 3:]) @ R.transpose(0, 2, 1)
    cov += (Rs * offset_var[:, None, :3]) @ Rs.transpose(0, 2, 1)
    return np.sqrt(np.clip(np.einsum("nii->ni", cov), 0.0, None))
