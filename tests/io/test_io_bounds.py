"""Values that parse but cannot be meant: refused when a record is built, skipped and counted
when read, so that one absurd message never ends or spoils a solve."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from io_samples import Q_UNIT, ThirdPartyLog

from rfgraph.datasets import preset, simulate
from rfgraph.errors import RecordError
from rfgraph.estimation.batch import smooth
from rfgraph.io import open_log
from rfgraph.io.codec import encode
from rfgraph.model import (
    MAX_ABS_ALTITUDE_M,
    MAX_ABS_POSITION_M,
    MAX_ABS_STAMP_S,
    MAX_RANGE_M,
    MAX_SIGMA,
    SPEED_OF_LIGHT_M_S,
    Altitude,
    EmitterPrior,
    Odometry,
    PosePrior,
    Range,
    Tdoa,
    Truth,
)

C = SPEED_OF_LIGHT_M_S


@pytest.mark.parametrize(
    ("build", "reason"),
    [
        (lambda v: Altitude(1.0, "d", v, 1.0), "altitude is beyond ±100000 m, got "),
        (lambda v: Altitude(1.0, "d", 1.0, v), "sigma is above 1e+06 m, got "),
        (lambda v: Tdoa(1.0, "e", "a", "b", v, 1e-9), "tdoa is beyond ±0.0333564 s"),
        (lambda v: Tdoa(1.0, "e", "a", "b", 0.0, v), "sigma is above 0.00333564 s"),
        (lambda v: Range(1.0, "d", 1.0, v, peer="p"), "sigma is above 1e+06 m, got "),
        (lambda v: Range(1.0, "d", v, 1.0, emitter="e"), "range is above 1e+07 m, got "),
        (
            lambda v: PosePrior(1.0, "d", (v, 0.0, 0.0), Q_UNIT, 1.0, 1.0),
            "position[0] is beyond ±1e+07 m, got ",
        ),
        (lambda v: PosePrior(1.0, "d", (0.0,) * 3, Q_UNIT, 1.0, v), "sigma_rotation is above"),
        (
            lambda v: Odometry(1.0, "d", (0.0, v, 0.0), Q_UNIT),
            "position[1] is beyond ±1e+07 m, got ",
        ),
        (lambda v: Odometry(1.0, "d", (0.0,) * 3, Q_UNIT, (1.0, v, 1.0)), "sigma_position[1]"),
        (
            lambda v: EmitterPrior(1.0, "e", (0.0,) * 3, (None, v, 1.0)),
            "sigma[1] is above 1e+06",
        ),
        (lambda v: Truth(1.0, (0.0, 0.0, v), drone="d"), "position[2] is beyond ±1e+07 m"),
        (lambda v: Altitude(v, "d", 1.0, 1.0), "stamp is beyond ±1e+12 s, got "),
    ],
)
def test_an_absurd_value_is_refused_by_the_record(build, reason):
    with pytest.raises(RecordError) as caught:
        build(1e308)
    assert str(caught.value).startswith(reason)
    with pytest.raises(RecordError):
        build(-1e308 if "sigma" not in reason else 0.0)


def test_values_at_the_bounds_are_kept():
    """The bounds are inclusive, and a value at a bound is stored as given."""
    assert Altitude(-MAX_ABS_STAMP_S, "d", MAX_ABS_ALTITUDE_M, MAX_SIGMA).altitude_m == 1e5
    assert Tdoa(0.0, "e", "a", "b", -MAX_RANGE_M / C, MAX_SIGMA / C).tdoa_s == -MAX_RANGE_M / C
    assert Range(0.0, "d", MAX_RANGE_M, 1.0, emitter="e").range_m == MAX_RANGE_M
    far = (MAX_ABS_POSITION_M, -MAX_ABS_POSITION_M, 0.0)
    assert PosePrior(0.0, "d", far, Q_UNIT, MAX_SIGMA, MAX_SIGMA).base_p_body_m == far
    assert Odometry(0.0, "d", (1, 2, 3), Q_UNIT).odom_p_body_m == (1, 2, 3)  # ints pass too
    for value in (np.nextafter(MAX_ABS_ALTITUDE_M, np.inf), np.nextafter(MAX_SIGMA, np.inf)):
        with pytest.raises(RecordError):
            Altitude(0.0, "d", float(value), float(value))


@functools.cache
def _flight():
    return simulate(preset("default", duration=20.0, seed=3))


ABSURD = [  # (record type, field, value, the counted reason)
    (Altitude, "altitude", 1e308, "altitude is beyond ±100000 m"),
    (Altitude, "sigma", 1e308, "sigma is above 1e+06 m"),
    (Tdoa, "sigma", 1e308, "sigma is above 0.00333564 s (c·sigma 1e+06 m)"),
    (Tdoa, "tdoa", 1e308, "tdoa is beyond ±0.0333564 s (c·tdoa 1e+07 m)"),
    (Range, "sigma", 1e308, "sigma is above 1e+06 m"),
    (PosePrior, "position", [1e308, 0.0, 0.0], "position[0] is beyond ±1e+07 m"),
    (Odometry, "position", [0.0, 0.0, -1e308], "position[2] is beyond ±1e+07 m"),
    (Altitude, "stamp", 1e15, "stamp is beyond ±1e+12 s"),
]


def _log_with(path, replace):
    """The flight as a third party writes it, with ``replace(i, message)`` applied to every
    message (it returns the message, changed or not)."""
    log = ThirdPartyLog(path)
    for i, r in enumerate(_flight().records):
        message = replace(i, encode(r))
        log.add(r.SCHEMA, "/" + r.SCHEMA, message, r.stamp)
    log.finish()
    return open_log(path)


def _index_of(kind, nth=5):
    """The index of the ``nth`` record of ``kind`` (a peer Range for Range)."""
    found = [
        i
        for i, r in enumerate(_flight().records)
        if isinstance(r, kind) and (kind is not Range or r.peer is not None)
    ]
    return found[min(nth, len(found) - 1)]


@pytest.mark.parametrize(("kind", "field", "value", "reason"), ABSURD)
def test_one_absurd_message_is_skipped_and_counted(tmp_path, kind, field, value, reason):
    at = _index_of(kind)

    def replace(i, message):
        return message | {field: value} if i == at else message

    log = _log_with(tmp_path / "absurd.mcap", replace)
    assert log.summary().warnings == {f"skipped {kind.SCHEMA}: {reason}": 1}
    assert len(log) == len(_flight().records) - 1
    assert _flight().records[at] not in set(log.records())


def test_absurd_messages_do_not_change_the_solve(tmp_path):
    """Four absurd messages cost the solve exactly those four messages."""
    ats = {
        _index_of(kind, 3 + n): (field, value)
        for n, (kind, field, value, _) in enumerate(ABSURD[:6])
    }

    def spoiled(i, message):
        if i in ats:
            field, value = ats[i]
            return message | {field: value}
        return message

    log = _log_with(tmp_path / "absurd.mcap", spoiled)
    assert sum(log.summary().warnings.values()) == len(ats)
    without = [r for i, r in enumerate(_flight().records) if i not in ats]
    got, want = smooth(log), smooth(without)
    assert got.emitters.keys() == want.emitters.keys()
    for e, est in got.emitters.items():
        assert est.status == want.emitters[e].status
        np.testing.assert_array_equal(est.base_p_emitter_m, want.emitters[e].base_p_emitter_m)
