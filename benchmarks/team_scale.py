"""Team scale (issue 25): what a team of N drones costs, batch and online, and where it goes.

Usage::

    python benchmarks/team_scale.py [--drones 24] [--minutes 10] [--paths batch,online]
        [--profile] [-o OUTDIR] [--work DIR]

The flight is the issue's: N drones on loops around the base (``loop_team``), 4 ground
emitters, TDOA between consecutive drones at 1 Hz per emitter, a UWB network of 2N two-way
ranges a second over a TDMA ring of neighbour pairs, 10 Hz odometry, a 1 Hz barometer, a
PosePrior per drone and the emitters' Truth (for the errors; no drone Truth, which a team does
not log). It is simulated with :class:`rfgraph.datasets.TeamSchedule` and written with
:class:`rfgraph.io.LogWriter` in stamp order, as a logger would.

Each path runs ``rfgraph solve`` (``--online`` for online) in a child process: whole-process
wall time, peak resident set of the process (``ru_maxrss`` from ``wait4``) and the peak of the
whole process tree (the output worker is a forked process) sampled from ``/proc``. Inside
the child, hooks around the stages (reading, estimating, outputs) record the wall time and
the resident set after each stage, so the memory can be attributed. report.json gives the
timing breakdown, the emitter errors and, online, update latency and real-time factor.
``--profile`` runs each path once more under cProfile and tracemalloc: it prints and keeps
(``team_scale.json``, and the ``.prof`` dump in the work directory for ``snakeviz`` or
``pstats``) the top functions by cumulative and by self time, the Python allocation peak and
the lines holding the most memory at the end of the stage whose traced memory was largest.
Both tools slow Python (not C++) down: read shares, not seconds.

Prints a table; writes ``OUTDIR/team_scale.json`` and, for several sizes (``--drones
6,12,24,48``), ``OUTDIR/team_scale.png`` (time and memory against drones).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import resource
import subprocess
import sys
import threading
import time
import tracemalloc
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from common import write_json  # noqa: E402

EMITTERS = 4
RANGES_PER_DRONE_HZ = 2.0
TOP_FUNCTIONS = 25
"""Functions kept per profile list (cumulative, self)."""
TOP_PRINTED = 12
"""Of which printed."""
TOP_ALLOCATIONS = 20
"""Source lines kept from the tracemalloc snapshot."""

STAGES = (  # (label, module, function): hooked in the child, in call order
    ("read", "rfgraph.io.reader", "open_log"),
    ("batch", "rfgraph.estimation.batch", "smooth"),
    ("online", "rfgraph.estimation.online", "replay"),
    ("crlb", "rfgraph.pipeline", "_crlb_m"),
    ("evaluate", "rfgraph.evaluation.metrics", "evaluate"),
    ("outputs", "rfgraph.outputs.report", "write_outputs"),
)
"""Stages timed in the child; a function that moved (the restructuring) is skipped."""


# --- the flight ------------------------------------------------------------------------------


def team_scenario(drones: int, minutes: float, seed: int = 1) -> Any:
    """The issue's team flight as a scenario."""
    from rfgraph.datasets import Scenario, SensorRates, SensorSet, TeamSchedule, loop_team
    from rfgraph.datasets.scenario import EmitterField

    return Scenario(
        drones=loop_team(drones),
        emitters=EmitterField(count=EMITTERS),
        rates=SensorRates(odometry_hz=10.0, emission_hz=1.0, altitude_hz=1.0),
        sensors=SensorSet(tdoa=True, peer_ranges=True, altitude=True, truth=True),
        schedule=TeamSchedule(
            ranges_per_drone_hz=RANGES_PER_DRONE_HZ, neighbours=2, tdoa_pairing="chain"
        ),
        duration_s=minutes * 60.0,
        seed=seed,
    )


def write_team_log(path: Path, drones: int, minutes: float, seed: int = 1) -> dict[str, int]:
    """Simulate the team flight and write it to ``path``; returns messages per schema."""
    from rfgraph.datasets import simulate
    from rfgraph.io import LogWriter
    from rfgraph.model import Truth

    flight = simulate(team_scenario(drones, minutes, seed))
    counts: dict[str, int] = {}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".partial")
    with LogWriter(tmp, chunk_size=1024 * 1024) as writer:
        for r in flight.records:
            if isinstance(r, Truth) and r.drone is not None:
                continue
            writer.write(r)
            counts[r.SCHEMA] = counts.get(r.SCHEMA, 0) + 1
    tmp.replace(path)
    path.with_suffix(".counts.json").write_text(json.dumps(counts))
    return counts


def team_log(work: Path, drones: int, minutes: float, seed: int = 1) -> tuple[Path, dict]:
    """The log of one size, written once per work directory."""
    path = work / "logs" / f"team_{drones}d_{minutes:g}min_s{seed}.mcap"
    counts_path = path.with_suffix(".counts.json")
    if path.is_file() and counts_path.is_file():
        return path, json.loads(counts_path.read_text())
    return path, write_team_log(path, drones, minutes, seed)


# --- the child: rfgraph solve with stage hooks -----------------------------------------------


def _rss_kib() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)


def _install_hooks(stages: list[dict[str, Any]], memory: dict[str, Any] | None = None) -> None:
    """Wrap each stage to time it; with ``memory`` (tracemalloc running), keep the snapshot
    at the end of the stage with the most traced memory in ``memory["snapshot"]``."""
    import importlib

    for label, module_name, attr in STAGES:
        try:
            module = importlib.import_module(module_name)
            fn = getattr(module, attr)
        except (ImportError, AttributeError):
            continue

        def hooked(*args: Any, _fn: Any = fn, _label: str = label, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            rss0 = _rss_kib()
            try:
                return _fn(*args, **kwargs)
            finally:
                if memory is not None:
                    traced, _ = tracemalloc.get_traced_memory()
                    if traced > memory.get("traced", -1):
                        memory.update(traced=traced, stage=_label)
                        memory["snapshot"] = tracemalloc.take_snapshot()
                stages.append(
                    {
                        "stage": _label,
                        "wall_s": time.perf_counter() - t0,
                        "rss_before_mib": rss0 / 1024,
                        "rss_after_mib": _rss_kib() / 1024,
                        "peak_so_far_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                        / 1024,
                    }
                )

        setattr(module, attr, hooked)
        if label == "read":  # the CLI imports it from the package
            import rfgraph.io

            rfgraph.io.open_log = hooked  # type: ignore[assignment]


def child_main(log: str, outdir: str, online: bool, profile: str | None) -> int:
    """Run ``rfgraph solve`` here with the stage hooks; stages go to ``outdir/stages.json``.
    With ``profile`` (a path), under cProfile (dumped there) and tracemalloc (its top lines
    in ``outdir/memory.json``)."""
    t_start = time.perf_counter()
    import rfgraph.cli

    stages: list[dict[str, Any]] = []
    memory: dict[str, Any] | None = {} if profile else None
    _install_hooks(stages, memory)
    argv = ["solve", log, "-o", outdir] + (["--online"] if online else [])
    if profile:
        tracemalloc.start(1)
        prof = cProfile.Profile()
        code = prof.runcall(rfgraph.cli.main, argv)
        prof.dump_stats(profile)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        Path(outdir, "memory.json").write_text(json.dumps(_memory_summary(memory or {}, peak)))
    else:
        code = rfgraph.cli.main(argv)
    Path(outdir, "stages.json").write_text(
        json.dumps({"stages": stages, "child_wall_s": time.perf_counter() - t_start})
    )
    return int(code or 0)


def _short(path: str) -> str:
    for cut in ("site-packages/", "wt-scale/", "main/"):
        path = path.split(cut)[-1]
    return path


def _memory_summary(memory: dict[str, Any], peak_bytes: int) -> dict[str, Any]:
    """tracemalloc's peak and the lines holding the most at the fullest stage's end."""
    out: dict[str, Any] = {"python_peak_mib": peak_bytes / 2**20, "top_lines": []}
    snapshot = memory.get("snapshot")
    if snapshot is None:
        return out
    out["stage"] = memory["stage"]
    out["traced_mib"] = memory["traced"] / 2**20
    for stat in snapshot.statistics("lineno")[:TOP_ALLOCATIONS]:
        frame = stat.traceback[0]
        out["top_lines"].append(
            {
                "line": f"{_short(frame.filename)}:{frame.lineno}",
                "mib": stat.size / 2**20,
                "blocks": stat.count,
            }
        )
    return out


# --- the parent: children, tree memory, profiles -----------------------------------------------


def _tree_rss_kib(root: int) -> int:
    """Resident set of ``root`` and its descendants, KiB (from /proc)."""
    parent: dict[int, int] = {}
    rss: dict[int, int] = {}
    page_kib = os.sysconf("SC_PAGE_SIZE") // 1024
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as f:
                stat = f.read()
            with open(f"/proc/{name}/statm") as f:
                pages = int(f.read().split()[1])
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2 :].split()
        parent[int(name)] = int(fields[1])
        rss[int(name)] = pages * page_kib
    total, todo = 0, [root]
    while todo:
        pid = todo.pop()
        total += rss.get(pid, 0)
        todo.extend(p for p, pp in parent.items() if pp == pid)
    return total


def run_child(cmd: list[str], logs: Path, sample_s: float = 0.5) -> dict[str, Any]:
    """Run ``cmd`` (stdout, stderr into ``logs``.out/.err); wall time, ``ru_maxrss`` of the
    process (``wait4``: the largest of it and its waited-for children, not their sum) and the
    peak of the whole tree's resident set, sampled."""
    logs.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(f"{logs}.out", "w") as out, open(f"{logs}.err", "w") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err)
        peak = [0]
        done = threading.Event()

        def sample() -> None:
            while not done.wait(sample_s):
                peak[0] = max(peak[0], _tree_rss_kib(proc.pid))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        done.set()
        sampler.join()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        tail = Path(f"{logs}.err").read_text().strip().splitlines()[-1:] or ["(no stderr)"]
        raise RuntimeError(f"{' '.join(cmd[-4:])} failed ({proc.returncode}): {tail[0]}")
    return {
        "wall_s": wall,
        "maxrss_mib": usage.ru_maxrss / 1024,
        "tree_peak_rss_mib": peak[0] / 1024,
    }


def top_functions(prof_path: Path, n: int = TOP_FUNCTIONS) -> dict[str, list[dict[str, Any]]]:
    """The top ``n`` functions of a cProfile dump by cumulative and by self time."""
    stats = pstats.Stats(str(prof_path)).stats  # type: ignore[attr-defined]
    rows = []
    for (path, line, func), (_cc, ncalls, tt, ct, _callers) in stats.items():
        rows.append({"function": f"{_short(path)}:{line}({func})", "calls": ncalls, "self_s": tt,
                     "cumulative_s": ct})  # fmt: skip
    return {
        "by_cumulative": sorted(rows, key=lambda r: -r["cumulative_s"])[:n],
        "by_self": sorted(rows, key=lambda r: -r["self_s"])[:n],
    }


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return os.getloadavg().__repr__()


def _emitter_errors(report: dict[str, Any]) -> dict[str, float | None]:
    return {e: v.get("error_m") for e, v in sorted(report.get("emitters", {}).items())}


def run_path(log: Path, work: Path, name: str, online: bool, profile: bool) -> dict[str, Any]:
    """One path (batch or online) of one log: the plain run, then the profiled one."""
    outdir = work / "runs" / name
    # faulthandler: a crash in GTSAM (a segfault) leaves the Python stack in the .err file
    cmd = [sys.executable, "-X", "faulthandler", str(Path(__file__).resolve()), "--child"]
    cmd += [str(log), str(outdir)]
    if online:
        cmd.append("--online")
    load_before = _uptime()
    run = run_child(cmd, work / "runs" / name)
    report = json.loads((outdir / "report.json").read_text())
    stages = json.loads((outdir / "stages.json").read_text())
    out: dict[str, Any] = {
        **run,
        "uptime_before": load_before,
        "uptime_after": _uptime(),
        "timing_s": report.get("timing", {}),
        "stages": stages["stages"],
        "emitter_error_m": _emitter_errors(report),
        "solver": {k: v for k, v in report.get("solver", {}).items() if not isinstance(v, list)},
    }
    if online:
        out["online"] = report.get("online", {})
    if profile:
        prof = work / "runs" / f"{name}.prof"
        pcmd = [*cmd, "--cprofile", str(prof)]
        pcmd[pcmd.index(str(outdir))] = f"{outdir}_profiled"  # keep the plain run's outputs
        prun = run_child(pcmd, work / "runs" / f"{name}_profiled")
        out["profile"] = {
            "wall_s": prun["wall_s"],
            "maxrss_mib": prun["maxrss_mib"],
            "uptime_after": _uptime(),
            "note": "cProfile and tracemalloc slow Python (not C++) down: compare shares",
            "dump": str(prof),
            **top_functions(prof),
            "memory": json.loads(Path(f"{outdir}_profiled", "memory.json").read_text()),
        }
        print(profile_text(name, out["profile"]), flush=True)
    return out


def profile_text(name: str, profile: dict[str, Any], n: int = TOP_PRINTED) -> str:
    """The top costs of one profiled run, as printed."""
    lines = [f"== {name}: profiled run {profile['wall_s']:.1f} s (cProfile + tracemalloc)"]
    for title, key, field in (
        ("cumulative", "by_cumulative", "cumulative_s"),
        ("self", "by_self", "self_s"),
    ):
        lines.append(f"-- top {n} by {title} time (s, calls)")
        for row in profile[key][:n]:
            lines.append(f"{row[field]:9.2f} {row['calls']:>9} {row['function']}")
    mem = profile["memory"]
    lines.append(
        f"-- Python allocations: peak {mem['python_peak_mib']:.0f} MiB; at the end of "
        f"{mem.get('stage', '?')} ({mem.get('traced_mib', 0.0):.0f} MiB traced), top lines:"
    )
    for row in mem["top_lines"][:n]:
        lines.append(f"{row['mib']:9.1f} MiB {row['blocks']:>9} blocks {row['line']}")
    return "\n".join(lines)


def _table(results: list[dict[str, Any]]) -> str:
    head = (
        f"{'drones':>6} {'min':>4} {'messages':>9} {'path':>7} {'wall s':>8} {'peak MiB':>9} "
        f"{'tree MiB':>9} {'p50 ms':>7} {'p99 ms':>7} {'RTF':>6} {'err m (max)':>11}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        for path, p in r["paths"].items():
            lat = p.get("online", {}).get("update_latency_ms", {})
            rtf = p.get("online", {}).get("realtime_factor")
            errs = [e for e in p["emitter_error_m"].values() if e is not None]
            lines.append(
                f"{r['drones']:>6} {r['minutes']:>4g} {r['messages']:>9} {path:>7} "
                f"{p['wall_s']:>8.1f} {p['maxrss_mib']:>9.0f} "
                f"{p.get('tree_peak_rss_mib') or float('nan'):>9.0f} "
                f"{lat.get('p50', float('nan')):>7.1f} {lat.get('p99', float('nan')):>7.1f} "
                f"{rtf if rtf is not None else float('nan'):>6.1f} "
                f"{max(errs) if errs else float('nan'):>11.2f}"
            )
    return "\n".join(lines)


def plot(results: list[dict[str, Any]], path: Path) -> Path:
    """Wall time and peak memory against team size, per path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(10, 4))
    for name in ("batch", "online"):
        pts = [(r["drones"], r["paths"][name]) for r in results if name in r["paths"]]
        if not pts:
            continue
        x = [d for d, _ in pts]
        ax_t.plot(x, [p["wall_s"] for _, p in pts], "o-", label=name)
        ax_m.plot(x, [p["maxrss_mib"] for _, p in pts], "o-", label=name)
    minutes = results[0]["minutes"]
    for ax, label in ((ax_t, "whole process, s"), (ax_m, "peak resident set, MiB")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("drones")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(f"rfgraph solve, team flight of {minutes:g} min (issue 25)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def benchmark(
    drones: list[int], minutes: float, paths: list[str], profile: bool, work: Path, seed: int = 1
) -> list[dict[str, Any]]:
    """Every size and path; one result per size."""
    results = []
    for n in drones:
        t0 = time.perf_counter()
        log, counts = team_log(work, n, minutes, seed)
        entry: dict[str, Any] = {
            "drones": n,
            "minutes": minutes,
            "messages": sum(counts.values()),
            "counts": counts,
            "log_mib": log.stat().st_size / 2**20,
            "write_log_s": time.perf_counter() - t0,
            "paths": {},
        }
        for name in paths:
            entry["paths"][name] = run_path(
                log, work, f"team_{n}d_{minutes:g}min_{name}", name == "online", profile
            )
        results.append(entry)
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", default="24", help="team sizes, comma-separated (default 24)")
    ap.add_argument("--minutes", type=float, default=10.0, help="flight length, min")
    ap.add_argument("--paths", default="batch,online", help="batch, online or both")
    ap.add_argument("--profile", action="store_true", help="also run each path under cProfile")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("-o", "--output", type=Path, default=HERE / "results")
    ap.add_argument("--work", type=Path, default=Path("/tmp/team_scale"), help="logs and runs")
    ap.add_argument("--child", nargs=2, metavar=("LOG", "OUTDIR"), help=argparse.SUPPRESS)
    ap.add_argument("--online", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cprofile", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child_main(*args.child, args.online, args.cprofile)
    drones = [int(x) for x in args.drones.split(",") if x.strip()]
    paths = [p.strip() for p in args.paths.split(",") if p.strip()]
    bad = [p for p in paths if p not in ("batch", "online")]
    if bad or not drones or min(drones) < 2:
        ap.error(f"--paths must name batch and/or online; --drones sizes >= 2 (got {bad})")
    results = benchmark(drones, args.minutes, paths, args.profile, args.work, args.seed)
    print(_table(results))
    out = {"machine": {"cpus": os.cpu_count(), "uptime_end": _uptime()}, "results": results}
    write_json(args.output / "team_scale.json", out)
    if len(drones) > 1:
        plot(results, args.output / "team_scale.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
