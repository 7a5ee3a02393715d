"""No confident wrong answer: an emitter is "ok" only when its data fix it.

Synthetic scenes with known geometry test each check of rfgraph.estimation.observability;
simulated degenerate flights (drones that never move, a line formation, one receiver pair,
a coplanar team and emitters) test the estimators end to end, batch and online: no emitter
they report "ok" may be further from the truth than its covariance allows (NEES above the
chi-square 99.9 % point, 3 dof), and a well-observed flight keeps every emitter "ok".
"""

from __future__ import annotations

import numpy as np
import pytest
from scenes import cached_run, flight, pose_of_positions, tdoa_between

from rfgraph.estimation import observability
from rfgraph.estimation.fit_rows import antenna_rows, prior_rows
from rfgraph.estimation.posterior import GAUSSIAN, EmitterCost, PosteriorCheck
from rfgraph.evaluation.metrics import chi2_quantile, nees, truth_tracks
from rfgraph.model import EmitterPrior, Truth

NEES_999 = chi2_quantile(0.999, 3)
SIGMA_M = 0.9
EMITTER = np.array([300.0, 150.0, 5.0])


def _model(meas, pose_of) -> EmitterCost:
    return EmitterCost(antenna_rows(meas, pose_of), prior_rows([]), GAUSSIAN)


def _laplace(meas, pose_of, x):
    return _model(meas, pose_of).laplace(x)


def _fit(meas, pose_of, x0):
    model = _model(meas, pose_of)
    found, _ = model.descend(np.asarray(x0, dtype=float)[None], 50)
    return found[0]


def _scene(receivers_over_time: list[np.ndarray], seed: int = 0):
    """TDOA (pairs (0, 1), (0, 2) of each snapshot) from receivers at the given positions,
    one (3, 3) array per snapshot; keys are the rows of the stacked positions."""
    rng = np.random.default_rng(seed)
    p = np.vstack(receivers_over_time)
    meas = []
    for i in range(len(receivers_over_time)):
        k = 3 * i
        meas += tdoa_between(p, [(k, k + 1), (k, k + 2)], SIGMA_M, rng, EMITTER)
    return meas, p


def _moving_team(n: int = 60) -> list[np.ndarray]:
    t = np.linspace(0.0, 2.0 * np.pi, n)
    return [
        np.array(
            [
                [200 * np.cos(a), 200 * np.sin(a), 40.0],
                [-150 + 150 * np.cos(-a), 150 * np.sin(-a), 60.0],
                [250 * np.cos(a + 2), -100 + 250 * np.sin(a + 2), 80.0],
            ]
        )
        for a in t
    ]


def test_a_well_spread_moving_team_fixes_an_emitter():
    meas, p = _scene(_moving_team())
    pose_of = pose_of_positions(p)
    x = _fit(meas, pose_of, EMITTER + 5.0)
    verdict = observability.judge(meas, pose_of, [], x, _laplace(meas, pose_of, x))
    assert verdict == observability.OK
    assert verdict.reason == ""


def test_receivers_that_never_move_fix_only_a_curve():
    """Three masts: every emission gives the same two TDOA. The estimated positions of the
    masts wiggle by decimetres (dead reckoning), which the Hessian takes for geometry."""
    rng = np.random.default_rng(3)
    masts = np.array([[150.0, 0.0, 10.0], [-75.0, 130.0, 20.0], [-75.0, -130.0, 30.0]])
    wiggle = [masts + rng.normal(0.0, 0.3, masts.shape) for _ in range(60)]
    meas, p = _scene([masts] * 60, seed=1)  # measured from the masts themselves
    pose_of = pose_of_positions(np.vstack(wiggle))  # solved with the wiggling estimate
    x = _fit(meas, pose_of, EMITTER + np.array([30.0, -20.0, 10.0]))
    verdict = observability.judge(meas, pose_of, [], x, _laplace(meas, pose_of, x))
    assert verdict.status == "unobservable"
    assert verdict.reason


def test_receivers_on_a_line_cannot_fix_the_angle_about_it():
    line = [
        np.array([[x0, 0.0, 50.0], [x0 + 40.0, 0.0, 50.0], [x0 + 80.0, 0.0, 50.0]])
        for x0 in np.linspace(0.0, 400.0, 60)
    ]
    rng = np.random.default_rng(5)
    wiggle = [p + rng.normal(0.0, 0.3, p.shape) for p in line]
    meas, _ = _scene(line)
    pose_of = pose_of_positions(np.vstack(wiggle))
    x = _fit(meas, pose_of, EMITTER + 5.0)
    verdict = observability.judge(meas, pose_of, [], x, _laplace(meas, pose_of, x))
    assert verdict.status == "unobservable"


def test_a_prior_on_every_axis_fixes_what_a_line_leaves_free():
    line = [
        np.array([[x0, 0.0, 50.0], [x0 + 40.0, 0.0, 50.0], [x0 + 80.0, 0.0, 50.0]])
        for x0 in np.linspace(0.0, 400.0, 60)
    ]
    meas, p = _scene(line)
    pose_of = pose_of_positions(p)
    prior = EmitterPrior(0.0, "e", tuple(EMITTER), (2.0, 2.0, 2.0))
    model = EmitterCost(antenna_rows(meas, pose_of), prior_rows([prior]), GAUSSIAN)
    x = model.descend(EMITTER[None] + 1.0, 50)[0][0]
    verdict = observability.judge(meas, pose_of, [prior], x, model.laplace(x))
    assert verdict.ok, verdict.reason


def test_a_covariance_far_narrower_than_the_valley_fails():
    """The same well-observed scene, but a reported covariance 30 times too narrow: the
    valley floor rises far less at 8-16 of those sigmas than it claims."""
    meas, p = _scene(_moving_team())
    pose_of = pose_of_positions(p)
    x = _fit(meas, pose_of, EMITTER + 5.0)
    cov = _laplace(meas, pose_of, x) / 30.0**2
    verdict = observability.judge(meas, pose_of, [], x, cov)
    assert verdict.status == "unobservable"
    assert "free along a curve" in verdict.reason


def test_an_estimate_short_of_its_own_optimum_is_not_ok():
    """Online, iSAM2 can hold an emitter in a flat valley away from where its data put it:
    five conditional sigmas off, with the Laplace covariance, it is not settled."""
    meas, p = _scene(_moving_team())
    pose_of = pose_of_positions(p)
    x = _fit(meas, pose_of, EMITTER + 5.0)
    cov = _laplace(meas, pose_of, x)
    w, v = np.linalg.eigh(cov)
    off = x + 5.0 * np.sqrt(w[-1]) * v[:, -1]
    verdict = observability.judge(meas, pose_of, [], off, cov)
    assert verdict.status == "unobservable" and "not settled" in verdict.reason
    near = x + 0.5 * np.sqrt(w[-1]) * v[:, -1]  # a fraction of a sigma off: fine
    assert observability.judge(meas, pose_of, [], near, cov).ok


def test_a_posterior_mode_that_fits_better_is_not_ok():
    meas, p = _scene(_moving_team())
    pose_of = pose_of_positions(p)
    x = _fit(meas, pose_of, EMITTER + 5.0)
    cov = _laplace(meas, pose_of, x)
    better = PosteriorCheck(better_m=x + np.array([0.0, 0.0, -80.0]), gain=5.0)
    verdict = observability.judge(meas, pose_of, [], x, cov, posterior=better)
    assert verdict.status == "unobservable" and "fits better" in verdict.reason


def test_no_measurements_and_a_non_finite_estimate_are_not_ok():
    meas, p = _scene(_moving_team(5))
    pose_of = pose_of_positions(p)
    assert observability.judge([], pose_of, [], EMITTER, np.eye(3)).status == "unobservable"
    nan = np.full(3, np.nan)
    assert observability.judge(meas, pose_of, [], nan, np.eye(3)).status == "unobservable"


# --------------------------------------------------------------------------- flights

DEGENERATE = ("static", "line_formation", "one_pair", "coplanar")
SEEDS = (1, 2)


def _confident_wrong(result, records) -> list[str]:
    """Emitters reported ok whose NEES against the truth exceeds the 99.9 % point."""
    _, truth = truth_tracks(r for r in records if isinstance(r, Truth))
    bad = []
    for e, est in result.emitters.items():
        if est.status != "ok" or est.covariance_m2 is None:
            continue
        value = nees(est.base_p_emitter_m - truth[e], est.covariance_m2)
        if value > NEES_999:
            bad.append(f"{e}: NEES {value:.0f}")
    return bad


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", DEGENERATE)
def test_degenerate_geometry_gives_no_confident_wrong_emitter(method, name, seed):
    records = flight(name, seed=seed, duration=60.0).records
    result = cached_run(method, name, seed=seed, duration=60.0)
    assert _confident_wrong(result, records) == []
    for e, est in result.emitters.items():
        if est.status != "ok":
            assert est.reason and est.base_p_emitter_m is None
            assert any(w.startswith(f"emitter {e} unobservable: ") for w in result.warnings)


def test_the_static_preset_reports_no_emitter_ok(method):
    """The issue's case: e3 was "ok", 446 m off with an 18 m sigma (seed 0, 60 s)."""
    result = cached_run(method, "static")
    assert {e.status for e in result.emitters.values()} == {"unobservable"}
    assert "curve" in result.emitters["e3"].reason


def test_a_well_observed_flight_keeps_every_emitter_ok(method):
    result = cached_run(method, "default", duration=60.0, seed=11)
    assert {e: est.status for e, est in result.emitters.items()} == dict.fromkeys(
        ("e0", "e1", "e2", "e3"), "ok"
    )
