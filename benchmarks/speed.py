"""Speed of rfgraph: against hand-written GTSAM, against scipy, and how the cost grows.

Usage::

    python benchmarks/speed.py [--quick] -o OUTDIR

Writes ``OUTDIR/speed.json``, ``OUTDIR/speed.png`` (range-only runs, batch cost against flight
length and swarm size) and ``OUTDIR/online_latency.png``; prints a table. Logs go to
``OUTDIR/logs``, solver outputs to ``OUTDIR/runs``.

1. Range-only (``range_only_planar`` preset: wheel odometry + ranges to 4 unknown beacons,
   120 s): ``rfgraph solve`` against ``benchmarks/handwritten_gtsam.py`` (GTSAM C++ factors
   and C++ Levenberg-Marquardt), each a whole process started as a subprocess, alternating
   A B A B after one uncounted warm-up pair; the median of the per-pair wall-time ratios.
   The log is what a robot records: odometry, ranges, altitude, priors, and no Truth (with
   Truth, ``rfgraph solve`` also computes the CRLB, evaluates and plots errors, which the
   script does not; that run is timed too, ``with_truth``). Both optima are compared (beacon
   errors against the simulation's truth, final graph error), and one extra
   ``rfgraph solve`` under cProfile says where its time goes.
2. TDOA window (``benchmarks/scipy_tdoa.py``): ``rfgraph.estimation.solver.levenberg_marquardt`` on
   rfgraph's TDOA factors against ``scipy.optimize.least_squares`` with ``jac_sparsity``,
   same start and relative tolerance; median of alternating runs, and both final costs.
3. Batch cost (``rfgraph.estimation.batch.smooth``, ``default`` preset) against flight length and
   swarm size, and online (iSAM2) per-update latency against time into the flight; fitted
   exponents (least squares on log-log). Each point runs in its own child process, which
   reads the log and times the solve; its peak memory is ``ru_maxrss`` of that child from
   ``os.wait4`` (resident set, whole process: interpreter, GTSAM and the records included),
   and the child also reports its own ``ru_maxrss`` before the solve.
4. Live stream (``--live-only`` runs just this): the online replay's real-time factor with
   ``rfgraph.live`` streaming at ``--speed 0`` to a subscribed viewer, against without.
5. Receiver clocks (``--clock tcxo|ocxo`` runs just this, into ``speed_clock_<class>.json``):
   the online latency on the 10-minute flight whose receivers run on their own clocks (log
   format v1.1), alternated with the same flight on one shared clock.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import pstats
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import scipy_tdoa  # noqa: E402

HANDWRITTEN = HERE / "handwritten_gtsam.py"


@dataclass(frozen=True)
class SpeedConfig:
    """What to run; the defaults are the full benchmark, :data:`QUICK` the quick one."""

    pairs: int = 5
    """Counted (rfgraph, hand-written) pairs of range-only runs (after one warm-up pair)."""
    range_only_s: float = 120.0
    """Range-only flight length, s."""
    window_repeats: int = 5
    """Alternating (rfgraph, scipy) solves of the TDOA window."""
    minutes: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)
    """Flight lengths of the batch-cost curve, min (3 drones)."""
    drones: tuple[int, ...] = (3, 6, 12)
    """Swarm sizes of the batch-cost curve."""
    swarm_minutes: float = 1.0
    """Flight length of the swarm-size curve, min."""
    online_minutes: float = 10.0  # issue 6: flat over a 10-minute flight
    """Flight length replayed through the online estimator, min."""
    scaling_repeats: int = 3
    """Child runs per batch-scaling point; the fastest counts (the machine is shared)."""
    seed: int = 1
    profile: bool = True
    """Run one extra ``rfgraph solve`` under cProfile."""


QUICK = SpeedConfig(
    pairs=3,
    window_repeats=3,
    minutes=(1.0, 2.0, 4.0),
    drones=(3, 6),
    online_minutes=2.0,
    scaling_repeats=2,
)

GOALS = {
    "range_only_ratio_max": 1.5,
    "tdoa_window_ratio_max": 1.0,
    "length_exponent_max": 1.2,
    "online_exponent_max": 0.2,
    "online_realtime_min": 100.0,
    "online_p99_max_ms": 20.0,
    "live_realtime_ratio_min": 0.9,
}
"""rfgraph/hand-written wall time, rfgraph/scipy solve time, batch cost exponent in flight
length, online latency exponent in time into the flight ("flat": within +-0.2, judged after
the bootstrap in which the lag is held open), online real-time factor and p99 latency over
the whole flight (issue 6: 3 drones, 4 emitters, 10 Hz odometry, 1 Hz emissions)."""


# --- helpers ---------------------------------------------------------------------------------


def fit_exponent(x: Any, y: Any) -> float:
    """Slope of log(y) against log(x) by least squares (y ~ x**slope)."""
    lx, ly = np.log(np.asarray(x, dtype=float)), np.log(np.asarray(y, dtype=float))
    if lx.size < 2 or np.ptp(lx) == 0:
        return math.nan
    return float(np.polyfit(lx, ly, 1)[0])


@dataclass(frozen=True)
class ProcessRun:
    """A finished child process: wall time (s), peak resident set (KiB), stdout."""

    wall_s: float
    maxrss_kib: int
    returncode: int
    stdout: str
    stderr: str


def run_process(cmd: list[str]) -> ProcessRun:
    """Run ``cmd`` to completion; wall time from start to reaping, ``ru_maxrss`` via wait4."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = proc.stdout.read(), proc.stderr.read()  # type: ignore[union-attr]
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    proc.stdout.close()  # type: ignore[union-attr]
    proc.stderr.close()  # type: ignore[union-attr]
    return ProcessRun(wall, int(usage.ru_maxrss), proc.returncode, out, err)


def _checked(run: ProcessRun, what: str) -> ProcessRun:
    if run.returncode != 0:
        tail = run.stderr.strip().splitlines()[-1:] or ["(no stderr)"]
        raise RuntimeError(f"{what} failed with exit code {run.returncode}: {tail[0]}")
    return run


def write_log(name: str, logs: Path, preset_name: str, *, truth: bool = True, **overrides: Any):
    """Simulate a preset into ``logs/name.mcap`` (without its Truth records unless
    ``truth``); returns (path, SimulatedFlight)."""
    from rfgraph.datasets import preset, simulate
    from rfgraph.io import write_log as write_mcap
    from rfgraph.model import Truth

    flight = simulate(preset(preset_name, **overrides))
    path = logs / f"{name}.mcap"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_mcap(path, [r for r in flight.records if truth or not isinstance(r, Truth)])
    return path, flight


# --- 1. range-only: rfgraph solve vs the hand-written GTSAM script ---------------------------


def _rfgraph_cmd(log: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "rfgraph.cli", "solve", str(log), "-o", str(out)]


def _emitters_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        return {
            row["emitter"]: np.array([float(row["x"]), float(row["y"]), float(row["z"])])
            for row in csv.DictReader(f)
            if row["status"] == "ok"
        }


def range_only(cfg: SpeedConfig, work: Path) -> dict[str, Any]:
    sim = {"seed": cfg.seed, "duration": cfg.range_only_s}
    log, flight = write_log("range_only", work / "logs", "range_only_planar", truth=False, **sim)
    log_truth, _ = write_log("range_only_truth", work / "logs", "range_only_planar", **sim)
    out_a, out_b = work / "runs" / "range_only_rfgraph", work / "runs" / "range_only_handwritten"
    out_t = work / "runs" / "range_only_rfgraph_truth"
    a_times, b_times, t_times = [], [], []
    for i in range(cfg.pairs + 1):  # pair 0 warms the file cache and bytecode, not counted
        a = _checked(run_process(_rfgraph_cmd(log, out_a)), "rfgraph solve")
        b = _checked(
            run_process([sys.executable, str(HANDWRITTEN), str(log), "-o", str(out_b)]),
            "handwritten_gtsam.py",
        )
        t = _checked(run_process(_rfgraph_cmd(log_truth, out_t)), "rfgraph solve (Truth)")
        if i:
            a_times.append(a.wall_s)
            b_times.append(b.wall_s)
            t_times.append(t.wall_s)
    hand = json.loads(b.stdout.strip().splitlines()[-1])
    report = json.loads((out_a / "report.json").read_text())
    ours = _emitters_csv(out_a / "emitters.csv")
    truth = flight.base_p_emitter_m
    beacons = {}
    for e in sorted(truth):
        h = np.asarray(hand["emitters"][e]) if e in hand["emitters"] else None
        o = ours.get(e)
        beacons[e] = {
            "rfgraph_error_m": float(np.linalg.norm(o - truth[e])) if o is not None else None,
            "handwritten_error_m": float(np.linalg.norm(h - truth[e])) if h is not None else None,
            "handwritten_start_error_m": float(
                np.linalg.norm(np.asarray(hand["initial_emitters"][e]) - truth[e])
            ),
            "difference_m": float(np.linalg.norm(o - h))
            if o is not None and h is not None
            else None,
        }
    ratios = [x / y for x, y in zip(a_times, b_times, strict=True)]
    out = {
        "log": str(log),
        "records": flight.counts(),
        "rfgraph_wall_s": a_times,
        "handwritten_wall_s": b_times,
        "rfgraph_median_s": statistics.median(a_times),
        "handwritten_median_s": statistics.median(b_times),
        "median_ratio": statistics.median(ratios),
        "with_truth": {
            "log": str(log_truth),
            "rfgraph_wall_s": t_times,
            "rfgraph_median_s": statistics.median(t_times),
            "median_ratio": statistics.median(
                [x / y for x, y in zip(t_times, b_times, strict=True)]
            ),
        },
        "rfgraph_timing_s": report.get("timing", {}),
        "rfgraph_final_error": report["solver"]["final_error"],
        "handwritten_timing_s": hand["timing_s"],
        "handwritten_final_error": hand["final_error"],
        "handwritten_iterations": hand["iterations"],
        "graph": {"factors": hand["factors"], "variables": hand["variables"]},
        "beacons": beacons,
    }
    if cfg.profile:
        out["rfgraph_profile_s"] = profile_solve(log, work)
    return out


PROFILE_TARGETS = (
    ("cli.py", "main", "whole CLI (after interpreter start)"),
    ("io/reader.py", "open_log", "read + decode + validate the log"),
    ("batch.py", "smooth", "batch smoother"),
    ("batch.py", "_solve_window", "  growing-horizon solves (incl. final)"),
    ("init.py", "place_emitter", "    emitter placement"),
    ("solver.py", "levenberg_marquardt", "    LM iterations"),
    ("graph.py", "add", "  graph assembly"),
    ("batch.py", "_gate", "  gating re-solves"),
    ("batch.py", "_observable_marginals", "  covariances"),
    ("pipeline.py", "_crlb_m", "CRLB at the truth (log has Truth)"),
    ("report.py", "write_outputs", "outputs"),
    ("plot.py", "<module>", "  import matplotlib + plot.py"),
    ("plot.py", "plot_top_view", "  top_view.png"),
    ("plot.py", "plot_errors_over_time", "  errors_over_time.png"),
    ("foxglove.py", "write_foxglove_mcap", "  estimate.mcap (Foxglove)"),
    ("metrics.py", "evaluate", "evaluation against Truth"),
)


def profile_solve(log: Path, work: Path) -> dict[str, Any]:
    """One ``rfgraph solve`` under cProfile: cumulative seconds of the main stages."""
    prof = work / "runs" / "range_only.prof"
    cmd = [sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "rfgraph.cli", "solve"]
    run = _checked(run_process([*cmd, str(log), "-o", str(work / "runs" / "profiled")]), "profile")
    stats = pstats.Stats(str(prof)).stats  # type: ignore[attr-defined]
    found: dict[str, float] = {}
    for (path, _line, func), (_cc, _nc, _tt, ct, _callers) in stats.items():
        for suffix, name, label in PROFILE_TARGETS:
            if func == name and path.replace(os.sep, "/").endswith(suffix):
                found[label] = found.get(label, 0.0) + ct
    main_s = found.get(PROFILE_TARGETS[0][2], 0.0)
    return {
        "process_wall_s": run.wall_s,
        "interpreter_and_cli_imports_s": run.wall_s - main_s,
        "stages_s": {label: found[label] for _, _, label in PROFILE_TARGETS if label in found},
        "note": "cProfile slows Python code down; compare stages with each other",
    }


# --- 2. TDOA window: rfgraph.estimation.solver vs scipy least_squares ---------------------


def rfgraph_window_graph(pb: scipy_tdoa.TdoaWindow):
    """The window as a GTSAM graph of C++ pose factors and rfgraph's TDOA factors."""
    import gtsam

    from rfgraph.factors import tdoa_factor

    def X(p: int) -> int:
        return gtsam.symbol("x", int(p))

    def L(m: int) -> int:
        return gtsam.symbol("l", int(m))

    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for p in range(pb.t0.shape[0]):
        values.insert(X(p), gtsam.Pose3(gtsam.Rot3(pb.R0[p]), pb.t0[p]))
    for m in range(pb.e0.shape[0]):
        values.insert(L(m), pb.e0[m])
    i, j, zr, zt, bs = pb.between
    for k in range(i.size):
        z = gtsam.Pose3(gtsam.Rot3(zr[k]), zt[k])
        graph.add(
            gtsam.BetweenFactorPose3(X(i[k]), X(j[k]), z, gtsam.noiseModel.Diagonal.Sigmas(bs[k]))
        )
    q, pr, pt, qs = pb.prior
    for k in range(q.size):
        p = gtsam.Pose3(gtsam.Rot3(pr[k]), pt[k])
        graph.add(gtsam.PriorFactorPose3(X(q[k]), p, gtsam.noiseModel.Diagonal.Sigmas(qs[k])))
    a, b, e, v, s = pb.tdoa
    for k in range(a.size):
        graph.add(tdoa_factor(X(a[k]), X(b[k]), L(e[k]), float(v[k]), float(s[k])))
    return graph, values, [L(m) for m in range(pb.e0.shape[0])]


def solve_rfgraph_window(pb: scipy_tdoa.TdoaWindow) -> dict[str, Any]:
    """Build the graph and solve it with ``rfgraph.estimation.solver.levenberg_marquardt``."""
    from rfgraph.config import SolverParams
    from rfgraph.estimation.solver import levenberg_marquardt

    t0 = time.perf_counter()
    graph, values, ekeys = rfgraph_window_graph(pb)
    t1 = time.perf_counter()
    o = levenberg_marquardt(graph, values, SolverParams())
    t2 = time.perf_counter()
    return {
        "build_s": t1 - t0,
        "solve_s": t2 - t1,
        "status": o.status,
        "iterations": o.iterations,
        "initial_cost": o.initial_error,
        "final_cost": o.final_error,
        "emitters_m": np.array([o.values.atPoint3(k) for k in ekeys]),
    }


def tdoa_window(cfg: SpeedConfig) -> dict[str, Any]:
    from rfgraph.config import SolverParams

    pb = scipy_tdoa.window_problem(seed=cfg.seed)
    ftol = SolverParams().relative_tolerance
    ours, theirs = [], []
    for _ in range(cfg.window_repeats):
        ours.append(solve_rfgraph_window(pb))
        theirs.append(scipy_tdoa.solve_scipy(pb, ftol=ftol))
    o, s = ours[-1], theirs[-1]
    r_med = statistics.median(x["solve_s"] for x in ours)
    s_med = statistics.median(x.seconds for x in theirs)
    return {
        "sizes": pb.sizes,
        "relative_tolerance": ftol,
        "rfgraph_solve_s": [x["solve_s"] for x in ours],
        "rfgraph_build_s": statistics.median(x["build_s"] for x in ours),
        "scipy_solve_s": [x.seconds for x in theirs],
        "rfgraph_median_s": r_med,
        "scipy_median_s": s_med,
        "ratio": r_med / s_med,
        "rfgraph": {k: o[k] for k in ("status", "iterations", "initial_cost", "final_cost")},
        "scipy": {
            "status": s.status,
            "nfev": s.nfev,
            "njev": s.njev,
            "initial_cost": s.initial_cost,
            "final_cost": s.final_cost,
        },
        "cost_relative_difference": abs(o["final_cost"] - s.final_cost)
        / max(o["final_cost"], s.final_cost),
        "emitter_difference_m": float(
            np.max(np.linalg.norm(o["emitters_m"] - s.emitters_m, axis=1))
        ),
    }


# --- 3. scaling: child processes -------------------------------------------------------------


def child_batch(log: str) -> dict[str, Any]:
    """In a child: read the log, smooth it, report timings and memory (JSON on stdout)."""
    import resource

    from rfgraph.estimation.batch import smooth
    from rfgraph.io import open_log

    t0 = time.perf_counter()
    records = list(open_log(log).records())
    t_read = time.perf_counter() - t0
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result = smooth(records)
    return {
        "read_s": t_read,
        "records": len(records),
        "timing_s": dict(result.timing_s),
        "status": result.solver.status,
        "iterations": result.solver.iterations,
        "emitters_ok": sum(e.status == "ok" for e in result.emitters.values()),
        "maxrss_before_solve_kib": rss_before,
    }


def child_online(log: str, update_period_s: float = 1.0) -> dict[str, Any]:
    """In a child: replay the log through OnlineEstimator, one update per second of stamps
    (as ``rfgraph.estimation.online.replay`` does), and report every update's latency."""
    from rfgraph.estimation.online import OnlineEstimator, frozen_heap
    from rfgraph.io import open_log
    from rfgraph.model import Truth

    recs = sorted(
        (r for r in open_log(log).records() if not isinstance(r, Truth)), key=lambda r: r.stamp
    )
    est = OnlineEstimator()
    stamps, placed = [], []
    next_update = recs[0].stamp + update_period_s
    with frozen_heap():
        t0 = time.perf_counter()
        for r in recs:
            if r.stamp > next_update:
                now = est.update()
                stamps.append(r.stamp - recs[0].stamp)
                placed.append(sum(s.status == "ok" for s in now.emitters.values()))
                next_update += update_period_s * math.ceil(
                    (r.stamp - next_update) / update_period_s + 1e-12
                )
            est.add(r)
        wall = time.perf_counter() - t0
    lat = est.counters.latencies_ms
    return {
        "stamps_s": stamps,
        "latency_ms": lat[: len(stamps)],
        "emitters_placed": placed,
        "wall_s": wall,
        "span_s": recs[-1].stamp - recs[0].stamp,
        **_final_statuses(est.finish(), est.result()),
    }


def _final_statuses(final: Any, result: Any) -> dict[str, Any]:
    """How many emitters the final estimate has ok, and the receiver clocks' statuses in the
    result (v1.1 logs only: a v1 log's figures keep their keys). Both after the timed loop."""
    out: dict[str, Any] = {"emitters_ok": sum(s.status == "ok" for s in final.emitters.values())}
    if result.clocks:
        out["clocks"] = {d: c.status for d, c in result.clocks.items()}
    return out


def child_replay(log: str, live: bool) -> dict[str, Any]:
    """In a child: ``rfgraph.estimation.online.replay`` of the log at full speed, or
    ``rfgraph.live.replay_live`` at ``--speed 0`` with a Foxglove client subscribed to every
    topic (in a process of its own, as Foxglove on the same machine would be: a thread of
    this one would take the estimator's GIL, which no real viewer does)."""
    from rfgraph.estimation.online import replay
    from rfgraph.io import open_log

    records = list(open_log(log).records())
    if not live:
        _, stats = replay(records)
        return {"realtime_factor": stats["realtime_factor"], "updates": stats["updates"]}
    import multiprocessing

    from rfgraph.live import LiveStream, replay_live
    from rfgraph.model import Odometry

    drones = sorted({r.drone for r in records if isinstance(r, Odometry)})
    ctx = multiprocessing.get_context("spawn")
    with LiveStream(port=0, drones=drones) as stream:
        received = ctx.Value("l", 0)
        ready, stop = ctx.Event(), ctx.Event()
        viewer = ctx.Process(target=_viewer, args=(stream.port, received, ready, stop), daemon=True)
        viewer.start()
        ready.wait(30.0)
        _, stats = replay_live(records, stream, speed=0.0)
        stop.set()
        viewer.join(10.0)
    return {
        "realtime_factor": stats["realtime_factor"],
        "updates": stats["updates"],
        "messages_received": int(received.value),
    }


def _viewer(port: int, received: Any, ready: Any, stop: Any) -> None:
    """A Foxglove WebSocket client that subscribes to every channel and counts messages."""
    from websockets.sync.client import connect

    subprotocols = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
    with connect(f"ws://127.0.0.1:{port}", subprotocols=subprotocols) as ws:  # type: ignore[arg-type]
        subscribed: set[int] = set()
        ready.set()
        while not stop.is_set():
            try:
                raw = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(raw, str):
                op = json.loads(raw)
                if op["op"] == "advertise":
                    subs = [
                        {"id": c["id"], "channelId": c["id"]}
                        for c in op["channels"]
                        if c["id"] not in subscribed
                    ]
                    subscribed.update(c["id"] for c in op["channels"])
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif raw[0] == 0x01:
                with received.get_lock():
                    received.value += 1


def live_streaming(cfg: SpeedConfig, work: Path, pairs: int = 5) -> dict[str, Any]:
    """Online real-time factor with and without the live stream (issue 26: with >= 90 %
    of without), alternating child processes on the online benchmark's flight; the median of
    the per-pair ratios (on a shared machine single runs vary by 2x)."""
    log, _ = write_log(
        f"online_{cfg.online_minutes:g}min",
        work / "logs",
        "default",
        seed=cfg.seed,
        duration=60.0 * cfg.online_minutes,
    )
    without, with_live, received = [], [], []
    for _ in range(pairs):
        without.append(run_child("replay", log)["realtime_factor"])
        live = run_child("replay-live", log)
        with_live.append(live["realtime_factor"])
        received.append(live["messages_received"])
    ratio = statistics.median(w / o for w, o in zip(with_live, without, strict=True))
    return {
        "realtime_factor_without": without,
        "realtime_factor_with_live": with_live,
        "viewer_messages_received": received,
        "median_ratio": ratio,
    }


def run_child(kind: str, log: Path) -> dict[str, Any]:
    run = _checked(
        run_process([sys.executable, str(Path(__file__).resolve()), "--child", kind, str(log)]),
        f"child {kind} {log.name}",
    )
    out = json.loads(run.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = run.wall_s
    out["maxrss_kib"] = run.maxrss_kib
    return out


def _fastest_batch(log: Path, repeats: int) -> dict[str, Any]:
    runs = [run_child("batch", log) for _ in range(max(repeats, 1))]
    best = min(runs, key=lambda r: r["timing_s"]["wall_s"])
    return {
        **best,
        "all_wall_s": [r["timing_s"]["wall_s"] for r in runs],
        "maxrss_kib": max(r["maxrss_kib"] for r in runs),
    }


def batch_scaling(cfg: SpeedConfig, work: Path) -> dict[str, Any]:
    length = []
    for minutes in cfg.minutes:
        log, _ = write_log(
            f"default_{minutes:g}min",
            work / "logs",
            "default",
            seed=cfg.seed,
            duration=60.0 * minutes,
        )
        length.append({"minutes": minutes, **_fastest_batch(log, cfg.scaling_repeats)})
    swarm = []
    for n in cfg.drones:
        log, _ = write_log(
            f"default_{n}drones",
            work / "logs",
            "default",
            seed=cfg.seed,
            drones=n,
            duration=60.0 * cfg.swarm_minutes,
        )
        swarm.append({"drones": n, **_fastest_batch(log, cfg.scaling_repeats)})
    wall = lambda pts: [p["timing_s"]["wall_s"] for p in pts]  # noqa: E731
    longest = max(length, key=lambda p: p["minutes"])
    return {
        "length": length,
        "swarm": swarm,
        "length_exponent": fit_exponent([p["minutes"] for p in length], wall(length)),
        "length_exponent_final_solve": fit_exponent(
            [p["minutes"] for p in length], [p["timing_s"]["final_solve_s"] for p in length]
        ),
        "swarm_exponent": fit_exponent([p["drones"] for p in swarm], wall(swarm)),
        "swarm_exponent_in_records": fit_exponent([p["records"] for p in swarm], wall(swarm)),
        "peak_memory": {
            "minutes": longest["minutes"],
            "maxrss_mib": longest["maxrss_kib"] / 1024.0,
            "maxrss_before_solve_mib": longest["maxrss_before_solve_kib"] / 1024.0,
            "method": "ru_maxrss of the child process (os.wait4); before-solve from "
            "getrusage(RUSAGE_SELF) in the child after imports and reading the log",
        },
    }


def online_scaling(cfg: SpeedConfig, work: Path, settle_s: float = 10.0, bin_s: float = 10.0):
    """Online latency against time into the flight. The fit starts ``settle_s`` after the
    last emitter was placed, so that it measures growth with time, not with the number of
    emitters in the graph."""
    log, _ = write_log(
        f"online_{cfg.online_minutes:g}min",
        work / "logs",
        "default",
        seed=cfg.seed,
        duration=60.0 * cfg.online_minutes,
    )
    o = run_child("online", log)
    t, lat = np.asarray(o["stamps_s"]), np.asarray(o["latency_ms"])
    placed = np.asarray(o["emitters_placed"])
    all_placed = float(t[np.argmax(placed == placed.max())])
    start = all_placed + settle_s
    edges = np.arange(start, t.max() + bin_s, bin_s)
    centres, medians = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (t >= lo) & (t < hi)
        if sel.any():
            centres.append(0.5 * (lo + hi))
            medians.append(float(np.median(lat[sel])))
    after = lat[t >= start]
    q = max(after.size // 4, 1)
    # The lag is held open until the last emitter has settled (OnlineParams.settle_s after its
    # placement): a bootstrap with a wider window. Flatness (no growth with the flight) is
    # judged after it; the figures over the whole flight are reported too.
    from rfgraph.config import OnlineParams

    steady = all_placed + OnlineParams().settle_s
    sel = [i for i, c in enumerate(centres) if c - 0.5 * bin_s >= steady]
    steady_lat = lat[t >= steady]
    return {
        **o,
        "all_placed_s": all_placed,
        "bin_centres_s": centres,
        "bin_median_ms": medians,
        "exponent": fit_exponent(centres, medians),
        "steady_from_s": steady,
        "steady_exponent": fit_exponent([centres[i] for i in sel], [medians[i] for i in sel]),
        "steady_p99_ms": float(np.percentile(steady_lat, 99)) if steady_lat.size else math.nan,
        "steady_max_ms": float(steady_lat.max()) if steady_lat.size else math.nan,
        "mean_ms": float(lat.mean()),
        "realtime_factor": o["span_s"] / o["wall_s"],
        "first_quarter_p50_ms": float(np.median(after[:q])),
        "last_quarter_p50_ms": float(np.median(after[-q:])),
        "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(lat.max()),
        "fit": f"median latency per {bin_s:g} s bin from {start:.0f} s on (all emitters placed "
        f"at {all_placed:.0f} s), log-log",
    }


def _latency_figures(o: dict[str, Any]) -> dict[str, Any]:
    lat = np.asarray(o["latency_ms"], dtype=float)
    return {
        "realtime_factor": o["span_s"] / o["wall_s"],
        "p99_ms": float(np.percentile(lat, 99)),
        "p50_ms": float(np.median(lat)),
        "max_ms": float(lat.max()),
        "updates": int(lat.size),
        "emitters_ok": o["emitters_ok"],
        "clocks": o.get("clocks", {}),
    }


def online_clock(cfg: SpeedConfig, work: Path, clock: str, pairs: int = 2) -> dict[str, Any]:
    """Online latency with receivers on their own clocks (``--clock``): the 10-minute flight
    with its clocks, alternated with the same flight (preset, seed) on one shared clock, the
    flight the online goals were set on, ``pairs`` times; a refused or failed child is
    recorded with its message. (The clocked log with its clock records stripped is no
    latency baseline: the shared-clock estimator keeps re-trying placements that kilometres
    of clock error defeat; docs/decisions.md.)"""
    from rfgraph.datasets.clocks import clock_class

    name = f"online_{cfg.online_minutes:g}min"
    minutes = cfg.online_minutes
    log, _ = write_log(f"{name}_{clock}", work / "logs", "default", truth=False, seed=cfg.seed,
                       duration=60.0 * minutes, clock=clock_class(clock))  # fmt: skip
    shared, _ = write_log(f"{name}_shared", work / "logs", "default", truth=False,
                          seed=cfg.seed, duration=60.0 * minutes)  # fmt: skip
    runs: dict[str, list[dict[str, Any]]] = {"clocks": [], "shared": []}
    load_start = os.getloadavg()
    for _ in range(max(pairs, 1)):
        for kind, path in (("clocks", log), ("shared", shared)):
            try:
                runs[kind].append(_latency_figures(run_child("online", path)))
            except RuntimeError as exc:  # the estimator refused the log, or crashed
                runs[kind].append({"error": str(exc)})
    out: dict[str, Any] = {"clock": clock, "minutes": cfg.online_minutes, "runs": runs,
                           "load_average": [load_start, os.getloadavg()]}  # fmt: skip
    for kind, rs in runs.items():
        ok = [r for r in rs if "error" not in r]
        out[kind] = {
            "runs_ok": len(ok),
            "realtime_factor": statistics.median(r["realtime_factor"] for r in ok) if ok else None,
            "p99_ms": statistics.median(r["p99_ms"] for r in ok) if ok else None,
            "max_ms": max(r["max_ms"] for r in ok) if ok else None,
            "errors": sorted({r["error"] for r in rs if "error" in r}),
        }
    return out


def clock_lines(res: dict[str, Any]) -> str:
    """The ``--clock`` figures against the online goals, as text."""
    g = GOALS
    lines = [f"online with {res['clock']} clocks, {res['minutes']:g} min (median of the runs)"]
    for kind, label in (("clocks", "clocks estimated"), ("shared", "one shared clock")):
        f = res[kind]
        if f["realtime_factor"] is None:
            lines.append(f"  {label}: no run completed: {'; '.join(f['errors'])}")
            continue
        rt_ok = f["realtime_factor"] >= g["online_realtime_min"]
        p99_ok = f["p99_ms"] <= g["online_p99_max_ms"]
        lines.append(
            f"  {label}: real time / processing time {f['realtime_factor']:.1f}x (goal >= "
            f"{g['online_realtime_min']:g}x {'met' if rt_ok else 'MISSED'}), p99 "
            f"{f['p99_ms']:.1f} ms (goal <= {g['online_p99_max_ms']:g} ms "
            f"{'met' if p99_ok else 'MISSED'}), max {f['max_ms']:.0f} ms"
        )
    return "\n".join(lines)


# --- output ----------------------------------------------------------------------------------


def table(res: dict[str, Any]) -> str:
    ro, tw, bs, on = res["range_only"], res["tdoa_window"], res["batch"], res["online"]
    g = GOALS
    inner_a = ro["rfgraph_timing_s"].get("wall_s", math.nan)
    inner_b = ro["handwritten_timing_s"]["solve"]

    def ok(flag: bool) -> str:
        return "met" if flag else "MISSED"

    lines = [
        f"{'measurement':<46} {'rfgraph':>10} {'baseline':>10} {'ratio':>7}  goal",
        "-" * 90,
        f"{'range-only, whole process (median of ' + str(len(ro['rfgraph_wall_s'])) + ')':<46} "
        f"{ro['rfgraph_median_s']:>9.2f}s {ro['handwritten_median_s']:>9.2f}s "
        f"{ro['median_ratio']:>7.2f}  <= {g['range_only_ratio_max']} "
        f"{ok(ro['median_ratio'] <= g['range_only_ratio_max'])}",
        f"{'  same flight with Truth in the log (+ CRLB, errors)':<46} "
        f"{ro['with_truth']['rfgraph_median_s']:>9.2f}s {'':>10} "
        f"{ro['with_truth']['median_ratio']:>7.2f}",
        f"{'  smooth() / C++ LM solve inside the process':<46} "
        f"{inner_a:>9.2f}s {inner_b:>9.2f}s {inner_a / inner_b:>7.2f}",
        f"{'  final graph error (same optimum?)':<46} {ro['rfgraph_final_error']:>10.2f} "
        f"{ro['handwritten_final_error']:>10.2f}",
        f"{'  max beacon difference rfgraph - hand-written':<46} "
        f"{max(b['difference_m'] or math.nan for b in ro['beacons'].values()):>9.4f}m",
        f"{'TDOA window ' + str(tw['sizes']['unknowns']) + ' unknowns, solve (median)':<46} "
        f"{tw['rfgraph_median_s']:>9.3f}s {tw['scipy_median_s']:>9.3f}s {tw['ratio']:>7.3f}  "
        f"< {g['tdoa_window_ratio_max']} {ok(tw['ratio'] < g['tdoa_window_ratio_max'])}",
        f"{'  final cost (0.5 sum r^2)':<46} {tw['rfgraph']['final_cost']:>10.4f} "
        f"{tw['scipy']['final_cost']:>10.4f}",
    ]
    lines.append("-" * 90)
    lines.append(
        f"{'batch smooth(), 3 drones':<30} {'wall s':>8} {'final s':>8} {'records':>8} "
        f"{'maxrss MiB':>10}"
    )
    for p in bs["length"]:
        lines.append(
            f"{'  ' + format(p['minutes'], 'g') + ' min':<30} "
            f"{p['timing_s']['wall_s']:>8.2f} {p['timing_s']['final_solve_s']:>8.2f} "
            f"{p['records']:>8} {p['maxrss_kib'] / 1024:>10.0f}"
        )
    lines.append(
        f"{'  exponent in flight length':<30} {bs['length_exponent']:>8.2f}   goal <= "
        f"{g['length_exponent_max']} {ok(bs['length_exponent'] <= g['length_exponent_max'])}"
    )
    lines.append(f"{'batch smooth(), ' + format(res['config']['swarm_minutes'], 'g') + ' min':<30}")
    for p in bs["swarm"]:
        lines.append(
            f"{'  ' + str(p['drones']) + ' drones':<30} {p['timing_s']['wall_s']:>8.2f} "
            f"{p['timing_s']['final_solve_s']:>8.2f} {p['records']:>8} "
            f"{p['maxrss_kib'] / 1024:>10.0f}"
        )
    lines.append(
        f"{'  exponent in swarm size':<30} {bs['swarm_exponent']:>8.2f}   "
        f"(in records: {bs['swarm_exponent_in_records']:.2f})"
    )
    pm = bs["peak_memory"]
    lines.append(
        f"peak memory, batch of {pm['minutes']:g} min: {pm['maxrss_mib']:.0f} MiB "
        f"(ru_maxrss; {pm['maxrss_before_solve_mib']:.0f} MiB before the solve)"
    )
    lines.append("-" * 90)
    flat = abs(on["steady_exponent"]) <= g["online_exponent_max"]
    lines.append(
        f"online, {res['config']['online_minutes']:g} min, {len(on['latency_ms'])} updates, "
        f"all emitters in by {on['all_placed_s']:.0f} s, lag held open until "
        f"{on['steady_from_s']:.0f} s"
    )
    lines.append(
        f"  real time / processing time {on['realtime_factor']:.1f}x (mean update "
        f"{on['mean_ms']:.1f} ms)   goal >= {g['online_realtime_min']:g}x "
        f"{ok(on['realtime_factor'] >= g['online_realtime_min'])}"
    )
    lines.append(
        f"  p99 {on['p99_ms']:.1f} ms, max {on['max_ms']:.0f} ms over the flight   goal p99 <= "
        f"{g['online_p99_max_ms']:g} ms {ok(on['p99_ms'] <= g['online_p99_max_ms'])}"
    )
    lines.append(
        f"  from {on['steady_from_s']:.0f} s on: p99 {on['steady_p99_ms']:.1f} ms, max "
        f"{on['steady_max_ms']:.0f} ms; p50 first/last quarter after placement "
        f"{on['first_quarter_p50_ms']:.1f}/{on['last_quarter_p50_ms']:.1f} ms"
    )
    lines.append(
        f"  latency exponent in time into the flight: {on['exponent']:.2f} from "
        f"{on['all_placed_s'] + 10:.0f} s, {on['steady_exponent']:.2f} from "
        f"{on['steady_from_s']:.0f} s   goal flat (|exp| <= {g['online_exponent_max']}) "
        f"{ok(flat)}"
    )
    if "live" in res:
        lines.append(live_line(res["live"]))
    return "\n".join(lines)


def live_line(live: dict[str, Any]) -> str:
    g = GOALS["live_realtime_ratio_min"]
    ratio = live["median_ratio"]
    return (
        f"  with the live stream at --speed 0 (a viewer subscribed): real-time factor "
        f"{statistics.median(live['realtime_factor_with_live']):.1f}x vs "
        f"{statistics.median(live['realtime_factor_without']):.1f}x, ratio {ratio:.2f}   "
        f"goal >= {g:g} {'met' if ratio >= g else 'MISSED'}"
    )


def plot(res: dict[str, Any], outdir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ro, bs, on = res["range_only"], res["batch"], res["online"]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    n = np.arange(1, len(ro["rfgraph_wall_s"]) + 1)
    ax[0].plot(n, ro["rfgraph_wall_s"], "o-", label="rfgraph solve")
    ax[0].plot(n, ro["handwritten_wall_s"], "s-", label="hand-written GTSAM")
    ax[0].set(
        xlabel="run (alternating)",
        ylabel="whole-process wall time (s)",
        title=f"range-only, median ratio {ro['median_ratio']:.2f}",
        ylim=(0, None),
    )
    ax[0].legend()
    for a, key, unit, label in (
        (ax[1], "length", "minutes", "flight length (min)"),
        (ax[2], "swarm", "drones", "drones"),
    ):
        x = np.array([p[unit] for p in bs[key]], dtype=float)
        y = np.array([p["timing_s"]["wall_s"] for p in bs[key]])
        fin = np.array([p["timing_s"]["final_solve_s"] for p in bs[key]])
        k = fit_exponent(x, y)
        a.loglog(x, y, "o-", label=f"smooth() wall, exponent {k:.2f}")
        a.loglog(x, fin, "^--", label="final solve")
        a.loglog(x, y[0] * x / x[0], ":", color="grey", label="linear")
        a.set(xlabel=label, ylabel="s", title=f"batch cost vs {label}")
        a.set_xticks(x, [f"{v:g}" for v in x])
        a.minorticks_off()
        a.legend(fontsize=8)
    fig.tight_layout()
    p1 = outdir / "speed.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    fig, a = plt.subplots(figsize=(7, 4))
    a.semilogy(on["stamps_s"], on["latency_ms"], ".", ms=3, alpha=0.5, label="update")
    a.semilogy(
        on["bin_centres_s"],
        on["bin_median_ms"],
        "o-",
        label=f"median per bin, exponent {on['exponent']:.2f}",
    )
    a.axhline(on["p99_ms"], color="C2", lw=1, label=f"p99 over the flight {on['p99_ms']:.1f} ms")
    goal = GOALS["online_p99_max_ms"]
    a.axhline(goal, color="C3", ls="--", lw=1, label=f"p99 goal {goal:g} ms")
    a.axvspan(0.0, on["steady_from_s"], color="0.9", zorder=0, label="bootstrap: lag held open")
    a.set(
        xlabel="time into the flight (s)",
        ylabel="update latency (ms)",
        title="online (iSAM2) per-update latency",
    )
    a.legend(fontsize=8)
    fig.tight_layout()
    p2 = outdir / "online_latency.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]


def git_state() -> dict[str, Any]:
    """The commit measured and the files of the package that differ from it."""
    root = HERE.parent

    def git(*args: str) -> str:
        try:
            return subprocess.run(
                ["git", *args], cwd=root, capture_output=True, text=True, check=True
            ).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return ""

    dirty = git("status", "--porcelain", "--", "rfgraph", "factors", "datasets")
    return {"commit": git("rev-parse", "--short", "HEAD"), "dirty": dirty.splitlines()}


def run(cfg: SpeedConfig, outdir: Path) -> dict[str, Any]:
    """Run every measurement of ``cfg``; write speed.json and the plots into ``outdir``."""
    outdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res: dict[str, Any] = {
        "config": asdict(cfg),
        "goals": GOALS,
        "cpus": os.cpu_count(),
        "load_average_start": os.getloadavg(),
        "git": git_state(),
    }
    res["range_only"] = range_only(cfg, outdir)
    res["tdoa_window"] = tdoa_window(cfg)
    res["batch"] = batch_scaling(cfg, outdir)
    res["online"] = online_scaling(cfg, outdir)
    res["live"] = live_streaming(cfg, outdir)
    res["load_average_end"] = os.getloadavg()
    res["benchmark_wall_s"] = time.perf_counter() - t0
    res["table"] = table(res)
    (outdir / "speed.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    res["plots"] = [str(p) for p in plot(res, outdir)]
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter flights, fewer repeats")
    ap.add_argument("-o", "--output", type=Path, default=Path("speed-out"))
    ap.add_argument(
        "--live-only",
        action="store_true",
        help="only the online real-time factor with and without the live stream",
    )
    ap.add_argument(
        "--clock",
        choices=("tcxo", "ocxo"),
        help="only the online latency with receivers on their own clocks (of this class), "
        "alternated with the same flight on one shared clock",
    )
    ap.add_argument("--child", nargs=2, metavar=("KIND", "LOG"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        kind, log = args.child
        children = {
            "batch": child_batch,
            "online": child_online,
            "replay": lambda p: child_replay(p, live=False),
            "replay-live": lambda p: child_replay(p, live=True),
        }
        print(json.dumps(children[kind](log)))
        return 0
    if args.clock:
        cfg = QUICK if args.quick else SpeedConfig()
        args.output.mkdir(parents=True, exist_ok=True)
        res = online_clock(cfg, args.output, args.clock)
        res["git"] = git_state()
        path = args.output / f"speed_clock_{args.clock}.json"
        path.write_text(json.dumps(res, indent=2) + "\n")
        print(clock_lines(res))
        return 0
    if args.live_only:
        cfg = QUICK if args.quick else SpeedConfig()
        args.output.mkdir(parents=True, exist_ok=True)
        live = live_streaming(cfg, args.output)
        (args.output / "speed_live.json").write_text(json.dumps(live, indent=2) + "\n")
        print(live_line(live))
        return 0
    res = run(QUICK if args.quick else SpeedConfig(), args.output)
    print(res["table"])
    print(
        f"\nwrote {args.output / 'speed.json'}, "
        + ", ".join(res["plots"])
        + f" in {res['benchmark_wall_s']:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
