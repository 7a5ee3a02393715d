"""LogWriter: schemas and channels registered once, default topics and log times."""

from __future__ import annotations

import io
import json

import pytest
from io_samples import Q_UNIT, every_kind
from mcap.reader import make_reader

from rfgraph.errors import LogError
from rfgraph.io import DEFAULT_TOPICS, LogWriter, write_log
from rfgraph.io.codec import encode
from rfgraph.io.schema import schema_bytes
from rfgraph.model import Odometry, Range


def test_schemas_and_channels_are_registered_once(tmp_path):
    path = tmp_path / "log.mcap"
    with LogWriter(path) as w:
        for i in range(5):
            w.write(Odometry(i * 1.0, "d1", (0, 0, 0), Q_UNIT))
            w.write(Range(i * 1.0, "d1", 3.0, 0.1, emitter="e1"))
            w.write(Range(i * 1.0, "d1", 3.0, 0.1, emitter="e1"), topic="/d1/uwb")
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert sorted(schemas) == ["rfgraph.Odometry", "rfgraph.Range"]
    for name, s in schemas.items():
        assert s.encoding == "jsonschema"
        assert s.data == schema_bytes(name)
    channels = sorted((c.topic, c.message_encoding) for c in summary.channels.values())
    assert channels == [("/d1/uwb", "json"), ("/odometry", "json"), ("/range", "json")]
    assert summary.statistics.message_count == 15


def test_every_kind_goes_to_its_default_topic_with_log_time_from_stamp(tmp_path):
    path = tmp_path / "log.mcap"
    records = every_kind()
    assert write_log(path, records) == len(records)
    with open(path, "rb") as f:
        got = [
            (s.name, c.topic, m.log_time, json.loads(m.data))
            for s, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]
    assert got == [
        (r.SCHEMA, DEFAULT_TOPICS[r.SCHEMA], round(r.stamp * 1e9), encode(r)) for r in records
    ]


def test_explicit_topic_and_log_time(tmp_path):
    path = tmp_path / "log.mcap"
    with LogWriter(path) as w:
        w.write(Odometry(1.5, "d1", (0, 0, 0), Q_UNIT), topic="/d1/vio", log_time_ns=1_600_000_000)
    with open(path, "rb") as f:
        [(_, channel, message)] = list(make_reader(f).iter_messages())
    assert (channel.topic, message.log_time, message.publish_time) == (
        "/d1/vio",
        1_600_000_000,
        1_600_000_000,
    )


def test_a_binary_file_is_finished_but_left_open():
    buf = io.BytesIO()
    with LogWriter(buf) as w:
        w.write(Odometry(0.0, "d1", (0, 0, 0), Q_UNIT))
    assert not buf.closed
    buf.seek(0)
    assert make_reader(buf).get_summary().statistics.message_count == 1


def test_writing_after_close_and_negative_log_times_are_errors(tmp_path):
    w = LogWriter(tmp_path / "log.mcap")
    with pytest.raises(LogError, match="negative log time"):
        w.write(Odometry(-1.0, "d1", (0, 0, 0), Q_UNIT))
    w.close()
    w.close()  # closing twice is harmless
    with pytest.raises(LogError, match="closed"):
        w.write(Odometry(0.0, "d1", (0, 0, 0), Q_UNIT))


def test_the_file_is_finished_when_the_with_block_raises(tmp_path):
    path = tmp_path / "log.mcap"
    with pytest.raises(RuntimeError), LogWriter(path) as w:
        w.write(Odometry(0.0, "d1", (0, 0, 0), Q_UNIT))
        raise RuntimeError("boom")
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 1


def test_a_stamp_beyond_the_mcap_log_time_is_a_log_error(tmp_path):
    """MCAP log times are unsigned 64-bit ns (was OverflowError / struct.error)."""
    with LogWriter(tmp_path / "log.mcap") as w:
        with pytest.raises(LogError, match=r"beyond the largest MCAP log time \(1\.845e\+10 s\)"):
            w.write(Odometry(1e11, "d1", (0, 0, 0), Q_UNIT))
        with pytest.raises(LogError, match="beyond the largest MCAP log time"):
            w.write(Odometry(1.0, "d1", (0, 0, 0), Q_UNIT), log_time_ns=2**64)
        w.write(Odometry(1.0, "d1", (0, 0, 0), Q_UNIT), log_time_ns=2**64 - 1)
        w.write(Odometry(1.0, "d1", (0, 0, 0), Q_UNIT))  # the writer is still usable
    with open(tmp_path / "log.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"compression": "gzip"}, "unknown compression 'gzip' (known: 'zstd', 'lz4', 'none')"),
        ({"chunk_size": 0}, "chunk_size must be a positive number of bytes, got 0"),
        ({"chunk_size": 1.5}, "chunk_size must be a positive number of bytes, got 1.5"),
    ],
)
def test_bad_writer_arguments_are_log_errors(tmp_path, kwargs, message):
    with pytest.raises(LogError) as caught:
        LogWriter(tmp_path / "log.mcap", **kwargs)
    assert str(caught.value) == message
    assert not (tmp_path / "log.mcap").exists()  # refused before anything is created


def test_an_output_that_cannot_be_written_is_a_log_error(tmp_path):
    with pytest.raises(LogError, match=r"^cannot write '.*': Is a directory$"):
        LogWriter(tmp_path)
    with pytest.raises(LogError, match=r"^cannot write '.*nowhere/log\.mcap': No such file"):
        LogWriter(tmp_path / "nowhere" / "log.mcap")
    with pytest.raises(TypeError, match="output must be a path or a binary file, got None"):
        LogWriter(None)


def test_writing_what_is_not_a_record_is_a_type_error(tmp_path):
    with LogWriter(tmp_path / "log.mcap") as w:
        with pytest.raises(TypeError, match="not a record of rfgraph.model: {'stamp': 1}"):
            w.write({"stamp": 1})
        odo = Odometry(1.0, "d1", (0, 0, 0), Q_UNIT)
        with pytest.raises(TypeError, match="topic must be a non-empty string, got 3"):
            w.write(odo, topic=3)
        with pytest.raises(TypeError, match="log_time_ns must be an int, got 1.5"):
            w.write(odo, log_time_ns=1.5)
