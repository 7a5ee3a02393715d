"""Draw what a Foxglove viewer of ``rfgraph solve --online --live`` sees (docs/live.png).

The Foxglove app is not available where this runs, so this script is the viewer: it replays
a simulated flight through :func:`rfgraph.live.replay_live`, subscribes to every topic over
the WebSocket protocol like the app does, decodes the messages (protobuf, with the schemas the
server advertises; JSON), and draws the last message of each topic with matplotlib, in the
layout of a Foxglove 3D panel seen from above, a Plot panel and a Raw Messages panel.

Usage::

    python docs/live_picture.py [-o docs/live.png] [--duration 300]
"""

from __future__ import annotations

import argparse
import base64
import json
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class Viewer(threading.Thread):
    """A Foxglove WebSocket client keeping the newest decoded message of every topic, and
    every message of ``/estimate/update``."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.latest: dict[str, Any] = {}
        self.updates: list[dict[str, Any]] = []
        self.ready = threading.Event()
        self.stop = threading.Event()
        self._channels: dict[int, dict[str, Any]] = {}
        self._decoders: dict[int, Any] = {}

    def run(self) -> None:
        import struct

        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.port}", subprotocols=SUBPROTOCOLS) as ws:  # type: ignore[arg-type]
            self.ready.set()
            while not self.stop.is_set():
                try:
                    raw = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(raw, str):
                    op = json.loads(raw)
                    if op["op"] == "advertise":
                        new = [c for c in op["channels"] if c["id"] not in self._channels]
                        for c in new:
                            self._channels[c["id"]] = c
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in new]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    continue
                if raw[0] != 0x01:  # not MessageData (Time)
                    continue
                sub = struct.unpack_from("<I", raw, 1)[0]
                channel = self._channels[sub]
                message = self._decode(channel, raw[13:])
                self.latest[channel["topic"]] = message
                if channel["topic"] == "/estimate/update":
                    self.updates.append(message)

    def _decode(self, channel: dict[str, Any], payload: bytes) -> Any:
        if channel["encoding"] == "json":
            return json.loads(payload)
        decoder = self._decoders.get(channel["id"])
        if decoder is None:
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for f in fds.file:
                pool.Add(f)
            name = channel["schemaName"]
            decoder = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
            self._decoders[channel["id"]] = decoder
        return decoder.FromString(payload)


def _rotation(q: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()


def draw(viewer: Viewer, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    from rfgraph.outputs.plots import drone_colours, ellipse_xy

    fig = plt.figure(figsize=(13, 7.5))
    ax = fig.add_axes((0.04, 0.06, 0.56, 0.88))
    ax.set_facecolor("#15171c")
    drones = sorted(t.split("/")[2] for t in viewer.latest if t.endswith("/pose"))
    colours = drone_colours(drones)
    for drone in drones:
        path_msg = viewer.latest[f"/estimate/{drone}/path"]
        xy = np.array([[p.position.x, p.position.y] for p in path_msg.poses])
        ax.plot(xy[:, 0], xy[:, 1], "-", color=colours[drone], lw=1.5)
        pose = viewer.latest[f"/estimate/{drone}/pose"].pose
        nose = _rotation(pose.orientation)[:2, 0]
        ax.quiver(pose.position.x, pose.position.y, nose[0], nose[1], color=colours[drone],
                  scale=25, width=0.006, zorder=5)  # fmt: skip
        ax.text(pose.position.x, pose.position.y - 25, drone, color=colours[drone], ha="center",
                va="top", fontsize=9)  # fmt: skip

    def spheres(entity: Any, edge: Any) -> None:
        for s in entity.spheres:
            R = _rotation(s.pose.orientation)
            C = R @ np.diag([(s.size.x / 2) ** 2, (s.size.y / 2) ** 2, (s.size.z / 2) ** 2]) @ R.T
            w, h, a = ellipse_xy(C, n_sigma=1.0)  # the sizes are 2-sigma diameters already
            c = s.color
            ax.add_patch(Ellipse((s.pose.position.x, s.pose.position.y), w, h, angle=a,
                                 fc=(c.r, c.g, c.b, c.a), ec=edge, lw=0.8, zorder=4))  # fmt: skip

    def texts(entity: Any) -> None:
        for t in entity.texts:
            c = t.color
            ax.text(t.pose.position.x, t.pose.position.y + 15, t.text, color=(c.r, c.g, c.b),
                    fontsize=8, ha="center", zorder=6)  # fmt: skip

    for entity in viewer.latest["/estimate/emitters"].entities:
        spheres(entity, "white")
        texts(entity)
    for entity in viewer.latest["/estimate/home"].entities:
        for arrow in entity.arrows:
            d = _rotation(arrow.pose.orientation)[:, 0] * (arrow.shaft_length + arrow.head_length)
            c = arrow.color
            ax.annotate("", (arrow.pose.position.x + d[0], arrow.pose.position.y + d[1]),
                        (arrow.pose.position.x, arrow.pose.position.y), zorder=3,
                        arrowprops={"arrowstyle": "-|>", "color": (c.r, c.g, c.b), "lw": 1.5,
                                    "shrinkA": 0, "shrinkB": 0})  # fmt: skip
        spheres(entity, (0.98, 0.78, 0.10))
        for t in entity.texts:
            c = t.color
            ax.text(t.pose.position.x, t.pose.position.y, t.text, color=(c.r, c.g, c.b),
                    fontsize=8, ha="center", rotation=0, zorder=6,
                    bbox={"fc": "#15171c", "ec": "none", "alpha": 0.7})  # fmt: skip
    ax.plot(0, 0, "^", color="white", ms=9, zorder=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, color="#333a44")
    ax.tick_params(labelsize=8)
    stamp = viewer.updates[-1]["stamp_s"] if viewer.updates else float("nan")
    ax.set_title(f"3D panel, seen from above (frame base), t = {stamp:.0f} s", fontsize=10)

    lat = fig.add_axes((0.66, 0.56, 0.32, 0.36))
    t = [u["stamp_s"] for u in viewer.updates]
    lat.plot(t, [u["latency_ms"] for u in viewer.updates], lw=0.8, color="tab:blue")
    lat.set_title("Plot panel: /estimate/update.latency_ms", fontsize=10)
    lat.set_xlabel("stamp [s]", fontsize=8)
    lat.set_ylabel("update latency [ms]", fontsize=8)
    lat.tick_params(labelsize=8)
    lat.grid(True, alpha=0.3)

    raw = fig.add_axes((0.66, 0.04, 0.32, 0.42))
    raw.axis("off")
    status = viewer.latest["/estimate/status"]
    lines = ["Raw Messages panel: /estimate/status", ""]
    for name, e in status["emitters"].items():
        sigma = f"{e['sigma3d_m']:.1f} m" if e["sigma3d_m"] is not None else "-"
        lines.append(f"{name}: {e['status']}, sigma3d {sigma} {e['reason']}".rstrip())
    for name, h in status["drones"].items():
        sd = h["sigma_distance_m"]
        lines.append(
            f"{name}: home {h['distance_m']:.0f} m ± {sd:.2g} m, bearing "
            f"{h['bearing_deg']:.0f} deg, elevation {h['elevation_deg']:.0f} deg"
        )
    if viewer.updates:
        u = viewer.updates[-1]
        lines += ["", f"/estimate/update: {u['updates']} updates, real-time factor "
                  f"{u['realtime_factor']:.0f}x"]  # fmt: skip
    raw.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=Path(__file__).with_name("live.png"))
    ap.add_argument("--duration", type=float, default=300.0, help="flight length, s")
    args = ap.parse_args(argv)

    from rfgraph.datasets import preset, write_scenario_log
    from rfgraph.io import open_log
    from rfgraph.live import LiveStream, replay_live
    from rfgraph.model import Odometry

    with tempfile.TemporaryDirectory() as tmp:
        log = write_scenario_log(
            preset("default", seed=1, duration=args.duration), Path(tmp) / "f.mcap"
        )
        records = list(open_log(log).records())
    drones = sorted({r.drone for r in records if isinstance(r, Odometry)})
    with LiveStream(port=0, drones=drones) as stream:
        viewer = Viewer(stream.port)
        viewer.start()
        viewer.ready.wait(10.0)
        replay_live(records, stream, speed=0.0)
        import time

        time.sleep(0.5)  # the last messages on their way
        viewer.stop.set()
        viewer.join(5.0)
    print(f"wrote {draw(viewer, args.output)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
