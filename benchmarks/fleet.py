"""Fleet benchmark: many logs on 1 and 2 local workers, and the overhead of the Dask path.

Usage::

    python benchmarks/fleet.py [-o benchmarks/results] [--flights 8] [--no-dask]

Simulates ``--flights`` default flights (``rfgraph simulate``, seeds 1..N, 120 s each) and
solves them as one fleet (:func:`rfgraph.fleet.runner.solve_fleet`, batch) on one local worker
process, then on two; then on a Dask ``LocalCluster`` of two single-threaded worker processes
(the cluster path: a scheduler, workers, tasks and rows over TCP). It also times empty tasks
through a local process pool and through the cluster: the per-task overhead of each path.

Goal (issue 23): the fleet on 2 workers in <= 0.6x the time of 1 worker (2 cores).

Writes ``OUT/fleet.json`` (every figure, the machine's load average before and after) and
``OUT/fleet.png``, and prints a summary with what a 10^4-flight study would take on N workers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

GOAL_RATIO = 0.6
"""2 workers must take at most this fraction of the time of 1 worker."""

STUDY_FLIGHTS = 10_000


def simulate_flights(logdir: Path, n: int) -> list[Path]:
    """``n`` default flights (seeds 1..n), kept in ``logdir`` for the next run."""
    from rfgraph.datasets import preset, write_scenario_log

    logdir.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in range(1, n + 1):
        path = logdir / f"default-seed{seed}.mcap"
        if not path.exists():
            write_scenario_log(preset("default", seed=seed), path)
        paths.append(path)
    return paths


def fleet_run(logs: list[Path], outdir: Path, **where: Any) -> dict[str, Any]:
    """One fleet solve; its wall time and the rows' task and solve times."""
    from rfgraph.fleet.runner import solve_fleet

    run = solve_fleet(logs, outdir, **where)
    bad = [f"{r.outdir}: {r.error}" for r in run.errors]
    cpu_s = [r.cpu_s or 0.0 for r in run.rows]
    return {
        "wall_s": run.wall_s,
        "task_s": [r.task_s for r in run.rows],
        "solve_s": [r.solve_s for r in run.rows],
        "cpu_s": cpu_s,
        "cores_used": sum(cpu_s) / run.wall_s,  # what the machine gave the fleet, on average
        "errors": bad,
    }


def _noop(i: int) -> int:
    return i


def _nap(seconds: float) -> None:
    time.sleep(seconds)


def task_overhead(executor: Any, n: int) -> dict[str, float]:
    """Seconds per empty task: one at a time (latency) and all at once (throughput)."""
    for f in [executor.submit(_nap, 0.5) for _ in range(4)]:  # every worker up and warm
        f.result()
    t0 = time.perf_counter()
    for i in range(n):
        executor.submit(_noop, i).result()
    latency = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    futures = [executor.submit(_noop, i) for i in range(n)]
    for f in futures:
        f.result()
    throughput = (time.perf_counter() - t0) / n
    return {"latency_s": latency, "amortised_s": throughput, "tasks": n}


def local_overhead(n: int) -> dict[str, float]:
    from rfgraph.fleet.executor import open_executor

    with open_executor(workers=2) as executor:
        return task_overhead(executor, n)


def dask_runs(logs: list[Path], outdir: Path, n_noop: int) -> dict[str, Any]:
    """The fleet and the empty tasks on a LocalCluster of 2 single-threaded processes."""
    from distributed import LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        start_s = time.perf_counter() - t0
        fleet = fleet_run(logs, outdir, scheduler=cluster.scheduler_address)
        from distributed import Client

        with Client(cluster.scheduler_address) as client:
            overhead = task_overhead(client.get_executor(pure=False), n_noop)
    return {"cluster_start_s": start_s, "fleet": fleet, "overhead": overhead}


def load_average() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return None


def study_estimate(
    per_flight_s: float, overhead_s: float, workers: tuple[int, ...]
) -> dict[str, float]:
    """Hours for :data:`STUDY_FLIGHTS` flights on N workers: the flights shared out, plus
    the cluster's per-task overhead (the scheduler handles tasks one after the other)."""
    return {
        str(n): (STUDY_FLIGHTS * per_flight_s / n + STUDY_FLIGHTS * overhead_s) / 3600
        for n in workers
    }


def plot(summary: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = summary["runs"]
    labels = [k for k in ("local-1", "local-2", "dask-2") if k in runs]
    walls = [runs[k]["wall_s"] for k in labels]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = ["tab:gray", "tab:blue", "tab:orange"][: len(labels)]
    bars = ax.bar(labels, walls, color=colours)
    for bar, wall in zip(bars, walls, strict=True):
        ax.text(bar.get_x() + bar.get_width() / 2, wall, f"{wall:.1f} s", ha="center",
                va="bottom")  # fmt: skip
    goal = GOAL_RATIO * runs["local-1"]["wall_s"]
    ax.axhline(goal, color="k", ls="--", lw=1, label=f"goal for 2 workers ({GOAL_RATIO}x)")
    ax.set_ylabel("wall time [s]")
    ax.set_title(f"{summary['flights']} default flights, batch (load {summary['load_before']})")
    ax.legend(fontsize="small")
    for k, colour in zip(labels, colours, strict=True):
        bx.plot(sorted(runs[k]["task_s"]), "o-", color=colour, label=k)
    bx.set_xlabel("flight (sorted)")
    bx.set_ylabel("task time: read + solve + outputs [s]")
    bx.set_title("Per-flight task time")
    bx.grid(True, alpha=0.3)
    bx.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("benchmarks/results"))
    ap.add_argument("--flights", type=int, default=8, help="default flights (default 8)")
    ap.add_argument("--logs", type=Path, help="keep the simulated logs here (default: temp)")
    ap.add_argument("--noop-tasks", type=int, default=200, help="empty tasks per overhead run")
    ap.add_argument("--no-dask", action="store_true", help="local workers only")
    args = ap.parse_args(argv)

    summary: dict[str, Any] = {"flights": args.flights, "load_before": load_average()}
    with tempfile.TemporaryDirectory() as tmp:
        logs = simulate_flights(args.logs or Path(tmp) / "logs", args.flights)
        runs: dict[str, Any] = {}
        for workers in (1, 2):
            print(f"{args.flights} flights on {workers} local worker(s) ...", file=sys.stderr)
            runs[f"local-{workers}"] = fleet_run(logs, Path(tmp) / f"l{workers}", workers=workers)
        summary["overhead"] = {"local": local_overhead(args.noop_tasks)}
        if not args.no_dask:
            print(f"{args.flights} flights on a Dask LocalCluster (2 workers) ...", file=sys.stderr)
            dask = dask_runs(logs, Path(tmp) / "d2", args.noop_tasks)
            runs["dask-2"] = dask["fleet"]
            summary["overhead"]["dask"] = dask["overhead"]
            summary["dask_cluster_start_s"] = dask["cluster_start_s"]
    summary["runs"] = runs
    summary["load_after"] = load_average()
    one, two = runs["local-1"]["wall_s"], runs["local-2"]["wall_s"]
    per_flight = one / args.flights
    summary["per_flight_s"] = per_flight
    summary["ratio_2_vs_1"] = two / one
    summary["goal"] = {"value": two / one, "op": "<=", "target": GOAL_RATIO,
                       "met": two / one <= GOAL_RATIO}  # fmt: skip
    cluster_overhead = summary["overhead"].get("dask", summary["overhead"]["local"])
    # A flight's CPU time is what it costs on a core of its own, whatever the load was.
    summary["per_flight_cpu_s"] = _mean(runs["local-1"]["cpu_s"])
    summary["study_hours"] = study_estimate(
        summary["per_flight_cpu_s"], cluster_overhead["amortised_s"], (1, 2, 8, 32, 128)
    )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fleet.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot(summary, args.out / "fleet.png")

    for name, r in runs.items():
        extra = f"; errors: {r['errors']}" if r["errors"] else ""
        print(f"{name:>8}: {r['wall_s']:6.1f} s wall, mean task {_mean(r['task_s']):.2f} s "
              f"(CPU {_mean(r['cpu_s']):.2f} s), mean solve {_mean(r['solve_s']):.2f} s, "
              f"{r['cores_used']:.2f} cores used{extra}")  # fmt: skip
    print(f"2 vs 1 local workers: {two / one:.2f}x (goal <= {GOAL_RATIO}x: "
          f"{'met' if two / one <= GOAL_RATIO else 'NOT met'})")  # fmt: skip
    print(f"cost per flight (1 worker, end to end): {per_flight:.2f} s wall, "
          f"{_mean(runs['local-1']['cpu_s']):.2f} s CPU")  # fmt: skip
    for where, o in summary["overhead"].items():
        print(f"per-task overhead, {where}: {1e3 * o['latency_s']:.2f} ms one at a time, "
              f"{1e3 * o['amortised_s']:.2f} ms amortised")  # fmt: skip
    hours = ", ".join(f"{n}: {h:.2f} h" for n, h in summary["study_hours"].items())
    print(f"{STUDY_FLIGHTS} flights on N dedicated cores (CPU per flight + overhead): {hours}")
    print(f"load average before {summary['load_before']}, after {summary['load_after']}")
    print(f"wrote {args.out / 'fleet.json'} and {args.out / 'fleet.png'}")
    return 0


def _mean(values: list[float | None]) -> float:
    kept = [v for v in values if v is not None]
    return sum(kept) / len(kept) if kept else float("nan")


if __name__ == "__main__":
    sys.exit(main())
