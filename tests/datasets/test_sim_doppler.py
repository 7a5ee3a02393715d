"""The simulator's Doppler (log format v1.2): velocities, FDOA, continuous-wave emitters."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TINY

from rfgraph.datasets import preset, simulate
from rfgraph.datasets.doppler import body_velocity
from rfgraph.errors import ConfigError
from rfgraph.factors.fdoa import fdoa_residual_and_jacobians, rate_difference_m_s
from rfgraph.model import Fdoa, Odometry, Tdoa


def _flight(**changes):
    return simulate(preset("default", **({"duration_s": 20.0, "sensors__fdoa": True} | changes)))


def _pose(flight, drone, t):
    p, rot = flight.pose(drone, np.array([t]))
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot[0], p[0]
    return m


def test_noise_free_fdoa_is_the_factor_model_at_the_truth():
    flight = _flight(noise__fdoa_sigma_hz=TINY, noise__velocity_sigma_m_s=TINY)
    fdoa = [r for r in flight.records if isinstance(r, Fdoa)]
    assert len(fdoa) == 4 * 20 * 2  # 4 emitters at 1 Hz, two pairs per emission
    t_end = flight.scenario.duration_s
    worst = 0.0
    for r in fdoa[::7]:
        traj = flight.trajectories
        va = body_velocity(traj[r.receiver_a], np.array([r.stamp]), t_end)[0]
        vb = body_velocity(traj[r.receiver_b], np.array([r.stamp]), t_end)[0]
        res, *_ = fdoa_residual_and_jacobians(
            _pose(flight, r.receiver_a, r.stamp), _pose(flight, r.receiver_b, r.stamp),
            flight.base_p_emitter_m[r.emitter], rate_difference_m_s(r.fdoa_hz, r.carrier_hz),
            [(va, 1.0)], [(vb, 1.0)],
        )  # fmt: skip
        worst = max(worst, abs(res))
    assert worst < 1e-6  # m/s
    assert max(abs(r.fdoa_hz) for r in fdoa) > 1.0  # and there is Doppler to measure


def test_the_odometry_carries_the_body_velocity_with_its_noise():
    flight = _flight(noise__velocity_sigma_m_s=0.05)
    odo = [r for r in flight.records if isinstance(r, Odometry) and r.drone == "d1"]
    t = np.array([r.stamp for r in odo])
    true = body_velocity(flight.trajectories["d1"], t, flight.scenario.duration_s)
    err = np.array([r.body_v_m_s for r in odo]) - true
    assert odo[0].sigma_velocity_m_s == (0.05, 0.05, 0.05)
    assert 0.04 < err.std() < 0.06 and abs(err.mean()) < 0.01
    assert np.abs(true).max() > 2.0  # the drone moves (a 3 m/s climb)


def test_continuous_wave_emitters_give_fdoa_and_no_tdoa():
    flight = _flight(emitters__continuous_wave=2)
    by_kind = {
        kind: {r.emitter for r in flight.records if isinstance(r, kind)} for kind in (Tdoa, Fdoa)
    }
    assert by_kind == {Tdoa: {"e0", "e1"}, Fdoa: {"e0", "e1", "e2", "e3"}}


def test_fdoa_leaves_every_other_draw_unchanged():
    plain = simulate(preset("default", duration_s=10.0))
    doppler = _flight(duration_s=10.0)
    assert [r for r in plain.records if isinstance(r, Tdoa)] == [
        r for r in doppler.records if isinstance(r, Tdoa)
    ]
    for a, b in zip(
        (r for r in plain.records if isinstance(r, Odometry)),
        (r for r in doppler.records if isinstance(r, Odometry)),
        strict=True,
    ):
        assert (a.odom_p_body_m, a.stamp) == (b.odom_p_body_m, b.stamp)
        assert a.body_v_m_s is None and b.body_v_m_s is not None


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"emitters__continuous_wave": 5}, "continuous_wave"),
        ({"emitters__carrier_hz": 0.0}, "carrier_hz"),
    ],
)
def test_bad_doppler_options_are_clear_errors(changes, match):
    with pytest.raises(ConfigError, match=match):
        preset("default", sensors__fdoa=True, **changes)


def test_continuous_wave_emitters_need_fdoa():
    with pytest.raises(ConfigError, match="sensors.fdoa"):
        preset("default", emitters__continuous_wave=1)


def test_cli_simulate_writes_fdoa(tmp_path):
    from rfgraph.cli import main
    from rfgraph.io import open_log

    out = tmp_path / "f.mcap"
    argv = ["simulate", "-o", str(out), "--duration", "5", "--cw-emitters", "1"]
    assert main([*argv, "--fdoa-sigma-hz", "0.2"]) == 0
    counts = open_log(out).summary().counts
    assert counts["rfgraph.Fdoa"] == 4 * 5 * 2 and counts["rfgraph.Tdoa"] == 3 * 5 * 2
