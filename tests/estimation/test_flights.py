"""Synthetic flights with known truth, through the batch and the online estimator alike."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import cached_run, flight, run

from rfgraph.evaluation.crlb import crlb
from rfgraph.evaluation.metrics import ate_m, nees
from rfgraph.model import PosePrior, Tdoa, Truth

CHI2_3_999 = 16.27  # 99.9% quantile of chi-square with 3 dof
SHORT = {"duration": 60.0, "seed": 11}
NOISE_FREE = {
    "noise__tdoa_sigma_s": 1e-11,
    "noise__odometry_sigma_position_m": 1e-4,
    "noise__odometry_sigma_rotation_rad": 1e-5,
    "noise__altitude_sigma_m": 1e-3,
    "noise__peer_range_sigma_m": 1e-3,
    "noise__prior_sigma_position_m": 1e-3,
    "noise__prior_sigma_rotation_rad": 1e-4,
}


def emitter_truth(records) -> dict[str, np.ndarray]:
    return {
        r.emitter: np.asarray(r.base_p_m) for r in records if isinstance(r, Truth) and r.emitter
    }


def drone_truth(records, drone):
    rows = [(r.stamp, r.base_p_m) for r in records if isinstance(r, Truth) and r.drone == drone]
    return np.array([s for s, _ in rows]), np.array([p for _, p in rows])


def test_noise_free_flight_is_recovered_exactly(method):
    """Near noise-free (3 mm TDOA, 0.1 mm odometry): a few cm, against ~10 m when noisy."""
    fl = flight("default", duration=60.0, seed=3, **NOISE_FREE)
    result = run(method, fl.records)
    truth = emitter_truth(fl.records)
    assert set(result.emitters) == set(truth)
    for e, est in result.emitters.items():
        assert est.status == "ok", est.reason
        assert np.linalg.norm(est.base_p_emitter_m - truth[e]) < 0.2
    for d, traj in result.drones.items():
        s, p = drone_truth(fl.records, d)
        assert ate_m(traj.stamps_s, traj.base_p_body_m, s, p) < 0.2


def test_noisy_flight_is_within_its_own_covariance(method):
    fl = flight("default", **SHORT)
    result = cached_run(method, "default", **SHORT)
    truth = emitter_truth(fl.records)
    for e, est in result.emitters.items():
        assert est.status == "ok", est.reason
        assert est.covariance_m2 is not None
        assert nees(est.base_p_emitter_m - truth[e], est.covariance_m2) < CHI2_3_999
    assert result.solver.status == "converged"


def test_batch_emitters_are_near_the_cramer_rao_bound():
    fl = flight("default", **SHORT)
    result = cached_run("batch", "default", **SHORT)
    truth, bound = emitter_truth(fl.records), crlb(fl.records)
    ratios = [
        np.linalg.norm(est.base_p_emitter_m - truth[e]) / np.sqrt(np.trace(bound[e]))
        for e, est in result.emitters.items()
    ]
    # One flight is a small sample: each 3-D error is within 3x its bound.
    assert max(ratios) < 3.0


def test_online_agrees_with_batch():
    """The fixed-lag online answer is statistically indistinguishable from the batch one: the
    two differ by less than the batch's own sigma3d, and online errors are not much worse."""
    fl = flight("default", **SHORT)
    truth = emitter_truth(fl.records)
    batch = cached_run("batch", "default", **SHORT)
    online = cached_run("online", "default", **SHORT)
    err_b, err_o = [], []
    for e, b in batch.emitters.items():
        o = online.emitters[e]
        assert o.status == b.status == "ok"
        sigma3d = float(np.sqrt(np.trace(b.covariance_m2)))
        assert np.linalg.norm(o.base_p_emitter_m - b.base_p_emitter_m) < sigma3d
        err_b.append(np.linalg.norm(b.base_p_emitter_m - truth[e]))
        err_o.append(np.linalg.norm(o.base_p_emitter_m - truth[e]))
    assert np.sqrt(np.mean(np.square(err_o))) < 1.5 * np.sqrt(np.mean(np.square(err_b))) + 1.0


def test_range_only_planar_robot_reaches_the_optimum(method):
    fl = flight("range_only_planar", seed=2, duration=90.0)
    result = run(method, fl.records)
    truth = emitter_truth(fl.records)
    for e, est in result.emitters.items():
        assert est.status == "ok", est.reason
        assert nees(est.base_p_emitter_m - truth[e], est.covariance_m2) < CHI2_3_999
        assert abs(est.base_p_emitter_m[2]) < 0.5  # the z-only prior holds the beacons down


def test_log_without_pose_prior_is_solved_in_the_first_pose_frame():
    # A planar robot: its z-only beacon priors and z = 0 altitudes hold in its start frame too.
    fl = flight("range_only_planar", seed=4, duration=90.0)
    records = [r for r in fl.records if not isinstance(r, PosePrior)]
    result = run("batch", records)
    assert any("no PosePrior" in w for w in result.warnings)
    (robot,) = result.drones
    traj = result.drones[robot]
    assert np.allclose(traj.base_p_body_m[0], 0.0, atol=1e-2)
    assert np.allclose(np.abs(traj.base_q_body_xyzw[0]), [0, 0, 0, 1], atol=1e-2)
    # The truth, expressed in the frame of the drone's first pose.
    position, rotation = fl.trajectories[robot].pose(traj.stamps_s[0])
    for e, base_p in emitter_truth(records).items():
        expected = rotation[0].T @ (base_p - position[0])
        est = result.emitters[e]
        assert est.status == "ok", est.reason
        assert nees(est.base_p_emitter_m - expected, est.covariance_m2) < CHI2_3_999


def test_team_without_pose_prior_still_gives_statuses():
    """Without any PosePrior the drones' odometry frames are unrelated guesses: the answer
    may be poor, but every drone and emitter gets a status and nothing raises."""
    records = [
        r for r in flight("default", duration=30.0, seed=5).records if not isinstance(r, PosePrior)
    ]
    result = run("batch", records)
    assert any("no PosePrior" in w for w in result.warnings)
    assert set(result.drones) == {"d0", "d1", "d2"}
    assert all(est.status in ("ok", "unobservable") for est in result.emitters.values())


def test_unobservable_emitter_is_reported_and_spoils_nothing(method):
    fl = flight("default", **SHORT)
    tdoa = [r for r in fl.records if isinstance(r, Tdoa)][:3]
    ghost = [Tdoa(r.stamp, "ghost", r.receiver_a, r.receiver_b, r.tdoa_s, r.sigma_s) for r in tdoa]
    records = sorted([*fl.records, *ghost], key=lambda r: r.stamp)
    result = run(method, records)
    assert result.emitters["ghost"].status == "unobservable"
    assert result.emitters["ghost"].base_p_emitter_m is None
    reference = cached_run(method, "default", **SHORT)
    for e, est in reference.emitters.items():
        # Batch: the same optimum. Online: the path (when what is placed) shifts a fixed-lag
        # answer a little, so within a fraction of the emitter's own sigma3d.
        tol = 0.5 if method == "batch" else 0.5 * float(np.sqrt(np.trace(est.covariance_m2)))
        assert np.linalg.norm(result.emitters[e].base_p_emitter_m - est.base_p_emitter_m) < tol


@pytest.mark.parametrize("outlier_fraction", [0.05])
def test_late_arrivals_are_rejected(method, outlier_fraction):
    fl = flight("default", outlier_fraction=outlier_fraction, **SHORT)
    result = run(method, fl.records)
    late = {
        (fl.records[a.index].stamp, fl.records[a.index].emitter, fl.records[a.index].receiver_a)
        for a in fl.late_arrivals
    }
    rejected = {
        (r.stamp, r.ids["emitter"], r.ids["receiver_a"])
        for r in result.rejected
        if r.kind == "tdoa"
    }
    n_tdoa = sum(isinstance(r, Tdoa) for r in fl.records)
    assert len(late) > 5
    assert len(rejected & late) >= 0.9 * len(late)
    assert len(rejected - late) <= 0.02 * (n_tdoa - len(late))


def test_batch_re_places_an_emitter_the_gate_mostly_rejects(monkeypatch):
    """When the gate rejects most of an emitter's measurements (forced here on e1: the
    smoother recovers from any wrong start this scene offers), the emitter is re-placed on
    a new key with new TDOA offsets, solved again, and ends where it ends without the fault."""
    import rfgraph.estimation.batch as batch

    fl = flight("default", **SHORT)
    reference = cached_run("batch", "default", **SHORT)
    original = batch._gate
    forced: list[int] = []

    def gate_rejecting_e1_once(st):
        original(st)
        if not forced:
            e1 = [
                i for i, (_, m) in enumerate(st.factors) if m.emitter == "e1" and m.kind == "tdoa"
            ]
            forced.extend(e1)
            st.rejected = set(e1)

    monkeypatch.setattr(batch, "_gate", gate_rejecting_e1_once)
    result = batch.smooth(fl.records)
    assert forced
    assert any("emitter e1 re-placed" in w for w in result.warnings)
    assert not any(r.ids.get("emitter") == "e1" for r in result.rejected)
    for e, est in reference.emitters.items():
        assert result.emitters[e].status == "ok"
        assert np.linalg.norm(result.emitters[e].base_p_emitter_m - est.base_p_emitter_m) < 1.0
        np.testing.assert_allclose(result.emitters[e].covariance_m2, est.covariance_m2, rtol=0.05)


def test_batch_progress_moves_forward_to_done():
    """The bar never goes back and does not sit still through the final solve and the
    covariances (it used to stop where the assembly ended, ~55 %, until "done")."""
    from rfgraph.estimation.batch import smooth

    calls: list[tuple[str, float]] = []
    smooth(
        flight("default", duration=30.0, seed=3).records, progress=lambda s, f: calls.append((s, f))
    )
    fractions = [f for _, f in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    stages = [s for s, _ in calls]
    assert stages.index("final") < stages.index("covariance") < stages.index("done")
    assert max(f for s, f in calls if s == "solving") <= 0.6
