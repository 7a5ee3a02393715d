"""Property test: any scenario in the Monte Carlo ranges simulates into a well-formed flight."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rfgraph.datasets import DroneSpec, TrajectorySpec, preset, simulate, vary
from rfgraph.model import Odometry, Tdoa

PLANS = [
    TrajectorySpec(shape="loop", radius_m=120.0, wobble_rad=0.03),
    TrajectorySpec(shape="lawnmower", lanes=2, lane_length_m=80.0, lane_spacing_m=20.0),
    TrajectorySpec(shape="waypoints", waypoints_m=((30.0, 0.0, 20.0), (0.0, 30.0, 40.0))),
    TrajectorySpec(shape="static"),
]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(1, 12),
    shapes=st.lists(st.integers(0, 3), min_size=12, max_size=12),
    sigma_ns=st.floats(1.0, 30.0),
    outliers=st.floats(0.0, 0.1),
    duration=st.floats(0.05, 12.0),
    hearing=st.floats(50.0, 3000.0),
    seed=st.integers(0, 2**32),
)
def test_any_scenario_gives_a_well_formed_flight(
    n, shapes, sigma_ns, outliers, duration, hearing, seed
):
    drones = tuple(
        DroneSpec(f"d{i}", (3.0 * i, 0.0, 0.0), 0.5 * i, PLANS[shapes[i]]) for i in range(n)
    )
    sc = vary(
        preset("default"),
        drones=drones,
        tdoa_sigma_s=sigma_ns * 1e-9,
        outlier_fraction=outliers,
        duration_s=duration,
        hearing_range_m=hearing,
        emitter_ranges=True,
        seed=seed,
    )
    f = simulate(sc)
    stamps = np.array([r.stamp for r in f.records])
    assert np.all(np.diff(stamps) >= 0)
    odo = [r for r in f.records if isinstance(r, Odometry)]
    assert len(odo) == n * (int(np.floor(duration * 10.0 + 1e-9)) + 1)
    assert stamps.max() <= max(r.stamp for r in odo)
    for x in f.late_arrivals:
        r = f.records[x.index]
        assert isinstance(r, Tdoa) and x.receiver in (r.receiver_a, r.receiver_b)
