"""Noise self-calibration benchmark: misstated sigmas, calibrated or not, against the CRLB.

Simulated flights whose stated sigmas differ from the noise drawn (rfgraph.datasets.misstated):
TDOA stated 3x too small or too large, odometry 5x too loose, and stated right. Each flight is
solved by the batch smoother as stated and with ``--calibrate``; the CRLB is that of the true
noise (the flight stated right). Goals (issue 22):

- misstated: calibrated efficiency (RMS emitter error over RMS sqrt(trace CRLB)) <= 1.25 and
  the mean emitter NEES inside its 95 % band;
- stated right: calibration changes the efficiency by less than 2 %;
- cost: a calibrated solve <= 3x the uncalibrated one (same flight, same process, one after
  the other; this machine's timings drift by 10-30 %).

Usage::

    python benchmarks/calibration.py [--quick] [--seeds N] [-o benchmarks/results]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import Progress, run_all, write_json  # noqa: E402

CASES: dict[str, dict[str, float]] = {
    "stated right": {},
    "tdoa 3x too small": {"tdoa": 1 / 3},
    "tdoa 3x too large": {"tdoa": 3.0},
    "odometry 5x too loose": {"odometry_translation": 5.0, "odometry_rotation": 5.0},
}
RANGE_AIDED: dict[str, tuple[str, dict[str, float]]] = {
    # CORA-like: every stated sigma too loose (what the probe found on the CORA sets)
    "range-only robot, all too loose": (
        "range_only_planar",
        {"odometry_translation": 3.0, "odometry_rotation": 5.0, "range": 3.0},
    ),
    "range-only robot, stated right": ("range_only_planar", {}),
    "ranging team, all too loose": (
        "team_ranging",
        {"odometry_translation": 3.0, "odometry_rotation": 5.0, "range": 3.0, "peer_range": 3.0},
    ),
    "ranging team, stated right": ("team_ranging", {}),
}
"""Range-aided flights standing in for CORA's sets (none is in the repo): ATE and emitter
error as stated and calibrated (reported; the issue's goals are not judged on them)."""
GOAL_EFFICIENCY = 1.25
GOAL_RIGHT_CHANGE = 0.02
GOAL_COST = 3.0


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """One flight: stated solve, calibrated solve, true-noise CRLB, errors and NEES."""
    from rfgraph.config import CalibrateParams, SmootherParams
    from rfgraph.datasets import misstated, preset, simulate
    from rfgraph.estimation.batch import smooth
    from rfgraph.estimation.calibration.solve import calibrated_smooth
    from rfgraph.evaluation.crlb import crlb, crlb_sigma_m
    from rfgraph.evaluation.metrics import evaluate
    from rfgraph.model import Truth

    flight = simulate(preset(spec["preset"], duration=spec["duration_s"], seed=spec["seed"]))
    truths = [r for r in flight.records if isinstance(r, Truth)]
    bound = {e: crlb_sigma_m(c) for e, c in crlb(list(flight.records)).items()}  # true noise
    records = [r for r in misstated(flight, spec["misstate"]).records if not isinstance(r, Truth)]
    calibrate = CalibrateParams(enabled=True, **spec.get("calibrate", {}))
    params = dataclasses.replace(SmootherParams(), calibrate=calibrate)
    t0 = time.perf_counter()
    stated = smooth(records)
    t_stated = time.perf_counter() - t0
    t0 = time.perf_counter()
    calibrated, report = calibrated_smooth(records, params)
    t_calibrated = time.perf_counter() - t0
    out: dict[str, Any] = {
        "spec": spec,
        "status": "ok",
        "crlb_m": bound,
        "time_s": {"stated": t_stated, "calibrated": t_calibrated},
        "calibration": {k: report[k] for k in ("status", "reason", "scales")},
    }
    for name, result in (("stated", stated), ("calibrated", calibrated)):
        ev = evaluate(result, truths)
        out[name] = {
            e: {"error_m": ev["emitter_error_m"].get(e), "nees": ev["emitter_nees"].get(e)}
            for e in flight.emitter_ids
        }
        ate = [v for v in ev["ate_m"].values() if v is not None]
        out[f"{name}_ate_m"] = float(np.sqrt(np.mean(np.square(ate)))) if ate else None
    return out


def _case_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    from rfgraph.evaluation.metrics import nees_bounds

    summary: dict[str, Any] = {"runs": len(runs)}
    if not runs:
        return summary
    crlb2 = [
        r["crlb_m"][e] ** 2
        for r in runs
        for e in r["crlb_m"]
        if r["stated"].get(e, {}).get("error_m") is not None
    ]
    for name in ("stated", "calibrated"):
        errs = [v["error_m"] for r in runs for v in r[name].values() if v["error_m"] is not None]
        nees = [v["nees"] for r in runs for v in r[name].values() if v["nees"] is not None]
        lo, hi = nees_bounds(len(nees)) if nees else (math.nan, math.nan)
        summary[name] = {
            "emitters": len(errs),
            "rms_error_m": float(np.sqrt(np.mean(np.square(errs)))) if errs else None,
            "efficiency": float(np.sqrt(np.mean(np.square(errs)) / np.mean(crlb2)))
            if errs and crlb2
            else None,
            "mean_nees": float(np.mean(nees)) if nees else None,
            "nees_band_95": [lo, hi],
        }
    for name in ("stated", "calibrated"):
        ate = [r[f"{name}_ate_m"] for r in runs if r.get(f"{name}_ate_m") is not None]
        summary[name]["rms_ate_m"] = float(np.sqrt(np.mean(np.square(ate)))) if ate else None
    ratios = [r["time_s"]["calibrated"] / r["time_s"]["stated"] for r in runs]
    summary["cost_ratio_mean"] = float(np.mean(ratios))
    summary["cost_ratio_max"] = float(np.max(ratios))
    summary["calibration_status"] = [r["calibration"]["status"] for r in runs]
    summary["scales"] = [r["calibration"]["scales"] for r in runs]
    return summary


def _goals(cases: dict[str, dict[str, Any]]) -> dict[str, Any]:
    goals: dict[str, Any] = {}
    for name, c in cases.items():
        if name in RANGE_AIDED:
            continue
        if not c["runs"]:
            goals[name] = {"met": None}
            continue
        cal = c["calibrated"]
        if name == "stated right":
            e0, e1 = c["stated"]["efficiency"], cal["efficiency"]
            change = abs(e1 / e0 - 1.0) if e0 and e1 else None
            goals[name] = {"efficiency_change": change,
                           "met": change is not None and change < GOAL_RIGHT_CHANGE}  # fmt: skip
            continue
        lo, hi = cal["nees_band_95"]
        eff, nees = cal["efficiency"], cal["mean_nees"]
        goals[name] = {
            "efficiency": eff,
            "efficiency_met": eff is not None and eff <= GOAL_EFFICIENCY,
            "mean_nees": nees,
            "nees_met": nees is not None and lo <= nees <= hi,
        }
    worst = max(
        (c["cost_ratio_max"] for n, c in cases.items() if c["runs"] and n not in RANGE_AIDED),
        default=math.nan,
    )
    goals["cost"] = {"worst_ratio": worst, "met": worst <= GOAL_COST}
    return goals


def table(summary: dict[str, Any]) -> str:
    lines = [
        f"{'case':<24} {'eff stated':>10} {'eff calib':>10} {'NEES st':>8} {'NEES cal':>8} "
        f"{'band':>12} {'ATE st':>7} {'ATE cal':>7} {'cost x':>7}  calibration"
    ]
    for name, c in summary["cases"].items():
        if not c["runs"]:
            lines.append(f"{name:<24} (no run)")
            continue
        s, k = c["stated"], c["calibrated"]
        band = "{:.2f}..{:.2f}".format(*k["nees_band_95"])
        lines.append(
            f"{name:<24} {_f(s['efficiency']):>10} {_f(k['efficiency']):>10} "
            f"{_f(s['mean_nees']):>8} {_f(k['mean_nees']):>8} {band:>12} "
            f"{_f(s.get('rms_ate_m')):>7} {_f(k.get('rms_ate_m')):>7} "
            f"{c['cost_ratio_mean']:>7.2f}  {','.join(c['calibration_status'])}"
        )
    return "\n".join(lines)


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed, 60 s flights")
    ap.add_argument("--seeds", type=int, default=None, help="flights per case (default 3)")
    ap.add_argument("--duration", type=float, default=None, help="flight length, s")
    ap.add_argument("--no-range-aided", action="store_true", help="skip the CORA-like cases")
    ap.add_argument("--rounds", type=int, default=None, help="[calibrate] rounds (default: its)")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1: timings)")
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    seeds = args.seeds or (1 if args.quick else 3)
    duration = args.duration or (60.0 if args.quick else 120.0)
    overrides = {} if args.rounds is None else {"rounds": args.rounds}
    specs = [
        {
            "case": name,
            "preset": "default",
            "duration_s": duration,
            "seed": 100 + s,
            "misstate": mis,
            "calibrate": overrides,
        }  # fmt: skip
        for name, mis in CASES.items()
        for s in range(seeds)
    ]
    if not args.no_range_aided:
        specs += [
            {
                "case": name,
                "preset": pre,
                "duration_s": duration,
                "seed": 200 + s,
                "misstate": mis,
                "calibrate": overrides,
            }  # fmt: skip
            for name, (pre, mis) in RANGE_AIDED.items()
            for s in range(seeds)
        ]
    outcomes = list(run_all(run, specs, workers=args.workers, progress=Progress(len(specs))))
    failed = [o for o in outcomes if o.get("status") != "ok"]
    cases = {
        name: _case_summary(
            [o for o in outcomes if o["status"] == "ok" and o["spec"]["case"] == name]
        )
        for name in [*CASES, *RANGE_AIDED]
    }
    summary = {
        "flights": {"duration_s": duration, "seeds": seeds, "calibrate": overrides},
        "cases": cases,
        "goals": _goals(cases),
        "failed": [{"spec": o["spec"], "message": o.get("message")} for o in failed],
    }
    path = write_json(Path(args.output) / "calibration.json", summary)
    print(table(summary))
    print(f"goals: {summary['goals']}")
    print(f"wrote {path}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
