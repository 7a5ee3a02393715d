"""Speed of the measurement factors: linearisation cost and solve-time scaling.

Usage::

    python benchmarks/factors.py [--quick] [-o OUTDIR]

Prints two tables and writes ``OUTDIR/factors.json`` and ``OUTDIR/factors.png``:

1. Linearisation cost per measurement of every factor, ``graph.linearize(values)`` called from
   Python on a Python-owned Values (best of several repeats), against GTSAM's C++
   ``RangeFactor3D``. Goal: TDOA within 10x of that baseline.
2. Solve time of 3 drones' pose chains (between factors, one prior per drone) plus a few
   emitters, against the number of TDOA measurements (1k, 4k, 16k; ``--quick``: 1k, 2k, 4k),
   by ``rfgraph.estimation.solver.levenberg_marquardt``, for both TDOA forms: the pseudo-range
    pair (all
   C++, so GTSAM's C++ LM runs it) and the Python ``tdoa_factor`` (Python-driven LM; GTSAM's
   C++ optimizers would copy the whole Values into every callback, see
   ``shared/notes/gtsam-python.md``). Same optimum; the fitted exponent of time vs count
   should be ~1 (linear).
   Each row also has the time of one linear solve (linearise + eliminate in an ordering
   computed beforehand, as an LM iteration does): how the cost of a step grows, apart from
   how many steps a longer drifting flight needs.
3. For reference, GTSAM's own linear solve of a C++-only pose chain, alone and with 4
   landmarks ranged all along it (4k, 16k, 64k poses): whether superlinear growth in 2. comes
   from GTSAM's elimination itself, split into the COLAMD ordering, the solve in a given COLAMD
   ordering, and the solve in a nested-dissection ordering (METIS without the landmarks,
   landmarks last).
4. The whole batch smoother, ``rfgraph.smooth``, on the ``default`` preset flown for ~1k, 4k
   and 16k TDOA measurements (125, 500, 2000 s; ``--quick``: 30, 60, 120 s): the solve time
   a user meets, split into assembly with the growing-horizon windows, the final solve and the
   covariances, each with its fitted exponent. Unlike 2. it does not start one LM from dead
   reckoning over the whole flight: the windows correct the drift as the flight grows.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, X

from rfgraph.estimation.solver import elimination_ordering, levenberg_marquardt
from rfgraph.factors import (
    altitude_factor,
    peer_range_factor,
    range_factor,
    tdoa_factor,
    tdoa_offset_initial,
    tdoa_pairs_factor,
    tdoa_pseudorange_factors,
)

N_DRONES = 3
N_EMITTERS = 4
SIGMA_TDOA_M = 0.3
ARM = np.array([0.1, 0.0, -0.05])


def _pose_key(drone: int, step: int) -> int:
    return X(drone * 1_000_000 + step)


def _truth(n_steps: int, rng: np.random.Generator) -> tuple[gtsam.Values, np.ndarray]:
    """Three drones on circles 0.1 s apart, four emitters around them."""
    values = gtsam.Values()
    for d in range(N_DRONES):
        for s in range(n_steps):
            a = 0.02 * s + 2 * math.pi * d / N_DRONES
            rot = gtsam.Rot3.Ypr(a + math.pi / 2, 0.05 * math.sin(a), 0.0)
            t = np.array([60 * math.cos(a), 60 * math.sin(a), 20.0 + 5 * d])
            values.insert(_pose_key(d, s), gtsam.Pose3(rot, t))
    emitters = rng.uniform([-300, -300, 0], [300, 300, 10], size=(N_EMITTERS, 3))
    for j, e in enumerate(emitters):
        values.insert(L(j), e)
    return values, emitters


# --- 1. linearisation cost ---------------------------------------------------------------------


def _per_measurement_us(
    build: Callable[[], gtsam.NonlinearFactorGraph], values, n_meas: int, reps: int
) -> float:
    """Best time of ``build().linearize(values)`` per measurement, µs, the graph built anew
    for every repeat (outside the timer): the memoised Python factors
    (``rfgraph.factors.LINEARISATION_MEMO``) would otherwise return their first
    linearisation, and the model would not be measured."""
    build().linearize(values)  # warm up
    best = math.inf
    for _ in range(reps):
        graph = build()
        t0 = time.perf_counter()
        graph.linearize(values)
        best = min(best, time.perf_counter() - t0)
    return best / n_meas * 1e6


def _family(values, n_steps: int, add: Callable[[gtsam.NonlinearFactorGraph, int], int]):
    g = gtsam.NonlinearFactorGraph()
    count = sum(add(g, s) for s in range(n_steps))
    return g, count


def linearisation_table(n_steps: int, reps: int) -> list[dict]:
    """µs per measurement of each factor family, all on one Values."""
    rng = np.random.default_rng(1)
    values, emitters = _truth(n_steps, rng)
    for s in range(n_steps):  # nuisance offsets of the pseudo-range formulation (see below)
        values.insert(B(s), 0.0)
    unit = gtsam.noiseModel.Isotropic.Sigma(1, SIGMA_TDOA_M)
    k0, k1, k2 = (lambda s, d=d: _pose_key(d, s) for d in range(3))

    def emitter(s):
        return L(s % N_EMITTERS)

    def add_one(build):
        def add(g, s):
            g.add(build(s))
            return 1

        return add

    def pseudo_range_pair(g, s):
        # TDOA as two C++ range-plus-offset factors sharing a free offset b (what the
        # estimators use): minimising over b gives exactly the pair residual's cost.
        g.push_back(tdoa_pseudorange_factors(k0(s), k1(s), emitter(s), B(s), 1.0, SIGMA_TDOA_M))
        return 1

    def pseudo_range_arms(g, s):
        g.push_back(
            tdoa_pseudorange_factors(
                k0(s), k1(s), emitter(s), B(s), 1.0, SIGMA_TDOA_M, body_t_antenna=ARM
            )
        )
        return 1

    def emission(g, s):
        pairs = [(k0(s), k1(s)), (k0(s), k2(s))]
        g.add(tdoa_pairs_factor(pairs, emitter(s), [1.0, 2.0], SIGMA_TDOA_M))
        return 2

    families = {
        "RangeFactor3D (C++ baseline)": add_one(
            lambda s: gtsam.RangeFactor3D(k0(s), emitter(s), 100.0, unit)
        ),
        "range_factor, lever arm (C++)": add_one(
            lambda s: range_factor(k0(s), emitter(s), 100.0, 0.3, body_t_antenna=ARM)
        ),
        "range_factor native=False (Python)": add_one(
            lambda s: range_factor(k0(s), emitter(s), 100.0, 0.3, native=False)
        ),
        "tdoa_factor (Python, per pair)": add_one(
            lambda s: tdoa_factor(k0(s), k1(s), emitter(s), 1.0, SIGMA_TDOA_M)
        ),
        "tdoa_factor, lever arms (Python)": add_one(
            lambda s: tdoa_factor(k0(s), k1(s), emitter(s), 1.0, SIGMA_TDOA_M, body_t_antenna=ARM)
        ),
        "tdoa_pairs_factor n=2 (Python)": emission,
        "tdoa_pseudorange_factors (C++ x 2)": pseudo_range_pair,
        "tdoa_pseudorange_factors, lever arms": pseudo_range_arms,
        "peer_range_factor (C++)": add_one(lambda s: peer_range_factor(k0(s), k1(s), 5.0, 0.1)),
        "peer_range_factor, 2 arms (Python)": add_one(
            lambda s: peer_range_factor(k0(s), k1(s), 5.0, 0.1, body_t_antenna=ARM)
        ),
        "altitude_factor (C++)": add_one(lambda s: altitude_factor(k0(s), 20.0, 0.5)),
        "altitude_factor native=False (Python)": add_one(
            lambda s: altitude_factor(k0(s), 20.0, 0.5, native=False)
        ),
    }
    rows = []
    for name, add in families.items():
        _, count = _family(values, n_steps, add)
        us = _per_measurement_us(
            lambda add=add: _family(values, n_steps, add)[0], values, count, reps
        )
        rows.append({"factor": name, "us_per_measurement": us})
    # The baseline is measured first and last (best of both): the first graph of a run can
    # pay for warming caches that the others do not.
    first = next(iter(families.values()))
    _, count = _family(values, n_steps, first)
    rows[0]["us_per_measurement"] = min(
        rows[0]["us_per_measurement"],
        _per_measurement_us(lambda: _family(values, n_steps, first)[0], values, count, reps),
    )
    base = rows[0]["us_per_measurement"]
    for row in rows:
        row["x_cpp_range"] = row["us_per_measurement"] / base
    return rows


# --- 2. solve-time scaling ---------------------------------------------------------------------


def _scaling_problem(n_meas: int, rng: np.random.Generator, form: str = "pseudorange"):
    """Graph and perturbed initial values with ``n_meas`` TDOA pairs (3 per time step), TDOA
    as ``tdoa_pseudorange_factors`` (form "pseudorange") or ``tdoa_factor`` ("python")."""
    n_steps = math.ceil(n_meas / 3)
    truth, emitters = _truth(n_steps, rng)
    graph = gtsam.NonlinearFactorGraph()
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01] * 3 + [0.05] * 3))
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01] * 3 + [0.1] * 3))
    emitter_prior = gtsam.noiseModel.Isotropic.Sigma(3, 100.0)
    initial = gtsam.Values()
    for d in range(N_DRONES):
        graph.add(gtsam.PriorFactorPose3(_pose_key(d, 0), truth.atPose3(_pose_key(d, 0)), prior))
        drift = gtsam.Pose3()
        for s in range(n_steps):
            pose = truth.atPose3(_pose_key(d, s))
            if s:
                prev = truth.atPose3(_pose_key(d, s - 1))
                graph.add(
                    gtsam.BetweenFactorPose3(
                        _pose_key(d, s - 1), _pose_key(d, s), prev.between(pose), odo
                    )
                )
                drift = drift.compose(gtsam.Pose3.Expmap(rng.normal(0, [0.002] * 3 + [0.01] * 3)))
            initial.insert(_pose_key(d, s), pose.compose(drift))
    for j, e in enumerate(emitters):
        graph.add(gtsam.PriorFactorPoint3(L(j), e + rng.normal(0, 30.0, 3), emitter_prior))
        initial.insert(L(j), e + rng.normal(0, 10.0, 3))
    pairs = [(0, 1), (0, 2), (1, 2)]
    for m in range(n_meas):
        s, (a, b) = m // 3, pairs[m % 3]
        j = s % N_EMITTERS
        pa = truth.atPose3(_pose_key(a, s)).translation()
        pb = truth.atPose3(_pose_key(b, s)).translation()
        tdoa = np.linalg.norm(emitters[j] - pa) - np.linalg.norm(emitters[j] - pb)
        tdoa += rng.normal(0, SIGMA_TDOA_M)
        ka, kb = _pose_key(a, s), _pose_key(b, s)
        if form == "python":
            graph.add(tdoa_factor(ka, kb, L(j), tdoa, SIGMA_TDOA_M))
            continue
        graph.push_back(tdoa_pseudorange_factors(ka, kb, L(j), B(m), tdoa, SIGMA_TDOA_M))
        e0 = initial.atPoint3(L(j))
        da = np.linalg.norm(e0 - initial.atPose3(ka).translation())
        db = np.linalg.norm(e0 - initial.atPose3(kb).translation())
        initial.insert(B(m), tdoa_offset_initial(da, db, tdoa))
    return graph, initial


FORMS = {
    "pseudorange": "tdoa_pseudorange_factors, rfgraph's LM (GTSAM C++ LM: no Python factor)",
    "python": "tdoa_factor (Python CustomFactor), rfgraph's Python-driven LM",
}


def _linear_solve_s(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, reps: int) -> float:
    """One Gauss-Newton step as LM takes it (best of ``reps``): linearise, eliminate in an
    ordering computed once beforehand (as GTSAM's LM does), back-substitute."""
    ordering = gtsam.Ordering.ColamdNonlinearFactorGraph(graph)
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        graph.linearize(values).optimize(ordering)
        best = min(best, time.perf_counter() - t0)
    return best


def scaling_series(counts: list[int], form: str, reps: int = 3) -> dict:
    """Solve time (s) per TDOA count, the time of one linear solve, and the fitted exponents
    of both against the count."""
    rows = []
    for n in counts:
        graph, initial = _scaling_problem(n, np.random.default_rng(n), form)
        t0 = time.perf_counter()
        out = levenberg_marquardt(graph, initial)
        seconds = time.perf_counter() - t0
        step_s = _linear_solve_s(graph, out.values, reps)
        rows.append(
            {
                "tdoa_measurements": n,
                "seconds": seconds,
                "iterations": out.iterations,
                "seconds_per_iteration": seconds / max(out.iterations, 1),
                "seconds_per_linear_solve": step_s,
                "final_error": out.final_error,
                "initial_error": out.initial_error,
            }
        )
    x = np.log([r["tdoa_measurements"] for r in rows])
    exponent = float(np.polyfit(x, np.log([r["seconds"] for r in rows]), 1)[0])
    exponent_it = float(np.polyfit(x, np.log([r["seconds_per_iteration"] for r in rows]), 1)[0])
    exponent_solve = float(
        np.polyfit(x, np.log([r["seconds_per_linear_solve"] for r in rows]), 1)[0]
    )
    return {
        "form": FORMS[form],
        "rows": rows,
        "exponent": exponent,
        "exponent_per_iteration": exponent_it,
        "exponent_per_linear_solve": exponent_solve,
    }


# --- 3. GTSAM's own elimination, for reference -------------------------------------------------


def _chain(n_poses: int, landmarks: int) -> gtsam.GaussianFactorGraph:
    """A C++-only pose chain, each pose ranged to one of ``landmarks`` landmarks (round
    robin), linearised: what elimination costs without any rfgraph code."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3] * 3 + [0.1] * 3))
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), odo))
    step = gtsam.Pose3(gtsam.Rot3.Yaw(0.01), np.array([1.0, 0.0, 0.0]))
    pose = gtsam.Pose3()
    for i in range(n_poses):
        values.insert(X(i), pose)
        if i:
            graph.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), step, odo))
        if landmarks:
            graph.add(gtsam.RangeFactor3D(X(i), L(i % landmarks), 100.0, _UNIT_RANGE))
        pose = pose.compose(step)
    for j in range(landmarks):
        where = np.array([50.0 * j, 100.0, 0.0])
        values.insert(L(j), where)
        graph.add(gtsam.PriorFactorPoint3(L(j), where, gtsam.noiseModel.Isotropic.Sigma(3, 100)))
    return graph.linearize(values)


_UNIT_RANGE = gtsam.noiseModel.Isotropic.Sigma(1, 1.0)


def _nested_dissection(gfg: gtsam.GaussianFactorGraph) -> gtsam.Ordering:
    """rfgraph's nested-dissection order (METIS without the landmarks, landmarks last: a
    flight cut into time slices, an elimination tree of logarithmic depth) at any size."""
    return elimination_ordering(gfg, 0, lambda k: gtsam.Symbol(k).chr() == ord("l"))


def _best_s(run: Callable[[], object], reps: int) -> float:
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return best


def elimination_baseline(sizes: list[int], reps: int) -> dict:
    """Linear solve time (best of ``reps``) of a pose chain alone and with 4 landmarks seen
    all along it: shows whether a superlinear solve comes from GTSAM's elimination itself.

    ``gfg.optimize()`` runs COLAMD on every call; the chain with landmarks is also solved in
    a COLAMD ordering computed beforehand (what an LM iteration pays) and in a nested-
    dissection ordering (also computed beforehand), which separates the ordering, the depth
    of the elimination tree and the numerical work."""
    rows = []
    for n in sizes:
        row: dict[str, float | int] = {"poses": n}
        chain = _chain(n, 0)
        row["chain_s"] = _best_s(chain.optimize, reps)
        gfg = _chain(n, 4)
        row["chain_with_4_landmarks_s"] = _best_s(gfg.optimize, reps)
        t0 = time.perf_counter()
        colamd = gtsam.Ordering.ColamdGaussianFactorGraph(gfg)
        row["colamd_ordering_s"] = time.perf_counter() - t0
        row["landmarks_colamd_given_s"] = _best_s(lambda g=gfg, o=colamd: g.optimize(o), reps)
        t0 = time.perf_counter()
        nested = _nested_dissection(gfg)
        row["nested_dissection_ordering_s"] = time.perf_counter() - t0
        row["landmarks_nested_dissection_given_s"] = _best_s(
            lambda g=gfg, o=nested: g.optimize(o), reps
        )
        rows.append(row)
    x = np.log([r["poses"] for r in rows])

    def fit(name: str) -> float:
        return float(np.polyfit(x, np.log([r[name] for r in rows]), 1)[0])

    return {
        "rows": rows,
        "exponent_chain": fit("chain_s"),
        "exponent_with_landmarks": fit("chain_with_4_landmarks_s"),
        "exponent_colamd_ordering": fit("colamd_ordering_s"),
        "exponent_landmarks_colamd_given": fit("landmarks_colamd_given_s"),
        "exponent_landmarks_nested_dissection_given": fit("landmarks_nested_dissection_given_s"),
    }


# --- 4. the whole batch smoother on simulated flights -----------------------------------------

TDOA_PER_S = 8
"""TDOA pairs a second of the ``default`` preset (4 emitters at 1 Hz, heard by 3 drones, two
independent pairs each)."""


def _fit(x: list[float], y: list[float]) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def pipeline_series(tdoa_counts: list[int], seed: int = 1) -> dict:
    """``rfgraph.smooth`` (assembly, growing-horizon windows with emitter placement, final
    solve, covariances: what ``rfgraph solve`` runs) on the ``default`` preset flown long
    enough for each TDOA count (8 a second; odometry, barometer and peer ranges grow with it):
    the solve time a user meets, against the TDOA count."""
    from rfgraph.datasets import preset, simulate
    from rfgraph.estimation.batch import smooth
    from rfgraph.model import Tdoa, Truth

    rows = []
    for n in tdoa_counts:
        flight = simulate(preset("default", seed=seed, duration=n / TDOA_PER_S))
        records = [r for r in flight.records if not isinstance(r, Truth)]
        t0 = time.perf_counter()
        result = smooth(records)
        seconds = time.perf_counter() - t0
        t = result.timing_s
        rows.append(
            {
                "tdoa_measurements": sum(isinstance(r, Tdoa) for r in records),
                "records": len(records),
                "flight_s": n / TDOA_PER_S,
                "seconds": seconds,
                "assembly_and_windows_s": t["windows_s"],
                "final_solve_s": t["final_solve_s"],
                "covariance_s": t["covariance_s"],
                "final_iterations": result.solver.iterations,
                "status": result.solver.status,
                "emitters_ok": sum(e.status == "ok" for e in result.emitters.values()),
            }
        )
    n_meas = [r["tdoa_measurements"] for r in rows]
    return {
        "form": "rfgraph.smooth on the default preset (the whole batch smoother)",
        "rows": rows,
        "exponent": _fit(n_meas, [r["seconds"] for r in rows]),
        "exponent_final_solve": _fit(n_meas, [r["final_solve_s"] for r in rows]),
        "exponent_final_solve_per_iteration": _fit(
            n_meas, [r["final_solve_s"] / max(r["final_iterations"], 1) for r in rows]
        ),
    }


# --- output ------------------------------------------------------------------------------------


def _print(lin: list[dict], scaling: dict) -> None:
    print(f"{'factor':40s} {'us/meas':>9s} {'x C++ range':>12s}")
    for r in lin:
        print(f"{r['factor']:40s} {r['us_per_measurement']:9.2f} {r['x_cpp_range']:12.1f}")
    for series in scaling.values():
        print()
        print(series["form"])
        print(
            f"{'TDOA meas':>10s} {'solve s':>9s} {'iters':>6s} {'s/iter':>8s} "
            f"{'s/lin.solve':>11s} {'final error':>12s}"
        )
        for r in series["rows"]:
            print(
                f"{r['tdoa_measurements']:10d} {r['seconds']:9.3f} {r['iterations']:6d} "
                f"{r['seconds_per_iteration']:8.4f} {r['seconds_per_linear_solve']:11.4f} "
                f"{r['final_error']:12.4f}"
            )
        print(
            f"fitted exponent: total time {series['exponent']:.2f}, "
            f"per iteration {series['exponent_per_iteration']:.2f}, "
            f"per linear solve {series['exponent_per_linear_solve']:.2f}"
        )


def _print_baseline(base: dict) -> None:
    print()
    print("GTSAM elimination alone (C++ factors, one linear solve, best of repeats; s)")
    cols = (
        ("chain_s", "chain", "exponent_chain"),
        ("chain_with_4_landmarks_s", "+4 landmarks", "exponent_with_landmarks"),
        ("colamd_ordering_s", "COLAMD order", "exponent_colamd_ordering"),
        ("landmarks_colamd_given_s", "solve, COLAMD given", "exponent_landmarks_colamd_given"),
        (
            "landmarks_nested_dissection_given_s",
            "solve, ND given",
            "exponent_landmarks_nested_dissection_given",
        ),
    )
    print(f"{'poses':>8s} " + " ".join(f"{label:>20s}" for _, label, _ in cols))
    for r in base["rows"]:
        print(f"{r['poses']:8d} " + " ".join(f"{r[name]:20.4f}" for name, _, _ in cols))
    print(f"{'exponent':>8s} " + " ".join(f"{base[e]:20.2f}" for _, _, e in cols))


def _print_pipeline(pipe: dict) -> None:
    print()
    print(pipe["form"])
    print(
        f"{'TDOA meas':>10s} {'flight s':>9s} {'solve s':>8s} {'windows s':>10s} "
        f"{'final s':>8s} {'iters':>6s} {'cov s':>7s} {'emitters':>9s}"
    )
    for r in pipe["rows"]:
        print(
            f"{r['tdoa_measurements']:10d} {r['flight_s']:9.0f} {r['seconds']:8.2f} "
            f"{r['assembly_and_windows_s']:10.2f} {r['final_solve_s']:8.2f} "
            f"{r['final_iterations']:6d} {r['covariance_s']:7.3f} {r['emitters_ok']:9d}"
        )
    print(
        f"fitted exponent: whole smoother {pipe['exponent']:.2f}, final solve "
        f"{pipe['exponent_final_solve']:.2f} (per iteration "
        f"{pipe['exponent_final_solve_per_iteration']:.2f})"
    )


def _plot(lin: list[dict], scaling: dict, path: Path, pipe: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(14, 5))
    names = [r["factor"] for r in lin]
    ax1.barh(names, [r["us_per_measurement"] for r in lin], color="tab:blue")
    ax1.axvline(10 * lin[0]["us_per_measurement"], color="tab:red", ls="--", label="10x C++ range")
    ax1.invert_yaxis()
    ax1.set_xlabel("linearisation cost per measurement (µs)")
    ax1.legend()
    for name, series in scaling.items():
        rows = series["rows"]
        n = np.array([r["tdoa_measurements"] for r in rows], float)
        t = np.array([r["seconds"] for r in rows])
        ax2.loglog(n, t, "o-", label=f"{name} (exponent {series['exponent']:.2f})")
        ax2.loglog(n, t[0] * n / n[0], ":", color="grey")
    if pipe is not None:
        n = np.array([r["tdoa_measurements"] for r in pipe["rows"]], float)
        t = np.array([r["seconds"] for r in pipe["rows"]])
        label = f"rfgraph.smooth, default preset (exponent {pipe['exponent']:.2f})"
        ax2.loglog(n, t, "s-", color="black", label=label)
        ax2.loglog(n, t[0] * n / n[0], ":", color="grey")
    ax2.set_xlabel("TDOA measurements")
    ax2.set_ylabel("solve time (s); dotted: linear")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    parser.add_argument("-o", "--outdir", type=Path, default=Path("benchmarks/out"))
    args = parser.parse_args(argv)
    counts = [1000, 2000, 4000] if args.quick else [1000, 4000, 16000]
    lin = linearisation_table(n_steps=1000 if args.quick else 4000, reps=3 if args.quick else 7)
    scaling = {form: scaling_series(counts, form) for form in FORMS}
    sizes = [2000, 4000, 8000] if args.quick else [4000, 16000, 64000]
    baseline = elimination_baseline(sizes, reps=2 if args.quick else 3)
    flights = [TDOA_PER_S * s for s in ((30, 60, 120) if args.quick else (125, 500, 2000))]
    pipe = pipeline_series(flights)
    _print(lin, scaling)
    _print_baseline(baseline)
    _print_pipeline(pipe)
    args.outdir.mkdir(parents=True, exist_ok=True)
    (args.outdir / "factors.json").write_text(
        json.dumps(
            {
                "linearisation": lin,
                "scaling": scaling,
                "elimination_baseline": baseline,
                "smoother": pipe,
            },
            indent=2,
        )
    )
    _plot(lin, scaling, args.outdir / "factors.png", pipe)
    print(f"wrote {args.outdir / 'factors.json'} and {args.outdir / 'factors.png'}")


if __name__ == "__main__":
    main()
