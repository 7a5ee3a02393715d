"""The fleet's own outputs: ``fleet.csv`` (one row per log), ``fleet.json``, a text table.

Both files are written under a partial name and renamed when complete, so a reader never
sees half a table.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rfgraph.fleet.tasks import COLUMNS, FleetRow

CSV_NAME = "fleet.csv"
JSON_NAME = "fleet.json"


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def _json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write(path: Path, text: str) -> Path:
    partial = path.with_name(path.name + ".partial")
    partial.write_text(text)
    partial.replace(path)
    return path


def write_fleet_tables(
    rows: Sequence[FleetRow], outdir: Path, meta: Mapping[str, Any] | None = None
) -> dict[str, Path]:
    """Write ``fleet.csv`` and ``fleet.json`` into ``outdir``.

    Args:
        rows: one per log, in the order of the logs.
        meta: run-level facts for ``fleet.json`` (where it ran, the wall time, ...).

    Returns:
        ``{"fleet.csv": path, "fleet.json": path}``.

    Raises:
        OSError: a file cannot be written (the caller says where).
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([_cell(v) for v in row.to_dict().values()])
    ok = sum(r.status == "ok" for r in rows)
    doc = {
        **(meta or {}),
        "logs": len(rows),
        "ok": ok,
        "errors": len(rows) - ok,
        "rows": [{k: _json_value(v) for k, v in r.to_dict().items()} for r in rows],
    }
    return {
        CSV_NAME: _write(outdir / CSV_NAME, buf.getvalue()),
        JSON_NAME: _write(outdir / JSON_NAME, json.dumps(doc, indent=2, allow_nan=False) + "\n"),
    }


def _num(value: float | None, fmt: str = ".2f") -> str:
    return "-" if value is None else format(value, fmt)


def fleet_table(rows: Sequence[FleetRow]) -> str:
    """A fixed-width text table of the rows, for a terminal."""
    lines = [
        f"{'log':<24} {'status':<8} {'drones':>6} {'emitters':>9} {'ate_m':>8} "
        f"{'emit_m':>8} {'nees':>6} {'solve_s':>8}  error"
    ]
    for r in rows:
        emitters = "-" if r.emitters is None else f"{r.emitters - (r.emitters_unobservable or 0)}"
        if r.emitters is not None:
            emitters += f"/{r.emitters}"
        drones = "-" if r.drones is None else str(r.drones)
        lines.append(
            f"{r.outdir[:24]:<24} {r.status:<8} {drones:>6} {emitters:>9} {_num(r.ate_m):>8} "
            f"{_num(r.emitter_rmse_m):>8} {_num(r.mean_nees):>6} {_num(r.solve_s):>8}  {r.error}"
        )
    return "\n".join(lines)
