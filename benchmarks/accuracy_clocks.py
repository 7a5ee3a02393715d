"""The receiver-clock family of the accuracy benchmark: ``accuracy.py --clock tcxo|ocxo``.

Monte Carlo over seeds of the default flight (3 drones, 4 emitters, 120 s, 3 ns) whose
receivers run on their own clocks (log format v1.1, :mod:`rfgraph.datasets.clocks`), from
automatic initialisation, by:

- ``rfgraph-batch`` and ``rfgraph-online``: the clocks estimated jointly;
- ``rfgraph-batch-shared`` and ``rfgraph-online-shared``: the same flights with their Clock
  and ClockOffset records stripped, solved as if every receiver kept the base clock (the
  baseline that fails: kilometres of clock difference become range differences);

and a ``crlb`` run per flight: :func:`rfgraph.evaluation.crlb.crlb` of the flight with its
clock records (the bound of the clock model, once the graph holds clock states) and without
them (the shared-clock bound), and the known-pose bounds of
:mod:`rfgraph.evaluation.clock_crlb` with and without clocks. A full bound equal to the
shared one means ``crlb.py`` ignored the clocks: it is then reported missing, not used.

Per method: emitter RMSE, efficiency against the clock model's bound (RMS of error / bound;
the goals: batch <= 1.25, online <= 1.5) and against the shared-clock bound (never smaller:
a met goal there is met), emitter NEES, the clock-offset NEES at each clock's last keyframe
pooled over the flights with its chi-square band (1 dof each), the clocks reported
unobservable, and the runs refused or failed. Each class also runs with a 1 ppm rate prior
(``<class>-1ppm``: an oscillator never synced in rate), whose goal is to converge or say
which clocks it cannot resolve.

Writes ``OUTDIR/clocks_<class>.json``, ``clocks_<class>_runs.json`` and
``clocks_<class>.md`` (the table, also printed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from common import fmt, goal_rows

CLOCK_METHODS = (
    "rfgraph-batch",
    "rfgraph-online",
    "rfgraph-batch-shared",
    "rfgraph-online-shared",
)
SHARED_SUFFIX = "-shared"
RATE_PRIOR_1PPM = 1e-6
"""The drift sigma (s/s) of the never-synced case."""
GOAL_EFFICIENCY = {"rfgraph-batch": 1.25, "rfgraph-online": 1.5}


def case_label(spec: dict[str, Any]) -> str:
    """``tcxo``, or ``tcxo-1ppm`` for the rate-prior case."""
    return spec["clock"] + ("" if spec.get("drift_sigma") is None else "-1ppm")


def scenario_label(spec: dict[str, Any]) -> str:
    return (
        f"{case_label(spec)} n{spec['drones']}-s{spec['tdoa_sigma_ns']:g}ns-{spec['duration_s']:g}s"
    )


def clock_plan(
    clock: str, quick: bool = False, seeds: int | None = None, duration_s: float = 120.0
) -> list[dict[str, Any]]:
    """Every (case, scenario, seed) x (methods + crlb): the class's own priors on the default
    flight (also at 1 and 10 ns and with 5 drones unless ``quick``), and the 1 ppm rate-prior
    case on the default flight. Seeds: :func:`accuracy.flight_seed`, distinct per scenario."""
    from accuracy import flight_seed

    n_seeds = seeds if seeds is not None else (2 if quick else 10)
    grid = [(3, 3.0)] if quick else [(3, 3.0), (3, 1.0), (3, 10.0), (5, 3.0)]
    cases = [(drones, sigma, None) for drones, sigma in grid] + [(3, 3.0, RATE_PRIOR_1PPM)]
    specs = []
    for drones, sigma, drift_sigma in cases:
        for replica in range(n_seeds):
            for method in (*CLOCK_METHODS, "crlb"):
                specs.append(
                    {
                        "preset": "default",
                        "drones": drones,
                        "tdoa_sigma_ns": sigma,
                        "outlier_fraction": 0.0,
                        "duration_s": float(duration_s),
                        "seed": flight_seed(drones, sigma, replica),
                        "replica": replica,
                        "method": method,
                        "clock": clock,
                        "drift_sigma": drift_sigma,
                        "example": False,
                    }
                )
    return sorted(specs, key=lambda s: -s["drones"])


def clock_flight(spec: dict[str, Any]):
    """The spec's simulated flight, with its receivers on their own clocks."""
    from rfgraph.datasets import preset, simulate
    from rfgraph.datasets.clocks import clock_class

    changes = {} if spec.get("drift_sigma") is None else {"drift_sigma": spec["drift_sigma"]}
    sc = preset(
        spec["preset"],
        drones=spec["drones"],
        tdoa_sigma_ns=spec["tdoa_sigma_ns"],
        duration=spec["duration_s"],
        seed=spec["seed"],
        clock=clock_class(spec["clock"], **changes),
    )
    return simulate(sc)


def strip_clocks(records: Sequence[Any]) -> list[Any]:
    """The records as a shared-clock log: without Clock and ClockOffset (and their Truth
    offsets cannot matter: no estimator reads Truth)."""
    from rfgraph.model import Clock, ClockOffset

    return [r for r in records if not isinstance(r, Clock | ClockOffset)]


def _sigma_m(bounds: dict[str, np.ndarray]) -> dict[str, float]:
    return {e: float(np.sqrt(np.trace(c))) for e, c in bounds.items()}


def crlb_run(spec: dict[str, Any]) -> dict[str, Any]:
    """The bounds of one flight (see the module docstring)."""
    from rfgraph.evaluation.clock_crlb import emitter_crlb_known_poses
    from rfgraph.evaluation.crlb import crlb

    flight = clock_flight(spec)
    records = list(flight.records)
    t0 = time.perf_counter()
    shared = _sigma_m(crlb(strip_clocks(records)))
    note = ""
    try:
        clocked: dict[str, float] | None = _sigma_m(crlb(records))
    except Exception as exc:  # noqa: BLE001 - crlb.py without clock states: reported, not fatal
        clocked, note = None, f"crlb with clocks: {type(exc).__name__}: {exc}".splitlines()[0]
    if clocked is not None and all(
        math.isclose(clocked[e], shared[e], rel_tol=1e-9) for e in shared if e in clocked
    ):
        clocked, note = None, "crlb.py gave the shared-clock bound: it does not model clocks yet"
    return {
        "spec": spec,
        "status": "ok",
        "message": note,
        "time_s": time.perf_counter() - t0,
        "crlb_m": clocked,
        "crlb_shared_m": shared,
        "known_pose_clock_m": _sigma_m(emitter_crlb_known_poses(records)),
        "known_pose_shared_m": _sigma_m(emitter_crlb_known_poses(records, clocks=False)),
    }


def run_clock(spec: dict[str, Any]) -> dict[str, Any]:
    """One run of the clock family: a bound, or an estimate measured against truth.

    Returns:
        a crlb run's :func:`crlb_run`; a method run ``{"spec", "status", "message", "time_s",
        "emitters" {e: {"error_m", "nees"} or null}, "ate_m", "clocks" {drone: {"status",
        "reason", "final_nees", "rms_error_s", "judged"}}}``.
    """
    from accuracy import _estimate

    from rfgraph.evaluation.metrics import evaluate
    from rfgraph.model import Truth

    if spec["method"] == "crlb":
        return crlb_run(spec)
    flight = clock_flight(spec)
    truths = [r for r in flight.records if isinstance(r, Truth)]
    records = [r for r in flight.records if not isinstance(r, Truth)]
    method = spec["method"]
    if method.endswith(SHARED_SUFFIX):
        records = strip_clocks(records)
    t0 = time.perf_counter()
    result = _estimate(method.removesuffix(SHARED_SUFFIX), records, spec.get("config"))
    elapsed = time.perf_counter() - t0
    ev = evaluate(result, truths)
    emitters = {
        e: None
        if ev["emitter_error_m"].get(e) is None
        else {"error_m": ev["emitter_error_m"][e], "nees": ev["emitter_nees"].get(e)}
        for e in flight.emitter_ids
    }
    clock_ev = (ev.get("clocks") or {}).get("drones", {})
    clocks = {
        d: {
            "status": t.status,
            "reason": t.reason,
            "absolute": t.absolute,
            **{k: clock_ev.get(d, {}).get(k) for k in ("final_nees", "rms_error_s", "judged")},
        }
        for d, t in result.clocks.items()
    }
    solver = result.solver.status
    return {
        "spec": spec,
        "status": "failed" if solver == "failed" else "ok",
        "message": result.solver.message if solver == "failed" else "",
        "time_s": elapsed,
        "emitters": emitters,
        "ate_m": {d: v for d, v in ev["ate_m"].items() if v is not None},
        "clocks": clocks,
    }


# --------------------------------------------------------------------------- aggregation


def _rms(values: Sequence[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None


def _flight_key(spec: dict[str, Any]) -> tuple:
    return (case_label(spec), spec["drones"], spec["tdoa_sigma_ns"], spec["duration_s"],
            spec["seed"])  # fmt: skip


def bounds_by_flight(outcomes: Sequence[dict]) -> dict[tuple, dict[str, Any]]:
    return {
        _flight_key(o["spec"]): o
        for o in outcomes
        if o["spec"]["method"] == "crlb" and o["status"] == "ok"
    }


def summarise_clock_runs(runs: Sequence[dict], bounds: dict[tuple, dict]) -> dict[str, Any]:
    """Figures of one method's runs of one scenario (see the module docstring)."""
    from rfgraph.evaluation.metrics import nees_bounds

    errors, eff, eff_shared, nees_e, nees_c, clock_err = [], [], [], [], [], []
    crlb_clock, crlb_shared = [], []
    located = expected = clocks = unobservable = 0
    errored = failed = 0
    messages: list[str] = []
    for o in runs:
        if o["status"] == "error":
            errored += 1
            messages.append(o.get("message", ""))
            continue
        failed += o["status"] == "failed"
        b = bounds.get(_flight_key(o["spec"]), {})
        clock_b, shared_b = b.get("crlb_m") or {}, b.get("crlb_shared_m") or {}
        for e, fig in o["emitters"].items():
            expected += 1
            if fig is None:
                continue
            located += 1
            errors.append(fig["error_m"])
            if fig.get("nees") is not None:
                nees_e.append(fig["nees"])
            if e in clock_b:
                eff.append(fig["error_m"] / clock_b[e])
                crlb_clock.append(clock_b[e])
            if e in shared_b:
                eff_shared.append(fig["error_m"] / shared_b[e])
                crlb_shared.append(shared_b[e])
        for c in o.get("clocks", {}).values():
            clocks += 1
            unobservable += c["status"] != "ok"
            if c.get("final_nees") is not None:
                nees_c.append(c["final_nees"])
            if c.get("rms_error_s") is not None:
                clock_err.append(c["rms_error_s"])
    return {
        "runs": len(runs),
        "errors": errored,
        "failed": failed,
        "error_messages": sorted(set(messages))[:3],
        "emitter_rmse_m": _rms(errors),
        "crlb_m": _rms(crlb_clock),
        "crlb_shared_m": _rms(crlb_shared),
        "efficiency": _rms(eff),
        "efficiency_vs_shared_crlb": _rms(eff_shared),
        "emitter_nees": float(np.mean(nees_e)) if nees_e else None,
        "located_fraction": located / expected if expected else None,
        "clock_nees": float(np.mean(nees_c)) if nees_c else None,
        "clock_nees_values": len(nees_c),
        "clock_nees_band": list(nees_bounds(len(nees_c), dof=1)) if nees_c else None,
        "clock_rms_error_ns": None if not clock_err else 1e9 * _rms(clock_err),
        "clocks": clocks,
        "clocks_unobservable": unobservable,
    }


def _bound_ratios(outcomes: Sequence[dict]) -> dict[str, Any]:
    """The clocks' cost to the bound, RMS over emitters and flights, per case."""
    out: dict[str, Any] = {}
    for label in sorted({scenario_label(o["spec"]) for o in outcomes}):
        runs = [o for o in outcomes if o["spec"]["method"] == "crlb" and o["status"] == "ok"
                and scenario_label(o["spec"]) == label]  # fmt: skip

        def rms_of(key: str, runs=runs) -> float | None:
            vals = [v for o in runs for v in (o.get(key) or {}).values()]
            return _rms(vals)

        full, shared = rms_of("crlb_m"), rms_of("crlb_shared_m")
        kp_c, kp_s = rms_of("known_pose_clock_m"), rms_of("known_pose_shared_m")
        out[label] = {
            "flights": len(runs),
            "full_clock_m": full,
            "full_shared_m": shared,
            "full_ratio": None if full is None or not shared else full / shared,
            "known_pose_clock_m": kp_c,
            "known_pose_shared_m": kp_s,
            "known_pose_ratio": None if kp_c is None or not kp_s else kp_c / kp_s,
            "notes": sorted({o["message"] for o in runs if o["message"]}),
        }
    return out


def aggregate_clocks(outcomes: Sequence[dict], clock: str) -> dict[str, Any]:
    """The content of ``clocks_<class>.json``: per scenario and method, the bounds, the goals."""
    from accuracy import _goal

    bounds = bounds_by_flight(outcomes)
    scenarios = []
    for label in sorted({scenario_label(o["spec"]) for o in outcomes}):
        methods = {
            m: summarise_clock_runs(
                [
                    o
                    for o in outcomes
                    if o["spec"]["method"] == m and scenario_label(o["spec"]) == label
                ],
                bounds,
            )  # fmt: skip
            for m in CLOCK_METHODS
        }
        first = next(o["spec"] for o in outcomes if scenario_label(o["spec"]) == label)
        scenarios.append({"id": label, "case": case_label(first), "drones": first["drones"],
                          "tdoa_sigma_ns": first["tdoa_sigma_ns"], "methods": methods})  # fmt: skip
    default = next(
        (s for s in scenarios if s["case"] == clock and s["drones"] == 3
         and s["tdoa_sigma_ns"] == 3.0), None)  # fmt: skip
    slow = next((s for s in scenarios if s["case"] == f"{clock}-1ppm"), None)
    goals: dict[str, Any] = {}
    if default is not None:
        for m, target in GOAL_EFFICIENCY.items():
            fig = default["methods"][m]
            goals[f"{clock}, {m}: efficiency vs the clock model's CRLB"] = _goal(
                fig["efficiency"], "<=", target
            )
            goals[f"{clock}, {m}: efficiency vs the shared-clock CRLB (>= the above)"] = _goal(
                fig["efficiency_vs_shared_crlb"], "<=", target
            )
            goals[f"{clock}, {m}: mean clock-offset NEES (final keyframes)"] = _goal(
                fig["clock_nees"], "in", fig["clock_nees_band"]
            )
        for m in ("rfgraph-batch-shared", "rfgraph-online-shared"):
            fig = default["methods"][m]
            # The baseline fails one of two ways: emitters placed kilometres off, or (the
            # placement's consistency checks) none placed at all.
            goals[f"{clock}, {m} (baseline): emitters located"] = _goal(
                fig["located_fraction"], "report", None
            )
            goals[f"{clock}, {m} (baseline): efficiency of those located"] = _goal(
                fig["efficiency"] or fig["efficiency_vs_shared_crlb"], "report", None
            )
    if slow is not None:
        for m in ("rfgraph-batch", "rfgraph-online"):
            fig = slow["methods"][m]
            done = fig["runs"] - fig["errors"] - fig["failed"]
            goals[f"{clock} 1 ppm rate prior, {m}: runs solved (clocks ok or unobservable)"] = (
                _goal(done / fig["runs"] if fig["runs"] else None, ">=", 1.0)
            )
    return {
        "clock": clock,
        "runs": len(outcomes),
        "scenarios": scenarios,
        "bounds": _bound_ratios(outcomes),
        "goals": goals,
    }


_f = fmt


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f} %"


def clock_table(summary: dict[str, Any]) -> str:
    """The clock family as Markdown text."""
    lines = [
        f"Receiver clocks ({summary['clock']}): {summary['runs']} runs; efficiency = RMS of "
        "emitter error / CRLB; clock NEES at each clock's last keyframe (1 dof)",
        "",
        "| scenario | method | emitter RMSE m | CRLB clocks m | CRLB shared m | eff. | "
        "eff. vs shared CRLB | emitter NEES | located | clock NEES [95 % band] | clock RMS ns "
        "| clocks unobs. | refused/failed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in summary["scenarios"]:
        for m, f in sc["methods"].items():
            band = f["clock_nees_band"]
            nees = _f(f["clock_nees"]) + ("" if band is None else f" [{band[0]:.2f}, "
                                                                   f"{band[1]:.2f}]")  # fmt: skip
            lines.append(
                f"| {sc['id']} | {m} | {_f(f['emitter_rmse_m'])} | {_f(f['crlb_m'])} | "
                f"{_f(f['crlb_shared_m'])} | {_f(f['efficiency'])} | "
                f"{_f(f['efficiency_vs_shared_crlb'])} | {_f(f['emitter_nees'])} | "
                f"{_pct(f['located_fraction'])} | {nees} | "
                f"{_f(f['clock_rms_error_ns'])} | {f['clocks_unobservable']}/{f['clocks']} | "
                f"{f['errors']}/{f['failed']} |"
            )
    lines += ["", "| bound | flights | full, clocks m | full, shared m | ratio | "
              "known poses, clocks m | known poses, shared m | ratio |",
              "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for label, b in summary["bounds"].items():
        lines.append(
            f"| {label} | {b['flights']} | {_f(b['full_clock_m'])} | {_f(b['full_shared_m'])} "
            f"| {_f(b['full_ratio'], '.3f')} | {_f(b['known_pose_clock_m'])} | "
            f"{_f(b['known_pose_shared_m'])} | {_f(b['known_pose_ratio'], '.3f')} |"
        )
    lines += ["", *goal_rows(summary["goals"], no_target="reported")]
    notes = sorted({n for b in summary["bounds"].values() for n in b["notes"]})
    refused = sorted({m for sc in summary["scenarios"] for f in sc["methods"].values()
                      for m in f["error_messages"]})  # fmt: skip
    lines += [""] + [f"- bound: {n}" for n in notes] + [f"- run: {m}" for m in refused]
    return "\n".join(lines).rstrip()
