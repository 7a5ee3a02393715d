"""Damaged logs: cut mid-write, never finished, flipped bytes, unchunked files."""

from __future__ import annotations

import io

import pytest
from io_samples import ThirdPartyLog, log_bytes, odometry_track
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from rfgraph.errors import LogError
from rfgraph.io import LogWriter, open_log

RECORDS = odometry_track(300)  # 600 messages, in stamp order
CHUNKED = dict(chunk_size=2048)


def complete_messages(data: bytes) -> list[tuple[int, int]]:
    """(end offset, messages) of each chunk, or of each unchunked message, in file order."""
    f = io.BytesIO(data)
    out = []
    try:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                n = sum(isinstance(r, Message) for r in breakup_chunk(record))
                out.append((f.tell(), n))
            elif isinstance(record, Message):
                out.append((f.tell(), 1))
    except Exception:  # the end of a cut file
        pass
    return out


def expected_after_cut(full: bytes, cut: int) -> int:
    return sum(n for end, n in complete_messages(full) if end <= cut)


def open_bytes(tmp_path, data: bytes, **kwargs):
    path = tmp_path / "damaged.mcap"
    path.write_bytes(data)
    return open_log(path, **kwargs)


FULL = log_bytes(RECORDS, **CHUNKED)
CHUNK_ENDS = [end for end, _ in complete_messages(FULL)]
CUTS = {
    "after the magic": 8,
    "in the header": 20,
    "in the first chunk": CHUNK_ENDS[0] - 10,
    "at a chunk boundary": CHUNK_ENDS[3],
    "in chunk 5": (CHUNK_ENDS[4] + CHUNK_ENDS[5]) // 2,
    "in the last chunk": CHUNK_ENDS[-1] - 1,
    "in the summary": (CHUNK_ENDS[-1] + len(FULL)) // 2,
    "in the footer": len(FULL) - 10,
    "in the closing magic": len(FULL) - 3,
}


@pytest.mark.parametrize("cut", CUTS.values(), ids=CUTS.keys())
def test_a_cut_file_keeps_every_complete_chunk(tmp_path, cut):
    log = open_bytes(tmp_path, FULL[:cut])
    n = expected_after_cut(FULL, cut)
    assert list(log.records()) == RECORDS[:n]
    [line] = log.warnings
    assert line.startswith(f"truncated: {n} messages recovered (")
    assert log.summary().warnings == {"truncated": 1}


def test_the_cut_points_cover_partial_and_full_recovery():
    counts = [expected_after_cut(FULL, cut) for cut in CUTS.values()]
    assert counts[0] == 0
    assert 0 < counts[4] < len(RECORDS)
    assert counts[-1] == len(RECORDS)


def test_strict_raises_on_a_cut_file(tmp_path):
    with pytest.raises(LogError, match="truncated: "):
        open_bytes(tmp_path, FULL[: CUTS["in chunk 5"]], strict=True)


def test_an_unfinished_writer(tmp_path):
    buf = io.BytesIO()
    writer = LogWriter(buf, **CHUNKED)
    for r in RECORDS:
        writer.write(r)
    data = buf.getvalue()  # the drone crashed: close() never ran
    n = sum(k for _, k in complete_messages(data))
    assert 0 < n < len(RECORDS)
    log = open_bytes(tmp_path, data)
    assert list(log.records()) == RECORDS[:n]
    assert log.warnings == [f"truncated: {n} messages recovered (the file ends before its footer)"]


def test_flush_puts_every_record_so_far_on_disk(tmp_path):
    buf = io.BytesIO()
    writer = LogWriter(buf)
    for r in RECORDS[:51]:
        writer.write(r)
    writer.flush()
    log = open_bytes(tmp_path, buf.getvalue())
    assert list(log.records()) == RECORDS[:51]


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_a_damaged_chunk_is_skipped_and_reading_goes_on(tmp_path, compression):
    good = log_bytes(RECORDS, compression=compression, **CHUNKED)
    in_chunk = [k for _, k in complete_messages(good)]
    summary = make_reader(io.BytesIO(good)).get_summary()
    third = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[2]
    data = bytearray(good)
    data[third.chunk_start_offset + third.chunk_length - 5] ^= 0xFF  # inside its records
    log = open_bytes(tmp_path, bytes(data))
    [line] = log.warnings
    assert line.startswith("damaged chunk skipped: log time ")
    assert log.summary().warnings == {"damaged chunk": 1}
    recovered = list(log.records())
    assert len(recovered) == len(RECORDS) - in_chunk[2]
    assert recovered == [r for r in RECORDS if r in set(recovered)]


def test_a_damaged_first_chunk_loses_only_its_messages(tmp_path):
    # The first chunk also holds the channel and schema records: the summary's copies serve.
    data = bytearray(FULL)
    summary = make_reader(io.BytesIO(FULL)).get_summary()
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data[first.chunk_start_offset + first.chunk_length - 5] ^= 0xFF
    log = open_bytes(tmp_path, bytes(data))
    first_count = complete_messages(FULL)[0][1]
    recovered = list(log.records())
    assert len(recovered) == len(RECORDS) - first_count
    assert log.summary().warnings == {"damaged chunk": 1}


def unchunked(tmp_path) -> bytes:
    path = tmp_path / "unchunked.mcap"
    log = ThirdPartyLog(path, use_chunking=False)
    for i in range(50):
        t = i * 0.1
        log.add(
            "rfgraph.Odometry",
            "/odom",
            {"stamp": t, "drone": "d1", "position": [i, 0, 0], "orientation": [0, 0, 0, 1]},
            t,
        )
    log.finish()
    return path.read_bytes()


def test_an_unchunked_file(tmp_path):
    log = open_bytes(tmp_path, unchunked(tmp_path))
    assert len(log) == 50
    assert log.warnings == []


def test_a_cut_unchunked_file(tmp_path):
    full = unchunked(tmp_path)
    cut = len(full) // 2
    n = expected_after_cut(full, cut)
    assert 0 < n < 50
    log = open_bytes(tmp_path, full[:cut])
    assert [r.odom_p_body_m[0] for r in log.records()] == [float(i) for i in range(n)]
    assert log.warnings[0].startswith(f"truncated: {n} messages recovered")


def test_progress_has_no_total_for_a_cut_file(tmp_path):
    calls = []
    open_bytes(tmp_path, FULL[: CUTS["in chunk 5"]], progress=lambda n, t: calls.append(t))
    assert calls and set(calls) == {None}


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_a_file_cut_inside_a_big_chunk_keeps_its_complete_records(tmp_path, compression):
    """Third-party writers default to 1 MiB chunks: a crash while one is written must not
    lose all of it. zstd and lz4 decode block by block, so the cut chunk's start is read."""
    records = odometry_track(2500)  # 5000 messages: one chunk of about 1 MiB
    full = log_bytes(records, chunk_size=1 << 20, compression=compression)
    [(end, n)] = complete_messages(full)[:1]
    cut = end * 2 // 3  # inside the first chunk's records
    log = open_bytes(tmp_path, full[:cut])
    got = list(log.records())
    assert 0 < len(got) < n
    assert got == records[: len(got)]
    [line] = log.warnings
    assert line.startswith(f"truncated: {len(got)} messages recovered (")
    assert line.endswith(f"; {len(got)} of them from the cut last chunk)")


def test_a_cut_chunk_after_complete_ones_adds_to_them(tmp_path):
    records = odometry_track(2500)
    full = log_bytes(records, chunk_size=64 * 1024, compression="none")
    chunks = complete_messages(full)
    whole = sum(n for _, n in chunks[:3])
    cut = (chunks[2][0] + chunks[3][0]) // 2  # half way into the fourth chunk
    log = open_bytes(tmp_path, full[:cut])
    got = list(log.records())
    assert whole < len(got) < whole + chunks[3][1]
    assert got == records[: len(got)]


def test_garbage_after_the_last_chunk_is_not_read_as_records(tmp_path):
    full = log_bytes(RECORDS, **CHUNKED)
    cut = CHUNK_ENDS[2]
    data = full[:cut] + b"\x06" + bytes(range(200))  # a chunk opcode, then noise
    log = open_bytes(tmp_path, data)
    assert list(log.records()) == RECORDS[: expected_after_cut(FULL, cut)]
