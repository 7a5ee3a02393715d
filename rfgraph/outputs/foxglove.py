"""Write an estimate as an MCAP file that Foxglove displays (JSON messages, Foxglove schemas).

Only the plain ``mcap`` library is used. Foxglove recognises its own message types by schema
name, so the channels use exactly ``foxglove.PosesInFrame``, ``foxglove.PoseInFrame`` and
``foxglove.SceneUpdate``, with the JSON Schemas Foxglove publishes for them (encoding
``jsonschema``, message encoding ``json``). Topics:

- ``/estimate/<drone>/path`` (PosesInFrame): the path flown so far, published at up to
  ``max_path_messages`` stamps per drone (the last one holds the whole trajectory);
- ``/estimate/<drone>/pose`` (PoseInFrame): the pose at every Odometry stamp;
- ``/estimate/emitters`` (SceneUpdate): per emitter with status ok, an ellipsoid (a sphere
  primitive scaled to its 2-sigma ellipsoid: orientation from the covariance eigenvectors,
  diameters 2 * 2 * sqrt(eigenvalues)) and a text label; published once, at the first stamp,
  with an unlimited lifetime;
- ``/truth/<drone>/path``, ``/truth/<drone>/pose`` and ``/truth/emitters`` the same for the
  ground truth (drawn in another colour), when truth is given.

Every message has log_time = its stamp in nanoseconds (negative stamps are clamped to 0,
since MCAP and Foxglove times are unsigned). All positions are in the frame ``"base"``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

from rfgraph.evaluation.metrics import truth_tracks
from rfgraph.model import Truth
from rfgraph.results import EmitterEstimate, Result

FRAME_ID = "base"

# --- Foxglove's published JSON Schemas (github.com/foxglove/schemas, schemas/jsonschema) ---


def _obj(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
    }


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _time(description: str, title: str = "time") -> dict[str, Any]:
    return {
        "type": "object",
        "title": title,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "description": description,
    }


def _xyz(title: str, description: str, fields: str = "xyz") -> dict[str, Any]:
    return _obj(title, description, {k: _num(f"{k}-component") for k in fields})


def _vector3() -> dict[str, Any]:
    return _xyz("foxglove.Vector3", "A vector in 3D space that represents a direction only")


def _point3() -> dict[str, Any]:
    return _xyz("foxglove.Point3", "A point representing a position in 3D space")


def _quaternion() -> dict[str, Any]:
    return _xyz("foxglove.Quaternion", "A quaternion representing a rotation in 3D space", "xyzw")


def _pose() -> dict[str, Any]:
    return _obj(
        "foxglove.Pose",
        "A position and orientation for an object or reference frame in 3D space",
        {"position": _vector3(), "orientation": _quaternion()},
    )


def _color() -> dict[str, Any]:
    return _obj(
        "foxglove.Color",
        "A color in RGBA format",
        {k: _num(f"{k} value between 0 and 1") for k in "rgba"},
    )


def _array(items: dict[str, Any], description: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


def _bool(description: str) -> dict[str, Any]:
    return {"type": "boolean", "description": description}


def _str(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


def _enum(title: str, values: Sequence[str], description: str) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "oneOf": [{"title": name, "const": i} for i, name in enumerate(values)],
    }


def _indices() -> dict[str, Any]:
    return _array({"type": "integer", "minimum": 0}, "Indices into the `points` array")


def _primitives() -> dict[str, dict[str, Any]]:
    """The primitive arrays of a foxglove.SceneEntity, in Foxglove's field order."""
    pose, color = _pose, _color
    return {
        "arrows": _obj(
            "foxglove.ArrowPrimitive",
            "A primitive representing an arrow",
            {
                "pose": pose(),
                "shaft_length": _num("Length of the arrow shaft"),
                "shaft_diameter": _num("Diameter of the arrow shaft"),
                "head_length": _num("Length of the arrow head"),
                "head_diameter": _num("Diameter of the arrow head"),
                "color": color(),
            },
        ),
        "cubes": _obj(
            "foxglove.CubePrimitive",
            "A primitive representing a cube or rectangular prism",
            {"pose": pose(), "size": _vector3(), "color": color()},
        ),
        "spheres": _obj(
            "foxglove.SpherePrimitive",
            "A primitive representing a sphere or ellipsoid",
            {"pose": pose(), "size": _vector3(), "color": color()},
        ),
        "cylinders": _obj(
            "foxglove.CylinderPrimitive",
            "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
            {
                "pose": pose(),
                "size": _vector3(),
                "bottom_scale": _num("0-1, ratio of the diameter of the cylinder's bottom face"),
                "top_scale": _num("0-1, ratio of the diameter of the cylinder's top face"),
                "color": color(),
            },
        ),
        "lines": _obj(
            "foxglove.LinePrimitive",
            "A primitive representing a series of points connected by lines",
            {
                "type": _enum(
                    "foxglove.LineType",
                    ("LINE_STRIP", "LINE_LOOP", "LINE_LIST"),
                    "An enumeration indicating how input points should be interpreted",
                ),
                "pose": pose(),
                "thickness": {"type": "number", "minimum": 0, "description": "Line thickness"},
                "scale_invariant": _bool("Whether thickness is in pixels instead of metres"),
                "points": _array(_point3(), "Points along the line"),
                "color": color(),
                "colors": _array(color(), "Per-point colors"),
                "indices": _indices(),
            },
        ),
        "triangles": _obj(
            "foxglove.TriangleListPrimitive",
            "A primitive representing a set of triangles or a surface tiled by triangles",
            {
                "pose": pose(),
                "points": _array(_point3(), "Vertices to use for triangles, interpreted as a list"),
                "color": color(),
                "colors": _array(color(), "Per-vertex colors"),
                "indices": _indices(),
            },
        ),
        "texts": _obj(
            "foxglove.TextPrimitive",
            "A primitive representing a text label",
            {
                "pose": pose(),
                "billboard": _bool("Whether the text should respect `pose.orientation`"),
                "font_size": _num("Font size (height of one line of text)"),
                "scale_invariant": _bool("Whether the font size is in pixels, not metres"),
                "color": color(),
                "text": _str("Text"),
            },
        ),
        "models": _obj(
            "foxglove.ModelPrimitive",
            "A primitive representing a 3D model file loaded from an external URL or embedded",
            {
                "pose": pose(),
                "scale": _vector3(),
                "color": color(),
                "override_color": _bool("Whether to use the color specified in `color`"),
                "url": _str("URL pointing to model file"),
                "media_type": _str("Media type of embedded model"),
                "data": {
                    "type": "string",
                    "contentEncoding": "base64",
                    "description": "Embedded model",
                },
            },
        ),
    }


def _scene_entity() -> dict[str, Any]:
    properties: dict[str, Any] = {
        "timestamp": _time("Timestamp of the entity"),
        "frame_id": _str("Frame of reference"),
        "id": _str("Identifier for the entity"),
        "lifetime": _time("Length of time (0: forever) before the entity is deleted", "duration"),
        "frame_locked": _bool("Whether the entity should keep its location in the fixed frame"),
        "metadata": _array(
            _obj(
                "foxglove.KeyValuePair",
                "A key with its associated value",
                {"key": _str("Key"), "value": _str("Value")},
            ),
            "Additional user-provided metadata associated with the entity",
        ),
    }
    for name, item in _primitives().items():
        properties[name] = _array(item, f"{item['title'].split('.')[1]}s")
    return _obj(
        "foxglove.SceneEntity",
        "A visual element in a 3D scene. An entity may be composed of multiple primitives "
        "which all share the same frame of reference.",
        properties,
    )


def scene_update_schema() -> dict[str, Any]:
    """JSON Schema of ``foxglove.SceneUpdate``."""
    deletion = _obj(
        "foxglove.SceneEntityDeletion",
        "Command to remove previously published entities",
        {
            "timestamp": _time("Timestamp of the deletion"),
            "type": _enum(
                "foxglove.SceneEntityDeletionType",
                ("MATCHING_ID", "ALL"),
                "An enumeration indicating which entities should match a deletion command",
            ),
            "id": _str("Identifier which must match if `type` is `MATCHING_ID`."),
        },
    )
    return _obj(
        "foxglove.SceneUpdate",
        "An update to the entities displayed in a 3D scene",
        {
            "deletions": _array(deletion, "Scene entities to delete"),
            "entities": _array(_scene_entity(), "Scene entities to add or replace"),
        },
    )


def poses_in_frame_schema() -> dict[str, Any]:
    """JSON Schema of ``foxglove.PosesInFrame``."""
    return _obj(
        "foxglove.PosesInFrame",
        "An array of timestamped poses for an object or reference frame in 3D space",
        {
            "timestamp": _time("Timestamp of pose"),
            "frame_id": _str("Frame of reference for pose position and orientation"),
            "poses": _array(_pose(), "Poses in 3D space"),
        },
    )


def pose_in_frame_schema() -> dict[str, Any]:
    """JSON Schema of ``foxglove.PoseInFrame``."""
    return _obj(
        "foxglove.PoseInFrame",
        "A timestamped pose for an object or reference frame in 3D space",
        {
            "timestamp": _time("Timestamp of pose"),
            "frame_id": _str("Frame of reference for pose position and orientation"),
            "pose": _pose(),
        },
    )


SCHEMAS: dict[str, Any] = {
    "foxglove.PosesInFrame": poses_in_frame_schema,
    "foxglove.PoseInFrame": pose_in_frame_schema,
    "foxglove.SceneUpdate": scene_update_schema,
}
"""Schema name -> function returning its JSON Schema (a dict)."""

# --- messages -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Style:
    """Colours (RGBA in [0, 1]) of one layer (estimate or truth)."""

    path_prefix: str
    emitter_rgba: tuple[float, float, float, float]
    text_rgba: tuple[float, float, float, float]


ESTIMATE_STYLE = Style("/estimate", (0.10, 0.45, 0.95, 0.45), (0.10, 0.45, 0.95, 1.0))
TRUTH_STYLE = Style("/truth", (0.95, 0.35, 0.10, 0.85), (0.95, 0.35, 0.10, 1.0))


def stamp_ns(stamp_s: float) -> int:
    """An MCAP log_time (ns, unsigned) from a stamp in seconds; negative stamps give 0."""
    return max(0, round(stamp_s * 1e9))


def _timestamp(stamp_s: float) -> dict[str, int]:
    sec, nsec = divmod(stamp_ns(stamp_s), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _pose_json(position: Sequence[float], q_xyzw: Sequence[float]) -> dict[str, Any]:
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in q_xyzw)
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def _rgba(c: Sequence[float]) -> dict[str, float]:
    return dict(zip("rgba", (float(v) for v in c), strict=True))


def quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """(x, y, z, w) unit quaternion of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k, k], 1e-300))
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    quat = np.array(q)
    return quat / np.linalg.norm(quat)


def ellipsoid_of(covariance_m2: np.ndarray, n_sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Orientation and diameters of the n-sigma ellipsoid of a 3x3 covariance.

    Returns:
        ``(q_xyzw (4,), diameters_m (3,))``: the rotation whose columns are the covariance's
        eigenvectors (right-handed), and ``2 * n_sigma * sqrt(eigenvalue)`` along each.
    """
    cov = np.asarray(covariance_m2, dtype=float)
    eigenvalues, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 2] = -vectors[:, 2]
    diameters = 2.0 * n_sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))
    return quaternion_from_matrix(vectors), diameters


_MIN_DIAMETER_M = 1e-3
_NO_COVARIANCE_DIAMETER_M = 0.5
_TRUTH_DIAMETER_M = 0.3


def _estimate_marker(e: EmitterEstimate) -> tuple[np.ndarray, np.ndarray, str]:
    """(q_xyzw, diameters_m, label) of an estimated emitter's 2-sigma ellipsoid."""
    if e.covariance_m2 is None:
        return np.array([0.0, 0.0, 0.0, 1.0]), np.full(3, _NO_COVARIANCE_DIAMETER_M), e.emitter
    cov = np.asarray(e.covariance_m2, dtype=float)
    q, size = ellipsoid_of(cov)
    sigma = float(np.sqrt(np.mean(np.clip(np.diag(cov), 0.0, None))))
    return q, size, f"{e.emitter} (sigma {sigma:.2g} m RMS)"


def _emitter_entity(
    name: str,
    position: np.ndarray,
    marker: tuple[np.ndarray, np.ndarray, str],
    stamp: float,
    style: Style,
) -> dict[str, Any]:
    q, size, label = marker
    size = np.maximum(size, _MIN_DIAMETER_M)
    label_position = np.asarray(position, dtype=float) + [0.0, 0.0, 0.5 * float(size.max()) + 0.5]
    entity: dict[str, Any] = {
        "timestamp": _timestamp(stamp),
        "frame_id": FRAME_ID,
        "id": f"emitter/{name}",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": "emitter", "value": name}],
        "arrows": [],
        "cubes": [],
        "spheres": [
            {
                "pose": _pose_json(position, q),
                "size": dict(zip("xyz", (float(v) for v in size), strict=True)),
                "color": _rgba(style.emitter_rgba),
            }
        ],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [
            {
                "pose": _pose_json(label_position, (0.0, 0.0, 0.0, 1.0)),
                "billboard": True,
                "font_size": 14.0,
                "scale_invariant": True,
                "color": _rgba(style.text_rgba),
                "text": label,
            }
        ],
        "models": [],
    }
    return entity


def _scene_update(entities: list[dict[str, Any]]) -> dict[str, Any]:
    return {"deletions": [], "entities": entities}


def _path_indices(n: int, max_messages: int) -> list[int]:
    """Indices (ascending, always including the last) at which to publish a growing path."""
    if n == 0:
        return []
    count = max(1, min(n, max_messages))
    return sorted({int(round(v)) for v in np.linspace(n - 1, 0, count)})


def _dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


Message = tuple[str, str, float, bytes]
"""(topic, schema name, stamp in s, JSON-encoded message)."""


def _path_so_far(poses: list[str], last: int, stride: int) -> list[str]:
    """Poses 0..last taken every ``stride``-th, always ending with pose ``last``."""
    path = poses[0 : last + 1 : stride]
    if last % stride:
        path.append(poses[last])
    return path


class _Out:
    """A thin wrapper around an mcap Writer: one channel per topic, JSON messages."""

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0

    def publish(self, topic: str, schema: str, stamp_s: float, data: bytes) -> None:
        if schema not in self._schemas:
            encoded = _dumps(SCHEMAS[schema]()).encode()
            self._schemas[schema] = self._writer.register_schema(schema, "jsonschema", encoded)
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(
                topic, "json", self._schemas[schema]
            )
        ns = stamp_ns(stamp_s)
        self._writer.add_message(
            self._channels[topic], log_time=ns, publish_time=ns, sequence=self._sequence, data=data
        )
        self._sequence += 1


def _track_messages(
    prefix: str,
    stamps: np.ndarray,
    positions: np.ndarray,
    quats: np.ndarray,
    max_path_messages: int,
    max_path_poses: int,
) -> list[Message]:
    """PoseInFrame per stamp and a growing PosesInFrame path of one track.

    Each pose is JSON-encoded once and the path messages are joined from those strings
    (re-encoding the growing path would dominate the run time).
    """
    frame = _dumps(FRAME_ID)
    poses = [_dumps(_pose_json(p, q)) for p, q in zip(positions, quats, strict=True)]
    stamps_ts = [_dumps(_timestamp(float(t))) for t in stamps]
    stride = max(1, math.ceil(len(poses) / max(1, max_path_poses)))
    messages: list[Message] = [
        (
            f"{prefix}/pose",
            "foxglove.PoseInFrame",
            float(stamp),
            f'{{"timestamp":{ts},"frame_id":{frame},"pose":{pose}}}'.encode(),
        )
        for stamp, ts, pose in zip(stamps, stamps_ts, poses, strict=True)
    ]
    for i in _path_indices(len(stamps), max_path_messages):
        path = ",".join(_path_so_far(poses, i, stride))
        data = f'{{"timestamp":{stamps_ts[i]},"frame_id":{frame},"poses":[{path}]}}'
        messages.append(
            (f"{prefix}/path", "foxglove.PosesInFrame", float(stamps[i]), data.encode())
        )
    return messages


def _first_stamp(result: Result) -> float:
    stamps = [float(t.stamps_s[0]) for t in result.drones.values() if len(t.stamps_s)]
    return min(stamps) if stamps else 0.0


def _estimate_emitters(result: Result, stamp: float) -> list[dict[str, Any]]:
    def ok(e: EmitterEstimate) -> bool:
        return e.status == "ok" and e.base_p_emitter_m is not None

    return [
        _emitter_entity(
            name,
            np.asarray(e.base_p_emitter_m, dtype=float),
            _estimate_marker(e),
            stamp,
            ESTIMATE_STYLE,
        )
        for name, e in sorted(result.emitters.items())
        if ok(e)
    ]


def _truth_orientations(truths: list[Truth], drone: str, n: int) -> np.ndarray:
    rows = sorted((t for t in truths if t.drone == drone), key=lambda t: t.stamp)
    quats = [t.base_q_xyzw if t.base_q_xyzw is not None else (0.0, 0.0, 0.0, 1.0) for t in rows]
    return np.array(quats, dtype=float).reshape(n, 4)


def write_foxglove_mcap(
    result: Result,
    path: str | Path,
    *,
    truths: Iterable[Truth] | None = None,
    max_path_messages: int = 100,
    max_path_poses: int = 1000,
) -> Path:
    """Write the estimate (and the truth, if given) as a Foxglove-viewable MCAP.

    Args:
        result: the estimate.
        path: output file (overwritten).
        truths: ground-truth records, drawn on ``/truth/...`` topics in another colour.
        max_path_messages: how many growing-path messages to publish per drone (the full
            path is re-sent in each: this and ``max_path_poses`` bound the file size).
        max_path_poses: at most this many poses per path message (the path is subsampled
            with one stride per drone; every pose is still on the ``.../pose`` topic).

    Returns:
        The path written.
    """
    path = Path(path)
    messages: list[Message] = []
    first = _first_stamp(result)
    for drone, traj in sorted(result.drones.items()):
        if traj.status != "ok" or len(traj.stamps_s) == 0:
            continue
        messages += _track_messages(
            f"{ESTIMATE_STYLE.path_prefix}/{drone}",
            np.asarray(traj.stamps_s, dtype=float),
            np.asarray(traj.base_p_body_m, dtype=float),
            np.asarray(traj.base_q_body_xyzw, dtype=float),
            max_path_messages,
            max_path_poses,
        )
    messages.append(
        (
            "/estimate/emitters",
            "foxglove.SceneUpdate",
            first,
            _dumps(_scene_update(_estimate_emitters(result, first))).encode(),
        )
    )
    if truths is not None:
        truth_list = list(truths)
        drones, emitters = truth_tracks(truth_list)
        for drone, (stamps, positions) in sorted(drones.items()):
            quats = _truth_orientations(truth_list, drone, len(stamps))
            messages += _track_messages(
                f"{TRUTH_STYLE.path_prefix}/{drone}",
                stamps,
                positions,
                quats,
                max_path_messages,
                max_path_poses,
            )
        point = np.array([0.0, 0.0, 0.0, 1.0]), np.full(3, _TRUTH_DIAMETER_M)
        entities = [
            _emitter_entity(name, p, (*point, f"{name} (truth)"), first, TRUTH_STYLE)
            for name, p in sorted(emitters.items())
        ]
        scene = _dumps(_scene_update(entities)).encode()
        messages.append(("/truth/emitters", "foxglove.SceneUpdate", first, scene))
    messages.sort(key=lambda m: stamp_ns(m[2]))  # stable: keeps topic order within a stamp
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="rfgraph")
        out = _Out(writer)
        for topic, schema, stamp, data in messages:
            out.publish(topic, schema, stamp, data)
        writer.finish()
    return path
