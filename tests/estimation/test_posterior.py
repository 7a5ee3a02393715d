"""rfgraph.estimation.posterior: an emitter's covariance beyond the Laplace approximation.

Receivers are plain positions (keys 0..n-1), as in test_init.py, so the geometry is exact and
the conditional posterior is the whole posterior: the checked covariance is compared with the
posterior's second moment integrated on a dense grid.
"""

from __future__ import annotations

import numpy as np
from scenes import pose_of_positions, tdoa_between

from rfgraph.estimation.fit_rows import RANGE_ROW, TDOA_ROW, antenna_rows, prior_rows
from rfgraph.estimation.posterior import GAUSSIAN, EmitterCost, Kernel, check_emitter
from rfgraph.graph.kinds import MeasurementKind as K
from rfgraph.graph.measurement import Measurement, antenna_position

FAR_EMITTER = np.array([450.0, -200.0, 0.0])
"""On the ground, ~500 m from a team flying at 45-55 m: its height is barely observable."""


def _receivers(n: int = 60, altitude_spread_m: float = 5.0) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack(
        [150.0 * np.cos(t), 150.0 * np.sin(1.3 * t), 50.0 + altitude_spread_m * np.sin(2 * t)]
    )


def _tdoa(p: np.ndarray, sigma_m: float, seed: int, emitter: np.ndarray) -> list[Measurement]:
    n = len(p)
    pairs = [(i, (i + n // 3) % n) for i in range(n)] + [
        (i, (i + 2 * n // 3) % n) for i in range(n)
    ]
    return tdoa_between(p, pairs, sigma_m, np.random.default_rng(seed), emitter)


def _optimum(meas, at, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares optimum from ``start`` and its Laplace covariance (what a solver
    with exactly known receivers would report)."""
    model = _model(meas, at)
    x, _ = model.descend(start[None], 60)
    return x[0], model.laplace(x[0])


def _model(meas, at, kernel: Kernel = GAUSSIAN) -> EmitterCost:
    return EmitterCost(antenna_rows(meas, at), prior_rows([]), kernel)


def _grid_second_moment(meas, at, x: np.ndarray, half_m: np.ndarray) -> np.ndarray:
    """E[(e - x)(e - x)^T] under exp(-cost / 2), integrated on a grid of x +- half_m."""
    axes = [np.linspace(x[i] - half_m[i], x[i] + half_m[i], n) for i, n in enumerate((31, 31, 91))]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    cost = _model(meas, at).cost(grid)
    w = np.exp(-0.5 * (cost - cost.min()))
    w /= w.sum()
    d = grid - x
    return (d * w[:, None]).T @ d


def test_a_gaussian_posterior_keeps_its_covariance() -> None:
    # Ranges and TDOA from all around, an emitter inside the team: nothing to add.
    p = _receivers(altitude_spread_m=40.0)
    e = np.array([20.0, -30.0, 5.0])
    rng = np.random.default_rng(0)
    meas = _tdoa(p, 1.0, 0, e) + [
        Measurement(
            K.RANGE,
            1e3 + i,
            {},
            (i,),
            "e",
            float(np.linalg.norm(e - q) + rng.normal()),
            1.0,
        )
        for i, q in enumerate(p)
    ]
    at = pose_of_positions(p)
    x, cov = _optimum(meas, at, e)
    chk = check_emitter(meas, at, [], x)
    assert chk.excess_m2 is None and chk.covariance(cov) is cov
    assert not chk.sampled and chk.modes == 1 and chk.better_m is None


def test_the_height_valley_of_a_far_emitter_is_sampled_and_matches_the_grid() -> None:
    p = _receivers()
    meas = _tdoa(p, 3.0, 0, FAR_EMITTER)
    at = pose_of_positions(p)
    x, cov = _optimum(meas, at, FAR_EMITTER)
    chk = check_emitter(meas, at, [], x)
    assert chk.sampled and chk.effective_samples > 100
    checked = np.sqrt(np.diag(chk.covariance(cov)))
    grid = np.sqrt(np.diag(_grid_second_moment(meas, at, x, 6.0 * checked)))
    laplace = np.sqrt(np.diag(cov))
    assert grid[2] > 1.5 * laplace[2]  # the case is really non-Gaussian (25.8 vs 14.8 m)
    np.testing.assert_allclose(checked, grid, rtol=0.1)


def test_the_mirror_in_the_receivers_plane_is_a_second_mode() -> None:
    # A team flying exactly level at 50 m: the emitter at z = 0 and its reflection at z = 100
    # fit the same, so half the posterior is 100 m above the estimate.
    p = _receivers(altitude_spread_m=0.0)
    meas = _tdoa(p, 1.0, 1, FAR_EMITTER)
    at = pose_of_positions(p)
    x, cov = _optimum(meas, at, FAR_EMITTER)
    chk = check_emitter(meas, at, [], x)
    assert chk.modes == 2 and chk.sampled and chk.better_m is None
    offset = 2.0 * (50.0 - x[2])
    expected = np.sqrt(0.5 * offset**2 + cov[2, 2])
    checked = chk.covariance(cov)
    assert abs(np.sqrt(checked[2, 2]) - expected) < 0.1 * expected
    np.testing.assert_allclose(checked[:2, :2], cov[:2, :2], rtol=0.2)


def _jittered_level_team() -> np.ndarray:
    """A team flying level at 50 m with 1 m of altitude jitter: the mirror is a local
    minimum at z ~ 93 m that fits worse by ~8 (chi-square) at 1 m of TDOA noise."""
    p = _receivers(altitude_spread_m=0.0)
    p[:, 2] += np.random.default_rng(5).standard_normal(len(p))
    return p


def test_a_better_fitting_mirror_is_reported() -> None:
    # The true side fits clearly better than the mirror: an estimate stuck on the mirror
    # gets the true side back as better_m.
    p = _jittered_level_team()
    meas = _tdoa(p, 1.0, 2, FAR_EMITTER)
    at = pose_of_positions(p)
    truth_side, _ = _optimum(meas, at, FAR_EMITTER)
    mirror, cov = _optimum(meas, at, FAR_EMITTER + [0.0, 0.0, 100.0])
    assert mirror[2] > 60.0  # the descent from above stays on the mirror side
    chk = check_emitter(meas, at, [], mirror)
    assert chk.better_m is not None and chk.gain >= 2.0 and chk.modes == 2
    assert np.linalg.norm(chk.better_m - truth_side) < 1.0
    # and from the true side nothing better is found
    assert check_emitter(meas, at, [], truth_side).better_m is None


def test_no_measurements_change_nothing() -> None:
    cov = np.eye(3)
    chk = check_emitter([], pose_of_positions(np.zeros((1, 3))), [], np.zeros(3))
    assert chk.covariance(cov) is cov and not chk.sampled


def test_the_check_is_reproducible() -> None:
    p = _receivers()
    meas = _tdoa(p, 3.0, 0, FAR_EMITTER)
    at = pose_of_positions(p)
    x, _ = _optimum(meas, at, FAR_EMITTER)
    a = check_emitter(meas, at, [], x).excess_m2
    b = check_emitter(meas, at, [], x).excess_m2
    np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------- in the batch


def _mirror_flight():
    """A simulated flight whose batch solve, left alone, ends with e0 on its mirror in the
    team's plane (z ~ 110 m instead of 10 m: placed early from two drones, LM cannot cross
    the ridge): 4 drones, 30 ns TDOA, 120 s, seed 6 (found by the accuracy Monte Carlo)."""
    from scenes import flight

    return flight("default", drones=4, tdoa_sigma_ns=30.0, duration=120.0, seed=6)


def _e0_error_m(result, fl) -> float:
    return float(np.linalg.norm(result.emitters["e0"].base_p_emitter_m - fl.base_p_emitter_m["e0"]))


def test_the_batch_moves_an_emitter_off_its_mirror() -> None:
    from rfgraph.config import SmootherParams
    from rfgraph.estimation.batch import smooth
    from rfgraph.model import Truth

    fl = _mirror_flight()
    records = [r for r in fl.records if not isinstance(r, Truth)]
    stuck = smooth(records, SmootherParams(posterior_check=False))
    # Left on its mirror, e0 is not reported as a position (rfgraph.estimation.observability)
    e0 = stuck.emitters["e0"]
    assert e0.status == "unobservable", "the scene no longer ends on the mirror"
    assert "fits better" in e0.reason
    moved = smooth(records)
    assert _e0_error_m(moved, fl) < 25.0
    assert any("e0 moved to a mode" in w for w in moved.warnings)
    assert moved.solver.final_error < stuck.solver.final_error  # the move fits better


def test_both_paths_widen_a_height_valley_and_only_widen(method: str) -> None:
    # 3 drones, 30 ns: e1 (~500 m out) has a height the team barely sees; without the check
    # both paths reported z sigma ~13 m for an error of ~55 m.
    from scenes import flight, run

    from rfgraph.config import SmootherParams
    from rfgraph.model import Truth

    fl = flight("default", tdoa_sigma_ns=30.0, duration=120.0, seed=6)
    records = [r for r in fl.records if not isinstance(r, Truth)]
    plain = run(method, records, SmootherParams(posterior_check=False)).emitters
    checked = run(method, records).emitters
    widened = []
    for name, est in checked.items():
        assert est.status == plain[name].status == "ok"
        np.testing.assert_array_equal(est.base_p_emitter_m, plain[name].base_p_emitter_m)
        excess = np.linalg.eigvalsh(est.covariance_m2 - plain[name].covariance_m2)
        assert excess.min() > -1e-6 * np.abs(excess).max() - 1e-9  # never narrower
        if excess.max() > 0.5 * np.trace(plain[name].covariance_m2):
            widened.append(name)
    assert "e1" in widened
    z_sigma = np.sqrt(checked["e1"].covariance_m2[2, 2])
    assert z_sigma > 2.0 * np.sqrt(plain["e1"].covariance_m2[2, 2])


def test_kernels_are_the_graphs() -> None:
    assert Kernel.of("tukey") == GAUSSIAN and Kernel.of("none") == GAUSSIAN
    assert Kernel.of("huber") == Kernel("huber", 1.345) and Kernel.of("cauchy", 3.0).k == 3.0
    r = np.linspace(-6.0, 6.0, 2001)
    for kernel in (Kernel.of("huber"), Kernel.of("cauchy"), GAUSSIAN):
        c = kernel.cost(r)
        slope = np.gradient(c, r)  # d cost / dr = 2 r w(r) (cost is twice the -log-lik)
        np.testing.assert_allclose(slope[5:-5], 2.0 * r[5:-5] * kernel.weight(r[5:-5]), atol=0.02)
        assert np.all(np.abs(np.diff(c)) < 0.1)  # continuous


def test_a_robust_optimum_is_checked_with_its_own_kernel() -> None:
    # The scene of the Gaussian test with a few 5-sigma residuals, solved with Huber: under
    # Huber's own cost it is Gaussian enough (nothing sampled).
    p = _receivers(altitude_spread_m=40.0)
    e = np.array([20.0, -30.0, 5.0])
    meas = _tdoa(p, 1.0, 0, e)
    meas = [
        Measurement(
            m.kind, m.stamp, {}, m.pose_keys, "e", m.value + (5.0 if i % 15 == 0 else 0.0), 1.0
        )
        for i, m in enumerate(meas)
    ]
    at = pose_of_positions(p)
    huber = Kernel.of("huber")
    x, _ = _model(meas, at, huber).descend(e[None], 60)
    chk = check_emitter(meas, at, [], x[0], kernel=huber)
    assert not chk.sampled and chk.excess_m2 is None


def test_a_singular_geometry_changes_nothing() -> None:
    # Two receivers only (every TDOA on one pair): the emitter is free on a hyperboloid and
    # the conditional information is singular; the check adds nothing and does not fail.
    p = np.array([[0.0, 0.0, 50.0], [100.0, 0.0, 50.0]])
    meas = tdoa_between(p, [(0, 1)] * 20, 1.0, np.random.default_rng(0), FAR_EMITTER)
    chk = check_emitter(meas, pose_of_positions(p), [], FAR_EMITTER)
    assert chk.excess_m2 is None and not chk.sampled


def test_antenna_rows_are_the_placement_rows() -> None:
    # Rotated poses, lever arms on some antennas, ranges and TDOA: the vectorised rows equal
    # the antenna positions of graph.antenna_position, one measurement at a time.
    import gtsam

    rng = np.random.default_rng(3)
    poses = {
        k: gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 1, 3)), rng.normal(0, 50, 3))
        for k in range(6)
    }
    meas = []
    for i in range(30):
        a, b = rng.choice(6, 2, replace=False)
        lev = [tuple(rng.normal(0, 0.3, 3)) if rng.random() < 0.7 else None for _ in range(2)]
        if i % 3:
            meas.append(
                Measurement(K.TDOA, i, {}, (int(a), int(b)), "e", 1.0, 1.0, None, tuple(lev))
            )
        else:
            meas.append(Measurement(K.RANGE, i, {}, (int(a),), "e", 9.0, 0.5, None, (lev[0],)))
    meas.append(Measurement(K.TDOA, 99, {}, (0, 1), "e", 2.0, 1.0))  # no levers at all

    def position_of(key, lever=None):
        T = poses[key]
        return np.asarray(T.translation() if lever is None else T.transformFrom(np.asarray(lever)))

    got = antenna_rows(meas, lambda k: poses[k].matrix())
    want_a = [antenna_position(position_of, m, 0) for m in meas]
    want_b = [antenna_position(position_of, m, 1 if m.kind == K.TDOA else 0) for m in meas]
    np.testing.assert_allclose(got.a, want_a, atol=1e-12)
    np.testing.assert_allclose(got.b, want_b, atol=1e-12)
    np.testing.assert_array_equal(
        got.kind, [TDOA_ROW if m.kind == K.TDOA else RANGE_ROW for m in meas]
    )
    np.testing.assert_array_equal(got.value, [m.value for m in meas])
    np.testing.assert_array_equal(got.sigma, [m.sigma_m for m in meas])
