"""One solve of one log, end to end: estimate, evaluate against Truth if present, write.

This is what ``rfgraph solve`` and ``rfgraph demo`` run; it is a library function (no CLI
objects) so scripts and benchmarks can call it too.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from rfgraph.config import SmootherParams
from rfgraph.errors import OutputError
from rfgraph.model import Truth

if TYPE_CHECKING:  # pragma: no cover
    from rfgraph.outputs.worker import OutputWorker, Rendered


def solve_log(
    log: Any,
    outdir: Path,
    params: SmootherParams | None = None,
    *,
    online: bool = False,
    progress: Any = None,
    worker: OutputWorker | None = None,
    live: Any = None,
    speed: float = 1.0,
) -> dict[str, Any]:
    """Estimate a :class:`~rfgraph.io.FlightLog` and write every output into ``outdir``.

    Args:
        worker: an :class:`~rfgraph.outputs.worker.OutputWorker` started before GTSAM was
            imported: it writes the Foxglove MCAP and the plots while this process computes
            the CRLB and the other outputs. None writes everything here.
        live: a :class:`rfgraph.live.LiveStream` that every online update is published on,
            the replay paced to ``speed`` times real time (0: as fast as it goes).

    Returns:
        ``{"result": Result, "paths": {name: Path}, "table": str, "crlb_m": {...},
        "evaluation": {...} or None (without truth), "warnings": [...]}``; ``warnings`` are
        the outputs that could not be written (also in report.json).

    Raises:
        OutputError: ``outdir`` cannot be created or written to.
        EstimationError: the log's receivers run on their own clocks (v1.1 Clock messages),
            which this version does not estimate.
    """
    from rfgraph.estimation.clock_guard import require_shared_clock
    from rfgraph.outputs.files import prepare_outdir
    from rfgraph.outputs.report import clear_outputs, summary_table, write_outputs
    from rfgraph.outputs.worker import OutputWorker

    records = require_shared_clock(log.records())  # v1.1 receiver clocks: refused for now
    extra: dict[str, Any] = {}
    if online and live is not None:
        from rfgraph.live import replay_live

        result, extra["online"] = replay_live(records, live, params, speed=speed, progress=progress)
    elif online:
        from rfgraph.estimation.online import replay

        result, extra["online"] = replay(records, params, progress=progress)
    else:
        from rfgraph.estimation.batch import smooth

        result = smooth(records, params, progress=progress)
    truths = [r for r in records if isinstance(r, Truth)]
    unmeasured = sorted({t.emitter for t in truths if t.emitter} - set(result.emitters))
    result.warnings.extend(
        f"emitter {e} is in the log's Truth but no measurement names it: not estimated"
        for e in unmeasured
    )
    worker = worker or OutputWorker()  # inline unless the caller forked one early
    outdir = prepare_outdir(outdir)
    clear_outputs(outdir)  # report.json first: what is left if interrupted is not "complete"
    worker.submit(result, Path(outdir), truths or None)  # a forked worker starts now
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
        paths = write_outputs(
            result,
            outdir,
            truths=truths or None,
            log_summary=log.summary().to_dict(),
            crlb_m=crlb_m,
            extra=extra,
            log_warnings=list(log.warnings),
            evaluation=evaluation,
            rendered=collect,
        )
    except OSError as exc:  # a full disk, a file made read-only meanwhile
        where = exc.filename or outdir
        raise OutputError(f"cannot write {where}: {exc.strerror or exc}") from None
    table = summary_table(result, evaluation, crlb_m)
    return {
        "result": result,
        "paths": paths,
        "table": table,
        "crlb_m": crlb_m,
        "evaluation": evaluation,
        "warnings": rendered[1],
    }


def _crlb_m(records: list, params: SmootherParams | None) -> dict[str, float] | None:
    """RMS CRLB per emitter when the log has full Truth; None when it cannot be computed."""
    from rfgraph.evaluation.crlb import crlb, crlb_sigma_m

    try:
        return {e: crlb_sigma_m(c) for e, c in crlb(records, params).items()}
    except (RuntimeError, KeyError, IndexError):
        return None
