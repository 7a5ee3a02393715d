"""The estimate in Foxglove's own message types, written with foxglove-sdk.

Foxglove displays its own types (``foxglove.PoseInFrame``, ``foxglove.PosesInFrame``,
``foxglove.SceneUpdate``) without configuration; foxglove-sdk writes them protobuf-encoded,
to an MCAP file here (:func:`write_foxglove_mcap`) and to a WebSocket server in
:mod:`rfgraph.live`, from the same builders below. Topics:

- ``/estimate/<drone>/path`` (PosesInFrame): the path flown so far, published at up to
  ``max_path_messages`` stamps per drone (the last one holds the whole trajectory);
- ``/estimate/<drone>/pose`` (PoseInFrame): the pose at every Odometry stamp;
- ``/estimate/emitters`` (SceneUpdate): per emitter with status ok, its 2-sigma ellipsoid
  (a sphere primitive: orientation from the covariance eigenvectors, diameters
  2 * 2 * sqrt(eigenvalues)) and a label with its ``sigma3d_m`` (sqrt of the covariance's
  trace, the sigma of the terminal table and the plots); published at the first stamp;
- ``/estimate/home`` (SceneUpdate): per drone, an arrow from its last pose to the base origin,
  the 2-sigma ellipsoid of where home is seen from the drone (at the arrow's head) and a
  text ``<drone> home <distance> ± <sigma> m``; at the drone's last stamp;
- ``/truth/<drone>/path``, ``/truth/<drone>/pose`` and ``/truth/emitters`` the same for the
  ground truth (in another colour), when truth is given;
- ``/estimate/<drone>/clock`` (JSON, ``rfgraph.ClockState``), only for receivers on their own
  clocks (log format v1.1): the clock's offset, rate and relative offset with sigmas at every
  keyframe, for Foxglove's Plot panel; ``/truth/<drone>/clock`` the true offsets
  (:mod:`rfgraph.outputs.foxglove_clocks`).

Every message has log_time = its stamp in nanoseconds (negative stamps are clamped to 0,
since MCAP and Foxglove times are unsigned). All positions are in the frame ``"base"``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm
from numpy.typing import ArrayLike

from rfgraph.estimation.home import HomeVector, home_at
from rfgraph.evaluation.metrics import truth_tracks
from rfgraph.model import Truth
from rfgraph.outputs.foxglove_clocks import clock_messages
from rfgraph.results import EmitterEstimate, Result

FRAME_ID = "base"

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class Style:
    """Colours (RGBA in [0, 1]) of one layer (estimate or truth)."""

    path_prefix: str
    emitter_rgba: RGBA
    text_rgba: RGBA


ESTIMATE_STYLE = Style("/estimate", (0.10, 0.45, 0.95, 0.45), (0.10, 0.45, 0.95, 1.0))
TRUTH_STYLE = Style("/truth", (0.95, 0.35, 0.10, 0.85), (0.95, 0.35, 0.10, 1.0))
HOME_RGBA: RGBA = (0.98, 0.78, 0.10, 0.95)
HOME_ELLIPSOID_RGBA: RGBA = (0.98, 0.78, 0.10, 0.30)


def stamp_ns(stamp_s: float) -> int:
    """An MCAP log_time (ns, unsigned) from a stamp in seconds; negative stamps give 0."""
    return max(0, round(stamp_s * 1e9))


def timestamp(stamp_s: float) -> fm.Timestamp:
    """A Foxglove Timestamp of a stamp in seconds (negative stamps give 0)."""
    sec, nsec = divmod(stamp_ns(stamp_s), 1_000_000_000)
    return fm.Timestamp(sec=sec, nsec=nsec)


def pose(position: ArrayLike, q_xyzw: ArrayLike) -> fm.Pose:
    """A Foxglove Pose from a position (m) and a quaternion (x, y, z, w)."""
    x, y, z = (float(v) for v in np.asarray(position, dtype=float))
    qx, qy, qz, qw = (float(v) for v in np.asarray(q_xyzw, dtype=float))
    return fm.Pose(
        position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)
    )


def color(c: Sequence[float]) -> fm.Color:
    """A Foxglove Color from RGBA in [0, 1]."""
    r, g, b, a = (float(v) for v in c)
    return fm.Color(r=r, g=g, b=b, a=a)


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


def sigma3d_m(covariance_m2: np.ndarray) -> float:
    """sqrt(trace P): the one scalar sigma rfgraph shows (terminal, plots, Foxglove labels)."""
    return float(np.sqrt(max(float(np.trace(np.asarray(covariance_m2, dtype=float))), 0.0)))


_MIN_DIAMETER_M = 1e-3
_NO_COVARIANCE_DIAMETER_M = 0.5
_TRUTH_DIAMETER_M = 0.3
_IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _text(position: np.ndarray, text: str, rgba: Sequence[float]) -> fm.TextPrimitive:
    return fm.TextPrimitive(
        pose=pose(position, _IDENTITY),
        billboard=True,
        font_size=14.0,
        scale_invariant=True,
        color=color(rgba),
        text=text,
    )


def _ellipsoid(
    position: np.ndarray, covariance_m2: np.ndarray | None, default_m: float, rgba: Sequence[float]
) -> tuple[fm.SpherePrimitive, float]:
    """The 2-sigma ellipsoid as a sphere primitive, and its largest diameter."""
    if covariance_m2 is None or not np.isfinite(covariance_m2).all():
        q, size = np.array(_IDENTITY), np.full(3, default_m)
    else:
        q, size = ellipsoid_of(covariance_m2)
    size = np.maximum(size, _MIN_DIAMETER_M)
    x, y, z = (float(v) for v in size)
    sphere = fm.SpherePrimitive(
        pose=pose(position, q), size=fm.Vector3(x=x, y=y, z=z), color=color(rgba)
    )
    return sphere, float(size.max())


def emitter_entity(
    name: str,
    position: np.ndarray,
    covariance_m2: np.ndarray | None,
    stamp_s: float,
    style: Style,
    label: str | None = None,
) -> fm.SceneEntity:
    """An emitter: its 2-sigma ellipsoid (a small sphere without covariance) and a label
    (default: its name and ``sigma3d_m``)."""
    position = np.asarray(position, dtype=float)
    default = _TRUTH_DIAMETER_M if style is TRUTH_STYLE else _NO_COVARIANCE_DIAMETER_M
    sphere, size = _ellipsoid(position, covariance_m2, default, style.emitter_rgba)
    if label is None:
        label = name
        if covariance_m2 is not None:
            label = f"{name} (sigma3d {sigma3d_m(covariance_m2):.2g} m)"
    return _entity(
        "emitter",
        name,
        stamp_s,
        "emitter",
        spheres=[sphere],
        texts=[_text(position + [0.0, 0.0, 0.5 * size + 0.5], label, style.text_rgba)],
    )


def _entity(
    kind: str, name: str, stamp_s: float, meta_key: str, **primitives: Any
) -> fm.SceneEntity:
    """A base-frame scene entity ``<kind>/<name>`` (metadata ``meta_key`` = ``name``) that
    lasts until replaced."""
    return fm.SceneEntity(
        timestamp=timestamp(stamp_s),
        frame_id=FRAME_ID,
        id=f"{kind}/{name}",
        lifetime=fm.Duration(sec=0, nsec=0),
        metadata=[fm.KeyValuePair(key=meta_key, value=name)],
        **primitives,
    )


def _arrow_orientation(direction: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of the rotation taking +x onto ``direction`` (an arrow's orientation)."""
    n = float(np.linalg.norm(direction))
    if n == 0.0:
        return np.array(_IDENTITY)
    u = direction / n
    if u[0] < -1.0 + 1e-12:  # straight back: half a turn about z
        return np.array([0.0, 0.0, 1.0, 0.0])
    q = np.array([0.0, -u[2], u[1], 1.0 + u[0]])
    return q / np.linalg.norm(q)


def home_entity(
    drone: str, base_p_body_m: np.ndarray, home: HomeVector, stamp_s: float
) -> fm.SceneEntity:
    """A drone's way home: an arrow from the drone to the base origin, the 2-sigma ellipsoid
    of where home is seen from the drone, and ``<drone> home <d> ± <sigma> m``."""
    start = np.asarray(base_p_body_m, dtype=float)
    d = home.distance_m
    head = min(max(0.05 * d, 0.5), d)
    arrow = fm.ArrowPrimitive(
        pose=pose(start, _arrow_orientation(home.base_v_home_m)),
        shaft_length=max(d - head, 0.0),
        shaft_diameter=max(0.004 * d, 0.1),
        head_length=head,
        head_diameter=max(0.012 * d, 0.3),
        color=color(HOME_RGBA),
    )
    tip = start + home.base_v_home_m
    sphere, _ = _ellipsoid(tip, home.covariance_m2, _NO_COVARIANCE_DIAMETER_M, HOME_ELLIPSOID_RGBA)
    sigma = f" ± {home.sigma_distance_m:.2g}" if math.isfinite(home.sigma_distance_m) else ""
    label = f"{drone} home {d:.0f}{sigma} m, bearing {home.bearing_deg:.0f} deg"
    return _entity(
        "home",
        drone,
        stamp_s,
        "drone",
        arrows=[arrow],
        spheres=[sphere],
        texts=[_text(start + 0.5 * home.base_v_home_m + [0.0, 0.0, 1.0], label, HOME_RGBA)],
    )


def path_indices(n: int, max_messages: int) -> list[int]:
    """Indices (ascending, always including the last) at which to publish a growing path."""
    if n == 0:
        return []
    count = max(1, min(n, max_messages))
    return sorted({int(round(v)) for v in np.linspace(n - 1, 0, count)})


def path_so_far(poses: list[Any], last: int, stride: int) -> list[Any]:
    """Poses 0..last taken every ``stride``-th, always ending with pose ``last``."""
    path = poses[0 : last + 1 : stride]
    if last % stride:
        path.append(poses[last])
    return path


class Channels:
    """The typed channels of one foxglove-sdk context, one per topic, made when first used.

    A context of its own keeps these topics apart from any other sink of the process (the
    SDK's default context is global)."""

    KINDS: dict[type, type] = {
        fm.PoseInFrame: fc.PoseInFrameChannel,
        fm.PosesInFrame: fc.PosesInFrameChannel,
        fm.SceneUpdate: fc.SceneUpdateChannel,
    }
    """Message type -> its typed channel."""

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self._channels: dict[str, Any] = {}

    def channel(self, topic: str, kind: type) -> Any:
        """The channel of ``topic`` for messages of type ``kind`` (made if new)."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self.KINDS[kind](topic, context=self.context)
        return channel

    def log(self, topic: str, message: Any, stamp_s: float) -> None:
        self.channel(topic, type(message)).log(message, log_time=stamp_ns(stamp_s))

    def json_channel(self, topic: str, schema: dict[str, Any]) -> foxglove.Channel:
        """A JSON channel (for rfgraph's own records: status, latency)."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = foxglove.Channel(
                topic, schema=schema, context=self.context
            )
        return channel

    def close(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()


Message = tuple[str, float, Any]
"""(topic, stamp in s, Foxglove message or :class:`JsonMessage`)."""


@dataclass(frozen=True)
class JsonMessage:
    """A message of one of rfgraph's own JSON channels: the payload and its JSON Schema."""

    payload: dict[str, Any]
    schema: dict[str, Any]


def _track_messages(
    prefix: str,
    stamps: np.ndarray,
    positions: np.ndarray,
    quats: np.ndarray,
    max_path_messages: int,
    max_path_poses: int,
) -> list[Message]:
    """PoseInFrame per stamp and a growing PosesInFrame path of one track (each Pose is
    built once and shared by the messages that hold it)."""
    poses = [pose(p, q) for p, q in zip(positions, quats, strict=True)]
    stride = max(1, math.ceil(len(poses) / max(1, max_path_poses)))
    messages: list[Message] = [
        (
            f"{prefix}/pose",
            float(t),
            fm.PoseInFrame(timestamp=timestamp(float(t)), frame_id=FRAME_ID, pose=p),
        )
        for t, p in zip(stamps, poses, strict=True)
    ]
    for i in path_indices(len(stamps), max_path_messages):
        t = float(stamps[i])
        msg = fm.PosesInFrame(
            timestamp=timestamp(t), frame_id=FRAME_ID, poses=path_so_far(poses, i, stride)
        )
        messages.append((f"{prefix}/path", t, msg))
    return messages


def _first_stamp(result: Result) -> float:
    stamps = [float(t.stamps_s[0]) for t in result.drones.values() if len(t.stamps_s)]
    return min(stamps) if stamps else 0.0


def _estimate_emitters(result: Result, stamp: float) -> list[fm.SceneEntity]:
    def ok(e: EmitterEstimate) -> bool:
        return e.status == "ok" and e.base_p_emitter_m is not None

    return [
        emitter_entity(name, e.base_p_emitter_m, e.covariance_m2, stamp, ESTIMATE_STYLE)  # type: ignore[arg-type]
        for name, e in sorted(result.emitters.items())
        if ok(e)
    ]


def _truth_orientations(truths: list[Truth], drone: str, n: int) -> np.ndarray:
    rows = sorted((t for t in truths if t.drone == drone), key=lambda t: t.stamp)
    quats = [t.base_q_xyzw if t.base_q_xyzw is not None else _IDENTITY for t in rows]
    return np.array(quats, dtype=float).reshape(n, 4)


def result_messages(
    result: Result,
    truths: Iterable[Truth] | None = None,
    *,
    max_path_messages: int = 100,
    max_path_poses: int = 1000,
) -> list[Message]:
    """Every message of the estimate file, in stamp order (see the module docstring)."""
    messages: list[Message] = []
    first = _first_stamp(result)
    homes = []
    for drone, traj in sorted(result.drones.items()):
        if traj.status != "ok" or len(traj.stamps_s) == 0:
            continue
        positions = np.asarray(traj.base_p_body_m, dtype=float)
        quats = np.asarray(traj.base_q_body_xyzw, dtype=float)
        messages += _track_messages(
            f"{ESTIMATE_STYLE.path_prefix}/{drone}",
            np.asarray(traj.stamps_s, dtype=float),
            positions,
            quats,
            max_path_messages,
            max_path_poses,
        )
        last = float(traj.stamps_s[-1])
        home = home_at(positions[-1], quats[-1], traj.final_covariance)
        homes.append((last, home_entity(drone, positions[-1], home, last)))
    scene = fm.SceneUpdate(entities=_estimate_emitters(result, first))
    messages.append(("/estimate/emitters", first, scene))
    for stamp, entity in homes:  # one message per drone: each at its own last stamp
        messages.append(("/estimate/home", stamp, fm.SceneUpdate(entities=[entity])))
    truth_list = list(truths) if truths is not None else None
    if truth_list is not None:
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
        entities = [
            emitter_entity(name, p, None, first, TRUTH_STYLE, f"{name} (truth)")
            for name, p in sorted(emitters.items())
        ]
        messages.append(("/truth/emitters", first, fm.SceneUpdate(entities=entities)))
    if result.clocks:  # v1.1 only: a v1 result's file is unchanged
        for topic, stamp, payload, schema in clock_messages(result, truth_list):
            messages.append((topic, stamp, JsonMessage(payload, schema)))
    messages.sort(key=lambda m: stamp_ns(m[1]))  # stable: keeps topic order within a stamp
    return messages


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
    messages = result_messages(
        result, truths, max_path_messages=max_path_messages, max_path_poses=max_path_poses
    )
    context = foxglove.Context()
    writer = foxglove.open_mcap(path, allow_overwrite=True, context=context)
    out = Channels(context)
    try:
        for topic, stamp, message in messages:
            if isinstance(message, JsonMessage):
                channel = out.json_channel(topic, message.schema)
                channel.log(message.payload, log_time=stamp_ns(stamp))
            else:
                out.log(topic, message, stamp)
    finally:
        out.close()
        writer.close()
    return path
