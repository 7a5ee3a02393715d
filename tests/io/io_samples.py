"""Records and logs shared by the I/O tests."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from rfgraph.io import LogWriter
from rfgraph.model import (
    Altitude,
    EmitterPrior,
    Odometry,
    PosePrior,
    Range,
    Record,
    Tdoa,
    Truth,
)

Q_UNIT = (0.0, 0.0, 0.0, 1.0)


def every_kind() -> list[Record]:
    """One or more records of every type, every optional field both set and unset."""
    return [
        Odometry(0.0, "d1", (0.0, 0.0, 0.0), Q_UNIT),
        Odometry(0.0, "d2", (1.0, 2.0, 3.0), Q_UNIT, 0.05, (0.01, 0.02, 0.03)),
        PosePrior(0.0, "d1", (0.5, -0.5, 0.0), Q_UNIT, 0.1, (0.01, 0.01, 0.2)),
        EmitterPrior(0.0, "e1", (100.0, 50.0, 2.0), (None, None, 0.5)),
        Truth(0.0, (100.0, 50.0, 2.0), emitter="e1"),
        Truth(0.0, (0.5, -0.5, 0.0), drone="d1", base_q_xyzw=Q_UNIT),
        Altitude(0.5, "d1", 10.25, 0.2),
        Tdoa(0.5, "e1", "d1", "d2", 1.5e-7, 1e-9),
        Range(0.75, "d1", 42.5, 0.3, emitter="e1"),
        Range(0.75, "d2", 3.25, 0.1, peer="d1"),
        Odometry(1.0, "d1", (1.0, 0.0, 0.0), Q_UNIT, (0.01, 0.01, 0.02), 0.001),
        Odometry(1.0, "d2", (2.0, 2.0, 3.0), Q_UNIT),
    ]


def odometry_track(n: int, drone: str = "d1", dt: float = 0.1) -> list[Record]:
    """n Odometry messages of one drone, each followed by a Range to emitter e1."""
    out: list[Record] = []
    for i in range(n):
        out.append(Odometry(i * dt, drone, (float(i), 0.0, 0.0), Q_UNIT))
        out.append(Range(i * dt, drone, 10.0 + i, 0.5, emitter="e1"))
    return out


def log_bytes(records: list[Record], **writer_args: Any) -> bytes:
    """A finished log of ``records`` (default topics), as bytes."""
    buf = io.BytesIO()
    with LogWriter(buf, **writer_args) as writer:
        for r in records:
            writer.write(r)
    return buf.getvalue()


class ThirdPartyLog:
    """A log written with the stock ``mcap`` writer from hand-written JSON, as someone who
    only read ``log-format-v1.md`` would write it."""

    def __init__(self, path: Path, schema_data: bytes = b"{}", **writer_args: Any) -> None:
        self._schema_data = schema_data
        self._f = open(path, "wb")  # closed in finish
        self.writer = Writer(self._f, **writer_args)
        self.writer.start(profile="", library="someone else's logger")
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, str, str], int] = {}

    def add(
        self,
        schema: str,
        topic: str,
        message: dict[str, Any] | str | bytes,
        log_time_s: float,
        *,
        schema_encoding: str = "jsonschema",
        message_encoding: str = "json",
    ) -> None:
        key = (schema, schema_encoding)
        if key not in self._schemas:
            self._schemas[key] = self.writer.register_schema(
                schema, schema_encoding, self._schema_data
            )
        ckey = (topic, schema, message_encoding)
        if ckey not in self._channels:
            self._channels[ckey] = self.writer.register_channel(
                topic, message_encoding, self._schemas[key]
            )
        if isinstance(message, dict):
            message = json.dumps(message)
        data = message.encode() if isinstance(message, str) else message
        t = round(log_time_s * 1e9)
        self.writer.add_message(self._channels[ckey], log_time=t, data=data, publish_time=t)

    def finish(self) -> None:
        self.writer.finish()
        self._f.close()
