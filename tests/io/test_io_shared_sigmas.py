"""Equal per-axis sigmas of many messages share one tuple; every record stays what it was."""

from __future__ import annotations

import pytest

from rfgraph.errors import RecordError
from rfgraph.io.codec import decode


def _odometry(stamp: float, **extra) -> dict:
    return {"stamp": stamp, "drone": "d0", "position": [1.0, 2.0, 3.0],
            "orientation": [0.0, 0.0, 0.0, 1.0], **extra}  # fmt: skip


def test_equal_sigmas_share_one_tuple():
    a = decode("rfgraph.Odometry", _odometry(0.0, sigma_position=[0.25, 0.25, 0.5]))
    b = decode("rfgraph.Odometry", _odometry(0.1, sigma_position=[0.25, 0.25, 0.5]))
    assert a.sigma_position_m == (0.25, 0.25, 0.5)
    assert b.sigma_position_m is a.sigma_position_m
    c = decode("rfgraph.Odometry", _odometry(0.2, sigma_position=[0.25, 0.25, 0.75]))
    assert c.sigma_position_m == (0.25, 0.25, 0.75)


def test_shared_sigmas_change_no_record():
    decode("rfgraph.Odometry", _odometry(0.0, sigma_rotation=[1.0, 1.0, 1.0]))
    ints = decode("rfgraph.Odometry", _odometry(0.1, sigma_rotation=[1, 1, 1]))
    assert ints.sigma_rotation_rad == (1.0, 1.0, 1.0)
    assert all(type(x) is float for x in ints.sigma_rotation_rad)
    scalar = decode("rfgraph.Odometry", _odometry(0.2, sigma_rotation=1.0))
    assert scalar.sigma_rotation_rad == (1.0, 1.0, 1.0)
    with pytest.raises(RecordError):
        decode("rfgraph.Odometry", _odometry(0.3, sigma_rotation=[1.0, 1.0, -1.0]))
    with pytest.raises(RecordError):
        decode("rfgraph.Odometry", _odometry(0.4, sigma_rotation=[True, True, True]))
    pose = decode(
        "rfgraph.PosePrior",
        {**_odometry(0.0), "sigma_position": [0.25, 0.25, 0.5], "sigma_rotation": 0.1},
    )
    assert pose.sigma_position_m == (0.25, 0.25, 0.5)
