"""Accuracy benchmark: Monte Carlo of rfgraph against the Cramér-Rao bound and the two-step.

Usage::

    python benchmarks/accuracy.py [--quick] -o OUTDIR [--workers N | --scheduler ADDR] [--seeds S]

Simulated flights (``rfgraph.datasets.preset("default", ...)``: drones on loops, 4 ground
emitters, TDOA at 1 Hz, barometer, inter-drone ranges) over TDOA sigma 1..30 ns, 3..6 drones
and late-arrival outlier fractions 0..10 %, several seeds each, solved by:

- ``rfgraph-batch``: :func:`rfgraph.estimation.batch.smooth`;
- ``rfgraph-online``: :func:`rfgraph.estimation.online.replay` (iSAM2, updates every second);
- ``seed-two-step``: :func:`rfgraph.baselines.twostep.two_step`, the paper's pipeline.

Every (scenario, seed) also gets a ``crlb`` run: :func:`~rfgraph.evaluation.crlb.crlb` of the flight
without
outliers (the same measurements with clean values). Per emitter, efficiency is
``3-D error / sqrt(trace CRLB)``; a method's ``efficiency`` is its RMS over emitters and runs
(1 is the bound). Emitters a method reports unobservable are counted (``located_fraction``),
not averaged.

The runs are a flat list of plain dicts (scenario parameters + seed + method) handed to a
process pool (``benchmarks/common.py``), or with ``--scheduler`` (default
``$DASK_SCHEDULER_ADDRESS``) to the workers of a Dask cluster. A run that raises is recorded
with status "error" and its message; the benchmark goes on.

``--degenerate`` runs instead the degenerate-geometry family (presets ``static``,
``line_formation``, ``one_pair``, ``coplanar``: drones that never move, a formation along a
line, one receiver pair, a coplanar team and emitters), batch and online, several seeds each.
Its goal: no emitter reported ``ok`` with a NEES above the chi-square 99.9 % point (3 dof);
an emitter the data do not fix must be reported unobservable. It writes
``OUTDIR/degenerate.json``, ``degenerate_runs.json``, ``degenerate_nees.png`` and its table
``degenerate.md``, which it also prints.

``--clock tcxo|ocxo`` runs instead the receiver-clock family (log format v1.1) of
``benchmarks/accuracy_clocks.py``: clocks estimated jointly against the same flights solved
as if the clock were shared, against the bound of the clock model; it writes
``OUTDIR/clocks_<class>.json``, ``clocks_<class>_runs.json`` and ``clocks_<class>.md``.

Writes ``OUTDIR/accuracy.json`` (``{"runs", "methods", "scenarios", "goals", "failures"}``;
``methods`` aggregates the runs without outliers), ``OUTDIR/runs.json`` (every run's own
figures), ``error_vs_sigma.png``, ``error_cdf.png``, ``example_flight.png``, and prints a
table. With outliers, the fraction of corrupted TDOA that a method listed in
``result.rejected`` (``corrupted_rejected``) and of clean TDOA it rejected
(``clean_rejected``) are reported per scenario.
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from common import Progress, default_workers, fmt, goal_rows, run_all, write_json

METHODS = ("rfgraph-batch", "rfgraph-online", "seed-two-step")
"""The estimators compared; ``crlb`` runs are the reference, not a method."""

QUICK_BUDGET_S = 300.0
"""``--quick`` must finish within this on the 2-core machine it was written on."""


# --------------------------------------------------------------------------- the plan


def scenario_id(spec: dict[str, Any]) -> str:
    """A readable id of a spec's scenario (without seed and method)."""
    return (
        f"n{spec['drones']}-s{spec['tdoa_sigma_ns']:g}ns-o{100 * spec['outlier_fraction']:g}pct"
        f"-{spec['duration_s']:g}s"
    )


def _spec(drones: int, sigma_ns: float, outliers: float, duration_s: float, seed: int, method: str):
    return {
        "preset": "default",
        "drones": drones,
        "tdoa_sigma_ns": float(sigma_ns),
        "outlier_fraction": float(outliers),
        "duration_s": float(duration_s),
        "seed": seed,
        "method": method,
        "example": False,
    }


def scenario_grid(quick: bool) -> list[tuple[int, float, float]]:
    """(drones, TDOA sigma in ns, outlier fraction) of every scenario."""
    if quick:
        clean = [(3, s, 0.0) for s in (1.0, 3.0, 10.0, 30.0)] + [(4, 3.0, 0.0), (6, 3.0, 0.0)]
        return clean + [(3, 3.0, 0.05)]
    clean = [(n, s, 0.0) for n in (3, 4, 5, 6) for s in (1.0, 3.0, 10.0, 30.0)]
    dirty = [(n, 3.0, f) for n in (3, 6) for f in (0.02, 0.05, 0.10)]
    return clean + dirty


def flight_seed(drones: int, sigma_ns: float, replica: int) -> int:
    """The simulator seed of a scenario's ``replica``-th flight: its own for every (team,
    sigma, replica), so that no two scenarios share noise draws. (With one seed per replica
    across sigmas, a flight at 10 ns and at 30 ns had the same normalised noise and nearly the
    same NEES: the pooled NEES band, which assumes independent emitters, then tested about a
    quarter of the flights it counted.) The late-arrival scenarios keep the seed of their
    clean flight, whose CRLB they are judged against."""
    seq = np.random.SeedSequence([replica, drones, round(1000 * sigma_ns)])
    return int(seq.generate_state(1)[0])


def plan(
    quick: bool = False, seeds: int | None = None, duration_s: float = 120.0
) -> list[dict[str, Any]]:
    """The flat list of runs: every scenario x seed x method, plus one ``crlb`` run per
    (scenario without its outliers, seed). ``seeds`` flights per scenario, each with its own
    simulator seed (:func:`flight_seed`; the spec's ``replica`` is its index). The first
    3-drone 3 ns clean flight keeps its tracks for the example plot. Most expensive runs first
    (better packing).
    """
    n_seeds = seeds if seeds is not None else (2 if quick else 10)
    specs: list[dict[str, Any]] = []
    bounds: set[tuple[int, float, int]] = set()
    for drones, sigma, outliers in scenario_grid(quick):
        for replica in range(n_seeds):
            seed = flight_seed(drones, sigma, replica)
            for method in METHODS:
                s = _spec(drones, sigma, outliers, duration_s, seed, method)
                s["replica"] = replica
                s["example"] = (drones, sigma, outliers, replica) == (3, 3.0, 0.0, 0) and (
                    method != "rfgraph-online"
                )
                specs.append(s)
            if (drones, sigma, seed) not in bounds:
                bounds.add((drones, sigma, seed))
                specs.append(
                    {**_spec(drones, sigma, 0.0, duration_s, seed, "crlb"), "replica": replica}
                )
    return sorted(specs, key=lambda s: -s["drones"] * s["duration_s"])


def select(specs: list[dict[str, Any]], methods: str, config: dict[str, Any]) -> list[dict]:
    """The runs of the comma-separated ``methods`` (the ``crlb`` runs always), each carrying
    ``config``: rfgraph parameters as a parsed TOML table (``rfgraph solve --config``).

    Raises:
        ValueError: a method that is not in METHODS.
    """
    wanted = {m for m in methods.split(",") if m}
    if unknown := wanted - set(METHODS):
        raise ValueError(f"unknown method(s) {sorted(unknown)}; known: {', '.join(METHODS)}")
    return [{**s, "config": config} for s in specs if s["method"] in wanted | {"crlb"}]


DEGENERATE = ("static", "line_formation", "one_pair", "coplanar")
"""The degenerate-geometry presets (``rfgraph.datasets.presets``)."""
DEGENERATE_METHODS = ("rfgraph-batch", "rfgraph-online")


def degenerate_plan(quick: bool = False, seeds: int | None = None) -> list[dict[str, Any]]:
    """The runs of the degenerate family: every preset x seed x method, each preset with its
    own team (``drones`` is the preset's default) and 3 ns TDOA; seeds 0, 1, ... (seed 0 of
    ``static`` is the case of issue 20). 60 s flights with ``quick``, else 90 s."""
    from rfgraph.datasets.presets import PRESETS

    n_seeds = seeds if seeds is not None else (2 if quick else 4)
    duration = 60.0 if quick else 90.0
    specs = []
    for name in DEGENERATE:
        for replica in range(n_seeds):
            for method in DEGENERATE_METHODS:
                s = _spec(PRESETS[name][0], 3.0, 0.0, duration, replica, method)
                s.update(preset=name, replica=replica)
                specs.append(s)
    return specs


def summarise_degenerate(outcomes: Sequence[dict]) -> dict[str, Any]:
    """Per (preset, method): emitters, how many were reported ok / unobservable, how many
    of the ok ones are confidently wrong (NEES above the chi-square 99.9 % point, 3 dof),
    the largest NEES of an ok emitter and the RMS error of the ok ones; and the goal."""
    from rfgraph.evaluation.metrics import chi2_quantile

    limit = chi2_quantile(0.999, 3)
    rows = []
    for name in DEGENERATE:
        for method in DEGENERATE_METHODS:
            runs = [
                o for o in outcomes if o["spec"]["preset"] == name and o["spec"]["method"] == method
            ]
            if not runs:
                continue
            figs = [f for o in runs if "emitters" in o for f in o["emitters"].values()]
            ok = [f for f in figs if f is not None]
            nees_ok = [f["nees"] for f in ok if f.get("nees") is not None]
            rows.append(
                {
                    "preset": name,
                    "method": method,
                    "runs": len(runs),
                    "errors": sum(o["status"] == "error" for o in runs),
                    "emitters": len(figs),
                    "ok": len(ok),
                    "unobservable": len(figs) - len(ok),
                    "confident_wrong": sum(v > limit for v in nees_ok),
                    "max_nees_ok": max(nees_ok) if nees_ok else None,
                    "rmse_ok_m": _rms([f["error_m"] for f in ok]),
                }
            )
    wrong = sum(r["confident_wrong"] for r in rows)
    return {
        "nees_limit": limit,
        "rows": rows,
        "goal": _goal(float(wrong), "<=", 0.0),
    }


def degenerate_table(summary: dict[str, Any]) -> str:
    """The degenerate family as Markdown text."""
    lines = [
        f"Degenerate geometry (goal: no emitter ok with NEES > {summary['nees_limit']:.2f}, "
        "the chi-square 99.9 % point, 3 dof)",
        "",
        "| preset | method | runs | emitters | ok | unobservable | ok with NEES > limit "
        "| max NEES of ok | RMSE of ok m |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["rows"]:
        lines.append(
            f"| {r['preset']} | {r['method']} | {r['runs']} | {r['emitters']} | {r['ok']} | "
            f"{r['unobservable']} | {r['confident_wrong']} | {_f(r['max_nees_ok'])} | "
            f"{_f(r['rmse_ok_m'])} |"
        )
    g = summary["goal"]
    met = {True: "yes", False: "NO", None: "-"}[g["met"]]
    lines += ["", f"confidently wrong emitters: {g['value']:.0f} (goal 0): met {met}"]
    errors = sum(r["errors"] for r in summary["rows"])
    if errors:
        lines.append(f"{errors} run(s) raised (see degenerate_runs.json)")
    return "\n".join(lines)


def plot_degenerate(summary: dict[str, Any], outcomes: Sequence[dict], path: Path) -> Path:
    """NEES of every emitter reported ok, per preset and method, against the 99.9 % limit."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    labels = []
    for i, (name, method) in enumerate((n, m) for n in DEGENERATE for m in DEGENERATE_METHODS):
        values = [
            f["nees"]
            for o in outcomes
            if o["spec"]["preset"] == name and o["spec"]["method"] == method and "emitters" in o
            for f in o["emitters"].values()
            if f is not None and f.get("nees") is not None
        ]
        x = (
            np.full(len(values), float(i))
            + np.linspace(-0.2, 0.2, max(len(values), 1))[: len(values)]
        )
        ax.plot(x, values, _STYLE[method][0], ls="none", alpha=0.7)
        labels.append(f"{name}\n{method.removeprefix('rfgraph-')}")
    ax.axhline(summary["nees_limit"], color="tab:red", lw=1.5, label="chi-square 99.9 %, 3 dof")
    ax.set_xticks(range(len(labels)), labels, fontsize="small")
    ax.set_yscale("log")
    ax.set_ylabel("NEES of emitters reported ok")
    ax.set_title("Degenerate geometry: emitters reported ok")
    ax.grid(True, which="both", axis="y", alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, path)


# --------------------------------------------------------------------------- one run


def _flight(spec: dict[str, Any], clean: bool = False):
    from rfgraph.datasets import preset, simulate

    sc = preset(
        spec["preset"],
        drones=spec["drones"],
        tdoa_sigma_ns=spec["tdoa_sigma_ns"],
        duration=spec["duration_s"],
        seed=spec["seed"],
        outlier_fraction=0.0 if clean else spec["outlier_fraction"],
    )
    return simulate(sc)


def _estimate(method: str, records: list, config: dict[str, Any] | None = None) -> Any:
    from rfgraph.config import SmootherParams, params_from_dict

    params = params_from_dict(SmootherParams, config or {}, "--config")
    if method == "rfgraph-batch":
        from rfgraph.estimation.batch import smooth

        return smooth(records, params)
    if method == "rfgraph-online":
        from rfgraph.estimation.online import replay

        return replay(records, params)[0]
    if method == "seed-two-step":
        from rfgraph.baselines.twostep import two_step

        return two_step(records)
    raise ValueError(f"unknown method {method!r}")


def tdoa_key(stamp: float, ids: dict[str, str]) -> tuple[float, str, str, str]:
    """What identifies a TDOA measurement: (stamp, emitter, receiver_a, receiver_b)."""
    return (float(stamp), ids["emitter"], ids["receiver_a"], ids["receiver_b"])


def rejection_counts(flight, result) -> dict[str, int]:
    """Corrupted / clean TDOA of a flight and how many of each ``result.rejected`` lists."""
    from rfgraph.model import Tdoa

    tdoas = [r for r in flight.records if isinstance(r, Tdoa)]
    corrupted = set()
    for late in flight.late_arrivals:
        r = flight.records[late.index]
        corrupted.add(tdoa_key(r.stamp, vars_of(r)))
    rejected = {tdoa_key(m.stamp, m.ids) for m in result.rejected if m.kind == "tdoa"}
    return {
        "corrupted": len(corrupted),
        "clean": len(tdoas) - len(corrupted),
        "corrupted_rejected": len(rejected & corrupted),
        "clean_rejected": len(rejected - corrupted),
    }


def vars_of(r) -> dict[str, str]:
    """The ids of a Tdoa record as a RejectedMeasurement carries them."""
    return {"emitter": r.emitter, "receiver_a": r.receiver_a, "receiver_b": r.receiver_b}


def _tracks(result, flight, every_s: float = 1.0) -> dict[str, Any]:
    """Subsampled estimated and true drone tracks and emitters, for the example plot."""
    drones = {}
    for name, traj in result.drones.items():
        if traj.status != "ok" or len(traj.stamps_s) == 0:
            continue
        t = np.asarray(traj.stamps_s)
        keep = np.r_[0, np.flatnonzero(np.diff(np.floor(t / every_s)) > 0) + 1]
        drones[name] = {
            "estimate_xy": np.asarray(traj.base_p_body_m)[keep, :2].tolist(),
            "truth_xy": flight.position(name, t[keep])[:, :2].tolist(),
        }
    emitters = {
        e: {
            "estimate": None if est.base_p_emitter_m is None else list(est.base_p_emitter_m),
            "truth": flight.base_p_emitter_m[e].tolist() if e in flight.base_p_emitter_m else None,
        }
        for e, est in result.emitters.items()
    }
    return {"drones": drones, "emitters": emitters}


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """One run: simulate the spec's flight, estimate (or bound) it, measure against truth.

    Returns:
        ``{"spec", "status", "message", "time_s", ...}``; a ``crlb`` run adds
        ``crlb_m`` {emitter: sqrt(trace CRLB), m}; a method run adds ``emitters``
        {emitter: {"error_m", "nees"} or null when unobservable}, ``ate_m`` {drone: m} and
        ``rejection`` (see :func:`rejection_counts`); ``example`` runs add ``tracks``.
    """
    from rfgraph.evaluation.metrics import evaluate
    from rfgraph.model import Truth

    if spec["method"] == "crlb":
        from rfgraph.evaluation.crlb import crlb, crlb_sigma_m

        flight = _flight(spec, clean=True)
        t0 = time.perf_counter()
        bound = crlb(list(flight.records))
        return {
            "spec": spec,
            "status": "ok",
            "message": "",
            "time_s": time.perf_counter() - t0,
            "crlb_m": {e: crlb_sigma_m(c) for e, c in bound.items()},
        }
    flight = _flight(spec)
    truths = [r for r in flight.records if isinstance(r, Truth)]
    records = [r for r in flight.records if not isinstance(r, Truth)]
    t0 = time.perf_counter()
    result = _estimate(spec["method"], records, spec.get("config"))
    elapsed = time.perf_counter() - t0
    ev = evaluate(result, truths)
    emitters: dict[str, Any] = {}
    for e in flight.emitter_ids:
        err = ev["emitter_error_m"].get(e)
        emitters[e] = None if err is None else {"error_m": err, "nees": ev["emitter_nees"].get(e)}
    solver = result.solver.status
    out = {
        "spec": spec,
        "status": "failed" if solver == "failed" else "ok",
        "message": result.solver.message if solver == "failed" else "",
        "time_s": elapsed,
        "emitters": emitters,
        "ate_m": {d: v for d, v in ev["ate_m"].items() if v is not None},
        "rejection": rejection_counts(flight, result),
    }
    if spec.get("example"):
        out["tracks"] = _tracks(result, flight)
    return out


# --------------------------------------------------------------------------- aggregation


def _rms(values: Sequence[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None


def _bounds(outcomes: Iterable[dict]) -> dict[tuple, dict[str, float]]:
    """(drones, sigma, duration, seed) -> {emitter: CRLB sigma, m} from the crlb runs."""
    out = {}
    for o in outcomes:
        s = o["spec"]
        if s["method"] == "crlb" and o["status"] == "ok":
            out[(s["drones"], s["tdoa_sigma_ns"], s["duration_s"], s["seed"])] = o["crlb_m"]
    return out


def _bound_key(spec: dict[str, Any]) -> tuple:
    return (spec["drones"], spec["tdoa_sigma_ns"], spec["duration_s"], spec["seed"])


def summarise(outcomes: Sequence[dict], bounds: dict[tuple, dict[str, float]]) -> dict[str, Any]:
    """Aggregate figures of a set of one method's runs (see the module docstring).

    Returns:
        ``emitter_rmse_m``, ``crlb_m`` (RMS of the bound over the same emitters),
        ``efficiency`` (RMS of error / bound), ``ate_m`` (RMS over drones and runs),
        ``nees`` (mean emitter NEES; 3 when consistent), ``time_s`` (mean per run),
        ``runs``, ``failed_runs``, ``located_fraction``, and the TDOA rejection fractions
        ``corrupted_rejected`` (of corrupted TDOA; null without any) and ``clean_rejected``.
    """
    errors, crlbs, ratios, ates, nees_values, times = [], [], [], [], [], []
    located = expected = failed = 0
    rej = {"corrupted": 0, "clean": 0, "corrupted_rejected": 0, "clean_rejected": 0}
    for o in outcomes:
        if o["status"] == "error":
            failed += 1
            continue
        failed += o["status"] == "failed"
        times.append(o["time_s"])
        bound = bounds.get(_bound_key(o["spec"]), {})
        for e, fig in o["emitters"].items():
            expected += 1
            if fig is None:
                continue
            located += 1
            errors.append(fig["error_m"])
            if fig.get("nees") is not None:
                nees_values.append(fig["nees"])
            if e in bound:
                crlbs.append(bound[e])
                ratios.append(fig["error_m"] / bound[e])
        ates.extend(o["ate_m"].values())
        for k in rej:
            rej[k] += o["rejection"][k]
    return {
        "emitter_rmse_m": _rms(errors),
        "crlb_m": _rms(crlbs),
        "efficiency": _rms(ratios),
        "ate_m": _rms(ates),
        "nees": float(np.mean(nees_values)) if nees_values else None,
        "time_s": float(np.mean(times)) if times else None,
        "runs": len(outcomes),
        "failed_runs": failed,
        "located_fraction": located / expected if expected else None,
        "corrupted_rejected": (
            rej["corrupted_rejected"] / rej["corrupted"] if rej["corrupted"] else None
        ),
        "clean_rejected": rej["clean_rejected"] / rej["clean"] if rej["clean"] else None,
    }


def _by_method(outcomes: Iterable[dict], keep) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = {m: [] for m in METHODS}
    for o in outcomes:
        m = o["spec"]["method"]
        if m in groups and keep(o["spec"]):
            groups[m].append(o)
    return groups


def aggregate(outcomes: Sequence[dict]) -> dict[str, Any]:
    """The content of ``accuracy.json`` from every run's outcome."""
    bounds = _bounds(outcomes)
    clean = _by_method(outcomes, lambda s: s["outlier_fraction"] == 0.0)
    methods = {m: summarise(runs, bounds) for m, runs in clean.items()}
    scenarios = []
    keys = sorted(
        {
            (s["drones"], s["tdoa_sigma_ns"], s["outlier_fraction"], s["duration_s"])
            for s in (o["spec"] for o in outcomes)
            if s["method"] in METHODS
        }
    )
    for drones, sigma, outliers, duration in keys:

        def same(s, k=(drones, sigma, outliers, duration)):
            return (s["drones"], s["tdoa_sigma_ns"], s["outlier_fraction"], s["duration_s"]) == k

        groups = _by_method(outcomes, same)
        first = next(o["spec"] for o in outcomes if same(o["spec"]))
        scenarios.append(
            {
                "id": scenario_id(first),
                "drones": drones,
                "tdoa_sigma_ns": sigma,
                "outlier_fraction": outliers,
                "duration_s": duration,
                "seeds": len({o["spec"]["seed"] for runs in groups.values() for o in runs}),
                "methods": {m: summarise(runs, bounds) for m, runs in groups.items()},
            }
        )
    failures = [
        {
            "id": scenario_id(o["spec"]),
            **{k: o["spec"][k] for k in ("seed", "method")},
            "status": o["status"],
            "message": o.get("message", ""),
        }  # fmt: skip
        for o in outcomes
        if o["status"] != "ok"
    ]
    return {
        "runs": len(outcomes),
        "methods": methods,
        "scenarios": scenarios,
        "goals": goals(outcomes, bounds),
        "failures": failures,
    }


def goals(outcomes: Sequence[dict], bounds: dict[tuple, dict[str, float]]) -> dict[str, Any]:
    """Figures against the accuracy goals (value, target, met)."""
    from rfgraph.evaluation.metrics import nees_bounds

    out: dict[str, Any] = {}
    low = _by_method(outcomes, lambda s: s["outlier_fraction"] == 0 and s["tdoa_sigma_ns"] <= 10)
    for method, target in (("rfgraph-batch", 1.25), ("rfgraph-online", 1.5)):
        eff = summarise(low[method], bounds)["efficiency"]
        out[f"{method} efficiency, sigma <= 10 ns, no outliers"] = _goal(eff, "<=", target)
    eff = summarise(low["seed-two-step"], bounds)["efficiency"]
    out["seed-two-step efficiency, sigma <= 10 ns, no outliers"] = _goal(eff, "report", None)
    five = _by_method(outcomes, lambda s: s["outlier_fraction"] == 0.05)
    for method in ("rfgraph-batch", "rfgraph-online"):
        if not five[method]:
            continue
        fig = summarise(five[method], bounds)
        name = f"{method}, 5% late arrivals"
        out[f"{name}: efficiency vs clean CRLB"] = _goal(fig["efficiency"], "<=", 1.5)
        out[f"{name}: corrupted TDOA rejected"] = _goal(fig["corrupted_rejected"], ">=", 0.9)
        out[f"{name}: clean TDOA rejected"] = _goal(fig["clean_rejected"], "<", 0.02)
    # Honest covariances (issue 6): the mean NEES of N emitters inside the 95 % band of
    # chi-square(3N)/N. The band treats emitters as independent; those of one flight are not
    # quite, so it is a strict test.
    clean = _by_method(outcomes, lambda s: s["outlier_fraction"] == 0)
    for method in ("rfgraph-batch", "rfgraph-online"):
        for label, runs in (("sigma <= 10 ns", low[method]), ("all sigmas", clean[method])):
            values = _nees_values(runs)
            if values:
                band = list(nees_bounds(len(values)))
                out[f"{method} mean emitter NEES, {label}, no outliers"] = _goal(
                    float(np.mean(values)), "in", band
                )
    return out


def _nees_values(runs: Sequence[dict]) -> list[float]:
    return [
        fig["nees"]
        for o in runs
        if o["status"] != "error"
        for fig in o["emitters"].values()
        if fig is not None and fig.get("nees") is not None
    ]


def _goal(value: float | None, op: str, target: Any) -> dict[str, Any]:
    """``target`` is a number, or [low, high] for op "in"."""
    if value is None or target is None:
        met = None
    elif op == "in":
        met = target[0] <= value <= target[1]
    elif op == "<=":
        met = value <= target
    elif op == "<":
        met = value < target
    else:
        met = value >= target
    return {"value": value, "op": op, "target": target, "met": met}


# --------------------------------------------------------------------------- output


_f = fmt


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def table(summary: dict[str, Any]) -> str:
    """The methods table, the per-scenario table and the goals, as Markdown text."""
    lines = [
        f"Runs: {summary['runs']} (methods: runs without outliers)",
        "",
        "| method | emitter RMSE m | CRLB m | efficiency | ATE m | NEES | time s | located |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m, fig in summary["methods"].items():
        lines.append(
            f"| {m} | {_f(fig['emitter_rmse_m'])} | {_f(fig['crlb_m'])} | "
            f"{_f(fig['efficiency'])} | {_f(fig['ate_m'])} | {_f(fig['nees'])} | "
            f"{_f(fig['time_s'])} | {_pct(fig['located_fraction'])} |"
        )
    lines += [
        "",
        "| scenario | seeds | CRLB m | batch eff. | online eff. | two-step eff. "
        "| batch corrupted rej. | batch clean rej. | online corrupted rej. | online clean rej. |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in summary["scenarios"]:
        b, o, t = (sc["methods"][m] for m in METHODS)
        lines.append(
            f"| {sc['id']} | {sc['seeds']} | {_f(b['crlb_m'])} | {_f(b['efficiency'])} | "
            f"{_f(o['efficiency'])} | {_f(t['efficiency'])} | {_pct(b['corrupted_rejected'])} | "
            f"{_pct(b['clean_rejected'])} | {_pct(o['corrupted_rejected'])} | "
            f"{_pct(o['clean_rejected'])} |"
        )
    lines += ["", *goal_rows(summary["goals"])]
    if summary["failures"]:
        lines += ["", f"{len(summary['failures'])} run(s) not ok:"]
        lines += [
            f"- {f['id']} seed {f['seed']} {f['method']}: {f['status']} {f['message']}"
            for f in summary["failures"]
        ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_STYLE = {"rfgraph-batch": "o-", "rfgraph-online": "s--", "seed-two-step": "^:"}


def plot_error_vs_sigma(summary: dict[str, Any], path: Path) -> Path | None:
    """Emitter RMSE per method against TDOA sigma, with the CRLB curve (clean flights)."""
    clean = [s for s in summary["scenarios"] if s["outlier_fraction"] == 0]
    teams = sorted(
        {s["drones"] for s in clean if sum(c["drones"] == s["drones"] for c in clean) > 1}
    )
    if not teams:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(teams), figsize=(5 * len(teams), 4.2), squeeze=False)
    for ax, n in zip(axes[0], teams, strict=True):
        rows = sorted((s for s in clean if s["drones"] == n), key=lambda s: s["tdoa_sigma_ns"])
        sigma = [s["tdoa_sigma_ns"] for s in rows]
        for m in METHODS:
            ax.plot(sigma, [s["methods"][m]["emitter_rmse_m"] or np.nan for s in rows],
                    _STYLE[m], label=m)  # fmt: skip
        bound = [s["methods"]["rfgraph-batch"]["crlb_m"] or np.nan for s in rows]
        ax.plot(sigma, bound, "k-", lw=2, alpha=0.6, label="CRLB (RMS sqrt trace)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("TDOA sigma [ns]")
        ax.set_ylabel("emitter RMS 3-D error [m]")
        ax.set_title(f"{n} drones, no outliers")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
    return _save(fig, path)


def plot_error_cdf(outcomes: Sequence[dict], path: Path) -> Path:
    """CDF of the emitter errors per method (clean flights) and of the CRLB sigmas."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for m in METHODS:
        errs = sorted(
            fig_["error_m"]
            for o in outcomes
            if o["spec"]["method"] == m and o["spec"]["outlier_fraction"] == 0 and "emitters" in o
            for fig_ in o["emitters"].values()
            if fig_ is not None
        )
        if errs:
            ax.step(errs, np.arange(1, len(errs) + 1) / len(errs), where="post", label=m)
    bounds = sorted(v for o in outcomes if o["spec"]["method"] == "crlb" and "crlb_m" in o
                    for v in o["crlb_m"].values())  # fmt: skip
    if bounds:
        ax.step(bounds, np.arange(1, len(bounds) + 1) / len(bounds), "k--", where="post",
                alpha=0.6, label="CRLB sigma")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("emitter 3-D error [m]")
    ax.set_ylabel("fraction of emitters")
    ax.set_title("Emitter errors, all clean flights")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, path)


def plot_example(outcomes: Sequence[dict], path: Path) -> Path | None:
    """Top view of the example flight: truth, rfgraph-batch and seed-two-step."""
    ex = {o["spec"]["method"]: o["tracks"] for o in outcomes if "tracks" in o}
    if not ex:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 7))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {"rfgraph-batch": ("-", "x"), "seed-two-step": (":", "+")}
    first = next(iter(ex.values()))
    for i, (name, d) in enumerate(sorted(first["drones"].items())):
        xy = np.asarray(d["truth_xy"])
        ax.plot(xy[:, 0], xy[:, 1], "--", color=colours[i % 10], lw=0.8, alpha=0.7,
                label=f"{name} truth")  # fmt: skip
    for m, tracks in ex.items():
        line, marker = styles.get(m, ("-.", "o"))
        for i, (name, d) in enumerate(sorted(tracks["drones"].items())):
            xy = np.asarray(d["estimate_xy"])
            ax.plot(xy[:, 0], xy[:, 1], line, color=colours[i % 10], lw=1.3,
                    label=f"{name} {m}")  # fmt: skip
        est = [e["estimate"] for e in tracks["emitters"].values() if e["estimate"] is not None]
        if est:
            est = np.asarray(est)
            ax.plot(est[:, 0], est[:, 1], marker, color="tab:red", ms=10, mew=2,
                    label=f"emitters {m}")  # fmt: skip
    truth = np.asarray([e["truth"] for e in first["emitters"].values() if e["truth"] is not None])
    if len(truth):
        ax.plot(truth[:, 0], truth[:, 1], "*", color="k", mfc="none", ms=13, label="emitter truth")
    ax.plot(0, 0, "^", color="k", ms=9, label="base")
    spec = next(o["spec"] for o in outcomes if "tracks" in o)
    ax.set_title(f"Example flight {scenario_id(spec)} seed {spec['seed']} (top view)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    fig.clf()
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_all(summary: dict[str, Any], outcomes: Sequence[dict], outdir: Path) -> list[Path]:
    """Every figure into ``outdir``; returns the paths written."""
    written = [
        plot_error_vs_sigma(summary, outdir / "error_vs_sigma.png"),
        plot_error_cdf(outcomes, outdir / "error_cdf.png"),
        plot_example(outcomes, outdir / "example_flight.png"),
    ]
    return [p for p in written if p is not None]


def git_state() -> dict[str, Any]:
    """The commit and the modified tracked files of the checkout the benchmark ran from."""
    import subprocess

    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
        return done.stdout.rstrip("\n") if done.returncode == 0 else ""

    try:
        dirty = [line[3:] for line in git("status", "--porcelain", "-uno").splitlines()]
        return {"commit": git("rev-parse", "--short", "HEAD") or None, "modified": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "modified": []}


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, run the plan, write the outputs, print the table."""
    from rfgraph.fleet.executor import scheduler_from_env

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a small plan (< 5 minutes)")
    ap.add_argument("-o", "--out", type=Path, required=True, help="output directory")
    ap.add_argument("--workers", type=int, default=default_workers(), help="processes")
    ap.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=scheduler_from_env(),
        help="run on the Dask scheduler at tcp://HOST:PORT (default: $DASK_SCHEDULER_ADDRESS, "
        "else local processes)",
    )
    ap.add_argument(
        "--seeds", type=int, default=None, help="seeds per scenario (default 10; 2 with --quick)"
    )
    ap.add_argument("--duration", type=float, default=120.0, help="flight length, s")
    ap.add_argument(
        "--config", type=Path, help="TOML parameters for rfgraph (as `rfgraph solve --config`)"
    )
    ap.add_argument(
        "--methods", default=",".join(METHODS), help=f"comma-separated subset of {METHODS}"
    )
    ap.add_argument(
        "--clock",
        choices=("tcxo", "ocxo"),
        help="run instead the receiver-clock family of this oscillator class (with its 1 ppm "
        "rate-prior case; benchmarks/accuracy_clocks.py)",
    )
    ap.add_argument(
        "--degenerate",
        action="store_true",
        help="run the degenerate-geometry family instead (static, line formation, one "
        "pair, coplanar)",
    )
    args = ap.parse_args(argv)
    from rfgraph.config import SmootherParams, params_from_dict
    from rfgraph.errors import ConfigError, FleetError

    try:
        config = tomllib.loads(args.config.read_text()) if args.config else {}
        params_from_dict(SmootherParams, config, str(args.config))  # fail here, not 100 times
        if args.clock:
            from accuracy_clocks import CLOCK_METHODS, clock_plan

            wanted = {m for m in args.methods.split(",") if m}
            if wanted == set(METHODS):  # the default: every method of the family
                wanted = set(CLOCK_METHODS)
            if unknown := wanted - set(CLOCK_METHODS):
                raise ValueError(f"unknown clock method(s) {sorted(unknown)}; known: "
                                 f"{', '.join(CLOCK_METHODS)}")  # fmt: skip
            plan_ = clock_plan(args.clock, args.quick, args.seeds, args.duration)
            specs = [{**s, "config": config} for s in plan_ if s["method"] in wanted | {"crlb"}]
        elif args.degenerate:
            wanted = ",".join(m for m in args.methods.split(",") if m in DEGENERATE_METHODS)
            specs = select(degenerate_plan(args.quick, args.seeds), wanted, config)
        else:
            specs = select(plan(args.quick, args.seeds, args.duration), args.methods, config)
    except (OSError, ValueError, ConfigError) as exc:  # TOMLDecodeError is a ValueError
        ap.error(str(exc))
    if args.clock:
        return _main_clock(args, specs)
    if args.degenerate:
        return _main_degenerate(args, specs)
    git = git_state()
    t0 = time.perf_counter()
    where = f"{args.workers} worker(s)"
    if args.scheduler:
        where = f"the Dask scheduler {args.scheduler}"
    print(f"{len(specs)} runs on {where}", file=sys.stderr)
    progress = Progress(len(specs))
    try:
        runs = run_all(
            run, specs, workers=args.workers, progress=progress, scheduler=args.scheduler
        )
        outcomes = list(runs)
    except FleetError as exc:  # a scheduler out of reach
        ap.error(str(exc))
    wall = time.perf_counter() - t0
    outcomes.sort(key=lambda o: (scenario_id(o["spec"]), o["spec"]["seed"], o["spec"]["method"]))
    summary = aggregate(outcomes)
    summary["wall_s"] = wall
    summary["workers"] = args.workers
    summary["scheduler"] = args.scheduler
    summary["quick"] = args.quick
    summary["git"] = git
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "accuracy.json", summary)
    write_json(
        args.out / "runs.json", [{k: v for k, v in o.items() if k != "tracks"} for o in outcomes]
    )
    plot_all(summary, outcomes, args.out)
    print(table(summary))
    modified = f", modified: {' '.join(git['modified'])}" if git["modified"] else ""
    print(f"\nwall time {wall:.0f} s on {where}; outputs in {args.out}")
    print(f"code: commit {git['commit']}{modified}")
    return 0


def _main_clock(args: argparse.Namespace, specs: list[dict[str, Any]]) -> int:
    from accuracy_clocks import aggregate_clocks, clock_table, run_clock

    git = git_state()
    t0 = time.perf_counter()
    print(f"{len(specs)} receiver-clock runs on {args.workers} worker(s)", file=sys.stderr)
    outcomes = list(run_all(run_clock, specs, workers=args.workers,
                            progress=Progress(len(specs)), scheduler=args.scheduler))  # fmt: skip
    outcomes.sort(key=lambda o: (o["spec"]["drones"], o["spec"]["tdoa_sigma_ns"],
                                 o["spec"]["seed"], o["spec"]["method"]))  # fmt: skip
    summary = aggregate_clocks(outcomes, args.clock)
    summary.update(wall_s=time.perf_counter() - t0, workers=args.workers, quick=args.quick, git=git)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"clocks_{args.clock}"
    write_json(args.out / f"{stem}.json", summary)
    write_json(args.out / f"{stem}_runs.json", outcomes)
    text = clock_table(summary)
    (args.out / f"{stem}.md").write_text(text + "\n")
    print(text)
    print(f"\nwall time {summary['wall_s']:.0f} s; outputs in {args.out}")
    print(f"code: commit {git['commit']}")
    return 0


def _main_degenerate(args: argparse.Namespace, specs: list[dict[str, Any]]) -> int:
    git = git_state()
    t0 = time.perf_counter()
    print(f"{len(specs)} degenerate-geometry runs on {args.workers} worker(s)", file=sys.stderr)
    outcomes = list(run_all(run, specs, workers=args.workers, progress=Progress(len(specs))))
    outcomes.sort(key=lambda o: (o["spec"]["preset"], o["spec"]["seed"], o["spec"]["method"]))
    summary = summarise_degenerate(outcomes)
    summary.update(wall_s=time.perf_counter() - t0, workers=args.workers, quick=args.quick, git=git)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "degenerate.json", summary)
    write_json(args.out / "degenerate_runs.json", outcomes)
    plot_degenerate(summary, outcomes, args.out / "degenerate_nees.png")
    text = degenerate_table(summary)
    (args.out / "degenerate.md").write_text(text + "\n")
    print(text)
    print(f"\nwall time {summary['wall_s']:.0f} s; outputs in {args.out}")
    print(f"code: commit {git['commit']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
