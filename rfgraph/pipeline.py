"""One solve of one log, end to end: estimate, evaluate against Truth if present, write.

This is what ``rfgraph solve`` and ``rfgraph demo`` run; it is a library function (no CLI
objects) so scripts and benchmarks can call it too.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rfgraph.config import SmootherParams
from rfgraph.errors import ConfigError, OutputError
from rfgraph.model import Truth

if TYPE_CHECKING:  # pragma: no cover
    from rfgraph.outputs.worker import OutputWorker, Rendered
    from rfgraph.results import Result


def solve_log(
    log: Any,
    outdir: str | os.PathLike[str],
    params: SmootherParams | None = None,
    *,
    online: bool = False,
    progress: Any = None,
    worker: OutputWorker | None = None,
    live: Any = None,
    speed: float = 1.0,
) -> dict[str, Any]:
    """Estimate a :class:`~rfgraph.io.FlightLog` and write every output into ``outdir``.

    The outputs are written into a staging directory and moved into ``outdir`` once all are
    complete (:class:`~rfgraph.outputs.files.StagedOutput`): ``outdir`` holds this solve, or
    (interrupted) its previous solve untouched, or no ``report.json``. ``outdir`` is checked
    before the estimate is computed. ``report.json`` names its log under ``provenance``.

    Args:
        worker: an :class:`~rfgraph.outputs.worker.OutputWorker` started before GTSAM was
            imported: it writes the Foxglove MCAP and the plots while this process computes
            the CRLB and the other outputs. None writes everything here.
        live: a :class:`rfgraph.live.LiveStream` that every online update is published on,
            the replay paced to ``speed`` times real time (0: as fast as it goes).

    Returns:
        ``{"result": Result, "paths": {name: Path}, "table": str, "crlb_m": {...},
        "evaluation": {...} or None (without truth), "warnings": [...], "calibration": the
        report's section or None}``; ``warnings`` are the outputs that could not be written
        (also in report.json).

    Raises:
        TypeError: ``log`` is not a :class:`~rfgraph.io.FlightLog`.
        OutputError: ``outdir`` cannot be created or written to.
    """
    from rfgraph.blas import blas_threads
    from rfgraph.io import FlightLog
    from rfgraph.outputs.files import PARTIAL_PREFIX, StagedOutput
    from rfgraph.outputs.report import summary_table, write_outputs
    from rfgraph.outputs.worker import OutputWorker

    if not isinstance(log, FlightLog):
        raise TypeError(f"solve_log() needs a FlightLog (open_log(path)), got {type(log).__name__}")
    if params is not None and not isinstance(params, SmootherParams):
        raise TypeError(f"solve_log(): params must be SmootherParams, got {type(params).__name__}")
    started = datetime.datetime.now(datetime.UTC)
    # a bad outdir fails now, before the estimate
    with StagedOutput(outdir) as stage, blas_threads():
        records = list(log.records())
        result, extra = _estimate(records, params, online, progress, live, speed)
        truths = [r for r in records if isinstance(r, Truth)]
        unmeasured = sorted({t.emitter for t in truths if t.emitter} - set(result.emitters))
        notes = [  # the pipeline's own warnings: the Result stays as the estimator made it
            f"emitter {e} is in the log's Truth but no measurement names it: not estimated"
            for e in unmeasured
        ]
        extra["provenance"] = provenance(log.path, params, online=online, started=started)
        worker = worker or OutputWorker()  # inline unless the caller forked one early
        worker.submit(result, stage.path, truths or None)  # a forked worker starts now
        crlb_m = _crlb_m(records, params) if truths else None
        evaluation = None
        if truths:
            from rfgraph.evaluation.metrics import evaluate

            evaluation = evaluate(result, truths)
        rendered: Rendered = ({}, [])

        def collect() -> Rendered:  # called after the CSV files: they are written while it draws
            nonlocal rendered
            rendered = worker.collect()
            return rendered

        try:
            write_outputs(
                result,
                stage.path,
                truths=truths or None,
                log_summary=log.summary().to_dict(),
                crlb_m=crlb_m,
                extra=extra,
                log_warnings=list(log.warnings),
                solve_warnings=notes,
                evaluation=evaluation,
                rendered=collect,
            )
        except OSError as exc:  # a full disk, a file made read-only meanwhile
            name = Path(exc.filename).name.removeprefix(PARTIAL_PREFIX) if exc.filename else ""
            where = Path(outdir) / name if name else outdir  # the staging dir is not the user's
            raise OutputError(f"cannot write {where}: {exc.strerror or exc}") from None
        paths = stage.commit()
    table = summary_table(result, evaluation, crlb_m)
    return {
        "result": result,
        "paths": paths,
        "table": table,
        "crlb_m": crlb_m,
        "evaluation": evaluation,
        "warnings": rendered[1],
        "calibration": extra.get("calibration"),
    }


def _estimate(
    records: list,
    params: SmootherParams | None,
    online: bool,
    progress: Any,
    live: Any = None,
    speed: float = 1.0,
) -> tuple[Result, dict[str, Any]]:
    """The estimate, and the report.json sections of the estimator (``online``,
    ``calibration``). ``[calibrate] scales`` apply to the stated sigmas either way."""
    p = params or SmootherParams()
    if p.calibrate.enabled and not online:
        from rfgraph.estimation.calibration.solve import calibrated_smooth

        result, calibration = calibrated_smooth(records, p, progress=progress)
        return result, {"calibration": calibration}
    if p.calibrate.enabled:
        raise ConfigError(
            "the noise calibration runs in the batch smoother: solve with --calibrate "
            "--write-noise noise.toml, then --online --config noise.toml"
        )
    if p.calibrate.scales:
        from rfgraph.estimation.calibration.groups import scale_records

        records = scale_records(records, p.calibrate.scales, p.odometry)
    if online and live is not None:
        from rfgraph.live import replay_live

        result, stats = replay_live(records, live, params, speed=speed, progress=progress)
        return result, {"online": stats}
    if online:
        from rfgraph.estimation.online import replay

        result, stats = replay(records, params, progress=progress)
        return result, {"online": stats}
    from rfgraph.estimation.batch import smooth

    return smooth(records, params, progress=progress), {}


def provenance(
    log_path: str | os.PathLike[str],
    params: SmootherParams | None,
    *,
    online: bool,
    started: datetime.datetime,
) -> dict[str, Any]:
    """What produced a solve: the ``provenance`` section of ``report.json``.

    Keys: ``log`` {``path`` (absolute), ``size_bytes``, ``sha256``}, ``mode`` ("batch" or
    "online"), ``kernel`` (the robust kernel), ``config`` (every parameter, as a dict),
    ``rfgraph_version``, ``gtsam_version`` (None if unknown), ``started_utc`` (ISO 8601).
    """
    import gtsam

    from rfgraph import __version__

    path = Path(log_path).resolve()
    digest = hashlib.sha256()
    size: int | None = 0
    try:
        with path.open("rb") as f:
            while chunk := f.read(1 << 20):
                digest.update(chunk)
                size += len(chunk)  # type: ignore[operator]
        sha256: str | None = digest.hexdigest()
    except OSError:  # removed or made unreadable since it was read: say so, do not fail
        size = sha256 = None
    config = params if params is not None else SmootherParams()
    return {
        "log": {"path": str(path), "size_bytes": size, "sha256": sha256},
        "mode": "online" if online else "batch",
        "kernel": config.robust.kernel,
        "config": dataclasses.asdict(config),
        "rfgraph_version": __version__,
        "gtsam_version": getattr(gtsam, "__version__", None),
        "started_utc": started.isoformat(timespec="seconds"),
    }


def _crlb_m(records: list, params: SmootherParams | None) -> dict[str, float] | None:
    """RMS CRLB per emitter when the log has full Truth; None when it cannot be computed."""
    from rfgraph.evaluation.crlb import crlb, crlb_sigma_m

    try:
        return {e: crlb_sigma_m(c) for e, c in crlb(records, params).items()}
    except (RuntimeError, KeyError, IndexError):
        return None
