"""Online latency with receivers on their own clocks, against the same flight on one clock.

The default 10-minute flight (seeded) twice: with TCXO clocks (log format v1.1, every drone on
its own clock) and without (a shared clock), each with emitter priors (the clock states' own
cost), or with ``--automatic`` without them (the emitters placed from automatic
initialisation: what the clock-aware placement attempts add). The two are
replayed alternately (the machine is shared: figures drift by 10-30 %), each in a process of
its own. Prints the real-time factor and the update latencies (p50, p99, max) per run, and
the online goals (>= 100x real time, p99 <= 20 ms); ``-o FILE`` writes them as JSON.

    python benchmarks/online_clock_latency.py [--minutes 10] [--pairs 2] [--clock tcxo]
        [--automatic]   # no emitter priors: placement from automatic initialisation
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import statistics
import sys
from pathlib import Path
from typing import Any

GOAL_REALTIME = 100.0
GOAL_P99_MS = 20.0


def _flight_records(minutes: float, clock: str, seed: int, priors: bool = True) -> list:
    from rfgraph.datasets import SensorSet, preset, simulate
    from rfgraph.datasets.clocks import clock_class
    from rfgraph.model import Truth

    sc = preset("default", duration=60.0 * minutes, seed=seed)
    if priors:
        sc = dataclasses.replace(sc, sensors=SensorSet(emitter_priors="xyz"))
    if clock != "none":
        sc = dataclasses.replace(sc, clock=clock_class(clock))
    return [r for r in simulate(sc).records if not isinstance(r, Truth)]


def _run(args: tuple[float, str, int, bool]) -> dict[str, Any]:
    """In a child process: one replay, its figures."""
    from rfgraph.estimation.online import replay

    records = _flight_records(*args)
    result, stats = replay(records)
    lat = stats["update_latency_ms"]
    return {
        "realtime_factor": stats["realtime_factor"],
        "p50_ms": lat["p50"],
        "p99_ms": lat["p99"],
        "max_ms": lat["max"],
        "emitters_ok": sum(e.status == "ok" for e in result.emitters.values()),
        "clocks_ok": sum(c.status == "ok" for c in result.clocks.values()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--clock", default="tcxo", choices=("tcxo", "ocxo"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--automatic",
        action="store_true",
        help="no emitter priors: the emitters placed by automatic initialisation",
    )
    ap.add_argument("-o", "--output", type=Path)
    a = ap.parse_args(argv)
    runs: dict[str, list[dict[str, Any]]] = {a.clock: [], "shared": []}
    ctx = mp.get_context("spawn")
    for _ in range(max(a.pairs, 1)):
        for kind in (a.clock, "shared"):
            clock = a.clock if kind != "shared" else "none"
            with ctx.Pool(1) as pool:
                r = pool.apply(_run, ((a.minutes, clock, a.seed, not a.automatic),))
            runs[kind].append(r)
            print(
                f"{kind:>6}: {r['realtime_factor']:6.1f}x real time, p50 {r['p50_ms']:6.1f} ms, "
                f"p99 {r['p99_ms']:6.1f} ms, max {r['max_ms']:6.1f} ms, emitters ok "
                f"{r['emitters_ok']}, clocks ok {r['clocks_ok']}",
                flush=True,
            )
    for kind, rs in runs.items():
        rt = statistics.median(r["realtime_factor"] for r in rs)
        p99 = statistics.median(r["p99_ms"] for r in rs)
        print(
            f"{kind} (median): {rt:.0f}x (goal >= {GOAL_REALTIME:g}x "
            f"{'met' if rt >= GOAL_REALTIME else 'MISSED'}), p99 {p99:.1f} ms (goal <= "
            f"{GOAL_P99_MS:g} ms {'met' if p99 <= GOAL_P99_MS else 'MISSED'})"
        )
    if a.output:
        a.output.write_text(json.dumps({"minutes": a.minutes, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
