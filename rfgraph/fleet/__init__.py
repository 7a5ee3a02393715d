"""Many logs at once: ``rfgraph solve A.mcap B.mcap ... -o OUT`` on local worker processes
or a Dask cluster.

::

    from rfgraph.fleet import solve_fleet
    run = solve_fleet(["flights/"], Path("out"), workers=2)           # local processes
    run = solve_fleet(["flights/*.mcap"], Path("out"), scheduler="tcp://10.0.0.5:8786")
    [(r.outdir, r.status, r.error) for r in run.rows]                # also out/fleet.csv

Modules: :mod:`~rfgraph.fleet.logs` (which logs, which sub-directories),
:mod:`~rfgraph.fleet.tasks` (one log's solve as a picklable task and its row),
:mod:`~rfgraph.fleet.executor` (local processes or Dask, one interface),
:mod:`~rfgraph.fleet.runner` (the fleet), :mod:`~rfgraph.fleet.table` (fleet.csv/json).
Names are imported on first use: spawned workers import :mod:`rfgraph.fleet.executor` before
anything heavy.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from rfgraph.fleet.executor import open_executor, scheduler_from_env
    from rfgraph.fleet.logs import find_logs, is_fleet
    from rfgraph.fleet.runner import FleetRun, plan_fleet, solve_fleet, solve_tasks
    from rfgraph.fleet.table import fleet_table, write_fleet_tables
    from rfgraph.fleet.tasks import FleetRow, FleetTask, run_task

_LAZY = {
    "open_executor": "executor",
    "scheduler_from_env": "executor",
    "find_logs": "logs",
    "is_fleet": "logs",
    "FleetRun": "runner",
    "plan_fleet": "runner",
    "solve_fleet": "runner",
    "solve_tasks": "runner",
    "fleet_table": "table",
    "write_fleet_tables": "table",
    "FleetRow": "tasks",
    "FleetTask": "tasks",
    "run_task": "tasks",
}

__all__ = [
    "FleetRow",
    "FleetRun",
    "FleetTask",
    "find_logs",
    "fleet_table",
    "is_fleet",
    "open_executor",
    "plan_fleet",
    "run_task",
    "scheduler_from_env",
    "solve_fleet",
    "solve_tasks",
    "write_fleet_tables",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(f"rfgraph.fleet.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'rfgraph.fleet' has no attribute {name!r}")
