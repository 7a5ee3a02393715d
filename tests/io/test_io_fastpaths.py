"""The reader's fast paths give exactly what the general paths give, errors included."""

from __future__ import annotations

import json

import pytest

from rfgraph.errors import RecordError
from rfgraph.io.reader import _loads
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
