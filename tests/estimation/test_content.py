"""Spec-valid logs of unusual flights (late take-offs, priors in mid-flight or outside the
odometry span, ...): clear answers, counted warnings, and answers as good as the flight allows."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
from scenes import flight, run

from rfgraph.estimation.batch import smooth
from rfgraph.evaluation.metrics import emitter_errors_m
from rfgraph.graph.assembler import GraphAssembler
from rfgraph.model import Odometry, PosePrior, Truth, drones_of

SHORT = {"duration": 60.0, "seed": 11}


def _prior_at(fl, drone: str, stamp: float, sigma_m: float = 0.5) -> PosePrior:
    """A PosePrior from the true pose of ``drone`` at ``stamp`` (no noise)."""
    p, rot = fl.pose(drone, np.array([stamp]))
    q = gtsam.Rot3(rot[0]).toQuaternion()
    return PosePrior(stamp, drone, p[0].tolist(), (q.x(), q.y(), q.z(), q.w()), sigma_m, 0.02)


def _truth_emitters(records) -> dict[str, np.ndarray]:
    return {
        r.emitter: np.asarray(r.base_p_m) for r in records if isinstance(r, Truth) and r.emitter
    }


def test_pose_priors_in_mid_flight_align_the_odometry_where_they_are():
    """A GPS fix at 40 s (and none on the pad) ties the odometry frame to the base at 40 s:
    the initial trajectory passes through the fix there. It was aligned as if the fix were at
    the first odometry message, which started the solve hundreds of metres off (measured:
    emitters 200-800 m wrong, converged and unwarned, with fixes at 45 s of 90)."""
    fl = flight("default", **SHORT)
    stamps = {
        d: [r.stamp for r in fl.records if isinstance(r, Odometry) and r.drone == d]
        for d in fl.drone_ids
    }
    priors = {d: _prior_at(fl, d, stamps[d][400] + 0.03) for d in fl.drone_ids}
    records = [r for r in fl.records if not isinstance(r, PosePrior)]
    records = sorted([*records, *priors.values()], key=lambda r: r.stamp)
    asm = GraphAssembler()
    asm.expect_priors(list(priors.values()), [r for r in records if isinstance(r, Odometry)])
    initial: dict[int, gtsam.Pose3] = {}
    for r in records:
        for new in asm.add(r).poses:
            prev = gtsam.Pose3() if new.prev_key is None else initial[new.prev_key]
            initial[new.key] = prev.compose(new.increment)
    for d, prior in priors.items():
        key = asm.tracks[d].key_at(prior.stamp, 1e-6)
        offset = np.linalg.norm(initial[key].translation() - np.asarray(prior.base_p_body_m))
        assert offset < 0.05, (d, offset)
    result = smooth(records)
    errors = emitter_errors_m(result, _truth_emitters(fl.records))
    assert len(errors) == 4 and max(errors.values()) < 30.0, errors
    assert not any("PosePrior" in w for w in result.warnings)


def test_pose_priors_before_the_first_odometry_are_dropped_not_fatal(method):
    """Every PosePrior stamped before its drone's odometry starts: they are dropped (warned),
    and the log is solved as one without priors; online, iSAM2 was left with no anchor at
    all (an indeterminate system), and the batch declared every drone unobservable."""
    fl = flight("default", **SHORT)
    records = [
        dataclasses.replace(r, stamp=-2.0) if isinstance(r, PosePrior) else r for r in fl.records
    ]
    result = run(method, sorted(records, key=lambda r: r.stamp))
    assert any("dropped rfgraph.PosePrior: stamp before" in w for w in result.warnings)
    assert any("no PosePrior in the log" in w for w in result.warnings)
    assert all(d.status == "ok" for d in result.drones.values())


def test_a_drone_taking_off_late_with_its_prior_before_its_odometry(method):
    """d2 starts logging 30 s after the others; its pad prior is stamped before that (dropped,
    warned). Online, the drone then had neither its prior nor the weak anchor: iSAM2 failed."""
    fl = flight("default", **SHORT)
    records = [
        r
        for r in fl.records
        if not (r.stamp < 30.0 and "d2" in drones_of(r) and not isinstance(r, Truth))
        or isinstance(r, PosePrior)
    ]
    result = run(method, records)
    assert any("dropped rfgraph.PosePrior: stamp before" in w for w in result.warnings)
    assert result.drones["d2"].status == "ok"
    errors = emitter_errors_m(result, _truth_emitters(fl.records))
    assert len(errors) == 4 and max(errors.values()) < 40.0, errors


def test_a_log_with_every_record_written_twice_counts_each_once(method):
    """A logger that writes every message twice: the duplicates are dropped (warned), so the
    covariances are those of the log written once (counted twice, every variance halved)."""
    records = list(flight("default", **SHORT).records)
    once = run(method, records)
    twice = run(method, sorted(records + records, key=lambda r: r.stamp))
    assert any("dropped a duplicate rfgraph.Tdoa" in w for w in twice.warnings)
    for name, est in once.emitters.items():
        np.testing.assert_allclose(twice.emitters[name].base_p_emitter_m, est.base_p_emitter_m)
        np.testing.assert_allclose(twice.emitters[name].covariance_m2, est.covariance_m2)


def test_online_pose_priors_in_mid_flight_move_the_answer_into_the_base_frame():
    """Online, no prior is known when the first drone starts, so the frame is fixed to its
    first pose; a GPS fix at 20 s as a factor would pull against that gauge (measured:
    emitters 41-80 m off, batch 3-7 m). The fixes align the answer instead."""
    from rfgraph.estimation.online import replay

    fl = flight("default", duration=90.0, seed=11)
    fixes = [_prior_at(fl, d, 20.03) for d in fl.drone_ids]
    records = [r for r in fl.records if not isinstance(r, PosePrior)]
    records = sorted([*records, *fixes], key=lambda r: r.stamp)
    result, _ = replay(records)
    assert any("moved into the base frame" in w for w in result.warnings)
    errors = emitter_errors_m(result, _truth_emitters(fl.records))
    assert len(errors) == 4 and max(errors.values()) < 20.0, errors
    for d in fl.drone_ids:  # the trajectories are in the base frame too
        traj = result.drones[d]
        truth, _ = fl.pose(d, np.asarray(traj.stamps_s))
        assert np.median(np.linalg.norm(traj.base_p_body_m - truth, axis=1)) < 15.0, d


def test_odometry_drifting_beyond_its_sigmas_is_named():
    """d0's odometry turns 2 deg/s more than it says (a VIO yaw drift) while claiming its
    usual sigmas: the batch names the drone; the same flight without the drift does not."""
    fl = flight("default", duration=40.0, seed=11)

    def drifted(r):
        if not (isinstance(r, Odometry) and r.drone == "d0"):
            return r
        x, y, z, w = r.odom_q_body_xyzw
        pose = gtsam.Pose3(gtsam.Rot3.Quaternion(w, x, y, z), np.asarray(r.odom_p_body_m))
        turned = gtsam.Pose3(gtsam.Rot3.Yaw(np.deg2rad(2.0) * r.stamp), np.zeros(3)) * pose
        q = turned.rotation().toQuaternion()
        return dataclasses.replace(
            r,
            odom_p_body_m=tuple(turned.translation()),
            odom_q_body_xyzw=(q.x(), q.y(), q.z(), q.w()),
        )

    def named(records) -> list[str]:
        return [w for w in smooth(records).warnings if "disagrees systematically" in w]

    assert named(list(fl.records)) == []
    found = named([drifted(r) for r in fl.records])
    assert len(found) == 1 and "drone d0" in found[0] and "rotation z" in found[0]
