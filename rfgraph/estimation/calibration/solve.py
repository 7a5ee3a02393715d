"""The calibrated batch solve: the smoother wrapped from outside, and the noise TOML.

1. Smooth with the stated sigmas (times any configured ``[calibrate] scales``).
2. Estimate a variance scale per group on the final graph's rows (:mod:`.vce`).
3. Keep the stated model unless the scales raise the evidence by more than one nat per
   estimated scale (an AIC-like price: under a right model, fitted scales gain about half a
   nat each by chance) and predict the rows held out one at a time better too (the
   leave-one-out log density, exact for the linearised model from the hat diagonal: a
   test of prediction, where the evidence also rewards fit).
4. Re-solve with the scaled sigmas; repeat 2-4 up to ``rounds`` while the scales still move.
5. Guard: at the final solve, the calibrated model must still explain the data better than
   the stated one (evidence at the new values, same price; when the re-solve kept the same
   measurements and emitters, the comparison at the stated solve stands and the rows are
   not linearised again); a re-solve that fails or does not converge keeps the previous
   model. Either way the result says what happened and why.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from rfgraph.config import CalibrateParams, SmootherParams
from rfgraph.estimation.batch import WarmStart, smooth
from rfgraph.estimation.calibration.groups import family_of, scale_records
from rfgraph.estimation.calibration.rows import Rows, whitened_rows
from rfgraph.estimation.calibration.vce import VceOutcome, VceSettings, estimate, evidence_gain
from rfgraph.model import Record, Truth
from rfgraph.results import Result

Progress = Callable[[str, float], None]
_ACCEPTED_STATUS = ("converged", "max_iterations")
RESOLVE_SIGMA_CHANGE = 0.05
"""After the first round, the batch is solved again only if some sigma scale moved by more
than this (relative) and by more than twice its own uncertainty: a smaller change moves the
estimates by far less than their sigmas, and each re-solve costs a whole smooth."""


def _records(log: Any) -> list[Record]:
    recs = list(log.records()) if hasattr(log, "records") else sorted(log, key=lambda r: r.stamp)
    return [r for r in recs if not isinstance(r, Truth)]


def _settings(p: SmootherParams) -> VceSettings:
    c = p.calibrate
    return VceSettings(
        prior_dof=c.prior_dof,
        min_redundancy=c.min_redundancy,
        gate_sigmas=p.robust.gate_sigmas,
        iterations=c.iterations,
        tolerance=c.tolerance,
        max_variables=c.max_variables,
    )


def _restricted(rows: Rows, families: Iterable[str]) -> Rows:
    """The rows with groups of other families kept at their sigma (group -1)."""
    keep = set(families)
    index = [i for i, g in enumerate(rows.groups) if family_of(g) in keep]
    remap = np.full(len(rows.groups) + 1, -1)
    remap[index] = np.arange(len(index))
    group = remap[np.where(rows.group >= 0, rows.group, len(rows.groups))]
    parts = None
    if rows.parts_group is not None:
        parts = remap[np.where(rows.parts_group >= 0, rows.parts_group, len(rows.groups))]
    return dataclasses.replace(
        rows, group=group, groups=tuple(rows.groups[i] for i in index), parts_group=parts
    )


def calibrated_smooth(
    log: Any, params: SmootherParams | None = None, *, progress: Progress | None = None
) -> tuple[Result, dict[str, Any]]:
    """Smooth ``log`` with a noise model calibrated on it (see the module docstring).

    Args:
        log: a :class:`rfgraph.io.FlightLog` or an iterable of records (Truth is ignored).
        params: configuration; ``params.calibrate`` drives the calibration.
        progress: optional ``progress(stage, fraction)``.

    Returns:
        The result (covariances from the calibrated model when it was applied) and the
        ``calibration`` section of report.json: ``status`` ("applied", "stated" or
        "skipped"), ``reason``, ``scales`` {group: sigma factor}, ``groups`` {group: scale,
        its sigma, rows, redundancy, stated chi-square over redundancy, frozen},
        ``evidence_gain_nats``, ``rounds`` and ``timing_s``.
    """
    t0 = time.perf_counter()
    result, report = _calibrate(log, params or SmootherParams(), progress, t0)
    total = time.perf_counter() - t0
    return result.with_timing(last_solve_s=result.timing_s.get("wall_s", 0.0), wall_s=total), report


def _calibrate(
    log: Any, p: SmootherParams, progress: Progress | None, t0: float
) -> tuple[Result, dict[str, Any]]:
    cp = p.calibrate
    records = _records(log)
    box: dict[str, Any] = {}

    def solve(scales: Mapping[str, float], start: Any = None) -> Result:
        box.pop("state", None)
        recs = scale_records(records, scales, p.odometry) if scales else records
        warm = None if start is None else WarmStart(start.values, start.orderings)
        return smooth(recs, p, final_graph=lambda st: box.__setitem__("state", st), warm=warm)

    given = dict(cp.scales)
    result = stated_result = solve(given)
    stated_state = box.get("state")
    t_stated = time.perf_counter() - t0
    report: dict[str, Any] = {"status": "stated", "reason": "", "rounds": []}
    scales = dict(given)
    per_group: dict[str, dict[str, Any]] = {}
    if stated_state is None:
        return result, _finish(report, "skipped", "nothing was solved", given, {}, t0, t_stated)
    state = stated_state
    settings = _settings(p)
    rows_at: tuple[Any, Rows | None] = (None, None)
    stated_rows: Rows | None = None
    for round_no in range(1, cp.rounds + 1):
        if progress:
            progress("calibrating", round_no / (cp.rounds + 1))
        rows = _restricted(whitened_rows(state), cp.groups)
        rows_at = (state, rows)  # the final check reuses them when no re-solve follows
        if round_no == 1:
            stated_rows = rows
        centre = np.array([1.0 / scales.get(g, _given(given, g)) ** 2 for g in rows.groups])
        if round_no == 1:
            centre = np.array([1.0 / _given(given, g) ** 2 for g in rows.groups])
        out = estimate(rows, settings, prior_centre=centre)
        report["rounds"].append(_round(out))
        ratios = out.stated_chi2_over_redundancy
        if round_no == 1 and len(ratios) == len(rows.groups):
            report["_stated"] = {g: float(r) for g, r in zip(rows.groups, ratios, strict=True)}
        if out.status not in _ACCEPTED_STATUS:
            reason = out.reason or f"the variance components {out.status}"
            if round_no == 1:
                return result, _finish(report, "skipped" if out.status == "skipped" else "stated",
                                       reason, given, per_group, t0, t_stated)  # fmt: skip
            report["reason"] = f"round {round_no}: {reason}; the previous round's scales kept"
            break
        free = int(np.sum(~out.frozen))
        if round_no == 1 and not out.evidence_gain > free:
            return result, _finish(
                report,
                "stated",
                f"the scales raise the evidence by {out.evidence_gain:.1f} nats, not more "
                f"than {free} (one per estimated scale): the stated sigmas explain the data",
                given,
                _groups(rows, out, given, cp),
                t0,
                t_stated,
            )
        if round_no == 1 and not out.loo_gain > 0.0:
            return result, _finish(
                report,
                "stated",
                f"the scales raise the evidence by {out.evidence_gain:.1f} nats but predict "
                f"the held-out rows no better ({out.loo_gain:+.1f} nats, leave-one-out): "
                "the stated sigmas kept",
                given,
                _groups(rows, out, given, cp),
                t0,
                t_stated,
            )
        factors = {g: math.sqrt(v) for g, v in zip(rows.groups, out.variance, strict=True)}
        # a change within twice a scale's own uncertainty is noise, not a reason to re-solve
        dof = cp.prior_dof + np.maximum(out.redundancy, 0.0)
        noise = 2.0 * np.sqrt(1.0 / (2.0 * np.maximum(dof, 1e-9)))
        moved = max(
            (abs(math.log(k)) / max(RESOLVE_SIGMA_CHANGE, float(z))
             for k, z in zip(factors.values(), noise, strict=True)),
            default=0.0,
        )  # fmt: skip
        new_scales = {g: scales.get(g, _given(given, g)) * k for g, k in factors.items()}
        per_group = _groups(rows, out, scales, cp, new_scales)
        if round_no > 1 and moved < 1.0:
            report["reason"] = (
                f"converged: round {round_no} moved no scale by more than 5 % or twice its "
                "uncertainty"
            )
            per_group = _groups(rows, out, scales, cp, scales)
            break
        new_result = solve(new_scales, state)  # warm: from the last solve's values
        if box.get("state") is None or new_result.solver.status not in ("converged",):
            report["reason"] = (
                f"round {round_no}: the re-solve with the scaled sigmas ended "
                f"{new_result.solver.status}; the previous model kept"
            )
            break
        result, state, scales = new_result, box["state"], new_scales
    if scales == given:
        return result, _finish(report, "stated", report["reason"] or "no scale applied",
                               given, per_group, t0, t_stated)  # fmt: skip
    final_rows = rows_at[1] if rows_at[0] is state else None
    if final_rows is None and stated_rows is not None and _same_outcome(stated_state, state):
        # the same measurements kept and the same emitters: the two models' evidence at the
        # stated solve (round 1) is the comparison (a re-linearisation costs ~0.4 solve)
        back = evidence_gain(
            stated_rows, given, scales, settings.gate_sigmas, settings.max_offset_messages
        )
        gain = None if back is None else -back
        report["final_check"] = "at the stated solve (the re-solve kept the same measurements)"
    else:
        if final_rows is None:
            final_rows = _restricted(whitened_rows(state), cp.groups)
        gain = evidence_gain(
            final_rows, scales, given, settings.gate_sigmas, settings.max_offset_messages
        )
        report["final_check"] = "at the calibrated solve"
    report["evidence_gain_nats"] = gain
    free = sum(not g.get("frozen", False) for g in per_group.values())
    if gain is None or not gain > free:
        stated = stated_result  # the stated solve, as it was
        why = "could not be computed" if gain is None else f"is {gain:.1f} nats, not > {free}"
        return stated, _finish(
            report,
            "stated",
            f"at the calibrated solve the evidence gain over the stated model {why}: "
            "the stated sigmas kept",
            given,
            per_group,
            t0,
            t_stated,
        )
    return result, _finish(report, "applied", report["reason"], scales, per_group, t0, t_stated)


def _same_outcome(a: Any, b: Any) -> bool:
    """Two batch states (the same records) kept the same measurements (the gate's
    rejections, by what they measured: the factors' order differs after a warm start) and
    dropped the same emitters and drones."""

    def rejected(st: Any) -> set[tuple[Any, ...]]:
        return {
            (m.kind, m.stamp, tuple(sorted(m.ids.items())))
            for i, (_, m) in enumerate(st.factors)
            if i in st.rejected
        }

    return (
        set(a.dropped_emitters) == set(b.dropped_emitters)
        and set(a.dropped_drones) == set(b.dropped_drones)
        and len(a.factors) == len(b.factors)
        and rejected(a) == rejected(b)
    )


def _given(given: Mapping[str, float], group: str) -> float:
    return given.get(group, given.get(group.split("/", 1)[0], 1.0))


def _round(out: VceOutcome) -> dict[str, Any]:
    return {
        "status": out.status,
        "reason": out.reason,
        "iterations": out.iterations,
        "evidence_gain_nats": out.evidence_gain,
        "loo_gain_nats": out.loo_gain,
    }


def _groups(
    rows: Rows,
    out: VceOutcome,
    before: Mapping[str, float],
    cp: CalibrateParams,
    after: Mapping[str, float] | None = None,
) -> dict[str, dict[str, Any]]:
    groups: dict[str, dict[str, Any]] = {}
    for i, g in enumerate(rows.groups):
        k = math.sqrt(float(out.variance[i]))
        total = (after or {}).get(g, _given(before, g) * k)
        dof = cp.prior_dof + max(float(out.redundancy[i]), 0.0)
        ratio = float(out.stated_chi2_over_redundancy[i])
        groups[g] = {
            "scale": total,
            "scale_sigma": total * math.sqrt(1.0 / (2.0 * dof)) if dof > 0 else None,
            "rows": int(out.rows[i]),
            "redundancy": float(out.redundancy[i]),
            "chi2_over_redundancy": ratio if math.isfinite(ratio) else None,
            # ^ at the model the round started from; ~1 once the scales fit
            "frozen": bool(out.frozen[i]),
        }
    return groups


def _finish(
    report: dict[str, Any],
    status: str,
    reason: str,
    scales: Mapping[str, float],
    groups: dict[str, dict[str, Any]],
    t0: float,
    t_stated: float,
) -> dict[str, Any]:
    stated = report.pop("_stated", {})
    for g, entry in groups.items():
        r = stated.get(g, math.nan)
        entry["stated_chi2_over_redundancy"] = r if math.isfinite(r) else None
    report["status"] = status
    report["reason"] = reason
    report["scales"] = dict(sorted(scales.items()))
    report["groups"] = dict(sorted(groups.items()))
    report["timing_s"] = {"stated_solve_s": t_stated, "total_s": time.perf_counter() - t0}
    return report


def noise_toml(scales: Mapping[str, float]) -> str:
    """A ``--config`` TOML file that applies ``scales`` (group -> sigma factor) to the stated
    sigmas of every solve, batch or online (``[calibrate] scales``)."""
    lines = [
        "# Sigma scales estimated by rfgraph solve --calibrate (sigma used = scale x stated).",
        "# Read with: rfgraph solve LOG -o OUT --config THIS_FILE (batch or --online).",
        "[calibrate.scales]",
    ]
    for group, k in sorted(scales.items()):
        escaped = group.replace("\\", "\\\\").replace('"', '\\"')
        lines.append(f'"{escaped}" = {float(k)!r}')
    return "\n".join(lines) + "\n"
