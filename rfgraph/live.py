"""Watch the team fly: the online estimate streamed to Foxglove as it is computed.

A :class:`LiveStream` is a Foxglove WebSocket server (foxglove-sdk; bound to 127.0.0.1
unless told otherwise) that publishes each :class:`~rfgraph.estimation.online.Estimate` it is
given, in Foxglove's own message types, so the Foxglove app shows it without configuration
(open a connection to ``ws://127.0.0.1:8765``). Topics (frame ``"base"``):

- ``/estimate/<drone>/pose`` (PoseInFrame): the drone's newest pose;
- ``/estimate/<drone>/path`` (PosesInFrame): the poses published so far (at most
  ``max_path_poses``: when full, every other one is dropped, the newest kept);
- ``/estimate/emitters`` (SceneUpdate): each placed emitter's 2-sigma ellipsoid and a label
  with its ``sigma3d_m``; an emitter that becomes unobservable again is deleted;
- ``/estimate/home`` (SceneUpdate): per drone, the arrow home with ``distance ± sigma``;
- ``/estimate/status`` (JSON): per emitter its status, ``sigma3d_m`` and why it is not
  placed yet; per drone its way home as numbers;
- ``/estimate/update`` (JSON): the stamp, the latency of the update (ms), the updates so far
  and the real-time factor of the replay (log seconds per wall second).

For a team's own loop::

    with LiveStream(port=8765, drones=["d1", "d2"]) as live:
        for record in radio:
            est.add(record)
            if time_to_publish:
                live.publish(est.update(), latency_ms=est.counters.latencies_ms[-1])

:func:`replay_live` replays a log through the online estimator at a chosen speed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import foxglove
import numpy as np
from foxglove import messages as fm

from rfgraph.errors import LiveError, first_line
from rfgraph.graph.assembler import xyzw
from rfgraph.outputs.foxglove import (
    ESTIMATE_STYLE,
    FRAME_ID,
    Channels,
    emitter_entity,
    home_entity,
    pose,
    sigma3d_m,
    stamp_ns,
    timestamp,
)

if TYPE_CHECKING:  # pragma: no cover
    from rfgraph.config import SmootherParams
    from rfgraph.estimation.online import Estimate
    from rfgraph.model import Record
    from rfgraph.results import Result

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765

UPDATE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "rfgraph.LiveUpdate",
    "properties": {
        "stamp_s": {"type": "number", "description": "newest stamp processed, s"},
        "latency_ms": {"type": ["number", "null"], "description": "this update's latency, ms"},
        "latencies_ms": {
            "type": "array",
            "items": {"type": ["number", "null"]},
            "description": "the latency of every update since the previous message, ms",
        },
        "updates": {"type": "integer", "description": "updates published so far"},
        "realtime_factor": {
            "type": ["number", "null"],
            "description": "log seconds per wall-clock second since the first update",
        },
    },
}

STATUS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "rfgraph.LiveStatus",
    "properties": {
        "stamp_s": {"type": "number"},
        "emitters": {
            "type": "object",
            "description": "emitter -> {status, sigma3d_m (m, sqrt of the trace), reason}",
        },
        "drones": {
            "type": "object",
            "description": "drone -> {distance_m, sigma_distance_m, bearing_deg, elevation_deg}",
        },
    },
}


class LiveStream:
    """A Foxglove WebSocket server publishing online estimates (see the module docstring).

    Args:
        host: interface to bind (default loopback only: the stream has no authentication).
        port: TCP port; 0 picks a free one (see :attr:`port`).
        drones: the drones to be published, if known (see :meth:`advertise_drones`).
        max_path_poses: poses kept per drone path.
        scene_interval_s: estimates are published at most this often (wall time; the update
            record lists the latencies of the updates in between): a viewer
            draws at screen rate, and a replay at ``--speed 0`` updates hundreds of times a
            second, where re-encoding every path each time would slow the estimator itself.

    Raises:
        LiveError: the server cannot be started (the port in use, a host it cannot bind).
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        drones: Iterable[str] = (),
        max_path_poses: int = 2000,
        scene_interval_s: float = 0.1,
    ) -> None:
        self.max_path_poses = max(2, max_path_poses)
        self.scene_interval_s = scene_interval_s
        self._context = foxglove.Context()
        self._out = Channels(self._context)
        self._update = self._out.json_channel("/estimate/update", UPDATE_SCHEMA)
        self._status = self._out.json_channel("/estimate/status", STATUS_SCHEMA)
        self._out.channel("/estimate/emitters", fm.SceneUpdate)
        self._out.channel("/estimate/home", fm.SceneUpdate)
        self.advertise_drones(drones)
        try:
            self._server = foxglove.start_server(
                name="rfgraph",
                host=host,
                port=port,
                context=self._context,
                capabilities=[foxglove.Capability.Time],
            )
        except RuntimeError as exc:
            self._out.close()
            hint = " (in use? choose another with --port)" if "in use" in str(exc) else ""
            raise LiveError(
                f"cannot start the live stream on {host}:{port}: {first_line(exc)}{hint}"
            ) from None
        self._paths: dict[str, list[fm.Pose]] = {}
        self._shown: set[str] = set()  # emitters on the scene now
        self._published = 0
        self._scene_at: float | None = None  # wall time of the last scene published
        self._latencies_ms: list[float | None] = []  # of the updates not yet published
        self._wall0: float | None = None
        self._stamp0 = 0.0

    def advertise_drones(self, drones: Iterable[str]) -> None:
        """Make the pose and path channels of these drones now, not at their first pose.

        Best before any viewer connects (``drones=`` of the constructor, before the server
        starts): every channel is then in the advertisement a viewer gets on connecting. A
        channel made while a viewer is connected is advertised to it at once, and its
        subscription was seen refused now and then as "unknown channel" (foxglove-sdk
        0.30), the viewer then missing that topic."""
        for drone in drones:
            prefix = f"{ESTIMATE_STYLE.path_prefix}/{drone}"
            self._out.channel(f"{prefix}/pose", fm.PoseInFrame)
            self._out.channel(f"{prefix}/path", fm.PosesInFrame)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    def publish(
        self, estimate: Estimate, *, latency_ms: float | None = None, final: bool = False
    ) -> None:
        """Publish one estimate (log_time = its stamp) when ``scene_interval_s`` has passed
        since the last one went out, or ``final``: poses, paths, emitters, home arrows and the
        update record, which carries the latency of every update since the last (none lost).
        Every pose goes into the paths either way."""
        stamp = estimate.stamp
        if not math.isfinite(stamp):  # nothing processed yet
            return
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0, self._stamp0 = now, stamp
        scene = final or self._scene_at is None or now - self._scene_at >= self.scene_interval_s
        if scene:
            self._scene_at = now
        ts = timestamp(stamp)
        for drone, p in sorted(estimate.poses.items()):
            msg = pose(p.translation(), xyzw(p.rotation()))
            path = self._paths.setdefault(drone, [])
            path.append(msg)  # every pose goes into the path, whether published now or not
            if len(path) > self.max_path_poses:  # halve it, keeping the newest pose
                del path[-2::-2]
            if scene:
                prefix = f"{ESTIMATE_STYLE.path_prefix}/{drone}"
                self._out.log(
                    f"{prefix}/pose",
                    fm.PoseInFrame(timestamp=ts, frame_id=FRAME_ID, pose=msg),
                    stamp,
                )
                self._out.log(
                    f"{prefix}/path",
                    fm.PosesInFrame(timestamp=ts, frame_id=FRAME_ID, poses=path),
                    stamp,
                )
        if scene:
            self._out.log("/estimate/emitters", self._emitter_scene(estimate), stamp)
            homes = [
                home_entity(d, np.asarray(estimate.poses[d].translation()), h, stamp)
                for d, h in sorted(estimate.home.items())
            ]
            self._out.log("/estimate/home", fm.SceneUpdate(entities=homes), stamp)
            self._status.log(_status(estimate), log_time=stamp_ns(stamp))
        self._published += 1
        self._latencies_ms.append(latency_ms)
        if not scene:
            return
        elapsed = now - self._wall0
        rtf = (stamp - self._stamp0) / elapsed if elapsed > 0 else None
        update = {
            "stamp_s": stamp,
            "latency_ms": latency_ms,
            "latencies_ms": list(self._latencies_ms),
            "updates": self._published,
            "realtime_factor": rtf,
        }
        self._latencies_ms.clear()
        self._update.log(update, log_time=stamp_ns(stamp))
        self._server.broadcast_time(stamp_ns(stamp))

    def _emitter_scene(self, estimate: Estimate) -> fm.SceneUpdate:
        entities, placed = [], set()
        for name, s in sorted(estimate.emitters.items()):
            if s.status == "ok" and s.position is not None:
                placed.add(name)
                entities.append(
                    emitter_entity(name, s.position, s.covariance, estimate.stamp, ESTIMATE_STYLE)
                )
        gone = [
            fm.SceneEntityDeletion(
                timestamp=timestamp(estimate.stamp),
                type=fm.SceneEntityDeletionType.MatchingId,
                id=f"emitter/{name}",
            )
            for name in sorted(self._shown - placed)
        ]
        self._shown = placed
        return fm.SceneUpdate(deletions=gone, entities=entities)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        self._out.close()
        self._server.stop()

    def __enter__(self) -> LiveStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _status(estimate: Estimate) -> dict[str, Any]:
    emitters = {
        name: {
            "status": s.status,
            "sigma3d_m": sigma3d_m(s.covariance) if s.covariance is not None else None,
            "reason": s.reason,
        }
        for name, s in sorted(estimate.emitters.items())
    }
    drones = {
        d: {
            k: (v if math.isfinite(v) else None)
            for k, v in (
                ("distance_m", h.distance_m),
                ("sigma_distance_m", h.sigma_distance_m),
                ("bearing_deg", h.bearing_deg),
                ("elevation_deg", h.elevation_deg),
            )
        }
        for d, h in sorted(estimate.home.items())
    }
    return {"stamp_s": estimate.stamp, "emitters": emitters, "drones": drones}


class Pacer:
    """Holds a replay to ``speed`` times real time (0: as fast as it goes): each update
    waits until the wall clock has caught up with its stamp."""

    def __init__(self, speed: float, sleep: Callable[[float], None] = time.sleep) -> None:
        if not (speed >= 0.0 and math.isfinite(speed)):
            raise LiveError(f"--speed must be a finite number >= 0, not {speed}")
        self.speed = speed
        self._sleep = sleep
        self._start: tuple[float, float] | None = None  # (wall, stamp) of the first update

    def wait(self, stamp: float) -> None:
        if self.speed == 0.0 or not math.isfinite(stamp):
            return
        now = time.perf_counter()
        if self._start is None:
            self._start = (now, stamp)
            return
        due = self._start[0] + (stamp - self._start[1]) / self.speed
        if due > now:
            self._sleep(due - now)


def replay_live(
    records: list[Record],
    stream: LiveStream,
    params: SmootherParams | None = None,
    *,
    speed: float = 1.0,
    progress: Any = None,
) -> tuple[Result, dict]:
    """:func:`rfgraph.estimation.online.replay`, publishing every update on ``stream`` and
    paced to ``speed`` times real time (0: as fast as it goes).

    Returns:
        As ``replay``: the final Result and the ``online`` report section.
    """
    from rfgraph.estimation.online import replay
    from rfgraph.model import Odometry, Truth

    pacer = Pacer(speed)
    stream.advertise_drones(sorted({r.drone for r in records if isinstance(r, Odometry)}))
    # the stamp of the finish() estimate: the newest record the estimator takes
    end = max((r.stamp for r in records if not isinstance(r, Truth)), default=math.inf)

    def on_update(estimate: Estimate, latency_ms: float) -> None:
        pacer.wait(estimate.stamp)
        stream.publish(estimate, latency_ms=latency_ms, final=estimate.stamp >= end)

    return replay(records, params, progress=progress, on_update=on_update)
