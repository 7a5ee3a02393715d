"""estimate.mcap, written with foxglove-sdk, read back with mcap-protobuf-support."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation
from test_report import COV_E1, N_POSES, make_scene

from rfgraph.estimation.home import home_at
from rfgraph.outputs.foxglove import ellipsoid_of, sigma3d_m, write_foxglove_mcap


def read_mcap(path: Path) -> list[tuple[str, str, int, object]]:
    """(topic, schema name, log_time ns, decoded protobuf message) of every message."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out = []
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            out.append((channel.topic, schema.name, message.log_time, decoded))
        return out


def _xyz(v) -> list[float]:
    return [v.x, v.y, v.z]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    result, truths = make_scene()
    final = np.diag([1e-4] * 3 + [4.0, 1.0, 0.25])
    result.drones["d1"] = dataclasses.replace(result.drones["d1"], final_covariance=final)
    path = tmp_path_factory.mktemp("fx") / "est.mcap"
    write_foxglove_mcap(result, path, truths=truths, max_path_messages=5)
    by_topic: dict[str, list] = {}
    messages = read_mcap(path)
    for topic, schema, log_time, msg in messages:
        by_topic.setdefault(topic, []).append((schema, log_time, msg))
    return result, messages, by_topic


def test_topics_schemas_and_stamps(written) -> None:
    result, messages, by_topic = written
    expected = {
        "/estimate/d1/path", "/estimate/d1/pose", "/estimate/d2/path", "/estimate/d2/pose",
        "/estimate/emitters", "/estimate/home", "/truth/emitters",
        *(f"/truth/{d}/{k}" for d in N_POSES for k in ("path", "pose")),
    }  # fmt: skip
    assert set(by_topic) == expected  # d3 is unobservable: no estimate topics
    log_times = [m[2] for m in messages]
    assert log_times == sorted(log_times)
    path_msgs = by_topic["/estimate/d1/path"]
    assert {m[0] for m in path_msgs} == {"foxglove.PosesInFrame"} and len(path_msgs) == 5
    schema, log_time, last = path_msgs[-1]
    traj = result.drones["d1"]
    assert last.frame_id == "base" and len(last.poses) == N_POSES["d1"]
    assert (last.timestamp.seconds, last.timestamp.nanos) == (21, 0)
    assert log_time == 21_000_000_000
    np.testing.assert_allclose([_xyz(p.position) for p in last.poses], traj.base_p_body_m)
    poses = by_topic["/estimate/d1/pose"]
    assert len(poses) == N_POSES["d1"] and poses[0][0] == "foxglove.PoseInFrame"
    assert [m[1] for m in poses] == [round(s * 1e9) for s in traj.stamps_s]
    q = poses[3][2].pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], traj.base_q_body_xyzw[3])


def test_emitter_ellipsoids_and_labels(written) -> None:
    _, _, by_topic = written
    ((schema, _, scene),) = by_topic["/estimate/emitters"]
    assert schema == "foxglove.SceneUpdate"
    entities = {e.id: e for e in scene.entities}
    assert set(entities) == {"emitter/e1", "emitter/e2"}  # e3 unobservable
    e1 = entities["emitter/e1"]
    assert e1.frame_id == "base" and len(e1.spheres) == 1
    assert e1.texts[0].text == f"e1 (sigma3d {sigma3d_m(COV_E1):.2g} m)"
    sphere = e1.spheres[0]
    assert _xyz(sphere.pose.position) == [11.0, 50.5, 1.7]
    np.testing.assert_allclose(
        sorted(_xyz(sphere.size)), sorted(4.0 * np.sqrt(np.linalg.eigvalsh(COV_E1)))
    )
    ((_, _, truth_scene),) = by_topic["/truth/emitters"]
    assert {e.id for e in truth_scene.entities} == {"emitter/e1", "emitter/e2", "emitter/e3"}
    assert truth_scene.entities[0].spheres[0].color != sphere.color


def test_home_arrow_per_drone_at_its_last_pose(written) -> None:
    result, _, by_topic = written
    homes = {m[2].entities[0].id: m for m in by_topic["/estimate/home"]}
    assert set(homes) == {"home/d1", "home/d2"}
    schema, log_time, scene = homes["home/d1"]
    traj = result.drones["d1"]
    assert schema == "foxglove.SceneUpdate" and log_time == round(traj.stamps_s[-1] * 1e9)
    (entity,) = scene.entities
    (arrow,) = entity.arrows
    start = traj.base_p_body_m[-1]
    np.testing.assert_allclose(_xyz(arrow.pose.position), start)
    h = home_at(start, traj.base_q_body_xyzw[-1], traj.final_covariance)
    assert arrow.shaft_length + arrow.head_length == pytest.approx(h.distance_m)
    q = arrow.pose.orientation
    pointing = Rotation.from_quat([q.x, q.y, q.z, q.w]).apply([1.0, 0.0, 0.0])
    np.testing.assert_allclose(pointing, -start / np.linalg.norm(start), atol=1e-9)
    np.testing.assert_allclose(_xyz(entity.spheres[0].pose.position), [0.0, 0.0, 0.0], atol=1e-9)
    text = entity.texts[0].text
    assert text.startswith(f"d1 home {h.distance_m:.0f} ± {h.sigma_distance_m:.2g} m")
    # d2 has no pose covariance: the arrow without a sigma
    (d2,) = homes["home/d2"][2].entities
    assert "±" not in d2.texts[0].text and math.isfinite(d2.arrows[0].shaft_length)


def test_ellipsoid_axes_are_covariance_eigenvectors() -> None:
    rotation = Rotation.from_euler("zyx", [30.0, 10.0, -20.0], degrees=True)
    sigmas = np.array([3.0, 1.0, 0.5])
    cov = rotation.as_matrix() @ np.diag(sigmas**2) @ rotation.as_matrix().T
    q, diameters = ellipsoid_of(cov)
    axes = Rotation.from_quat(q).as_matrix()  # columns: the sphere's local axes in base
    assert np.linalg.det(axes) == pytest.approx(1.0)
    rebuilt = axes @ np.diag((diameters / 4.0) ** 2) @ axes.T  # diameter = 2 * 2 sigma
    np.testing.assert_allclose(rebuilt, cov, atol=1e-9)
    np.testing.assert_allclose(sorted(diameters), sorted(4.0 * sigmas))


def test_overwrites_an_existing_file(tmp_path: Path) -> None:
    result, _ = make_scene()
    path = tmp_path / "est.mcap"
    path.write_bytes(b"old")
    write_foxglove_mcap(result, path)
    assert {m[0] for m in read_mcap(path)} >= {"/estimate/d1/pose", "/estimate/home"}
