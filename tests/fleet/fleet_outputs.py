"""Helpers of the fleet tests: short simulated logs and outputs compared without timings."""

from __future__ import annotations

import sys
from pathlib import Path

from rfgraph.cli import main

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))

import golden  # noqa: E402  (benchmarks/golden.py: the normaliser of the golden outputs)

FILES = golden.FILES
"""emitters.csv, trajectories.csv, report.json: the files compared."""


def simulate(path: Path, seed: int, duration_s: float = 40.0) -> Path:
    """A short default-preset flight log at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    assert (
        main(["simulate", "-o", str(path), "--seed", str(seed), "--duration", str(duration_s)]) == 0
    )
    return path


def normalised(outdir: Path) -> dict[str, str]:
    """The compared files of one solve's outputs, timings and provenance removed."""
    return {name: golden._normalise(name, outdir / name) for name in FILES}


def fleet_csv_stable(path: Path) -> list[dict[str, str]]:
    """fleet.csv's rows without the columns that depend on the run (timings, worker)."""
    import csv

    from rfgraph.fleet.tasks import VOLATILE

    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in VOLATILE} for row in csv.DictReader(f)]
