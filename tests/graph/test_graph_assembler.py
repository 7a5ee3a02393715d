"""The assembler's named constructors build the graphs their estimators need, and its
parts (kinds, keyframe strategies, tracks, builders) behave as documented."""

from __future__ import annotations

import dataclasses
import json

import gtsam
import numpy as np
import pytest

from rfgraph import factors as F
from rfgraph.config import AttachParams, SmootherParams
from rfgraph.graph.assembler import GraphAssembler
from rfgraph.graph.builders import Robust
from rfgraph.graph.builders.tdoa import CALLER_BUILT, PSEUDORANGE, emission_factor
from rfgraph.graph.keyframes import DenseKeyframes, SparseKeyframes
from rfgraph.graph.keys import drone_index_of, emitter_key, is_offset_key, pose_key
from rfgraph.graph.kinds import EMITTER_FIT_KINDS, GATED_KINDS, MeasurementKind
from rfgraph.model import Altitude, Odometry, PosePrior, Range, Tdoa

C = 299_792_458.0
EMITTER = np.array([300.0, -200.0, 40.0])
SIDE = {"d0": np.zeros(3), "d1": np.array([0.0, 20.0, 0.0])}


def _at(drone: str, t: float) -> np.ndarray:
    return np.array([8.0 * t, 0.0, 30.0]) + SIDE[drone]


def _records(prior_for=("d0",)) -> list:
    """Two drones flying straight at 8 m/s, odometry at 10 Hz for 3 s, PosePriors for
    ``prior_for``, and a TDOA, a range, a peer range and an altitude at stamps between
    odometry messages."""
    q = (0.0, 0.0, 0.0, 1.0)
    recs: list = [
        PosePrior(0.0, d, tuple(_at(d, 0.0)), q, (0.1,) * 3, (0.01,) * 3) for d in prior_for
    ]
    for d in SIDE:
        recs += [Odometry(round(0.1 * i, 10), d, tuple(_at(d, 0.1 * i)), q) for i in range(31)]
    for t in (0.37, 1.26, 2.81):
        ra = float(np.linalg.norm(EMITTER - _at("d0", t)))
        rb = float(np.linalg.norm(EMITTER - _at("d1", t)))
        recs.append(Tdoa(t, "e0", "d0", "d1", (ra - rb) / C, 1e-9))
        recs.append(Range(t, "d0", ra, 0.5, emitter="e0"))
        recs.append(Range(t, "d0", 20.0, 0.1, peer="d1"))
        recs.append(Altitude(t, "d1", 30.0, 0.5))
    return sorted(recs, key=lambda r: (r.stamp, not isinstance(r, Odometry | PosePrior)))


def _feed(asm: GraphAssembler, records) -> list:
    asm.expect_priors([r for r in records if isinstance(r, PosePrior)])
    rows = []
    for r in records:
        rows += asm.add(r).factors
    asm.finish()
    return rows + asm.place_emitter("e0")


def test_for_batch_builds_tdoa_in_pseudorange_form_on_sparse_keyframes():
    p = SmootherParams()
    asm = GraphAssembler.for_batch(p)
    assert isinstance(asm.keyframes, SparseKeyframes) and asm.keyframe_s == p.attach.keyframe_s
    assert asm.tdoa is PSEUDORANGE and not asm.weak_anchor
    rows = _feed(asm, _records())
    tdoa = [(f, m) for f, m in rows if m.kind == MeasurementKind.TDOA]
    assert len(tdoa) == 3
    for f, m in tdoa:
        assert isinstance(f, gtsam.NonlinearFactorGraph) and f.size() == 2
        assert m.offset_key is not None and is_offset_key(m.offset_key)
    assert len({m.offset_key for _, m in tdoa}) == 3  # one offset variable per TDOA
    assert asm.tracks["d0"].key_stamps == pytest.approx([0.0, 1.0, 2.0, 3.0])
    assert not asm.weakly_anchored  # d1 has no PosePrior: the damped LM copes (or reports)


def test_for_online_leaves_tdoa_to_the_caller_and_anchors_a_drone_without_prior_weakly():
    asm = GraphAssembler.for_online(SmootherParams())
    assert asm.tdoa is CALLER_BUILT and asm.weak_anchor
    assert isinstance(asm.keyframes, SparseKeyframes)
    rows = _feed(asm, _records())
    tdoa = [(f, m) for f, m in rows if m.kind == MeasurementKind.TDOA]
    assert len(tdoa) == 3 and all(f is None and m.offset_key is None for f, m in tdoa)
    assert asm.weakly_anchored == {"d1"}
    others = [f for f, m in rows if m.kind != MeasurementKind.TDOA]
    assert all(isinstance(f, gtsam.NonlinearFactor) for f in others)


def test_for_crlb_makes_every_odometry_message_and_measurement_stamp_a_keyframe():
    p = dataclasses.replace(SmootherParams(), attach=AttachParams(keyframe_s=1.0))
    asm = GraphAssembler.for_crlb(p)
    assert isinstance(asm.keyframes, DenseKeyframes) and asm.keyframe_s == 0.0
    rows = _feed(asm, _records())
    tr = asm.tracks["d0"]
    assert len(set(tr.odometry_keys)) == 31  # one keyframe per message
    assert {0.37, 1.26, 2.81} <= set(tr.key_stamps)  # and one at each measurement
    assert asm.odometry_offsets("d0") is None
    assert all(not m.levers for _, m in rows)


def test_the_legacy_keywords_build_what_the_named_constructors_build():
    p = SmootherParams()
    legacy_online = GraphAssembler(
        p, pseudorange_tdoa=False, tdoa_factors=False, weak_anchor=True, keyframe_s=1.0
    )
    online = GraphAssembler.for_online(p)
    assert (legacy_online.tdoa, legacy_online.weak_anchor, legacy_online.keyframe_s) == (
        online.tdoa,
        online.weak_anchor,
        online.keyframe_s,
    )
    a, b = _feed(legacy_online, _records()), _feed(online, _records())
    assert [m for _, m in a] == [m for _, m in b]


def test_the_python_pair_tdoa_mode_is_gone():
    with pytest.raises(TypeError, match="pair-factor"):
        GraphAssembler(SmootherParams(), pseudorange_tdoa=False)


def test_tracks_answer_the_questions_batch_and_online_ask():
    asm = GraphAssembler.for_batch(SmootherParams())
    _feed(asm, _records())
    tr = asm.tracks["d1"]
    assert tr.keys_from(1.5) == tr.keys[2:]
    assert tr.spans(2.5) and not tr.spans(3.5)
    assert all(asm.drone_of_key(k) == "d1" for k in tr.keys)
    assert drone_index_of(tr.keys[-1]) == tr.index
    assert tr.keys[0] == pose_key(tr.index, 0)
    assert asm.emitter_of_key(asm.emitter_key_of("e0")) == "e0"
    with pytest.raises(KeyError):
        asm.drone_of_key(pose_key(99, 0))
    with pytest.raises(KeyError):
        asm.emitter_of_key(emitter_key(99))


def test_a_reinitialised_emitter_keeps_its_fit_measurements_on_fresh_keys():
    asm = GraphAssembler.for_batch(SmootherParams())
    rows = _feed(asm, _records())
    old = asm.emitter_key_of("e0")
    kept = [m for _, m in rows if m.emitter == "e0"]
    assert asm.replace_emitter("e0", kept) == old
    held = asm.held_measurements("e0")
    assert {m.kind for m in held} == EMITTER_FIT_KINDS - {MeasurementKind.FDOA}  # no FDOA here
    assert asm.emitter_key_of("e0") != old
    fresh = {m.offset_key for m in held if m.kind == MeasurementKind.TDOA}
    assert len(fresh) == 3 and not fresh & {m.offset_key for m in kept}


def test_measurement_kinds_are_their_names():
    k = MeasurementKind.PEER_RANGE
    assert k == "peer_range" and "peer_range" in GATED_KINDS and k in {"peer_range"}
    assert str(k) == f"{k}" == "peer_range"
    assert json.dumps({"kind": k}) == '{"kind": "peer_range"}'
    assert MeasurementKind("tdoa") is MeasurementKind.TDOA
    assert MeasurementKind.ALTITUDE not in GATED_KINDS | EMITTER_FIT_KINDS


def test_an_emission_factor_is_its_pairs_in_one_python_factor():
    asm = GraphAssembler.for_online(SmootherParams())
    rows = _feed(asm, _records())
    group = [m for _, m in rows if m.kind == MeasurementKind.TDOA and m.stamp == 1.26]
    group.append(dataclasses.replace(group[0], pose_keys=group[0].pose_keys[::-1], value=-1.0))
    ek = asm.emitter_key_of("e0")
    f = emission_factor(group, ek, asm.robust)
    assert f.dim() == 2 and set(f.keys()) == {*group[0].pose_keys, ek}
    values = gtsam.Values()
    for d, tr in asm.tracks.items():
        for k, t in zip(tr.keys, tr.key_stamps, strict=True):
            values.insert(k, gtsam.Pose3(gtsam.Rot3(), _at(d, t)))
    values.insert(ek, EMITTER)
    plain = Robust(None, None)
    pairs = [
        F.tdoa_factor(*m.pose_keys, ek, m.value, m.sigma_m, body_t_antenna=m.levers or None)
        for m in group
    ]
    want = sum(p.error(values) for p in pairs)
    assert emission_factor(group, ek, plain).error(values) == pytest.approx(want, rel=1e-12)
