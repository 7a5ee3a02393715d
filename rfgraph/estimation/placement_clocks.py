"""Placing unknown emitters when the receivers run on their own clocks (log format v1.1).

A TDOA between receivers a and b then measures ``|e − p_a| − |e − p_b| + c·(δ_a − δ_b)(t)``:
a pair bias common to every emitter the pair hears at ``t``, slow, and kilometres large after
minutes. :func:`~rfgraph.estimation.placement.place_emitter` would fit the bias into the
position. Here the emitters heard in the held window are fitted *together* with every
clocked drone's clock (a chain of knots, :mod:`rfgraph.estimation.clock_design`, linear,
so eliminated in closed form for any emitter positions: variable projection):

1. each emitter alone (with the already placed ones and the syncs, which inform the
   clocks): a multi-start grid as in placement.py, on the cost with the clocks projected
   out. One emitter barely tells a pair's bias from its own position, so these are rough;
2. all emitters jointly from those starts (Levenberg-Marquardt on the projected cost);
3. each emitter again from a full grid with the others held at their joint estimates (the
   others now pin the clocks: differences between emitters cancel the bias), then jointly;
4. each emitter judged from the joint information with the clocks marginalised (not the
   known-clock sigma): unconstrained, too poorly constrained, range unresolved or mirror
   ambiguous emitters are left unplaced with the reason, and the rest are fitted again
   without them, so that one unresolvable emitter spoils no other.

Logs without clocked receivers never come here: :func:`place_emitters_with_clocks` hands
them to ``place_emitter`` unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from rfgraph.config import InitParams
from rfgraph.estimation.clock_fit import JOINT_ITERATIONS, ClockedFit, ClockFit, PlacedEmitter
from rfgraph.estimation.clock_prior import ClockStateOf
from rfgraph.estimation.placement import (
    Placement,
    place_emitter,
)
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import ClockOffset, EmitterPrior

ROUNDS = 2
"""Rounds of step 3 (re-placing each emitter with the others held): the second one catches
an emitter whose first re-placement was made against a still-wrong neighbour."""

SWAP_RIVALS = 3
"""Rival minima per emitter tried as a joint start (:func:`_swaps`)."""

IRLS_ROUNDS = 3
"""Robust reweighting rounds after each joint fit."""

COARSE_ROWS = 60
"""Rows per emitter of the grid's first iterations (every start): geometry, not volume."""


@dataclass(frozen=True)
class ClockedPlacements:
    """What :func:`place_emitters_with_clocks` returns.

    Attributes:
        placements: one Placement per emitter of ``held`` (as ``place_emitter``'s).
        clocks: per clocked drone of the fit, its clock at the placed emitters (empty when
            no emitter was placed or no receiver is clocked): initial values for the graph.
        reference: the drone the offsets are observed relative to (a drone on the base
            clock if one is in the fit, else the first clocked drone), or None.
    """

    placements: dict[str, Placement]
    clocks: dict[str, ClockFit] = field(default_factory=dict)
    reference: str | None = None


def place_emitters_with_clocks(
    held: Mapping[str, Sequence[Measurement]],
    pose_of: Callable[[int], np.ndarray],
    clocked: Collection[str],
    clock_of: ClockStateOf,
    *,
    placed: Mapping[str, PlacedEmitter] | None = None,
    priors: Mapping[str, Sequence[EmitterPrior]] | None = None,
    syncs: Sequence[ClockOffset] = (),
    params: InitParams | None = None,
    force: bool = False,
) -> ClockedPlacements:
    """Place the unplaced emitters of a window jointly with the receivers' clocks.

    Args:
        held: per unplaced emitter, its held measurements (TDOA and ranges are used; a
            TDOA's ``ids`` name ``receiver_a`` and ``receiver_b``, a range's ``drone``).
        pose_of: a receiver pose key's 4x4 ``base_T_body`` at the current estimate.
        clocked: the drones whose receivers run on their own clocks.
        clock_of: ``clock_of(drone, t_s)``, the current knowledge of a clocked drone's
            clock (:func:`~rfgraph.estimation.clock_prior.clock_states_from_records`
            before any solve; the graph's estimate after one). Asked once per drone, at the
            start of the window.
        placed: emitters already placed, held at their positions (they inform the clocks).
        priors: per emitter, its EmitterPriors.
        syncs: ClockOffset measurements of the window.
        params: thresholds and the search grid (as ``place_emitter``'s).
        force: as ``place_emitter``'s (the end of the log): take the best of ambiguous
            hypotheses and accept fewer measurements than the minimum.

    Returns:
        ClockedPlacements. Without a clocked receiver among the measurements every emitter
        is placed by ``place_emitter`` alone, exactly as in a log without clocks.
    """
    p = params or InitParams()
    placed = dict(placed or {})
    priors = dict(priors or {})
    out: dict[str, Placement] = {}
    if not clocked:  # a log without clocks: the shared-clock placement, unchanged
        return ClockedPlacements(
            {
                e: place_emitter(ms, pose_of, priors.get(e, []), p, force=force)
                for e, ms in held.items()
            }
        )
    todo: list[str] = []
    for e, ms in held.items():
        n_tdoa = sum(m.kind == MeasurementKind.TDOA for m in ms)
        n_range = sum(m.kind == MeasurementKind.RANGE for m in ms)
        if n_tdoa < p.min_tdoa and n_range < p.min_ranges and not (force and n_tdoa + n_range):
            out[e] = Placement(
                None, np.inf, f"too few measurements ({n_tdoa} TDOA, {n_range} ranges)"
            )
        else:
            todo.append(e)
    fit = ClockedFit.build(held, todo, placed, pose_of, clocked, clock_of, syncs, priors)
    if fit is None:  # no clocked receiver in any row: the shared-clock placement
        for e in todo:
            out[e] = place_emitter(held[e], pose_of, priors.get(e, []), p, force=force)
        return ClockedPlacements(out)
    coarse = fit.restricted(todo, COARSE_ROWS)
    est = {e: _alone(fit, coarse, e, p) for e in todo}
    active = [e for e in todo if est[e] is not None]
    for e in todo:
        if est[e] is None:
            out[e] = Placement(None, np.inf, "no finite fit (a measurement sigma too small?)")
    if not active:
        return ClockedPlacements(out, {}, fit.reference)
    sub, pos, rivals = _search(fit.restricted(active), est, p)
    while True:  # judge; refit without what fails, so that it spoils no other emitter
        verdicts = sub.judge(pos, rivals, p, force=force)
        failed = [e for e in active if verdicts[e].position_m is None]
        out.update({e: verdicts[e] for e in failed})
        active = [e for e in active if e not in failed]
        if not failed or not active:
            break
        sub = sub.restricted(active)
        pos = sub.joint({e: pos[e] for e in active}, JOINT_ITERATIONS)
    out.update({e: verdicts[e] for e in active})
    if not active:
        return ClockedPlacements(out, {}, fit.reference)
    clocks = sub.clocks({e: pos[e] for e in active})
    return ClockedPlacements(out, clocks, sub.reference)


def _search(
    sub: ClockedFit, est: Mapping[str, np.ndarray | None], p: InitParams
) -> tuple[ClockedFit, dict[str, np.ndarray], dict[str, list[float]]]:
    """Steps 2-3: the joint fit from the lone estimates (robust weights), each emitter
    re-placed with the others held, jointly again; then the hypothesis of every emitter
    mirrored in the receivers' plane at once (a collective mirror no single re-placement
    leaves). Returns the weighted fit with the positions and each emitter's rivals."""
    pos = sub.joint({e: est[e] for e in sub.names}, JOINT_ITERATIONS)  # type: ignore[misc]
    rivals: dict[str, list[float]] = {}
    coarse = sub.restricted(sub.names, COARSE_ROWS)
    # Least squares first: robust weights taken from a wrong collective minimum make it
    # look right (measured: seed 7 of the benchmark, all four emitters 10-99 m off).
    others: dict[str, list[np.ndarray]] = {}
    for _ in range(ROUNDS):
        for e in sub.names:
            pos[e], rivals[e], others[e] = sub.grid(e, pos, p, extra=[pos[e]], coarse=coarse)
        pos = sub.joint(pos, JOINT_ITERATIONS)
    pos = _swaps(sub, pos, others)
    flipped = {e: sub.mirrored(e, pos[e]) for e in sub.names}
    if all(v is not None for v in flipped.values()) and len(flipped) > 1:
        alt = sub.joint(flipped, JOINT_ITERATIONS)  # type: ignore[arg-type]
        if sub.cost(alt) < sub.cost(pos):
            pos = alt
    ls_pos = dict(pos)
    sub, pos = _irls(sub, pos)
    # Then once more each emitter with the others held, on the weighted fit (its own rows
    # at weight 1): what outliers pulled in the least-squares rounds.
    for e in sub.names:
        mine = sub.unweighted(e)
        coarse = mine.restricted(mine.names, COARSE_ROWS)
        pos[e], rivals[e], others[e] = mine.grid(
            e, pos, p, extra=[pos[e], ls_pos[e]], coarse=coarse
        )
    sub, pos = _irls(sub, pos)
    sub, pos = _irls(sub, _swaps(sub, pos, others))  # outliers can hide a swap from LS
    flipped = {e: sub.mirrored(e, pos[e]) for e in sub.names}
    if all(v is not None for v in flipped.values()) and len(flipped) > 1:
        # The collective mirror again, judged by the robust cost: outliers can hide it from
        # the least-squares check above (measured: 5 % late arrivals, seeds 0 and 2).
        alt_sub, alt = _irls(sub, sub.joint(flipped, JOINT_ITERATIONS))  # type: ignore[arg-type]
        if alt_sub.robust_cost(alt) < sub.robust_cost(pos):
            sub, pos = alt_sub, alt
    return sub, pos, rivals


def _swaps(
    sub: ClockedFit, pos: dict[str, np.ndarray], others: Mapping[str, list[np.ndarray]]
) -> dict[str, np.ndarray]:
    """Each emitter moved to each of its SWAP_RIVALS best rival minima with every emitter
    then free (a joint fit): kept if the cost drops. A collective wrong minimum (several
    emitters off together, the clocks absorbing it) survives re-placing one emitter with the
    others held, not this (measured: seed 7 of the benchmark at 120 s)."""
    best = sub.cost(pos)
    for e in sub.names:
        for x in others.get(e, [])[:SWAP_RIVALS]:
            cand = dict(pos)
            cand[e] = x
            cand = sub.joint(cand, JOINT_ITERATIONS)
            c = sub.cost(cand)
            if c < best - 1.0:
                pos, best = cand, c
    return pos


def _irls(sub: ClockedFit, pos: dict[str, np.ndarray]) -> tuple[ClockedFit, dict[str, np.ndarray]]:
    """IRLS_ROUNDS of (Cauchy weights at pos, joint fit with them)."""
    for _ in range(IRLS_ROUNDS):
        sub = sub.reweighted(pos)
        pos = sub.joint(pos, JOINT_ITERATIONS)
    return sub, pos


def _alone(fit: ClockedFit, coarse: ClockedFit, e: str, p: InitParams) -> np.ndarray | None:
    """Step 1: emitter ``e`` with only the placed emitters and the syncs beside it."""
    mine = fit.restricted([e])
    pos, _, _ = mine.grid(e, {}, p, coarse=coarse.restricted([e]))
    if not np.all(np.isfinite(pos)):
        return None
    return _irls(mine, {e: pos})[1][e]
