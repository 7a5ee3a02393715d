"""One log's solve as a picklable task, and the one row of figures it returns.

A task carries a path, an output directory and plain parameters, never GTSAM objects (a
``CustomFactor`` or ``LevenbergMarquardtParams`` does not pickle): the worker reads the log
and builds its graph itself. The row is plain values too, so it comes back from any executor.

A task never raises: a log that cannot be read or solved becomes a row with status "error"
and a one-line message, so one bad log never ends the run of the others.
"""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from rfgraph.config import SmootherParams
from rfgraph.errors import RfgraphError, first_line
from rfgraph.fleet.executor import pin_threads


@dataclass(frozen=True)
class FleetTask:
    """One log to solve.

    Attributes:
        log: the log file; absolute, and readable where the task runs.
        outdir: the directory of its outputs (the usual ones of ``rfgraph solve``).
        params: the estimator's parameters.
        online: replay through the online (iSAM2) estimator instead of the batch smoother.
    """

    log: str
    outdir: str
    params: SmootherParams
    online: bool = False


@dataclass(frozen=True)
class FleetRow:
    """What one task did: the figures of a line of ``fleet.csv``.

    Attributes:
        log: the log file.
        outdir: the name of its output sub-directory.
        status: "ok" (outputs written), or "error" (see ``error``).
        error: one line saying why the log could not be solved; empty when ok.
        solver: the solver's status ("converged", "max_iterations", "failed"); empty on error.
        drones: drones estimated; ``drones_unobservable`` of them unobservable.
        emitters: emitters estimated; ``emitters_unobservable`` of them unobservable.
        rejected: measurements the outlier gate rejected.
        ate_m: RMS over the drones of their position error (absolute trajectory error),
            metres; None without Truth in the log.
        emitter_rmse_m: RMS over the located emitters of their 3-D error, metres; None
            without Truth.
        mean_nees: mean emitter NEES (3 when the covariances are honest); None without Truth.
        solve_s: the estimator's solve time, seconds.
        task_s: the whole task (read, solve, outputs), seconds.
        cpu_s: CPU time of the thread that ran the task, seconds: below ``task_s`` when the
            worker had less than a core (a loaded machine).
        warnings: reader warnings (each skipped message counts), estimator warnings and
            outputs that could not be written.
        worker: ``host:pid`` of the process that ran the task.
    """

    log: str
    outdir: str
    status: str
    error: str = ""
    solver: str = ""
    drones: int | None = None
    drones_unobservable: int | None = None
    emitters: int | None = None
    emitters_unobservable: int | None = None
    rejected: int | None = None
    ate_m: float | None = None
    emitter_rmse_m: float | None = None
    mean_nees: float | None = None
    solve_s: float | None = None
    task_s: float | None = None
    cpu_s: float | None = None
    warnings: int | None = None
    worker: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The row as a plain dict, in column order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


COLUMNS = tuple(f.name for f in fields(FleetRow))
"""The columns of ``fleet.csv``, in order."""

VOLATILE = frozenset({"solve_s", "task_s", "cpu_s", "worker"})
"""Columns that depend on the run (its timing, where it ran), not on the estimate."""


def run_task(task: FleetTask) -> FleetRow:
    """Solve one log into ``task.outdir`` and return its row; never raises.

    Outputs are written in this process (no output worker is forked: this may already be a
    worker process, and a fork after GTSAM is imported is not safe).
    """
    pin_threads()
    t0, cpu0 = time.perf_counter(), time.thread_time()
    figures: dict[str, Any]
    try:
        figures = {"status": "ok", **_solve(task)}
    except RfgraphError as exc:
        figures = {"status": "error", "error": first_line(exc)}
    except Exception as exc:  # noqa: BLE001 - one bad log must not end the fleet
        message = f"internal error: {type(exc).__name__}: {first_line(exc)}"
        figures = {"status": "error", "error": message}
    return FleetRow(
        log=task.log,
        outdir=Path(task.outdir).name,
        task_s=time.perf_counter() - t0,
        cpu_s=time.thread_time() - cpu0,
        worker=f"{socket.gethostname()}:{os.getpid()}",
        **figures,
    )


def _solve(task: FleetTask) -> dict[str, Any]:
    from rfgraph.io import open_log
    from rfgraph.model import Truth
    from rfgraph.outputs.report import solve_time_s
    from rfgraph.pipeline import solve_log

    log = open_log(task.log)
    out = solve_log(log, Path(task.outdir), task.params, online=task.online, worker=None)
    result = out["result"]
    truths = list(log.records(kinds=Truth))
    figures: dict[str, Any] = {
        "solver": result.solver.status,
        "drones": len(result.drones),
        "drones_unobservable": sum(d.status != "ok" for d in result.drones.values()),
        "emitters": len(result.emitters),
        "emitters_unobservable": sum(e.status != "ok" for e in result.emitters.values()),
        "rejected": len(result.rejected),
        "solve_s": solve_time_s(result),
        "warnings": sum(log.summary().warnings.values())
        + len(result.warnings)
        + len(out["warnings"]),
    }
    if truths:
        figures.update(_truth_figures(result, truths))
    return figures


def _truth_figures(result: Any, truths: list[Any]) -> dict[str, float | None]:
    from rfgraph.evaluation.metrics import evaluate

    ev = evaluate(result, truths)
    return {
        "ate_m": _rms(v for v in ev["ate_m"].values() if v is not None),
        "emitter_rmse_m": _rms(ev["emitter_error_m"].values()),
        "mean_nees": ev["mean_nees"],
    }


def _rms(values: Any) -> float | None:
    squares = [v * v for v in values if v is not None and math.isfinite(v)]
    return math.sqrt(sum(squares) / len(squares)) if squares else None
