"""Reading flight logs (format v1): one MCAP file in, typed records sorted by stamp out.

The file is read front to back in one pass (``mcap``'s stream reader), which reads a finished
file, a file cut mid-write and a file whose writer never finished alike: every complete chunk
in front of the damage is kept, and so are the complete messages at the start of a chunk the
file ends inside (zstd and lz4 decode block by block), so a crash while a 1 MiB chunk was
being written loses its end, not all of it. Messages are dispatched on their channel's schema
name, never on the topic; a bad message (a value beyond the bounds of :mod:`rfgraph.model`
included) is skipped with a warning, never an error. A second pass over the records in memory
drops those that name a drone without Odometry, or use a drone id as an emitter id.
``strict=True`` turns the first warning into a :class:`LogError`.

Three things are errors even without ``strict``, because no solve of such a log could be meant
and a warning would let one go ahead: a path that is not a regular file (a FIFO would block
the read forever), stamps in nanoseconds where the format says seconds, and measurements that
name drones whose Odometry is in the log under other ids (ROS 2 odometry whose drone id was
not found: see ``docs/log-format.md``).
"""

from __future__ import annotations

import bisect
import dataclasses
import difflib
import gc
import io
import json
import os
import re
import stat
import statistics
import struct
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, redirect_stderr
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import IO, Any, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream

from rfgraph.config import RosParams
from rfgraph.errors import LogError, RecordError
from rfgraph.io.clock_checks import check_clock_records
from rfgraph.io.codec import decoder, odometry_from_ros, ros_drone_ids
from rfgraph.io.schema import schema as schema_of
from rfgraph.model import (
    MAX_ABS_STAMP_S,
    SCHEMA_NAMES,
    STAMP_OUT_OF_BOUNDS,
    Odometry,
    Record,
    drones_of,
    emitter_of,
)

MCAP0_MAGIC = b"\x89MCAP0\r\n"
"""The first (and last) 8 bytes of an MCAP file (``mcap.writer`` has it too, but importing
the writer costs more than reading a short log)."""

ROS2_ODOMETRY = "nav_msgs/msg/Odometry"
"""The one foreign schema that is read (as :class:`rfgraph.model.Odometry`)."""

MAX_WARNING_LINES = 1000
"""Warning lines kept in :attr:`FlightLog.warnings`; the summary counts all of them."""

PROGRESS_EVERY = 4096
"""Messages between two calls of the ``progress`` callback."""

NO_SCHEMA = "(no schema)"
"""The ``counts`` key of messages on channels without a schema."""

Progress = Callable[[int, int | None], None]
"""``progress(messages_read, total)``; ``total`` is None when the file has no summary."""


@dataclass(frozen=True)
class LogSummary:
    """What a flight log holds.

    Attributes:
        counts: schema name -> messages read from the file with that schema (skipped ones
            and foreign schemas included).
        drones: ids of the drones that have Odometry, sorted.
        emitters: ids of the emitters the kept records name, sorted.
        start: first stamp of the kept records, seconds (None without records).
        end: last stamp of the kept records, seconds.
        warnings: warning class -> count, e.g. ``"skipped rfgraph.Range: range is NaN"``.
    """

    counts: dict[str, int]
    drones: list[str]
    emitters: list[str]
    start: float | None
    end: float | None
    warnings: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict with the keys counts, drones, emitters, start, end, warnings."""
        return dataclasses.asdict(self)


class FlightLog:
    """The records of one flight log, in memory, sorted by stamp. Built by :func:`open_log`.

    Attributes:
        path: the file it was read from.
        warnings: one line per warning (the first :data:`MAX_WARNING_LINES`).
    """

    def __init__(
        self, path: Path, records: list[Record], summary: LogSummary, warnings: list[str]
    ) -> None:
        self.path = path
        self.warnings = warnings
        self._records = records
        self._stamps = [r.stamp for r in records]
        self._summary = summary

    def records(
        self,
        kinds: type | Iterable[type] | None = None,
        start: float | None = None,
        end: float | None = None,
    ) -> Iterator[Record]:
        """The records ordered by stamp (ties keep log-time, then file, order).

        Args:
            kinds: record classes to keep, e.g. ``(Odometry, Tdoa)`` (or one class); None
                keeps all.
            start: first stamp to keep, seconds (inclusive); None from the beginning.
            end: last stamp to keep, seconds (inclusive); None to the end.
        """
        lo = 0 if start is None else bisect.bisect_left(self._stamps, start)
        hi = len(self._stamps) if end is None else bisect.bisect_right(self._stamps, end)
        if isinstance(kinds, type):
            kinds = (kinds,)
        wanted = None if kinds is None else tuple(kinds)
        for i in range(lo, hi):
            record = self._records[i]
            if wanted is None or isinstance(record, wanted):
                yield record

    def summary(self) -> LogSummary:
        """Counts, ids, time span and warning counts of the log."""
        return self._summary

    def __len__(self) -> int:
        return len(self._records)

    def __repr__(self) -> str:
        return f"FlightLog({str(self.path)!r}, {len(self)} records)"


def open_log(
    path: str | os.PathLike[str],
    *,
    strict: bool = False,
    progress: Progress | None = None,
    ros: RosParams | None = None,
) -> FlightLog:
    """Read a whole flight log into memory.

    Args:
        path: the MCAP file, or a rosbag2 directory (``metadata.yaml`` beside ``.mcap``
            files, read as one log).
        strict: raise at the first problem (bad message, unknown drone, damage) instead of
            skipping with a warning.
        progress: called every :data:`PROGRESS_EVERY` messages and once at the end with
            (messages read, total from the files' summaries or None).
        ros: how ROS 2 odometry topics map to drone ids (default: namespaces and frame
            prefixes only).

    Raises:
        TypeError: an argument of the wrong type (``open_log(None)``).
        LogError: the file is missing, not a regular file, empty or not MCAP; its stamps are
            nanoseconds; its measurements name drones whose Odometry has other ids; with
            ``strict``, any warning.
    """
    _check_arguments(path, strict, progress, ros)
    path = Path(path)
    notes = _Warnings(path, strict)
    files = _log_files(path)
    scan = _Scan(notes, progress, ros or RosParams())
    with _gc_paused():
        if progress is not None:
            totals = [_message_total(file) for file in files]
            scan.total = None if None in totals else sum(t for t in totals if t is not None)
        for file in files:
            with _open_mcap(file) as f:
                scan.run(f)
        if progress is not None:
            progress(scan.read, scan.total)
        _check_stamps(scan, path)
        if scan.ros_fallback:
            scan.entries = _choose_ros_ids(scan.entries, scan.ros_fallback)
        kept = _check_ids(scan.entries, notes)
        kept.sort(key=itemgetter(0, 1))  # stable: equal (stamp, log time) keep file order
        records = [e.record for e in kept]
    counts = scan.counts
    if "rfgraph.Clock" in counts or "rfgraph.ClockOffset" in counts:  # v1.1 only
        check_clock_records(records, notes.add)
    emitters = {e for r in records if (e := emitter_of(r)) is not None}
    summary = LogSummary(
        counts=counts,
        drones=sorted({r.drone for r in records if isinstance(r, Odometry)}),
        emitters=sorted(emitters),
        start=records[0].stamp if records else None,
        end=records[-1].stamp if records else None,
        warnings=dict(notes.counts),
    )
    return FlightLog(path, records, summary, notes.lines)


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while loading.

    Loading allocates several objects per message and frees none of them, so the collector
    would rescan an ever larger heap for nothing.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class _Entry(NamedTuple):
    stamp: float
    log_time: int
    record: Record
    schema: str
    topic: str


_DETAIL = re.compile(r"(, got .*| \(.*\))$")


def _near_schema_name(name: str) -> str | None:
    """The v1 schema name a foreign one was probably meant to be (``rfgraph.TDOA``,
    ``rfgraph.odometry``, ``rfgraph/Range``), or None."""
    if not name or name == NO_SCHEMA:
        return None
    known = sorted({*SCHEMA_NAMES, ROS2_ODOMETRY})
    folded = {k.lower().replace("/", ".").replace("_", ""): k for k in known}
    key = name.lower().replace("/", ".").replace("_", "")
    if key in folded:
        return folded[key]
    if "." not in key and f"rfgraph.{key}" in folded:  # the package prefix left out
        return folded[f"rfgraph.{key}"]
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.85)
    return close[0] if close else None


NANOSECOND_LIKE_S = MAX_ABS_STAMP_S
"""A stamp above this (year ~33700 as Unix seconds) is taken as a sign of nanoseconds; the
records refuse it (:data:`rfgraph.model.MAX_ABS_STAMP_S`)."""

NANOSECOND_LIKE_INTERVAL_S = 1e5
"""A median interval between one drone's Odometry messages above this (28 h) is taken as a
sign of nanoseconds too: stamps near 0 multiplied by 1e9 stay below :data:`NANOSECOND_LIKE_S`,
but odometry at 10 Hz then comes every 1e8 s."""


class _Warnings:
    """Warning lines (capped) and counts per class; raises instead when strict."""

    def __init__(self, path: Path, strict: bool) -> None:
        self.path = path
        self.strict = strict
        self.lines: list[str] = []
        self.counts: dict[str, int] = {}

    def add(self, key: str, line: str) -> None:
        if self.strict:
            raise LogError(f"{self.path}: {line}")
        self.counts[key] = self.counts.get(key, 0) + 1
        if len(self.lines) < MAX_WARNING_LINES:
            self.lines.append(line)

    def skip(self, schema: str, topic: str, log_time: int, reason: str) -> None:
        """A skipped message; its class drops the value from the reason ("..., got -1")."""
        self.add(
            f"skipped {schema}: {_DETAIL.sub('', reason)}",
            f"skipped {schema} on {topic} at {log_time * 1e-9:.3f} s: {reason}",
        )


def _check_arguments(path: object, strict: object, progress: object, ros: object) -> None:
    """TypeError for arguments of the wrong type, before anything is opened."""
    if not isinstance(path, str | os.PathLike):
        raise TypeError(f"open_log: path must be a str or os.PathLike, got {path!r}")
    if not isinstance(strict, bool):
        raise TypeError(f"open_log: strict must be a bool, got {strict!r}")
    if progress is not None and not callable(progress):
        raise TypeError(f"open_log: progress must be callable or None, got {progress!r}")
    if ros is not None and not isinstance(ros, RosParams):
        raise TypeError(f"open_log: ros must be a RosParams or None, got {ros!r}")


_KINDS = (
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _log_files(path: Path) -> list[Path]:
    """The MCAP files of a log: the file itself, or the ``.mcap`` files of a rosbag2
    directory in name order (their records are merged and sorted by stamp anyway)."""
    try:
        mode = os.stat(path).st_mode  # stat does not open: a FIFO cannot block it
    except FileNotFoundError:
        raise LogError(f"no such file: {path}") from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
        raise LogError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISDIR(mode):
        return [path]
    if not (path / "metadata.yaml").is_file():
        raise LogError(f"not a file: {path} (a directory, and no rosbag2 metadata.yaml in it)")
    files = sorted(p for p in path.glob("*.mcap") if p.is_file())
    if not files:
        other = sorted(p.name for p in path.glob("*.db3"))
        hint = (
            f" (its storage is sqlite3, {other[0]}: convert it with `ros2 bag convert` to mcap)"
            if other
            else ""
        )
        raise LogError(f"rosbag2 directory without .mcap files: {path}{hint}")
    return files


def _open_mcap(path: Path) -> IO[bytes]:
    """The file open for reading, after checking that it is a regular file that starts like
    MCAP. It is opened non-blocking and checked before anything is read: opening a FIFO for
    reading would otherwise wait for a writer forever."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise LogError(f"no such file: {path}") from None
    except IsADirectoryError:
        raise LogError(f"not a file: {path} (a directory)") from None
    except (OSError, ValueError) as exc:
        raise LogError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        if stat.S_ISDIR(mode):
            raise LogError(f"not a file: {path} (a directory)")
        raise LogError(f"not a regular file: {path} ({_kind(mode)}); give a log file")
    os.set_blocking(fd, True)
    f = os.fdopen(fd, "rb")  # returned to a with statement
    try:
        head = f.read(len(MCAP0_MAGIC))
    except OSError as exc:
        f.close()
        raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None
    if head != MCAP0_MAGIC:
        f.close()
        if not head:
            raise LogError(f"not an MCAP file: {path} (empty)")
        if MCAP0_MAGIC.startswith(head):
            raise LogError(f"not an MCAP file: {path} (too short)")
        raise LogError(f"not an MCAP file: {path} (bad magic)")
    f.seek(0)
    return f


def _message_total(path: Path) -> int | None:
    """The message count of the file's summary, or None (no summary, or a damaged tail)."""
    from mcap.reader import make_reader  # only for progress: its import is not free

    with _open_mcap(path) as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:  # a cut file has garbage where the footer should be: no total
            summary = None
    if summary is None or summary.statistics is None:
        return None
    return summary.statistics.message_count


class _Scan:
    """One front-to-back pass: records with their stamp, log time, schema and topic."""

    def __init__(self, notes: _Warnings, progress: Progress | None, ros: RosParams) -> None:
        self.notes = notes
        self.progress = progress
        self.total: int | None = None
        self.ros_params = ros
        self.ros: Any = None  # mcap_ros2's DecoderFactory, made when a ROS 2 channel shows up
        self.entries: list[_Entry] = []
        self.hinted: set[tuple[str, str]] = set()  # (schema, topic) near a v1 name
        self.counts: dict[str, int] = {}
        self.read = 0
        self.stamps_beyond: list[str] = []  # reasons of messages skipped for their stamp
        # (topic, spec drone id) -> the fallback rules' id, where they differ (ROS 2 odometry)
        self.ros_fallback: dict[tuple[str, str], str] = {}
        self._file_state()

    def _file_state(self) -> None:
        """What one file's records define (ids are per file: a rosbag2 split reuses them)."""
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, _Channel] = {}
        self.orphans: list[Message] = []
        self.waiting: dict[int, Channel] = {}

    def run(self, f: IO[bytes]) -> None:
        """Read one file; its records are added to :attr:`entries`."""
        self._file_state()
        size = os.fstat(f.fileno()).st_size
        # Chunk CRCs are checked in _chunk, where a bad chunk is skipped and reading goes on.
        # The data-section CRC is not: its failure would end the stream before the summary
        # section, whose channel records may be the only copies left of a damaged chunk's.
        stream = StreamReader(f, emit_chunks=True, record_size_limit=size)
        records = stream.records
        while True:
            start = f.tell()
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # damage shows as struct, zstd, ValueError...
                at_end = f.tell() >= size
                cut = at_end or isinstance(exc, RecordLengthLimitExceeded)  # ends inside it
                self._damage(exc, at_end, self._salvage(f, start, size) if cut else 0)
                break
            if isinstance(record, Chunk):
                self._chunk(record)
            else:
                self._record(record)
        self._adopt_orphans()

    def _chunk(self, chunk: Chunk) -> None:
        try:
            inner = _chunk_records(chunk)
        except Exception as exc:  # bad CRC, bad compressed data, cut record
            self.notes.add(
                "damaged chunk",
                f"damaged chunk skipped: log time {chunk.message_start_time * 1e-9:.3f} s to "
                f"{chunk.message_end_time * 1e-9:.3f} s lost ({_describe(exc)})",
            )
            return
        for record in inner:
            self._record(record)

    def _record(self, record: Any) -> None:
        if isinstance(record, Message):
            self._message(record)
        elif isinstance(record, Channel):
            if record.schema_id == 0 or record.schema_id in self.schemas:
                self.channels[record.id] = self._channel(record)
            else:  # its schema was in a damaged chunk: wait for the summary's copy
                self.waiting[record.id] = record
        elif isinstance(record, Schema):
            self.schemas[record.id] = record

    def _message(self, message: Message) -> None:
        channel = self.channels.get(message.channel_id)
        if channel is None:  # defined later (summary section) or in a damaged chunk
            self.orphans.append(message)
            return
        self.read += 1
        if self.progress is not None and self.read % PROGRESS_EVERY == 0:
            self.progress(self.read, self.total)
        self.counts[channel.schema] = self.counts.get(channel.schema, 0) + 1
        if channel.decode is None:
            return
        try:
            record = channel.decode(message.data, message.log_time)
        except RecordError as exc:
            reason = str(exc)
            if reason.startswith(STAMP_OUT_OF_BOUNDS):
                self.stamps_beyond.append(reason)
            self.notes.skip(channel.schema, channel.topic, message.log_time, reason)
            return
        self.entries.append(
            _Entry(record.stamp, message.log_time, record, channel.schema, channel.topic)
        )

    def _adopt_orphans(self) -> None:
        """Read the messages whose channel was defined after them; warn about the rest."""
        orphans, self.orphans = self.orphans, []
        for message in orphans:
            if message.channel_id in self.channels:
                self._message(message)
                continue
            self.read += 1
            waiting = self.waiting.get(message.channel_id)
            if waiting is None:
                reason = f"channel {message.channel_id} is not defined"
            else:
                reason = f"schema {waiting.schema_id} of {waiting.topic} is not defined"
            self.notes.add(
                "skipped message on an undefined channel",
                f"skipped message at {message.log_time * 1e-9:.3f} s: {reason}",
            )

    def _channel(self, channel: Channel) -> _Channel:
        schema = self.schemas.get(channel.schema_id)
        name = NO_SCHEMA if schema is None else schema.name
        if name in SCHEMA_NAMES:

            def ignored(field: str, log_time: int, topic: str = channel.topic) -> None:
                self.notes.add(
                    f"ignored unknown field {field} of {name}",
                    f"ignored unknown field {field} of {name} on {topic} at "
                    f"{log_time * 1e-9:.3f} s (the message is kept)",
                )

            decode = _json_decoder(name, channel.message_encoding, ignored)
            return _Channel(name, channel.topic, decode)
        if name == ROS2_ODOMETRY:
            return _Channel(name, channel.topic, self._ros_decoder(channel, schema))
        near = _near_schema_name(name)
        if near is not None and (name, channel.topic) not in self.hinted:
            self.hinted.add((name, channel.topic))
            self.notes.add(
                "schema name close to a v1 name",
                f"schema {name!r} on {channel.topic} is not a v1 schema name (did you mean "
                f"{near!r}?): its messages are skipped as foreign",
            )
        return _Channel(name, channel.topic, None)

    def _ros_decoder(self, channel: Channel, schema: Schema | None) -> _Decoder | None:
        if self.ros is None:
            from mcap_ros2.decoder import DecoderFactory

            self.ros = DecoderFactory()
        try:
            # mcap_ros2's message-definition parser prints each bad line to stderr before it
            # raises: the reason goes into the warning instead.
            with redirect_stderr(io.StringIO()):
                ros_decode = self.ros.decoder_for(channel.message_encoding, schema)
        except Exception as exc:  # mcap_ros2 raises several kinds on bad schemas
            return _failing(f"cannot parse the ros2msg schema ({_describe(exc)})")
        if ros_decode is None:  # not ros2msg/cdr: foreign, skipped and counted
            return None
        topic = channel.topic
        topic_drone = self.ros_params.topic_drone
        fallbacks = self.ros_fallback

        def from_cdr(data: bytes, log_time: int) -> Record:
            try:
                msg = ros_decode(data)
            except Exception as exc:  # a bad CDR blob raises anything
                raise RecordError(f"not valid CDR ({_describe(exc)})") from None
            spec, fallback = ros_drone_ids(msg, topic, topic_drone)
            if fallback != spec:
                fallbacks.setdefault((topic, spec), fallback)
            return odometry_from_ros(msg, topic, spec)

        return from_cdr

    def _salvage(self, f: IO[bytes], start: int, size: int) -> int:
        """Read the complete messages of the chunk the file ends inside; how many."""
        f.seek(start)
        tail = f.read(min(size - start, _SALVAGE_LIMIT))
        if start == 0 and tail.startswith(MCAP0_MAGIC):
            tail = tail[len(MCAP0_MAGIC) :]
        before = self.read
        for record in _cut_chunk_records(tail):
            self._record(record)
        return self.read - before

    def _damage(self, exc: Exception, at_end: bool, salvaged: int = 0) -> None:
        if at_end:
            where = "the file ends before its footer"
        elif isinstance(exc, RecordLengthLimitExceeded):
            where = f"a record is longer than the rest of the file: {exc}"
        else:
            where = _describe(exc)
        if salvaged:
            where += f"; {salvaged} of them from the cut last chunk"
        self.notes.add("truncated", f"truncated: {self.read} messages recovered ({where})")


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_records(chunk: Chunk) -> list[Any]:
    """``mcap``'s ``breakup_chunk(chunk, validate_crc=True)``, with Message records unpacked
    in one step each instead of five reads.

    Channels and schemas are read by ``mcap`` itself, from where the chunk's stream stands.
    At the first record that is not well formed (cut, or shorter than its fields) the whole
    chunk is handed to ``breakup_chunk``, so damage gives exactly its records or its error.
    """
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)  # decompress, check CRC
    buf = stream.read(size) if size else b""
    try:
        records, complete = _parse_records(buf)
    except Exception:  # a cut channel or schema: mcap's own reading decides
        complete = False
    if not complete:
        return breakup_chunk(chunk, validate_crc=True)
    return records


def _parse_records(buf: bytes) -> tuple[list[Any], bool]:
    """The records of a chunk's (decompressed) content, up to the first one that is not
    complete; and whether every byte was a complete record."""
    size = len(buf)
    records: list[Any] = []
    pos = 0
    while pos < size:
        if pos + 9 > size:
            return records, False
        opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
        body, end = pos + 9, pos + 9 + length
        if end > size:
            return records, False
        if opcode == Opcode.MESSAGE:
            if length < 22:
                return records, False
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(buf, body)
            records.append(
                Message(channel_id, log_time, buf[body + 22 : end], publish_time, sequence)
            )
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            rest = io.BytesIO(buf)  # shares buf; no copy
            rest.seek(body)
            record_stream = ReadDataStream(rest)
            kind = Channel if opcode == Opcode.CHANNEL else Schema
            records.append(kind.read(record_stream))
            if body + record_stream.count != end:
                return records[:-1], False
        # any other record type is not expected in a chunk: skipped, as mcap does
        pos = end
    return records, True


_SALVAGE_LIMIT = 256 * 1024 * 1024
"""At most this much of a cut chunk is read back (a chunk is 64 KiB to a few MiB; a larger
"chunk" is a damaged length field, and its start is all that could be meaningful)."""

_CHUNK_HEAD = struct.Struct("<QQQII")
"""Chunk record fields up to the compression name: message start and end time, uncompressed
size, uncompressed CRC, length of the compression name."""


def _cut_chunk_records(tail: bytes) -> list[Any]:
    """The complete records at the start of a Chunk record the file ends inside (``tail``
    starts at its opcode): a crash mid-chunk loses the chunk's end, not all of it.

    The compressed data is decompressed as far as it goes (zstd and lz4 decode block by
    block; an uncompressed chunk is already readable). Its CRC covers the whole chunk and
    cannot be checked; every message is still validated like any other. Returns [] when
    ``tail`` is not the start of a chunk.
    """
    if len(tail) < 9 + _CHUNK_HEAD.size or tail[0] != Opcode.CHUNK:
        return []
    pos = 9
    *_, name_length = _CHUNK_HEAD.unpack_from(tail, pos)
    pos += _CHUNK_HEAD.size
    compression = tail[pos : pos + name_length].decode("utf-8", "replace")
    pos += name_length + 8  # the name, then the records' byte length
    data = tail[pos:]
    try:
        if compression == "":
            content = data
        elif compression == "zstd":
            import zstandard

            content = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "lz4":
            import lz4.frame

            content = lz4.frame.LZ4FrameDecompressor().decompress(data)
        else:
            return []
        records, _ = _parse_records(content)
    except Exception:  # damaged, not just cut: nothing to salvage
        return []
    return records


_Decoder = Callable[[bytes, int], Record]
"""(message data, log time in ns) -> record."""


class _Channel(NamedTuple):
    schema: str
    topic: str
    decode: _Decoder | None  # None: a foreign schema, counted and skipped


def _json_decoder(
    name: str, message_encoding: str, ignored: Callable[[str, int], None]
) -> _Decoder:
    """Decode a JSON message of schema ``name``. Fields the spec does not list are ignored
    (a third-party logger may add e.g. ``frame_id``) and reported through ``ignored``: the
    message is kept, and a misspelt optional field still shows up as a counted warning."""
    if message_encoding != "json":
        return _failing(f"message encoding is {message_encoding!r}, not 'json'")
    build = decoder(name)
    known = frozenset(schema_of(name)["properties"])

    def from_json(data: bytes, log_time: int) -> Record:
        try:
            obj = _loads(data)
        except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
            raise RecordError(f"not JSON ({exc})") from None
        except RecursionError:  # json gives up on deep nesting by recursing out of stack
            raise RecordError("not JSON (nested too deeply)") from None
        record = build(obj)
        if not known.issuperset(obj):
            ignored(sorted(set(obj) - known)[0], log_time)
        return record

    return from_json


_decode_json = json.JSONDecoder().decode


def _loads(data: bytes) -> Any:
    """``json.loads(data)``, without its encoding detection when the data starts like a UTF-8
    object: ``json.loads`` picks UTF-8 for any data whose first two bytes are ``{`` and not
    NUL (no BOM, no UTF-16/32) and decodes it as below."""
    if data[:1] == b"{" and len(data) >= 4 and data[1]:
        return _decode_json(data.decode("utf-8", "surrogatepass"))
    return json.loads(data)


def _failing(reason: str) -> _Decoder:
    def fail(data: bytes, log_time: int) -> Record:
        raise RecordError(reason)

    return fail


def _describe(exc: Exception) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _check_stamps(scan: _Scan, path: Path) -> None:
    """LogError when the stamps look like nanoseconds written as seconds (a real logger
    mistake). It is an error, not a warning: every interval would be 1e9 times too long, so
    odometry noise, attaching and the online estimator's lag would all be meaningless, and
    dividing by 1e9 is the writer's fix to make, not the reader's guess."""
    beyond = scan.stamps_beyond
    if beyond and len(beyond) >= len(scan.entries):
        n = len(beyond) + len(scan.entries)
        raise LogError(
            f"{path}: stamps look like nanoseconds written as seconds: {len(beyond)} of {n} "
            f"messages have a stamp beyond ±{MAX_ABS_STAMP_S:g} s (year ~33700; "
            f"{beyond[0].split(', ')[-1]}); v1 stamps are seconds: divide them by 1e9"
        )
    stamps: dict[str, list[float]] = {}
    for e in scan.entries:
        if isinstance(e.record, Odometry):
            stamps.setdefault(e.record.drone, []).append(e.stamp)
    steps: list[float] = []
    for one in stamps.values():
        one.sort()
        steps.extend(b - a for a, b in zip(one, one[1:], strict=False) if b > a)
    if steps and (median := statistics.median(steps)) > NANOSECOND_LIKE_INTERVAL_S:
        raise LogError(
            f"{path}: stamps look like nanoseconds written as seconds: Odometry comes every "
            f"{median:.3g} s (median interval); v1 stamps are seconds: divide them by 1e9"
        )


_LISTED = 5
"""Ids named in one error message, at most."""


def _listed(ids: Iterable[str]) -> str:
    ids = sorted(ids)
    more = f", ... ({len(ids)} in all)" if len(ids) > _LISTED else ""
    return ", ".join(ids[:_LISTED]) + more


def _choose_ros_ids(entries: list[_Entry], fallback: dict[tuple[str, str], str]) -> list[_Entry]:
    """The ROS 2 odometry's drone ids: the log format's (``child_frame_id``, else the topic's
    first segment), unless the fallback rules' (namespace, frame prefix: see
    ``docs/log-format.md``) are more of the ids the measurements name. A log following the
    spec gets exactly the spec's ids; one whose drones all say ``base_link`` keeps telling
    them apart by topic."""
    named = {d for e in entries if not isinstance(e.record, Odometry) for d in drones_of(e.record)}
    if not named:  # nothing to match: the fallback keeps drones apart (base_link everywhere)
        use_spec = False
    else:
        spec_ids, fallback_ids = set(), set()
        for e in entries:
            if isinstance(e.record, Odometry):
                d = e.record.drone
                spec_ids.add(d)
                fallback_ids.add(fallback.get((e.topic, d), d) if e.schema == ROS2_ODOMETRY else d)
        use_spec = len(named & spec_ids) >= len(named & fallback_ids)
    if use_spec:
        return entries
    out = []
    for e in entries:
        r = e.record
        if e.schema == ROS2_ODOMETRY and isinstance(r, Odometry):
            other = fallback.get((e.topic, r.drone))
            if other is not None:
                e = e._replace(record=dataclasses.replace(r, drone=other))
        out.append(e)
    return out


def _check_ids(entries: list[_Entry], notes: _Warnings) -> list[_Entry]:
    """Drop records naming a drone without Odometry, or using a drone id as an emitter id;
    warn (and keep them) when one drone's Odometry comes on several topics: increments
    between two sources mix their odometry frames.

    Raises:
        LogError: drones named by more than one record have no Odometry while Odometry of
            drones named by no record exists: the log's ids do not match (ROS 2 drones that
            all say ``child_frame_id: base_link`` on topics without a namespace), and
            skipping would drop most of the log. A single stray record is skipped: one
            message never ends a read.
    """
    topics: dict[str, set[str]] = {}
    for e in entries:
        if isinstance(e.record, Odometry):
            topics.setdefault(e.record.drone, set()).add(e.topic)
    drones = set(topics)
    named: dict[str, int] = {}
    for e in entries:
        if not isinstance(e.record, Odometry):
            for d in drones_of(e.record):
                named[d] = named.get(d, 0) + 1
    missing = {d for d, n in named.items() if d not in drones and n > 1}
    unnamed = drones - set(named)
    if missing and unnamed:
        sources = sorted({t for d in unnamed for t in topics[d]})
        raise LogError(
            f"{notes.path}: measurements name drones that have no Odometry ({_listed(missing)})"
            f", while the Odometry of {_listed(unnamed)} (on {_listed(sources)}) is named by "
            "no measurement: the drone ids do not match. For ROS 2 odometry, put each drone "
            "in a topic namespace (/d0/odom) or a frame prefix (d0/base_link), or map topics "
            'in the configuration: [ros] topic_drone = { "/uav/odom" = "d0" }'
        )
    for drone, on in sorted(topics.items()):
        if len(on) > 1:
            notes.add(
                "drone has Odometry on several topics",
                f"drone {drone} has Odometry on {len(on)} topics ({', '.join(sorted(on)[:3])}"
                f"{', ...' if len(on) > 3 else ''}): increments between them mix odometry frames",
            )
    kept = []
    for e in entries:
        record = e.record
        if not isinstance(record, Odometry):
            absent = [d for d in drones_of(record) if d not in drones]
            if absent:
                notes.skip(e.schema, e.topic, e.log_time, f"drone has no Odometry ({absent[0]})")
                continue
        emitter = emitter_of(record)
        if emitter is not None and emitter in drones:
            notes.skip(
                e.schema, e.topic, e.log_time, f"id is both a drone and an emitter ({emitter})"
            )
            continue
        kept.append(e)
    return kept
