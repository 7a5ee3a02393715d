"""The reader's fast paths give exactly what the general paths give, errors included."""

from __future__ import annotations

import json
import struct

import pytest
from mcap.records import Chunk
from mcap.stream_reader import StreamReader, breakup_chunk

from rfgraph.errors import RecordError
from rfgraph.io.reader import _chunk_records, _loads
from rfgraph.model import Odometry, Truth

JSON_CASES = [
    b'{"a":1}',
    b'{"a":NaN,"b":-Infinity}',
    b'{"a"',
    b'{\xff"a":1}',  # not UTF-8
    b'{"a":"\xed\xa0\x80"}',  # a UTF-8 encoded lone surrogate: json.loads lets it through
    b"{}",
    b'{"a":1} x',
    b'\xef\xbb\xbf{"a":1}',  # UTF-8 BOM
    '{"a":1}'.encode("utf-16-le"),
    '{"a":1}'.encode("utf-32"),
    b"[1,2]",
    b"{ }  ",
    b"{",
    b"",
]


def _outcome(loads, data: bytes) -> tuple[str, str]:
    try:
        return "ok", repr(loads(data))
    except ValueError as exc:
        return type(exc).__name__, str(exc)


@pytest.mark.parametrize("data", JSON_CASES)
def test_loads_is_json_loads(data: bytes) -> None:
    assert _outcome(_loads, data) == _outcome(json.loads, data)


def test_vectors_keep_their_checks_on_the_fast_path() -> None:
    q = (0.0, 0.0, 0.0, 1.0)
    assert Odometry(0.0, "d", [1.0, 2.0, 3.0], q).odom_p_body_m == (1.0, 2.0, 3.0)
    ints = Truth(0.0, [1, 2, 3], drone="d").base_p_m
    assert ints == (1.0, 2.0, 3.0) and all(type(x) is float for x in ints)
    for bad, reason in [
        ([1.0, float("nan"), 3.0], "position[1] is NaN"),
        ([1.0, 2.0, float("inf")], "position[2] is infinite"),
        ([True, 2.0, 3.0], "position[0] is not a number"),
        ([1.0, 2.0], "position must be a list of 3 numbers"),
    ]:
        with pytest.raises(RecordError, match=reason.replace("[", r"\[").replace("]", r"\]")):
            Odometry(0.0, "d", bad, q)


def _chunk(data: bytes) -> Chunk:
    return Chunk(
        compression="",
        data=data,
        message_end_time=0,
        message_start_time=0,
        uncompressed_crc=0,
        uncompressed_size=len(data),
    )


def _record(opcode: int, body: bytes, length: int | None = None) -> bytes:
    return struct.pack("<BQ", opcode, len(body) if length is None else length) + body


def _message(channel: int, log_time: int, data: bytes) -> bytes:
    return _record(0x05, struct.pack("<HIQQ", channel, 7, log_time, log_time + 1) + data)


def _channel(channel: int, topic: str) -> bytes:
    def s(text: str) -> bytes:
        return struct.pack("<I", len(text)) + text.encode()

    return _record(0x04, struct.pack("<HH", channel, 1) + s(topic) + s("json") + b"\0" * 4)


def _outcome_of(read, chunk: Chunk) -> tuple[str, object]:
    try:
        return "ok", read(chunk)
    except Exception as exc:  # whatever mcap raises, the fast path must raise the same
        return type(exc).__name__, str(exc)


GOOD = _channel(1, "/a") + _message(1, 10, b'{"x":1}') + _message(1, 11, b"")
CHUNKS = {
    "good": GOOD,
    "unknown record skipped": _record(0x0C, b"abc") + GOOD,
    "message cut": GOOD + _message(1, 12, b'{"x":2}')[:-3],
    "message shorter than its fields": GOOD + _record(0x05, b"\x01\x00\x00"),
    "header cut": GOOD + b"\x05\x01\x00",
    "channel cut": _channel(1, "/a")[:-6] + GOOD,
    "channel length lies": _record(0x04, _channel(1, "/a")[9:], length=3) + GOOD,
    "unknown record cut": GOOD + _record(0x0C, b"abc", length=10),
    "empty": b"",
}


@pytest.mark.parametrize("name", sorted(CHUNKS))
def test_chunk_records_are_breakup_chunk(name: str) -> None:
    chunk = _chunk(CHUNKS[name])
    expected = _outcome_of(lambda c: breakup_chunk(c, validate_crc=True), chunk)
    assert _outcome_of(_chunk_records, chunk) == expected


def test_chunk_records_of_a_written_log_are_breakup_chunk(tmp_path) -> None:
    from rfgraph.datasets import preset, simulate, write_flight

    path = tmp_path / "flight.mcap"
    write_flight(simulate(preset("default", seed=2, duration=20.0)), path)
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks
    for chunk in chunks:
        assert _chunk_records(chunk) == breakup_chunk(chunk, validate_crc=True)
