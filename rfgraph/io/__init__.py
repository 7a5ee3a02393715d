"""Flight-log I/O, format v1 over MCAP: JSON Schemas, codec, writer and reader.

::

    from rfgraph.io import LogWriter, open_log
    with LogWriter("flight.mcap") as w:
        w.write(odometry_record)                 # default topic "/odometry"
    log = open_log("flight.mcap")
    for r in log.records(kinds=(Odometry,), start=0.0, end=60.0):
        ...
    log.summary().to_dict()                      # counts, drones, emitters, start, end, warnings
    log.warnings                                 # one line per skipped message or damage
    open_log("bag/", ros=RosParams(topic_drone={"/uav/odom": "d0"}))  # a rosbag2 directory
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rfgraph.io.codec import decode, encode
from rfgraph.io.reader import FlightLog, LogSummary, open_log

if TYPE_CHECKING:  # pragma: no cover
    from rfgraph.io.writer import DEFAULT_TOPICS, LogWriter, write_log

_WRITER = ("DEFAULT_TOPICS", "LogWriter", "write_log")

__all__ = [
    "DEFAULT_TOPICS",
    "FlightLog",
    "LogSummary",
    "LogWriter",
    "decode",
    "encode",
    "open_log",
    "write_log",
]


def __getattr__(name: str) -> Any:
    # The writer on first use: mcap's writer imports importlib.metadata (slow to import), which
    # reading a log (``rfgraph solve``) never needs before its outputs.
    if name in _WRITER:
        from rfgraph.io import writer

        return getattr(writer, name)
    raise AttributeError(f"module 'rfgraph.io' has no attribute {name!r}")
