"""Placement benchmark with receivers on their own clocks (issue 21).

Usage::

    python benchmarks/placement_clocks.py [--seeds N] [--quick] [-o OUTDIR]

The default flight (3 drones, 4 ground emitters, TDOA at 1 Hz, 3 ns) with every receiver on
its own clock: TCXO (offset prior 20 ns, rate prior 50 ppb) and the same with a 1 ppm rate
prior, without and with peer syncs (every 10 s, 2 ns), and TCXO with 5 % late arrivals
(multipath outliers). Each emitter's TDOA up to a horizon
(30, 60, 120 s) are placed by :func:`rfgraph.estimation.placement_clocks.place_emitters_with_clocks`
(from the Clock priors alone: no solve before) and, as the baseline, by the shared-clock
:func:`rfgraph.estimation.placement.place_emitter` (forced). Receivers are at their true
positions, or with a dead-reckoning-like drift (``dr``: a velocity bias of 0.15 m/s per
axis per drone, ~16 m 3-D after 60 s, ~31 m after 120 s); ``today`` is the same flight with
every receiver on the base clock placed by ``place_emitter`` (what a log without clocks
gets: the reference for what the drift alone costs). A one-emitter row (e0 alone) checks
that an emitter the clocks can hide is reported unplaced rather than placed wrong.

Printed per configuration: emitters placed within BASIN_M of the truth (the joint solve's
basin), placed farther (confidently wrong: the worst outcome), left unplaced, the median and
90th-percentile error of those placed, the run time, and the baseline's within-basin count
and median error. The table is also saved as JSON in OUTDIR.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    # One BLAS thread: on a loaded machine threaded BLAS made each 366x366 Cholesky 60x slower.
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "estimation"))

from clock_scenes import clock_records, clocked_flight, held_tdoa  # noqa: E402

from rfgraph.estimation.clock_prior import clock_states_from_records  # noqa: E402
from rfgraph.estimation.placement import place_emitter  # noqa: E402
from rfgraph.estimation.placement_clocks import place_emitters_with_clocks  # noqa: E402

BASIN_M = 30.0
"""A placement this close to the truth is in the joint solve's basin (a success)."""

CONFIGS = (
    ("tcxo", "tcxo", {}, None, 0.0),
    ("tcxo+peers", "tcxo", {"sync": "peers"}, None, 0.0),
    ("1ppm", "tcxo", {"drift_sigma": 1e-6}, None, 0.0),
    ("1ppm+peers", "tcxo", {"drift_sigma": 1e-6, "sync": "peers"}, None, 0.0),
    ("tcxo 5% outliers", "tcxo", {"outlier_fraction": 0.05}, None, 0.0),
    ("tcxo dr", "tcxo", {}, None, 0.15),
    ("tcxo+peers dr", "tcxo", {"sync": "peers"}, None, 0.15),
    ("tcxo one emitter", "tcxo", {}, ("e0",), 0.0),
    ("tcxo+peers one emitter", "tcxo", {"sync": "peers"}, ("e0",), 0.0),
)
"""(name, clock class, ClockSpec changes, emitters kept or None, drift m/s)."""


def run_one(name, clock, changes, emitters, drift, seed, horizon_s):
    f = clocked_flight(seed, clock, **changes)
    outliers = changes.get("outlier_fraction", 0.0)
    held, pose_of = held_tdoa(f, horizon_s, emitters, drift_m_s=drift, seed=seed)
    plain = clocked_flight(
        seed, "none", outlier_fraction=outliers
    )  # the same flight, every receiver on the base clock
    held0, pose0 = held_tdoa(plain, horizon_s, emitters, drift_m_s=drift, seed=seed)
    clocks, syncs = clock_records(f, horizon_s)
    clocked, clock_of = clock_states_from_records(clocks)
    t0 = time.perf_counter()
    res = place_emitters_with_clocks(held, pose_of, clocked, clock_of, syncs=syncs)
    took = time.perf_counter() - t0
    rows = []
    for e, pl in res.placements.items():
        truth = f.base_p_emitter_m[e]
        base = place_emitter(held[e], pose_of, force=True)
        today = place_emitter(held0[e], pose0, force=True)
        rows.append(
            {
                "emitter": e,
                "error_m": None
                if pl.position_m is None
                else float(np.linalg.norm(pl.position_m - truth)),
                "sigma_m": float(pl.sigma_m),
                "reason": pl.reason,
                "shared_error_m": None
                if base.position_m is None
                else float(np.linalg.norm(base.position_m - truth)),
                "today_error_m": None
                if today.position_m is None
                else float(np.linalg.norm(today.position_m - plain.base_p_emitter_m[e])),
            }
        )
    return {"config": name, "seed": seed, "horizon_s": horizon_s, "seconds": took, "emitters": rows}


def summary(runs):
    em = [r for run in runs for r in run["emitters"]]
    placed = [r["error_m"] for r in em if r["error_m"] is not None]
    good = sum(e <= BASIN_M for e in placed)
    shared = [r["shared_error_m"] for r in em if r["shared_error_m"] is not None]
    return {
        "emitters": len(em),
        "in_basin": good,
        "wrong": len(placed) - good,
        "unplaced": len(em) - len(placed),
        "median_m": float(np.median(placed)) if placed else None,
        "p90_m": float(np.percentile(placed, 90)) if placed else None,
        "seconds_per_call": float(np.mean([r["seconds"] for r in runs])),
        "shared_in_basin": sum(e <= BASIN_M for e in shared),
        "shared_median_m": float(np.median(shared)) if shared else None,
        "today_in_basin": sum(
            r["today_error_m"] is not None and r["today_error_m"] <= BASIN_M for r in em
        ),
        "reasons": sorted({r["reason"].split(" (")[0] for r in em if r["reason"]}),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--quick", action="store_true", help="2 seeds, 120 s only")
    ap.add_argument("--only", default=None, help="run configurations whose name contains this")
    ap.add_argument("-o", "--out", default="benchmarks/results")
    a = ap.parse_args(argv)
    seeds = range(2 if a.quick else a.seeds)
    horizons = (120.0,) if a.quick else (30.0, 60.0, 120.0)
    table = []
    fmt = "{:<24} {:>5} {:>4} {:>6} {:>6} {:>8} {:>7} {:>7} {:>7} {:>10} {:>9}"
    head = ("config", "hor", "n", "basin", "wrong", "unplaced", "median", "p90", "s/call")
    print(fmt.format(*head, "shared ok", "today ok"))
    for name, clock, changes, emitters, drift in CONFIGS:
        if a.only and a.only not in name:
            continue
        for h in horizons:
            runs = [run_one(name, clock, changes, emitters, drift, s, h) for s in seeds]
            s = summary(runs)
            table.append({"config": name, "horizon_s": h, **s, "runs": runs})

            def m(v):
                return "-" if v is None else f"{v:.1f}"

            print(
                fmt.format(
                    name,
                    f"{h:.0f}",
                    s["emitters"],
                    s["in_basin"],
                    s["wrong"],
                    s["unplaced"],
                    m(s["median_m"]),
                    m(s["p90_m"]),
                    f"{s['seconds_per_call']:.1f}",
                    f"{s['shared_in_basin']}/{s['emitters']}",
                    f"{s['today_in_basin']}/{s['emitters']}",
                ),
                flush=True,
            )
            if s["reasons"]:
                print("    reasons:", "; ".join(s["reasons"]), flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "placement_clocks.json").write_text(json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
