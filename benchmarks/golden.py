"""Golden outputs: the restructuring's safety net.

Solves three seeded presets, batch and online, with ``rfgraph solve`` in child processes and
keeps emitters.csv, trajectories.csv and report.json with every timing, path and provenance
field removed. ``--record DIR`` writes them; ``--check DIR`` solves again and reports every
file that differs (exit 1). Bit-identical is the goal: a change of numerics must be explained
(and shown harmless by ``benchmarks/accuracy.py --quick``) in its commit.

    python benchmarks/golden.py --record /tmp/golden      # before a change
    python benchmarks/golden.py --check /tmp/golden       # after it
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CASES = (  # (name, preset, seed, duration s)
    ("default", "default", 3, 120.0),
    ("team_ranging", "team_ranging", 5, 90.0),
    ("range_only", "range_only_planar", 2, 120.0),
)
FILES = ("emitters.csv", "trajectories.csv", "report.json")
# Keys whose values depend on the run (its timings, its provenance), not on the estimate.
VOLATILE = {"timing", "provenance", "update_latency_ms", "realtime_factor"}


def _strip(value: object) -> object:
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _normalise(name: str, path: Path) -> str:
    text = path.read_text()
    if name == "report.json":
        return json.dumps(_strip(json.loads(text)), indent=1, sort_keys=True)
    return text


def solve_all(workdir: Path) -> dict[str, str]:
    out: dict[str, str] = {}
    for case, preset, seed, duration in CASES:
        log = workdir / f"{case}.mcap"
        subprocess.run(
            [sys.executable, "-m", "rfgraph.cli", "simulate", "-o", str(log), "--preset", preset,
             "--seed", str(seed), "--duration", str(duration)],
            check=True, capture_output=True,
        )  # fmt: skip
        for mode in ("batch", "online"):
            outdir = workdir / f"{case}-{mode}"
            cmd = [sys.executable, "-m", "rfgraph.cli", "solve", str(log), "-o", str(outdir)]
            subprocess.run(cmd + (["--online"] if mode == "online" else []), check=True,
                           capture_output=True)  # fmt: skip
            for name in FILES:
                out[f"{case}-{mode}/{name}"] = _normalise(name, outdir / name)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", type=Path, help="write the golden outputs here")
    g.add_argument("--check", type=Path, help="compare against the golden outputs here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        outputs = solve_all(Path(tmp))
    if args.record:
        for key, text in outputs.items():
            path = args.record / key
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        print(f"recorded {len(outputs)} files in {args.record}")
        return 0
    differ = [k for k, text in outputs.items() if (args.check / k).read_text() != text]
    for k in differ:
        print(f"differs: {k}")
    print(f"{len(outputs) - len(differ)} of {len(outputs)} golden files identical")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
