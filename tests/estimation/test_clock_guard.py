"""A shared-clock estimator refuses a log whose receivers run on their own clocks, with the size
of the error; both estimators take such logs."""

from __future__ import annotations

import math

import pytest

from rfgraph.cli import main
from rfgraph.errors import EstimationError
from rfgraph.estimation.clock_guard import SIGMAS, clock_bound_m, require_shared_clock
from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock, ClockOffset, Odometry, Tdoa

Q = (0.0, 0.0, 0.0, 1.0)


def tcxo(drone: str, **changes) -> Clock:
    kwargs: dict = dict(
        stamp=0.0,
        drone=drone,
        offset_sigma_s=20e-9,
        drift_sigma=50e-9,
        offset_density_s_per_sqrt_s=6e-10,
        drift_density_per_sqrt_s=1.2e-9,
    )
    kwargs.update(changes)
    return Clock(**kwargs)


def base_log(end_s: float = 120.0) -> list:
    odo = [Odometry(t, d, (t, 0.0, 0.0), Q) for t in (0.0, end_s) for d in ("d0", "d1")]
    return [*odo, Tdoa(1.0, "e0", "d0", "d1", 1e-7, 3e-9)]


def test_a_log_on_the_base_clock_passes_unchanged():
    records = base_log()
    assert require_shared_clock(records) == records


def test_clock_offsets_without_clocks_are_left_out():
    records = [*base_log(), ClockOffset(5.0, "d0", 0.0, 1e-9, peer="d1")]
    assert require_shared_clock(records) == base_log()


def test_clocks_are_refused_naming_the_drones_and_the_bound():
    with pytest.raises(EstimationError) as err:
        require_shared_clock([*base_log(), tcxo("d1"), tcxo("d0")])
    text = str(err.value)
    assert text.startswith("this log's receivers run on their own clocks (2 Clock messages for")
    assert "d0, d1" in text and "receiver-clock estimation is not in this version" in text
    # 3 sigma of the difference of two independent TCXOs after 120 s: sqrt(2) x one of them
    one = clock_bound_m(tcxo("d0"), 120.0)
    assert f"up to {math.sqrt(2) * one / 1000:.1f} km" in text
    assert "\n" not in text


def test_the_bound_of_one_clock():
    c = tcxo("d0", offset_s=1e-7, drift=1e-8)
    var = (20e-9) ** 2 + (50e-9 * 60) ** 2 + (6e-10) ** 2 * 60 + (1.2e-9) ** 2 * 60**3 / 3
    expected = SPEED_OF_LIGHT_M_S * (1e-7 + 1e-8 * 60 + SIGMAS * math.sqrt(var))
    assert clock_bound_m(c, 60.0) == pytest.approx(expected)
    assert clock_bound_m(tcxo("d0", drift_sigma=None), 60.0) is None


def test_a_null_prior_is_refused_as_unbounded():
    with pytest.raises(EstimationError, match="an unbounded amount .d1 with a null prior"):
        require_shared_clock([*base_log(), tcxo("d1", offset_sigma_s=None)])


def test_simulate_with_clocks_then_solve_online_estimates_them(tmp_path, capsys):
    # the online estimator estimates receiver clocks too (tests/estimation/test_online_clocks.py)
    log = tmp_path / "clocks.mcap"
    assert main(["simulate", "-o", str(log), "--duration", "20", "--clock", "tcxo"]) == 0
    assert main(["inspect", str(log)]) == 0
    assert "rfgraph.Clock" in capsys.readouterr().out
    assert main(["solve", str(log), "-o", str(tmp_path / "out"), "--online"]) == 0
    assert (tmp_path / "out" / "report.json").exists()


@pytest.mark.parametrize("path", ["replay", "add"])
def test_the_online_library_takes_a_clocked_log(path):
    from rfgraph.estimation.online import OnlineEstimator, replay

    records = [tcxo("d0"), *base_log()]
    if path == "replay":
        result, _ = replay(records)
    else:
        est = OnlineEstimator()
        for r in records:
            est.add(r)
        est.finish()
        result = est.result()
    assert "d0" in result.clocks
