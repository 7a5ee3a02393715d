"""Doppler benchmark (issue 24): what FDOA adds to TDOA, and emitters heard only through FDOA.

Per seed of the default flight (120 s, 3 ns TDOA), simulated with FDOA at 433 MHz and
0.1 Hz, velocities from odometry at 0.05 m/s:

- ``tdoa+fdoa``: the batch smoother on the whole log, against the TDOA+FDOA CRLB;
- ``tdoa``: the same log without its Fdoa records, against the TDOA-only CRLB (the same
  flights: the gain is FDOA's alone);
- ``cw``: the same flight with e2 and e3 continuous carriers (FDOA only, placed by the
  automatic FDOA initialisation), e0 and e1 as before; the CW emitters' efficiency is against
  their CRLB in that flight (FDOA alone for them, the drones tied by everything else).

Per emitter, efficiency is ``3-D error / sqrt(trace CRLB)``; a mode's efficiency is the RMS
over emitters and seeds (as in ``benchmarks/accuracy.py``). The bound's gain is
``1 − σ_CRLB(tdoa+fdoa) / σ_CRLB(tdoa)`` per emitter, the RMSE gain the same of the errors'
RMS over seeds.

Usage::

    python benchmarks/doppler.py [--seeds 8] [--first-seed 0] [--duration 120] [--out DIR]
                                 [--merge OTHER/doppler.json]   # summarise both runs
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from rfgraph.datasets import preset, simulate
from rfgraph.estimation.batch import smooth
from rfgraph.evaluation.crlb import crlb, crlb_sigma_m
from rfgraph.model import Fdoa

GOALS = {
    "tdoa+fdoa efficiency vs its CRLB": ("<=", 1.25),
    "cw efficiency vs the FDOA-only CRLB": ("<=", 1.5),
}


CW_EMITTERS = ("e2", "e3")
"""The continuous carriers of the ``cw`` mode (the last two of the default four)."""


def _errors(result: Any, truth: dict[str, np.ndarray]) -> tuple[dict[str, float], dict[str, float]]:
    """Each emitter's 3-D error (m) and NEES; NaN when it was not reported ok."""
    err, nees = {}, {}
    for e, p in truth.items():
        est = result.emitters.get(e)
        ok = est is not None and est.status == "ok" and est.base_p_emitter_m is not None
        d = est.base_p_emitter_m - p if ok else None
        err[e] = float(np.linalg.norm(d)) if ok else math.nan
        cov = None if not ok else est.covariance_m2
        nees[e] = float(d @ np.linalg.solve(cov, d)) if cov is not None else math.nan
    return err, nees


def run_seed(seed: int, duration_s: float) -> dict[str, Any]:
    """The three modes on one seed: errors, bounds and solve times per emitter."""
    common = {"duration_s": duration_s, "seed": seed, "sensors__fdoa": True}
    flight = simulate(preset("default", **common))
    records = list(flight.records)
    tdoa_only = [r for r in records if not isinstance(r, Fdoa)]
    cw_flight = simulate(preset("default", emitters__continuous_wave=len(CW_EMITTERS), **common))
    truth = dict(flight.base_p_emitter_m)
    out: dict[str, Any] = {"seed": seed}
    for mode, recs in (
        ("tdoa+fdoa", records),
        ("tdoa", tdoa_only),
        ("cw", list(cw_flight.records)),
    ):
        t0 = time.perf_counter()
        result = smooth(recs)
        solve_s = time.perf_counter() - t0
        bound = {e: crlb_sigma_m(c) for e, c in crlb(recs).items()}
        err, nees = _errors(result, truth)
        out[mode] = {"error_m": err, "nees": nees, "crlb_m": bound, "solve_s": solve_s}
        print(f"  seed {seed} {mode}: {solve_s:.1f} s, errors "
              + ", ".join(f"{e} {v:.1f}/{bound[e]:.1f}" for e, v in out[mode]["error_m"].items()),
              file=sys.stderr)  # fmt: skip
    return out


def _rms(x: list[float]) -> float:
    a = np.asarray(x, dtype=float)
    return float(np.sqrt(np.nanmean(a**2))) if a.size else math.nan


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Efficiencies, gains and the goals, from the runs of :func:`run_seed`."""
    modes: dict[str, Any] = {}
    for mode in ("tdoa+fdoa", "tdoa", "cw"):
        ratios, errors, bounds, nees, missing = [], [], [], [], 0
        for run in runs:
            for e, err in run[mode]["error_m"].items():
                if mode == "cw" and e not in CW_EMITTERS:
                    continue
                b = run[mode]["crlb_m"][e]
                missing += math.isnan(err)
                ratios.append(err / b)
                errors.append(err)
                bounds.append(b)
                nees.append(run[mode]["nees"][e])
        modes[mode] = {
            "efficiency": _rms(ratios),
            "rmse_m": _rms(errors),
            "crlb_m": _rms(bounds),
            "mean_nees": float(np.nanmean(nees)),
            "not_ok": missing,
            "solve_s": float(np.mean([run[mode]["solve_s"] for run in runs])),
        }
    emitters = sorted(runs[0]["tdoa"]["error_m"])
    per_emitter = {}
    for e in emitters:
        b_both = _rms([r["tdoa+fdoa"]["crlb_m"][e] for r in runs])
        b_tdoa = _rms([r["tdoa"]["crlb_m"][e] for r in runs])
        e_both = _rms([r["tdoa+fdoa"]["error_m"][e] for r in runs])
        e_tdoa = _rms([r["tdoa"]["error_m"][e] for r in runs])
        per_emitter[e] = {
            "bound_gain": 1.0 - b_both / b_tdoa,
            "rmse_gain": 1.0 - e_both / e_tdoa,
            "crlb_tdoa_m": b_tdoa,
            "crlb_tdoa_fdoa_m": b_both,
            "crlb_cw_m": _rms([r["cw"]["crlb_m"][e] for r in runs]),
        }
    goals = {}
    for name, (op, target) in GOALS.items():
        mode = "tdoa+fdoa" if name.startswith("tdoa+fdoa") else "cw"
        value = modes[mode]["efficiency"]
        goals[name] = {"value": value, "target": f"{op} {target}", "met": value <= target}
    bound_gain = _rms([v["bound_gain"] for v in per_emitter.values()])
    rmse_gain = 1.0 - modes["tdoa+fdoa"]["rmse_m"] / modes["tdoa"]["rmse_m"]
    goals["RMSE gain over TDOA-only vs the bound's gain"] = {
        "value": rmse_gain,
        "target": f"close to {bound_gain:.3f}",
        "met": abs(rmse_gain - bound_gain) <= 0.5 * bound_gain,
    }
    return {"modes": modes, "per_emitter": per_emitter, "goals": goals, "seeds": len(runs)}


def plot(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per = summary["per_emitter"]
    names = list(per)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (key, label) in enumerate(
        [("crlb_tdoa_m", "CRLB TDOA"), ("crlb_tdoa_fdoa_m", "CRLB TDOA+FDOA"),
         ("crlb_cw_m", "CRLB in the cw flight (e2, e3: FDOA only)")]
    ):  # fmt: skip
        ax.bar(x + (i - 1) * 0.27, [per[n][key] for n in names], 0.27, label=label)
    ax.set_xticks(x, names)
    ax.set_ylabel("sqrt(trace CRLB), m")
    ax.set_title(f"Doppler: bounds per emitter over {summary['seeds']} seeds")
    ax.set_ylim(0, 1.35 * max(max(v.values()) for v in per.values()))
    ax.legend(loc="upper center", ncols=2, fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--merge", action="append", default=[], help="also summarise the runs of this doppler.json"
    )
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    runs = [
        run_seed(s, args.duration) for s in range(args.first_seed, args.first_seed + args.seeds)
    ]
    for path in args.merge:
        runs += json.loads(Path(path).read_text())["runs"]
    runs.sort(key=lambda r: r["seed"])
    summary = summarise(runs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from common import write_json  # benchmarks/common.py, beside this script

    write_json(out / "doppler.json", {"summary": summary, "runs": runs})
    plot(summary, out / "doppler.png")
    for mode, fig in summary["modes"].items():
        print(
            f"{mode:10s} RMSE {fig['rmse_m']:.2f} m, CRLB {fig['crlb_m']:.2f} m, efficiency "
            f"{fig['efficiency']:.3f}, NEES {fig['mean_nees']:.2f}, not ok {fig['not_ok']}, "
            f"solve {fig['solve_s']:.1f} s"
        )
    for e, fig in summary["per_emitter"].items():
        print(
            f"{e}: bound gain {fig['bound_gain']:.1%}, RMSE gain {fig['rmse_gain']:.1%}, "
            f"bound in the cw flight {fig['crlb_cw_m']:.2f} m"
        )
    for name, g in summary["goals"].items():
        print(f"{name}: {g['value']:.3f} ({g['target']}) {'met' if g['met'] else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
