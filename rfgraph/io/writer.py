"""Writing flight logs (format v1): records in, one MCAP file out.

Each message type gets its schema registered once (encoding ``jsonschema``, the shipped
schema file's bytes) and each topic one channel (message encoding ``json``). A writer that
is never closed leaves what a crashed drone leaves: complete chunks and no summary, which
:func:`rfgraph.io.open_log` recovers.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from types import TracebackType
from typing import IO, Literal

from mcap.writer import CompressionType, Writer

from rfgraph import __version__
from rfgraph.errors import LogError
from rfgraph.io.codec import dumps
from rfgraph.io.schema import SCHEMA_ENCODING, schema_bytes
from rfgraph.model import RECORD_TYPES, Record

MESSAGE_ENCODING = "json"

DEFAULT_TOPICS: dict[str, str] = {
    "rfgraph.Odometry": "/odometry",
    "rfgraph.Tdoa": "/tdoa",
    "rfgraph.Range": "/range",
    "rfgraph.Altitude": "/altitude",
    "rfgraph.PosePrior": "/pose_prior",
    "rfgraph.EmitterPrior": "/emitter_prior",
    "rfgraph.Truth": "/truth",
    "rfgraph.Clock": "/clock",
    "rfgraph.ClockOffset": "/clock_offset",
    "rfgraph.Fdoa": "/fdoa",
}
"""The topic each message type is written on unless ``write`` is given another."""

MAX_LOG_TIME_NS = 2**64 - 1
"""MCAP log times are unsigned 64-bit nanoseconds: up to ~1.8e10 s (year ~2554)."""

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class LogWriter:
    """Writes records to one MCAP flight log.

    Use it as a context manager, or call :meth:`close` (which finishes the file: summary,
    index, footer). A path is opened and closed by the writer; a binary file object is left
    open.

    Args:
        output: a path, or a binary file object open for writing.
        chunk_size: bytes of messages per chunk (a cut file loses at most the last chunk;
            64 KiB is about 10 s of a 3-drone flight).
        compression: chunk compression, ``"zstd"``, ``"lz4"`` or ``"none"``.

    Raises:
        LogError: an unknown compression, a chunk size that is not a positive integer, or an
            output path that cannot be opened for writing.
        TypeError: ``output`` is neither a path nor a binary file object.
    """

    def __init__(
        self,
        output: str | os.PathLike[str] | IO[bytes],
        *,
        chunk_size: int = 64 * 1024,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
    ) -> None:
        if compression not in _COMPRESSION:
            known = ", ".join(repr(k) for k in _COMPRESSION)
            raise LogError(f"unknown compression {compression!r} (known: {known})")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size <= 0:
            raise LogError(f"chunk_size must be a positive number of bytes, got {chunk_size!r}")
        if isinstance(output, str | os.PathLike):
            try:
                self._file: IO[bytes] | None = open(output, "wb")  # closed in close
            except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
                why = getattr(exc, "strerror", None) or str(exc)
                raise LogError(f"cannot write {os.fsdecode(output)!r}: {why}") from None
            stream: IO[bytes] = self._file
        elif callable(getattr(output, "write", None)):
            self._file = None
            stream = output
        else:
            raise TypeError(f"LogWriter: output must be a path or a binary file, got {output!r}")
        self._mcap = Writer(
            stream,
            chunk_size=chunk_size,
            compression=_COMPRESSION[compression],
            enable_data_crcs=True,
        )
        self._mcap.start(profile="", library=f"rfgraph {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        self._closed = False

    def write(
        self, record: Record, *, topic: str | None = None, log_time_ns: int | None = None
    ) -> None:
        """Append one record.

        Args:
            record: any record of :mod:`rfgraph.model`.
            topic: the channel topic; default per message type (:data:`DEFAULT_TOPICS`).
            log_time_ns: MCAP log time, nanoseconds on the common clock; default
                ``round(record.stamp * 1e9)``.

        Raises:
            LogError: the writer is closed, or the log time is negative or beyond what MCAP
                holds (:data:`MAX_LOG_TIME_NS`).
            TypeError: ``record`` is not a record, ``topic`` not a string, ``log_time_ns``
                not an integer.
        """
        if self._closed:
            raise LogError("cannot write to a closed LogWriter")
        if not isinstance(record, RECORD_TYPES):
            raise TypeError(f"LogWriter.write: not a record of rfgraph.model: {record!r}")
        name = record.SCHEMA
        if topic is None:
            topic = DEFAULT_TOPICS[name]
        elif not isinstance(topic, str) or not topic:
            raise TypeError(f"LogWriter.write: topic must be a non-empty string, got {topic!r}")
        if log_time_ns is None:
            log_time_ns = round(record.stamp * 1e9)
        elif isinstance(log_time_ns, bool) or not isinstance(log_time_ns, int):
            raise TypeError(f"LogWriter.write: log_time_ns must be an int, got {log_time_ns!r}")
        if log_time_ns < 0:
            raise LogError(f"cannot write {name} at stamp {record.stamp}: negative log time")
        if log_time_ns > MAX_LOG_TIME_NS:
            raise LogError(
                f"cannot write {name} at stamp {record.stamp:.4g} s: beyond the largest MCAP "
                f"log time ({MAX_LOG_TIME_NS * 1e-9:.4g} s)"
            )
        channel_id = self._channels.get((topic, name))
        if channel_id is None:
            channel_id = self._register(topic, name)
        sequence = self._sequence[channel_id]
        self._sequence[channel_id] = sequence + 1
        self._mcap.add_message(
            channel_id,
            log_time=log_time_ns,
            data=dumps(record),
            publish_time=log_time_ns,
            sequence=sequence,
        )

    def flush(self) -> None:
        """Write the chunk in progress to the file now (what a crash would otherwise lose)."""
        self._mcap.flush()

    def close(self) -> None:
        """Finish the file (summary and footer) and close it if the writer opened it."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.finish()
        finally:
            if self._file is not None:
                self._file.close()

    def _register(self, topic: str, name: str) -> int:
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(name, SCHEMA_ENCODING, schema_bytes(name))
            self._schemas[name] = schema_id
        channel_id = self._mcap.register_channel(topic, MESSAGE_ENCODING, schema_id)
        self._channels[(topic, name)] = channel_id
        self._sequence[channel_id] = 0
        return channel_id

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def write_log(path: str | os.PathLike[str] | IO[bytes], records: Iterable[Record]) -> int:
    """Write records (default topics and log times) to a new flight log.

    Returns:
        The number of records written.
    """
    n = 0
    with LogWriter(path) as writer:
        for record in records:
            writer.write(record)
            n += 1
    return n
