"""Write the outputs of a solve: CSV/TUM trajectories, emitters, report.json, MCAP, plots.

:func:`write_outputs` writes everything into one directory; :func:`summary_table` is the
short text table the ``rfgraph demo`` command prints. Files (all in the base frame, metres,
seconds):

- ``trajectories.csv``: ``drone,stamp,x,y,z,qx,qy,qz,qw``, one row per pose (one per
  Odometry message) of every drone with status ok;
- ``trajectory_<drone>.tum``: the same per drone in TUM format (``stamp x y z qx qy qz qw``,
  space separated), for evo users; an id that is not a plain file name (``uav1/base_link``,
  300 characters, a NUL) is written as its letters, digits, ``.``, ``-``, ``_`` with the rest
  replaced by ``_``, cut to 64 and followed by ``-`` and 8 hex digits of its hash
  (:func:`file_stem`); two ids of one solve whose names still meet (``a/b`` and
  ``a_b-3ec69c85``, or ``D0`` and ``d0`` on a case-blind disk) never share a file: the later
  one in :func:`file_stems` order gets ``+2`` (``trajectory_a_b-3ec69c85+2.tum``);
- ``emitters.csv``: ``emitter,x,y,z,sigma_x,sigma_y,sigma_z,status``, one row per emitter
  (position and sigma fields empty when unobservable);
- ``clocks.csv``, only when receivers run on their own clocks (log format v1.1): one row per
  keyframe of each clock (:mod:`rfgraph.outputs.clocks`);
- ``report.json``: statuses, errors, timing, solver, warnings, rejected measurements (see
  :func:`build_report`), and from :func:`rfgraph.pipeline.solve_log` the ``provenance`` of
  the solve (log path, size and SHA-256, mode, kernel, every parameter, versions, start
  time); strict JSON (NaN and infinities are written as null);
- ``estimate.mcap``: the estimate for Foxglove (:mod:`rfgraph.outputs.foxglove`);
- ``top_view.png`` and, with truth, ``errors_over_time.png`` (:mod:`rfgraph.outputs.plots`).

Rejected measurements are counted per link in ``rejected_by_link``; a link key is the
measurement kind, then the ids, with the two drones of a TDOA or a peer range in sorted
order (a link has no direction): ``tdoa:<emitter>:<drone>-<drone>`` (``fdoa:`` likewise),
``range:<drone>-<emitter>``, ``peer_range:<drone>-<drone>``.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
import re
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rfgraph.evaluation.metrics import evaluate
from rfgraph.model import Truth
from rfgraph.outputs.clocks import clock_entry, clock_lines, write_clocks_csv
from rfgraph.outputs.files import (  # noqa: F401  (clear_outputs, OUTPUT_FILES: re-exported)
    OUTPUT_FILES,
    PARTIAL_PREFIX,
    StagedOutput,
    clear_outputs,
    write_atomically,
)
from rfgraph.results import DroneTrajectory, EmitterEstimate, RejectedMeasurement, Result

if TYPE_CHECKING:  # pragma: no cover
    from rfgraph.outputs.worker import Rendered

TRAJECTORY_HEADER = ("drone", "stamp", "x", "y", "z", "qx", "qy", "qz", "qw")
EMITTER_HEADER = ("emitter", "x", "y", "z", "sigma_x", "sigma_y", "sigma_z", "status")
_TOTAL_KEYS = ("wall_s", "total_s", "total")


def to_json_value(value: Any) -> Any:
    """Turn NumPy arrays/scalars, tuples and non-finite floats into strict-JSON values."""
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return to_json_value(value.tolist())
    if isinstance(value, list | tuple):
        return [to_json_value(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def link_key(rejected: RejectedMeasurement) -> str:
    """The per-link counting key of a rejected measurement (see the module docstring)."""
    ids = rejected.ids
    if rejected.kind in ("tdoa", "fdoa"):
        a, b = sorted((ids.get("receiver_a", "?"), ids.get("receiver_b", "?")))
        return f"{rejected.kind}:{ids.get('emitter', '?')}:{a}-{b}"
    if rejected.kind == "peer_range":
        a, b = sorted((ids.get("drone", "?"), ids.get("peer", "?")))
        return f"peer_range:{a}-{b}"
    return f"{rejected.kind}:{ids.get('drone', '?')}-{ids.get('emitter', ids.get('peer', '?'))}"


def _fmt(value: float) -> str:
    return repr(float(value))


def write_trajectories_csv(result: Result, path: Path) -> Path:
    """Write ``trajectories.csv`` (drones with status ok only)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAJECTORY_HEADER)
        for drone, traj in sorted(result.drones.items()):
            if traj.status != "ok":
                continue
            for stamp, p, q in zip(
                traj.stamps_s, traj.base_p_body_m, traj.base_q_body_xyzw, strict=True
            ):
                w.writerow([drone, _fmt(stamp), *map(_fmt, p), *map(_fmt, q)])
    return path


def write_tum(
    stamps_s: np.ndarray, positions_m: np.ndarray, q_xyzw: np.ndarray, path: Path
) -> Path:
    """Write one trajectory in TUM format: ``stamp x y z qx qy qz qw`` per line."""
    with path.open("w") as f:
        for stamp, p, q in zip(stamps_s, positions_m, q_xyzw, strict=True):
            f.write(" ".join(map(_fmt, (stamp, *p, *q))) + "\n")
    return path


def write_emitters_csv(result: Result, path: Path) -> Path:
    """Write ``emitters.csv``: one row per emitter, empty fields when unobservable."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EMITTER_HEADER)
        for name, est in sorted(result.emitters.items()):
            p = est.base_p_emitter_m if est.status == "ok" else None
            s = est.sigma_m if est.status == "ok" else None
            pos = [""] * 3 if p is None else [_fmt(v) for v in p]
            sig = [""] * 3 if s is None else [_fmt(v) for v in s]
            w.writerow([name, *pos, *sig, est.status])
    return path


def _sigma3d(est: EmitterEstimate) -> float | None:
    """sqrt(trace P): the expected RMS of the 3-D error, comparable to the error column."""
    s = est.sigma_m
    return None if s is None else float(np.sqrt(np.sum(np.square(s))))


def solve_time_s(result: Result) -> float | None:
    """The total solve time: ``timing_s`` ``wall_s``/``total_s`` if present, else the sum."""
    for key in _TOTAL_KEYS:
        if key in result.timing_s:
            return float(result.timing_s[key])
    return float(sum(result.timing_s.values())) if result.timing_s else None


def _drones_section(result: Result, evaluation: Mapping[str, Any] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for drone, traj in sorted(result.drones.items()):
        entry: dict[str, Any] = {"status": traj.status, "poses": len(traj.stamps_s)}
        if evaluation is not None and drone in evaluation["ate_m"]:
            entry["ate_m"] = evaluation["ate_m"][drone]
            entry["ate_aligned_m"] = evaluation["ate_aligned_m"][drone]
        if traj.status == "ok" and len(traj.base_p_body_m):
            entry["home"] = _home(traj)
        out[drone] = entry
    clock_ev = (evaluation or {}).get("clocks")
    for drone, track in sorted(result.clocks.items()):  # none in a v1 result
        out.setdefault(drone, {})["clock"] = clock_entry(track, clock_ev)
    return out


def _home_cell(traj: DroneTrajectory) -> str:
    if traj.status != "ok" or not len(traj.base_p_body_m):
        return "-"
    h = _home(traj)
    sigma = h["sigma_distance_m"]
    return f"{h['distance_m']:.1f}" + (f"±{sigma:.2g}" if math.isfinite(sigma) else "")


def _home(traj: DroneTrajectory) -> dict[str, Any]:
    """The way home from the drone's last pose (:mod:`rfgraph.estimation.home`)."""
    from rfgraph.estimation.home import home_at

    h = home_at(traj.base_p_body_m[-1], traj.base_q_body_xyzw[-1], traj.final_covariance)
    return h.to_dict()


def _emitters_section(
    result: Result, evaluation: Mapping[str, Any] | None, crlb_m: Mapping[str, float] | None
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, est in sorted(result.emitters.items()):
        entry: dict[str, Any] = {
            "status": est.status,
            "position": est.base_p_emitter_m,
            "covariance": est.covariance_m2,
            "sigma": est.sigma_m,
            "reason": est.reason,
        }
        if evaluation is not None:
            entry["error_m"] = evaluation["emitter_error_m"].get(name)
            entry["nees"] = evaluation["emitter_nees"].get(name)
        if crlb_m is not None:
            entry["crlb_m"] = crlb_m.get(name)
        out[name] = entry
    return out


def _rejected_section(result: Result) -> tuple[list[dict[str, Any]], dict[str, int]]:
    rows = [
        {"kind": r.kind, "stamp": r.stamp, **r.ids, "residual_sigmas": r.residual_sigmas}
        for r in result.rejected
    ]
    counts = Counter(link_key(r) for r in result.rejected)
    return rows, dict(sorted(counts.items()))


def _merge(report: dict[str, Any], extra: Mapping[str, Any]) -> None:
    """Merge ``extra`` at top level; a dict merged into a dict is merged one level deep."""
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(report.get(key), dict):
            report[key] = {**report[key], **value}
        else:
            report[key] = value


def build_report(
    result: Result,
    *,
    evaluation: Mapping[str, Any] | None = None,
    log_summary: Mapping[str, Any] | None = None,
    crlb_m: Mapping[str, float] | None = None,
    extra: Mapping[str, Any] | None = None,
    warnings: Iterable[str] = (),
) -> dict[str, Any]:
    """The content of ``report.json`` as a strict-JSON-ready dict.

    Keys: ``drones`` {id: {status, poses, ate_m, ate_aligned_m (with truth), home (the way
    home from the last pose, :meth:`rfgraph.estimation.home.HomeVector.to_dict`), clock (a
    receiver on its own clock only: :func:`rfgraph.outputs.clocks.clock_entry`)}}, ``emitters``
    {id: {status, position (m), covariance (m^2), sigma (m, per axis), reason, error_m and
    nees (with truth), crlb_m (when given)}}, ``timing`` (``result.timing_s`` plus
    ``wall_s``: the estimator's own ``wall_s``/``total_s`` if present, else the sum of its
    stages), ``solver``, ``warnings`` (the result's, then ``warnings``), ``rejected``,
    ``rejected_by_link``, ``log`` (``log_summary``), ``evaluation`` (with truth) and every
    key of ``extra`` (merged at top level, dicts one level deep).
    """
    if not isinstance(result, Result):
        raise TypeError(f"build_report() needs a Result, got {type(result).__name__}")
    rejected, by_link = _rejected_section(result)
    timing = dict(result.timing_s)
    wall = solve_time_s(result)
    timing.setdefault("wall_s", wall if wall is not None else 0.0)
    report: dict[str, Any] = {
        "drones": _drones_section(result, evaluation),
        "emitters": _emitters_section(result, evaluation, crlb_m),
        "timing": timing,
        "solver": {
            "status": result.solver.status,
            "iterations": result.solver.iterations,
            "initial_error": result.solver.initial_error,
            "final_error": result.solver.final_error,
            "message": result.solver.message,
        },
        "warnings": [*result.warnings, *warnings],
        "rejected": rejected,
        "rejected_by_link": by_link,
        "log": dict(log_summary) if log_summary is not None else None,
    }
    if evaluation is not None:
        report["evaluation"] = evaluation
    if extra:
        _merge(report, extra)
    return to_json_value(report)


_PLAIN_STEM = re.compile(r"[\w.-]{1,64}")
_UNSAFE = re.compile(r"[^\w.-]")


def file_stem(name: str) -> str:
    """``name`` (a drone id) as a file name stem: itself when it is 1 to 64 letters, digits,
    ``.``, ``-`` or ``_``; otherwise those characters (the rest as ``_``), cut to 64, then
    ``-`` and the first 8 hex digits of its SHA-1, so that none can reach outside the output
    directory. Two ids can still meet (``a/b`` and ``a_b-3ec69c85``): :func:`file_stems`
    keeps the stems of one solve apart."""
    if _PLAIN_STEM.fullmatch(name):
        return name
    digest = hashlib.sha1(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{_UNSAFE.sub('_', name)[:64]}-{digest}"


def file_stems(names: Iterable[str]) -> dict[str, str]:
    """{id: stem}, distinct per solve: :func:`file_stem` of each id, the ids that are plain
    file names first (they keep their own name), each group in sorted order; an id whose
    stem is taken already (case aside, for file systems that ignore case) gets ``+2``,
    ``+3``, ... appended. No :func:`file_stem` contains ``+``, so a suffixed stem can meet
    neither another id's stem nor another suffixed one."""
    stems: dict[str, str] = {}
    taken: set[str] = set()
    for name in sorted(set(names), key=lambda n: (file_stem(n) != n, n)):
        base = stem = file_stem(name)
        k = 1
        while stem.casefold() in taken:
            k += 1
            stem = f"{base}+{k}"
        taken.add(stem.casefold())
        stems[name] = stem
    return stems


def _tum_columns(traj: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return traj.stamps_s, traj.base_p_body_m, traj.base_q_body_xyzw


def _omitted_warnings(result: Result) -> list[str]:
    return [
        f"drone {d} is unobservable: omitted from trajectories.csv, TUM files and plots"
        for d, t in sorted(result.drones.items())
        if t.status != "ok"
    ]


def write_outputs(
    result: Result,
    outdir: str | Path,
    *,
    truths: Iterable[Truth] | None = None,
    log_summary: Mapping[str, Any] | None = None,
    crlb_m: Mapping[str, float] | None = None,
    extra: Mapping[str, Any] | None = None,
    log_warnings: Iterable[str] | None = None,
    solve_warnings: Iterable[str] | None = None,
    evaluation: Mapping[str, Any] | None = None,
    rendered: Rendered | Callable[[], Rendered] | None = None,
) -> dict[str, Path]:
    """Write every output of a solve into ``outdir`` (created if needed).

    With ``rendered`` None this writes everything itself, into a staging directory that is
    moved into ``outdir`` once complete (:class:`~rfgraph.outputs.files.StagedOutput`): the
    directory then holds this solve and nothing of an earlier one, or, if interrupted, the
    earlier solve untouched. With ``rendered`` given, ``outdir`` is the caller's own staging
    directory, where the rendered files already are, and the caller commits it.

    Args:
        result: the estimate.
        outdir: output directory.
        truths: ground truth (evaluation, truth layers of the MCAP and plots), optional.
        log_summary: the reader's summary of the log, stored under ``log``.
        crlb_m: {emitter: RMS CRLB position sigma, m}, stored per emitter.
        extra: more top-level keys of report.json (e.g. ``online``, ``provenance``).
        log_warnings: warnings of the log reader, after the result's and ``solve_warnings``.
        solve_warnings: the caller's own warnings about the solve, after the result's.
        evaluation: :func:`rfgraph.evaluation.metrics.evaluate` of ``result`` against
            ``truths``, if the caller has it already (computed here otherwise).
        rendered: what :func:`rfgraph.outputs.worker.render` returned when the caller has
            had ``estimate.mcap`` and the plots written already (by an
            :class:`~rfgraph.outputs.worker.OutputWorker`), or a function that waits for them
            and returns that (called once the CSV files are written: the worker's
            :meth:`~rfgraph.outputs.worker.OutputWorker.collect`); None writes them here. An
            output that could not be written is a warning in ``report.json`` and missing from
            the returned paths.

    Returns:
        {file name: path} of every file written (``trajectories.csv``,
        ``trajectory_<drone>.tum`` per drone with status ok, ``emitters.csv``,
        ``clocks.csv`` (receivers on their own clocks only), ``report.json``,
        ``estimate.mcap``, ``top_view.png``, and ``errors_over_time.png`` when truth is
        given).

    Raises:
        TypeError: ``result`` is not a :class:`~rfgraph.results.Result`.
        OutputError: ``outdir`` cannot be made or written to.
    """
    if not isinstance(result, Result):
        raise TypeError(f"write_outputs() needs a Result, got {type(result).__name__}")
    truth_list = list(truths) if truths is not None else None
    if truth_list is not None and not all(isinstance(t, Truth) for t in truth_list):
        raise TypeError("write_outputs(): truths must be Truth records")
    kwargs: dict[str, Any] = {
        "truths": truth_list,
        "log_summary": log_summary,
        "crlb_m": crlb_m,
        "extra": extra,
        "warnings": [*(solve_warnings or []), *(log_warnings or [])],
        "evaluation": evaluation,
    }
    if rendered is not None:
        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        return _write_into(result, out, rendered=rendered, **kwargs)
    from rfgraph.outputs.worker import render

    with StagedOutput(outdir) as stage:
        _write_into(result, stage.path, rendered=lambda: render(result, stage.path, truth_list),
                    **kwargs)  # fmt: skip
        return stage.commit()


def _write_into(
    result: Result,
    out: Path,
    *,
    truths: list[Truth] | None,
    log_summary: Mapping[str, Any] | None,
    crlb_m: Mapping[str, float] | None,
    extra: Mapping[str, Any] | None,
    warnings: list[str],
    evaluation: Mapping[str, Any] | None,
    rendered: Rendered | Callable[[], Rendered],
) -> dict[str, Path]:
    """Write the outputs into ``out``, ``report.json`` last (see :func:`write_outputs`)."""
    start = time.perf_counter()
    paths: dict[str, Path] = {}

    def add(path: Path) -> None:
        paths[path.name] = path

    add(write_atomically(out / "trajectories.csv", lambda p: write_trajectories_csv(result, p)))
    ok = {drone: traj for drone, traj in result.drones.items() if traj.status == "ok"}
    for drone, stem in sorted(file_stems(ok).items()):
        tum = out / f"trajectory_{stem}.tum"
        add(write_atomically(tum, functools.partial(write_tum, *_tum_columns(ok[drone]))))
    add(write_atomically(out / "emitters.csv", lambda p: write_emitters_csv(result, p)))
    if result.clocks:
        add(write_atomically(out / "clocks.csv", lambda p: write_clocks_csv(result, p)))
    if truths is not None and evaluation is None:
        evaluation = evaluate(result, truths)
    rendered_paths, render_warnings = rendered() if callable(rendered) else rendered
    paths.update(rendered_paths)
    report = build_report(
        result,
        evaluation=evaluation,
        log_summary=log_summary,
        crlb_m=crlb_m,
        extra=extra,
        warnings=[*warnings, *_omitted_warnings(result), *render_warnings],
    )
    report["timing"]["outputs_s"] = time.perf_counter() - start
    text = json.dumps(report, indent=2, allow_nan=False) + "\n"
    add(write_atomically(out / "report.json", lambda p: p.write_text(text)))
    return paths


def _cell(value: float | None, fmt: str = "{:.3f}") -> str:
    return "-" if value is None or not math.isfinite(value) else fmt.format(value)


def summary_table(
    result: Result,
    evaluation: Mapping[str, Any] | None = None,
    crlb_m: Mapping[str, float] | None = None,
) -> str:
    """A short text table of the solve: emitters, drones, solver and time.

    Per emitter: status, 3-D error (m, with truth), its own sigma3d = sqrt(trace P) (the
    expected RMS of the 3-D error, m) and the bound crlb3d = sqrt(trace CRLB) (m, when
    known): all three are on the same scale. Per drone: status, poses, ATE and aligned ATE
    (m, with truth). Then the solver status and the solve time (:func:`solve_time_s`).
    """
    if not isinstance(result, Result):
        raise TypeError(f"summary_table() needs a Result, got {type(result).__name__}")
    ev = evaluation or {}
    errors, ate, ate_aligned = (
        ev.get(k, {}) for k in ("emitter_error_m", "ate_m", "ate_aligned_m")
    )
    crlb = crlb_m or {}
    lines = [f"{'emitter':<12} {'status':<13} {'error_m':>9} {'sigma3d_m':>9} {'crlb3d_m':>9}"]
    for name, est in sorted(result.emitters.items()):
        lines.append(
            f"{name:<12} {est.status:<13} {_cell(errors.get(name)):>9} "
            f"{_cell(_sigma3d(est)):>9} {_cell(crlb.get(name)):>9}"
        )
    lines.append("")
    lines.append(
        f"{'drone':<12} {'status':<13} {'poses':>9} {'ate_m':>9} {'ate_al_m':>9} {'home_m':>14}"
    )
    for drone, traj in sorted(result.drones.items()):
        lines.append(
            f"{drone:<12} {traj.status:<13} {len(traj.stamps_s):>9} "
            f"{_cell(ate.get(drone)):>9} {_cell(ate_aligned.get(drone)):>9} "
            f"{_home_cell(traj):>14}"
        )
    lines.append(
        "(ate_m: RMS position error vs truth; ate_al_m: the same after a rigid alignment of "
        "each\n trajectory to its truth, the error of its shape alone; home_m: distance from "
        "the last\n pose to the base ± its sigma; sigma3d_m: sqrt(trace P), the expected 3-D "
        "error)"
    )
    if result.clocks:
        lines += ["", *clock_lines(result, evaluation)]
    lines.append("")
    s = result.solver
    if math.isnan(s.initial_error):  # incremental: no single error to report
        what = f"{s.message or s.status}, {s.iterations} updates"
    else:
        what = (
            f"{s.status} after {s.iterations} iterations "
            f"(error {s.initial_error:.4g} -> {s.final_error:.4g})"
        )
    lines.append(f"solver: {what}; solve time {_cell(solve_time_s(result), '{:.2f}')} s")
    if ev.get("mean_nees") is not None:
        lo, hi = ev["nees_bounds_95"]
        lines.append(f"mean emitter NEES {ev['mean_nees']:.2f} (95% bounds {lo:.2f}..{hi:.2f})")
    if result.rejected:
        lines.append(f"rejected measurements: {len(result.rejected)}")
    return "\n".join(lines)


def calibration_lines(calibration: Mapping[str, Any], limit: int = 12) -> list[str]:
    """The noise calibration for the terminal: its verdict, then the groups whose scale
    differs most from 1 (scale ± sigma, redundancy, the stated chi-square over redundancy);
    the full table is report.json's ``calibration``."""
    status = calibration.get("status", "?")
    verdict = {
        "applied": "calibrated sigmas applied",
        "stated": "stated sigmas kept",
        "skipped": "not calibrated",
    }.get(status, status)
    reason = calibration.get("reason")
    lines = [f"noise calibration: {verdict}" + (f" ({reason})" if reason else "")]
    gain = calibration.get("evidence_gain_nats")
    if gain is not None:
        lines.append(f"  evidence gain over the stated sigmas: {gain:.1f} nats")
    groups = calibration.get("groups") or {}
    if not groups:
        return lines
    lines.append(f"  {'group':<28} {'scale':>7} {'± sigma':>8} {'redund.':>8} {'stated χ²/r':>11}")

    def off(item: tuple[str, Mapping[str, Any]]) -> float:
        scale = item[1].get("scale") or 1.0
        return -abs(math.log(scale)) if scale > 0 else 0.0

    shown = sorted(groups.items(), key=off)[:limit]
    for name, g in shown:
        frozen = " frozen" if g.get("frozen") else ""
        lines.append(
            f"  {name:<28} {_cell(g.get('scale')):>7} {_cell(g.get('scale_sigma')):>8} "
            f"{_cell(g.get('redundancy'), '{:.1f}'):>8} "
            f"{_cell(g.get('stated_chi2_over_redundancy'), '{:.2f}'):>11}{frozen}"
        )
    if len(groups) > limit:
        lines.append(f"  ... {len(groups) - limit} more groups in report.json (calibration)")
    return lines
