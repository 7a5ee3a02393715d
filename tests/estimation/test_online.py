"""What only the online path has: a reorder window, and emitters that appear mid-flight."""

from __future__ import annotations

import random
from types import SimpleNamespace

import numpy as np
import pytest
from scenes import cached_run, flight

from rfgraph.estimation.online import OnlineEstimator
from rfgraph.model import Tdoa, Truth

SHORT = {"duration": 60.0, "seed": 11}


def _feed(records, est: OnlineEstimator, period_s: float = 1.0):
    """Feed records in the given order, updating every period_s of newest stamp."""
    estimates = []
    next_update = None
    for r in records:
        est.add(r)
        if next_update is None:
            next_update = r.stamp + period_s
        if r.stamp > next_update:
            estimates.append(est.update())
            next_update += period_s
    estimates.append(est.finish())
    return estimates


def test_out_of_order_records_inside_the_window_change_nothing():
    records = sorted(flight("default", **SHORT).records, key=lambda r: r.stamp)
    shuffled = list(records)
    rng = random.Random(3)
    # Swap neighbours up to 0.2 s apart: well inside the 0.5 s reorder window.
    for i in range(0, len(shuffled) - 1, 2):
        if shuffled[i + 1].stamp - shuffled[i].stamp < 0.2 and rng.random() < 0.5:
            shuffled[i], shuffled[i + 1] = shuffled[i + 1], shuffled[i]
    assert shuffled != records
    est = OnlineEstimator()
    final = _feed(shuffled, est)[-1]
    reference = cached_run("online", "default", **SHORT)
    assert not any("reorder window" in w for w in est.result().warnings)
    for e, ref in reference.emitters.items():
        assert final.emitters[e].status == "ok"
        tol = 0.5 * float(np.sqrt(np.trace(ref.covariance_m2)))
        assert np.linalg.norm(final.emitters[e].position - ref.base_p_emitter_m) < tol


def test_a_record_later_than_the_window_is_dropped_and_counted():
    records = sorted(flight("default", **SHORT).records, key=lambda r: r.stamp)
    late = next(r for r in records if isinstance(r, Tdoa) and r.stamp > 5.0)
    est = OnlineEstimator()
    for r in records:
        if r is not late:
            est.add(r)
        if r.stamp > 20.0:
            break
    est.update()
    est.add(late)  # 15 s late: far outside the reorder window
    assert any("reorder window" in w for w in est.result().warnings)


def test_an_emitter_that_becomes_observable_late():
    records = sorted(flight("default", **SHORT).records, key=lambda r: r.stamp)
    # e3 is only heard from 30 s on.
    records = [
        r for r in records if not (isinstance(r, Tdoa) and r.emitter == "e3" and r.stamp < 30)
    ]
    truth = next(
        np.asarray(r.base_p_m) for r in records if isinstance(r, Truth) and r.emitter == "e3"
    )
    est = OnlineEstimator()
    estimates = _feed(records, est)
    early = [x for x in estimates if 15.0 < x.stamp < 30.0]
    assert early and all(
        x.emitters.get("e3") is None or x.emitters["e3"].status == "unobservable" for x in early
    )
    assert all(x.emitters["e3"].position is None for x in early if "e3" in x.emitters)
    final = estimates[-1].emitters["e3"]
    assert final.status == "ok"
    err = np.linalg.norm(final.position - truth)
    assert err**2 < 16.27 * np.max(np.linalg.eigvalsh(final.covariance))  # within its covariance
    stamps, poses = est.trajectory("d0")
    assert len(stamps) == len(poses) > 500


def test_odometry_that_stalls_longer_than_the_lag_is_re_anchored():
    from rfgraph.estimation.online import OnlineParams
    from rfgraph.model import Odometry

    records = sorted(flight("default", duration=90.0, seed=11).records, key=lambda r: r.stamp)
    stalled = [
        r
        for r in records
        if not (isinstance(r, Odometry) and r.drone == "d2" and 20.0 < r.stamp < 70.0)
    ]
    est = OnlineEstimator(online=OnlineParams(lag_s=30.0, max_hold_s=0.0))
    final = _feed(stalled, est)[-1]
    warnings = est.result().warnings
    assert any("odometry resumed after the smoother lag" in w for w in warnings)
    assert any("left the smoother window" in w for w in warnings)
    assert final.poses["d2"] is not None
    assert all(s.status == "ok" for s in final.emitters.values())


def test_a_failed_isam2_update_is_one_clear_error() -> None:
    """iSAM2 cannot continue from an update that threw (an indeterminate system): the caller
    gets one EstimationError naming the stamp and the way out, not GTSAM's page of text."""
    from rfgraph.errors import EstimationError

    est = OnlineEstimator()

    class Failing:
        def setSmootherLag(self, lag):  # noqa: N802 - GTSAM's name
            pass

        def update(self, *args):
            raise RuntimeError("\nIndeterminate linear system detected near variable 7\nmore")

    records = flight("default", duration=20.0, seed=3).records
    for r in records[:200]:
        est.add(r)
    est.window.isam = SimpleNamespace(smoother=Failing(), factorization="")
    with pytest.raises(EstimationError, match=r"^online: iSAM2 failed at stamp .*Indeterminate"):
        est.finish()


def test_frozen_heap_freezes_what_exists_and_always_unfreezes() -> None:
    import gc

    from rfgraph.estimation.online import frozen_heap

    assert gc.get_freeze_count() == 0
    with frozen_heap():
        frozen = gc.get_freeze_count()
        assert frozen > 0  # the objects alive on entry are out of the collector's reach
        cycle: list = []
        cycle.append(cycle)  # made inside: still collected
        del cycle
        assert gc.collect() >= 1
    assert gc.get_freeze_count() == 0
    with pytest.raises(ValueError), frozen_heap():
        raise ValueError("an update failed")
    assert gc.get_freeze_count() == 0


def test_an_emitter_placed_far_off_is_moved_by_a_recheck() -> None:
    """On this noisy flight (30 ns, 3 drones) e2 is placed 147 m off its truth, in a flat
    valley of the cost that iSAM2 leaves by one relinearisation every 10 updates: without
    the re-check it ends 63 m off (the batch: 19 m); a re-fit moves it."""
    from rfgraph.config import SmootherParams
    from rfgraph.estimation.online import OnlineParams, replay

    fl = flight("default", drones=3, tdoa_sigma_ns=30.0, duration=120.0, seed=1)
    truth = fl.base_p_emitter_m["e2"]

    def e2_error(online: OnlineParams) -> tuple[float, list[str]]:
        res, _ = replay(list(fl.records), SmootherParams(online=online))
        return float(np.linalg.norm(res.emitters["e2"].base_p_emitter_m - truth)), res.warnings

    off, warnings_off = e2_error(OnlineParams(recheck_every_s=0.0))
    on, warnings_on = e2_error(OnlineParams())
    assert off > 50.0 and not any("moved" in w for w in warnings_off)
    assert on < 30.0
    assert any("emitter e2 moved" in w for w in warnings_on)


def test_a_drone_without_pose_prior_gets_the_qr_factorisation() -> None:
    """A drone with odometry only and no PosePrior has just its weak start prior (1 km): next
    to 1 cm odometry, GTSAM's Cholesky calls that indeterminate. "AUTO" picks QR for it and
    keeps Cholesky (faster) when every drone has a PosePrior."""
    from rfgraph.errors import EstimationError
    from rfgraph.estimation.online import OnlineParams
    from rfgraph.model import Odometry, drones_of

    fl = flight("default", duration=30.0, seed=11)
    alone = sorted(
        (r for r in fl.records if isinstance(r, Odometry | Truth) or "d2" not in drones_of(r)),
        key=lambda r: r.stamp,
    )
    est = OnlineEstimator()
    final = _feed(alone, est)[-1]
    assert est.factorization == "QR"
    assert final.poses["d2"] is not None  # live: dead reckoning from the assumed start
    result = est.result()  # as the batch: nothing but odometry ties d2 to anything
    assert result.drones["d2"].status == "unobservable"
    assert result.drones["d0"].status == "ok"
    assert any("d2 unobservable: nothing ties" in w for w in result.warnings)
    assert any("d2 has no PosePrior" in w for w in result.warnings)
    with pytest.raises(EstimationError, match='factorization = "QR"'):
        _feed(alone, OnlineEstimator(online=OnlineParams(factorization="CHOLESKY")))
    with_priors = OnlineEstimator()
    _feed(sorted(fl.records, key=lambda r: r.stamp)[:3000], with_priors)
    assert with_priors.factorization == "CHOLESKY"


def test_optional_work_stays_off_the_costly_updates(monkeypatch) -> None:
    """Placement attempts and re-checks (~5-10 ms each) never run in an update that
    relinearises or inserts an emitter (iSAM2's batch steps), at most one of them per update,
    and a confirmed placement enters the graph one update later."""
    import rfgraph.estimation.placement as placement

    events: list[tuple[int, str, bool]] = []  # (update, what, relinearising)
    est = OnlineEstimator()
    real_place, real_insert = placement.place_emitter, OnlineEstimator._insert_placement

    def place(*args, **kwargs):
        events.append((est.counters.updates, "attempt", est.window.relinearises_next()))
        return real_place(*args, **kwargs)

    def insert(self, *args, **kwargs):
        events.append((self.counters.updates, "insert", False))
        return real_insert(self, *args, **kwargs)

    monkeypatch.setattr(placement, "place_emitter", place)
    monkeypatch.setattr(OnlineEstimator, "_insert_placement", insert)
    records = [r for r in flight("default", **SHORT).records if not isinstance(r, Truth)]
    estimates = _feed(sorted(records, key=lambda r: r.stamp), est)
    assert all(x.status == "ok" for x in estimates[-1].emitters.values())
    last = len(estimates) - 1  # the flush may do anything
    attempts = [(u, relin) for u, what, relin in events if what == "attempt" and u < last]
    inserts = [u for u, what, _ in events if what == "insert" and u < last]
    assert attempts and inserts
    assert not any(relin for _, relin in attempts)
    per_update = [u for u, _ in attempts]
    assert len(per_update) == len(set(per_update))  # one optional piece of work per update
    assert not set(inserts) & set(per_update)
    for u in inserts:  # confirmed by the attempt of an earlier update
        assert any(a < u for a in per_update)


def test_the_pairs_of_one_emission_are_one_factor() -> None:
    records = sorted(
        (r for r in flight("default", **SHORT).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    est = OnlineEstimator()
    _feed(records, est)
    e = next(t.emitter for t in est.emitters if t.factor_indices)
    factors = est.window.smoother.getFactors()
    emitter_key = est.asm.emitter_key_of(e)
    tdoa_rows = [
        factors.at(i).dim()
        for i, _ in est.emitters[e].factor_indices
        if factors.exists(i) and factors.at(i).keys()[-1] == emitter_key and factors.at(i).dim() > 0
    ]
    pairs = sum(isinstance(r, Tdoa) and r.emitter == e for r in records)
    emissions = len({r.stamp for r in records if isinstance(r, Tdoa) and r.emitter == e})
    assert pairs == 2 * emissions  # three drones: two pairs per emission in this flight
    assert max(tdoa_rows) == 2  # both pairs in one factor
    assert len(tdoa_rows) >= 0.9 * emissions - len(est.rejected)


def test_the_update_after_an_insertion_does_not_eliminate_the_window_again() -> None:
    """An inserted emitter, each drone's newest pose and the poses of the measurements
    deferred to the next update are ordered last in the Bayes tree, so the next update
    re-eliminates those, not the whole window again."""
    records = sorted(
        (r for r in flight("default", **SHORT).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    est = OnlineEstimator()
    after_insert = []
    inserted = False
    next_update = records[0].stamp + 1.0
    for r in records:
        if r.stamp > next_update:
            placed, relinearises = len(est.emitters.placed()), est.window.relinearises_next()
            est.update()
            next_update += 1.0
            if inserted and not relinearises:
                result = est.window.smoother.getISAM2Result()
                after_insert.append((result.getVariablesReeliminated(), result.getCliques()))
            inserted = len(est.emitters.placed()) > placed
        est.add(r)
    assert after_insert
    for reeliminated, cliques in after_insert:
        assert reeliminated < 0.5 * cliques


def test_relinearisations_fall_on_insertions_and_never_on_a_marginalisation() -> None:
    """The class schedules iSAM2's relinearisations: every relinearize_skip steps and at each
    insertion (a batch step anyway), and one that would fall on an update that marginalises
    waits for the next; a lag held open is released one chunk per update."""
    from rfgraph.config import OnlineParams

    records = sorted(
        (r for r in flight("default", duration=100.0, seed=11).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    online = OnlineParams(settle_s=20.0)
    est = OnlineEstimator(None, online)
    log: list[tuple[bool, bool, bool, float]] = []  # relinearised, marginalised, inserted, lag
    relinearised = []
    real = est.window._relinearising_update

    def spy(*args, **kwargs):
        relinearised.append(True)
        return real(*args, **kwargs)

    est.window._relinearising_update = spy  # type: ignore[method-assign]
    next_update = records[0].stamp + 1.0
    for r in records:
        if r.stamp > next_update:
            relinearised.clear()
            final, placed = len(est.window.final), len(est.emitters.placed())
            est.update()
            log.append(
                (
                    bool(relinearised),
                    len(est.window.final) > final,
                    len(est.emitters.placed()) > placed,
                    est.window.lag_s,
                )
            )
            next_update += 1.0
        est.add(r)
    assert any(inserted for _, _, inserted, _ in log)
    assert any(marg for _, marg, _, _ in log)
    for relin, marg, inserted, _ in log:
        assert not (relin and marg)
        assert relin or not inserted  # nothing left the window at these insertions
    since = 0
    for relin, marg, _, _ in log[1:]:
        since = 0 if relin else since + 1
        assert since < online.relinearize_skip or marg  # only a marginalisation delays it
    lags = [lag for *_, lag in log]
    assert max(lags) > online.lag_s + 2 * online.marginalise_every_s  # held, then released
    assert lags[-1] == online.lag_s
    for before, after in zip(lags, lags[1:], strict=False):
        assert after >= before - online.marginalise_every_s - 1e-9


def test_a_placement_waiting_for_the_relinearisation_loses_no_measurement() -> None:
    """A confirmed placement waits for the next relinearisation; what its emitter measured
    meanwhile enters one update after the insertion, gated against iSAM2's estimate."""
    records = sorted(
        (r for r in flight("default", **SHORT).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    est = OnlineEstimator()
    waited = []
    next_update = records[0].stamp + 1.0
    for r in records:
        if r.stamp > next_update:
            est.update()
            waited += [t.emitter for t in est.emitters.confirmed()]
            next_update += 1.0
        est.add(r)
    est.finish()
    assert waited  # at least one confirmed placement waited for a relinearisation
    for track in est.emitters.placed():
        pairs = sum(isinstance(r, Tdoa) and r.emitter == track.emitter for r in records)
        kept = sum(m.kind == "tdoa" for m in track.measurements)
        assert kept == pairs
    assert not est._deferred


def test_relinearisation_is_not_put_off_for_ever_when_every_update_marginalises() -> None:
    """marginalise_every_s 0 marginalises at every update once the lag is short: a due
    relinearisation waits at most another relinearize_skip updates, then happens anyway."""
    from rfgraph.config import OnlineParams

    records = sorted(
        (r for r in flight("default", **SHORT).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    online = OnlineParams(marginalise_every_s=0.0, settle_s=5.0, max_hold_s=5.0)
    est = OnlineEstimator(None, online)
    marginalising, since = 0, []
    next_update = records[0].stamp + 1.0
    for r in records:
        if r.stamp > next_update:
            final = len(est.window.final)
            est.update()
            marginalising += len(est.window.final) > final
            since.append(est.window.since_relinearisation)
            next_update += 1.0
        est.add(r)
    assert marginalising > 3 * online.relinearize_skip
    assert max(since) < 2 * online.relinearize_skip
    assert all(s.status == "ok" for s in est.finish().emitters.values())


def test_a_confirmed_placement_waits_at_most_max_insert_wait_s() -> None:
    """Called every 4 s, ten updates to the next relinearisation are 40 s: the placement
    enters once it has waited max_insert_wait_s instead."""
    records = sorted(
        (r for r in flight("default", duration=120.0, seed=11).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    est = OnlineEstimator()
    confirmed: dict[str, float] = {}
    waits = []
    next_update = records[0].stamp + 4.0
    for r in records:
        if r.stamp > next_update:
            est.update()
            for t in est.emitters.confirmed():
                confirmed.setdefault(t.emitter, est.queue.processed)
            for e in list(confirmed):
                if est.emitters[e].placed:
                    waits.append(est.queue.processed - confirmed.pop(e))
            next_update += 4.0
        est.add(r)
    assert len(waits) >= 2
    assert max(waits) <= est.online.max_insert_wait_s + 4.0 + 1e-9
    assert min(waits) > 0.0  # they did wait: the relinearisation was further off


def test_an_emitter_retired_at_the_end_of_the_log_is_placed_again() -> None:
    """The flush places every emitter left, then retires those whose measurements kept
    failing the gate: one retired there is placed again, not reported unplaced."""
    records = sorted(
        (r for r in flight("default", **SHORT).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    est = OnlineEstimator()
    next_update = records[0].stamp + 1.0
    for r in records:
        if r.stamp > next_update:
            est.update()
            next_update += 1.0
        est.add(r)
    assert est.emitters["e0"].placed
    est.emitters["e0"].decisions[:] = [True] * est.online.replace_window  # the gate kept failing
    final = est.finish()
    assert any("emitter e0 re-initialised" in w for w in est.result().warnings)
    assert final.emitters["e0"].status == "ok"
