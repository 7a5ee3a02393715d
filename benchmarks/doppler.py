"""Doppler benchmark (issue 24): what FDOA adds to TDOA, and emitters heard only through FDOA.

Per seed of the default flight (120 s, 3 ns TDOA), simulated with FDOA at 433 MHz and
0.1 Hz, velocities from odometry at 0.05 m/s:

- ``tdoa+fdoa``: the batch smoother on the whole log, against the TDOA+FDOA CRLB;
- ``tdoa``: the same log without its Fdoa records, against the TDOA-only CRLB (the same
  flights: the gain is FDOA's alone);
- ``cw``: the same flight with e2 and e3 continuous carriers (FDOA only, placed by the
  automatic FDOA initialisation), e0 and e1 as before; the CW emitters' efficiency is against
  their CRLB in that flight (FDOA alone for them, the drones tied by everything else).

``--modes`` runs a subset (``--modes tdoa,tdoa+fdoa``: the gain alone). ``--clock tcxo`` flies
the receivers on their own clocks (log format v1.1, :mod:`rfgraph.datasets.clocks`, as in
``benchmarks/accuracy_clocks.py``): the batch estimates the clocks jointly, FDOA reads their
rate states, and each mode is against the CRLB of the clock model (the flight's Clock records
kept: :func:`rfgraph.evaluation.crlb.crlb` holds the clock states). Written to
``doppler_<clock>.json``/``.md``/``.png`` instead of ``doppler.*``. ``--keyframe-s X`` sets the
batch's keyframe spacing (``[attach] keyframe_s``, default 1 s; the files get ``_kf<X>``): with
clocks, an FDOA reads the rate state of its keyframe, and the rate's random walk to its stamp
is added to its variance (``docs/decisions.md``, 2026-12-16: what that costs FDOA with TCXO).

Per emitter, efficiency is ``3-D error / sqrt(trace CRLB)``; a mode's efficiency is the RMS
over emitters and seeds (as in ``benchmarks/accuracy.py``). The bound's gain is
``1 − RMS σ_CRLB(tdoa+fdoa) / RMS σ_CRLB(tdoa)`` and the RMSE gain ``1 − RMSE(tdoa+fdoa) /
RMSE(tdoa)``, both over the same emitter-runs (those located and bounded in both modes); per
emitter the same over seeds. Since each RMSE is its efficiency times its bound, the RMSE gain
is about ``1 − (eff_tdoa+fdoa / eff_tdoa)·(1 − bound gain)``: the table shows both
efficiencies beside the gains.

The RMSE gain's uncertainty: a paired bootstrap over seeds (:func:`paired_gain`). The errors of
one seed's emitters move together (the drones' own position error is common to all of them),
so the seeds, not the emitter-runs, are the independent samples: each resample draws whole
seeds with replacement, both modes of a seed together, and recomputes the gain; the 95 %
interval is the 2.5-97.5 percentiles. The RMSE gain is "close to the bound's gain" (the
issue's goal) when the bound's gain lies inside that interval.

Usage::

    python benchmarks/doppler.py [--seeds 8] [--first-seed 0] [--duration 120] [--out DIR]
                                 [--modes tdoa,tdoa+fdoa] [--clock tcxo] [--keyframe-s 0.25]
                                 [--merge OTHER/doppler.json]   # summarise both runs
    python benchmarks/doppler.py --seeds 0 --merge benchmarks/results/doppler.json  # re-summarise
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

from rfgraph.config import AttachParams, SmootherParams
from rfgraph.datasets import preset, simulate
from rfgraph.datasets.clocks import CLOCK_CLASSES, clock_class
from rfgraph.estimation.batch import smooth
from rfgraph.evaluation.crlb import crlb, crlb_sigma_m
from rfgraph.model import Fdoa

MODES = ("tdoa+fdoa", "tdoa", "cw")
GAIN_MODES = ("tdoa+fdoa", "tdoa")
"""The two modes the gain compares (the same flights)."""

GOALS = {
    "tdoa+fdoa efficiency vs its CRLB": ("tdoa+fdoa", 1.25),
    "cw efficiency vs the FDOA-only CRLB": ("cw", 1.5),
}

BOOTSTRAP_RESAMPLES = 4000
"""Resamples of the seeds for the gain's interval (its percentiles move by ~0.2 % at this)."""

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


def _bounds(records: list[Any], emitters: list[str]) -> tuple[dict[str, float], str]:
    """Each emitter's ``sqrt(trace CRLB)`` (m), and why they are NaN when the bound failed."""
    try:
        return {e: crlb_sigma_m(c) for e, c in crlb(records).items()}, ""
    except RuntimeError as exc:  # an indeterminate information matrix: reported, not fatal
        note = " ".join(str(exc).split())[:200]
        return dict.fromkeys(emitters, math.nan), f"crlb: {note}"


def run_seed(
    seed: int,
    duration_s: float,
    modes: tuple[str, ...] = MODES,
    clock: str = "none",
    keyframe_s: float | None = None,
) -> dict[str, Any]:
    """The modes on one seed: errors, bounds and solve times per emitter (and the receiver
    clocks' statuses when the flight has clocks). ``keyframe_s``: the batch's keyframe
    spacing (``[attach] keyframe_s``; None: its default); the CRLB is always dense."""
    params = None
    if keyframe_s is not None:
        params = SmootherParams(attach=AttachParams(keyframe_s=keyframe_s))
    common: dict[str, Any] = {"duration_s": duration_s, "seed": seed, "sensors__fdoa": True}
    if clock != "none":
        common["clock"] = clock_class(clock)
    flights = {}
    if set(modes) & set(GAIN_MODES):
        flights["tdoa+fdoa"] = flights["tdoa"] = simulate(preset("default", **common))
    if "cw" in modes:
        cw_emitters = {"emitters__continuous_wave": len(CW_EMITTERS)}
        flights["cw"] = simulate(preset("default", **cw_emitters, **common))
    out: dict[str, Any] = {"seed": seed, "clock": clock}
    if keyframe_s is not None:
        out["keyframe_s"] = keyframe_s
    for mode in modes:
        flight = flights[mode]
        recs = list(flight.records)
        if mode == "tdoa":
            recs = [r for r in recs if not isinstance(r, Fdoa)]
        truth = dict(flight.base_p_emitter_m)
        t0 = time.perf_counter()
        result = smooth(recs, params)
        solve_s = time.perf_counter() - t0
        bound, note = _bounds(recs, list(truth))
        err, nees = _errors(result, truth)
        out[mode] = {"error_m": err, "nees": nees, "crlb_m": bound, "solve_s": solve_s}
        if note:
            out[mode]["crlb_note"] = note
        if result.clocks:
            out[mode]["clocks"] = {d: c.status for d, c in result.clocks.items()}
        print(f"  seed {seed} {mode}: {solve_s:.1f} s, errors "
              + ", ".join(f"{e} {v:.1f}/{bound[e]:.1f}" for e, v in out[mode]["error_m"].items())
              + (f" ({note[:80]})" if note else ""),
              file=sys.stderr, flush=True)  # fmt: skip
    return out


def _rms(x: list[float] | np.ndarray) -> float:
    a = np.asarray(x, dtype=float)
    return float(np.sqrt(np.nanmean(a**2))) if np.isfinite(a).any() else math.nan


def _f(x: Any) -> float:
    """A figure read back from JSON (where NaN was written as null)."""
    return math.nan if x is None else float(x)


def _seed_table(runs: list[dict[str, Any]], mode: str, key: str, emitters: list[str]) -> np.ndarray:
    return np.array([[_f(r[mode][key].get(e)) for e in emitters] for r in runs], dtype=float)


def paired_gain(
    runs: list[dict[str, Any]], resamples: int = BOOTSTRAP_RESAMPLES, rng_seed: int = 0
) -> dict[str, Any]:
    """The gain of ``tdoa+fdoa`` over ``tdoa`` on the runs that have both, with its 95 %
    interval from a paired bootstrap over seeds (whole seeds resampled with replacement,
    both modes of a seed together, every emitter of a drawn seed in the resample).

    Only emitter-runs located and bounded in both modes count. Returns the point figures
    (``rmse_gain``, ``bound_gain``, the two modes' efficiencies, their ratio, and
    ``predicted_rmse_gain = 1 − (eff_both/eff_tdoa)·(1 − bound_gain)``), each of the first
    three's ``*_ci95`` [2.5, 97.5] percentiles, the bootstrap's ``rmse_gain_sd``, and
    ``bound_in_interval`` (the goal's test), over ``seeds`` seeds and ``emitter_runs``.
    """
    paired = [r for r in runs if all(m in r for m in GAIN_MODES)]
    if not paired:
        return {"seeds": 0, "emitter_runs": 0}
    emitters = sorted(paired[0]["tdoa"]["error_m"])
    eb, et = (_seed_table(paired, m, "error_m", emitters) for m in GAIN_MODES)
    bb, bt = (_seed_table(paired, m, "crlb_m", emitters) for m in GAIN_MODES)
    ok = np.isfinite(eb) & np.isfinite(et) & np.isfinite(bb) & np.isfinite(bt)

    def per_seed(a: np.ndarray) -> np.ndarray:  # each seed's sum of squares over its emitters
        return np.where(ok, a, 0.0) ** 2 @ np.ones(len(emitters))

    sums = {
        "eb": per_seed(eb), "et": per_seed(et), "bb": per_seed(bb), "bt": per_seed(bt),
        "rb": per_seed(np.divide(eb, bb, where=ok, out=np.zeros_like(eb))),
        "rt": per_seed(np.divide(et, bt, where=ok, out=np.zeros_like(et))),
    }  # fmt: skip
    count = ok.sum(axis=1).astype(float)
    if not count.any():  # no emitter located and bounded in both modes on any seed
        return {"seeds": 0, "emitter_runs": 0}

    def figures(w: np.ndarray) -> dict[str, np.ndarray]:
        """The figures of the resamples ``w`` (rows: how often each seed is drawn)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = {k: np.sqrt((w @ v) / (w @ count)) for k, v in sums.items()}
            return {
                "rmse_gain": 1.0 - rms["eb"] / rms["et"],
                "bound_gain": 1.0 - rms["bb"] / rms["bt"],
                "efficiency_ratio": rms["rb"] / rms["rt"],
                "efficiency_tdoa_fdoa": rms["rb"],
                "efficiency_tdoa": rms["rt"],
            }

    n = len(paired)
    point = {k: float(v[0]) for k, v in figures(np.ones((1, n))).items()}
    rng = np.random.default_rng(rng_seed)
    draws = rng.integers(0, n, size=(resamples, n))
    w = np.zeros((resamples, n))
    np.add.at(w, (np.repeat(np.arange(resamples), n), draws.ravel()), 1.0)
    boot = figures(w)
    out: dict[str, Any] = {"seeds": n, "emitter_runs": int(count.sum()), **point}
    for k in ("rmse_gain", "bound_gain", "efficiency_ratio"):
        v = boot[k][np.isfinite(boot[k])]
        out[f"{k}_ci95"] = [float(x) for x in np.percentile(v, [2.5, 97.5])]
    out["rmse_gain_sd"] = float(np.nanstd(boot["rmse_gain"]))
    out["predicted_rmse_gain"] = 1.0 - point["efficiency_ratio"] * (1.0 - point["bound_gain"])
    lo, hi = out["rmse_gain_ci95"]
    out["bound_in_interval"] = bool(lo <= point["bound_gain"] <= hi)
    out["resamples"] = resamples
    return out


def _goal(value: float, op: str, target: Any) -> dict[str, Any]:
    if not math.isfinite(value):
        met = None
    elif op == "in":
        met = target[0] <= value <= target[1]
    elif op == ">":
        met = value > target
    else:
        met = value <= target
    return {"value": value, "op": op, "target": target, "met": met}


def summarise(runs: list[dict[str, Any]], resamples: int = BOOTSTRAP_RESAMPLES) -> dict[str, Any]:
    """Efficiencies, gains and the goals, from the runs of :func:`run_seed` (each mode over
    the runs that have it; the gain over those that have both of :data:`GAIN_MODES`)."""
    clock = runs[0].get("clock", "none")
    modes: dict[str, Any] = {}
    for mode in MODES:
        have = [r for r in runs if mode in r]
        if not have:
            continue
        ratios, errors, bounds, nees, missing, unbounded = [], [], [], [], 0, 0
        for run in have:
            for e, err in run[mode]["error_m"].items():
                if mode == "cw" and e not in CW_EMITTERS:
                    continue
                err, b = _f(err), _f(run[mode]["crlb_m"].get(e))
                missing += math.isnan(err)
                unbounded += math.isnan(b)
                ratios.append(err / b)
                errors.append(err)
                bounds.append(b)
                nees.append(_f(run[mode]["nees"].get(e)))
        modes[mode] = {
            "seeds": len(have),
            "efficiency": _rms(ratios),
            "rmse_m": _rms(errors),
            "crlb_m": _rms(bounds),
            "mean_nees": float(np.nanmean(nees)) if np.isfinite(nees).any() else math.nan,
            "not_ok": missing,
            "crlb_missing": unbounded,
            "solve_s": float(np.mean([run[mode]["solve_s"] for run in have])),
        }
    paired = [r for r in runs if all(m in r for m in GAIN_MODES)]
    gain = paired_gain(runs, resamples)
    per_emitter = {}
    for e in sorted(paired[0]["tdoa"]["error_m"]) if paired else []:
        b_both = _rms([_f(r["tdoa+fdoa"]["crlb_m"].get(e)) for r in paired])
        b_tdoa = _rms([_f(r["tdoa"]["crlb_m"].get(e)) for r in paired])
        e_both = _rms([_f(r["tdoa+fdoa"]["error_m"].get(e)) for r in paired])
        e_tdoa = _rms([_f(r["tdoa"]["error_m"].get(e)) for r in paired])
        per_emitter[e] = {
            "bound_gain": 1.0 - b_both / b_tdoa,
            "rmse_gain": 1.0 - e_both / e_tdoa,
            "crlb_tdoa_m": b_tdoa,
            "crlb_tdoa_fdoa_m": b_both,
        }
        cw = [r for r in runs if "cw" in r]
        if cw:
            per_emitter[e]["crlb_cw_m"] = _rms([_f(r["cw"]["crlb_m"].get(e)) for r in cw])
    prefix = "" if clock == "none" else f"{clock}: "
    goals = {}
    for name, (mode, target) in GOALS.items():
        if mode in modes:
            goals[prefix + name] = _goal(modes[mode]["efficiency"], "<=", target)
    if gain["seeds"]:
        goals[prefix + "the bound's gain within the RMSE gain's 95 % interval"] = _goal(
            gain["bound_gain"], "in", gain["rmse_gain_ci95"]
        )
        goals[prefix + "FDOA helps: the RMSE gain's 95 % interval above 0"] = _goal(
            gain["rmse_gain_ci95"][0], ">", 0.0
        )
    return {
        "clock": clock,
        "keyframe_s": runs[0].get("keyframe_s"),
        "modes": modes,
        "gain": gain,
        "per_emitter": per_emitter,
        "goals": goals,
        "seeds": len(runs),
        "seed_list": sorted(r["seed"] for r in runs),
    }


def _fmt(x: Any, spec: str = ".2f") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def _pct(x: Any) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:.1f} %"


def _interval(ci: list[float] | None) -> str:
    return "-" if not ci else f"[{_pct(ci[0])}, {_pct(ci[1])}]"


def table(summary: dict[str, Any]) -> str:
    """The summary as Markdown text (also printed)."""
    clock = summary["clock"]
    seeds = summary["seed_list"]
    span = f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else "…"
    lines = [
        f"Doppler (issue 24), receiver clocks: {clock}; {summary['seeds']} seeds ({span}) of "
        "the default 120 s flight, 3 ns TDOA, 0.1 Hz FDOA at 433 MHz"
        + (
            ""
            if summary.get("keyframe_s") is None
            else f"; batch keyframes every {summary['keyframe_s']:g} s"
        )
        + ". Efficiency = RMS of "
        "emitter error / sqrt(trace CRLB)"
        + ("" if clock == "none" else " of the clock model (the clocks in the bound)")
        + ".",
        "",
        "| mode | seeds | RMSE m | CRLB m | efficiency | NEES | not ok | CRLB missing | solve s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for mode, f in summary["modes"].items():
        lines.append(
            f"| {mode} | {f['seeds']} | {_fmt(f['rmse_m'])} | {_fmt(f['crlb_m'])} | "
            f"{_fmt(f['efficiency'], '.3f')} | {_fmt(f['mean_nees'])} | {f['not_ok']} | "
            f"{f['crlb_missing']} | {_fmt(f['solve_s'], '.1f')} |"
        )
    g = summary["gain"]
    if g["seeds"]:
        lines += [
            "",
            "Gain of TDOA+FDOA over TDOA alone on the same flights; 95 % intervals from a paired "
            f"bootstrap over seeds ({g['resamples']} resamples of whole seeds). The RMSE gain is "
            "close to the bound's when the bound's gain lies in the RMSE gain's interval. "
            "Predicted = 1 − (eff TDOA+FDOA / eff TDOA)·(1 − bound gain).",
            "",
            "| seeds | emitter-runs | bound gain [95 %] | RMSE gain [95 %] | eff TDOA | "
            "eff TDOA+FDOA | eff ratio [95 %] | predicted | bound in interval |",
            "|---|---|---|---|---|---|---|---|---|",
            f"| {g['seeds']} | {g['emitter_runs']} | {_pct(g['bound_gain'])} "
            f"{_interval(g['bound_gain_ci95'])} | {_pct(g['rmse_gain'])} "
            f"{_interval(g['rmse_gain_ci95'])} | {_fmt(g['efficiency_tdoa'], '.3f')} | "
            f"{_fmt(g['efficiency_tdoa_fdoa'], '.3f')} | {_fmt(g['efficiency_ratio'], '.3f')} "
            f"[{_fmt(g['efficiency_ratio_ci95'][0], '.3f')}, "
            f"{_fmt(g['efficiency_ratio_ci95'][1], '.3f')}] | {_pct(g['predicted_rmse_gain'])} "
            f"| {'yes' if g['bound_in_interval'] else 'NO'} |",
            "",
            "| emitter | CRLB TDOA m | CRLB TDOA+FDOA m | bound gain | RMSE gain |"
            + (" CRLB in the cw flight m |" if any("crlb_cw_m" in v for v in
                                                  summary["per_emitter"].values()) else ""),
            "|---|---|---|---|---|" + ("---|" if "cw" in summary["modes"] else ""),
        ]  # fmt: skip
        for e, f in summary["per_emitter"].items():
            lines.append(
                f"| {e} | {_fmt(f['crlb_tdoa_m'])} | {_fmt(f['crlb_tdoa_fdoa_m'])} | "
                f"{_pct(f['bound_gain'])} | {_pct(f['rmse_gain'])} |"
                + (f" {_fmt(f['crlb_cw_m'])} |" if "crlb_cw_m" in f else "")
            )
    lines += ["", "| goal | value | target | met |", "|---|---|---|---|"]
    for name, goal in summary["goals"].items():
        t = goal["target"]
        target = f"in [{t[0]:.3f}, {t[1]:.3f}]" if goal["op"] == "in" else f"{goal['op']} {t:g}"
        met = {True: "yes", False: "NO", None: "-"}[goal["met"]]
        lines.append(f"| {name} | {_fmt(goal['value'], '.3f')} | {target} | {met} |")
    return "\n".join(lines)


def plot(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per = summary["per_emitter"]
    names = list(per)
    x = np.arange(len(names))
    bars = [("crlb_tdoa_m", "CRLB TDOA"), ("crlb_tdoa_fdoa_m", "CRLB TDOA+FDOA")]
    if names and "crlb_cw_m" in per[names[0]]:
        bars.append(("crlb_cw_m", "CRLB in the cw flight (e2, e3: FDOA only)"))
    fig, (ax, ax_g) = plt.subplots(1, 2, figsize=(10, 4), width_ratios=(2.2, 1))
    width = 0.8 / len(bars)
    for i, (key, label) in enumerate(bars):
        ax.bar(x + (i - (len(bars) - 1) / 2) * width, [per[n][key] for n in names], width,
               label=label)  # fmt: skip
    ax.set_xticks(x, names)
    ax.set_ylabel("sqrt(trace CRLB), m")
    clock = "" if summary["clock"] == "none" else f", {summary['clock']} clocks"
    ax.set_title(f"Doppler: bounds per emitter over {summary['seeds']} seeds{clock}")
    top = max((max(v[k] for k, _ in bars) for v in per.values()), default=1.0)
    ax.set_ylim(0, 1.35 * top)
    ax.legend(loc="upper center", ncols=2, fontsize="small")
    g = summary["gain"]
    if g["seeds"]:
        lo, hi = g["rmse_gain_ci95"]
        vals = [100 * g["bound_gain"], 100 * g["rmse_gain"]]
        err = [[0.0, vals[1] - 100 * lo], [0.0, 100 * hi - vals[1]]]
        ax_g.bar([0, 1], vals, 0.6, yerr=err, capsize=6, color=["tab:gray", "tab:blue"])
        ax_g.set_xticks([0, 1], ["bound", "RMSE\n(95 % interval)"])
        ax_g.axhline(0.0, color="k", lw=0.8)
        ax_g.set_ylabel("gain of TDOA+FDOA over TDOA, %")
        ax_g.set_title(f"{g['seeds']} seeds, paired bootstrap", fontsize="medium")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def load_runs(paths: list[str]) -> list[dict[str, Any]]:
    """The runs of earlier ``doppler*.json`` files."""
    return [run for p in paths for run in json.loads(Path(p).read_text())["runs"]]


def merge_runs(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One run per seed, sorted (a seed's modes from several files joined, a later file's
    mode replacing an earlier's); every run must have the same receiver clocks and keyframe
    spacing."""
    by_seed: dict[int, dict[str, Any]] = {}
    clocks = {run.get("clock", "none") for run in runs}
    if len(clocks) > 1:
        raise SystemExit(f"doppler: cannot merge runs of different clocks: {sorted(clocks)}")
    spacings = {run.get("keyframe_s") for run in runs}
    if len(spacings) > 1:
        raise SystemExit(f"doppler: cannot merge runs of different keyframe_s: {spacings}")
    for run in runs:
        by_seed.setdefault(run["seed"], {}).update(run)
    for run in by_seed.values():
        run.setdefault("clock", "none")
    return [by_seed[s] for s in sorted(by_seed)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--merge", action="append", default=[], help="also summarise the runs of this doppler.json"
    )
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument(
        "--modes",
        default=None,
        help=f"comma-separated subset of {','.join(MODES)} (default: all; with --clock: "
        f"{','.join(GAIN_MODES)})",
    )
    ap.add_argument("--clock", choices=sorted(CLOCK_CLASSES), default="none")
    ap.add_argument("--bootstrap", type=int, default=BOOTSTRAP_RESAMPLES, help="resamples")
    ap.add_argument(
        "--keyframe-s",
        type=float,
        default=None,
        help="the batch's keyframe spacing, s (default: [attach] keyframe_s); the files get "
        "_kf<X> in their names",
    )
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    modes = tuple(
        (args.modes or ",".join(MODES if args.clock == "none" else GAIN_MODES)).split(",")
    )
    if not modes or set(modes) - set(MODES):
        ap.error(f"--modes: a comma-separated subset of {','.join(MODES)}, got {args.modes!r}")
    from common import write_json  # benchmarks/common.py, beside this script

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "doppler" if args.clock == "none" else f"doppler_{args.clock}"
    if args.keyframe_s is not None:
        stem += f"_kf{args.keyframe_s:g}"
    earlier = load_runs(args.merge)  # read before this run may overwrite one of them
    new: list[dict[str, Any]] = []
    summary: dict[str, Any] = {}
    for s in range(args.first_seed, args.first_seed + args.seeds):
        new.append(run_seed(s, args.duration, modes, args.clock, args.keyframe_s))
        runs = merge_runs(earlier + new)
        summary = summarise(runs, args.bootstrap)  # written after every seed: a partial run
        write_json(out / f"{stem}.json", {"summary": summary, "runs": runs})  # keeps its seeds
    runs = merge_runs(earlier + new)
    if not runs:
        ap.error("no runs: give --seeds or --merge")
    summary = summarise(runs, args.bootstrap)
    write_json(out / f"{stem}.json", {"summary": summary, "runs": runs})
    text = table(summary)
    (out / f"{stem}.md").write_text(text + "\n")
    if not args.no_plot:
        plot(summary, out / f"{stem}.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
